//! `formation-plant`: see `formation-plant --help`.

use clap::Parser;
use formation::app::{self, AppError};
use formation_plant::cli::Cli;
use formation_plant::fleet::FleetOptions;
use std::time::Duration;

// Counts the process's heap allocations for its loop window's report (--stats-json).
#[global_allocator]
static ALLOCATOR: &formation::stats::StatsAlloc<std::alloc::System> =
    &formation::stats::INSTRUMENTED_SYSTEM;

fn main() {
    app::init_logging();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        let code = e.downcast_ref::<AppError>().map_or(1, AppError::exit_code);
        app::eprint_line(format_args!("formation-plant: error: {e:#}"));
        std::process::exit(code);
    }
}

/// The lockstep plant's default `--yield-poll-us` (measured in docs/benchmarks.md).
const LOCKSTEP_YIELD_POLL_US: u64 = 50;

/// The real-time plant's default `--yield-poll-us`: after the agents' step got cheaper it
/// took the n = 4, 1 kHz p50 from 1.4-1.5 x the futex limit's to 1.1-1.3 x
/// (docs/benchmarks.md, "The plant's `sched_yield` poll in real time, again").
const REALTIME_YIELD_POLL_US: u64 = 100;

/// The `--agent-yield-poll-us` a lockstep plant asks of its agents (docs/benchmarks.md, "The
/// agents' poll, set by the plant"); in real time it asks none, the next poses being a period
/// away.
const LOCKSTEP_AGENT_YIELD_POLL_US: u64 = 20;

/// Agents per CPU up to which a lockstep plant asks its agents to poll. The poll pays only
/// for an agent whose next poses come within it; with more agents per CPU the rest of the
/// step outlasts it, and at n = 64 on 2 CPUs it cost 3-10 % of the loop CPU (docs/benchmarks.md,
/// "The agents' poll by fleet size").
const AGENT_POLL_MAX_AGENTS_PER_CPU: usize = 8;

/// The default `--agent-yield-poll-us` of a lockstep plant of `n` agents on `cpus` CPUs.
fn lockstep_agent_poll_us(n: usize, cpus: usize) -> u64 {
    if n <= AGENT_POLL_MAX_AGENTS_PER_CPU * cpus.max(1) {
        LOCKSTEP_AGENT_YIELD_POLL_US
    } else {
        0
    }
}

/// The CPUs this plant, and so the fleet it starts with, may run on.
fn online_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A poll option's value, or its default for the mode: (lockstep, real time) µs.
fn poll_or_default(us: Option<u64>, lockstep: bool, (ls, rt): (u64, u64)) -> Duration {
    Duration::from_micros(us.unwrap_or(if lockstep { ls } else { rt }))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let loaded = app::load(&cli.scenario)?;
    app::vet(&loaded, cli.allow_violations, cli.verbose)?;
    if cli.describe {
        let s = &loaded.scenario;
        app::print_line(format_args!("name={}", s.name));
        app::print_line(format_args!("n={}", s.n()));
        app::print_line(format_args!("steps={}", s.steps()));
        app::print_line(format_args!("h={}", s.h));
        app::print_line(format_args!("hash={:016x}", s.hash()));
        return Ok(());
    }
    if cli.in_process {
        let out = cli
            .out
            .clone()
            .unwrap_or_else(|| ["runs", &loaded.scenario.name].iter().collect());
        return formation_plant::in_process::run(loaded, out);
    }
    let spec = app::fleet_spec(&loaded, cli.run.as_deref(), cli.prefix.as_deref())?;
    let rate = cli.rate_hz.unwrap_or(1.0 / loaded.scenario.h);
    if !(rate.is_finite() && rate > 0.0 && rate <= 100_000.0) {
        return Err(AppError::BadInput(format!(
            "--rate-hz {rate}: must be a positive rate of at most 100 kHz"
        ))
        .into());
    }
    let connect_timeout = Duration::try_from_secs_f64(cli.connect_timeout).map_err(|_| {
        AppError::BadInput(format!(
            "--connect-timeout {}: must be a non-negative number of seconds",
            cli.connect_timeout
        ))
    })?;
    let n = loaded.scenario.n();
    let mut start_without = Vec::new();
    for &id in &cli.start_without {
        if id == 0 || id > n {
            return Err(AppError::BadInput(format!(
                "--start-without {id}: no such robot; {} has robots 1..={n}",
                loaded.scenario.origin()
            ))
            .into());
        }
        if !start_without.contains(&(id - 1)) {
            start_without.push(id - 1);
        }
    }
    if start_without.len() == n {
        return Err(AppError::BadInput(format!(
            "--start-without: all {n} robots left out; at least one controller must start the fleet"
        ))
        .into());
    }
    let opts = FleetOptions {
        spec,
        lockstep: cli.lockstep,
        period: Duration::from_secs_f64(1.0 / rate),
        stop_after_misses: cli.stop_after_misses,
        connect_timeout,
        wait_recorder: cli.wait_recorder,
        lockstep_timeout: Duration::from_secs(5),
        max_perturb: (1.0, std::f64::consts::PI),
        stats_json: cli.stats_json.clone(),
        spin: cli.spin,
        yield_poll: poll_or_default(
            cli.yield_poll_us,
            cli.lockstep,
            (LOCKSTEP_YIELD_POLL_US, REALTIME_YIELD_POLL_US),
        ),
        agent_yield_poll: poll_or_default(
            cli.agent_yield_poll_us,
            cli.lockstep,
            (lockstep_agent_poll_us(loaded.model.n(), online_cpus()), 0),
        ),
        start_without,
    };
    formation::sched::apply(cli.pin_cpu, cli.rt_priority, None);
    formation_plant::fleet::run(loaded, opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lockstep_plant_asks_for_the_agents_poll_up_to_8_agents_per_cpu() {
        assert_eq!(lockstep_agent_poll_us(4, 2), 20);
        assert_eq!(lockstep_agent_poll_us(16, 2), 20);
        assert_eq!(lockstep_agent_poll_us(17, 2), 0);
        assert_eq!(lockstep_agent_poll_us(64, 2), 0);
        assert_eq!(lockstep_agent_poll_us(64, 8), 20);
        // No CPU count known: taken as one.
        assert_eq!(lockstep_agent_poll_us(8, 0), 20);
        assert_eq!(lockstep_agent_poll_us(9, 0), 0);
    }
}
