//! Finding a fleet without its scenario: which runs exist under a prefix, and what one of them
//! runs (n, scenario hash), read from a live poses sample.
//!
//! Tools such as `formation-monitor perturb` know neither the run nor n beforehand, yet every
//! port of [`super::MonitorPorts`] must be opened with the fleet's own [`super::ServiceLimits`].
//! So these helpers open services with plain `open()`, which verifies the types but asks for no
//! limits, and therefore works for a fleet of any size.

use super::{
    boxed, config, init_iceoryx2_logging, iox_service_name, port_err, service_err, wait_err,
    Channel, IpcError, Service, ServiceKind,
};
use crate::msg::{PoseStateEntry, PosesHeader};
use iceoryx2::prelude::{CallbackProgression, NodeBuilder, NodeName};
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
use std::time::{Duration, Instant};

/// The prefix used when neither a flag nor `FORMATION_PREFIX` names one.
pub const DEFAULT_PREFIX: &str = "formation_";

/// The iceoryx2 prefix of this process's fleet: `FORMATION_PREFIX` if set and not empty, else
/// [`DEFAULT_PREFIX`]. Not validated here; [`config`] does that and names the bad value.
pub fn prefix_from_env() -> String {
    match std::env::var("FORMATION_PREFIX") {
        Ok(p) if !p.is_empty() => p,
        _ => DEFAULT_PREFIX.to_owned(),
    }
}

/// Names of the runs that currently have a poses service under `prefix`, sorted.
///
/// A service's static config outlives a crashed owner until someone cleans up dead nodes, so a
/// listed run is not proof of a live plant; [`probe`] is.
pub fn list_runs(prefix: &str) -> Result<Vec<String>, IpcError> {
    init_iceoryx2_logging();
    let cfg = config(prefix)?;
    let mut runs = Vec::new();
    <Service as iceoryx2::service::Service>::list(&cfg, |details| {
        let s = &details.static_details;
        if matches!(s.messaging_pattern(), MessagingPattern::PublishSubscribe(_)) {
            if let Some(run) = run_of_poses_service(s.name().as_str()) {
                runs.push(run.to_owned());
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::Io {
        op: "list services",
        service: format!("{prefix}*"),
        source: boxed(e),
    })?;
    runs.sort();
    runs.dedup();
    Ok(runs)
}

/// The run of a service named `formation/{run}/poses`, the inverse of [`super::service_name`].
fn run_of_poses_service(name: &str) -> Option<&str> {
    let run = name.strip_prefix("formation/")?.strip_suffix("/poses")?;
    (!run.is_empty() && !run.contains('/')).then_some(run)
}

/// What one poses sample says about a running fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetInfo {
    /// Number of robots.
    pub n: u32,
    /// Hash of the scenario the plant runs.
    pub scenario_hash: u64,
    /// Step of the sample.
    pub k: u64,
}

/// Waits up to `timeout` for one poses sample of `run` and reports the fleet's size and
/// scenario hash; `None` if the service does not exist or nothing arrived in time.
///
/// Opens its own short-lived node and drops it before returning, so a caller can then open
/// [`super::MonitorPorts`] within the fleet's node limit.
pub fn probe(prefix: &str, run: &str, timeout: Duration) -> Result<Option<FleetInfo>, IpcError> {
    init_iceoryx2_logging();
    let cfg = config(prefix)?;
    let node_err = |source| IpcError::Node {
        node: "probe".to_owned(),
        source,
    };
    let node = NodeBuilder::new()
        .name(&NodeName::new("probe").map_err(|e| node_err(boxed(e)))?)
        .config(&cfg)
        .create::<Service>()
        .map_err(|e| node_err(boxed(e)))?;
    let data = super::service_name(run, Channel::Poses, ServiceKind::Data);
    let event = super::service_name(run, Channel::Poses, ServiceKind::Event);
    // `open` fails when the service does not exist; that is "no such fleet", not an error.
    let Ok(poses) = node
        .service_builder(&iox_service_name(&data)?)
        .publish_subscribe::<[PoseStateEntry]>()
        .user_header::<PosesHeader>()
        .open()
    else {
        return Ok(None);
    };
    let sub = poses
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| port_err("subscriber", &data)(boxed(e)))?;
    let listener = node
        .service_builder(&iox_service_name(&event)?)
        .event()
        .open()
        .map_err(|e| service_err(&event)(boxed(e)))?
        .listener_builder()
        .create()
        .map_err(|e| port_err("listener", &event)(boxed(e)))?;
    let end = Instant::now() + timeout;
    loop {
        if let Some(sample) = sub
            .receive()
            .map_err(|e| super::io_err("receive", &data)(boxed(e)))?
        {
            let h = *sample.user_header();
            if h.n as usize == sample.payload().len() {
                return Ok(Some(FleetInfo {
                    n: h.n,
                    scenario_hash: h.scenario_hash,
                    k: h.k,
                }));
            }
            continue;
        }
        let Some(left) = end.checked_duration_since(Instant::now()) else {
            return Ok(None);
        };
        if left.is_zero() {
            return Ok(None);
        }
        // Short slices: the subscriber only connects to the plant's publisher on receive, so
        // the first sample after connecting may come without a wake-up of its own.
        super::timed_wait(&listener, |_| {}, left.min(Duration::from_millis(50)))
            .map_err(|e| wait_err(&event, e))?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_read_back_from_poses_service_names_only() {
        let name = super::super::service_name("r-1_x", Channel::Poses, ServiceKind::Data);
        assert_eq!(run_of_poses_service(&name), Some("r-1_x"));
        let event = super::super::service_name("r1", Channel::Poses, ServiceKind::Event);
        assert_eq!(run_of_poses_service(&event), None);
        let cmds = super::super::service_name("r1", Channel::Commands, ServiceKind::Data);
        assert_eq!(run_of_poses_service(&cmds), None);
        assert_eq!(run_of_poses_service("formation//poses"), None);
        assert_eq!(run_of_poses_service("other/r1/poses"), None);
    }
}
