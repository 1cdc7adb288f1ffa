//! The fleet's [`Driver`] of the step engine: the agent processes answer over iceoryx2, the
//! clock is the lockstep rendezvous or the wall-clock tick. Everything else of a step (the
//! schedule, the policy, the clamp, the integration) is [`formation::engine`]'s, shared with
//! the in-process run.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use formation::engine::{Driver, Flow, Refusal, Settled, StepEngine, StepView};
use formation::ipc::{shutdown, Gate, IpcError, PlantPorts};
use formation::kinematics::{Command, Pose, Reposition};
use formation::membership::{self, Change, Event, State};
use formation::msg::{
    PerturbKind, PerturbMsg, PerturbStatus, PoseEntry, PoseStateEntry, StepRobotEntry,
    FLAG_CLAMPED_V, FLAG_CLAMPED_W, FLAG_REPOSITIONED, FLAG_STOPPED,
};
use formation::sim::FleetModel;
use formation::stats::{LatencyHistogram, LoopWindow};
use formation::ticks::Schedule;

use crate::doctor::Doctor;
use crate::fleet::FleetOptions;
use crate::miss_log::MissLog;

/// What the run saw, for the closing report.
#[derive(Debug, Default)]
pub struct Stats {
    /// Poses published → last command of the step received.
    pub loop_latency: LatencyHistogram,
    /// Poses published → agent awake.
    pub wake: LatencyHistogram,
    /// Agent awake → command published.
    pub compute: LatencyHistogram,
    /// Command published → taken by the plant.
    pub ret: LatencyHistogram,
    /// Ticks that started more than one period late: the schedule moved on at each
    /// ([`formation::ticks`]).
    pub overruns: u64,
    /// How far the schedule moved on in all.
    pub slipped: Duration,
    /// Repositioning requests applied.
    pub perturbs_applied: u64,
}

/// The plant's side of a fleet run: its ports, its clock and what it measures.
pub struct Fleet<'p> {
    ports: &'p mut PlantPorts,
    opts: &'p FleetOptions,
    /// The scenario's model: its peers' positions go to the agents through the step gate.
    model: &'p FleetModel,
    doctor: Doctor,
    t0: Instant,
    /// The real-time schedule; unused in lockstep.
    schedule: Schedule,
    /// When the current step's commands are due (real time).
    deadline: Instant,
    /// When the step's poses were published and its commands collected [ns, CLOCK_MONOTONIC].
    t_pub: u64,
    t_done: u64,
    complete: bool,
    entries: Vec<PoseStateEntry>,
    telemetry: Vec<StepRobotEntry>,
    perturbs: Vec<PerturbMsg>,
    /// The poses before this boundary's requests, for the replies.
    before_requests: Vec<PoseEntry>,
    /// What the run saw.
    pub stats: Stats,
    /// The plant's CPU from time started to the last step (its start and exit left out).
    cpu: LoopWindow,
    /// The robots in the formation whose command missed this step's deadline, gathered by
    /// [`Self::robot_entry`] (real time).
    missed: Vec<usize>,
    miss_log: MissLog,
}

impl<'p> Fleet<'p> {
    /// A driver for `n` robots on `ports`; time starts now.
    pub fn new(
        ports: &'p mut PlantPorts,
        opts: &'p FleetOptions,
        model: &'p FleetModel,
    ) -> anyhow::Result<Self> {
        let n = model.n();
        let doctor = Doctor::start(&opts.spec.prefix, &opts.spec.run)?;
        let now = Instant::now();
        Ok(Self {
            ports,
            opts,
            model,
            doctor,
            t0: now,
            schedule: Schedule::new(opts.period),
            deadline: now,
            t_pub: 0,
            t_done: 0,
            complete: true,
            entries: vec![PoseStateEntry::default(); n],
            telemetry: vec![StepRobotEntry::default(); n],
            perturbs: Vec::new(),
            before_requests: vec![PoseEntry::default(); n],
            stats: Stats::default(),
            cpu: LoopWindow::started(),
            missed: Vec::with_capacity(n),
            miss_log: MissLog::default(),
        })
    }

    /// When time started.
    pub fn started(&self) -> Instant {
        self.t0
    }

    /// The last step is done: ends the loop's CPU window (see [`Self::loop_cpu_us`]).
    pub fn stop_loop_cpu(&mut self) {
        self.cpu.stop();
    }

    /// CPU time of the plant process (all threads, the doctor's included) from time started
    /// to [`Self::stop_loop_cpu`], µs.
    pub fn loop_cpu_us(&self) -> f64 {
        self.cpu.cpu_us()
    }

    /// Heap allocations of the plant process in the same window (None: not counted).
    pub fn loop_allocations(&self) -> Option<u64> {
        self.cpu.allocations()
    }

    /// After the last step: lets the doctor finish its reports, and wakes the monitors for the
    /// last telemetry samples (they are woken only every few steps while time runs).
    pub fn close(&mut self) -> Result<(), IpcError> {
        if let Some(line) = self.miss_log.finish() {
            tracing::warn!("{line}");
        }
        self.doctor.finish();
        self.ports.wake_monitors()
    }

    /// The plant's ports, for the end report.
    pub fn ports(&self) -> &PlantPorts {
        self.ports
    }

    /// Answers one perturb request of this boundary, applying it through `engine`.
    fn request(
        &mut self,
        engine: &mut StepEngine<'_>,
        p: &PerturbMsg,
        step: (u64, f64),
    ) -> anyhow::Result<()> {
        let i = p.agent_id as usize;
        let k = step.0;
        if let Some(event) = membership_event(p) {
            if i >= engine.members().n() {
                tracing::warn!(
                    "step {k}: refused a {} request: robot {} does not exist (the fleet has 1..={})",
                    event.name(),
                    i + 1,
                    engine.members().n()
                );
            } else {
                engine.apply(i, event);
            }
            // Leave and join are answered as accepted: the change itself shows in the poses'
            // states from the next step (a join of a robot without a controller waits for it).
            let pose = self.before_requests.get(i).copied().unwrap_or_default();
            return self
                .ports
                .answer_perturb(p, step, pose, PerturbStatus::Accepted, "")
                .context("answering a membership request");
        }
        let (status, why) = match reposition(engine, p, self.opts.max_perturb) {
            Ok(r) => {
                self.stats.perturbs_applied += 1;
                tracing::info!(
                    "step {k}: robot {} repositioned by request {} ({r})",
                    i + 1,
                    p.request_id
                );
                (PerturbStatus::Accepted, String::new())
            }
            Err((status, why)) => {
                tracing::warn!(
                    "step {k}: refused a perturb request ({}): {why}",
                    status.label()
                );
                (status, why)
            }
        };
        let pose = engine.poses().get(i).map(entry_of).unwrap_or_default();
        self.ports
            .answer_perturb(p, step, pose, status, &why)
            .context("answering a perturb request")
    }

    /// Robot `i`'s telemetry entry and log lines for the settled step.
    fn robot_entry(&mut self, step: &Settled<'_>, i: usize) {
        let r = &step.robots[i];
        let set = self.ports.commands();
        let entry = &mut self.telemetry[i];
        if let Some(c) = set.commands[i] {
            let received = set.t_receive_ns[i];
            self.stats
                .wake
                .record(c.t_wake_ns.saturating_sub(self.t_pub));
            self.stats
                .compute
                .record(c.t_publish_ns.saturating_sub(c.t_wake_ns));
            self.stats
                .ret
                .record(received.saturating_sub(c.t_publish_ns));
            entry.cmd_latency_ns = received.saturating_sub(self.t_pub);
            entry.missed = 0;
        } else {
            entry.cmd_latency_ns = 0;
            // A parked robot has no deadline: its controller may be shut down.
            entry.missed = u32::from(r.state != State::Left);
            // A stopped robot has its own line; a lockstep step never gets here short.
            if r.state.in_formation() {
                self.missed.push(i);
            }
        }
        let p = step.poses[i];
        *entry = StepRobotEntry {
            pose: entry_of(&p),
            v: r.applied.v,
            w: r.applied.w,
            flags: if r.repositioned { FLAG_REPOSITIONED } else { 0 }
                | if r.clamped.v { FLAG_CLAMPED_V } else { 0 }
                | if r.clamped.w { FLAG_CLAMPED_W } else { 0 }
                | if r.halted { FLAG_STOPPED } else { 0 }
                | membership::flags_of(r.state),
            ..*entry
        };
        let k = step.k;
        match r.change {
            Change::Stopped => {
                tracing::warn!(
                    "step {k}: robot {} stopped after {} consecutive deadline misses; it \
                     leaves the formation from step {}",
                    i + 1,
                    self.opts.stop_after_misses,
                    k + 1
                );
            }
            Change::Back => tracing::info!(
                "step {k}: robot {}'s controller is back; it rejoins the formation at step {}",
                i + 1,
                k + 1
            ),
            _ => {}
        }
    }

    /// The step's loop latency: poses published → last command in; a step that missed
    /// commands took at least until the plant gave up on them (recording only the last
    /// arrival would make a mostly-missed run look fast).
    fn loop_latency(&self) -> u64 {
        let set = self.ports.commands();
        let mut latest = self.t_pub;
        for (c, &t) in set.commands.iter().zip(&set.t_receive_ns) {
            if c.is_some() {
                latest = latest.max(t);
            }
        }
        if !self.complete {
            latest = latest.max(self.t_done);
        }
        latest - self.t_pub
    }
}

impl Driver for Fleet<'_> {
    type Error = anyhow::Error;

    fn before(&mut self, k: u64) -> anyhow::Result<Flow> {
        // A signal that landed between two blocking calls interrupted neither, and a plant
        // whose agents are gone is never early for a tick: look at every step.
        if shutdown::take_request() {
            return Ok(Flow::Stop);
        }
        if self.opts.lockstep {
            hold_recorders(self.ports, Some(k), self.opts.lockstep_timeout)?;
        }
        Ok(Flow::Go)
    }

    fn requests(&mut self, engine: &mut StepEngine<'_>) -> anyhow::Result<()> {
        let k = engine.view().k;
        let step = (k, engine.model().t(k));
        for (e, p) in self.before_requests.iter_mut().zip(engine.poses()) {
            *e = entry_of(p);
        }
        let mut perturbs = std::mem::take(&mut self.perturbs);
        perturbs.clear();
        self.ports
            .recv_perturbs(step, &self.before_requests, &mut perturbs)
            .context("receiving perturb requests")?;
        let answered = perturbs
            .iter()
            .try_for_each(|p| self.request(engine, p, step));
        self.perturbs = perturbs;
        answered
    }

    fn tick(&mut self, k: u64) -> anyhow::Result<Flow> {
        if self.opts.lockstep {
            return Ok(Flow::Go);
        }
        let now = Instant::now();
        let tick = self.schedule.tick(k, now - self.t0);
        self.deadline = self.t0 + tick.deadline;
        if let Some(by) = tick.slipped {
            self.stats.overruns += 1;
            self.stats.slipped += by;
        } else if let Some(left) = (self.t0 + tick.at).checked_duration_since(now) {
            if self.ports.node().wait(left).is_err() {
                return Ok(Flow::Stop);
            }
        }
        Ok(Flow::Go)
    }

    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> anyhow::Result<Flow> {
        let k = step.k;
        for ((e, p), &s) in self.entries.iter_mut().zip(step.poses).zip(step.states) {
            *e = PoseStateEntry::new(p.x, p.y, p.theta, s);
        }
        self.t_pub = self
            .ports
            .publish_poses(k, step.t, step.epoch, &self.entries)
            .context("publishing poses")?;
        // After the release: the agents wake while the plant computes the rows they will need.
        self.ports.share_peer_positions(k, self.model);
        let deadline = if self.opts.lockstep {
            Instant::now() + self.opts.lockstep_timeout
        } else {
            self.deadline
        };
        let set = match self.ports.wait_commands(Some(deadline)) {
            Ok(s) => s,
            Err(IpcError::Interrupted { .. }) => return Ok(Flow::Stop),
            Err(e) => return Err(e).context("collecting commands"),
        };
        self.t_done = formation::msg::monotonic_ns();
        self.complete = set.is_complete();
        if self.opts.lockstep && !self.complete {
            let missing: Vec<String> = set.missing().map(|i| (i + 1).to_string()).collect();
            self.ports
                .trace()
                .dump("plant", &format!("lockstep step {k} stalled"));
            bail!(
                "lockstep step {k}: no command from agent(s) {} within {:.1} s",
                missing.join(", "),
                self.opts.lockstep_timeout.as_secs_f64()
            );
        }
        for (a, c) in answers.iter_mut().zip(&set.commands) {
            *a = c.map(|c| Command::new(c.v, c.w));
        }
        Ok(Flow::Go)
    }

    fn record(&mut self, step: &Settled<'_>) -> anyhow::Result<()> {
        self.missed.clear();
        for i in 0..step.robots.len() {
            self.robot_entry(step, i);
        }
        if !self.missed.is_empty() {
            if let Some(line) = self.miss_log.step(step.k, &self.missed, Instant::now()) {
                tracing::warn!("{line}");
            }
        }
        let loop_latency = self.loop_latency();
        self.stats.loop_latency.record(loop_latency);
        self.ports
            .publish_telemetry(step.k, step.t, loop_latency, &self.telemetry)
            .context("publishing telemetry")?;
        for (i, r) in step.robots.iter().enumerate() {
            if r.change == Change::Stopped {
                self.doctor.report(step.k, i);
            }
        }
        Ok(())
    }
}

/// The leave or join a perturb request asks for (kind 2 or 3), if it is one.
fn membership_event(p: &PerturbMsg) -> Option<Event> {
    match p.kind() {
        Ok(PerturbKind::Leave) => Some(Event::Leave),
        Ok(PerturbKind::Join) => Some(Event::Join),
        _ => None,
    }
}

fn reposition_of(p: &PerturbMsg) -> Option<Reposition> {
    match p.kind() {
        Ok(PerturbKind::By) => Some(Reposition::By {
            dx: p.x,
            dy: p.y,
            dtheta: p.theta,
        }),
        Ok(PerturbKind::To) => Some(Reposition::To {
            x: p.x,
            y: p.y,
            theta: p.theta,
        }),
        Ok(PerturbKind::Leave | PerturbKind::Join) | Err(_) => None,
    }
}

/// Applies a well-formed repositioning request (see [`formation::ipc::wire_refusal`]) through
/// the engine, or says why it is refused.
fn reposition(
    engine: &mut StepEngine<'_>,
    p: &PerturbMsg,
    max: (f64, f64),
) -> Result<Reposition, (PerturbStatus, String)> {
    let i = p.agent_id as usize;
    let (Some(r), true) = (reposition_of(p), i < engine.poses().len()) else {
        // recv_perturbs answers these itself; kept so that no path applies them.
        return Err((PerturbStatus::UnknownKind, format!("request {p:?}")));
    };
    match engine.request_reposition(i, &r, max) {
        Ok(()) => Ok(r),
        Err(Refusal::NonFinite) => Err((
            PerturbStatus::NonFinite,
            format!("robot {}: non-finite values ({r})", i + 1),
        )),
        Err(Refusal::OverTheBound { dist, turn }) => Err((
            PerturbStatus::OverTheBound,
            format!(
                "robot {}: moves {dist:.3} m and turns {turn:.3} rad, beyond the bound of {} m, {} rad",
                i + 1,
                max.0,
                max.1
            ),
        )),
    }
}

fn entry_of(p: &Pose) -> PoseEntry {
    PoseEntry {
        x: p.x,
        y: p.y,
        theta: p.theta,
    }
}

/// Lockstep back-pressure: before step `k` (or before time starts, `None`), waits for the
/// recorders that publish progress (see [`formation::ipc::RecorderGate`]). A recorder that
/// stopped moving is cleaned up if its process is dead and the run goes on without it;
/// a live one that holds the run for `timeout` fails it, as a silent agent would.
pub fn hold_recorders(
    ports: &mut PlantPorts,
    k: Option<u64>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let hold = |ports: &mut PlantPorts| ports.hold_recorders(k, timeout);
    let Gate::Stalled { slowest, recorders } = hold(ports).context("waiting for the recorder")?
    else {
        return Ok(());
    };
    // A SIGKILLed recorder keeps its progress port until someone removes its leftovers.
    let cleaned = formation::ipc::cleanup_dead_nodes(ports.node());
    if cleaned.removed > 0 && hold(ports).context("waiting for the recorder")? == Gate::Open {
        tracing::warn!(
            "a recorder's process died ({} dead node(s) cleaned up); the run goes on without it",
            cleaned.removed
        );
        return Ok(());
    }
    let when = k.map_or("before time started".to_owned(), |k| {
        format!("lockstep step {k}")
    });
    let had = slowest.map_or("has acknowledged nothing".to_owned(), |s| {
        format!("holds only the steps before {s}")
    });
    ports
        .trace()
        .dump("plant", &format!("{when}: stalled on a recorder"));
    bail!(
        "{when}: the slowest of {recorders} recorder(s) {had} and made no progress for {:.1} s",
        timeout.as_secs_f64()
    )
}
