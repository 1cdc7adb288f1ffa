//! Which fleet a subcommand talks to: the prefix, the run, and (without a scenario) what the
//! fleet runs.

use crate::error::MonitorError;
use formation::ipc::{self, FleetInfo, FleetSpec};
use formation::scenario::Scenario;
use std::time::Duration;

/// The run to use: the one named, else the only one running under `prefix`.
pub fn pick_run(prefix: &str, run: Option<&str>) -> Result<String, MonitorError> {
    if let Some(run) = run {
        return Ok(run.to_owned());
    }
    let runs = ipc::list_runs(prefix)?;
    match runs.as_slice() {
        [] => Err(MonitorError::NoFleet(format!(
            "no fleet is running (prefix {prefix:?})"
        ))),
        [one] => {
            tracing::info!("fleet {one:?} is the only one running (prefix {prefix:?})");
            Ok(one.clone())
        }
        many => Err(MonitorError::BadInput(format!(
            "{} fleets are running (prefix {prefix:?}): {}; choose one with --run",
            many.len(),
            many.join(", ")
        ))),
    }
}

/// The fleet to attach to: `run` (else the only one running under `prefix`) running `scenario`.
pub fn spec_for(
    prefix: &str,
    run: Option<&str>,
    scenario: &Scenario,
) -> Result<FleetSpec, MonitorError> {
    // launch.sh names every run uniquely, so the scenario's name rarely is the run's.
    let run = pick_run(prefix, run)?;
    let n = scenario.n();
    Ok(FleetSpec {
        prefix: prefix.to_owned(),
        run,
        n: u32::try_from(n).map_err(|_| MonitorError::BadInput(format!("{n} robots")))?,
        scenario_hash: scenario.hash(),
    })
}

/// Learns n and the scenario hash of `run` from one of its poses samples.
pub fn probe(prefix: &str, run: &str, timeout: Duration) -> Result<FleetInfo, MonitorError> {
    ipc::probe(prefix, run, timeout)?.ok_or_else(|| {
        MonitorError::NoFleet(format!(
            "fleet {run:?} (prefix {prefix:?}) did not answer within {:.1} s: \
             no plant publishes its poses",
            timeout.as_secs_f64()
        ))
    })
}
