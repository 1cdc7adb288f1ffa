//! The plant serving a fleet of agent processes: lockstep or real time.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use formation::app::Loaded;
use formation::engine::{self, Ended, StepEngine};
use formation::ipc::{
    service_name, shutdown, Channel, FleetSpec, IpcError, LateWakeup, PlantPorts, ServiceKind,
};
use formation::membership::Membership;
use formation::stats::LoopStats;

use crate::driver::{hold_recorders, Fleet};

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
    /// The agents' `sched_yield` poll the plant asks for (see
    /// [`PlantPorts::set_agent_yield_poll`]).
    pub agent_yield_poll: Duration,
    /// Robots (0-based) whose controllers time does not wait for: they start stopped, out of
    /// the formation, and join when their controller answers (`--start-without`).
    pub start_without: Vec<usize>,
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

/// Connects the fleet, runs the step engine on it, and reports.
fn serve(loaded: Loaded, opts: &FleetOptions, ports: &mut PlantPorts) -> anyhow::Result<()> {
    let Loaded {
        scenario,
        model,
        plant,
    } = loaded;
    let n = model.n();
    let steps = scenario.steps();
    if !connect(ports, opts, n)? {
        tracing::info!("interrupted before time started");
        return Ok(());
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
    let mut engine = StepEngine::new(
        &model,
        plant,
        &scenario.disturbances,
        &scenario.membership,
        members,
    )
    .with_log(true);
    let mut fleet = Fleet::new(ports, opts, &model)?;
    let ended = engine::run(&mut engine, &mut fleet, steps)?;
    fleet.stop_loop_cpu();
    fleet.close().context("waking the monitors")?;
    let elapsed = fleet.started().elapsed();
    report(&engine, &fleet, opts, (steps, ended), elapsed)
}

/// Sets the plant's ports up and waits for the agents (and the recorders) to be there; false
/// if interrupted before time started.
fn connect(ports: &mut PlantPorts, opts: &FleetOptions, n: usize) -> anyhow::Result<bool> {
    ports.set_spin(opts.spin);
    ports.set_yield_poll(opts.yield_poll);
    ports.set_agent_yield_poll(opts.agent_yield_poll);
    tracing::debug!(
        "step gate polls: the plant's {} µs, the agents' {} µs",
        opts.yield_poll.as_micros(),
        opts.agent_yield_poll.as_micros()
    );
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
        Err(IpcError::Interrupted { .. }) => return Ok(false),
        Err(e) => return Err(e).context("waiting for agents"),
    }
    if opts.wait_recorder {
        match ports.wait_for_recorder(opts.connect_timeout) {
            Ok(true) => {}
            Ok(false) => bail!(
                "no recorder attached within {:.0} s",
                opts.connect_timeout.as_secs_f64()
            ),
            Err(IpcError::Interrupted { .. }) => return Ok(false),
            Err(e) => return Err(e).context("waiting for the recorder"),
        }
    }
    // The port count above sees a recorder's telemetry subscriber before a publisher can
    // connect to it; its first acknowledgement comes after. Without this hold a real-time plant
    // whose recorder was preempted in between (a SCHED_FIFO fleet beside a loaded CI run) sent
    // steps 0 and 1 to nobody, and the record was incomplete.
    if opts.lockstep || opts.wait_recorder {
        hold_recorders(ports, None, opts.connect_timeout)?;
    }
    Ok(true)
}

/// The end report: the log lines, and the run's [`LoopStats`] as JSON if asked.
fn report(
    engine: &StepEngine<'_>,
    fleet: &Fleet<'_>,
    opts: &FleetOptions,
    (steps, ended): (u64, Ended),
    elapsed: Duration,
) -> anyhow::Result<()> {
    let ports = fleet.ports();
    let stats = &fleet.stats;
    let n = engine.model().n();
    let members = engine.members();
    let plant = engine.plant();
    let elapsed = elapsed.as_secs_f64();
    let done = ended.steps;
    let lat = stats.loop_latency.percentiles();
    tracing::info!(
        "{} {done} of {} steps in {elapsed:.2} s ({:.0} steps/s); loop latency p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        if ended.interrupted { "interrupted after" } else { "ran" },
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
            loop_cpu_us: Some(fleet.loop_cpu_us()),
            loop_allocations: fleet.loop_allocations(),
            board_commands: Some(ports.board_commands()),
            unread_arrivals: Some(ports.unread_arrivals()),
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
        if !opts.lockstep && !formation::sched::is_real_time() {
            tracing::info!(
                "the plant ran under the normal scheduler: if live agents missed now and then, \
                 other work holding a CPU (or the host stalling a vCPU) may have kept the \
                 agents queued on it waiting while another CPU idled; `--rt-priority P` on the \
                 plant and the agents (`launch.sh --rt-priority P`; needs CAP_SYS_NICE) moves them \
                 to a free CPU \
                 (docs/benchmarks.md, \"The 100 Hz tail traced\")"
            );
        }
    }
    if stats.overruns > 0 {
        tracing::warn!(
            "{} tick(s) started more than one period late (the host stalled or the plant was \
             overloaded): the schedule moved on by {:.1} ms in all, and each of those steps got \
             a whole period",
            stats.overruns,
            stats.slipped.as_secs_f64() * 1e3
        );
    }
    if ports.recorder_holds() > 0 {
        tracing::info!(
            "waited {} time(s) for a recorder to catch up (lockstep back-pressure)",
            ports.recorder_holds()
        );
    }
    if ports.late_wakeups() > 0 {
        tracing::warn!("{}", LateWakeup::count_line(ports.late_wakeups()));
        for note in ports.late_notes() {
            tracing::warn!("  late wake-up: {note}");
        }
    }
    if ports.raced_timeouts() > 0 {
        tracing::info!(
            "{} sleep(s) ran out as the commands they waited for came (published after the \
             sleep's deadline: no wake-up was owed)",
            ports.raced_timeouts()
        );
    }
    if ports.unread_arrivals() > 0 {
        tracing::warn!(
            "{} command(s) of robots on the step gate lay unread on their boards while the plant \
             slept on the commands listener (a bug: please report it)",
            ports.unread_arrivals()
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
