//! Unicycle kinematics (6) and the exact sample-and-hold plant step.

use serde::{Deserialize, Serialize};

/// Pose p = [x y θ]ᵀ of (8): position in metres, heading in radians.
///
/// θ is continuous and never wrapped: the law is not 2π-periodic in θ_e.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// x in the world frame, m.
    pub x: f64,
    /// y in the world frame, m.
    pub y: f64,
    /// Heading relative to the world x axis, rad, continuous.
    pub theta: f64,
}

/// Linear and steering velocity (v, ω) of (6), held constant over one control period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Linear velocity v, m/s.
    pub v: f64,
    /// Steering velocity ω, rad/s.
    pub w: f64,
}

impl Pose {
    /// A pose from its three coordinates.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// True when every coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

impl Command {
    /// A command from (v, ω).
    pub const fn new(v: f64, w: f64) -> Self {
        Self { v, w }
    }

    /// True when both velocities are finite.
    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.w.is_finite()
    }
}

/// sin(x)/x, exact near 0 (Taylor series where the quotient loses digits).
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        // Remainder x⁴/120 < 1e-18: below f64 resolution relative to 1.
        let x2 = x * x;
        1.0 - x2 / 6.0
    } else {
        x.sin() / x
    }
}

/// Integrates (6) exactly over `h` seconds for a constant command.
///
/// The chord form `v h sinc(ωh/2)` along the mean heading is the closed-form arc and
/// degrades gracefully to the straight line as ω → 0, with no branch on |ω|.
pub fn step_exact(p: Pose, c: Command, h: f64) -> Pose {
    let dtheta = c.w * h;
    let chord = c.v * h * sinc(0.5 * dtheta);
    let mid = p.theta + 0.5 * dtheta;
    Pose {
        x: p.x + chord * mid.cos(),
        y: p.y + chord * mid.sin(),
        theta: p.theta + dtheta,
    }
}

/// A repositioning of one robot, like a hand moving an e-puck.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reposition {
    /// Move by an offset in the world frame (m, m, rad).
    By {
        /// Offset along x, m.
        dx: f64,
        /// Offset along y, m.
        dy: f64,
        /// Change of heading, rad.
        dtheta: f64,
    },
    /// Move to an absolute pose; its heading is taken as the equivalent angle nearest the
    /// robot's current continuous heading, so the robot does not spin a spurious turn.
    To {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
        /// Heading, rad (any representative).
        theta: f64,
    },
}

/// As a user writes it: `by dx = 0 m, dy = 0.15 m, dθ = 0 rad` or `to x = …, y = …, θ = …`.
impl std::fmt::Display for Reposition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Reposition::By { dx, dy, dtheta } => {
                write!(f, "by dx = {dx} m, dy = {dy} m, dθ = {dtheta} rad")
            }
            Reposition::To { x, y, theta } => {
                write!(f, "to x = {x} m, y = {y} m, θ = {theta} rad")
            }
        }
    }
}

impl Reposition {
    /// The pose after the repositioning of `p`.
    pub fn apply(&self, p: Pose) -> Pose {
        match *self {
            Reposition::By { dx, dy, dtheta } => Pose::new(p.x + dx, p.y + dy, p.theta + dtheta),
            Reposition::To { x, y, theta } => {
                Pose::new(x, y, nearest_equivalent_angle(theta, p.theta))
            }
        }
    }

    /// True when every number in it is finite.
    pub fn is_finite(&self) -> bool {
        match *self {
            Reposition::By { dx, dy, dtheta } => {
                dx.is_finite() && dy.is_finite() && dtheta.is_finite()
            }
            Reposition::To { x, y, theta } => x.is_finite() && y.is_finite() && theta.is_finite(),
        }
    }
}

/// Actuator limits of (23), per robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// v_max, m/s (> 0).
    pub v_max: f64,
    /// ω_max, rad/s (> 0).
    pub w_max: f64,
}

/// Which parts of a command the actuator clamp changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Clamped {
    /// |v| exceeded v_max.
    pub v: bool,
    /// |ω| exceeded ω_max.
    pub w: bool,
}

/// Actuator saturation: clamps v to [−v_max, v_max] and ω to [−ω_max, ω_max].
pub fn clamp(c: Command, lim: &Limits) -> (Command, Clamped) {
    let v = c.v.clamp(-lim.v_max, lim.v_max);
    let w = c.w.clamp(-lim.w_max, lim.w_max);
    (
        Command { v, w },
        Clamped {
            v: v != c.v,
            w: w != c.w,
        },
    )
}

/// The equivalent angle of `target` (mod 2π) nearest to the continuous heading `current`.
pub fn nearest_equivalent_angle(target: f64, current: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    target + tau * ((current - target) / tau).round()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn euler(p: Pose, c: Command, h: f64, n: usize) -> Pose {
        let dt = h / n as f64;
        let mut q = p;
        for _ in 0..n {
            // Midpoint rule: second order, so 1e5 substeps reach ~1e-12.
            let mid = q.theta + 0.5 * c.w * dt;
            q.x += c.v * dt * mid.cos();
            q.y += c.v * dt * mid.sin();
            q.theta += c.w * dt;
        }
        q
    }

    #[test]
    fn exact_step_matches_a_fine_numerical_integration() {
        let p = Pose::new(0.3, -0.2, 5.0);
        for &(v, w) in &[
            (0.1, 1.7),
            (-0.05, -0.8),
            (0.1, 1e-9),
            (0.08, 0.0),
            (0.0, 1.0),
        ] {
            let c = Command::new(v, w);
            let a = step_exact(p, c, 0.5);
            let b = euler(p, c, 0.5, 100_000);
            assert!((a.x - b.x).abs() < 1e-10, "x for {c:?}");
            assert!((a.y - b.y).abs() < 1e-10, "y for {c:?}");
            assert!((a.theta - b.theta).abs() < 1e-9, "theta for {c:?}");
        }
    }

    #[test]
    fn heading_is_never_wrapped() {
        let mut p = Pose::new(0.0, 0.0, 0.0);
        for _ in 0..1000 {
            p = step_exact(p, Command::new(0.1, 1.0), 0.1);
        }
        assert!((p.theta - 100.0).abs() < 1e-9);
    }

    #[test]
    fn sinc_is_continuous_at_the_series_switch() {
        let x: f64 = 0.999_999e-4;
        assert!((sinc(x) - x.sin() / x).abs() < 1e-15);
        assert_eq!(sinc(0.0), 1.0);
    }

    #[test]
    fn clamp_reports_what_it_changed() {
        let lim = Limits {
            v_max: 0.1,
            w_max: 1.7,
        };
        let (c, k) = clamp(Command::new(0.2, -2.0), &lim);
        assert_eq!(c, Command::new(0.1, -1.7));
        assert_eq!(k, Clamped { v: true, w: true });
        let (_, k) = clamp(Command::new(0.05, 1.0), &lim);
        assert_eq!(k, Clamped::default());
    }

    #[test]
    fn nearest_equivalent_angle_stays_near_the_current_heading() {
        let a = nearest_equivalent_angle(0.1, 12.0);
        assert!((a - (0.1 + 2.0 * std::f64::consts::TAU)).abs() < 1e-12);
        assert!((a - 12.0).abs() <= std::f64::consts::PI);
    }
}
