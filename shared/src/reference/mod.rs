//! Reference trajectories p_r(t) of (9), with v_r and ω_r from (10) computed from exact
//! derivatives.
//!
//! Every primitive is evaluated through [`Jet`]s: the position x_r(t), y_r(t) carries its
//! first three time derivatives, so (10) uses exact ẋ, ẏ, ẍ, ÿ and the formation form
//! ([`Formation`]) gets the leader's ω_L and ω̇_L exactly. θ_r is continuous in t and never
//! wrapped, because the control law is not 2π-periodic in θ_e.

mod curves;
mod formation;
mod piecewise;
pub mod spec;

pub use curves::{Ellipse, Lemniscate, Line};
pub use formation::{formation, Formation};
pub use piecewise::Piecewise;
pub use spec::{BreatheSpec, Direction, OffsetSpec, ReferenceSpec, SegmentSpec};

use crate::jet::Jet;
use std::f64::consts::{PI, TAU};

/// The reference of one agent at one instant: pose (9) and the velocities (10) inducing it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefSample {
    /// x_r, m.
    pub x: f64,
    /// y_r, m.
    pub y: f64,
    /// θ_r, rad, continuous in t.
    pub theta: f64,
    /// v_r (10), m/s.
    pub v: f64,
    /// ω_r (10), rad/s.
    pub w: f64,
}

/// A reference trajectory: a pure function of time.
pub trait Trajectory: Send + Sync + std::fmt::Debug {
    /// The reference at time `t` (s).
    fn sample(&self, t: f64) -> RefSample;

    /// Only q_r(t) = [x_r, y_r], bit for bit the `x`, `y` of [`Self::sample`]: all an agent
    /// needs of its peers' references (e_j in (25), (26)), without their derivatives.
    fn position(&self, t: f64) -> [f64; 2] {
        let s = self.sample(t);
        [s.x, s.y]
    }

    /// For an agent of a [`Formation`]: the heading θ_r is lifted onto (the virtual leader's
    /// θ_L, moved by whole turns to θ_r's window at t = 0). The lift is defined while
    /// |θ_r − guide| < π, which validation checks. `None` for every other reference.
    fn leader_heading(&self, _t: f64) -> Option<f64> {
        None
    }
}

/// The pose (9) of a reference as jets in t.
///
/// For the primitives, `x` and `y` are exact to order 3 and `theta` at least to order 2
/// (it comes from the velocity); θ̇ = ω_r, θ̈ = ω̇_r.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseJets {
    /// x_r(t), m.
    pub x: Jet,
    /// y_r(t), m.
    pub y: Jet,
    /// θ_r(t), rad, continuous (not wrapped).
    pub theta: Jet,
}

impl PoseJets {
    /// The sample: v_r = √(ẋ² + ẏ²) and ω_r = θ̇_r, which equals (ẋÿ − ẍẏ)/v_r² (10).
    pub fn sample(&self) -> RefSample {
        RefSample {
            x: self.x.value(),
            y: self.y.value(),
            theta: self.theta.value(),
            v: self.x.d(1).hypot(self.y.d(1)),
            w: self.theta.d(1),
        }
    }
}

/// A primitive trajectory whose pose is available as jets, so it can lead a [`Formation`].
pub trait JetTrajectory: Trajectory {
    /// The pose (9) at time `t` (s) with its time derivatives.
    fn jets(&self, t: f64) -> PoseJets;
}

/// Why a [`ReferenceSpec`] or [`OffsetSpec`] cannot be built into a trajectory.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    /// A numeric field violates its precondition.
    #[error("{field} must be {requirement}, got {got}")]
    Invalid {
        /// Path of the field, e.g. `piecewise.segments[2].radius`.
        field: String,
        /// The violated requirement, e.g. `> 0`.
        requirement: &'static str,
        /// The offending value.
        got: f64,
    },
    /// A list that must not be empty is empty.
    #[error("{field} must hold at least one element")]
    Empty {
        /// Path of the field, e.g. `piecewise.segments`.
        field: String,
    },
}

/// `value` if finite.
pub(crate) fn finite(field: impl Into<String>, value: f64) -> Result<f64, ReferenceError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ReferenceError::Invalid {
            field: field.into(),
            requirement: "finite",
            got: value,
        })
    }
}

/// `value` if finite and > 0.
pub(crate) fn positive(field: impl Into<String>, value: f64) -> Result<f64, ReferenceError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ReferenceError::Invalid {
            field: field.into(),
            requirement: "> 0",
            got: value,
        })
    }
}

/// `angle` wrapped into (−π, π].
pub fn wrap_pi(angle: f64) -> f64 {
    let w = PI - (PI - angle).rem_euclid(TAU);
    // rem_euclid can return TAU itself for tiny negative inputs.
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// atan2(y, x) in (−π, π] (atan2 itself returns −π for y = −0).
pub fn principal_atan2(y: f64, x: f64) -> f64 {
    let a = y.atan2(x);
    if a <= -PI {
        PI
    } else {
        a
    }
}

/// The whole number of turns k such that `angle` + 2πk is nearest to `guide`.
///
/// Lifting atan2 onto a continuous guide whose distance to the true heading stays below π
/// gives a continuous heading without any state, so sampling at any t is exact and cheap.
/// Counting turns (instead of adding a wrapped difference to the guide) keeps the lifted
/// angle bit-identical to atan2 when k = 0.
pub fn turns_to(angle: f64, guide: f64) -> f64 {
    ((guide - angle) / TAU).round()
}

/// The angle equivalent to `angle` (mod 2π) nearest to `guide`.
pub fn nearest_turn(angle: f64, guide: f64) -> f64 {
    angle + TAU * turns_to(angle, guide)
}

impl ReferenceSpec {
    /// The trajectory described by this spec, with jets available (usable as a leader).
    ///
    /// Specs are validated elsewhere too; this still checks every precondition documented
    /// in [`ReferenceSpec`] so that a degenerate spec fails here instead of producing NaN
    /// or an endless search.
    pub fn build_jets(&self) -> Result<Box<dyn JetTrajectory>, ReferenceError> {
        Ok(match self {
            ReferenceSpec::Ellipse {
                center,
                a,
                b,
                period,
                phase,
                direction,
                rotation,
            } => Box::new(Ellipse::new(
                *center, *a, *b, *period, *phase, *direction, *rotation,
            )?),
            ReferenceSpec::Circle {
                center,
                radius,
                period,
                phase,
                direction,
            } => Box::new(Ellipse::circle(
                *center, *radius, *period, *phase, *direction,
            )?),
            ReferenceSpec::Lemniscate {
                center,
                a,
                period,
                phase,
                direction,
                rotation,
            } => Box::new(Lemniscate::new(
                *center, *a, *period, *phase, *direction, *rotation,
            )?),
            ReferenceSpec::Line {
                start,
                heading,
                speed,
            } => Box::new(Line::new(*start, *heading, *speed)?),
            ReferenceSpec::Piecewise {
                start,
                heading,
                segments,
            } => Box::new(Piecewise::new(*start, *heading, segments)?),
        })
    }

    /// The trajectory described by this spec.
    pub fn build(&self) -> Result<Box<dyn Trajectory>, ReferenceError> {
        Ok(self.build_jets()?)
    }
}

/// Helpers shared by the tests of the reference modules.
#[cfg(test)]
pub(crate) mod testutil {
    use super::*;

    /// Integrates the unicycle (6) driven by the reference's own (v_r, ω_r) with RK4 from
    /// the reference's pose at `t0`, and returns the largest position gap to the reference.
    ///
    /// A trajectory whose (v_r, ω_r, θ_r) are consistent satisfies the nonholonomic
    /// constraint, so the integrated pose must retrace it.
    ///
    /// `end_nudge` moves the last RK4 stage of each step that much earlier, so a step ending
    /// on a jump of ω_r reads the left limit (0 for smooth references).
    pub fn rk4_retrace_gap(
        traj: &dyn Trajectory,
        t0: f64,
        t1: f64,
        steps: usize,
        end_nudge: f64,
    ) -> f64 {
        let s0 = traj.sample(t0);
        let mut p = [s0.x, s0.y, s0.theta];
        let h = (t1 - t0) / steps as f64;
        let f = |t: f64, p: [f64; 3]| {
            let s = traj.sample(t);
            [s.v * p[2].cos(), s.v * p[2].sin(), s.w]
        };
        let mut gap: f64 = 0.0;
        for k in 0..steps {
            let t = t0 + k as f64 * h;
            let add = |p: [f64; 3], d: [f64; 3], c: f64| {
                [p[0] + c * d[0], p[1] + c * d[1], p[2] + c * d[2]]
            };
            let k1 = f(t, p);
            let k2 = f(t + h / 2.0, add(p, k1, h / 2.0));
            let k3 = f(t + h / 2.0, add(p, k2, h / 2.0));
            let k4 = f(t + h - end_nudge, add(p, k3, h));
            for i in 0..3 {
                p[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            let s = traj.sample(t + h);
            gap = gap
                .max((p[0] - s.x).hypot(p[1] - s.y))
                .max((p[2] - s.theta).abs());
        }
        gap
    }

    /// Largest |θ(t+dt) − θ(t) − ω(t)·dt| over [t0, t1]: a wrap would show up as ≈ 2π.
    pub fn max_heading_step_defect(traj: &dyn Trajectory, t0: f64, t1: f64, n: usize) -> f64 {
        let dt = (t1 - t0) / n as f64;
        let mut prev = traj.sample(t0);
        let mut worst: f64 = 0.0;
        for k in 1..=n {
            let s = traj.sample(t0 + k as f64 * dt);
            worst = worst.max((s.theta - prev.theta - 0.5 * (s.w + prev.w) * dt).abs());
            prev = s;
        }
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_pi_lands_in_the_half_open_interval() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_pi(-0.3) + 0.3).abs() < 1e-15);
    }

    #[test]
    fn nearest_turn_moves_by_whole_turns_only() {
        let a = nearest_turn(0.1, 20.0);
        assert!((a - 20.0).abs() <= PI);
        assert_eq!(turns_to(0.1, 20.0), 3.0);
        assert_eq!(nearest_turn(0.1, 0.5), 0.1);
    }

    #[test]
    fn principal_atan2_never_returns_minus_pi() {
        assert_eq!(principal_atan2(-0.0, -1.0), PI);
        assert_eq!(principal_atan2(0.0, -1.0), PI);
    }

    #[test]
    fn zero_radius_arc_is_rejected_naming_the_field() {
        let spec = ReferenceSpec::Piecewise {
            start: [0.0, 0.0],
            heading: 0.0,
            segments: vec![
                SegmentSpec::Straight {
                    length: 1.0,
                    speed: 0.1,
                },
                SegmentSpec::Straight {
                    length: 1.0,
                    speed: 0.1,
                },
                SegmentSpec::Arc {
                    radius: 0.0,
                    angle: 1.0,
                    speed: 0.1,
                },
            ],
        };
        let err = spec.build().map(|_| ()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "piecewise.segments[2].radius must be > 0, got 0"
        );
    }

    #[test]
    fn empty_piecewise_is_rejected_instead_of_looping() {
        let spec = ReferenceSpec::Piecewise {
            start: [0.0, 0.0],
            heading: 0.0,
            segments: vec![],
        };
        assert_eq!(
            spec.build().map(|_| ()).unwrap_err(),
            ReferenceError::Empty {
                field: "piecewise.segments".into()
            }
        );
    }

    #[test]
    fn non_positive_period_is_rejected() {
        let spec = ReferenceSpec::Circle {
            center: [0.0, 0.0],
            radius: 1.0,
            period: 0.0,
            phase: 0.0,
            direction: Direction::Ccw,
        };
        assert_eq!(
            spec.build().map(|_| ()).unwrap_err().to_string(),
            "circle.period must be > 0, got 0"
        );
    }
}
