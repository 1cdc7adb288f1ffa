//! The seam between scenario files and the reference module: builds trajectories and turns
//! [`ReferenceError`]'s field names into paths below the description's own location.

use crate::reference::{formation, ReferenceError, ReferenceSpec, Trajectory};
pub use crate::reference::{BreatheSpec, OffsetSpec};

/// Why a trajectory could not be built.
#[derive(Clone, Debug)]
pub(crate) struct BuildFailure {
    /// The offending field below the description, e.g. `segments[2].radius`, when known.
    pub field: Option<String>,
    /// The reason, without the field name.
    pub message: String,
}

impl From<ReferenceError> for BuildFailure {
    fn from(e: ReferenceError) -> Self {
        let (field, message) = match &e {
            ReferenceError::Invalid {
                field,
                requirement,
                got,
            } => (field, format!("must be {requirement}, got {got}")),
            ReferenceError::Empty { field } => (field, "must hold at least one element".into()),
        };
        // The reference module prefixes its fields with the primitive's kind
        // (`piecewise.segments[2].radius`); in a file the kind is the `type` key instead.
        let field = field.split_once('.').map(|(_, rest)| rest.to_owned());
        BuildFailure { field, message }
    }
}

pub(crate) fn build(spec: &ReferenceSpec) -> Result<Box<dyn Trajectory>, BuildFailure> {
    spec.build().map_err(BuildFailure::from)
}

pub(crate) fn build_formation(
    leader: &ReferenceSpec,
    offset: &OffsetSpec,
) -> Result<Box<dyn Trajectory>, BuildFailure> {
    formation(leader, offset).map_err(BuildFailure::from)
}
