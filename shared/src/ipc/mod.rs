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
//!
//! The files, one idea each:
//!
//! | file | what |
//! |------|------|
//! | `naming.rs` | channels, service and node names, valid tokens, robot numbers, [`FleetSpec`] |
//! | `limits.rs` | [`ServiceLimits`] of a fleet of n, [`MAX_FLEET`], [`TELEMETRY_BUFFER`] |
//! | `iceoryx.rs` | the [`Service`] flavour, a fleet's iceoryx2 [`config`], iceoryx2's log level |
//! | `error.rs` | [`IpcError`] and the mappers from iceoryx2's errors to it |
//! | `node.rs` | a role's node ([`create_node`]), live and dead roles, dead-node cleanup |
//! | `directory.rs` | cheap reads of the node directory: a node's liveness, name and process |
//! | `ports.rs` | services opened with the fleet's limits ([`with_limits`]), port + event pairs |
//! | `waiting.rs` | the longest sleep of a wait, a wait's [`Deadline`], and which signals end one |
//! | `frame.rs` | [`PosesFrame`], [`StepRecordFrame`]: samples copied out of shared memory |
//! | `accept.rs` | which received poses and telemetry samples a receiver takes |
//! | `reject.rs` | [`RejectStats`]: refused samples counted by [`Reason`] |
//! | `sender.rs` | who may publish what: a robot's commands, the poses ([`Origin`]) |
//! | `command_board.rs` | each robot's command on a blackboard of its own, read by a local plant |
//! | `plant.rs` | [`PlantPorts`]: publish poses and telemetry, collect commands |
//! | `agent.rs` | [`AgentPorts`]: wait for poses, answer with a command |
//! | `monitor.rs` | [`MonitorPorts`]: watch every channel, inject disturbances |
//! | `progress.rs` | recorders' back-pressure on a lockstep plant ([`RecorderGate`]) |
//! | `perturb_reply.rs` | the plant's answer to each perturb request ([`PerturbClient`]) |
//! | `wake.rs` | the step gate: futex words in shared memory, one wake-up each way a step |
//! | `fleet_payload.rs` | [`FleetPayload`], the fleet's step-gate payload: the peers' positions and the agents' poll, set by the plant |
//! | `peer_table.rs` | [`PeerTable`], in the gate's payload: every robot's q_r(t_k), written once by the plant |
//! | `discover.rs` | which runs exist under a prefix, and what one runs ([`probe`]) |
//! | `inject.rs` | [`Injector`]: raw samples for tests of the receivers' defences |
//! | `shutdown.rs` | the ordered stop (signals, end-of-run event), a prefix's leftovers |
//! | `trace.rs` | [`StepTrace`]: flight recorder of the last transport events of a process |

mod accept;
mod agent;
mod command_board;
mod directory;
mod discover;
mod error;
mod fleet_payload;
mod frame;
mod iceoryx;
mod inject;
mod limits;
mod monitor;
mod naming;
mod node;
mod peer_table;
mod perturb_reply;
mod plant;
mod ports;
mod progress;
mod reject;
mod sender;
pub mod shutdown;
pub mod trace;
mod waiting;
mod wake;

pub use agent::AgentPorts;
pub use command_board::{board_name, boards_name};
pub use discover::{list_runs, prefix_from_env, probe, FleetInfo, DEFAULT_PREFIX};
pub use error::{boxed, Iox2Error, IpcError};
pub use fleet_payload::FleetPayload;
pub(crate) use fleet_payload::OtherPorts;
pub use frame::{PosesFrame, StepRecordFrame};
pub use iceoryx::{config, init_iceoryx2_logging, Service, CREATION_TIMEOUT};
pub use inject::Injector;
pub use limits::{ChannelLimits, ServiceLimits, MAX_FLEET, TELEMETRY_BUFFER};
pub use monitor::{MonitorPorts, Reads};
pub use naming::{iox_service_name, node_name, service_name, Channel, FleetSpec, ServiceKind};
pub use node::{
    cleanup_dead_nodes, create_node, create_node_cleaned, dead_roles, live_nodes, survey,
    DeadNodeCleanup, Survey,
};
pub use peer_table::PeerTable;
pub use perturb_reply::{reason_of, reply as perturb_reply, wire_refusal, PerturbClient};
pub use plant::{CommandSet, LateWakeup, PlantPorts, LATE_NOTES};
pub use ports::{open_event, with_limits};
pub use progress::{Gate, ProgressPublisher, RecorderGate, ACK_EVERY, RECORDER_WINDOW};
pub use reject::{Reason, RejectStats};
pub use sender::Origin;
pub use trace::{StepTrace, TraceEvent};
pub use waiting::{Deadline, AGENT_WAIT_SLICE, PLANT_WAIT_SLICE, PLANT_WAIT_SLICE_MAX};
pub use wake::{
    AgentGate, Arrival, GatePayload, PlantGate, Token, Wait, WakeError, GATE_MAX_AGENTS,
};

// What the files here share among themselves, reachable as `super::x` from each of them.
use accept::{accept_pose_values, accept_step};
use error::{io_err, port_err, service_err};
pub(crate) use naming::valid_token;
use naming::{describe_role, robot};
use ports::{
    open_commands, open_perturb, open_poses, open_telemetry, perturb_sender,
    publisher_with_notifier, subscriber_with_listener, CommandsFactory, PosesFactory,
    TelemetryFactory,
};
use waiting::{not_a_termination, timed_wait, wait_err};
