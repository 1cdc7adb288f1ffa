//! Transport of the fleet over iceoryx2 0.10 zero-copy shared memory.
//!
//! One run = four publish-subscribe services plus one paired event service each, all named by
//! [`service_name`] from the run name, all living under one iceoryx2 [`Config`] whose
//! `global.prefix` keeps two fleets (or two tests) apart ([`config`]):
//!
//! | channel   | payload                                   | publishers  | subscribers        |
//! |-----------|-------------------------------------------|-------------|--------------------|
//! | poses     | `[PoseStateEntry]` + `PosesHeader`             | plant       | n agents, monitor  |
//! | commands  | `CommandMsg`                              | n agents    | plant, monitor     |
//! | perturb   | `PerturbMsg`                              | monitor     | plant              |
//! | perturb_reply | `PerturbReply`                        | plant       | perturb clients    |
//! | telemetry | `[StepRobotEntry]` + `StepRecordHeader`   | plant       | monitor            |
//!
//! Data moves on the pub-sub service; the paired `.event` service only wakes the receiver, so
//! nobody polls. Every service enables safe overflow: a full receive buffer drops its oldest
//! sample instead of blocking the publisher, so a slow monitor can never stall the plant.
//!
//! The port structs ([`PlantPorts`], [`AgentPorts`], [`MonitorPorts`]) all open the services with
//! `open_or_create` and the same [`ServiceLimits`], so processes may start in any order; they
//! filter out samples of a foreign scenario and out-of-order steps, counting each reason in
//! [`RejectStats`].

mod agent;
mod discover;
mod inject;
mod monitor;
mod perturb_reply;
mod plant;
mod progress;
mod reject;
mod sender;
pub mod shutdown;
pub mod trace;
mod wake;

pub use agent::AgentPorts;
pub use discover::{list_runs, prefix_from_env, probe, FleetInfo, DEFAULT_PREFIX};
pub use inject::Injector;
pub use monitor::MonitorPorts;
pub use perturb_reply::{reason_of, reply as perturb_reply, wire_refusal, PerturbClient};
pub use plant::{CommandSet, PlantPorts};
pub use progress::{Gate, ProgressPublisher, RecorderGate, ACK_EVERY, RECORDER_WINDOW};
pub use reject::{Reason, RejectStats};
pub use sender::Origin;
pub use trace::{StepTrace, TraceEvent};
pub use wake::{
    AgentGate, Arrival, GatePayload, PlantGate, Token, Wait, WakeError, GATE_MAX_AGENTS,
};

use crate::msg::{PoseStateEntry, PosesHeader, StepRecordHeader, StepRobotEntry};
use core::fmt::Debug;
use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::prelude::{
    EventId, FileName, IceoryxSend, LogLevel, NodeBuilder, NodeName, SemanticString, ServiceName,
    ZeroCopySend,
};
use iceoryx2::service::ipc;
use std::sync::Once;
use std::time::Duration;

/// The iceoryx2 service flavour used by every fleet process: inter-process, single-threaded ports.
pub type Service = ipc::Service;

/// Boxed iceoryx2 error: its many error enums share no type, and callers only print them.
pub type Iox2Error = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong while setting up or using the transport.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The run name cannot become part of a service name.
    #[error("invalid run name {run:?}: use 1..=64 characters of [A-Za-z0-9_-]")]
    InvalidRunName {
        /// The rejected name.
        run: String,
    },
    /// The prefix is not a valid file name for iceoryx2.
    #[error("invalid iceoryx2 prefix {prefix:?}: use 1..=64 characters of [A-Za-z0-9_-]")]
    InvalidPrefix {
        /// The rejected prefix.
        prefix: String,
    },
    /// The fleet size is outside what the layer supports.
    #[error("fleet size n = {n} is not supported (1..={max})")]
    InvalidFleetSize {
        /// Requested size.
        n: u32,
        /// Largest supported size.
        max: u32,
    },
    /// The agent id is not below the fleet size.
    #[error("agent id {agent_id} is out of range for a fleet of n = {n}")]
    InvalidAgentId {
        /// Requested id.
        agent_id: u32,
        /// Fleet size.
        n: u32,
    },
    /// Creating the iceoryx2 node failed.
    #[error("cannot create iceoryx2 node {node:?}: {source}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Opening or creating a service failed.
    #[error("cannot open or create service {service:?}: {source}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Creating a port (publisher, subscriber, listener, notifier) failed.
    #[error("cannot create {port} on service {service:?}: {source}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Loaning, sending, receiving, notifying or waiting failed.
    #[error("{op} on service {service:?} failed: {source}")]
    Io {
        /// Operation.
        op: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// A blocking wait was interrupted by SIGINT/SIGTERM: the process should shut down.
    #[error("wait on service {service:?} interrupted by a signal")]
    Interrupted {
        /// Service name.
        service: String,
    },
    /// Another live process already holds this role in this run (a second agent with a taken
    /// id, a second plant).
    #[error(
        "{role} of fleet '{run}' is already running (live iceoryx2 node {node:?} under prefix \
         {prefix:?}); refusing to join twice. Stop the running one first."
    )]
    RoleTaken {
        /// The role, as a person would name it: "agent 3", "the plant".
        role: String,
        /// Run name.
        run: String,
        /// The iceoryx2 node name.
        node: String,
        /// The iceoryx2 prefix.
        prefix: String,
    },
    /// The step gate (see [`wake`]) failed.
    #[error(transparent)]
    StepGate(#[from] WakeError),
    /// A slice passed to a publish call does not have one entry per robot.
    #[error("{what} has {got} entries but the fleet has n = {n}")]
    WrongLength {
        /// What was being published.
        what: &'static str,
        /// Entries given.
        got: usize,
        /// Fleet size.
        n: u32,
    },
}

/// Boxes any iceoryx2 error into [`Iox2Error`].
pub fn boxed<E: std::error::Error + Send + Sync + 'static>(e: E) -> Iox2Error {
    Box::new(e)
}

/// Largest fleet the limits are validated for; beyond it the `/dev/shm` footprint of the poses
/// service (quadratic in n) stops being negligible.
pub const MAX_FLEET: u32 = 256;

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

/// Sets iceoryx2's own log level once per process.
///
/// iceoryx2 prints to stderr through its own logger, outside `tracing`. Its `warn` level reports
/// things this layer already handles and reports itself (dead nodes cleaned up, services being
/// created concurrently), and its failures are returned to us as errors that we wrap in
/// [`IpcError`] and log via `tracing`. So the default here is `Error`: only iceoryx2-internal
/// faults reach the terminal. `IOX2_LOG_LEVEL=trace|debug|info|warn|error|fatal` overrides it
/// for debugging iceoryx2 itself.
pub fn init_iceoryx2_logging() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error));
}

/// The iceoryx2 configuration of one fleet: defaults, except `global.prefix`, which iceoryx2
/// prepends to every file it creates in `/dev/shm` and `/tmp/iceoryx2`. Processes with
/// different prefixes cannot see each other's nodes or services.
///
/// Built from `Config::default()` rather than `Config::global_config()` on purpose: the latter
/// reads `/etc/iceoryx2` and `~/.config/iceoryx2`, and a fleet must not change behaviour with
/// whatever a machine has lying around there.
pub fn config(prefix: &str) -> Result<Config, IpcError> {
    let invalid = || IpcError::InvalidPrefix {
        prefix: prefix.to_owned(),
    };
    if !valid_token(prefix) {
        return Err(invalid());
    }
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| invalid())?;
    // How long `open_or_create` waits for a service that another process is creating. The
    // default 1 s ran out on a loaded machine (load ~8, six processes starting at once): the
    // plant failed with "cannot open or create service …/poses: DoesNotExist" while an agent,
    // preempted, was still creating it. Only a creator killed mid-creation makes this wait.
    config.global.creation_timeout = CREATION_TIMEOUT;
    Ok(config)
}

/// See [`config`].
pub const CREATION_TIMEOUT: Duration = Duration::from_secs(5);

/// Limits of one pub-sub service and its paired event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelLimits {
    /// Publishers (and notifiers on the event service).
    pub max_publishers: usize,
    /// Subscribers (and listeners on the event service).
    pub max_subscribers: usize,
    /// Largest receive buffer a subscriber may ask for, in samples per publisher.
    pub max_buffer: usize,
    /// Samples a late subscriber receives on connect.
    pub history: usize,
}

/// Service limits of a whole run, derived from the fleet size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceLimits {
    /// Fleet size n.
    pub n: u32,
    /// Nodes that may open any one service.
    pub max_nodes: usize,
    /// Poses channel.
    pub poses: ChannelLimits,
    /// Commands channel.
    pub commands: ChannelLimits,
    /// Perturb channel.
    pub perturb: ChannelLimits,
    /// Perturb reply channel.
    pub perturb_reply: ChannelLimits,
    /// Telemetry channel.
    pub telemetry: ChannelLimits,
    /// Progress channel (recorders → plant).
    pub progress: ChannelLimits,
    /// Receive buffer of an agent on poses: it only ever wants the newest.
    pub agent_poses_buffer: usize,
    /// Receive buffer of the plant on commands, per agent.
    pub plant_commands_buffer: usize,
    /// Receive buffer of the monitor on poses, commands and telemetry.
    pub monitor_buffer: usize,
}

/// Longest sleep of the plant's command wait right after a wake-up. iceoryx2 0.10 can lose a
/// wake-up when several notifiers share a listener (docs/iceoryx2-notes.md), and the plant's
/// listener has n of them, so it re-checks its buffer after every sleep; a healthy step wakes
/// on the notify long before.
pub const PLANT_WAIT_SLICE: Duration = Duration::from_millis(1);

/// Longest sleep of the plant's command wait: each sleep without a wake-up doubles the next,
/// from [`PLANT_WAIT_SLICE`] up to this.
pub const PLANT_WAIT_SLICE_MAX: Duration = Duration::from_millis(64);

/// Longest sleep of an agent's poses wait. An agent's listener has one notifier (the plant),
/// which cannot race with itself in lockstep; in real time a late agent can still lose a
/// wake-up to the plant's next tick, so it re-checks at least this often. Longer than any
/// control period, so a healthy agent never wakes without poses.
pub const AGENT_WAIT_SLICE: Duration = Duration::from_millis(20);

/// Telemetry samples a recorder may lag behind the plant before it loses one.
pub const TELEMETRY_BUFFER: usize = 4096;

/// Room beyond the roles we know of: a second monitor, a debugging tool. Only on the sides a
/// client may take (subscribers everywhere, publishers on perturb and progress).
const SPARE: usize = 2;

/// One publisher more than a channel's owners: a process replacing one of them (a restarted
/// agent or plant) while its dead predecessor's port is not yet reclaimed. A sample from it
/// is applied only once the predecessor is gone (see `sender.rs`).
const REPLACING: usize = 1;

impl ServiceLimits {
    /// Limits for a fleet of `n` robots, one plant and one monitor: [`SPARE`] extra
    /// subscribers everywhere and publishers where a client may publish (perturb, progress),
    /// [`REPLACING`] extra publishers where only the fleet publishes (docs/messages.md has the
    /// room this leaves, measured by `shared/tests/service_limits.rs`).
    pub fn for_fleet(n: u32) -> Self {
        let n_us = n as usize;
        // The monitor's buffer bounds how many steps it may lag before it loses data; the data
        // segment the plant preallocates grows with max_subscribers × max_buffer, so it stays
        // modest on the quadratic poses service and larger on the small telemetry service.
        let monitor_buffer = 16;
        // A bridge (`formation-bridge`) is one more node with one port on every service, plus
        // one command publisher and one poses subscriber per remote agent it stands in for:
        // those replace the remote agents' own ports, so they fit in the agents' share.
        Self {
            n,
            max_nodes: n_us + 3 + SPARE,
            // The plant, or in its place a replay or a bridge importing a remote plant's poses.
            poses: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: n_us + 2 + SPARE,
                max_buffer: monitor_buffer,
                history: 1,
            },
            // One controller per robot (an agent, or a bridge's stand-in for a remote one).
            commands: ChannelLimits {
                max_publishers: n_us + REPLACING,
                max_subscribers: 3 + SPARE,
                max_buffer: monitor_buffer,
                history: 0,
            },
            // Every monitor (record, watch, serve) and perturb client has a publisher here.
            perturb: ChannelLimits {
                max_publishers: 2 + SPARE,
                max_subscribers: 2 + SPARE,
                max_buffer: 64,
                history: 0,
            },
            // The plant answers; every perturb client may wait for its answer.
            perturb_reply: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: 2 + SPARE,
                max_buffer: 64,
                history: 0,
            },
            telemetry: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: 2 + SPARE,
                // The recorder must keep every step of a lockstep run, which goes as fast as
                // the fleet allows; 4096 steps of slack (272 B per sample at n = 4, 3.6 kB at
                // n = 64) absorb a recorder descheduled for a while on a loaded machine.
                max_buffer: TELEMETRY_BUFFER,
                history: 1,
            },
            progress: ChannelLimits {
                max_publishers: 2 + SPARE,
                max_subscribers: 1 + SPARE,
                max_buffer: 8,
                history: 0,
            },
            agent_poses_buffer: 2,
            plant_commands_buffer: 4,
            monitor_buffer,
        }
    }
}

/// Identity of one run, shared by every process of the fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetSpec {
    /// iceoryx2 prefix (see [`config`]).
    pub prefix: String,
    /// Run name (see [`service_name`]).
    pub run: String,
    /// Number of robots.
    pub n: u32,
    /// Hash of the scenario; samples carrying another hash are rejected.
    pub scenario_hash: u64,
}

impl FleetSpec {
    fn validate(&self) -> Result<(), IpcError> {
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

    fn name(&self, channel: Channel, kind: ServiceKind) -> String {
        service_name(&self.run, channel, kind)
    }
}

/// Result of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadNodeCleanup {
    /// Dead nodes whose stale resources were removed.
    pub removed: u64,
    /// Dead nodes that could not be removed (permissions, or another cleaner timed out).
    pub failed: u64,
}

/// Removes the shared-memory and socket leftovers of crashed processes of this prefix.
///
/// Without it a crashed agent keeps occupying a publisher slot (and its node file) until
/// someone cleans up; a restarted fleet could then exceed `max_publishers`. iceoryx2 also
/// cleans dead nodes when a node is created, but only opportunistically; the plant calls this
/// explicitly at start so the run begins from a clean slate.
pub fn cleanup_dead_nodes<S: iceoryx2::service::Service>(node: &Node<S>) -> DeadNodeCleanup {
    let state = node.blocking_cleanup_dead_nodes(Duration::from_secs(1));
    let result = DeadNodeCleanup {
        removed: state.cleanups,
        failed: state.failed_cleanups,
    };
    if result.removed > 0 || result.failed > 0 {
        tracing::info!(
            removed = result.removed,
            failed = result.failed,
            "cleaned up dead iceoryx2 nodes"
        );
    }
    result
}

/// The iceoryx2 node name of a role in a run: `{run}/{role}`, e.g. `ellipse-1/agent-2`.
///
/// The run is part of the name because nodes are listed per prefix, and two runs may share
/// one prefix: only a node of the same run holds the same role.
pub fn node_name(run: &str, role: &str) -> String {
    format!("{run}/{role}")
}

/// Whether a role may be held by only one live process per run: every role but the monitor's
/// (any number of recorders and watchers may attach).
fn is_exclusive(role: &str) -> bool {
    role != "monitor"
}

/// The 1-based robot number people use (CLI `--id`, run.csv, logs) of a 0-based wire agent id;
/// widened, so a hostile id of `u32::MAX` is printed, not wrapped.
fn robot(agent_id: u32) -> u64 {
    u64::from(agent_id) + 1
}

/// A person's name for a role, for messages: "agent-2" is robot 2 of the scenario.
fn describe_role(role: &str) -> String {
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

/// Live nodes under `cfg` named `name`, other than `except`.
fn live_nodes_named<S: iceoryx2::service::Service>(
    cfg: &Config,
    name: &str,
    except: &iceoryx2::identifiers::UniqueNodeId,
) -> Result<usize, IpcError> {
    use iceoryx2::node::{NodeState, NodeView};
    let mut found = 0;
    Node::<S>::list(cfg, |state| {
        if let NodeState::Alive(view) = &state {
            let same = view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name);
            if same && view.id() != except {
                found += 1;
            }
        }
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .map_err(|e| IpcError::Node {
        node: name.to_owned(),
        source: boxed(e),
    })?;
    Ok(found)
}

/// Creates the node of `role` in the run of `spec`, named by [`node_name`].
///
/// Node creation also removes the leftovers of dead nodes of the prefix (iceoryx2's
/// `cleanup_dead_nodes_on_creation`, on by default), which is what lets a restarted agent
/// take the publisher slot of its SIGKILLed predecessor.
///
/// An exclusive role (see [`is_exclusive`]) is refused with [`IpcError::RoleTaken`] when
/// another live node of the same name exists. The check runs after our node exists, so of
/// two processes racing for one role at least one is refused; rarely both, which is safe.
pub fn create_node<S: iceoryx2::service::Service>(
    spec: &FleetSpec,
    role: &str,
) -> Result<Node<S>, IpcError> {
    init_iceoryx2_logging();
    spec.validate()?;
    let cfg = config(&spec.prefix)?;
    let name = node_name(&spec.run, role);
    let node_err = |source| IpcError::Node {
        node: name.clone(),
        source,
    };
    let iox_name = NodeName::new(&name).map_err(|e| node_err(boxed(e)))?;
    let node = NodeBuilder::new()
        .name(&iox_name)
        .config(&cfg)
        .create::<S>()
        .map_err(|e| node_err(boxed(e)))?;
    shutdown::arm();
    shutdown::secure_prefix(&spec.prefix);
    if is_exclusive(role) && live_nodes_named::<S>(&cfg, &name, node.id())? > 0 {
        return Err(IpcError::RoleTaken {
            role: describe_role(role),
            run: spec.run.clone(),
            node: name,
            prefix: spec.prefix.clone(),
        });
    }
    Ok(node)
}

/// Names of the dead nodes of run `run` under the prefix of `node` (processes that died
/// without cleaning up: SIGKILL, a crash), e.g. `["agent-1"]`, as roles.
///
/// iceoryx2 tells a dead node from a live one by its owner lock, which the kernel releases
/// when the process dies, so a SIGKILLed agent shows up here at once; a stopped (SIGSTOP)
/// one is alive.
pub fn dead_roles(node: &Node<Service>, run: &str) -> Vec<String> {
    roles_in_state(node, run, false)
}

/// Names of the live nodes of run `run` under the prefix of `node`, as roles (see
/// [`dead_roles`]). A role in neither list has no process on this host: a remote agent, one
/// that never started, or one that left cleanly.
pub fn live_roles(node: &Node<Service>, run: &str) -> Vec<String> {
    roles_in_state(node, run, true)
}

fn roles_in_state(node: &Node<Service>, run: &str, alive: bool) -> Vec<String> {
    use iceoryx2::node::{NodeState, NodeView};
    let prefix = format!("{run}/");
    let mut roles = Vec::new();
    let mut push = |name: Option<&str>| {
        if let Some(role) = name.and_then(|n| n.strip_prefix(&prefix)) {
            roles.push(role.to_owned());
        }
    };
    let listed = Node::<Service>::list(node.config(), |state| {
        match &state {
            NodeState::Alive(view) if alive => {
                push(view.details().as_ref().map(|d| d.name().as_str()));
            }
            NodeState::Dead(view) if !alive => {
                push(view.details().as_ref().map(|d| d.name().as_str()));
            }
            _ => {}
        }
        iceoryx2::prelude::CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("cannot list the iceoryx2 nodes of run '{run}': {e:?}");
    }
    roles.sort();
    roles
}

/// `name` as an iceoryx2 service name, or the error naming it.
pub fn iox_service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Service {
        service: name.to_owned(),
        source: boxed(e),
    })
}

type PubSubBuilder<P, H, S = Service> =
    iceoryx2::service::builder::publish_subscribe::Builder<P, H, S>;

/// Applies one channel's limits. Every participant applies the same values, which is what lets
/// `open_or_create` succeed in any start order (iceoryx2 rejects an open that asks for more
/// than the creator configured).
///
/// Generic over the service flavour so that a multi-threaded participant (the bridge, on
/// `ipc_threadsafe`, which shares every resource with `ipc`) opens the very same services.
pub fn with_limits<
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
    S: iceoryx2::service::Service,
>(
    builder: PubSubBuilder<P, H, S>,
    limits: &ChannelLimits,
    max_nodes: usize,
) -> PubSubBuilder<P, H, S> {
    builder
        .max_publishers(limits.max_publishers)
        .max_subscribers(limits.max_subscribers)
        .subscriber_max_buffer_size(limits.max_buffer)
        .history_size(limits.history)
        .subscriber_max_borrowed_samples(2)
        .max_nodes(max_nodes)
        // Overwrite the oldest sample of a full buffer instead of blocking the publisher.
        .enable_safe_overflow(true)
}

/// Event id iceoryx2 emits on an event service when a notifier is created. Data notifications
/// use the default id 0; receivers treat every wake-up alike and re-check their state.
const NOTIFIER_CREATED_EVENT: usize = 1;

type EventFactory<S = Service> = iceoryx2::service::port_factory::event::PortFactory<S>;

/// Opens (or creates) the event service paired with a channel, with that channel's limits;
/// generic over the service flavour for the same reason as [`with_limits`].
pub fn open_event<S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &str,
    limits: &ChannelLimits,
    max_nodes: usize,
) -> Result<EventFactory<S>, IpcError> {
    node.service_builder(&iox_service_name(name)?)
        .event()
        .max_notifiers(limits.max_publishers)
        .max_listeners(limits.max_subscribers)
        .max_nodes(max_nodes)
        // Lets a receiver sleep until a peer's notifier appears (see
        // `PlantPorts::wait_for_agents`) instead of polling the port count.
        .notifier_created_event(EventId::new(NOTIFIER_CREATED_EVENT))
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.to_owned(),
            source: boxed(e),
        })
}

type PosesFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    [PoseStateEntry],
    PosesHeader,
>;
type TelemetryFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    [StepRobotEntry],
    StepRecordHeader,
>;
type CommandsFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    crate::msg::CommandMsg,
    (),
>;
type PerturbFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    crate::msg::PerturbMsg,
    (),
>;

fn service_err(name: &str) -> impl FnOnce(Iox2Error) -> IpcError + '_ {
    move |source| IpcError::Service {
        service: name.to_owned(),
        source,
    }
}

fn open_poses(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<PosesFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<[PoseStateEntry]>()
        .user_header::<PosesHeader>();
    with_limits(b, &lim.poses, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

fn open_telemetry(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<TelemetryFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<[StepRobotEntry]>()
        .user_header::<StepRecordHeader>();
    with_limits(b, &lim.telemetry, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

fn open_commands(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<CommandsFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<crate::msg::CommandMsg>();
    with_limits(b, &lim.commands, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

fn open_perturb(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<PerturbFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<crate::msg::PerturbMsg>();
    with_limits(b, &lim.perturb, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

fn port_err<'a>(port: &'static str, service: &'a str) -> impl FnOnce(Iox2Error) -> IpcError + 'a {
    move |source| IpcError::Port {
        port,
        service: service.to_owned(),
        source,
    }
}

fn io_err<'a>(op: &'static str, service: &'a str) -> impl FnOnce(Iox2Error) -> IpcError + 'a {
    move |source| IpcError::Io {
        op,
        service: service.to_owned(),
        source,
    }
}

/// Keeps a wait's interruption only if it was a termination request (SIGINT/SIGTERM).
///
/// Any handled signal interrupts the wait's syscall, SIGCONT after a SIGSTOP included, and
/// iceoryx2 reports every interruption alike; a resumed agent must carry on, not leave.
/// `Node::wait(0)` fails exactly when iceoryx2's handler saw a termination request.
fn not_a_termination(
    res: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
    node: &Node<Service>,
) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    match res {
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal)
            if node.wait(Duration::ZERO).is_ok() =>
        {
            Ok(0)
        }
        other => other,
    }
}

/// Whether SIGINT or SIGTERM arrived (and consumes it): the step gate's futex waits are
/// restarted after iceoryx2's signal handler, so its callers ask between bounded waits.
fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

/// Maps a listener wait failure; a signal is its own variant so callers can shut down cleanly.
fn wait_err(service: &str, e: iceoryx2::port::listener::ListenerWaitError) -> IpcError {
    match e {
        iceoryx2::port::listener::ListenerWaitError::InterruptSignal => IpcError::Interrupted {
            service: service.to_owned(),
        },
        other => io_err("wait", service)(boxed(other)),
    }
}

/// A received poses sample, copied out of shared memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PosesFrame {
    /// Header as published by the plant.
    pub header: PosesHeader,
    /// One pose per robot, index = agent id.
    pub poses: Vec<PoseStateEntry>,
    /// When this process took the sample [ns, CLOCK_MONOTONIC].
    pub t_receive_ns: u64,
}

/// A received telemetry sample, copied out of shared memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepRecordFrame {
    /// Header as published by the plant.
    pub header: StepRecordHeader,
    /// One entry per robot, index = agent id.
    pub robots: Vec<StepRobotEntry>,
}

/// Checks a slice sample's scenario, step order and length; shared by every receiver of
/// poses and telemetry. Returns whether to accept.
fn accept_step(
    stats: &mut RejectStats,
    service: &str,
    last_k: Option<u64>,
    (k, hash, n_header, len): (u64, u64, u32, usize),
    spec: &FleetSpec,
) -> bool {
    if hash != spec.scenario_hash {
        stats.last_foreign_hash = Some(hash);
        stats.reject(
            Reason::ForeignScenario,
            service,
            format_args!(
                "step {k} has scenario hash {hash:#018x}, expected {:#018x}",
                spec.scenario_hash
            ),
        );
        return false;
    }
    if n_header != spec.n || len != spec.n as usize {
        stats.reject(
            Reason::WrongLength,
            service,
            format_args!(
                "step {k} has n = {n_header} and {len} entries, expected {}",
                spec.n
            ),
        );
        return false;
    }
    if let Some(last) = last_k {
        if k <= last {
            stats.reject(
                Reason::StaleStep,
                service,
                format_args!("step {k} is not newer than step {last}"),
            );
            return false;
        }
    }
    true
}

/// Checks what [`accept_step`] cannot see of a poses sample: a step beyond the scenario's
/// last (`last_step`), or a non-finite pose. Either would poison the receiver: a huge k makes
/// every later real step look stale, a NaN pose makes a NaN command. Returns whether to accept.
fn accept_pose_values(
    stats: &mut RejectStats,
    service: &str,
    k: u64,
    last_step: Option<u64>,
    poses: &[crate::msg::PoseStateEntry],
) -> bool {
    if let Some(last) = last_step.filter(|&last| k > last) {
        stats.reject(
            Reason::BeyondLastStep,
            service,
            format_args!("step {k} is beyond the scenario's last step {last}"),
        );
        return false;
    }
    let bad = poses
        .iter()
        .map(|e| e.pose)
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()));
    if let Some(i) = bad {
        stats.reject(
            Reason::NonFinite,
            service,
            format_args!(
                "step {k}: robot {} has a non-finite pose {:?}",
                i + 1,
                poses[i].pose
            ),
        );
        return false;
    }
    if let Some(i) = poses.iter().position(|e| e.state().is_err()) {
        stats.reject(
            Reason::UnknownState,
            service,
            format_args!(
                "step {k}: robot {} has the unknown membership state {}",
                i + 1,
                poses[i].state
            ),
        );
        return false;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_beyond_the_last_step_or_not_finite_are_rejected_and_counted() {
        let mut stats = RejectStats::default();
        let good =
            [crate::msg::PoseStateEntry::new(0.1, 0.2, 0.3, crate::membership::State::Active); 2];
        assert!(accept_pose_values(&mut stats, "s", 5, Some(10), &good));
        assert!(!accept_pose_values(&mut stats, "s", 11, Some(10), &good));
        let mut nan = good;
        nan[1].pose.theta = f64::NAN;
        assert!(!accept_pose_values(&mut stats, "s", 5, Some(10), &nan));
        let mut inf = good;
        inf[0].pose.x = f64::INFINITY;
        assert!(!accept_pose_values(&mut stats, "s", 5, None, &inf));
        let mut odd = good;
        odd[0].state = 9;
        assert!(!accept_pose_values(&mut stats, "s", 5, None, &odd));
        assert_eq!(stats.count(Reason::BeyondLastStep), 1);
        assert_eq!(stats.count(Reason::NonFinite), 2);
        assert_eq!(stats.count(Reason::UnknownState), 1);
    }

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

    #[test]
    fn config_sets_prefix_and_rejects_bad_ones() {
        let cfg = config("fmtest_1").expect("valid prefix");
        assert_eq!(cfg.global.prefix.as_bytes(), b"fmtest_1");
        assert!(matches!(config("a/b"), Err(IpcError::InvalidPrefix { .. })));
        assert!(matches!(config(""), Err(IpcError::InvalidPrefix { .. })));
    }

    #[test]
    fn limits_fit_a_fleet_of_64_plus_monitor() {
        let l = ServiceLimits::for_fleet(64);
        assert!(l.poses.max_subscribers > 64 + 1);
        assert!(l.commands.max_publishers > 64);
        assert!(l.max_nodes > 64 + 2);
        assert!(l.agent_poses_buffer <= l.poses.max_buffer);
        assert!(l.plant_commands_buffer <= l.commands.max_buffer);
        assert!(l.monitor_buffer <= l.poses.max_buffer);
        assert!(l.monitor_buffer <= l.telemetry.max_buffer);
    }
}
