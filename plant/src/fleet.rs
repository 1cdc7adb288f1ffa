//! The plant serving a fleet of agent processes: lockstep or real time.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use formation::app::Loaded;
use formation::ipc::{
    service_name, shutdown, Channel, FleetSpec, Gate, IpcError, PlantPorts, ServiceKind,
};
use formation::kinematics::{Command, Pose, Reposition};
use formation::membership::{self, Change, Membership};
use formation::msg::{
    PerturbKind, PerturbMsg, PerturbStatus, PoseEntry, PoseStateEntry, StepRobotEntry,
    FLAG_CLAMPED_V, FLAG_CLAMPED_W, FLAG_REPOSITIONED, FLAG_STOPPED,
};
use formation::stats::{LatencyHistogram, LoopStats};

/// Steps between two wake-ups of the monitors (16 steps = 160 ms at 100 Hz: still a live view).
const TELEMETRY_WAKE_EVERY: u64 = 16;

/// How the plant keeps time and treats late commands.
#[derive(Clone, Debug)]
pub struct FleetOptions {
    /// iceoryx2 prefix and run name.
    pub spec: FleetSpec,
    /// Wait for all n commands of every step instead of ticking on the wall clock.
    pub lockstep: bool,
    /// Wall-clock tick period in real time.
    pub period: Duration,
    /// Consecutive misses after which a robot is stopped.
    pub stop_after_misses: u32,
    /// How long to wait for the agents (and the recorder) before time starts.
    pub connect_timeout: Duration,
    /// Whether a recorder must be attached before time starts.
    pub wait_recorder: bool,
    /// In lockstep, how long one step may wait for its commands before the run fails.
    pub lockstep_timeout: Duration,
    /// Largest accepted repositioning: distance (m) and heading change (rad).
    pub max_perturb: (f64, f64),
    /// Where to write the run's [`LoopStats`] as JSON.
    pub stats_json: Option<PathBuf>,
    /// Busy-poll for commands instead of sleeping (see [`PlantPorts::set_spin`]).
    pub spin: bool,
    /// `sched_yield` poll before sleeping on the step gate (see [`PlantPorts::set_yield_poll`]).
    pub yield_poll: Duration,
    /// Robots (0-based) whose controllers time does not wait for: they start stopped, out of
    /// the formation, and join when their controller answers (`--start-without`).
    pub start_without: Vec<usize>,
}

/// What the run saw, for the closing report.
#[derive(Debug, Default)]
struct Stats {
    loop_latency: LatencyHistogram,
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    ret: LatencyHistogram,
    steps: u64,
    overruns: u64,
    perturbs_applied: u64,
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

/// Why a well-formed repositioning request (see [`formation::ipc::wire_refusal`]) is refused,
/// if it is: a move beyond the bound `max` (m, rad) from the robot's `current` pose.
fn refuse(
    p: &PerturbMsg,
    current: &[Pose],
    max: (f64, f64),
) -> Result<Reposition, (PerturbStatus, String)> {
    let i = p.agent_id as usize;
    let (Some(r), Some(&now)) = (reposition_of(p), current.get(i)) else {
        // recv_perturbs answers these itself; kept so that no path applies them.
        return Err((PerturbStatus::UnknownKind, format!("request {p:?}")));
    };
    if !r.is_finite() {
        return Err((
            PerturbStatus::NonFinite,
            format!("robot {}: non-finite values ({r})", i + 1),
        ));
    }
    let after = r.apply(now);
    let dist = (after.x - now.x).hypot(after.y - now.y);
    let turn = (after.theta - now.theta).abs();
    if dist > max.0 || turn > max.1 {
        return Err((
            PerturbStatus::OverTheBound,
            format!(
                "robot {}: moves {dist:.3} m and turns {turn:.3} rad, beyond the bound of {} m, {} rad",
                i + 1,
                max.0,
                max.1
            ),
        ));
    }
    Ok(r)
}

fn entry(p: &Pose) -> PoseEntry {
    PoseEntry {
        x: p.x,
        y: p.y,
        theta: p.theta,
    }
}

/// Asks iceoryx2 whether robot `i`'s controller process is dead (a crash or SIGKILL, as
/// opposed to a hung or slow one), says so, and removes its leftovers at once, so that a
/// restarted agent finds its publisher slot free. Runs only when a robot is stopped, which is
/// rare, because listing the nodes reads a directory.
fn report_dead_controller(ports: &PlantPorts, run: &str, i: usize, k: u64) {
    let role = format!("agent-{i}");
    if formation::ipc::dead_roles(ports.node(), run).contains(&role) {
        let cleaned = formation::ipc::cleanup_dead_nodes(ports.node());
        tracing::warn!(
            "step {k}: robot {}'s controller process is dead (iceoryx2 reports node \
             {run}/{role} dead; {} dead node(s) cleaned up); restart it with \
             formation-agent --id {} --run {run}",
            i + 1,
            cleaned.removed,
            i + 1
        );
    } else if formation::ipc::live_roles(ports.node(), run).contains(&role) {
        tracing::warn!(
            "step {k}: robot {}'s controller process is alive but silent (hung, stopped or \
             overloaded)",
            i + 1
        );
    } else {
        tracing::warn!(
            "step {k}: robot {}'s controller runs on no process of this host: it is remote \
             (behind formation-bridge: the link, the remote bridge or the agent is down) or \
             has left",
            i + 1
        );
    }
}

/// Lockstep back-pressure: before step `k` (or before time starts, `None`), waits for the
/// recorders that publish progress (see [`formation::ipc::RecorderGate`]). A recorder that
/// stopped moving is cleaned up if its process is dead and the run goes on without it;
/// a live one that holds the run for `timeout` fails it, as a silent agent would.
fn hold_recorders(ports: &mut PlantPorts, k: Option<u64>, timeout: Duration) -> anyhow::Result<()> {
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

/// Serves the fleet until the scenario's last step; returns when it is done or interrupted.
///
/// However it ends (done, a termination request, a failure), the plant then tells every agent
/// and monitor that the run is over and waits for the recorders to leave (see
/// [`formation::ipc::shutdown`]); the last process of the prefix removes what iceoryx2 keeps
/// per prefix.
pub fn run(loaded: Loaded, opts: FleetOptions) -> anyhow::Result<()> {
    let _release = shutdown::PrefixRelease(opts.spec.prefix.clone());
    let mut ports = PlantPorts::create(&opts.spec)
        .with_context(|| format!("creating the plant of fleet '{}'", opts.spec.run))?;
    let served = serve(loaded, &opts, &mut ports);
    end_run(&mut ports);
    served
}

/// The ordered end: announce it, then give the recorders [`shutdown::END_LINGER`] to take the
/// last records (they read them only while this publisher lives) and leave.
fn end_run(ports: &mut PlantPorts) {
    match ports.announce_end() {
        Ok(reached) => tracing::debug!("end of run announced to {reached} listener(s)"),
        Err(e) => tracing::warn!("cannot announce the end of the run: {e}"),
    }
    let until = Instant::now() + shutdown::END_LINGER;
    while ports.recorders_attached() > 0 {
        if Instant::now() >= until {
            tracing::warn!(
                "{} recorder(s) still attached {:.0} s after the end of the run; leaving",
                ports.recorders_attached(),
                shutdown::END_LINGER.as_secs_f64()
            );
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn serve(loaded: Loaded, opts: &FleetOptions, ports: &mut PlantPorts) -> anyhow::Result<()> {
    let Loaded {
        scenario,
        model,
        mut plant,
    } = loaded;
    let n = model.n();
    let steps = scenario.steps();
    ports.set_spin(opts.spin);
    ports.set_yield_poll(opts.yield_poll);
    // Monitors keep up from their buffer; a wake per step would cost the loop a context switch.
    ports.set_telemetry_wake_every(TELEMETRY_WAKE_EVERY);
    let cleaned = ports.dead_node_cleanup();
    if cleaned.removed > 0 || cleaned.failed > 0 {
        tracing::info!(
            "removed the resources of {} dead node(s) ({} could not be removed)",
            cleaned.removed,
            cleaned.failed
        );
    }
    tracing::info!(
        "fleet '{}' (prefix {}): waiting for {n} agent(s)…",
        opts.spec.run,
        opts.spec.prefix
    );
    let expected = n - opts.start_without.len();
    match ports.wait_for_some_agents(expected, opts.connect_timeout) {
        Ok(true) => {}
        Ok(false) => bail!(
            "only {} of {expected} agents connected within {:.0} s",
            ports.agents_connected(),
            opts.connect_timeout.as_secs_f64()
        ),
        Err(IpcError::Interrupted { .. }) => {
            tracing::info!("interrupted before time started");
            return Ok(());
        }
        Err(e) => return Err(e).context("waiting for agents"),
    }
    if opts.wait_recorder {
        match ports.wait_for_recorder(opts.connect_timeout) {
            Ok(true) => {}
            Ok(false) => bail!(
                "no recorder attached within {:.0} s",
                opts.connect_timeout.as_secs_f64()
            ),
            Err(IpcError::Interrupted { .. }) => return Ok(()),
            Err(e) => return Err(e).context("waiting for the recorder"),
        }
    }
    if opts.lockstep {
        hold_recorders(ports, None, opts.connect_timeout)?;
    }
    let mode = if opts.lockstep {
        "lockstep".to_owned()
    } else {
        format!("real time at {:.1} Hz", 1.0 / opts.period.as_secs_f64())
    };
    tracing::info!(
        "all {n} agents connected; time starts ({mode}, {} steps)",
        steps + 1
    );

    let mut members = Membership::new(n, opts.stop_after_misses);
    for &i in &opts.start_without {
        members.start_without(i);
    }
    let mut next_member = 0;
    let mut epoch = None;
    let mut stats = Stats::default();
    let mut entries = vec![PoseStateEntry::default(); n];
    // The poses before this step's requests, for the replies.
    let mut now = vec![PoseEntry::default(); n];
    let mut telemetry = vec![StepRobotEntry::default(); n];
    let mut flags = vec![0u32; n];
    let mut perturbs = Vec::new();
    let mut newly_stopped = Vec::new();
    let mut next_disturbance = 0;
    let t0 = Instant::now();
    let mut interrupted = false;

    for k in 0..=steps {
        // A signal that landed between two blocking calls interrupted neither, and a plant
        // whose agents are gone is never early for a tick: look at every step.
        if shutdown::take_request() {
            interrupted = true;
            break;
        }
        if opts.lockstep {
            hold_recorders(ports, Some(k), opts.lockstep_timeout)?;
        }
        flags.iter_mut().for_each(|f| *f = 0);
        while let Some(d) = scenario.disturbances.get(next_disturbance) {
            if d.step > k {
                break;
            }
            if d.step == k {
                plant.reposition(d.agent - 1, &d.push);
                flags[d.agent - 1] |= FLAG_REPOSITIONED;
            }
            next_disturbance += 1;
        }
        perturbs.clear();
        for (e, p) in now.iter_mut().zip(&plant.poses) {
            *e = entry(p);
        }
        let step = (k, model.t(k));
        ports
            .recv_perturbs(step, &now, &mut perturbs)
            .context("receiving perturb requests")?;
        for p in &perturbs {
            let i = p.agent_id as usize;
            if crate::members::apply_request(&mut members, p, k) {
                // Leave and join are answered as accepted: the change itself shows in the
                // poses' states from the next step (a join of a robot without a controller
                // waits for it).
                let pose = now.get(i).copied().unwrap_or_default();
                ports
                    .answer_perturb(p, step, pose, PerturbStatus::Accepted, "")
                    .context("answering a membership request")?;
                continue;
            }
            let answer = match refuse(p, &plant.poses, opts.max_perturb) {
                Ok(r) => {
                    plant.reposition(i, &r);
                    flags[i] |= FLAG_REPOSITIONED;
                    stats.perturbs_applied += 1;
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
            let pose = entry(&plant.poses[i]);
            ports
                .answer_perturb(p, step, pose, answer.0, &answer.1)
                .context("answering a perturb request")?;
        }

        crate::members::apply_scheduled(&mut members, &scenario.membership, &mut next_member, k);
        crate::members::announce(&mut members, &mut epoch, k);

        let tick = t0 + opts.period.mul_f64(k as f64);
        if !opts.lockstep {
            let now = Instant::now();
            if let Some(left) = tick.checked_duration_since(now) {
                if ports.node().wait(left).is_err() {
                    interrupted = true;
                    break;
                }
            } else if now - tick > opts.period {
                stats.overruns += 1;
            }
        }

        for (i, (e, p)) in entries.iter_mut().zip(&plant.poses).enumerate() {
            *e = PoseStateEntry::new(p.x, p.y, p.theta, members.state(i));
        }
        let t_pub = ports
            .publish_poses(k, model.t(k), members.epoch(), &entries)
            .context("publishing poses")?;
        let deadline = if opts.lockstep {
            Instant::now() + opts.lockstep_timeout
        } else {
            tick + opts.period
        };
        let set = match ports.wait_commands(Some(deadline)) {
            Ok(s) => s,
            Err(IpcError::Interrupted { .. }) => {
                interrupted = true;
                break;
            }
            Err(e) => return Err(e).context("collecting commands"),
        };
        let t_done = formation::msg::monotonic_ns();
        if opts.lockstep && !set.is_complete() {
            let missing: Vec<String> = set.missing().map(|i| (i + 1).to_string()).collect();
            ports
                .trace()
                .dump("plant", &format!("lockstep step {k} stalled"));
            bail!(
                "lockstep step {k}: no command from agent(s) {} within {:.1} s",
                missing.join(", "),
                opts.lockstep_timeout.as_secs_f64()
            );
        }
        let mut latest = t_pub;
        newly_stopped.clear();
        for i in 0..n {
            let entry = &mut telemetry[i];
            let state = members.state(i);
            let cmd = set.commands[i].map(|c| Command::new(c.v, c.w));
            if let Some(c) = set.commands[i] {
                latest = latest.max(set.t_receive_ns[i]);
                stats.wake.record(c.t_wake_ns.saturating_sub(t_pub));
                stats
                    .compute
                    .record(c.t_publish_ns.saturating_sub(c.t_wake_ns));
                stats
                    .ret
                    .record(set.t_receive_ns[i].saturating_sub(c.t_publish_ns));
                entry.cmd_latency_ns = set.t_receive_ns[i].saturating_sub(t_pub);
                entry.missed = 0;
            } else {
                entry.cmd_latency_ns = 0;
                // A parked robot has no deadline: its controller may be shut down.
                entry.missed = u32::from(state != membership::State::Left);
            }
            let (raw, change) = members.settle(i, cmd);
            match change {
                Change::Stopped => {
                    tracing::warn!(
                        "step {k}: robot {} stopped after {} consecutive deadline misses; it \
                         leaves the formation from step {}",
                        i + 1,
                        opts.stop_after_misses,
                        k + 1
                    );
                    newly_stopped.push(i);
                }
                Change::Back => tracing::info!(
                    "step {k}: robot {}'s controller is back; it rejoins the formation at step {}",
                    i + 1,
                    k + 1
                ),
                _ => {}
            }
            let (applied, hit) = plant.clamp_one(i, raw, &model.limits);
            let p = plant.poses[i];
            *entry = StepRobotEntry {
                pose: PoseEntry {
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                },
                v: applied.v,
                w: applied.w,
                flags: flags[i]
                    | if hit.v { FLAG_CLAMPED_V } else { 0 }
                    | if hit.w { FLAG_CLAMPED_W } else { 0 }
                    | if members.halted(i) { FLAG_STOPPED } else { 0 }
                    | membership::flags_of(state),
                ..*entry
            };
        }
        // A step that missed commands took at least until the plant gave up on them;
        // recording only the last arrival would make a mostly-missed run look fast.
        if !set.is_complete() {
            latest = latest.max(t_done);
        }
        let loop_latency = latest - t_pub;
        stats.loop_latency.record(loop_latency);
        stats.steps += 1;
        ports
            .publish_telemetry(k, model.t(k), loop_latency, &telemetry)
            .context("publishing telemetry")?;
        for &i in &newly_stopped {
            report_dead_controller(ports, &opts.spec.run, i, k);
        }
        members.end_step();
        if k < steps {
            let applied: Vec<Command> = telemetry.iter().map(|e| Command::new(e.v, e.w)).collect();
            plant.integrate(&applied, model.h);
        }
    }

    ports.wake_monitors().context("waking the monitors")?;
    let elapsed = t0.elapsed().as_secs_f64();
    let done = stats.steps;
    let lat = stats.loop_latency.percentiles();
    tracing::info!(
        "{} {done} of {} steps in {elapsed:.2} s ({:.0} steps/s); loop latency p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        if interrupted { "interrupted after" } else { "ran" },
        steps + 1,
        done as f64 / elapsed.max(1e-9),
        lat.p50,
        lat.p99,
        lat.max,
    );
    if let Some(path) = &opts.stats_json {
        let report = LoopStats {
            n,
            steps: done,
            mode: if opts.lockstep {
                "lockstep"
            } else {
                "realtime"
            }
            .into(),
            rate_hz: (!opts.lockstep).then(|| 1.0 / opts.period.as_secs_f64()),
            elapsed_s: elapsed,
            steps_per_s: done as f64 / elapsed.max(1e-9),
            loop_latency_us: lat,
            hop_wake_us: stats.wake.percentiles(),
            hop_compute_us: stats.compute.percentiles(),
            hop_return_us: stats.ret.percentiles(),
            misses: (0..n).map(|i| members.misses(i)).collect(),
            overruns: stats.overruns,
            plant_wakeups: ports.wakeups(),
        };
        let json = serde_json::to_string_pretty(&report).context("encoding loop stats")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    let misses: Vec<String> = (0..n)
        .filter(|&i| members.misses(i) > 0)
        .map(|i| format!("robot {}: {}", i + 1, members.misses(i)))
        .collect();
    if misses.is_empty() {
        tracing::info!("deadline misses: none");
    } else {
        tracing::warn!("deadline misses: {}", misses.join(", "));
    }
    if stats.overruns > 0 {
        tracing::warn!(
            "{} tick(s) started more than one period late",
            stats.overruns
        );
    }
    if ports.recorder_holds() > 0 {
        tracing::info!(
            "waited {} time(s) for a recorder to catch up (lockstep back-pressure)",
            ports.recorder_holds()
        );
    }
    if ports.late_wakeups() > 0 {
        tracing::warn!(
            "{} command(s) found only when a bounded wait ran out (wake-up lost or late)",
            ports.late_wakeups()
        );
    }
    let rejects = ports.stats();
    if !rejects.is_empty() {
        tracing::warn!("rejected samples: {rejects}");
    }
    let perturb = service_name(&opts.spec.run, Channel::Perturb, ServiceKind::Data);
    let refused: u64 = rejects
        .iter()
        .filter(|(s, _, _)| *s == perturb)
        .map(|(_, _, c)| c)
        .sum();
    tracing::info!(
        "clamps: {} v, {} ω; perturb requests: {} applied, {refused} refused",
        plant.clamps_v.iter().sum::<u64>(),
        plant.clamps_w.iter().sum::<u64>(),
        stats.perturbs_applied,
    );
    Ok(())
}
