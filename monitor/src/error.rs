//! The monitor's one error type; each variant knows its exit code.

use formation::app::{AppError, EXIT_BAD_INPUT};
use formation::ipc::IpcError;
use formation::record::RecordError;
use std::path::PathBuf;

/// Exit code for a run that failed: no fleet, a transport fault, an incomplete recording.
pub const EXIT_FAILED: i32 = 1;

/// Exit code of `perturb` when the plant refused the request (its reply names the reason).
pub const EXIT_REFUSED: i32 = 3;

/// Everything a subcommand can fail with.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    /// A flag's value is wrong; the message names the flag and the value (exit code 2).
    #[error("{0}")]
    BadInput(String),
    /// Loading or vetting the scenario failed (exit code 2).
    #[error(transparent)]
    App(#[from] AppError),
    /// The fleet runs another scenario than the one given (exit code 2).
    #[error(
        "fleet {run:?} runs another scenario file (hash {theirs:#018x}); {file} has hash {ours:#018x}"
    )]
    ForeignScenario {
        /// Run name.
        run: String,
        /// Hash seen on the wire.
        theirs: u64,
        /// The scenario file given to the monitor.
        file: String,
        /// Its hash.
        ours: u64,
    },
    /// The plant refused a perturb request; the message gives its reason (exit code 3).
    #[error("{0}")]
    Refused(String),
    /// No fleet to talk to (exit code 1).
    #[error("{0}")]
    NoFleet(String),
    /// The transport failed (exit code 1).
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Writing the run's record failed (exit code 1).
    #[error(transparent)]
    Record(#[from] RecordError),
    /// Writing run.mcap failed (exit code 1).
    #[error("{}: {source}", path.display())]
    Mcap {
        /// The file concerned.
        path: PathBuf,
        /// The mcap crate's reason.
        #[source]
        source: mcap::McapError,
    },
    /// A bug: a thread of the monitor panicked (exit code 1).
    #[error("internal error: {0}")]
    Internal(String),
    /// A file operation failed (exit code 1).
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl MonitorError {
    /// The process exit code for this error: 2 for wrong input, 1 for a failed run, 3 for a
    /// request the plant refused.
    pub fn exit_code(&self) -> i32 {
        match self {
            MonitorError::Refused(_) => EXIT_REFUSED,
            MonitorError::BadInput(_)
            | MonitorError::App(_)
            | MonitorError::ForeignScenario { .. } => EXIT_BAD_INPUT,
            // A run name or prefix that cannot name a service is the user's input.
            MonitorError::Ipc(IpcError::InvalidRunName { .. } | IpcError::InvalidPrefix { .. }) => {
                EXIT_BAD_INPUT
            }
            MonitorError::NoFleet(_)
            | MonitorError::Ipc(_)
            | MonitorError::Record(_)
            | MonitorError::Mcap { .. }
            | MonitorError::Internal(_)
            | MonitorError::Io { .. } => EXIT_FAILED,
        }
    }
}
