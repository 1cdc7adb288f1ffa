//! Closed curves (ellipse, circle, lemniscate of Gerono) and the straight line.

use super::{
    finite, positive, principal_atan2, turns_to, JetTrajectory, PoseJets, RefSample,
    ReferenceError, Trajectory,
};
use crate::jet::Jet;
use crate::reference::Direction;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Signed angular rate of the curve parameter u(t) = ±2π·t/period − phase.
fn parameter_rate(period: f64, direction: Direction) -> f64 {
    match direction {
        Direction::Ccw => TAU / period,
        Direction::Cw => -TAU / period,
    }
}

/// Rotation by a constant angle and translation of a position jet.
fn place(center: [f64; 2], (c, s): (f64, f64), x: Jet, y: Jet) -> (Jet, Jet) {
    (x * c - y * s + center[0], x * s + y * c + center[1])
}

/// θ_r as a jet: atan2 of the velocity, lifted onto `guide` and moved by the whole turns
/// `shift` fixed at construction.
fn heading(x: Jet, y: Jet, guide: f64, shift: f64) -> Jet {
    let (vx, vy) = (x.derivative(), y.derivative());
    let p = principal_atan2(vy.value(), vx.value());
    Jet::atan2(vy, vx).with_value(p + TAU * (turns_to(p, guide) + shift))
}

/// The shift (in turns) that makes θ_r(0) the principal atan2(ẏ, ẋ) in (−π, π].
fn start_shift(x: Jet, y: Jet, guide_at_zero: f64) -> f64 {
    let p = principal_atan2(y.d(1), x.d(1));
    -turns_to(p, guide_at_zero)
}

/// x = cx + R(rotation)·[a cos u, b sin u], u = ±2π t/period − phase.
///
/// θ_r(0) = atan2(ẏ_r, ẋ_r) in (−π, π], then continuous.
#[derive(Clone, Debug, PartialEq)]
pub struct Ellipse {
    center: [f64; 2],
    a: f64,
    b: f64,
    rate: f64,
    phase: f64,
    rot: (f64, f64),
    rotation: f64,
    /// π when travelling clockwise: the tangent then points against dq/du.
    guide_offset: f64,
    shift: f64,
}

impl Ellipse {
    /// An ellipse. Requires a, b, period > 0, all finite.
    pub fn new(
        center: [f64; 2],
        a: f64,
        b: f64,
        period: f64,
        phase: f64,
        direction: Direction,
        rotation: f64,
    ) -> Result<Self, ReferenceError> {
        Self::named("ellipse", center, a, b, period, phase, direction, rotation)
    }

    /// `kind` names the spec in errors (a circle reports `circle.radius`).
    fn named(
        kind: &str,
        center: [f64; 2],
        a: f64,
        b: f64,
        period: f64,
        phase: f64,
        direction: Direction,
        rotation: f64,
    ) -> Result<Self, ReferenceError> {
        let (ax, bx) = if kind == "circle" {
            ("circle.radius", "circle.radius")
        } else {
            ("ellipse.a", "ellipse.b")
        };
        finite(format!("{kind}.center[0]"), center[0])?;
        finite(format!("{kind}.center[1]"), center[1])?;
        positive(ax, a)?;
        positive(bx, b)?;
        positive(format!("{kind}.period"), period)?;
        finite(format!("{kind}.phase"), phase)?;
        finite(format!("{kind}.rotation"), rotation)?;
        let mut e = Ellipse {
            center,
            a,
            b,
            rate: parameter_rate(period, direction),
            phase,
            rot: (rotation.cos(), rotation.sin()),
            rotation,
            guide_offset: if direction == Direction::Cw { PI } else { 0.0 },
            shift: 0.0,
        };
        let j = e.jets(0.0);
        e.shift = start_shift(j.x, j.y, e.guide(-phase));
        Ok(e)
    }

    /// A circle x = cx + r cos u, y = cy + r sin u.
    pub fn circle(
        center: [f64; 2],
        radius: f64,
        period: f64,
        phase: f64,
        direction: Direction,
    ) -> Result<Self, ReferenceError> {
        Self::named(
            "circle", center, radius, radius, period, phase, direction, 0.0,
        )
    }
}

impl JetTrajectory for Ellipse {
    fn jets(&self, t: f64) -> PoseJets {
        let u = Jet::affine(-self.phase, self.rate, t);
        let (s, c) = u.sin_cos();
        let (x, y) = place(self.center, self.rot, c * self.a, s * self.b);
        PoseJets {
            x,
            y,
            theta: heading(x, y, self.guide(u.value()), self.shift),
        }
    }
}

impl Ellipse {
    /// A continuous angle within π/2 of the heading at parameter u: the tangent
    /// [−a sin u, b cos u] stays in the quadrant of [−sin u, cos u], whose angle is u + π/2.
    fn guide(&self, u: f64) -> f64 {
        self.rotation + u + FRAC_PI_2 + self.guide_offset
    }
}

impl Trajectory for Ellipse {
    fn sample(&self, t: f64) -> RefSample {
        self.jets(t).sample()
    }

    fn position(&self, t: f64) -> [f64; 2] {
        // The value parts of `jets`, in the same operations and order, so the result equals
        // `sample(t)`'s bits (tested); no derivative is carried.
        let u = -self.phase + self.rate * t;
        let (s, c) = u.sin_cos();
        let (x, y) = (c * self.a, s * self.b);
        let (rc, rs) = self.rot;
        [
            x * rc - y * rs + self.center[0],
            x * rs + y * rc + self.center[1],
        ]
    }
}

/// Lemniscate of Gerono: x = cx + R(rotation)·[a sin u, a sin u cos u].
///
/// The heading turns +2π on one lobe and −2π on the other, so θ_r is periodic with the
/// period. θ_r(0) = atan2(ẏ_r, ẋ_r) in (−π, π].
#[derive(Clone, Debug, PartialEq)]
pub struct Lemniscate {
    center: [f64; 2],
    a: f64,
    rate: f64,
    phase: f64,
    rot: (f64, f64),
    rotation: f64,
    guide_offset: f64,
    shift: f64,
}

impl Lemniscate {
    /// A figure-eight of half-width `a`. Requires a, period > 0, all finite.
    pub fn new(
        center: [f64; 2],
        a: f64,
        period: f64,
        phase: f64,
        direction: Direction,
        rotation: f64,
    ) -> Result<Self, ReferenceError> {
        finite("lemniscate.center[0]", center[0])?;
        finite("lemniscate.center[1]", center[1])?;
        positive("lemniscate.a", a)?;
        positive("lemniscate.period", period)?;
        finite("lemniscate.phase", phase)?;
        finite("lemniscate.rotation", rotation)?;
        let mut l = Lemniscate {
            center,
            a,
            rate: parameter_rate(period, direction),
            phase,
            rot: (rotation.cos(), rotation.sin()),
            rotation,
            guide_offset: if direction == Direction::Cw { PI } else { 0.0 },
            shift: 0.0,
        };
        let j = l.jets(0.0);
        l.shift = start_shift(j.x, j.y, l.guide(-phase));
        Ok(l)
    }
}

impl JetTrajectory for Lemniscate {
    fn jets(&self, t: f64) -> PoseJets {
        let u = Jet::affine(-self.phase, self.rate, t);
        let (s, c) = u.sin_cos();
        let (x, y) = place(self.center, self.rot, s * self.a, s * c * self.a);
        PoseJets {
            x,
            y,
            theta: heading(x, y, self.guide(u.value()), self.shift),
        }
    }
}

impl Lemniscate {
    /// A continuous angle near the heading at parameter u: the continuous angle of
    /// dq/du = a[cos u, cos 2u] is π/4 at u = 0, −π/2 at π/2, −5π/4 at π, and
    /// −π/2 + (3π/4)·cos u follows it within 0.42 rad everywhere.
    fn guide(&self, u: f64) -> f64 {
        self.rotation - FRAC_PI_2 + 0.75 * PI * u.cos() + self.guide_offset
    }
}

impl Trajectory for Lemniscate {
    fn sample(&self, t: f64) -> RefSample {
        self.jets(t).sample()
    }
}

/// A straight line from `start` along `heading` at `speed`; θ_r = heading as given (not
/// wrapped).
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    start: [f64; 2],
    heading: f64,
    speed: f64,
}

impl Line {
    /// A line. Requires speed > 0, all finite.
    pub fn new(start: [f64; 2], heading: f64, speed: f64) -> Result<Self, ReferenceError> {
        finite("line.start[0]", start[0])?;
        finite("line.start[1]", start[1])?;
        finite("line.heading", heading)?;
        positive("line.speed", speed)?;
        Ok(Line {
            start,
            heading,
            speed,
        })
    }
}

impl JetTrajectory for Line {
    fn jets(&self, t: f64) -> PoseJets {
        let (s, c) = self.heading.sin_cos();
        PoseJets {
            x: Jet::affine(self.start[0], self.speed * c, t),
            y: Jet::affine(self.start[1], self.speed * s, t),
            theta: Jet::constant(self.heading),
        }
    }
}

impl Trajectory for Line {
    fn sample(&self, t: f64) -> RefSample {
        self.jets(t).sample()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::testutil::{max_heading_step_defect, rk4_retrace_gap};
    use crate::reference::ReferenceSpec;
    use proptest::prelude::*;

    const OMEGA: f64 = TAU / 60.0;

    /// The paper's ellipse: x = 0.6 cos(Ωt − φ), y = 0.3 sin(Ωt − φ), Ω = 2π/60.
    fn paper_ellipse(phase: f64, direction: Direction) -> Ellipse {
        Ellipse::new([0.0, 0.0], 0.6, 0.3, 60.0, phase, direction, 0.0).expect("valid ellipse")
    }

    #[test]
    fn circle_has_constant_speed_and_turn_rate_in_both_directions() {
        let (r, period) = (0.4, 25.0);
        for (dir, sign) in [(Direction::Ccw, 1.0), (Direction::Cw, -1.0)] {
            let c = Ellipse::circle([1.0, -2.0], r, period, 0.7, dir).expect("valid");
            for k in 0..50 {
                let s = c.sample(k as f64 * 1.37);
                assert!((s.v - TAU * r / period).abs() < 1e-14);
                assert!((s.w - sign * TAU / period).abs() < 1e-14);
                assert!(((s.x - 1.0).hypot(s.y + 2.0) - r).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn paper_ellipse_matches_closed_form_speed_and_turn_rate() {
        let e = paper_ellipse(0.3, Direction::Ccw);
        for k in 0..200 {
            let t = k as f64 * 0.77;
            let u = OMEGA * t - 0.3;
            let (su, cu) = u.sin_cos();
            let q = 0.36 * su * su + 0.09 * cu * cu;
            let s = e.sample(t);
            assert!((s.x - 0.6 * cu).abs() < 1e-15);
            assert!((s.y - 0.3 * su).abs() < 1e-15);
            assert!((s.v - OMEGA * q.sqrt()).abs() < 1e-15);
            // (ẋÿ − ẍẏ)/v² = 0.18 Ω³ / (Ω² q).
            assert!((s.w - 0.18 * OMEGA / q).abs() < 1e-14);
        }
    }

    #[test]
    fn paper_ellipse_heading_starts_at_principal_atan2() {
        for phase in [0.0, 1.0, -2.5, 3.0, 10.0, -40.0] {
            for dir in [Direction::Ccw, Direction::Cw] {
                let e = paper_ellipse(phase, dir);
                let j = e.jets(0.0);
                let th = j.theta.value();
                assert_eq!(th, principal_atan2(j.y.d(1), j.x.d(1)));
                assert!(th > -PI && th <= PI);
            }
        }
    }

    #[test]
    fn ellipse_heading_is_continuous_over_many_revolutions_both_ways() {
        for (dir, sign) in [(Direction::Ccw, 1.0), (Direction::Cw, -1.0)] {
            let e = Ellipse::new([0.0, 0.0], 1.0, 0.2, 60.0, 2.0, dir, 0.4).expect("valid");
            assert!(max_heading_step_defect(&e, -130.0, 310.0, 40_000) < 1e-4);
            let (a, b) = (e.sample(5.0), e.sample(5.0 + 5.0 * 60.0));
            assert!((b.theta - a.theta - sign * 5.0 * TAU).abs() < 1e-9);
        }
    }

    #[test]
    fn ellipse_reference_satisfies_the_nonholonomic_constraint() {
        for dir in [Direction::Ccw, Direction::Cw] {
            let e = Ellipse::new([0.3, 0.1], 0.6, 0.3, 60.0, 0.5, dir, 0.9).expect("valid");
            assert!(rk4_retrace_gap(&e, 0.0, 60.0, 6000, 0.0) < 1e-9);
        }
    }

    #[test]
    fn lemniscate_matches_closed_form_speed_and_is_periodic_in_heading() {
        let (a, period) = (0.5, 40.0);
        let w = TAU / period;
        for dir in [Direction::Ccw, Direction::Cw] {
            let l = Lemniscate::new([0.0, 0.0], a, period, 0.2, dir, 0.0).expect("valid");
            let sign = if dir == Direction::Ccw { 1.0 } else { -1.0 };
            for k in 0..100 {
                let t = k as f64 * 0.91;
                let u = sign * w * t - 0.2;
                let s = l.sample(t);
                let (cu, c2u) = (u.cos(), (2.0 * u).cos());
                assert!((s.v - a * w * cu.hypot(c2u)).abs() < 1e-14);
                // ẋÿ − ẍẏ with x = a sin u, y = (a/2) sin 2u, u̇ = ±w.
                let (su, s2u) = (u.sin(), (2.0 * u).sin());
                let cross = sign * a * a * w.powi(3) * (-2.0 * cu * s2u + su * c2u);
                assert!((s.w - cross / (s.v * s.v)).abs() < 1e-12);
                let later = l.sample(t + 3.0 * period);
                assert!((later.theta - s.theta).abs() < 1e-9);
            }
            assert!(max_heading_step_defect(&l, -50.0, 250.0, 60_000) < 1e-4);
            assert!(rk4_retrace_gap(&l, 0.0, period, 8000, 0.0) < 1e-9);
        }
    }

    #[test]
    fn line_moves_at_constant_speed_without_turning() {
        let l = Line::new([1.0, 2.0], 4.0, 0.2).expect("valid");
        let s = l.sample(10.0);
        assert!((s.x - (1.0 + 2.0 * 4f64.cos())).abs() < 1e-14);
        assert!((s.y - (2.0 + 2.0 * 4f64.sin())).abs() < 1e-14);
        assert_eq!((s.theta, s.v, s.w), (4.0, 0.2, 0.0));
    }

    #[test]
    fn specs_build_the_matching_primitives() {
        let spec: ReferenceSpec =
            toml::from_str("type = \"ellipse\"\na = 0.6\nb = 0.3\nperiod = 60.0\nphase = 0.3\n")
                .expect("parses");
        let t = spec.build().expect("valid");
        let e = paper_ellipse(0.3, Direction::Ccw);
        assert_eq!(t.sample(12.3), e.sample(12.3));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn ellipse_heading_starts_principal_and_stays_continuous(
            a in 0.1f64..2.0, b in 0.1f64..2.0, period in 5.0f64..100.0,
            phase in -20.0f64..20.0, rotation in -10.0f64..10.0, cw in any::<bool>(),
        ) {
            let dir = if cw { Direction::Cw } else { Direction::Ccw };
            let e = Ellipse::new([0.0, 0.0], a, b, period, phase, dir, rotation)
                .expect("valid");
            let th0 = e.sample(0.0).theta;
            prop_assert!(th0 > -PI && th0 <= PI);
            // Step of period/2000 resolves the turn rate even for a/b = 20.
            prop_assert!(max_heading_step_defect(&e, 0.0, 3.0 * period, 6000) < 1e-2);
        }
    }
}
