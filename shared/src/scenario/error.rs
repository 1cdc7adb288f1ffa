//! Errors of reading a scenario file, each located at file:line:column and a field path.

use std::fmt;

/// Where an error is and what it concerns.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// The file name (or other origin) given to [`super::Scenario::parse`].
    pub origin: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column, in characters.
    pub col: usize,
    /// The field concerned, e.g. `agents[1].reference.period` (0-based file positions).
    pub path: String,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}",
            self.origin, self.line, self.col, self.path
        )
    }
}

/// Why a scenario could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{path}: cannot read scenario file: {source}")]
    Io {
        /// The path that was opened.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML, or a value of the wrong type, a missing or unknown field.
    #[error("{at}: {message}")]
    Syntax {
        /// Where.
        at: Location,
        /// What toml/serde reported.
        message: String,
    },
    /// Well-formed but out of range or inconsistent (a negative period, a duplicate id, …).
    #[error("{at}: {message}")]
    Invalid {
        /// Where.
        at: Location,
        /// What is wrong, with the offending value.
        message: String,
    },
    /// The reference module refused to build a trajectory from its description.
    #[error("{at}: {message}")]
    Reference {
        /// Where the trajectory is described.
        at: Location,
        /// The reference module's reason.
        message: String,
    },
}

impl ScenarioError {
    /// The location, for every error but I/O.
    pub fn location(&self) -> Option<&Location> {
        match self {
            ScenarioError::Io { .. } => None,
            ScenarioError::Syntax { at, .. }
            | ScenarioError::Invalid { at, .. }
            | ScenarioError::Reference { at, .. } => Some(at),
        }
    }
}
