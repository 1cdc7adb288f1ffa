//! Command line of `formation-plant`.

use std::path::PathBuf;

use clap::Parser;

/// The plant: owns time, integrates every unicycle exactly at the control period, clamps the
/// actuators, applies disturbances, and publishes each robot's pose every step.
///
/// With `--in-process` it runs the whole fleet inside this process (the same law and plant
/// step the fleet processes use) as fast as it can and writes the run directory.
#[derive(Debug, Parser)]
#[command(name = "formation-plant", version)]
pub struct Cli {
    /// Scenario file (TOML), e.g. scenarios/paper-ellipse.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,

    /// Run the whole fleet in this process instead of serving agent processes.
    #[arg(long)]
    pub in_process: bool,

    /// Output directory of an in-process run [default: runs/<scenario name>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,

    /// Vet the scenario, print `name=`, `n=`, `steps=`, `h=`, `hash=` lines and exit (for
    /// launch.sh and scripts).
    #[arg(long, conflicts_with_all = ["in_process", "lockstep"])]
    pub describe: bool,

    /// Run even if the scenario breaks an assumption of Theorem 1.
    #[arg(long)]
    pub allow_violations: bool,

    /// Log every assumption of Theorem 1 with every agent's figures, not only the failures and
    /// the verdict.
    #[arg(long)]
    pub verbose: bool,

    /// Fleet run name, part of every service name [default: the scenario's name].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,

    /// Lockstep: wait for all n commands of each step, as fast as the fleet allows.
    #[arg(long, conflicts_with = "in_process")]
    pub lockstep: bool,

    /// Wall-clock tick rate in real-time mode [default: 1/h]. The simulated period stays h,
    /// so at another rate simulated time runs rate·h times faster than the wall clock.
    #[arg(long, value_name = "HZ", conflicts_with_all = ["in_process", "lockstep"],
          allow_negative_numbers = true)]
    pub rate_hz: Option<f64>,

    /// Start time without robot I's controller (repeatable): robot I starts stopped, out of
    /// the formation, and joins it when `formation-agent --id I` connects. Real time only.
    #[arg(long, value_name = "I", conflicts_with_all = ["in_process", "lockstep"])]
    pub start_without: Vec<usize>,

    /// Consecutive deadline misses after which a robot is stopped (v = ω = 0) until its
    /// controller is back.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub stop_after_misses: u32,

    /// Seconds to wait for every agent (and the recorder) to connect before time starts.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 30.0,
        allow_negative_numbers = true
    )]
    pub connect_timeout: f64,

    /// Also wait for a recorder (formation-monitor record) before time starts: until its
    /// telemetry subscriber is there and it has acknowledged once on the progress channel, so
    /// that it gets step 0.
    #[arg(long)]
    pub wait_recorder: bool,

    /// Write the loop's latency statistics (HDR percentiles per hop) and the plant's CPU time
    /// from time started to the last step (`loop_cpu_us`) as JSON to FILE at the end.
    #[arg(long, value_name = "FILE")]
    pub stats_json: Option<PathBuf>,

    /// iceoryx2 resource prefix isolating this fleet [env: FORMATION_PREFIX, default: formation_].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,

    /// Busy-poll for new samples instead of sleeping until notified: lower latency, but one
    /// whole CPU for this process. For benchmarks with a core per process.
    #[arg(long)]
    pub spin: bool,

    /// Poll with sched_yield for up to US microseconds before sleeping on the step gate while
    /// the commands of a step are outstanding (0: sleep at once) [default: 50 in lockstep, 100
    /// in real time]. The poll keeps this vCPU from idling between a step's send and its last
    /// answer: lockstep n = 4 p50 92–99 → 39–41 µs, CPU per step lower; real time n = 4 at
    /// 1 kHz p50 57–63 → 45–52 µs (docs/benchmarks.md).
    #[arg(long, value_name = "US")]
    pub yield_poll_us: Option<u64>,

    /// Ask the agents on this host to poll the step gate with sched_yield for up to US
    /// microseconds after their command before they sleep on it (0: sleep at once) [default:
    /// in lockstep 20 for up to 8 robots per CPU and 0 beyond, 0 in real time]. In lockstep
    /// the next poses follow within tens of µs: against no poll, p50 0.53 x at n = 4, 0.87 x
    /// at n = 16; at n = 64 on 2 CPUs the poll cost 3-10 % of the loop CPU. A poll whose yield
    /// lost the CPU to a hog for over 1 ms sleeps at once for the next 1 000 waits
    /// (docs/benchmarks.md). An agent's own --yield-poll-us overrides it.
    #[arg(long, value_name = "US")]
    pub agent_yield_poll_us: Option<u64>,

    /// Pin this process to CPU C (sched_setaffinity); refused pins are logged, not fatal.
    #[arg(long, value_name = "C")]
    pub pin_cpu: Option<usize>,

    /// Run with SCHED_FIFO at priority P (1..=99; needs CAP_SYS_NICE); falls back to the
    /// normal scheduler with a warning.
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
}
