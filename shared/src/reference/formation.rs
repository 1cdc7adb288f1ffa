//! The formation form: an agent's reference as a virtual leader plus an offset in the
//! leader's frame that may vary in time.

use super::{
    finite, positive, principal_atan2, turns_to, wrap_pi, JetTrajectory, OffsetSpec, PoseJets,
    RefSample, ReferenceError, ReferenceSpec, Trajectory,
};
use crate::jet::Jet;
use std::f64::consts::TAU;

/// Agent reference q_i = q_L + R(θ_L)·d(t), d(t) = offset + amplitude·sin(2πt/period + phase).
///
/// v_r and ω_r follow from (10) on q_i, whose second derivative contains ω̇_L; the leader's
/// jets give it exactly. For a piecewise leader ω̇_L is a Dirac pulse at the joints: the
/// piecewise-smooth value (0 inside pieces) is used, so ω_r of the agent jumps there.
///
/// θ_r,i is atan2(ẏ_r,i, ẋ_r,i) lifted onto θ_L (the copy nearest θ_L + 2πm, m fixed at t = 0
/// so that θ_r,i starts in the same 2π window as θ_L(0), i.e. in (−π, π] for a closed-curve
/// leader). The lift is defined only while |θ_r,i − θ_L − 2πm| < π; validation refuses a
/// scenario where it reaches π (e.g. an offset d_y beyond the turning radius of a circle: the
/// agent then runs backwards along the leader and its heading could flip by 2π between
/// samples). Precondition for a continuous θ_r,i: the agent moves forward in the leader's
/// frame, v_L − ω_L·d_y + ḋ_x > 0; then |θ_r,i − θ_L| < π/2. Where the agent's reference is at
/// rest (v_r = 0) the heading of (10) is undefined; θ_r,i then holds θ_L + 2πm and ω_r = ω_L.
///
/// On a piecewise leader (straights and arcs, ω_L jumping at every joint) the agent's
/// reference is continuous in position but not in its velocity unless d = 0: a sideways offset
/// d_y makes v_r = |v_L − ω_L·d_y| jump at each joint (0.1 → 0.06 m/s for d_y = 0.2 entering
/// an arc of ω_L = 0.2), and an offset along the track d_x ≠ 0 adds ω_L·d_x sideways, so
/// θ_r,i jumps by atan(ω_L·d_x / (v_L − ω_L·d_y)) (45° for d = (−0.3, 0) entering an arc of
/// radius 0.3). Theorem 1 needs v_r uniformly continuous and θ_r continuous: validation finds
/// these jumps and refuses the scenario (`--allow-violations` runs it, with no guarantee).
#[derive(Debug)]
pub struct Formation {
    leader: Box<dyn JetTrajectory>,
    offset: [f64; 2],
    /// (amplitude, angular frequency, phase) of the breathing.
    breathe: Option<([f64; 2], f64, f64)>,
    /// Whole turns added to the lifted heading, fixed at t = 0.
    shift_turns: f64,
}

impl Formation {
    /// An agent following `leader` at `offset`. Requires finite offsets and amplitudes and
    /// a breathing period > 0.
    pub fn new(
        leader: Box<dyn JetTrajectory>,
        offset: &OffsetSpec,
    ) -> Result<Self, ReferenceError> {
        finite("offset.offset[0]", offset.offset[0])?;
        finite("offset.offset[1]", offset.offset[1])?;
        let breathe = match &offset.breathe {
            None => None,
            Some(b) => {
                finite("offset.breathe.amplitude[0]", b.amplitude[0])?;
                finite("offset.breathe.amplitude[1]", b.amplitude[1])?;
                let period = positive("offset.breathe.period", b.period)?;
                finite("offset.breathe.phase", b.phase)?;
                Some((b.amplitude, TAU / period, b.phase))
            }
        };
        let mut f = Formation {
            leader,
            offset: offset.offset,
            breathe,
            shift_turns: 0.0,
        };
        // Same 2π window as the leader: θ_i(0) = principal atan2 + 2π·window, where
        // θ_L(0) = principal + 2π·window (window = 0 for the closed curves).
        let (lead, own) = f.jets(0.0);
        if let Some((_, turns)) = own.heading {
            let lead0 = lead.theta.value();
            let window = ((lead0 - wrap_pi(lead0)) / TAU).round();
            f.shift_turns = window - turns;
        }
        Ok(f)
    }

    /// The virtual leader, e.g. to plot it.
    pub fn leader(&self) -> &dyn JetTrajectory {
        self.leader.as_ref()
    }

    /// The offset d(t) in the leader's frame [along, left], m, with its derivatives.
    pub fn offset_at(&self, t: f64) -> [Jet; 2] {
        let [bx, by] = self.offset;
        match self.breathe {
            None => [Jet::constant(bx), Jet::constant(by)],
            Some((amp, w, phase)) => {
                let s = Jet::affine(phase, w, t).sin();
                [s * amp[0] + bx, s * amp[1] + by]
            }
        }
    }
}

/// The agent's position jets and, when it moves, its principal heading with the turns that
/// lift it onto θ_L (before the shift).
struct Agent {
    x: Jet,
    y: Jet,
    heading: Option<(f64, f64)>,
}

impl Formation {
    fn jets(&self, t: f64) -> (PoseJets, Agent) {
        let lead = self.leader.jets(t);
        let [dx, dy] = self.offset_at(t);
        let (s, c) = lead.theta.sin_cos();
        // Exact to order 2 (θ_L is known to order 2), enough for ẍ, ÿ in (10).
        let x = lead.x + c * dx - s * dy;
        let y = lead.y + s * dx + c * dy;
        let (vx, vy) = (x.d(1), y.d(1));
        let heading = (vx != 0.0 || vy != 0.0).then(|| {
            let p = principal_atan2(vy, vx);
            (p, turns_to(p, lead.theta.value()))
        });
        (lead, Agent { x, y, heading })
    }
}

impl Trajectory for Formation {
    fn leader_heading(&self, t: f64) -> Option<f64> {
        Some(self.leader.jets(t).theta.value() + TAU * self.shift_turns)
    }

    fn sample(&self, t: f64) -> RefSample {
        let (lead, Agent { x, y, heading }) = self.jets(t);
        let (vx, vy) = (x.derivative(), y.derivative());
        let v = vx.value().hypot(vy.value());
        let (theta, w) = match heading {
            Some((p, turns)) => (
                p + TAU * (turns + self.shift_turns),
                Jet::atan2(vy, vx).d(1),
            ),
            None => (lead.theta.value() + TAU * self.shift_turns, lead.theta.d(1)),
        };
        RefSample {
            x: x.value(),
            y: y.value(),
            theta,
            v,
            w,
        }
    }
}

/// An agent's reference: `leader` shifted by `offset` in the leader's frame (see
/// [`Formation`]). The virtual leader itself, e.g. for plotting, is `leader.build()`.
pub fn formation(
    leader: &ReferenceSpec,
    offset: &OffsetSpec,
) -> Result<Box<dyn Trajectory>, ReferenceError> {
    Ok(Box::new(Formation::new(leader.build_jets()?, offset)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::testutil::{max_heading_step_defect, rk4_retrace_gap};
    use crate::reference::{BreatheSpec, Direction, SegmentSpec};
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn circle(radius: f64, period: f64, direction: Direction) -> ReferenceSpec {
        ReferenceSpec::Circle {
            center: [1.0, 2.0],
            radius,
            period,
            phase: 0.4,
            direction,
        }
    }

    fn fixed(offset: [f64; 2]) -> OffsetSpec {
        OffsetSpec {
            offset,
            breathe: None,
        }
    }

    #[test]
    fn constant_offset_on_a_circle_leader_gives_a_concentric_circle() {
        let (r, period): (f64, f64) = (1.0, 30.0);
        for (dir, sign) in [(Direction::Ccw, 1.0), (Direction::Cw, -1.0)] {
            for d in [[0.0, 0.3], [0.0, -0.4], [0.5, 0.0], [-0.2, 0.25]] {
                // Left of a left-turning leader is inside the circle.
                let rad = (r - sign * d[1]).hypot(d[0]);
                let f = formation(&circle(r, period, dir), &fixed(d)).expect("valid");
                for k in 0..40 {
                    let s = f.sample(k as f64 * 2.1);
                    assert!(((s.x - 1.0).hypot(s.y - 2.0) - rad).abs() < 1e-12);
                    assert!((s.v - TAU * rad / period).abs() < 1e-12);
                    assert!((s.w - sign * TAU / period).abs() < 1e-12);
                }
                assert!(rk4_retrace_gap(f.as_ref(), 0.0, period, 3000, 0.0) < 1e-9);
            }
        }
    }

    #[test]
    fn zero_offset_reproduces_the_leader() {
        let spec = circle(0.7, 20.0, Direction::Cw);
        let f =
            Formation::new(spec.build_jets().expect("valid"), &fixed([0.0, 0.0])).expect("valid");
        for k in 0..30 {
            let t = k as f64 * 3.3;
            let (a, b) = (f.sample(t), f.leader().sample(t));
            assert!((a.x - b.x).abs() < 1e-15 && (a.y - b.y).abs() < 1e-15);
            assert!((a.theta - b.theta).abs() < 1e-14);
            assert!((a.v - b.v).abs() < 1e-15 && (a.w - b.w).abs() < 1e-14);
        }
    }

    #[test]
    fn breathing_lateral_offset_on_a_line_matches_closed_form() {
        // Leader along +x at speed u; agent y = ay·sin(Ωt + φ): ẋ = u, ẏ = ayΩ cos,
        // ÿ = −ayΩ² sin, so v = √(u² + ẏ²), ω = u·ÿ/v².
        let (u, ay, period, phase) = (0.1, 0.2, 10.0, 0.3);
        let w = TAU / period;
        let leader = ReferenceSpec::Line {
            start: [0.0, 0.0],
            heading: 0.0,
            speed: u,
        };
        let offset = OffsetSpec {
            offset: [0.0, 0.0],
            breathe: Some(BreatheSpec {
                amplitude: [0.0, ay],
                period,
                phase,
            }),
        };
        let f = formation(&leader, &offset).expect("valid");
        for k in 0..100 {
            let t = k as f64 * 0.37;
            let a = w * t + phase;
            let (yd, ydd) = (ay * w * a.cos(), -ay * w * w * a.sin());
            let s = f.sample(t);
            assert!((s.x - u * t).abs() < 1e-15 && (s.y - ay * a.sin()).abs() < 1e-15);
            assert!((s.v - u.hypot(yd)).abs() < 1e-15);
            assert!((s.w - u * ydd / (u * u + yd * yd)).abs() < 1e-13);
            assert!((s.theta - yd.atan2(u)).abs() < 1e-14);
        }
    }

    #[test]
    fn breathing_platoon_on_an_ellipse_satisfies_the_nonholonomic_constraint() {
        let leader = ReferenceSpec::Ellipse {
            center: [0.0, 0.0],
            a: 0.6,
            b: 0.3,
            period: 60.0,
            phase: 0.0,
            direction: Direction::Ccw,
            rotation: 0.0,
        };
        let offset = OffsetSpec {
            offset: [-0.15, 0.0],
            breathe: Some(BreatheSpec {
                amplitude: [0.05, 0.03],
                period: 20.0,
                phase: 1.0,
            }),
        };
        let f = formation(&leader, &offset).expect("valid");
        let th0 = f.sample(0.0).theta;
        assert!(th0 > -PI && th0 <= PI);
        assert!(rk4_retrace_gap(f.as_ref(), 0.0, 120.0, 24_000, 0.0) < 1e-8);
        assert!(max_heading_step_defect(f.as_ref(), -60.0, 300.0, 36_000) < 1e-4);
        let (a, b) = (f.sample(3.0), f.sample(3.0 + 60.0 * 3.0));
        assert!((b.theta - a.theta - 3.0 * TAU).abs() < 1e-9);
    }

    #[test]
    fn offset_on_a_piecewise_leader_turns_on_a_concentric_arc_and_jumps_at_joints() {
        let leader = ReferenceSpec::Piecewise {
            start: [0.0, 0.0],
            heading: FRAC_PI_2,
            segments: vec![
                SegmentSpec::Straight {
                    length: 1.0,
                    speed: 0.1,
                },
                SegmentSpec::Arc {
                    radius: 0.5,
                    angle: PI,
                    speed: 0.1,
                },
            ],
        };
        let f = formation(&leader, &fixed([0.0, 0.2])).expect("valid");
        // On the arc (ω_L = 0.2), the agent 0.2 m inside runs at 0.2·0.3 m/s.
        let s = f.sample(10.0 + 3.0);
        assert!((s.w - 0.2).abs() < 1e-14 && (s.v - 0.06).abs() < 1e-14);
        let before = f.sample(10.0 - 1e-12);
        assert!(before.w.abs() < 1e-12 && (before.v - 0.1).abs() < 1e-12);
        // θ_L(0) = π/2 is principal, and the agent keeps the leader's heading on straights.
        assert!((f.sample(0.0).theta - FRAC_PI_2).abs() < 1e-15);
        // Joints at multiples of 1 s (period 10 + 5π s is not, so stay in the first cycle).
        assert!(rk4_retrace_gap(f.as_ref(), 0.0, 25.0, 2500, 1e-9) < 1e-8);
    }

    #[test]
    fn breathing_period_must_be_positive() {
        let offset = OffsetSpec {
            offset: [0.0, 0.0],
            breathe: Some(BreatheSpec {
                amplitude: [0.1, 0.0],
                period: -1.0,
                phase: 0.0,
            }),
        };
        let e = formation(&circle(1.0, 10.0, Direction::Ccw), &offset)
            .map(|_| ())
            .unwrap_err();
        assert_eq!(e.to_string(), "offset.breathe.period must be > 0, got -1");
    }

    #[test]
    fn offset_spec_parses_with_and_without_breathing() {
        let a: OffsetSpec = toml::from_str("offset = [0.1, -0.2]").expect("parses");
        assert_eq!(a, fixed([0.1, -0.2]));
        let b: OffsetSpec = toml::from_str(
            "offset = [0.0, 0.0]\n[breathe]\namplitude = [0.1, 0.0]\nperiod = 5.0\n",
        )
        .expect("parses");
        assert_eq!(b.breathe.map(|b| b.phase), Some(0.0));
        assert!(toml::from_str::<OffsetSpec>("offset = [0.0, 0.0]\nextra = 1").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn formation_heading_is_continuous_and_starts_principal_on_closed_curves(
            dx in -0.3f64..0.3, dy in -0.3f64..0.3, ax in -0.1f64..0.1,
            phase in -4.0f64..4.0, cw in any::<bool>(),
        ) {
            let dir = if cw { Direction::Cw } else { Direction::Ccw };
            let leader = ReferenceSpec::Circle {
                center: [0.0, 0.0], radius: 1.0, period: 30.0, phase, direction: dir,
            };
            let offset = OffsetSpec {
                offset: [dx, dy],
                breathe: Some(BreatheSpec { amplitude: [ax, 0.0], period: 15.0, phase: 0.0 }),
            };
            let f = formation(&leader, &offset).expect("valid");
            let th0 = f.sample(0.0).theta;
            prop_assert!(th0 > -PI && th0 <= PI);
            prop_assert!(max_heading_step_defect(f.as_ref(), 0.0, 90.0, 9000) < 1e-3);
        }
    }
}
