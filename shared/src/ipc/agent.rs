//! One agent's side: wait for the poses of a new step, answer with a command.

use super::command_board::AgentBoard;
use super::sender::{Senders, Verdict};
use super::trace::{StepTrace, TraceEvent};
use super::wake::{AgentGate, Arrival, Wait};
use super::{
    accept_pose_values, accept_step, boxed, create_node, io_err, open_commands, open_event,
    open_poses, port_err, publisher_with_notifier, wait_err, Channel, CommandsFactory, FleetSpec,
    IpcError, PosesFactory, PosesFrame, Reason, RejectStats, Service, ServiceKind, ServiceLimits,
};
use super::{Deadline, FleetPayload, OtherPorts};
use crate::msg::{monotonic_ns, monotonic_ns_at, CommandMsg, PoseStateEntry, PosesHeader};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::Node;
use iceoryx2::prelude::PortFactory as _;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use std::time::{Duration, Instant};

impl Drop for AgentPorts {
    fn drop(&mut self) {
        self.forget_dead_plant();
    }
}

/// Poll period of an agent whose host has no plant on the step gate, before its first poses.
const NO_PLANT_POLL: Duration = Duration::from_millis(10);

/// An arrival this long after its command's stamp was preempted in between
/// ([`AgentPorts::stalled_arrivals`]): a healthy one takes a few µs.
const STALLED_ARRIVAL_NS: u64 = 200_000;

/// How many of its stalled arrivals' steps an agent keeps for its report.
const STALLED_STEPS_KEPT: usize = 64;

/// Ports of one agent process.
pub struct AgentPorts {
    // Ports before the node: fields drop in declaration order.
    poses_sub: Subscriber<Service, [PoseStateEntry], PosesHeader>,
    // Only while the plant is not on this host's step gate (it is remote, behind the
    // bridge): a listener here costs the plant one `sendto` per step.
    poses_listener: Option<Listener<Service>>,
    cmd_pub: Publisher<Service, CommandMsg, ()>,
    cmd_notifier: Notifier<Service>,
    // Opened once a local plant has created it (see `super::command_board`).
    board: Option<AgentBoard>,
    commands_service: CommandsFactory,
    command_samples: u64,
    poses_event: EventFactory<Service>,
    step_gate: AgentGate<FleetPayload>,
    joined: u32,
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
    stalled_arrivals: u64,
    stalled_steps: Vec<u64>,
    spin: bool,
    // This agent's own `sched_yield` poll; without one, the plant's (see [`FleetPayload`]).
    yield_poll: Option<Duration>,
    last_step: Option<u64>,
    trace: StepTrace,
    ended: bool,
    /// The plant epoch under which the board was last seen read (0: not seen).
    board_read_in: u32,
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

        let poses_service = open_poses(&node, &poses_name, &lim)?;
        let poses_sub = poses_service
            .subscriber_builder()
            .buffer_size(lim.agent_poses_buffer)
            .create()
            .map_err(|e| port_err("subscriber", &poses_name)(boxed(e)))?;
        let poses_event = open_event(&node, &poses_event_name, &lim.poses, lim.max_nodes)?;
        let step_gate = AgentGate::<FleetPayload>::open(&spec.prefix, &spec.run, agent_id)?;
        // Before the command port, whose appearance starts time.
        let mut plant = Senders::new(1);
        plant.prime(&Senders::publishers_of(&poses_service), &node);
        let board = AgentBoard::open(&node, spec, agent_id);
        let commands_service = open_commands(&node, &commands_name, &lim)?;
        let (cmd_pub, cmd_notifier) = publisher_with_notifier(
            &node,
            spec,
            Channel::Commands,
            &lim,
            commands_service.publisher_builder(),
        )?;

        Ok(Self {
            poses_sub,
            poses_listener: None,
            cmd_pub,
            cmd_notifier,
            board,
            commands_service,
            command_samples: 0,
            poses_event,
            step_gate,
            joined: 0,
            poses_service,
            node,
            spec: spec.clone(),
            agent_id,
            plant,
            poses_name,
            poses_event_name,
            commands_name,
            frame: PosesFrame::default(),
            last_k: None,
            stats: RejectStats::default(),
            wakeups: 0,
            sleeps_ran_out: 0,
            late_wakeups: 0,
            stalled_arrivals: 0,
            stalled_steps: Vec::new(),
            spin: false,
            yield_poll: None,
            last_step: None,
            trace: StepTrace::default(),
            ended: false,
            board_read_in: 0,
        })
    }

    /// Copies the peers' reference positions of step `k` that the plant wrote to the step
    /// gate into `out` (one per robot); false if the gate holds no valid row for k of this
    /// scenario and fleet size (see [`super::PeerTable`]): the caller computes them then.
    pub fn peer_positions(&self, k: u64, out: &mut [[f64; 2]]) -> bool {
        self.step_gate
            .payload()
            .peers()
            .read(k, self.spec.scenario_hash, out)
    }

    /// Busy-polls the poses buffer instead of sleeping in the listener (`formation-agent
    /// --spin`). Costs a whole CPU per agent; removes the wake-up (a context switch, in a VM
    /// often an idle-vCPU wake) from the plant → agent hop. The plant still notifies, so the
    /// two modes interoperate.
    pub fn set_spin(&mut self, spin: bool) {
        self.spin = spin;
    }

    /// In [`Self::wait_poses`], polls the step gate with `sched_yield` for up to `poll` before
    /// sleeping on it (`formation-agent --yield-poll-us`), whatever the plant asks; by default
    /// as long as the plant on the gate asks ([`super::PlantPorts::set_agent_yield_poll`]).
    pub fn set_yield_poll(&mut self, poll: Duration) {
        self.yield_poll = Some(poll);
    }

    /// How long this agent polls the step gate before it sleeps on it: its own
    /// [`Self::set_yield_poll`], else what the plant on the gate asks (none without one).
    pub fn yield_poll(&self) -> Duration {
        self.yield_poll
            .unwrap_or_else(|| self.step_gate.payload().agent_poll())
    }

    /// The scenario's last step N: poses of a later step are rejected as invalid (counted),
    /// so a stray sample with a huge k cannot make every real step look stale.
    pub fn set_last_step(&mut self, last_step: u64) {
        self.last_step = Some(last_step);
    }

    /// Blocks until the poses of a step newer than the last returned one arrive, or `timeout`
    /// passes (`None`: wait forever). Returns `None` on timeout, or once the plant ended the run
    /// ([`Self::plant_ended`]).
    ///
    /// When a plant holds this host's step gate (see [`super::wake`]), the agent joins it and
    /// sleeps on it: one `FUTEX_WAKE` from the plant wakes every agent. Otherwise the plant
    /// is remote (behind the bridge): before its first poses the agent polls every
    /// [`NO_PLANT_POLL`], then it sleeps in a listener on the poses event, which the bridge
    /// notifies. The gate's token (or the listener's pending notify) is taken before the
    /// buffer is drained (or, on the gate, before the drain is skipped because this agent holds
    /// the last released step), and the plant sends before it releases (notifies), so a
    /// sample is never missed. No sleep is longer than [`super::AGENT_WAIT_SLICE`], so a wake-up lost
    /// on the way delays this agent by one slice at most; poses found only after a slice ran
    /// out are counted in [`Self::late_wakeups`] (on the gate only after a [`Wait::Late`],
    /// and only poses sent before the deadline: a release after the gate's own look at the
    /// timeout owed the sleep nothing).
    pub fn wait_poses(
        &mut self,
        timeout: Option<Duration>,
    ) -> Result<Option<&PosesFrame>, IpcError> {
        self.wait_poses_until(timeout.map(Deadline::after))
    }

    /// [`Self::wait_poses`] until `end` (`None`: forever), for a caller that already holds
    /// its deadline.
    pub fn wait_poses_until(
        &mut self,
        mut end: Option<Deadline>,
    ) -> Result<Option<&PosesFrame>, IpcError> {
        if self.spin {
            return self.spin_poses(end.map(|d| d.at()));
        }
        // The deadline [ns] of a sleep that ran out and may have owed a wake-up: poses sent
        // before it that the drain then finds were late.
        let mut ran_out: Option<u64> = None;
        loop {
            self.follow_gate();
            let token = self.step_gate.token();
            if !self.has_the_newest_step() && self.drain_newest()? {
                if ran_out.is_some_and(|d| self.frame.header.t_publish_ns <= d) {
                    self.late_wakeups += 1;
                    self.trace.record(TraceEvent::LateWakeup);
                }
                return Ok(Some(&self.frame));
            }
            if self.ended {
                return Ok(None);
            }
            let slice = match &mut end {
                None => super::AGENT_WAIT_SLICE,
                Some(end) => match end.left() {
                    left if !left.is_zero() => left.min(super::AGENT_WAIT_SLICE),
                    _ => return Ok(None),
                },
            };
            // Asked before every sleep, in both phases: the gate's futex is restarted after a
            // signal (it never returns EINTR), and a signal that landed outside a sleep (while
            // this agent computed, or slept on the gate before its plant left) interrupts no
            // later socket wait either. Asked only through EINTR, a SIGTERM that came while
            // the agent slept on the gate was never seen once the plant had left the gate at
            // shutdown: the agent waited out its 5 s plant timeout (seen in the fleet tests).
            if super::shutdown::take_request() {
                return Err(IpcError::Interrupted {
                    service: self.poses_event_name.clone(),
                });
            }
            if self.joined != 0 || self.last_k.is_none() {
                let slice = if self.joined == 0 {
                    slice.min(NO_PLANT_POLL)
                } else {
                    slice
                };
                self.step_gate.set_yield_poll(self.yield_poll());
                let woke = self.step_gate.wait(token, slice)?;
                // Without a plant on the gate, running out of the poll slice is the plan; and
                // poses sent but not yet released (the plant releases after its send) owed
                // this sleep no wake-up. The gate's check at the timeout decides: a release
                // after it owed this sleep nothing.
                ran_out = match woke {
                    Wait::Late(deadline) if self.joined != 0 => Some(monotonic_ns_at(deadline)),
                    _ => None,
                };
                // Like the listener's: a wait that ran out is no wake-up.
                if matches!(woke, Wait::TimedOut | Wait::Late(_)) {
                    self.sleeps_ran_out += 1;
                    self.trace.record(TraceEvent::TimedOut);
                } else {
                    self.wakeups += 1;
                    self.trace.record(TraceEvent::Woke { events: 1 });
                }
                continue;
            }
            let listener = match &mut self.poses_listener {
                Some(l) => l,
                None => self.poses_listener.insert(
                    self.poses_event
                        .listener_builder()
                        .create()
                        .map_err(|e| port_err("listener", &self.poses_event_name)(boxed(e)))?,
                ),
            };
            let started = Instant::now();
            let mut ended = false;
            let res = super::timed_wait(
                listener,
                |id| ended |= super::shutdown::is_end_of_run(id.id),
                slice,
            );
            let events = super::not_a_termination(res, &self.node)
                .map_err(|e| wait_err(&self.poses_event_name, e))?;
            // The plant sent its last poses before the end: the next drain takes them first.
            self.ended |= ended;
            let slept_out = events == 0 && started.elapsed() >= slice;
            // No deadline test: the poses of a remote plant carry another host's clock.
            ran_out = slept_out.then_some(u64::MAX);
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
                if let Some(l) = &self.poses_listener {
                    l.try_wait(|_| {})
                        .map_err(|e| wait_err(&self.poses_event_name, e))?;
                }
                return Ok(Some(&self.frame));
            }
            polls = polls.wrapping_add(1);
            // Clock and signal checks are syscalls (or vDSO calls); do them rarely.
            if polls.is_multiple_of(4096) {
                let mut ended = false;
                if let Some(l) = &self.poses_listener {
                    l.try_wait(|id| ended |= super::shutdown::is_end_of_run(id.id))
                        .map_err(|e| wait_err(&self.poses_event_name, e))?;
                }
                self.follow_gate();
                ended |= self.ended;
                if ended || end.is_some_and(|end| Instant::now() >= end) {
                    self.ended |= ended;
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

    /// Whether this agent already holds the poses of the last step the plant on this host's
    /// step gate released (see [`super::wake`]): the plant sends a step's poses before it
    /// releases the step, so a drain now could find only samples of other senders, which the
    /// drain after the next release takes (and rejects) as well. The wait then sleeps without
    /// that `receive`. Called after the token is taken: a release after it changes the token,
    /// and one before it shows here.
    fn has_the_newest_step(&self) -> bool {
        self.joined != 0 && self.last_k.is_some() && self.step_gate.published() == self.last_k
    }

    /// Takes the buffered samples and keeps the newest acceptable one; true if there was one.
    /// Takes every sample, except that on the gate, with the plant the only publisher, it stops
    /// at the sample of the step the gate released last (nothing newer can be buffered).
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
            if found {
                // An agent that fell behind acts on the newest poses, not on a backlog.
                self.stats.superseded += 1;
            }
            self.frame.header = h;
            self.frame.poses.clear();
            self.frame.poses.extend_from_slice(poses);
            self.frame.t_receive_ns = monotonic_ns();
            self.trace.record_at(
                self.frame.t_receive_ns,
                TraceEvent::PosesAccepted { k: h.k },
            );
            self.last_k = Some(h.k);
            found = true;
            // The gate's last released step is the newest the plant has sent (it sends before
            // it releases): a later sample of the plant's is for the next drain, which a
            // release starts, and the `receive` that would find the queue empty is spared.
            // Only while the plant is the one publisher: iceoryx2 0.10 receives from the
            // first connection that holds data, so another sender's samples (a spoofer's, a
            // probe's) behind the plant's connection would never be drained and counted.
            if self.joined != 0
                && self.step_gate.published() == Some(h.k)
                && !self.other_poses_publishers()
            {
                break;
            }
        }
        Ok(found)
    }

    /// Whether a reader (the plant's) holds this agent's board. A plant keeps its readers
    /// while it is on its gate (it creates the boards before the gate, and renews only a board
    /// whose writer has left), so under one plant epoch it is counted until first seen: a
    /// count is a write (see [`super::fleet_payload`]).
    fn board_is_read(&mut self) -> bool {
        if self.joined != 0 && self.board_read_in == self.joined {
            return true;
        }
        let read = self.board.as_ref().is_some_and(AgentBoard::is_read);
        if read {
            self.board_read_in = self.joined;
        }
        read
    }

    /// The plant's count of the other ports for the step it released last, on its gate.
    fn counted_by_the_plant(&self) -> Option<OtherPorts> {
        (self.joined != 0)
            .then(|| self.step_gate.payload().other_ports())
            .flatten()
    }

    /// Whether poses has a publisher besides the plant: the plant's count on its gate,
    /// this agent's own without one.
    fn other_poses_publishers(&self) -> bool {
        self.counted_by_the_plant().map_or_else(
            || self.poses_service.dynamic_config().number_of_publishers() != 1,
            |o| o.poses_publishers,
        )
    }

    /// Whether commands has a subscriber besides the plant, counted as in
    /// [`Self::other_poses_publishers`].
    fn other_command_subscribers(&self) -> bool {
        self.counted_by_the_plant().map_or_else(
            || {
                self.commands_service
                    .dynamic_config()
                    .number_of_subscribers()
                    != 1
            },
            |o| o.command_subscribers,
        )
    }

    /// The poses returned by the last successful [`Self::wait_poses`].
    pub fn last_poses(&self) -> Option<&PosesFrame> {
        self.last_k.map(|_| &self.frame)
    }

    /// Publishes this agent's command `(v [m/s], w [rad/s])` for step `k` and wakes the plant:
    /// on the step gate if this agent has joined the plant's gate and the plant expects it
    /// for `k` (only the last arrival of a step wakes the plant), else with a notify of the
    /// commands event (a remote plant's bridge, or a plant that armed `k` before this agent
    /// joined). The wake timestamp is the receive time of the last poses frame.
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
        let t_publish_ns = cmd.t_publish_ns;
        // The board before the sample: a plant that sees the sample finds the board written.
        if let Some(b) = &self.board {
            b.write(cmd);
        }
        // On the board the plant reads it there; the sample is for whoever else subscribes.
        let sample =
            self.board.is_none() || !self.board_is_read() || self.other_command_subscribers();
        let delivered = if sample {
            self.command_samples += 1;
            self.cmd_pub
                .send_copy(cmd)
                .map_err(|e| io_err("send", &self.commands_name)(boxed(e)))?
        } else {
            0
        };
        let arrival = (self.joined != 0)
            .then(|| self.step_gate.arrive(k))
            .transpose()?;
        let on_gate = arrival.is_some_and(|a| a != Arrival::NotExpected);
        // Only the arrival that wakes the plant, so one clock read per step for the fleet: a
        // plant sleep that ran out waiting for it is explained by this agent, not the gate.
        if arrival == Some(Arrival::Completed)
            && monotonic_ns().saturating_sub(t_publish_ns) > STALLED_ARRIVAL_NS
        {
            self.stalled_arrivals += 1;
            if self.stalled_steps.len() < STALLED_STEPS_KEPT {
                self.stalled_steps.push(k);
            }
        }
        let notified = if on_gate {
            0
        } else {
            self.cmd_notifier
                .notify()
                .map_err(|e| io_err("notify", &self.commands_name)(boxed(e)))?
        };
        self.trace.record_at(
            t_publish_ns,
            TraceEvent::CommandSent {
                k,
                delivered: delivered as u32,
                notified: notified as u32,
            },
        );
        Ok(())
    }

    /// If iceoryx2 reports the plant's node dead (SIGKILL), this agent may take over the
    /// step gate's segment so that it is removed when the agent leaves (only one agent
    /// does); a live or remote plant's gate is left alone. Runs when the ports are dropped.
    fn forget_dead_plant(&self) {
        if self.step_gate.plant_epoch() == 0 && self.joined == 0 {
            // No plant holds it (a remote plant served this agent, or none ever came): the
            // segment was only ever this host's agents'.
            self.step_gate.take_over_removal(0);
        } else if super::dead_roles(&self.node, &self.spec.run)
            .iter()
            .any(|r| r == "plant")
        {
            self.step_gate
                .take_over_removal(self.step_gate.plant_epoch());
        }
    }

    /// Joins the gate of a plant that holds it now. A local plant that leaves the gate it
    /// served this agent on has ended the run (it leaves when it announces the end, and on a
    /// clean exit): agents on the gate have no listener to hear the end-of-run event.
    fn follow_gate(&mut self) {
        let epoch = self.step_gate.plant_epoch();
        if epoch != self.joined {
            if epoch != 0 {
                if self.board.is_none() {
                    // The plant creates the boards before its gate.
                    self.board = AgentBoard::open(&self.node, &self.spec, self.agent_id);
                }
                // The plant's poses sender, looked up before joining: the plant waits for this
                // host's agents to join before it starts time, so the node-directory reads
                // stay out of the first step (an agent started before its plant found none
                // at its start).
                self.plant
                    .prime(&Senders::publishers_of(&self.poses_service), &self.node);
                // A command that comes too late for the gate goes to the plant's commands
                // listener instead, and iceoryx2 0.10 opens a notifier's connections to the
                // listeners at its first notify after they changed: about 30 heap allocations
                // per agent in a 20 s real-time run (n = 4, 1 kHz). Opened here, before time
                // starts, they cost the loop nothing (the plant's listener exists before its
                // gate).
                if let Err(e) = self.cmd_notifier.update_connections() {
                    tracing::debug!(
                        "{}: opening the listeners' connections: {e:?}",
                        self.commands_name
                    );
                }
                self.step_gate.join(epoch);
            } else if self.last_k.is_some() && !self.step_gate.plant_died() {
                // A plant that died (SIGKILL) says nothing: the plant timeout tells.
                self.ended = true;
            }
            self.joined = epoch;
        }
    }

    /// Whether the plant announced the end of the run
    /// ([`super::shutdown::END_OF_RUN_EVENT`]); [`Self::wait_poses`] then returns `None` at once.
    pub fn plant_ended(&self) -> bool {
        self.ended
    }

    /// Commands this agent published as `commands` samples (on its board alone, with nobody
    /// else subscribed, it publishes none).
    pub fn command_samples(&self) -> u64 {
        self.command_samples
    }

    /// Whether this agent writes its commands on its board (see [`super::command_board`]).
    pub fn on_board(&self) -> bool {
        self.board.is_some()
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

    /// Poses found only after a bounded wait ran out (on the gate: sent before it did; see
    /// [`Self::wait_poses`]): their wake-up was lost, or still in flight when the wait ended.
    pub fn late_wakeups(&self) -> u64 {
        self.late_wakeups
    }

    /// Steps this agent's arrival completed the gate's fan-in more than 200 µs after its
    /// command was stamped (`t_publish_ns`): it was preempted between the two, and the plant
    /// waited that much longer for its wake-up (a plant's late wake-up that names this step
    /// is this, not a lost wake-up).
    pub fn stalled_arrivals(&self) -> u64 {
        self.stalled_arrivals
    }

    /// The steps of the first [`Self::stalled_arrivals`] (at most 64), in order.
    pub fn stalled_steps(&self) -> &[u64] {
        &self.stalled_steps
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
            // Debug level, and named only then: naming the sender reads the node directory,
            // and the first poses are every agent's first step, under its deadline
            // (docs/benchmarks.md, "Step 0 at n = 64 in real time").
            if tracing::enabled!(tracing::Level::DEBUG) {
                let origin = plant.origin(publisher, from_node, node);
                tracing::debug!("step {k}: poses come from {origin}");
            }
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
