//! One agent's side: wait for the poses of a new step, answer with a command.

use super::sender::{Senders, Verdict};
use super::trace::{StepTrace, TraceEvent};
use super::{
    accept_pose_values, accept_step, boxed, create_node, io_err, open_commands, open_event,
    open_poses, port_err, wait_err, Channel, FleetSpec, IpcError, PosesFactory, PosesFrame, Reason,
    RejectStats, Service, ServiceKind, ServiceLimits,
};
use crate::msg::{monotonic_ns, CommandMsg, PoseEntry, PosesHeader};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;
use std::time::{Duration, Instant};

/// Ports of one agent process.
pub struct AgentPorts {
    // Ports before the node: fields drop in declaration order.
    poses_sub: Subscriber<Service, [PoseEntry], PosesHeader>,
    poses_listener: Listener<Service>,
    cmd_pub: Publisher<Service, CommandMsg, ()>,
    cmd_notifier: Notifier<Service>,
    poses_service: PosesFactory,
    node: Node<Service>,
    spec: FleetSpec,
    agent_id: u32,
    plant: Senders,
    poses_name: String,
    poses_event_name: String,
    commands_name: String,
    frame: PosesFrame,
    last_k: Option<u64>,
    stats: RejectStats,
    wakeups: u64,
    sleeps_ran_out: u64,
    late_wakeups: u64,
    spin: bool,
    last_step: Option<u64>,
    trace: StepTrace,
}

impl AgentPorts {
    /// Creates agent `agent_id`'s node and ports. The command port is created last: its
    /// appearance is what tells the plant this agent is ready (see
    /// [`super::PlantPorts::wait_for_agents`]).
    pub fn create(spec: &FleetSpec, agent_id: u32) -> Result<Self, IpcError> {
        if agent_id >= spec.n {
            return Err(IpcError::InvalidAgentId {
                agent_id,
                n: spec.n,
            });
        }
        let node = create_node(spec, &format!("agent-{agent_id}"))?;
        let lim = ServiceLimits::for_fleet(spec.n);
        let poses_name = spec.name(Channel::Poses, ServiceKind::Data);
        let poses_event_name = spec.name(Channel::Poses, ServiceKind::Event);
        let commands_name = spec.name(Channel::Commands, ServiceKind::Data);
        let commands_event = spec.name(Channel::Commands, ServiceKind::Event);

        let poses_service = open_poses(&node, &poses_name, &lim)?;
        let poses_sub = poses_service
            .subscriber_builder()
            .buffer_size(lim.agent_poses_buffer)
            .create()
            .map_err(|e| port_err("subscriber", &poses_name)(boxed(e)))?;
        let poses_listener = open_event(&node, &poses_event_name, &lim.poses, lim.max_nodes)?
            .listener_builder()
            .create()
            .map_err(|e| port_err("listener", &poses_event_name)(boxed(e)))?;
        let cmd_pub = open_commands(&node, &commands_name, &lim)?
            .publisher_builder()
            .create()
            .map_err(|e| port_err("publisher", &commands_name)(boxed(e)))?;
        let cmd_notifier = open_event(&node, &commands_event, &lim.commands, lim.max_nodes)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", &commands_event)(boxed(e)))?;

        Ok(Self {
            poses_sub,
            poses_listener,
            cmd_pub,
            cmd_notifier,
            poses_service,
            node,
            spec: spec.clone(),
            agent_id,
            plant: Senders::new(1),
            poses_name,
            poses_event_name,
            commands_name,
            frame: PosesFrame::default(),
            last_k: None,
            stats: RejectStats::default(),
            wakeups: 0,
            sleeps_ran_out: 0,
            late_wakeups: 0,
            spin: false,
            last_step: None,
            trace: StepTrace::default(),
        })
    }

    /// Busy-polls the poses buffer instead of sleeping in the listener (`formation-agent
    /// --spin`). Costs a whole CPU per agent; removes the wake-up (a context switch, in a VM
    /// often an idle-vCPU wake) from the plant → agent hop. The plant still notifies, so the
    /// two modes interoperate.
    pub fn set_spin(&mut self, spin: bool) {
        self.spin = spin;
    }

    /// The scenario's last step N: poses of a later step are rejected as invalid (counted),
    /// so a stray sample with a huge k cannot make every real step look stale.
    pub fn set_last_step(&mut self, last_step: u64) {
        self.last_step = Some(last_step);
    }

    /// Blocks until the poses of a step newer than the last returned one arrive, or `timeout`
    /// passes (`None`: wait forever). Returns `None` on timeout.
    ///
    /// One plant publish + one notify per step means one wake-up per step, whatever n is.
    /// The buffer is drained before any wait, and the plant sends before it notifies, so a
    /// sample is never missed; the wake-up of a sample already taken only makes the next wait
    /// return once more. Not clearing wake-ups with a `try_wait` first saves two system calls
    /// per step and agent (measured with formation-bench, see docs/benchmarks.md). No sleep
    /// is longer than [`super::AGENT_WAIT_SLICE`], so a wake-up lost inside iceoryx2 (see
    /// [`super::PlantPorts::wait_commands`]) delays this agent by one slice at most; poses
    /// found only after a slice ran out are counted in [`Self::late_wakeups`].
    pub fn wait_poses(
        &mut self,
        timeout: Option<Duration>,
    ) -> Result<Option<&PosesFrame>, IpcError> {
        let end = timeout.map(|t| Instant::now() + t);
        if self.spin {
            return self.spin_poses(end);
        }
        let mut slept_out = false;
        loop {
            if self.drain_newest()? {
                if slept_out {
                    self.late_wakeups += 1;
                    self.trace.record(TraceEvent::LateWakeup);
                }
                return Ok(Some(&self.frame));
            }
            let slice = match end {
                None => super::AGENT_WAIT_SLICE,
                Some(end) => match end.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => left.min(super::AGENT_WAIT_SLICE),
                    _ => return Ok(None),
                },
            };
            let started = Instant::now();
            let res = self.poses_listener.timed_wait(|_| {}, slice);
            let events = super::not_a_termination(res, &self.node)
                .map_err(|e| wait_err(&self.poses_event_name, e))?;
            slept_out = events == 0 && started.elapsed() >= slice;
            if slept_out {
                self.sleeps_ran_out += 1;
            } else {
                self.wakeups += 1;
            }
            self.trace.record(if slept_out {
                TraceEvent::TimedOut
            } else {
                TraceEvent::Woke {
                    events: events as u32,
                }
            });
        }
    }

    fn spin_poses(&mut self, end: Option<Instant>) -> Result<Option<&PosesFrame>, IpcError> {
        let mut polls: u32 = 0;
        loop {
            if self.drain_newest()? {
                // Clears the notification, so the plant's next notify is a real `sendto` only
                // when someone sleeps; pending datagrams would otherwise pile up.
                self.poses_listener
                    .try_wait(|_| {})
                    .map_err(|e| wait_err(&self.poses_event_name, e))?;
                return Ok(Some(&self.frame));
            }
            polls = polls.wrapping_add(1);
            // Clock and signal checks are syscalls (or vDSO calls); do them rarely.
            if polls.is_multiple_of(4096) {
                if end.is_some_and(|end| Instant::now() >= end) {
                    return Ok(None);
                }
                if self.node.wait(Duration::ZERO).is_err() {
                    return Err(IpcError::Interrupted {
                        service: self.poses_event_name.clone(),
                    });
                }
            }
            std::hint::spin_loop();
        }
    }

    /// Takes every buffered sample and keeps the newest acceptable one; true if there was one.
    fn drain_newest(&mut self) -> Result<bool, IpcError> {
        let mut found = false;
        while let Some(sample) = self
            .poses_sub
            .receive()
            .map_err(|e| io_err("receive", &self.poses_name)(boxed(e)))?
        {
            let h = *sample.user_header();
            let poses = sample.payload();
            let from = (
                sample.header().publisher_id(),
                iceoryx2::service::header::payload_header::PayloadHeader::node_id(sample.header()),
            );
            if !accept_step(
                &mut self.stats,
                &self.poses_name,
                self.last_k,
                (h.k, h.scenario_hash, h.n, poses.len()),
                &self.spec,
            ) || !accept_pose_values(
                &mut self.stats,
                &self.poses_name,
                h.k,
                self.last_step,
                poses,
            ) || !from_the_plant(
                (&mut self.plant, &mut self.stats),
                (&self.poses_service, &self.node, &self.spec.run),
                &self.poses_name,
                h.k,
                from,
            ) {
                self.trace.record(TraceEvent::PosesRejected { k: h.k });
                continue;
            }
            self.trace.record(TraceEvent::PosesAccepted { k: h.k });
            if found {
                // An agent that fell behind acts on the newest poses, not on a backlog.
                self.stats.superseded += 1;
            }
            self.frame.header = h;
            self.frame.poses.clear();
            self.frame.poses.extend_from_slice(poses);
            self.frame.t_receive_ns = monotonic_ns();
            self.last_k = Some(h.k);
            found = true;
        }
        Ok(found)
    }

    /// The poses returned by the last successful [`Self::wait_poses`].
    pub fn last_poses(&self) -> Option<&PosesFrame> {
        self.last_k.map(|_| &self.frame)
    }

    /// Publishes this agent's command `(v [m/s], w [rad/s])` for step `k` and wakes the plant.
    /// The wake timestamp is the receive time of the last poses frame.
    pub fn publish_command(&mut self, k: u64, v: f64, w: f64) -> Result<(), IpcError> {
        let t_wake_ns = self.frame.t_receive_ns;
        let cmd = CommandMsg {
            k,
            scenario_hash: self.spec.scenario_hash,
            v,
            w,
            t_wake_ns,
            t_publish_ns: monotonic_ns(),
            agent_id: self.agent_id,
            _reserved: 0,
        };
        let delivered = self
            .cmd_pub
            .send_copy(cmd)
            .map_err(|e| io_err("send", &self.commands_name)(boxed(e)))?;
        let notified = self
            .cmd_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.commands_name)(boxed(e)))?;
        self.trace.record(TraceEvent::CommandSent {
            k,
            delivered: delivered as u32,
            notified: notified as u32,
        });
        Ok(())
    }

    /// This agent's id.
    pub fn agent_id(&self) -> u32 {
        self.agent_id
    }

    /// This agent's step trace (see [`StepTrace`]).
    pub fn trace(&self) -> &StepTrace {
        &self.trace
    }

    /// Rejections so far.
    pub fn stats(&self) -> &RejectStats {
        &self.stats
    }

    /// How often the poses wait was woken by a notification (≈ one per step when healthy);
    /// sleeps that ran out are [`Self::sleeps_ran_out`].
    pub fn wakeups(&self) -> u64 {
        self.wakeups
    }

    /// How often a bounded sleep of the poses wait ran out without a wake-up.
    pub fn sleeps_ran_out(&self) -> u64 {
        self.sleeps_ran_out
    }

    /// Poses found only after a bounded wait ran out (see [`Self::wait_poses`]): their wake-up
    /// was lost, or still in flight when the wait ended.
    pub fn late_wakeups(&self) -> u64 {
        self.late_wakeups
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Service> {
        &self.node
    }
}

/// Whether a poses sample of step `k` from `from` (publisher, node) comes from the fleet's
/// plant (see [`Senders`]: the first publisher of a node named `{run}/plant` or `{run}/bridge`
/// binds, a successor only once it is gone); counts and logs it if not.
fn from_the_plant(
    (plant, stats): (&mut Senders, &mut RejectStats),
    (service, node, run): (&PosesFactory, &Node<Service>, &str),
    poses_name: &str,
    k: u64,
    (publisher, from_node): (
        iceoryx2::identifiers::UniquePublisherId,
        iceoryx2::identifiers::UniqueNodeId,
    ),
) -> bool {
    let connected = |p| super::sender::publishes(service, p);
    let may_hold = |role: &str| role == "plant" || role == "bridge";
    match plant.check(0, publisher, from_node, node, run, may_hold, connected) {
        Verdict::Accept => true,
        Verdict::Bound => {
            let origin = plant.origin(publisher, from_node, node);
            tracing::info!("step {k}: poses come from {origin}");
            true
        }
        Verdict::Refuse => {
            let origin = plant.origin(publisher, from_node, node);
            stats.reject(
                Reason::NotFromPlant,
                poses_name,
                format_args!("step {k} from {origin}, not from the fleet's plant"),
            );
            false
        }
    }
}
