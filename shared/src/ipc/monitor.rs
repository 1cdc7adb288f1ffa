//! The monitor's side: watch everything, inject disturbances. Never slows the plant down.

use super::progress::ProgressPublisher;
use super::{
    accept_step, boxed, create_node, io_err, open_commands, open_poses, open_telemetry,
    perturb_sender, port_err, robot, subscriber_with_listener, wait_err, Channel, FleetSpec,
    IpcError, PosesFrame, Reason, RejectStats, Service, ServiceKind, ServiceLimits,
    StepRecordFrame,
};
use crate::msg::{
    monotonic_ns, CommandMsg, PerturbMsg, PoseStateEntry, PosesHeader, StepRecordHeader,
    StepRobotEntry,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;
use std::time::Duration;

struct Names {
    poses: String,
    commands: String,
    perturb: String,
    telemetry: String,
    telemetry_event: String,
}

/// Ports of the monitor process.
///
/// All its subscriptions overflow: when the monitor falls more than its buffer behind, it
/// loses the oldest samples (visible as gaps in `k`), and the plant never waits for it.
///
/// Only a monitor made by [`Self::create`] subscribes to poses and commands: every subscriber
/// there costs the plant (poses) or every agent (commands) one more delivery per step, read or
/// not, and the recorder, `watch`, `serve` and `perturb` read telemetry alone.
pub struct MonitorPorts {
    // Ports before the node: fields drop in declaration order.
    poses_sub: Option<Subscriber<Service, [PoseStateEntry], PosesHeader>>,
    cmd_sub: Option<Subscriber<Service, CommandMsg, ()>>,
    telem_sub: Subscriber<Service, [StepRobotEntry], StepRecordHeader>,
    telem_listener: Listener<Service>,
    perturb_pub: Publisher<Service, PerturbMsg, ()>,
    perturb_notifier: Notifier<Service>,
    progress: Option<ProgressPublisher>,
    node: Node<Service>,
    spec: FleetSpec,
    names: Names,
    poses: PosesFrame,
    telemetry: StepRecordFrame,
    last_poses_k: Option<u64>,
    last_telemetry_k: Option<u64>,
    last_cmd_k: Vec<Option<u64>>,
    stats: RejectStats,
    ended: bool,
}

/// What a monitor subscribes to besides telemetry (see [`MonitorPorts`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reads {
    /// The plant's poses ([`MonitorPorts::try_recv_poses`]).
    pub poses: bool,
    /// The agents' commands ([`MonitorPorts::try_recv_command`]).
    pub commands: bool,
}

impl MonitorPorts {
    /// Creates the monitor's node and ports: a watcher of poses, commands and telemetry, which
    /// the plant never waits for.
    pub fn create(spec: &FleetSpec) -> Result<Self, IpcError> {
        Self::create_reading(
            spec,
            Reads {
                poses: true,
                commands: true,
            },
        )
    }

    /// Like [`Self::create`], subscribed to telemetry alone (its records hold every robot's
    /// pose and applied command): [`Self::try_recv_poses`] and [`Self::try_recv_command`] are
    /// [`IpcError::NotSubscribed`].
    pub fn create_telemetry(spec: &FleetSpec) -> Result<Self, IpcError> {
        Self::create_reading(spec, Reads::default())
    }

    /// Like [`Self::create`], subscribed to telemetry and to what `reads` names; reading
    /// anything else is [`IpcError::NotSubscribed`].
    pub fn create_reading(spec: &FleetSpec, reads: Reads) -> Result<Self, IpcError> {
        Self::create_with(spec, false, reads)
    }

    /// Creates a recorder's node and ports: like [`Self::create_telemetry`], plus the progress
    /// channel through which a lockstep plant holds back for it (see
    /// [`super::RecorderGate`]). The progress publisher exists before the telemetry
    /// subscriber, and the first acknowledgement is sent after it, so the plant cannot start
    /// time before this recorder is connected. Call [`Self::ack_progress`] as frames arrive.
    pub fn create_recorder(spec: &FleetSpec) -> Result<Self, IpcError> {
        Self::create_with(spec, true, Reads::default())
    }

    fn create_with(spec: &FleetSpec, recorder: bool, reads: Reads) -> Result<Self, IpcError> {
        let node = create_node(spec, "monitor")?;
        let progress = if recorder {
            Some(ProgressPublisher::create(&node, spec)?)
        } else {
            None
        };
        let lim = ServiceLimits::for_fleet(spec.n);
        let names = Names {
            poses: spec.name(Channel::Poses, ServiceKind::Data),
            commands: spec.name(Channel::Commands, ServiceKind::Data),
            perturb: spec.name(Channel::Perturb, ServiceKind::Data),
            telemetry: spec.name(Channel::Telemetry, ServiceKind::Data),
            telemetry_event: spec.name(Channel::Telemetry, ServiceKind::Event),
        };
        let poses_sub = reads
            .poses
            .then(|| {
                open_poses(&node, &names.poses, &lim)?
                    .subscriber_builder()
                    .buffer_size(lim.monitor_buffer)
                    .create()
                    .map_err(|e| port_err("subscriber", &names.poses)(boxed(e)))
            })
            .transpose()?;
        let cmd_sub = reads
            .commands
            .then(|| {
                open_commands(&node, &names.commands, &lim)?
                    .subscriber_builder()
                    .buffer_size(lim.monitor_buffer)
                    .create()
                    .map_err(|e| port_err("subscriber", &names.commands)(boxed(e)))
            })
            .transpose()?;
        let (telem_sub, telem_listener) = subscriber_with_listener(
            &node,
            spec,
            Channel::Telemetry,
            &lim,
            open_telemetry(&node, &names.telemetry, &lim)?
                .subscriber_builder()
                .buffer_size(lim.telemetry.max_buffer),
        )?;
        let (perturb_pub, perturb_notifier) = perturb_sender(&node, spec, &lim)?;
        let mut ports = Self {
            poses_sub,
            cmd_sub,
            telem_sub,
            telem_listener,
            perturb_pub,
            perturb_notifier,
            node,
            spec: spec.clone(),
            names,
            poses: PosesFrame::default(),
            telemetry: StepRecordFrame::default(),
            last_poses_k: None,
            last_telemetry_k: None,
            last_cmd_k: vec![None; spec.n as usize],
            stats: RejectStats::default(),
            progress,
            ended: false,
        };
        ports.ack_progress(0, true)?;
        Ok(ports)
    }

    /// A recorder's acknowledgement that it holds every step before `k_next` (see
    /// [`super::ProgressPublisher::ack`]: sent only every [`super::ACK_EVERY`] steps unless
    /// `force`). Does nothing for a watcher.
    pub fn ack_progress(&mut self, k_next: u64, force: bool) -> Result<(), IpcError> {
        match &mut self.progress {
            Some(p) => p.ack(k_next, force).map(|_| ()),
            None => Ok(()),
        }
    }

    /// Sleeps until the plant signals a new telemetry record or `timeout` passes; returns
    /// whether it was woken. The plant publishes telemetry once per step, so this is the
    /// monitor's step clock; drain the `try_recv_*` methods after it.
    pub fn wait(&mut self, timeout: Duration) -> Result<bool, IpcError> {
        // A SIGCONT after a SIGSTOP interrupts the wait too; only a termination request ends it.
        let mut ended = false;
        let res = super::timed_wait(
            &self.telem_listener,
            |e| ended |= super::shutdown::is_end_of_run(e.id),
            timeout,
        );
        self.ended |= ended;
        let woken = super::not_a_termination(res, &self.node)
            .map_err(|e| wait_err(&self.names.telemetry_event, e))?;
        Ok(woken > 0)
    }

    /// Whether the plant announced the end of its run
    /// ([`super::shutdown::END_OF_RUN_EVENT`], seen by [`Self::wait`]). It publishes its last
    /// record before, so a monitor that drains after seeing it has every record there is.
    pub fn plant_ended(&self) -> bool {
        self.ended
    }

    /// The next in-order poses sample, if any.
    pub fn try_recv_poses(&mut self) -> Result<Option<&PosesFrame>, IpcError> {
        let Some(poses_sub) = &self.poses_sub else {
            return Err(IpcError::NotSubscribed {
                service: self.names.poses.clone(),
            });
        };
        while let Some(sample) = poses_sub
            .receive()
            .map_err(|e| io_err("receive", &self.names.poses)(boxed(e)))?
        {
            let h = *sample.user_header();
            let payload = sample.payload();
            if accept_step(
                &mut self.stats,
                &self.names.poses,
                self.last_poses_k,
                (h.k, h.scenario_hash, h.n, payload.len()),
                &self.spec,
            ) {
                self.poses.header = h;
                self.poses.poses.clear();
                self.poses.poses.extend_from_slice(payload);
                self.poses.t_receive_ns = monotonic_ns();
                self.last_poses_k = Some(h.k);
                return Ok(Some(&self.poses));
            }
        }
        Ok(None)
    }

    /// The next in-order telemetry record, if any.
    pub fn try_recv_telemetry(&mut self) -> Result<Option<&StepRecordFrame>, IpcError> {
        while let Some(sample) = self
            .telem_sub
            .receive()
            .map_err(|e| io_err("receive", &self.names.telemetry)(boxed(e)))?
        {
            let h = *sample.user_header();
            let payload = sample.payload();
            if accept_step(
                &mut self.stats,
                &self.names.telemetry,
                self.last_telemetry_k,
                (h.k, h.scenario_hash, h.n, payload.len()),
                &self.spec,
            ) {
                self.telemetry.header = h;
                self.telemetry.robots.clear();
                self.telemetry.robots.extend_from_slice(payload);
                self.last_telemetry_k = Some(h.k);
                return Ok(Some(&self.telemetry));
            }
        }
        Ok(None)
    }

    /// The next command, in order per agent, if any.
    pub fn try_recv_command(&mut self) -> Result<Option<CommandMsg>, IpcError> {
        let service = self.names.commands.as_str();
        let Some(cmd_sub) = &self.cmd_sub else {
            return Err(IpcError::NotSubscribed {
                service: service.to_owned(),
            });
        };
        while let Some(sample) = cmd_sub
            .receive()
            .map_err(|e| io_err("receive", service)(boxed(e)))?
        {
            let c = *sample.payload();
            drop(sample);
            if c.scenario_hash != self.spec.scenario_hash {
                self.stats.reject(
                    Reason::ForeignScenario,
                    service,
                    format_args!(
                        "robot {} step {} has scenario hash {:#018x}",
                        robot(c.agent_id),
                        c.k,
                        c.scenario_hash
                    ),
                );
                continue;
            }
            let Some(last) = self.last_cmd_k.get_mut(c.agent_id as usize) else {
                self.stats.reject(
                    Reason::UnknownAgent,
                    service,
                    format_args!("robot {} (robots 1..={})", robot(c.agent_id), self.spec.n),
                );
                continue;
            };
            if last.is_some_and(|l| c.k <= l) {
                self.stats.reject(
                    Reason::StaleStep,
                    service,
                    format_args!(
                        "robot {} step {} after step {last:?}",
                        robot(c.agent_id),
                        c.k
                    ),
                );
                continue;
            }
            *last = Some(c.k);
            return Ok(Some(c));
        }
        Ok(None)
    }

    /// Sends a disturbance request (built with [`PerturbMsg::by`] / [`PerturbMsg::to`]) to the
    /// plant, stamped with this fleet's scenario hash and the current time.
    pub fn perturb(&mut self, mut request: PerturbMsg) -> Result<(), IpcError> {
        request.scenario_hash = self.spec.scenario_hash;
        request.t_publish_ns = monotonic_ns();
        self.perturb_pub
            .send_copy(request)
            .map_err(|e| io_err("send", &self.names.perturb)(boxed(e)))?;
        self.perturb_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names.perturb)(boxed(e)))?;
        Ok(())
    }

    /// Rejections so far.
    pub fn stats(&self) -> &RejectStats {
        &self.stats
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Service> {
        &self.node
    }
}
