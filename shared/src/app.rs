//! What every binary of the fleet does before its loop: logging, loading and vetting the
//! scenario, and mapping failures to exit codes (2: the input is wrong; 1: the run failed).

use std::path::Path;

use crate::scenario::{Scenario, ScenarioError};
use crate::sim::{FleetModel, PlantState};
use crate::validate::{self, Report};

/// Exit code for input that is wrong: a malformed scenario, a refused assumption, a bad flag.
pub const EXIT_BAD_INPUT: i32 = 2;

/// An error that carries its exit code.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// The user's input is wrong (exit code 2).
    #[error("{0}")]
    BadInput(String),
    /// The scenario file could not be read or is invalid (exit code 2).
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
}

impl AppError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> i32 {
        EXIT_BAD_INPUT
    }
}

/// Logs through `tracing` to stderr; `FORMATION_LOG` (or `RUST_LOG`) sets the filter, default
/// `info`. iceoryx2's own logger is quietened unless `IOX2_LOG_LEVEL` says otherwise.
pub fn init_logging() {
    init_logging_with_default("info");
}

/// [`init_logging`] with another filter when neither `FORMATION_LOG` nor `RUST_LOG` is set,
/// e.g. `info,zenoh=warn` for a process whose libraries log their own chatter at `info`.
pub fn init_logging_with_default(default_filter: &str) {
    let filter = std::env::var("FORMATION_LOG")
        .or_else(|_| std::env::var("RUST_LOG"))
        .unwrap_or_else(|_| default_filter.into());
    use std::io::IsTerminal;
    // No timestamps: these are command-line tools; launch.sh prefixes each process's name.
    // A closed stderr (the terminal or the pipe's reader gone, e.g. after Ctrl-C) must not
    // stop a process that is writing its run record: tracing-subscriber would report the
    // failed write with eprintln!, which panics on that same closed stderr.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .without_time()
        .log_internal_errors(false)
        .try_init();
    crate::ipc::init_iceoryx2_logging();
}

/// Writes `text` and a newline to stdout, ignoring a closed stdout (`println!` would panic):
/// a process whose reader has gone still finishes its run and its files.
pub fn print_line(text: impl std::fmt::Display) {
    use std::io::Write;
    let _ = writeln!(std::io::stdout(), "{text}");
}

/// Writes `text` to stdout as it is (no newline), ignoring a closed stdout.
pub fn print_text(text: impl std::fmt::Display) {
    use std::io::Write;
    let mut out = std::io::stdout();
    let _ = write!(out, "{text}").and_then(|()| out.flush());
}

/// Writes `text` and a newline to stderr, ignoring a closed stderr (`eprintln!` would panic).
pub fn eprint_line(text: impl std::fmt::Display) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{text}");
}

/// `s` seconds as a duration, refused (naming `flag`) unless positive and finite.
pub fn positive_seconds(flag: &str, s: f64) -> Result<std::time::Duration, AppError> {
    std::time::Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| {
            AppError::BadInput(format!("{flag} {s}: must be a positive number of seconds"))
        })
}

/// The iceoryx2 prefix: the flag if given, else [`crate::ipc::prefix_from_env`].
pub fn prefix(flag: Option<&str>) -> String {
    flag.filter(|p| !p.is_empty())
        .map_or_else(crate::ipc::prefix_from_env, str::to_owned)
}

/// A loaded scenario with its model and initial plant state.
#[derive(Debug)]
pub struct Loaded {
    /// The scenario as parsed.
    pub scenario: Scenario,
    /// References, gains and limits.
    pub model: FleetModel,
    /// The robots at t = 0.
    pub plant: PlantState,
}

/// Loads `path` and builds its model.
pub fn load(path: &Path) -> Result<Loaded, AppError> {
    let scenario = Scenario::load(path)?;
    let (model, plant) = FleetModel::from_scenario(&scenario)?;
    Ok(Loaded {
        scenario,
        model,
        plant,
    })
}

/// Checks Theorem 1's assumptions, logs the report, and refuses a scenario that breaks one
/// unless `allow_violations` is set. The log is the failures and a one-line verdict, or with
/// `verbose` every assumption with every agent's figures.
pub fn vet(loaded: &Loaded, allow_violations: bool, verbose: bool) -> Result<Report, AppError> {
    let report = validate::check(&loaded.scenario, &loaded.model.trajectories);
    let text = if verbose {
        report.to_string()
    } else {
        report.brief()
    };
    for line in text.lines() {
        tracing::info!("{line}");
    }
    let errors = report.errors().count();
    if errors > 0 {
        if allow_violations {
            tracing::warn!(
                "{errors} assumption(s) of Theorem 1 fail; running anyway (--allow-violations)"
            );
        } else {
            return Err(AppError::BadInput(format!(
                "{}: {errors} assumption(s) of Theorem 1 fail (listed above); refusing to run. \
                 Pass --allow-violations to run it anyway.",
                loaded.scenario.origin()
            )));
        }
    }
    Ok(report)
}

/// The identity of fleet `run` (default: the scenario's name) of `loaded` under the prefix of
/// `prefix` (see [`prefix`]): what the plant and every agent must agree on.
///
/// A run name (given, or the scenario's name) that cannot be part of a service name is bad
/// input, named with the flag (or the file) it came from.
pub fn fleet_spec(
    loaded: &Loaded,
    run: Option<&str>,
    prefix_flag: Option<&str>,
) -> Result<crate::ipc::FleetSpec, AppError> {
    let name = run.map_or_else(|| loaded.scenario.name.clone(), str::to_owned);
    if !crate::ipc::valid_token(&name) {
        let rule = "a run name is 1..=64 characters of [A-Za-z0-9_-]";
        return Err(AppError::BadInput(match run {
            Some(r) => format!("--run {r:?}: {rule}"),
            None => format!(
                "{}: the scenario's name {name:?} (its `name` key or file name) is not a valid \
                 run name ({rule}); pass --run NAME or rename the scenario",
                loaded.scenario.origin()
            ),
        }));
    }
    let prefix = prefix(prefix_flag);
    if !crate::ipc::valid_token(&prefix) {
        return Err(AppError::BadInput(format!(
            "--prefix / FORMATION_PREFIX {prefix:?}: 1..=64 characters of [A-Za-z0-9_-]"
        )));
    }
    Ok(crate::ipc::FleetSpec {
        prefix,
        run: name,
        // More than u32::MAX robots is refused by the ipc layer's own fleet-size check.
        n: u32::try_from(loaded.model.n()).unwrap_or(u32::MAX),
        scenario_hash: loaded.scenario.hash(),
    })
}
