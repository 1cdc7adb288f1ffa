//! Serializable descriptions of reference trajectories, as written in scenario files.

use serde::{Deserialize, Serialize};

/// Direction of travel along a closed curve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Counter-clockwise (positive angular speed of the parameter).
    #[default]
    Ccw,
    /// Clockwise.
    Cw,
}

/// One piece of a [`ReferenceSpec::Piecewise`] path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum SegmentSpec {
    /// A straight segment of `length` m driven at `speed` m/s.
    Straight {
        /// Length, m (> 0).
        length: f64,
        /// Speed, m/s (> 0).
        speed: f64,
    },
    /// A circular arc of `radius` m turning by `angle` rad (positive: left) at `speed` m/s.
    Arc {
        /// Radius, m (> 0).
        radius: f64,
        /// Signed turning angle, rad (≠ 0).
        angle: f64,
        /// Speed, m/s (> 0).
        speed: f64,
    },
}

/// A reference trajectory primitive, as written in a scenario file.
///
/// Parameter u(t) = ±2π·t/period − phase (sign from `direction`) for the closed curves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceSpec {
    /// x = cx + a·cos u, y = cy + b·sin u, rotated by `rotation` about the centre.
    Ellipse {
        /// Centre [x, y], m.
        #[serde(default)]
        center: [f64; 2],
        /// Semi-axis along x (before rotation), m (> 0).
        a: f64,
        /// Semi-axis along y (before rotation), m (> 0).
        b: f64,
        /// Time of one revolution, s (> 0).
        period: f64,
        /// Phase φ subtracted from the parameter, rad.
        #[serde(default)]
        phase: f64,
        /// Direction of travel.
        #[serde(default)]
        direction: Direction,
        /// Rotation of the axes, rad.
        #[serde(default)]
        rotation: f64,
    },
    /// x = cx + r·cos u, y = cy + r·sin u.
    Circle {
        /// Centre [x, y], m.
        #[serde(default)]
        center: [f64; 2],
        /// Radius, m (> 0).
        radius: f64,
        /// Time of one revolution, s (> 0).
        period: f64,
        /// Phase φ subtracted from the parameter, rad.
        #[serde(default)]
        phase: f64,
        /// Direction of travel.
        #[serde(default)]
        direction: Direction,
    },
    /// Lemniscate of Gerono (figure-eight): x = cx + a·sin u, y = cy + a·sin u·cos u,
    /// rotated by `rotation`.
    Lemniscate {
        /// Centre [x, y], m.
        #[serde(default)]
        center: [f64; 2],
        /// Half-width, m (> 0).
        a: f64,
        /// Time of one full figure-eight, s (> 0).
        period: f64,
        /// Phase φ subtracted from the parameter, rad.
        #[serde(default)]
        phase: f64,
        /// Direction of travel.
        #[serde(default)]
        direction: Direction,
        /// Rotation of the figure, rad.
        #[serde(default)]
        rotation: f64,
    },
    /// A straight line from `start` along `heading` at constant `speed`.
    Line {
        /// Position at t = 0, m.
        start: [f64; 2],
        /// Direction of travel, rad.
        heading: f64,
        /// Speed, m/s (> 0).
        speed: f64,
    },
    /// Straight segments and arcs driven one after the other from `start` with initial
    /// `heading`; the sequence repeats from where it ends. ω_r jumps at the joints.
    Piecewise {
        /// Position at t = 0, m.
        start: [f64; 2],
        /// Heading at t = 0, rad.
        heading: f64,
        /// The pieces, in order (at least one).
        segments: Vec<SegmentSpec>,
    },
}

/// A periodic variation of a formation offset: amplitude·sin(2π·t/period + phase).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BreatheSpec {
    /// Amplitude [along, left] in the leader's frame, m.
    pub amplitude: [f64; 2],
    /// Period of the variation, s (> 0).
    pub period: f64,
    /// Phase at t = 0, rad.
    #[serde(default)]
    pub phase: f64,
}

/// An agent's place in a formation, in the virtual leader's frame (x along the leader's
/// heading θ_L, y to its left): d(t) = offset + amplitude·sin(2π·t/period + phase).
///
/// The agent's reference position is q_L + R(θ_L)·d(t).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetSpec {
    /// Base offset [along, left], m.
    pub offset: [f64; 2],
    /// Optional periodic variation of the offset (a platoon whose spacing breathes).
    #[serde(default)]
    pub breathe: Option<BreatheSpec>,
}
