//! The plant's side: owns time, publishes poses, collects commands, serves the monitor.

use super::command_board::PlantBoards;
use super::peer_table::AHEAD;
use super::perturb_reply::PerturbReplies;
use super::progress::{Gate, RecorderGate};
use super::sender::{Senders, Verdict};
use super::trace::{StepTrace, TraceEvent};
use super::wake::{PlantGate, Wait};
use super::{
    boxed, create_node_cleaned, io_err, open_commands, open_perturb, open_poses, open_telemetry,
    publisher_with_notifier, robot, subscriber_with_listener, wait_err, Channel, CommandsFactory,
    DeadNodeCleanup, FleetSpec, IpcError, PosesFactory, Reason, RejectStats, Service, ServiceKind,
    ServiceLimits, TelemetryFactory,
};
use super::{FleetPayload, OtherPorts};
use crate::msg::{
    monotonic_ns, monotonic_ns_at, CommandMsg, PerturbMsg, PerturbStatus, PoseEntry,
    PoseStateEntry, PosesHeader, StepRecordHeader, StepRobotEntry,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, PortFactory};
use std::time::{Duration, Instant};

/// How long the start waits for this host's agents to join the step gate once they are all
/// connected (see [`PlantPorts::wait_for_some_agents`]).
const START_JOIN_WAIT: Duration = Duration::from_secs(1);

/// A sleep of [`PlantPorts::wait_commands`] that ran out: where, how long, and its deadline
/// [ns, CLOCK_MONOTONIC] (`u64::MAX` on the listener, whose agents' stamps may be another
/// host's clock: every command found after it counts).
#[derive(Clone, Copy, Debug)]
struct RanOut {
    on_gate: bool,
    slice: Duration,
    deadline_ns: u64,
}

/// How many late wake-ups a plant keeps the details of ([`PlantPorts::late_notes`]).
pub const LATE_NOTES: usize = 8;

/// One sleep of the plant that ran out while a command it waited for was there: a wake-up
/// lost, or one not yet sent when the sleep ended.
#[derive(Clone, Debug, PartialEq)]
pub struct LateWakeup {
    /// The step.
    pub k: u64,
    /// Whether the plant slept on the step gate (else on the commands listener).
    pub on_gate: bool,
    /// The slice the sleep was given.
    pub slice: Duration,
    /// Robots (ids from 1) whose commands the drain after the sleep found.
    pub robots: Vec<usize>,
    /// How long before the sleep ran out the step's last command was published (its
    /// `t_publish_ns`): at most how late the wake-up it owed was, if it was not lost.
    pub published_before_deadline: Duration,
}

impl std::fmt::Display for LateWakeup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let robots: Vec<String> = self.robots.iter().map(usize::to_string).collect();
        write!(
            f,
            "step {}: robot(s) {} found after a {:.1} ms sleep on the {} ran out, the step's \
             last command published {:.0} µs before it did",
            self.k,
            robots.join(", "),
            self.slice.as_secs_f64() * 1e3,
            if self.on_gate {
                "step gate"
            } else {
                "commands listener"
            },
            self.published_before_deadline.as_secs_f64() * 1e6
        )
    }
}

impl LateWakeup {
    /// The plant's end-of-run line for `count` late wake-ups ([`PlantPorts::late_wakeups`]),
    /// before the notes; the long stress (`tests/tests/stress.rs`) sums these counts.
    pub fn count_line(count: u64) -> String {
        format!(
            "{count} late wake-up(s): sleep(s) that ran out with the step's commands published \
             before their deadline (the wake-up lost, or still on its way)"
        )
    }
}

/// The commands of one step as collected by [`PlantPorts::wait_commands`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandSet {
    /// Step the commands belong to.
    pub k: u64,
    /// Command of each agent, index = agent id; `None` = not (yet) received.
    pub commands: Vec<Option<CommandMsg>>,
    /// When the plant took each command out of shared memory [ns, CLOCK_MONOTONIC]; 0 if none.
    pub t_receive_ns: Vec<u64>,
    received: usize,
}

impl CommandSet {
    fn reset(&mut self, k: u64, n: usize) {
        self.k = k;
        self.commands.clear();
        self.commands.resize(n, None);
        self.t_receive_ns.clear();
        self.t_receive_ns.resize(n, 0);
        self.received = 0;
    }

    /// Number of agents whose command of step `k` arrived.
    pub fn received(&self) -> usize {
        self.received
    }

    /// Whether every agent's command arrived.
    pub fn is_complete(&self) -> bool {
        self.received == self.commands.len()
    }

    /// Ids of the agents whose command is missing.
    pub fn missing(&self) -> impl Iterator<Item = u32> + '_ {
        self.commands
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_none())
            .map(|(i, _)| i as u32)
    }
}

struct Names {
    poses: String,
    commands: String,
    commands_event: String,
    commands_board: String,
    perturb: String,
    telemetry: String,
}

/// Ports of the plant process.
pub struct PlantPorts {
    // Ports before the node: fields drop in declaration order, and ports belong to the node.
    poses_pub: Publisher<Service, [PoseStateEntry], PosesHeader>,
    poses_notifier: Notifier<Service>,
    cmd_sub: Subscriber<Service, CommandMsg, ()>,
    cmd_listener: Listener<Service>,
    boards: PlantBoards,
    perturb_sub: Subscriber<Service, PerturbMsg, ()>,
    perturb_listener: Listener<Service>,
    telem_pub: Publisher<Service, [StepRobotEntry], StepRecordHeader>,
    telem_notifier: Notifier<Service>,
    step_gate: PlantGate<FleetPayload>,
    /// Next row of the peers' positions to write (see [`Self::share_peer_positions`]).
    peer_rows_next: Option<u64>,
    poses_service: PosesFactory,
    commands_service: CommandsFactory,
    telemetry_service: TelemetryFactory,
    gate: RecorderGate,
    replies: PerturbReplies,
    node: Node<Service>,
    spec: FleetSpec,
    names: Names,
    set: CommandSet,
    stats: RejectStats,
    controllers: Senders,
    wakeups: u64,
    sleeps_ran_out: u64,
    /// Listener sleeps that ran out while an arrived robot's command lay unread on its board.
    unread_arrivals: u64,
    late_wakeups: u64,
    late_notes: Vec<LateWakeup>,
    raced_timeouts: u64,
    telemetry_wake_every: u64,
    cleanup: DeadNodeCleanup,
    spin: bool,
    trace: StepTrace,
}

impl PlantPorts {
    /// Creates the plant's node (which removes dead nodes' leftovers of this prefix) and ports.
    pub fn create(spec: &FleetSpec) -> Result<Self, IpcError> {
        let (node, cleanup) = create_node_cleaned(spec, "plant")?;
        let lim = ServiceLimits::for_fleet(spec.n);
        let n = spec.n as usize;
        let name = |c, k| spec.name(c, k);
        let names = Names {
            poses: name(Channel::Poses, ServiceKind::Data),
            commands: name(Channel::Commands, ServiceKind::Data),
            commands_event: name(Channel::Commands, ServiceKind::Event),
            commands_board: super::command_board::boards_name(&spec.run),
            perturb: name(Channel::Perturb, ServiceKind::Data),
            telemetry: name(Channel::Telemetry, ServiceKind::Data),
        };

        let poses_service = open_poses(&node, &names.poses, &lim)?;
        let (poses_pub, poses_notifier) = publisher_with_notifier(
            &node,
            spec,
            Channel::Poses,
            &lim,
            poses_service.publisher_builder().initial_max_slice_len(n),
        )?;

        let commands_service = open_commands(&node, &names.commands, &lim)?;
        let (cmd_sub, cmd_listener) = subscriber_with_listener(
            &node,
            spec,
            Channel::Commands,
            &lim,
            commands_service
                .subscriber_builder()
                .buffer_size(lim.plant_commands_buffer),
        )?;

        // Before the step gate: an agent opens its board when it joins the gate.
        let boards = PlantBoards::create(&node, spec);

        let (perturb_sub, perturb_listener) = subscriber_with_listener(
            &node,
            spec,
            Channel::Perturb,
            &lim,
            open_perturb(&node, &names.perturb, &lim)?.subscriber_builder(),
        )?;

        let telemetry_service = open_telemetry(&node, &names.telemetry, &lim)?;
        let (telem_pub, telem_notifier) = publisher_with_notifier(
            &node,
            spec,
            Channel::Telemetry,
            &lim,
            telemetry_service
                .publisher_builder()
                .initial_max_slice_len(n),
        )?;

        let gate = RecorderGate::create(&node, spec)?;
        let step_gate = PlantGate::<FleetPayload>::create(&spec.prefix, &spec.run, spec.n)?;
        step_gate.payload().reset(spec.scenario_hash, spec.n);
        let replies = PerturbReplies::create(&node, spec)?;
        let mut set = CommandSet::default();
        set.reset(0, n);
        Ok(Self {
            poses_pub,
            poses_notifier,
            cmd_sub,
            cmd_listener,
            boards,
            perturb_sub,
            perturb_listener,
            telem_pub,
            telem_notifier,
            step_gate,
            peer_rows_next: None,
            poses_service,
            commands_service,
            telemetry_service,
            gate,
            replies,
            node,
            spec: spec.clone(),
            names,
            set,
            stats: RejectStats::default(),
            controllers: Senders::new(n),
            wakeups: 0,
            sleeps_ran_out: 0,
            unread_arrivals: 0,
            late_wakeups: 0,
            late_notes: Vec::new(),
            raced_timeouts: 0,
            telemetry_wake_every: 1,
            cleanup,
            spin: false,
            trace: StepTrace::default(),
        })
    }

    /// Busy-polls the command buffer instead of sleeping in the listener (`formation-plant
    /// --spin`): one CPU for the plant, no wake-up on the agent → plant hop. Agents still
    /// notify, so blocking and spinning processes interoperate.
    pub fn set_spin(&mut self, spin: bool) {
        self.spin = spin;
    }

    /// In [`Self::wait_commands`], polls with `sched_yield` for up to `poll` before sleeping
    /// on the step gate (`formation-plant --yield-poll-us`; default none).
    pub fn set_yield_poll(&mut self, poll: Duration) {
        self.step_gate.set_yield_poll(poll);
    }

    /// Asks the agents on the step gate to poll it with `sched_yield` for up to `poll` before
    /// they sleep on it (`formation-plant --agent-yield-poll-us`; default none); an agent's
    /// own `--yield-poll-us` overrides it. See [`FleetPayload`].
    pub fn set_agent_yield_poll(&self, poll: Duration) {
        self.step_gate.payload().set_agent_poll(poll);
    }

    /// Number of agents that are ready: they subscribe to poses and have a command notifier.
    /// Counts ports, so it includes a connected monitor on the poses side; the command
    /// notifiers are agents only.
    pub fn agents_connected(&self) -> usize {
        let subscribers = self.poses_service.dynamic_config().number_of_subscribers();
        let publishers = self
            .commands_service
            .dynamic_config()
            .number_of_publishers();
        subscribers.min(publishers)
    }

    /// Number of telemetry subscribers (recorders and watchers) attached.
    pub fn recorders_connected(&self) -> usize {
        self.telemetry_service
            .dynamic_config()
            .number_of_subscribers()
    }

    /// Blocks until a telemetry subscriber (a recorder or watcher) is attached or `timeout`
    /// passes; returns whether one is. Polls the port count every 10 ms: nothing notifies a
    /// new subscriber. A termination request is [`IpcError::Interrupted`].
    pub fn wait_for_recorder(&self, timeout: Duration) -> Result<bool, IpcError> {
        let end = Instant::now() + timeout;
        while self.recorders_connected() == 0 {
            if Instant::now() >= end {
                return Ok(false);
            }
            if self.node.wait(Duration::from_millis(10)).is_err() {
                return Err(IpcError::Interrupted {
                    service: self.names.telemetry.clone(),
                });
            }
        }
        Ok(true)
    }

    /// Blocks until all n agents are connected or `timeout` passes; returns whether they are.
    ///
    /// Publishing step 0 before an agent subscribed would leave that agent without poses
    /// (history only reaches a subscriber when the plant publishes again), so lockstep runs
    /// rendezvous here first. Agents create their command port last, and every new command
    /// notifier wakes the plant's command listener, so this sleeps on the listener; the 50 ms
    /// re-check only covers an agent that attached before the listener existed.
    pub fn wait_for_agents(&mut self, timeout: Duration) -> Result<bool, IpcError> {
        self.wait_for_some_agents(self.spec.n as usize, timeout)
    }

    /// [`Self::wait_for_agents`] for `expected` of the n agents (a fleet started without
    /// some robots). Once they are connected it gives this host's agents up to
    /// [`START_JOIN_WAIT`] to join the step gate and looks up their command boards' writers, so
    /// that neither happens in the first steps.
    pub fn wait_for_some_agents(
        &mut self,
        expected: usize,
        timeout: Duration,
    ) -> Result<bool, IpcError> {
        let end = Instant::now() + timeout;
        loop {
            if self.agents_connected() >= expected {
                let publishers = Senders::publishers_of(&self.commands_service);
                self.controllers.prime(&publishers, &self.node);
                self.wait_for_local_joins(end)?;
                self.boards.prime(&self.node, &self.spec.run);
                return Ok(true);
            }
            let now = Instant::now();
            if now >= end {
                return Ok(false);
            }
            // A signal that landed between two waits interrupted neither.
            if super::shutdown::take_request() {
                return Err(IpcError::Interrupted {
                    service: self.names.commands_event.clone(),
                });
            }
            let slice = (end - now).min(Duration::from_millis(50));
            super::timed_wait(&self.cmd_listener, |_| {}, slice)
                .map_err(|e| wait_err(&self.names.commands_event, e))?;
        }
    }

    /// Gives the agents of this host until `end`, at most [`START_JOIN_WAIT`], to join the step
    /// gate. An agent opens its command board before it joins, so this keeps that work (a
    /// service open and a writer port, milliseconds each, on two vCPUs for 64 agents) out of
    /// the first steps: at n = 64 in real time, 26-62 robots missed each of steps 0 to 4
    /// without it. An agent that has not joined by then joins while time runs, as before.
    fn wait_for_local_joins(&mut self, end: Instant) -> Result<(), IpcError> {
        let local = self.controllers.local_agents(&self.spec.run);
        let end = end.min(Instant::now() + START_JOIN_WAIT);
        while !local.iter().all(|&i| self.step_gate.joined(i)) {
            if Instant::now() >= end {
                let late = local.iter().filter(|&&i| !self.step_gate.joined(i)).count();
                tracing::debug!("{late} local agent(s) not on the step gate when time starts");
                return Ok(());
            }
            if self.node.wait(Duration::from_millis(1)).is_err() {
                return Err(IpcError::Interrupted {
                    service: self.names.commands_event.clone(),
                });
            }
        }
        Ok(())
    }

    /// Publishes the poses and membership states of step `k` at simulation time `t` [s], in
    /// membership epoch `epoch`, in one sample and wakes every agent: the ones on the step gate
    /// with one `FUTEX_WAKE`, everyone else (the bridge, clients, agents not on the gate) with
    /// one notify of the poses event, which costs no system call when nobody listens on it.
    /// Opens step `k` for [`Self::wait_commands`]. Returns the publish timestamp [ns,
    /// CLOCK_MONOTONIC].
    pub fn publish_poses(
        &mut self,
        k: u64,
        t: f64,
        epoch: u64,
        poses: &[PoseStateEntry],
    ) -> Result<u64, IpcError> {
        let n = self.spec.n;
        if poses.len() != n as usize {
            return Err(IpcError::WrongLength {
                what: "poses",
                got: poses.len(),
                n,
            });
        }
        // Armed before the sample is out: an agent's arrival for k must find its slot armed.
        self.step_gate.arm_joined(k)?;
        let mut sample = self
            .poses_pub
            .loan_slice_uninit(poses.len())
            .map_err(|e| io_err("loan", &self.names.poses)(boxed(e)))?;
        let t_publish_ns = monotonic_ns();
        *sample.user_header_mut() = PosesHeader {
            k,
            scenario_hash: self.spec.scenario_hash,
            t,
            t_publish_ns,
            epoch,
            n,
            _reserved: 0,
        };
        let delivered = sample
            .write_from_slice(poses)
            .send()
            .map_err(|e| io_err("send", &self.names.poses)(boxed(e)))?;
        self.set.reset(k, n as usize);
        // Counted once a step here rather than in every agent (see `super::fleet_payload`).
        self.step_gate
            .payload()
            .set_other_ports(OtherPorts::from_counts(
                self.poses_service.dynamic_config().number_of_publishers(),
                self.commands_service
                    .dynamic_config()
                    .number_of_subscribers(),
            ));
        self.step_gate.release(k)?;
        let notified = self
            .poses_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names.poses)(boxed(e)))?;
        self.trace.record(TraceEvent::PosesSent {
            k,
            delivered: delivered as u32,
            notified: notified as u32,
        });
        Ok(t_publish_ns)
    }

    /// After [`Self::publish_poses`] of step `k`: writes the peers' reference positions of
    /// the steps up to k + [`AHEAD`] that are not written yet (one row a step once running) to
    /// the step gate, where the agents read them instead of computing them. `model` must be
    /// the scenario this plant runs (its hash is the one the agents check).
    pub fn share_peer_positions(&mut self, k: u64, model: &crate::sim::FleetModel) {
        let last = k.saturating_add(AHEAD);
        let first = match self.peer_rows_next {
            Some(next) if (k + 1..=last + 1).contains(&next) => next,
            _ => k + 1,
        };
        let table = self.step_gate.payload().peers();
        for row in first..=last {
            table.write(
                row,
                (0..model.n()).map(|j| model.reference_position(j, row)),
            );
        }
        self.peer_rows_next = Some(last + 1);
    }

    /// Collects the commands of the step opened by the last [`Self::publish_poses`] until all
    /// n are there or `deadline` passes (`None`: lockstep, wait for all).
    ///
    /// The commands subscriber is the truth; the wake-ups come in two phases. While an agent
    /// armed on the step gate has not arrived, the plant sleeps on the gate (one `FUTEX_WAKE`
    /// from the last of them); once the gate's fan-in is complete and commands are still
    /// missing (agents not on the gate: remote ones behind the bridge, or one that joined
    /// after the step was armed), it sleeps in the command listener (one `recvfrom` with
    /// timeout on a unix datagram socket in 0.10), which those agents notify. Samples are
    /// drained before every sleep, and agents send before they arrive or notify, so nothing
    /// is missed. A wake-up lost anyway (iceoryx2's event state can end up "notified" on an
    /// empty socket when several notifiers race; see docs/iceoryx2-notes.md) costs little:
    /// after a wake-up the plant sleeps at most [`super::PLANT_WAIT_SLICE`], each further
    /// sleep without one doubles up to [`super::PLANT_WAIT_SLICE_MAX`], the buffer is
    /// re-checked after each, and a command found only then is counted in
    /// [`Self::late_wakeups`] (with the ones whose wake-up was merely late) if the sleep was
    /// owed a wake-up: on the gate only when the gate's look at the timeout found the fan-in
    /// complete ([`Wait::Late`]: a slice that ran out while agents were still answering owed
    /// none), and then only if the step's last command was published before the sleep's
    /// deadline (else [`Self::raced_timeouts`]); on the listener always.
    pub fn wait_commands(&mut self, deadline: Option<Instant>) -> Result<&CommandSet, IpcError> {
        if self.spin {
            return self.spin_commands(deadline);
        }
        // A sleep that ran out with what it waited for there (the gate's `Late`), or any on
        // the listener: the next drain judges whether it was owed a wake-up.
        let mut owed: Option<RanOut> = None;
        let mut cap = super::PLANT_WAIT_SLICE;
        loop {
            let before = self.set.received;
            let fanin_before = self.step_gate.complete(self.set.k);
            // Only after a sleep that ran out: nothing is allocated on a step's usual path.
            let owed_now = owed.take();
            let missing: Vec<u32> = match owed_now {
                Some(_) => self.set.missing().collect(),
                None => Vec::new(),
            };
            self.drain_commands()?;
            if let Some(ran_out) = owed_now.filter(|_| self.set.received > before) {
                self.judge_late(ran_out, &missing);
            }
            if self.set.is_complete() {
                break;
            }
            // One reading decides: read twice, an arrival between the reads sent the plant to
            // the commands listener, which no agent on the gate notifies, with the arrival's
            // command on its board unread (n = 64: 1 step in 30-100 waited out a slice).
            let fanin_now = self.step_gate.complete(self.set.k);
            // The last arrival came during the drain, maybe after its board was read.
            if fanin_now && !fanin_before {
                continue;
            }
            let slice = match deadline {
                None => cap,
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => left.min(cap),
                    _ => break,
                },
            };
            let events: u64;
            let slept_out: bool;
            // Before every sleep, on the gate (whose futex is restarted after a signal) and on
            // the listener (which sees only a signal that lands during its syscall).
            if super::shutdown::take_request() {
                return Err(IpcError::Interrupted {
                    service: self.names.commands_event.clone(),
                });
            }
            if !fanin_now {
                let woke = self.step_gate.wait_arrivals(self.set.k, slice)?;
                slept_out = matches!(woke, Wait::TimedOut | Wait::Late(_));
                // The gate wakes the plant only for the last arrival: a slice that ran out
                // while agents were still answering owed no wake-up (under load that is most
                // of them), one that ran out with the fan-in complete did. The gate's own
                // check at the timeout decides, not a later look: an arrival after it, while
                // the plant was preempted on its way back, owed this sleep nothing.
                owed = match woke {
                    Wait::Late(deadline) => Some(RanOut {
                        on_gate: true,
                        slice,
                        deadline_ns: monotonic_ns_at(deadline),
                    }),
                    _ => None,
                };
                events = u64::from(!slept_out);
            } else {
                let started = Instant::now();
                let res = super::timed_wait(&self.cmd_listener, |_| {}, slice);
                events = super::not_a_termination(res, &self.node)
                    .map_err(|e| wait_err(&self.names.commands_event, e))?;
                slept_out = events == 0 && started.elapsed() >= slice;
                // Every remote agent notifies: any command found after this ran out was owed.
                // No deadline test: a remote agent's stamp is another host's clock.
                owed = slept_out.then_some(RanOut {
                    on_gate: false,
                    slice,
                    deadline_ns: u64::MAX,
                });
                if slept_out {
                    self.count_unread_arrivals();
                }
            }
            if slept_out {
                self.sleeps_ran_out += 1;
            } else {
                self.wakeups += 1;
            }
            // The race that loses a wake-up follows a wake-up (a notifier preempted between
            // its send and its state update): sleep briefly right after one, and longer the
            // longer nothing comes, so a missing agent costs a few wake-ups per step, not one
            // per millisecond.
            cap = if slept_out {
                (cap * 2).min(super::PLANT_WAIT_SLICE_MAX)
            } else {
                super::PLANT_WAIT_SLICE
            };
            self.trace.record(if slept_out {
                TraceEvent::TimedOut
            } else {
                TraceEvent::Woke {
                    events: events as u32,
                }
            });
        }
        if !self.set.is_complete() {
            for i in 0..self.set.commands.len() {
                if self.set.commands[i].is_none() {
                    self.boards.renew_if_left(i, &self.node, &self.spec);
                }
            }
        }
        Ok(&self.set)
    }

    /// After a sleep ran out and the drain found commands of the robots in `missing` (those
    /// still missing before it): a late wake-up if every command the step has was published
    /// before the sleep's deadline ([`Self::late_wakeups`], with a [`LateWakeup`] note for the
    /// first [`LATE_NOTES`]), else a timeout that ran out as they came
    /// ([`Self::raced_timeouts`]). The step's last stamp, not only the found ones': the
    /// arrival that completed the fan-in came after every agent's stamp, and its command may
    /// have been read before the sleep.
    fn judge_late(&mut self, ran_out: RanOut, missing: &[u32]) {
        let robots: Vec<usize> = missing
            .iter()
            .filter(|&&i| {
                self.set
                    .commands
                    .get(i as usize)
                    .is_some_and(Option::is_some)
            })
            .map(|&i| i as usize + 1)
            .collect();
        let last = self
            .set
            .commands
            .iter()
            .flatten()
            .map(|c| c.t_publish_ns)
            .max();
        let Some(last) = last.filter(|_| !robots.is_empty()) else {
            return;
        };
        if last > ran_out.deadline_ns {
            self.raced_timeouts += 1;
            return;
        }
        self.late_wakeups += 1;
        self.trace.record(TraceEvent::LateWakeup);
        if self.late_notes.len() < LATE_NOTES {
            self.late_notes.push(LateWakeup {
                k: self.set.k,
                on_gate: ran_out.on_gate,
                slice: ran_out.slice,
                robots,
                published_before_deadline: Duration::from_nanos(
                    ran_out.deadline_ns.saturating_sub(last),
                ),
            });
        }
    }

    /// After a listener sleep ran out: counts the robots whose command the plant had no reason
    /// to sleep for, arrived on the gate with the open step on their board. None wake the
    /// listener, so each is a slice lost by the plant itself; [`Self::unread_arrivals`].
    fn count_unread_arrivals(&mut self) {
        let k = self.set.k;
        for i in 0..self.set.commands.len() {
            if self.set.commands[i].is_none()
                && self.step_gate.arrived(i as u32, k)
                && self.boards.unread(i, k)
            {
                self.unread_arrivals += 1;
                tracing::debug!(
                    "step {k}: robot {}'s command lay unread on its board",
                    i + 1
                );
            }
        }
    }

    fn spin_commands(&mut self, deadline: Option<Instant>) -> Result<&CommandSet, IpcError> {
        let mut polls: u32 = 0;
        loop {
            self.drain_commands()?;
            if self.set.is_complete() {
                // Keeps the notification state idle (see `AgentPorts::set_spin`).
                self.cmd_listener
                    .try_wait(|_| {})
                    .map_err(|e| wait_err(&self.names.commands_event, e))?;
                return Ok(&self.set);
            }
            polls = polls.wrapping_add(1);
            // The deadline is checked often (a vDSO clock read) so a real-time step ends on
            // time; the signal check is a syscall, so it is rare.
            if polls.is_multiple_of(64) && deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(&self.set);
            }
            if polls.is_multiple_of(16384) && self.node.wait(Duration::ZERO).is_err() {
                return Err(IpcError::Interrupted {
                    service: self.names.commands_event.clone(),
                });
            }
            std::hint::spin_loop();
        }
    }

    /// The commands collected so far for the current step.
    pub fn commands(&self) -> &CommandSet {
        &self.set
    }

    /// Takes every buffered command, filing the open step's into its set. The buffer is
    /// drained to the end even once the set is complete: iceoryx2 receives from the first
    /// publisher with data, so a foreign or duplicate sample behind the agents' would
    /// otherwise wait there, and be judged a late one, or never be seen.
    fn drain_commands(&mut self) -> Result<(), IpcError> {
        self.read_boards();
        while let Some(sample) = self
            .cmd_sub
            .receive()
            .map_err(|e| io_err("receive", &self.names.commands)(boxed(e)))?
        {
            let cmd = *sample.payload();
            let from = (
                sample.header().publisher_id(),
                iceoryx2::service::header::payload_header::PayloadHeader::node_id(sample.header()),
            );
            drop(sample);
            // An agent on its board writes it there before it publishes the sample (only
            // while others read the commands too): the board's value is taken, and the sample
            // is that command again, not a second one.
            let i = cmd.agent_id as usize;
            if self.set.commands.get(i).is_some_and(Option::is_none) {
                self.read_board(i);
            }
            if self.boards.is_copy(i, &cmd) {
                continue;
            }
            // One reading for the command's receive time and its trace event.
            let now = monotonic_ns();
            let accepted = self.accept_command(&cmd, from, now);
            self.trace_command(now, &cmd, accepted);
        }
        Ok(())
    }

    fn trace_command(&mut self, now: u64, cmd: &CommandMsg, accepted: bool) {
        let (k, agent) = (cmd.k, cmd.agent_id);
        self.trace.record_at(
            now,
            if accepted {
                TraceEvent::CommandAccepted { k, agent }
            } else {
                TraceEvent::CommandRejected { k, agent }
            },
        );
    }

    /// Takes the open step's command of every robot still missing from its board (see
    /// [`super::command_board`]).
    fn read_boards(&mut self) {
        if self.set.is_complete() {
            return;
        }
        for i in 0..self.set.commands.len() {
            if self.set.commands[i].is_none() {
                self.read_board(i);
            }
        }
    }

    /// Takes robot `i`'s command of the open step from its board if it is there, with the
    /// checks a sample gets (the writer's node instead of the publisher's).
    fn read_board(&mut self, i: usize) {
        let k = self.set.k;
        let Some(cmd) = self.boards.read(i, k) else {
            return;
        };
        let now = monotonic_ns();
        let who = robot(i as u32);
        // In the order a sample's checks run: contents first, then the sender.
        let refused = if cmd.agent_id as usize != i {
            Some((
                Reason::UnknownAgent,
                format!(
                    "robot {who}'s board holds a command of robot {}",
                    robot(cmd.agent_id)
                ),
            ))
        } else {
            self.refusal(&cmd)
        };
        let refused = refused.or_else(|| {
            let writer = self.boards.writer_check(i, k, &self.node, &self.spec.run);
            writer.err().map(|origin| {
                (
                    Reason::NotFromController,
                    format!(
                        "robot {who} step {k} on its board from {origin}, not from robot {who}'s controller"
                    ),
                )
            })
        });
        let accepted = refused.is_none();
        match refused {
            Some((reason, detail)) => {
                let service = &self.names.commands_board;
                self.stats.reject(reason, service, format_args!("{detail}"));
            }
            None => {
                self.file_command(i, cmd, now);
                self.boards.took(i, cmd);
            }
        }
        self.trace_command(now, &cmd, accepted);
    }

    /// Why `cmd` cannot be the open step's command whoever sent it (another scenario, no such
    /// robot, not finite, another step), or `None`.
    fn refusal(&mut self, cmd: &CommandMsg) -> Option<(Reason, String)> {
        let who = robot(cmd.agent_id);
        let open = self.set.k;
        let reject = |reason, detail: std::fmt::Arguments| Some((reason, detail.to_string()));
        if cmd.scenario_hash != self.spec.scenario_hash {
            self.stats.last_foreign_hash = Some(cmd.scenario_hash);
            reject(
                Reason::ForeignScenario,
                format_args!(
                    "robot {who} step {} has scenario hash {:#018x}, expected {:#018x}",
                    cmd.k, cmd.scenario_hash, self.spec.scenario_hash
                ),
            )
        } else if cmd.agent_id >= self.spec.n {
            reject(
                Reason::UnknownAgent,
                format_args!("robot {who} step {} (robots 1..={})", cmd.k, self.spec.n),
            )
        } else if !cmd.v.is_finite() || !cmd.w.is_finite() {
            reject(
                Reason::NonFinite,
                format_args!("robot {who} step {}: v = {}, w = {}", cmd.k, cmd.v, cmd.w),
            )
        } else if cmd.k < open {
            reject(
                Reason::Late,
                format_args!("robot {who} step {} arrived during step {open}", cmd.k),
            )
        } else if cmd.k > open {
            reject(
                Reason::FutureStep,
                format_args!("robot {who} step {} during step {open}", cmd.k),
            )
        } else {
            None
        }
    }

    /// Files robot `i`'s command `cmd`, taken at `t_receive_ns`, into the open step's set.
    fn file_command(&mut self, i: usize, cmd: CommandMsg, t_receive_ns: u64) {
        let set = &mut self.set;
        set.commands[i] = Some(cmd);
        set.t_receive_ns[i] = t_receive_ns;
        set.received += 1;
    }

    /// Files `cmd`, taken at `t_receive_ns`, into the open step's set, or counts and logs why
    /// not; returns which. `from` is the sample's publisher and node (see [`Senders`]).
    fn accept_command(
        &mut self,
        cmd: &CommandMsg,
        from: (
            iceoryx2::identifiers::UniquePublisherId,
            iceoryx2::identifiers::UniqueNodeId,
        ),
        t_receive_ns: u64,
    ) -> bool {
        if let Some((reason, detail)) = self.refusal(cmd) {
            let service = &self.names.commands;
            self.stats.reject(reason, service, format_args!("{detail}"));
            return false;
        }
        let service = self.names.commands.as_str();
        let who = robot(cmd.agent_id);
        let set = &self.set;
        let i = cmd.agent_id as usize;
        let commands = &self.commands_service;
        let connected = |p| super::sender::publishes(commands, p);
        // Asked only when the publisher is not the bound one (rare): no allocation per step.
        let may_hold = |r: &str| r == "bridge" || r == format!("agent-{i}");
        match self.controllers.check(
            i,
            from.0,
            from.1,
            &self.node,
            &self.spec.run,
            may_hold,
            connected,
        ) {
            Verdict::Accept => {}
            Verdict::Bound => {
                let origin = self.controllers.origin(from.0, from.1, &self.node);
                tracing::info!("step {}: robot {who}'s controller is {origin}", set.k);
            }
            Verdict::Refuse => {
                let origin = self.controllers.origin(from.0, from.1, &self.node);
                self.stats.reject(
                    Reason::NotFromController,
                    service,
                    format_args!(
                        "robot {who} step {} from {origin}, not from robot {who}'s controller",
                        cmd.k
                    ),
                );
                return false;
            }
        }
        if self.set.commands[i].is_some() {
            self.stats.reject(
                Reason::Duplicate,
                service,
                format_args!("robot {who} step {} twice", cmd.k),
            );
            return false;
        }
        self.file_command(i, *cmd, t_receive_ns);
        true
    }

    /// Moves every pending, well-formed perturb request into `out`; returns how many were
    /// added. A request no plant could apply (another scenario, no such robot, unknown kind,
    /// non-finite values) is answered at once on `perturb_reply` as refused at step `k`
    /// (time `t`, the robots' `poses`) and counted; the caller answers the others with
    /// [`Self::answer_perturb`].
    pub fn recv_perturbs(
        &mut self,
        (k, t): (u64, f64),
        poses: &[PoseEntry],
        out: &mut Vec<PerturbMsg>,
    ) -> Result<usize, IpcError> {
        let before = out.len();
        let mut received = 0;
        while let Some(sample) = self
            .perturb_sub
            .receive()
            .map_err(|e| io_err("receive", &self.names.perturb)(boxed(e)))?
        {
            let p = *sample.payload();
            drop(sample);
            received += 1;
            match super::wire_refusal(&p, &self.spec) {
                None => out.push(p),
                Some((status, detail)) => {
                    if status == PerturbStatus::ForeignScenario {
                        self.stats.last_foreign_hash = Some(p.scenario_hash);
                    }
                    let pose = poses.get(p.agent_id as usize).copied().unwrap_or_default();
                    self.answer_perturb(&p, (k, t), pose, status, &detail)?;
                }
            }
        }
        // The samples are the truth; their wake-ups are only cleared (so the socket never
        // fills) when a request came, which spares the loop a system call on every step.
        if received > 0 {
            self.perturb_listener
                .try_wait(|_| {})
                .map_err(|e| wait_err(&self.names.perturb, e))?;
        }
        Ok(out.len() - before)
    }

    /// Answers `request` on `perturb_reply`: accepted at step `k` (time `t`) with the robot's
    /// new `pose`, or refused with `status` (its unchanged pose), counted under the refusal's
    /// reason with `detail`.
    pub fn answer_perturb(
        &mut self,
        request: &PerturbMsg,
        (k, t): (u64, f64),
        pose: PoseEntry,
        status: PerturbStatus,
        detail: &str,
    ) -> Result<(), IpcError> {
        if let Some(reason) = super::reason_of(status) {
            self.stats
                .reject(reason, &self.names.perturb, format_args!("{detail}"));
        }
        let reply = super::perturb_reply(request, self.spec.scenario_hash, (k, t), pose, status);
        self.replies.send(reply)
    }

    /// Publishes the plant's record of step `k` (one entry per robot) and wakes the monitor.
    /// Never blocks: a monitor that does not keep up loses its oldest records.
    pub fn publish_telemetry(
        &mut self,
        k: u64,
        t: f64,
        loop_latency_ns: u64,
        robots: &[StepRobotEntry],
    ) -> Result<(), IpcError> {
        let n = self.spec.n;
        if robots.len() != n as usize {
            return Err(IpcError::WrongLength {
                what: "telemetry",
                got: robots.len(),
                n,
            });
        }
        let service = self.names.telemetry.as_str();
        let mut sample = self
            .telem_pub
            .loan_slice_uninit(robots.len())
            .map_err(|e| io_err("loan", service)(boxed(e)))?;
        *sample.user_header_mut() = StepRecordHeader {
            k,
            scenario_hash: self.spec.scenario_hash,
            t,
            t_publish_ns: monotonic_ns(),
            loop_latency_ns,
            n,
            misses: robots.iter().filter(|r| r.missed != 0).count() as u32,
        };
        let delivered = sample
            .write_from_slice(robots)
            .send()
            .map_err(|e| io_err("send", service)(boxed(e)))?;
        self.trace.record(TraceEvent::TelemetrySent {
            k,
            delivered: delivered as u32,
        });
        if k.is_multiple_of(self.telemetry_wake_every) {
            self.wake_monitors()?;
        }
        Ok(())
    }

    /// Wakes the monitors only every `every` steps (≥ 1; default 1). A recorder needs no wake
    /// per step — its buffer holds [`super::TELEMETRY_BUFFER`] records — and on a machine with
    /// fewer cores than processes every wake-up the loop spares is CPU the agents get. Call
    /// [`Self::wake_monitors`] after the last step.
    pub fn set_telemetry_wake_every(&mut self, every: u64) {
        self.telemetry_wake_every = every.max(1);
    }

    /// Lockstep back-pressure (see [`RecorderGate`]). Before step 0 (`k = None`): waits until
    /// every recorder that publishes progress has acknowledged once, i.e. is connected. Before
    /// step `k`: waits while a recorder is more than [`super::RECORDER_WINDOW`] steps behind.
    /// Either ends when the recorders are there or none made progress for `timeout`. Real
    /// time never calls this: there a slow recorder loses records, never the loop its deadline.
    pub fn hold_recorders(&mut self, k: Option<u64>, timeout: Duration) -> Result<Gate, IpcError> {
        let Self {
            gate,
            node,
            stats,
            telem_notifier,
            names,
            ..
        } = self;
        let wake = || wake(telem_notifier, &names.telemetry);
        match k {
            None => gate.hold_start(node, timeout, stats, wake),
            Some(k) => gate.hold_step(k, node, timeout, stats, wake),
        }
    }

    /// Recorders (`formation-monitor record`) attached now; watchers are not counted.
    pub fn recorders_attached(&self) -> usize {
        self.gate.recorders()
    }

    /// How often a lockstep plant waited for a recorder.
    pub fn recorder_holds(&self) -> u64 {
        self.gate.holds()
    }

    /// Wakes every monitor now (after the last step, so they see it without waiting).
    pub fn wake_monitors(&mut self) -> Result<(), IpcError> {
        wake(&self.telem_notifier, &self.names.telemetry)
    }

    /// Tells every agent and monitor that the run is over (see [`super::shutdown`]): notifies
    /// [`super::shutdown::END_OF_RUN_EVENT`] on `poses.event` and `telemetry.event`, after the
    /// last telemetry sample. Returns how many listeners it reached.
    pub fn announce_end(&mut self) -> Result<usize, IpcError> {
        // The agents on the step gate listen to no event: leaving the gate is their end.
        self.step_gate.leave();
        let end = super::shutdown::end_of_run();
        let agents = self
            .poses_notifier
            .notify_with_custom_event_id(end)
            .map_err(|e| io_err("notify", &self.names.poses)(boxed(e)))?;
        let monitors = self
            .telem_notifier
            .notify_with_custom_event_id(end)
            .map_err(|e| io_err("notify", &self.names.telemetry)(boxed(e)))?;
        Ok(agents + monitors)
    }

    /// The plant's step trace (see [`StepTrace`]).
    pub fn trace(&self) -> &StepTrace {
        &self.trace
    }

    /// Rejections so far.
    pub fn stats(&self) -> &RejectStats {
        &self.stats
    }

    /// How often the command wait was woken by a notification (for checking that the plant
    /// does not spin); the bounded sleeps that ran out are [`Self::sleeps_ran_out`].
    pub fn wakeups(&self) -> u64 {
        self.wakeups
    }

    /// How often a bounded sleep of the command wait ran out without a wake-up: each sleep
    /// doubles while nothing comes, so a missing agent costs a few per step.
    pub fn sleeps_ran_out(&self) -> u64 {
        self.sleeps_ran_out
    }

    /// Sleeps that ran out though owed a wake-up, with commands published before their
    /// deadline found after them (see [`Self::wait_commands`]): the wake-up was lost, or was
    /// still in flight (the agent preempted between its publish and its arrival or notify)
    /// when the sleep ended.
    pub fn late_wakeups(&self) -> u64 {
        self.late_wakeups
    }

    /// Gate sleeps that ran out as the commands they waited for came: the step's last command
    /// was published after the sleep's deadline, so it owed no wake-up. Under CPU contention
    /// these are most of the gate sleeps that end at their timeout with the fan-in complete
    /// (a plant preempted as its sleep returns).
    pub fn raced_timeouts(&self) -> u64 {
        self.raced_timeouts
    }

    /// The first [`LATE_NOTES`] late wake-ups of [`Self::late_wakeups`], in order.
    pub fn late_notes(&self) -> &[LateWakeup] {
        &self.late_notes
    }

    /// What the start-up dead-node cleanup did.
    pub fn dead_node_cleanup(&self) -> DeadNodeCleanup {
        self.cleanup
    }

    /// Commands of robots that had arrived on the step gate, found on their boards only after
    /// a sleep on the commands listener ran out (which no agent on the gate notifies). The
    /// drain after a complete fan-in reads every arrived robot's board, so this stays 0; it
    /// counted 1 step in 30-100 at n = 64 when the plant read the fan-in twice.
    pub fn unread_arrivals(&self) -> u64 {
        self.unread_arrivals
    }

    /// Commands taken from the robots' boards rather than from `commands` samples (see
    /// [`super::command_board`]).
    pub fn board_commands(&self) -> u64 {
        self.boards.taken()
    }

    /// The iceoryx2 node, e.g. for `node.wait(..)` signal handling in the plant's loop.
    pub fn node(&self) -> &Node<Service> {
        &self.node
    }
}

fn wake(notifier: &Notifier<Service>, service: &str) -> Result<(), IpcError> {
    notifier
        .notify()
        .map(|_| ())
        .map_err(|e| io_err("notify", service)(boxed(e)))
}
