//! `formation-study`: many in-process runs of the formation law with parameters varied, run in
//! parallel, measured into one table, a Markdown summary and figures.
//!
//! A study is a TOML file ([`spec`]) naming a base scenario, the parameters to vary
//! ([`param`]) and optional seeded random starts; [`expand`] turns it into runs, [`metrics`]
//! runs one (the same `formation::sim` step as every other mode), [`execute`] runs them all on
//! a rayon pool, and [`output`] and [`figures`] write the results.

pub mod expand;
pub mod figures;
pub mod metrics;
pub mod output;
pub mod param;
pub mod spec;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use rayon::prelude::*;

pub use expand::{Prepared, RunSpec};
pub use metrics::RunResult;
pub use spec::Study;

/// What can go wrong with a study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// An input file (the study, its scenario) could not be read.
    #[error("{}: cannot read", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// An output file could not be written.
    #[error("{}: cannot write", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML or not the study format.
    #[error("{origin}: {message}")]
    Syntax {
        /// The file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// Well-formed but wrong.
    #[error("{origin}: {field}: {message}")]
    Invalid {
        /// The study file.
        origin: String,
        /// The field, e.g. `axes[0].range.count`.
        field: String,
        /// What is wrong, with the value.
        message: String,
    },
    /// The scenario of one run is invalid (a varied value out of its range).
    #[error("run {run} ({values}): {source}")]
    Scenario {
        /// The run.
        run: usize,
        /// Its axis values.
        values: String,
        /// The scenario's error.
        #[source]
        source: Box<formation::scenario::ScenarioError>,
    },
    /// Writing a figure failed.
    #[error("{0}")]
    Record(#[from] formation::record::RecordError),
    /// The thread pool could not be built.
    #[error("thread pool: {0}")]
    Pool(String),
}

impl StudyError {
    /// 2 for input that is wrong (the study or a run's scenario), 1 for a failed run or write.
    pub fn exit_code(&self) -> i32 {
        match self {
            StudyError::Read { .. }
            | StudyError::Syntax { .. }
            | StudyError::Invalid { .. }
            | StudyError::Scenario { .. } => formation::app::EXIT_BAD_INPUT,
            StudyError::Io { .. } | StudyError::Record(_) | StudyError::Pool(_) => 1,
        }
    }
}

/// Every run of a study, measured, with how long it took.
#[derive(Debug)]
pub struct Outcome {
    /// The results, in run order.
    pub results: Vec<RunResult>,
    /// Wall time of all runs (after preparing them), s.
    pub elapsed: Duration,
    /// Threads used.
    pub threads: usize,
}

impl Outcome {
    /// Runs per second of wall time.
    pub fn runs_per_s(&self) -> f64 {
        self.results.len() as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// Builds every run's scenario (a bad value is reported before anything runs).
pub fn prepare_all(study: &Study) -> Result<Vec<Prepared>, StudyError> {
    study.runs().iter().map(|r| study.prepare(r)).collect()
}

/// Runs `prepared` on `threads` threads (0: one per core); `tick` is called after each run
/// (from the worker threads). Results are in run order whatever the thread count.
pub fn execute(
    study: &Study,
    prepared: &[Prepared],
    threads: usize,
    tick: &(dyn Fn() + Sync),
) -> Result<Outcome, StudyError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| StudyError::Pool(e.to_string()))?;
    let started = Instant::now();
    let results = pool.install(|| {
        prepared
            .par_iter()
            .map(|p| {
                let r = metrics::run(p, study.tolerance);
                tick();
                r
            })
            .collect::<Result<Vec<_>, _>>()
    })?;
    Ok(Outcome {
        results,
        elapsed: started.elapsed(),
        threads: pool.current_num_threads(),
    })
}
