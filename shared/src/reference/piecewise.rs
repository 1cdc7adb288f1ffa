//! Straight segments and circular arcs driven one after the other, repeating.

use super::{finite, positive, JetTrajectory, PoseJets, RefSample, ReferenceError, Trajectory};
use crate::jet::Jet;
use crate::kinematics::sinc;
use crate::reference::SegmentSpec;

/// How a piece moves, with its constants resolved.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Motion {
    /// Constant velocity along the start heading.
    Straight { speed: f64 },
    /// Constant speed on a circle of `radius`, turning at the signed rate `w`.
    Arc { speed: f64, radius: f64, w: f64 },
}

/// One piece: its start time within the cycle and start pose in the first cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Piece {
    t0: f64,
    x0: f64,
    y0: f64,
    h0: f64,
    motion: Motion,
}

impl Piece {
    /// The pose jets `tau` seconds into the piece (first cycle's frame).
    fn jets(&self, tau: f64) -> PoseJets {
        match self.motion {
            Motion::Straight { speed } => {
                let (s, c) = self.h0.sin_cos();
                PoseJets {
                    x: Jet::affine(self.x0, speed * c, tau),
                    y: Jet::affine(self.y0, speed * s, tau),
                    theta: Jet::constant(self.h0),
                }
            }
            Motion::Arc { radius, w, .. } => {
                // Centre to the left (w > 0) or right of the start pose; q = c + σr[sin θ, −cos θ].
                let sr = radius * w.signum();
                let (s0, c0) = self.h0.sin_cos();
                let (cx, cy) = (self.x0 - sr * s0, self.y0 + sr * c0);
                let theta = Jet::affine(self.h0, w, tau);
                let (s, c) = theta.sin_cos();
                PoseJets {
                    x: s * sr + cx,
                    y: c * (-sr) + cy,
                    theta,
                }
            }
        }
    }
}

/// A path of straight segments and arcs, repeated from where it ends.
///
/// Each repetition (cycle) is the first one moved by the rigid transform that carries the
/// start pose to the end pose, so a sample at any t costs a binary search and one
/// closed-form power of that transform. θ_r starts at the given heading (not wrapped) and
/// accumulates the turns; ω_r jumps at the joints (the joint itself belongs to the next
/// piece); inside pieces ω̇_r = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Piecewise {
    pieces: Vec<Piece>,
    /// Duration of one cycle, s.
    period: f64,
    /// Start pose of the first cycle.
    start: (f64, f64, f64),
    /// World displacement of the first cycle, m.
    shift: (f64, f64),
    /// Net heading change of one cycle, rad (not wrapped).
    turn: f64,
}

impl Piecewise {
    /// A path from `start` with heading `heading`. Requires at least one segment; each
    /// length, radius and speed finite and > 0; each arc angle finite and ≠ 0.
    pub fn new(
        start: [f64; 2],
        heading: f64,
        segments: &[SegmentSpec],
    ) -> Result<Self, ReferenceError> {
        finite("piecewise.start[0]", start[0])?;
        finite("piecewise.start[1]", start[1])?;
        finite("piecewise.heading", heading)?;
        if segments.is_empty() {
            return Err(ReferenceError::Empty {
                field: "piecewise.segments".into(),
            });
        }
        let mut pieces = Vec::with_capacity(segments.len());
        let (mut t, mut x, mut y, mut h) = (0.0, start[0], start[1], heading);
        for (i, seg) in segments.iter().enumerate() {
            let field = |name: &str| format!("piecewise.segments[{i}].{name}");
            let (motion, duration) = match *seg {
                SegmentSpec::Straight { length, speed } => {
                    let length = positive(field("length"), length)?;
                    let speed = positive(field("speed"), speed)?;
                    (Motion::Straight { speed }, length / speed)
                }
                SegmentSpec::Arc {
                    radius,
                    angle,
                    speed,
                } => {
                    let radius = positive(field("radius"), radius)?;
                    let angle = finite(field("angle"), angle)?;
                    if angle == 0.0 {
                        return Err(ReferenceError::Invalid {
                            field: field("angle"),
                            requirement: "≠ 0",
                            got: angle,
                        });
                    }
                    let speed = positive(field("speed"), speed)?;
                    let w = angle.signum() * speed / radius;
                    (
                        Motion::Arc { speed, radius, w },
                        angle.abs() * radius / speed,
                    )
                }
            };
            if !(duration.is_finite() && duration > 0.0) {
                return Err(ReferenceError::Invalid {
                    field: format!("piecewise.segments[{i}] duration"),
                    requirement: "finite and > 0",
                    got: duration,
                });
            }
            let piece = Piece {
                t0: t,
                x0: x,
                y0: y,
                h0: h,
                motion,
            };
            let end = piece.jets(duration);
            (x, y, h) = (end.x.value(), end.y.value(), end.theta.value());
            // Arc end heading exactly h0 + angle, not h0 + w·(|angle|·r/v) with rounding.
            if let SegmentSpec::Arc { angle, .. } = *seg {
                h = piece.h0 + angle;
            }
            pieces.push(piece);
            t += duration;
        }
        positive("piecewise total duration", t)?;
        Ok(Piecewise {
            pieces,
            period: t,
            start: (start[0], start[1], heading),
            shift: (x - start[0], y - start[1]),
            turn: h - heading,
        })
    }

    /// Duration of one pass through all segments, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Start times of the pieces within a cycle, s (the first is 0).
    pub fn joints(&self) -> impl Iterator<Item = f64> + '_ {
        self.pieces.iter().map(|p| p.t0)
    }

    /// The cycle index n and the time within it.
    fn split(&self, t: f64) -> (f64, f64) {
        let mut n = (t / self.period).floor();
        let mut tau = t - n * self.period;
        // Division rounding can put tau a hair outside [0, period).
        if tau < 0.0 {
            n -= 1.0;
            tau += self.period;
        }
        if tau >= self.period {
            n += 1.0;
            tau -= self.period;
        }
        (n, tau.clamp(0.0, self.period))
    }
}

impl JetTrajectory for Piecewise {
    fn jets(&self, t: f64) -> PoseJets {
        let (n, tau) = self.split(t);
        let i = self.pieces.partition_point(|p| p.t0 <= tau).max(1) - 1;
        let piece = &self.pieces[i];
        let local = piece.jets(tau - piece.t0);
        // Cycle n starts at z_n = z_0 + d_0·Σ_{k<n} e^{ikΔθ}; with ε = Δθ wrapped, the sum
        // is e^{i(n−1)ε/2}·n·sinc(nε/2)/sinc(ε/2), exact as ε → 0 (closed loops) and for
        // negative n.
        let eps = super::wrap_pi(self.turn);
        let mag = n * sinc(n * eps / 2.0) / sinc(eps / 2.0);
        let (sa, ca) = ((n - 1.0) * eps / 2.0).sin_cos();
        let (sx, sy) = (mag * ca, mag * sa);
        let (dx, dy) = self.shift;
        let (zx, zy) = (
            self.start.0 + dx * sx - dy * sy,
            self.start.1 + dx * sy + dy * sx,
        );
        let rot = n * self.turn;
        let (s, c) = rot.sin_cos();
        let (rx, ry) = (local.x - self.start.0, local.y - self.start.1);
        PoseJets {
            x: rx * c - ry * s + zx,
            y: rx * s + ry * c + zy,
            theta: local.theta + rot,
        }
    }
}

impl Trajectory for Piecewise {
    fn sample(&self, t: f64) -> RefSample {
        self.jets(t).sample()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::testutil::rk4_retrace_gap;
    use std::f64::consts::{FRAC_PI_2, PI, TAU};

    fn arc(radius: f64, angle: f64, speed: f64) -> SegmentSpec {
        SegmentSpec::Arc {
            radius,
            angle,
            speed,
        }
    }

    fn straight(length: f64, speed: f64) -> SegmentSpec {
        SegmentSpec::Straight { length, speed }
    }

    /// A path that does not close: net displacement and a net turn of 1 rad per cycle.
    fn wandering() -> Piecewise {
        Piecewise::new(
            [0.5, -1.0],
            0.3,
            &[straight(1.0, 0.2), arc(0.5, 1.5, 0.1), arc(0.3, -0.5, 0.15)],
        )
        .expect("valid")
    }

    /// Steps the cycle transform n times by hand: the reference for the closed form.
    fn pose_by_repetition(p: &Piecewise, t: f64) -> (f64, f64, f64) {
        let n = (t / p.period()).floor() as i64;
        let tau = t - n as f64 * p.period();
        let s = p.sample(tau);
        let (mut x, mut y, mut h) = (s.x, s.y, s.theta);
        let end = p.sample(p.period());
        let (x0, y0, h0) = p.start;
        for _ in 0..n {
            // Express relative to the start pose, then re-anchor at the end pose.
            let (rx, ry) = (x - x0, y - y0);
            let (sn, cs) = (end.theta - h0).sin_cos();
            x = end.x + rx * cs - ry * sn;
            y = end.y + rx * sn + ry * cs;
            h += end.theta - h0;
        }
        (x, y, h)
    }

    #[test]
    fn straight_and_arc_pieces_have_their_analytic_velocities() {
        let p = wandering();
        let s = p.sample(2.0);
        assert_eq!((s.v, s.w, s.theta), (0.2, 0.0, 0.3));
        let s = p.sample(5.0 + 1.0);
        assert!((s.v - 0.1).abs() < 1e-15 && (s.w - 0.2).abs() < 1e-15);
        assert!((s.theta - (0.3 + 0.2)).abs() < 1e-15);
        let s = p.sample(5.0 + 7.5 + 0.5);
        assert!((s.v - 0.15).abs() < 1e-15 && (s.w + 0.5).abs() < 1e-15);
    }

    #[test]
    fn turn_rate_jumps_exactly_at_the_joints() {
        let p = wandering();
        let joints: Vec<f64> = p.joints().collect();
        assert_eq!(joints, vec![0.0, 5.0, 12.5]);
        let w = |t: f64| p.sample(t).w;
        assert_eq!(w(5.0 - 1e-12), 0.0);
        assert_eq!(w(5.0), 0.2);
        assert_eq!(w(12.5 - 1e-12), 0.2);
        assert_eq!(w(12.5), -0.5);
        assert_eq!(w(p.period() - 1e-12), -0.5);
        assert_eq!(w(p.period()), 0.0);
    }

    #[test]
    fn position_and_heading_are_continuous_across_joints_and_repeats() {
        let p = wandering();
        let mut ts: Vec<f64> = Vec::new();
        for n in -3..5 {
            for j in p.joints() {
                ts.push(n as f64 * p.period() + j);
            }
        }
        for t in ts {
            let (a, b) = (p.sample(t - 1e-9), p.sample(t + 1e-9));
            assert!(
                (a.x - b.x).hypot(a.y - b.y) < 1e-9,
                "position jump at t = {t}"
            );
            assert!((a.theta - b.theta).abs() < 1e-8, "heading jump at t = {t}");
        }
    }

    #[test]
    fn repeats_compose_the_cycle_transform() {
        let p = wandering();
        for t in [3.0, 20.0, 61.7, 140.2, 333.3] {
            let s = p.sample(t);
            let (x, y, h) = pose_by_repetition(&p, t);
            assert!((s.x - x).hypot(s.y - y) < 1e-10, "t = {t}");
            assert!((s.theta - h).abs() < 1e-10);
        }
    }

    #[test]
    fn far_future_sample_is_exact_and_cheap() {
        let p = wandering();
        let t = 1e5;
        let s = p.sample(t);
        let (x, y, h) = pose_by_repetition(&p, t);
        assert!((s.x - x).hypot(s.y - y) < 1e-7);
        assert!((s.theta - h).abs() < 1e-7);
        // Unwrapped: 1 rad of net turn per cycle.
        let cycles = (t / p.period()).floor();
        let within = s.theta - 0.3 - cycles;
        assert!((0.0..=1.5).contains(&within));
    }

    #[test]
    fn closed_loop_returns_to_its_start_with_one_more_turn() {
        // A rounded square: four sides and four left quarter turns.
        let side = [straight(1.0, 0.1), arc(0.25, FRAC_PI_2, 0.1)];
        let segs: Vec<SegmentSpec> = side.iter().cycle().take(8).cloned().collect();
        let p = Piecewise::new([0.0, 0.0], 0.0, &segs).expect("valid");
        let period = p.period();
        for t in [0.0, 3.3, 17.0, 1e4 + 0.1] {
            let (a, b) = (p.sample(t), p.sample(t + 7.0 * period));
            assert!((a.x - b.x).hypot(a.y - b.y) < 1e-9);
            assert!((b.theta - a.theta - 7.0 * TAU).abs() < 1e-9);
        }
    }

    #[test]
    fn path_before_time_zero_is_the_repeat_run_backwards() {
        let p = wandering();
        let (a, b) = (p.sample(-0.5), p.sample(p.period() - 0.5));
        // b is one cycle ahead of a.
        let (x0, y0, h0) = p.start;
        let (s, c) = p.turn.sin_cos();
        let end = p.sample(p.period());
        let (rx, ry) = (a.x - x0, a.y - y0);
        assert!((end.x + rx * c - ry * s - b.x).abs() < 1e-12);
        assert!((end.y + rx * s + ry * c - b.y).abs() < 1e-12);
        assert!((a.theta + (end.theta - h0) - b.theta).abs() < 1e-12);
    }

    #[test]
    fn piecewise_reference_satisfies_the_nonholonomic_constraint() {
        // Joints at multiples of 0.5 s: steps of 0.5/100 s end on the joints, and the
        // nudge makes the last stage read the left limit of ω.
        let p = wandering();
        assert_eq!(p.period(), 13.5);
        assert!(rk4_retrace_gap(&p, 0.0, 3.0 * p.period(), 3 * 2700, 1e-9) < 1e-8);
    }

    #[test]
    fn zero_length_and_zero_angle_are_rejected() {
        let e = Piecewise::new([0.0, 0.0], 0.0, &[straight(0.0, 1.0)]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "piecewise.segments[0].length must be > 0, got 0"
        );
        let e =
            Piecewise::new([0.0, 0.0], 0.0, &[straight(1.0, 1.0), arc(1.0, 0.0, 1.0)]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "piecewise.segments[1].angle must be ≠ 0, got 0"
        );
        let e = Piecewise::new([0.0, 0.0], PI, &[straight(1.0, f64::NAN)]).unwrap_err();
        assert!(e.to_string().starts_with("piecewise.segments[0].speed"));
    }
}
