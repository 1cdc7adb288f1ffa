//! Reference trajectories p_r(t) of (9), with v_r and ω_r from (10) computed from exact
//! derivatives.

pub mod spec;

pub use spec::{Direction, ReferenceSpec, SegmentSpec};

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
}
