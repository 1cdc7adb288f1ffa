//! The seam between scenario files and the reference module.
//!
//! TEMPORARY: the reference branch has not landed yet; these stand-ins mirror its announced
//! serde shape and are replaced by re-exports when it is merged.

use serde::Deserialize;

use crate::reference::{ReferenceSpec, Trajectory};

/// Stand-in for `reference::spec::BreatheSpec`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BreatheSpec {
    /// Amplitude [along, left], m.
    pub amplitude: [f64; 2],
    /// Period, s.
    pub period: f64,
    /// Phase, rad.
    #[serde(default)]
    pub phase: f64,
}

/// Stand-in for `reference::spec::OffsetSpec`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetSpec {
    /// Base offset [along, left], m.
    pub offset: [f64; 2],
    /// Optional periodic variation.
    #[serde(default)]
    pub breathe: Option<BreatheSpec>,
}

/// Why a trajectory could not be built.
#[derive(Clone, Debug)]
pub struct BuildFailure {
    /// The offending field below the description, e.g. `segments[2].radius`, when known.
    pub field: Option<String>,
    /// The reason.
    pub message: String,
}

pub(crate) fn build(_spec: &ReferenceSpec) -> Result<Box<dyn Trajectory>, BuildFailure> {
    Err(BuildFailure {
        field: None,
        message: "reference module not merged yet".into(),
    })
}

pub(crate) fn build_formation(
    _leader: &ReferenceSpec,
    _offset: &OffsetSpec,
) -> Result<Box<dyn Trajectory>, BuildFailure> {
    Err(BuildFailure {
        field: None,
        message: "reference module not merged yet".into(),
    })
}
