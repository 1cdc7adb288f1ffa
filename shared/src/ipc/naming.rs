//! How the fleet names things: its channels and their services, the node of a role, the
//! characters a run name or prefix may use, robot numbers for people, and [`FleetSpec`], the
//! identity of one run.

use super::{boxed, IpcError, MAX_FLEET};
use iceoryx2::prelude::ServiceName;

/// The data channels of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// Plant → agents, monitor: all poses of step k.
    Poses,
    /// Agents → plant, monitor: one command per agent per step.
    Commands,
    /// Monitor → plant: disturbance requests.
    Perturb,
    /// Plant → the requesting client: the answer to each disturbance request.
    PerturbReply,
    /// Plant → monitor: the plant's record of step k.
    Telemetry,
    /// Recorders → plant: how far each recorder has got (lockstep back-pressure).
    Progress,
}

impl Channel {
    /// All channels, for tools that list or clean a run.
    pub const ALL: [Channel; 6] = [
        Channel::Poses,
        Channel::Commands,
        Channel::Perturb,
        Channel::PerturbReply,
        Channel::Telemetry,
        Channel::Progress,
    ];

    /// The channels `formation-bridge` carries between hosts. A recorder's progress stays on
    /// its host: the plant holds back only for recorders it can see; perturb replies are not
    /// carried (a client on another host than the plant gets none).
    pub const BRIDGED: [Channel; 4] = [
        Channel::Poses,
        Channel::Commands,
        Channel::Perturb,
        Channel::Telemetry,
    ];

    /// The channel's name in service names: `poses`, `commands`, `perturb`, `perturb_reply`,
    /// `telemetry`, `progress`.
    pub fn as_str(self) -> &'static str {
        match self {
            Channel::Poses => "poses",
            Channel::Commands => "commands",
            Channel::Perturb => "perturb",
            Channel::PerturbReply => "perturb_reply",
            Channel::Telemetry => "telemetry",
            Channel::Progress => "progress",
        }
    }
}

/// Which of a channel's two services.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ServiceKind {
    /// The publish-subscribe service carrying the samples.
    Data,
    /// The event service that wakes receivers after a publish.
    Event,
}

/// The one place service names are built: `formation/{run}/{channel}` for data and
/// `formation/{run}/{channel}.event` for the paired event service.
pub fn service_name(run: &str, channel: Channel, kind: ServiceKind) -> String {
    let suffix = match kind {
        ServiceKind::Data => "",
        ServiceKind::Event => ".event",
    };
    format!("formation/{run}/{}{suffix}", channel.as_str())
}

pub(crate) fn valid_token(s: &str) -> bool {
    (1..=64).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Identity of one run, shared by every process of the fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetSpec {
    /// iceoryx2 prefix (see [`config`](super::config)).
    pub prefix: String,
    /// Run name (see [`service_name`]).
    pub run: String,
    /// Number of robots.
    pub n: u32,
    /// Hash of the scenario; samples carrying another hash are rejected.
    pub scenario_hash: u64,
}

impl FleetSpec {
    pub(super) fn validate(&self) -> Result<(), IpcError> {
        if !valid_token(&self.run) {
            return Err(IpcError::InvalidRunName {
                run: self.run.clone(),
            });
        }
        if self.n == 0 || self.n > MAX_FLEET {
            return Err(IpcError::InvalidFleetSize {
                n: self.n,
                max: MAX_FLEET,
            });
        }
        Ok(())
    }

    pub(super) fn name(&self, channel: Channel, kind: ServiceKind) -> String {
        service_name(&self.run, channel, kind)
    }
}

/// The iceoryx2 node name of a role in a run: `{run}/{role}`, e.g. `ellipse-1/agent-2`.
///
/// The run is part of the name because nodes are listed per prefix, and two runs may share
/// one prefix: only a node of the same run holds the same role.
pub fn node_name(run: &str, role: &str) -> String {
    format!("{run}/{role}")
}

/// The 1-based robot number people use (CLI `--id`, run.csv, logs) of a 0-based wire agent id;
/// widened, so a hostile id of `u32::MAX` is printed, not wrapped.
pub(super) fn robot(agent_id: u32) -> u64 {
    u64::from(agent_id) + 1
}

/// A person's name for a role, for messages: "agent-2" is robot 2 of the scenario.
pub(super) fn describe_role(role: &str) -> String {
    match role
        .strip_prefix("agent-")
        .and_then(|i| i.parse::<u32>().ok())
    {
        Some(i) => format!("agent {} (--id {})", i + 1, i + 1),
        None if role == "plant" => "the plant".to_owned(),
        None if role == "bridge" => "the bridge".to_owned(),
        None => role.to_owned(),
    }
}

/// `name` as an iceoryx2 service name, or the error naming it.
pub fn iox_service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Service {
        service: name.to_owned(),
        source: boxed(e),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_numbers_are_widened() {
        assert_eq!(robot(u32::MAX), 4_294_967_296);
    }

    #[test]
    fn service_names_come_from_one_function() {
        assert_eq!(
            service_name("r1", Channel::Poses, ServiceKind::Data),
            "formation/r1/poses"
        );
        assert_eq!(
            service_name("r1", Channel::Commands, ServiceKind::Event),
            "formation/r1/commands.event"
        );
        for ch in Channel::ALL {
            assert!(ServiceName::new(&service_name("r-1_x", ch, ServiceKind::Event)).is_ok());
        }
    }
}
