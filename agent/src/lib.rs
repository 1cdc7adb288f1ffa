//! One robot's controller process: the thin adapter between iceoryx2 and the law in
//! `formation::control`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use formation::app::{self, AppError};
use formation::ipc::shutdown::{self, STOP_GRACE};
use formation::ipc::{AgentPorts, Deadline, FleetSpec, IpcError};
use formation::kinematics::Pose;
use formation::sim::AgentController;
use formation::stats::{AgentStats, LoopWindow, RejectedCount};

/// One robot's controller: waits for the poses of each step, computes the command (24) of
/// robot `--id` from the poses of the whole fleet, and publishes it to the plant.
#[derive(Debug, Parser)]
#[command(name = "formation-agent", version)]
pub struct Cli {
    /// Scenario file (TOML): the same file the plant runs.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,

    /// This robot's id, as in the scenario (1..=n).
    #[arg(long, value_name = "I")]
    pub id: usize,

    /// Fleet run name [default: the scenario's name].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,

    /// iceoryx2 resource prefix isolating this fleet [env: FORMATION_PREFIX, default: formation_].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,

    /// Seconds without poses after which the plant is taken to be gone and the agent exits.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 5.0,
        allow_negative_numbers = true
    )]
    pub plant_timeout: f64,

    /// Seconds to wait for the first poses (the plant may start after the agents).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 60.0,
        allow_negative_numbers = true
    )]
    pub start_timeout: f64,

    /// Busy-poll for new samples instead of sleeping until notified: lower latency, but one
    /// whole CPU for this process. For benchmarks with a core per process.
    #[arg(long)]
    pub spin: bool,

    /// Poll the step gate with sched_yield for up to US µs before sleeping on it (0: sleep at
    /// once) [default: what the plant asks, formation-plant --agent-yield-poll-us: in
    /// lockstep 20 for up to 8 robots per CPU and 0 beyond, 0 in real time]. Measured in
    /// docs/benchmarks.md.
    #[arg(long, value_name = "US")]
    pub yield_poll_us: Option<u64>,

    /// Pin this process to CPU C (sched_setaffinity); refused pins are logged, not fatal.
    #[arg(long, value_name = "C")]
    pub pin_cpu: Option<usize>,

    /// Run with SCHED_FIFO at priority P (1..=99; needs CAP_SYS_NICE); falls back to the
    /// normal scheduler with a warning.
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,

    /// Write this agent's statistics as JSON to FILE at the end of the run: steps answered,
    /// the process's CPU time from its first poses to its last command (`loop_cpu_us`),
    /// wake-ups, sleeps that ran out, late wake-ups, rejected samples, how many steps took
    /// their peers' positions from the plant's rows on the step gate or computed them, and the
    /// gate poll it ended with (`yield_poll_us`).
    #[arg(long, value_name = "FILE")]
    pub stats_json: Option<PathBuf>,
}

/// Runs the agent until the scenario's last step, the plant's disappearance, or a signal.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let plant_timeout = app::positive_seconds("--plant-timeout", cli.plant_timeout)?;
    let start_timeout = app::positive_seconds("--start-timeout", cli.start_timeout)?;
    let loaded = app::load(&cli.scenario)?;
    let n = loaded.model.n();
    if cli.id == 0 || cli.id > n {
        return Err(AppError::BadInput(format!(
            "--id {}: no such robot; {} has robots 1..={n}",
            cli.id,
            loaded.scenario.origin()
        ))
        .into());
    }
    let i = cli.id - 1;
    let spec = app::fleet_spec(&loaded, cli.run.as_deref(), cli.prefix.as_deref())?;
    formation::sched::apply(cli.pin_cpu, cli.rt_priority, None);
    let _release = shutdown::PrefixRelease(spec.prefix.clone());
    let mut ports = AgentPorts::create(&spec, i as u32)
        .with_context(|| format!("agent {} joining fleet '{}'", cli.id, spec.run))?;
    ports.set_spin(cli.spin);
    if let Some(us) = cli.yield_poll_us {
        ports.set_yield_poll(Duration::from_micros(us));
    }
    let last_step = loaded.scenario.steps();
    ports.set_last_step(last_step);
    tracing::info!("agent {} of {n} joined fleet '{}'", cli.id, spec.run);

    let model = &loaded.model;
    let mut controller = AgentController::new(i, n);
    // The peers' positions of the current step, when the plant shared them on the step gate.
    let mut peers = vec![[0.0; 2]; n];
    let mut rows = PeerRows::default();
    let mut epoch = None;
    let mut timeout = start_timeout;
    let mut joined = false;
    // When a termination request came: the agent serves on until the plant ends the run (the
    // plant got the same signal, or launch.sh's), for STOP_GRACE at most, so that a stopping
    // fleet's plant never counts its agents as deadline misses.
    let mut stopping: Option<std::time::Instant> = None;
    // Its CPU from the first poses taken to the last command: start and exit left out.
    let mut window = LoopWindow::default();
    let done = |ports: &AgentPorts, window: &LoopWindow, rows: &PeerRows| {
        write_stats(cli.stats_json.as_deref(), cli.id, ports, window, rows)
    };
    loop {
        if stopping.is_none() && shutdown::take_request() {
            stopping = Some(asked_to_stop(cli.id));
        }
        let wait = stopping.map_or(timeout, |t| STOP_GRACE.saturating_sub(t.elapsed()));
        match wait_step(&mut ports, &spec, &loaded, wait, !joined)? {
            Wait::Poses => window.step(),
            Wait::Ended => {
                let after = ports
                    .last_poses()
                    .map_or("before time started".to_owned(), |f| {
                        format!("after step {}", f.header.k)
                    });
                tracing::info!("agent {}: the plant ended the run {after}; leaving", cli.id);
                return done(&ports, &window, &rows);
            }
            Wait::Timeout if stopping.is_some() => {
                tracing::info!(
                    "agent {}: the plant did not end the run within {:.0} s of the stop request; \
                     leaving",
                    cli.id,
                    STOP_GRACE.as_secs_f64()
                );
                return done(&ports, &window, &rows);
            }
            Wait::Interrupted => {
                stopping.get_or_insert_with(|| asked_to_stop(cli.id));
                continue;
            }
            Wait::Timeout => {
                ports.trace().dump(
                    &format!("agent {}", cli.id),
                    &format!("no poses for {:.1} s", timeout.as_secs_f64()),
                );
                anyhow::bail!(
                "agent {}: no poses from the plant of fleet '{}' for {:.1} s; the plant is gone",
                cli.id,
                spec.run,
                timeout.as_secs_f64()
                )
            }
        }
        let Some(frame) = ports.last_poses() else {
            anyhow::bail!("agent {}: poses arrived but none is kept (a bug)", cli.id);
        };
        timeout = plant_timeout;
        joined = true;
        let k = frame.header.k;
        // At debug level, and only once the command is out: every agent sees a new epoch in
        // the same step (step 0 among them), and 64 log lines at once, each a write to
        // launch.sh's pipe that wakes its reader, made robots miss step 0's deadline in 11 of 17
        // 10 s runs at 100 Hz (docs/benchmarks.md). The plant logs each epoch's members once.
        let new_epoch = epoch != Some(frame.header.epoch);
        epoch = Some(frame.header.epoch);
        // Straight from the received frame: no pose or flag array of its own.
        let fleet = frame
            .poses
            .iter()
            .map(|p| (Pose::new(p.pose.x, p.pose.y, p.pose.theta), in_formation(p)));
        let cmd = if ports.peer_positions(k, &mut peers) {
            rows.shared += 1;
            controller.command_given(model, k, fleet, &peers)
        } else {
            rows.computed += 1;
            controller.command(model, k, fleet)
        };
        ports
            .publish_command(k, cmd.v, cmd.w)
            .context("publishing the command")?;
        if let Some(frame) = ports
            .last_poses()
            .filter(|_| new_epoch && tracing::enabled!(tracing::Level::DEBUG))
        {
            let members: Vec<String> = (0..n)
                .filter(|&j| in_formation(&frame.poses[j]))
                .map(|j| (j + 1).to_string())
                .collect();
            tracing::debug!(
                "agent {}: step {k}, membership epoch {}: robots in the formation: {}",
                cli.id,
                frame.header.epoch,
                if members.is_empty() {
                    "none".to_owned()
                } else {
                    members.join(", ")
                }
            );
        }
        if k >= last_step {
            window.stop();
            tracing::info!("agent {}: last step {k} done", cli.id);
            let rejects = ports.stats();
            if !rejects.is_empty() {
                tracing::warn!("agent {}: rejected samples: {rejects}", cli.id);
            }
            if ports.late_wakeups() > 0 {
                tracing::warn!(
                    "agent {}: {} poses sample(s) found only when a bounded wait ran out (wake-up \
                     lost or late)",
                    cli.id,
                    ports.late_wakeups()
                );
            }
            if ports.stalled_arrivals() > 0 {
                let steps: Vec<String> = ports.stalled_steps().iter().map(u64::to_string).collect();
                tracing::info!(
                    "agent {}: {} arrival(s) that completed a step came over 200 µs after the \
                     command (preempted in between; the plant waited that much longer): \
                     step(s) {}",
                    cli.id,
                    ports.stalled_arrivals(),
                    steps.join(", ")
                );
            }
            // A subscriber reads a sample only while its publisher lives: leaving at once can
            // take the last command away before the plant has read it (a miss at step N). The
            // plant's end of run says it has; without one (a remote plant), the linger ends it.
            let _ = ports.wait_poses(Some(LAST_STEP_LINGER));
            return done(&ports, &window, &rows);
        }
    }
}

/// Writes the agent's [`AgentStats`] to `path` (if asked); a window its last step did not
/// stop counts to now ([`LoopWindow::cpu_us`]).
fn write_stats(
    path: Option<&Path>,
    id: usize,
    ports: &AgentPorts,
    window: &LoopWindow,
    rows: &PeerRows,
) -> anyhow::Result<()> {
    let Some(path) = path else { return Ok(()) };
    let stats = agent_stats(id, ports, window, rows);
    let json = serde_json::to_string_pretty(&stats).context("encoding the agent's stats")?;
    std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))
}

/// What agent `id` reports of its run.
fn agent_stats(id: usize, ports: &AgentPorts, window: &LoopWindow, rows: &PeerRows) -> AgentStats {
    let rejects = ports.stats();
    AgentStats {
        window: window.report(id),
        wakeups: ports.wakeups(),
        sleeps_ran_out: ports.sleeps_ran_out(),
        late_wakeups: ports.late_wakeups(),
        stalled_arrivals: ports.stalled_arrivals(),
        rejected: rejects
            .iter()
            .map(|(service, reason, count)| RejectedCount {
                service: service.to_owned(),
                reason: reason.label().to_owned(),
                count,
            })
            .collect(),
        superseded: rejects.superseded,
        peer_rows_shared: rows.shared,
        peer_rows_computed: rows.computed,
        on_board: ports.on_board(),
        command_samples: ports.command_samples(),
        yield_poll_us: u64::try_from(ports.yield_poll().as_micros()).unwrap_or(u64::MAX),
    }
}

/// Steps whose peers' positions came from the plant's rows, and steps that computed them.
#[derive(Debug, Default)]
struct PeerRows {
    shared: u64,
    computed: u64,
}

/// Whether robot `p` counts in the sums (25), (26) of this step. The plant's states, not this
/// agent's own view, decide the set: every agent sums over the same robots in the same step.
fn in_formation(p: &formation::msg::PoseStateEntry) -> bool {
    p.state().is_ok_and(|s| s.in_formation())
}

/// Logs a termination request and returns when it came.
fn asked_to_stop(id: usize) -> std::time::Instant {
    tracing::info!(
        "agent {id}: asked to stop; serving until the plant ends the run (at most {:.0} s)",
        STOP_GRACE.as_secs_f64()
    );
    std::time::Instant::now()
}

/// How long an agent keeps its ports after its last command, so the plant can still read it.
const LAST_STEP_LINGER: Duration = Duration::from_millis(500);

/// How long poses of another scenario may arrive, with none of ours, before the agent
/// concludes that the fleet under this run name runs another scenario file.
const FOREIGN_GRACE: Duration = Duration::from_secs(1);

/// What one wait for poses ended with.
enum Wait {
    /// New poses are in [`AgentPorts::last_poses`].
    Poses,
    /// None within the timeout.
    Timeout,
    /// The plant announced the end of the run.
    Ended,
    /// SIGINT or SIGTERM.
    Interrupted,
}

/// Waits up to `timeout` for the poses of a new step.
///
/// Before the first poses (`first`) it waits in short slices and refuses to join a fleet whose
/// poses all carry another scenario's hash, instead of waiting out the whole start timeout
/// for poses it will never accept.
fn wait_step(
    ports: &mut AgentPorts,
    spec: &FleetSpec,
    loaded: &app::Loaded,
    timeout: Duration,
    first: bool,
) -> anyhow::Result<Wait> {
    if timeout.is_zero() {
        return Ok(Wait::Timeout);
    }
    let mut end = Deadline::after(timeout);
    let mut foreign_since = None;
    loop {
        // After the first poses the whole timeout is one wait, which reads the clock for
        // its first slice from the deadline's own reading.
        let slice = if first {
            let left = end.left();
            if left.is_zero() {
                return Ok(Wait::Timeout);
            }
            Deadline::after(left.min(Duration::from_millis(200)))
        } else {
            end
        };
        let got = ports.wait_poses_until(Some(slice)).map(|p| p.is_some());
        match got {
            Ok(true) => return Ok(Wait::Poses),
            Ok(false) if ports.plant_ended() => return Ok(Wait::Ended),
            Ok(false) if !first => return Ok(Wait::Timeout),
            Ok(false) => {}
            Err(IpcError::Interrupted { .. }) => return Ok(Wait::Interrupted),
            Err(e) => return Err(e).context("waiting for poses"),
        }
        let stats = ports.stats();
        if stats.count(formation::ipc::Reason::ForeignScenario) > 0 {
            let now = std::time::Instant::now();
            if now - *foreign_since.get_or_insert(now) >= FOREIGN_GRACE {
                anyhow::bail!(
                    "fleet '{}' runs another scenario (hash {:#018x}), not {} (hash {:#018x}); \
                     refusing to join",
                    spec.run,
                    stats.last_foreign_hash.unwrap_or(0),
                    loaded.scenario.origin(),
                    spec.scenario_hash
                );
            }
        }
    }
}
