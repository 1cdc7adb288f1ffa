//! What a run records: one row per step, as written to run.csv and drawn in the plots.

pub mod csv;
pub mod errors;
#[cfg(feature = "record")]
pub mod output;
#[cfg(feature = "record")]
pub mod plot;
pub mod safety;
pub mod summary;

use std::path::PathBuf;

use crate::kinematics::{Command, Pose};
use crate::reference::RefSample;

pub use csv::{read_csv, CsvWriter};
pub use safety::{SafetyReport, SafetySpec};
pub use summary::Summary;

/// Everything recorded at step k: the pose after the disturbance at t_k, the command computed
/// from it (after the clamp) and the references at t_k. Agents in id order 1..=n.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRow {
    /// Step index k.
    pub k: u64,
    /// t_k = k·h, s.
    pub t: f64,
    /// Poses p_i(t_k).
    pub poses: Vec<Pose>,
    /// Commands held on [t_k, t_{k+1}), after the actuator clamp.
    pub commands: Vec<Command>,
    /// References p_r,i(t_k) with v_r, ω_r.
    pub refs: Vec<RefSample>,
}

/// A disturbance as it was applied, for marking in plots and the summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AppliedDisturbance {
    /// Time it was applied, s.
    pub t: f64,
    /// Agent id (1-based).
    pub agent: usize,
}

/// What can go wrong writing, reading or drawing a run record.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A run.csv line could not be parsed.
    #[error("{}:{line}: {msg}", path.display())]
    Csv {
        /// The file concerned.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: usize,
        /// What is wrong with the line.
        msg: String,
    },
    /// Drawing a plot failed.
    #[error("plot {}: {msg}", path.display())]
    Plot {
        /// The image being drawn.
        path: PathBuf,
        /// The plotting backend's message.
        msg: String,
    },
}
