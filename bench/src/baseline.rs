//! What every baseline loop (bare iceoryx2, iceoryx2 + step gate, futex limit, Unix sockets)
//! shares: its arguments, the real-time ticker and the driver's statistics. A leaf module: the
//! loops use it, and [`crate::roles`] dispatches to the loops.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use formation::msg::{monotonic_ns, CommandMsg, PoseEntry};
use formation::stats::{LatencyHistogram, LoopStats, LoopWindow};
use formation::ticks::Schedule;

/// The 1 side of a 1 → n → 1 loop.
#[derive(Debug, Args)]
pub struct DriverArgs {
    /// Echoes.
    #[arg(long)]
    pub n: usize,
    /// Timed steps.
    #[arg(long)]
    pub steps: u64,
    /// Untimed steps before the timed ones.
    #[arg(long, default_value_t = 0)]
    pub warmup: u64,
    /// Tick rate; lockstep (as fast as it goes) without it.
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// iceoryx2 prefix (iox) or socket path (uds).
    #[arg(long)]
    pub prefix: String,
    /// Busy-poll instead of sleeping in the listener (iox only).
    #[arg(long)]
    pub spin: bool,
    /// The step gate's options.
    #[command(flatten)]
    pub gate: GateArgs,
    /// CPU to pin to.
    #[arg(long)]
    pub pin_cpu: Option<usize>,
    /// Where to write the LoopStats JSON.
    #[arg(long)]
    pub stats_json: PathBuf,
}

impl DriverArgs {
    pub(crate) fn timeout(&self) -> Duration {
        Duration::from_secs(10)
    }
}

/// The step gate's options, the same on both sides of a loop.
#[derive(Debug, Args)]
pub struct GateArgs {
    /// Wake through the step gate (`formation::ipc::PlantGate`/`AgentGate`) instead of
    /// iceoryx2 events; the data still moves in iceoryx2 samples (iox only).
    #[arg(long = "gate")]
    pub on: bool,
    /// With --gate: which data moves on iceoryx2 blackboards (one for the poses, one per echo
    /// for its command) instead of pub-sub samples (iox only).
    #[arg(long, value_enum, requires = "on")]
    pub board: Option<BoardData>,
    /// With --board poses or both: all of a step's poses in one blackboard entry (the header
    /// and up to 64 robots, one read per echo) instead of one entry per robot and one for the
    /// header.
    #[arg(long, requires = "board")]
    pub poses_block: bool,
    /// Poll the step gate this long before sleeping on its futex, µs (gate and futex loops).
    #[arg(long, default_value_t = 0)]
    pub gate_spin_us: u64,
    /// The driver polls the step gate with sched_yield this long before it sleeps on it, µs
    /// (gate and futex loops; the fleet's `formation-plant --yield-poll-us`).
    #[arg(long, default_value_t = 0)]
    pub driver_yield_poll_us: u64,
    /// Each echo polls the step gate with sched_yield this long before it sleeps on it, µs
    /// (gate and futex loops; the fleet's `formation-plant --agent-yield-poll-us`).
    #[arg(long, default_value_t = 0)]
    pub echo_yield_poll_us: u64,
}

/// What the `iox2-board` loop moves on blackboards; the rest stays in samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BoardData {
    /// The poses only; the commands stay in samples.
    Poses,
    /// The commands only; the poses stay in samples.
    Commands,
    /// Both.
    Both,
}

impl BoardData {
    pub fn poses(self) -> bool {
        self != BoardData::Commands
    }
    pub fn commands(self) -> bool {
        self != BoardData::Poses
    }
    /// The value of `--board`, as clap spells it.
    pub fn arg(self) -> String {
        clap::ValueEnum::to_possible_value(&self)
            .expect("no variant is skipped")
            .get_name()
            .to_owned()
    }
}

impl GateArgs {
    /// Whether the poses move as one blackboard entry: `--poses-block` with the poses on
    /// boards (`--board poses` or `both`).
    pub fn poses_in_one_entry(&self) -> bool {
        self.poses_block && self.board.is_some_and(BoardData::poses)
    }

    /// How long the gate and futex loops poll before they sleep.
    pub fn spin(&self) -> Duration {
        Duration::from_micros(self.gate_spin_us)
    }

    /// How long the driver of a gate or futex loop polls with `sched_yield` before it sleeps.
    pub fn driver_yield_poll(&self) -> Duration {
        Duration::from_micros(self.driver_yield_poll_us)
    }

    /// How long an echo of a gate or futex loop polls with `sched_yield` before it sleeps.
    pub fn echo_yield_poll(&self) -> Duration {
        Duration::from_micros(self.echo_yield_poll_us)
    }
}

/// The poses every baseline driver publishes: one per robot, fixed.
pub fn poses(n: usize) -> Vec<PoseEntry> {
    (0..n)
        .map(|i| PoseEntry {
            x: i as f64,
            y: -(i as f64),
            theta: 0.5,
        })
        .collect()
}

/// One of the n sides of a 1 → n → 1 loop.
#[derive(Debug, Args)]
pub struct EchoArgs {
    /// Fleet size.
    #[arg(long)]
    pub n: usize,
    /// This echo's id, 0..n.
    #[arg(long)]
    pub id: usize,
    /// Steps in all (warm-up included); the echo exits after the last.
    #[arg(long)]
    pub total_steps: u64,
    /// iceoryx2 prefix (iox) or socket path (uds).
    #[arg(long)]
    pub prefix: String,
    /// Busy-poll instead of sleeping in the listener (iox only).
    #[arg(long)]
    pub spin: bool,
    /// The step gate's options.
    #[command(flatten)]
    pub gate: GateArgs,
    /// CPU to pin to.
    #[arg(long)]
    pub pin_cpu: Option<usize>,
    /// Where to write the echo's loop CPU ([`formation::stats::LoopCpu`]) as JSON.
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
}

impl EchoArgs {
    pub(crate) fn timeout(&self) -> Duration {
        // Generous: the first poses come once all n echoes are up, which on a loaded machine
        // with n = 64 takes seconds.
        Duration::from_secs(60)
    }

    /// Ends the echo's loop window and writes it to `--stats-json`, if given.
    pub fn write_stats(&self, window: &mut LoopWindow) -> anyhow::Result<()> {
        window.stop();
        let Some(path) = &self.stats_json else {
            return Ok(());
        };
        let json = serde_json::to_string_pretty(&window.report(self.id))
            .context("encoding the echo's stats")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))
    }
}

/// Wall-clock ticks of a real-time driver; lockstep when it has no rate. The same schedule
/// as the plant's ([`formation::ticks`]): moved on after a stall longer than a period.
pub struct Ticker {
    schedule: Option<Schedule>,
    t0: u64,
    k: u64,
}

impl Ticker {
    /// A ticker at `rate_hz` (None: lockstep).
    pub fn new(rate_hz: Option<f64>) -> Self {
        Self {
            schedule: rate_hz.map(|r| Schedule::new(Duration::from_nanos((1e9 / r) as u64))),
            t0: 0,
            k: 0,
        }
    }

    /// Sleeps until the next tick, like the plant's real-time loop; returns the step's
    /// deadline [ns, CLOCK_MONOTONIC], None in lockstep.
    pub fn wait(&mut self, stats: &mut DriverStats) -> Option<u64> {
        let schedule = self.schedule.as_mut()?;
        if self.k == 0 {
            self.t0 = monotonic_ns();
        }
        let now = monotonic_ns();
        let tick = schedule.tick(self.k, Duration::from_nanos(now - self.t0));
        self.k += 1;
        let at = self.t0 + tick.at.as_nanos() as u64;
        if tick.slipped.is_some() {
            stats.overruns += 1;
        } else if at > now {
            std::thread::sleep(Duration::from_nanos(at - now));
        }
        Some(self.t0 + tick.deadline.as_nanos() as u64)
    }
}

/// What a driver measures, written as [`LoopStats`] like the plant's `--stats-json`.
pub struct DriverStats {
    n: usize,
    warmup: u64,
    start: Instant,
    /// The driver's CPU from the start of its first timed step to the end of its last.
    window: LoopWindow,
    loop_latency: LatencyHistogram,
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    ret: LatencyHistogram,
    misses: Vec<u64>,
    steps: u64,
    pub(crate) overruns: u64,
    pub(crate) wakeups: u64,
}

impl DriverStats {
    /// Empty statistics for `a`'s loop.
    pub fn new(n: usize, a: &DriverArgs) -> Self {
        Self {
            n,
            warmup: a.warmup,
            start: Instant::now(),
            window: LoopWindow::default(),
            loop_latency: LatencyHistogram::new(),
            wake: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            ret: LatencyHistogram::new(),
            misses: vec![0; n],
            steps: 0,
            overruns: 0,
            wakeups: 0,
        }
    }

    /// Step `k` begins: the first timed one starts the loop's CPU window.
    pub fn begin(&mut self, k: u64) {
        if k >= self.warmup {
            self.window.step();
        }
    }

    /// Records one timed step: published at `t_pub`, complete at `last`, each command with
    /// its receive time. A command received after `deadline` is a miss.
    pub fn record(
        &mut self,
        t_pub: u64,
        last: u64,
        deadline: Option<u64>,
        cmds: &[(CommandMsg, u64)],
    ) {
        if self.steps == 0 {
            self.start = Instant::now();
        }
        self.steps += 1;
        self.loop_latency.record(last.saturating_sub(t_pub));
        for (c, rx) in cmds {
            self.wake.record(c.t_wake_ns.saturating_sub(t_pub));
            self.compute
                .record(c.t_publish_ns.saturating_sub(c.t_wake_ns));
            self.ret.record(rx.saturating_sub(c.t_publish_ns));
            if deadline.is_some_and(|d| *rx > d) {
                self.misses[c.agent_id as usize] += 1;
            }
        }
    }

    /// Ends the loop's CPU window and writes the statistics to `a.stats_json`.
    pub fn write(&mut self, a: &DriverArgs) -> anyhow::Result<()> {
        self.window.stop();
        let elapsed = self.start.elapsed().as_secs_f64();
        let report = LoopStats {
            n: self.n,
            steps: self.steps,
            mode: if a.rate_hz.is_some() {
                "realtime"
            } else {
                "lockstep"
            }
            .into(),
            rate_hz: a.rate_hz,
            elapsed_s: elapsed,
            steps_per_s: self.steps as f64 / elapsed.max(1e-9),
            loop_latency_us: self.loop_latency.percentiles(),
            hop_wake_us: self.wake.percentiles(),
            hop_compute_us: self.compute.percentiles(),
            hop_return_us: self.ret.percentiles(),
            misses: self.misses.clone(),
            overruns: self.overruns,
            plant_wakeups: self.wakeups,
            loop_cpu_us: Some(self.window.cpu_us()),
            loop_allocations: self.window.allocations(),
            board_commands: None,
            unread_arrivals: None,
        };
        write_stats(&a.stats_json, &report)
    }
}

pub(crate) fn write_stats(path: &std::path::Path, report: &LoopStats) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(report).context("encoding stats")?;
    std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))
}
