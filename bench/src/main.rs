//! `formation-bench`: loop latency of the real fleet against the transport's own limit (bare
//! iceoryx2), blocking Unix sockets and the in-process step, and of the fleet stretched over
//! two hosts by formation-bridge. See `formation-bench --help`.

mod baseline;
mod board;
mod bridged;
mod futex;
mod iox;
mod machine;
mod procs;
mod report;
mod roles;
mod scen;
mod uds;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use formation::stats::{LoopCpu, LoopStats};

use crate::machine::Machine;
use crate::procs::Children;
use crate::report::Row;

/// Measures the fleet's loop latency (poses of step k published → the plant holds all n
/// commands of step k) with the real `formation-plant` and `formation-agent` binaries, and the
/// same loop as a bare iceoryx2 round trip, over blocking Unix domain sockets, and in one
/// process, for several fleet sizes, in lockstep and in real time, blocking and spinning.
///
/// "fleet-bridged" rows (n = 4, lockstep and every rate, right after the all-local n = 4 row
/// they compare with): agents 3 and 4 run on a second iceoryx2 prefix ("host B") behind a
/// second formation-bridge, joined to the plant's prefix ("host A") over Zenoh TCP on
/// loopback, on this one machine. Their notes add the bridges' own hop percentiles.
///
/// Prints one table row per config (percentiles from HDR histograms, deadline misses, CPU time
/// per step summed over all processes — "run": their whole lives, getrusage(RUSAGE_CHILDREN);
/// "loop": each process's CLOCK_PROCESS_CPUTIME_ID from its first step to its last — steps/s,
/// the ratios to bare iceoryx2 and to the futex limit, socket/fleet) under a header naming the
/// machine, then the goals.
/// Numbers are only as quiet as the machine: the load average is printed with them.
#[derive(Debug, Parser)]
#[command(name = "formation-bench", version)]
struct Cli {
    #[command(subcommand)]
    role: Option<RoleCmd>,

    /// A few hundred steps per config, n = 1 and 4 (plus n = 16 in lockstep), the bridged n = 4
    /// rows included: a smoke test.
    #[arg(long)]
    quick: bool,

    /// Print the report as JSON (machine, rows, goals) instead of the table.
    #[arg(long)]
    json: bool,

    /// Also write the table to FILE.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,

    /// Directory of formation-plant and formation-agent [default: this executable's].
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,

    /// Fleet sizes.
    #[arg(long, value_name = "N,...", value_delimiter = ',', default_values_t = [1usize, 4, 16, 64])]
    ns: Vec<usize>,

    /// Real-time tick rates, Hz.
    #[arg(long, value_name = "HZ,...", value_delimiter = ',', default_values_t = [100.0, 1000.0])]
    rates: Vec<f64>,

    /// Seconds of the two goal configs (n = 4 at 1 kHz, n = 64 at 100 Hz), for the fleet and
    /// the futex-limit row it is compared with.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    goal_seconds: f64,

    /// Seconds of every other real-time config.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    other_seconds: f64,

    /// Steps of each lockstep config (the paper-ellipse has 6000).
    #[arg(long, value_name = "N", default_value_t = 6000)]
    lockstep_steps: u64,

    /// Run the selected configs R times, in reverse order every other round. The table shows
    /// each round; the ratios compare rows of the same round, and each ratio goal is judged
    /// on the median of its rounds' ratios (one table on a shared VM moves by up to 0.5).
    #[arg(long, value_name = "R", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    rounds: u32,

    /// Skip the spin rows (busy-polling: `--spin` on plant, agents and the bare loop).
    #[arg(long)]
    no_spin: bool,

    /// Fleet sizes that also run spinning; beyond the core count a spinner only steals the
    /// CPU its peer needs.
    #[arg(long, value_name = "N,...", value_delimiter = ',', default_values_t = [1usize, 4])]
    spin_ns: Vec<usize>,

    /// Pin processes to CPUs round-robin (plant/driver on CPU 0, agent i on CPU (1 + i) mod
    /// cores).
    #[arg(long)]
    pin: bool,

    /// Pass `--rt-priority P` (SCHED_FIFO) to the plant and the agents.
    #[arg(long, value_name = "P")]
    rt_priority: Option<i32>,

    /// Keep every config's files in DIR (created if missing) once the config has ended,
    /// passed or failed: the children's logs (the plant's missed-step lines among them), the
    /// plant's and each agent's stats JSON (wake-ups, late wake-ups, superseded poses) and the
    /// scenario, as DIR/cfgI-... with I the config's index over all rounds. Copied after the
    /// config's processes have left, so the copy never runs beside a measurement.
    #[arg(long, value_name = "DIR")]
    keep_logs: Option<PathBuf>,

    /// Only run configs whose label contains this text (e.g. "fleet realtime"). Labels are
    /// "TRANSPORT MODE WAIT n=N", e.g. "fleet realtime 100 Hz block n=4"; a bridged config's
    /// is "fleet MODE bridged ...", e.g. "fleet lockstep bridged block n=4", "fleet realtime
    /// bridged 100 Hz block n=4", so "fleet lockstep" selects it too and "bridged" only it.
    #[arg(long, value_name = "TEXT")]
    only: Option<String>,

    /// Only the bridged configs and their all-local twins (fleet, same n, mode and rate),
    /// side by side; with --only, the pairs of which either label matches. Needs 4 in --ns.
    #[arg(long, conflicts_with = "no_bridged")]
    bridged: bool,

    /// Skip the bridged rows (no formation-bridge needed).
    #[arg(long)]
    no_bridged: bool,

    /// How long the step-gate rows ("futex-limit", "iox2-gate", "iox2-board") poll before
    /// they sleep on the futex, µs.
    #[arg(long, value_name = "US", default_value_t = 0)]
    gate_spin_us: u64,

    /// How long the step-gate rows' driver polls with sched_yield before it sleeps on the
    /// futex, µs (the fleet's plant: `--plant-yield-poll-us`) [default: 0, blocking, the
    /// floor for blocking wake-ups].
    #[arg(long, value_name = "US", default_value_t = 0)]
    gate_driver_yield_poll_us: u64,

    /// How long the step-gate rows' echoes poll with sched_yield before they sleep on the
    /// futex, µs (the fleet's agents: `--agent-yield-poll-us`) [default: 0, blocking].
    #[arg(long, value_name = "US", default_value_t = 0)]
    gate_echo_yield_poll_us: u64,

    /// What the "iox2-board" row moves on iceoryx2 blackboards; the rest moves in samples as
    /// in "iox2-gate".
    #[arg(long, value_enum, default_value = "both")]
    board_data: baseline::BoardData,

    /// The "iox2-board" row's poses as one blackboard entry (header and robots, n <= 64)
    /// instead of one entry per robot and one for the header.
    #[arg(long)]
    board_poses_block: bool,

    /// Pass `--yield-poll-us US` to the fleet's plant (sched_yield polling before it sleeps on
    /// the step gate) [default: not passed, the plant's own default].
    #[arg(long, value_name = "US")]
    plant_yield_poll_us: Option<u64>,

    /// Pass `--yield-poll-us US` to the fleet's agents (sched_yield polling before they sleep
    /// on the step gate) [default: not passed: what the plant asks, 20 µs in lockstep, 0 in
    /// real time].
    #[arg(long, value_name = "US")]
    agent_yield_poll_us: Option<u64>,
}

#[derive(Debug, Subcommand)]
enum RoleCmd {
    /// Internal: a baseline process started by the bench itself.
    #[command(hide = true)]
    Role {
        #[command(subcommand)]
        role: roles::Role,
    },
}

// Counts heap allocations, so that the baselines' drivers and echoes and the in-process step
// report them per step beside the fleet's (the rows' allocations).
#[global_allocator]
static ALLOCATOR: &formation::stats::StatsAlloc<std::alloc::System> =
    &formation::stats::INSTRUMENTED_SYSTEM;

fn main() {
    formation::app::init_logging();
    let cli = Cli::parse();
    let result = match &cli.role {
        Some(RoleCmd::Role { role }) => roles::run(role),
        None => bench(&cli),
    };
    if let Err(e) = result {
        eprintln!("formation-bench: error: {e:#}");
        // 128 + SIGINT, as a shell reports a job stopped by Ctrl-C.
        std::process::exit(if procs::interrupted() { 130 } else { 1 });
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Transport {
    Fleet,
    /// The fleet with agents [`bridged::REMOTE`] behind two formation-bridge processes.
    FleetBridged,
    BareIox,
    /// Bare iceoryx2 samples, wake-ups through the step gate.
    IoxGate,
    /// Bare iceoryx2 blackboards, wake-ups through the step gate.
    IoxBoard,
    /// The futex limit: data and wake-ups in one step-gate segment.
    Futex,
    Uds,
    InProcess,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Fleet => "fleet",
            Transport::FleetBridged => "fleet-bridged",
            Transport::BareIox => "bare-iox2",
            Transport::IoxGate => "iox2-gate",
            Transport::IoxBoard => "iox2-board",
            Transport::Futex => "futex-limit",
            Transport::Uds => "uds",
            Transport::InProcess => "in-process",
        }
    }
}

#[derive(Clone, Debug)]
struct Config {
    transport: Transport,
    n: usize,
    /// None: lockstep.
    rate_hz: Option<f64>,
    steps: u64,
    spin: bool,
}

impl Config {
    fn label(&self) -> String {
        let bridged = self.transport == Transport::FleetBridged;
        let mode = match self.rate_hz {
            None if bridged => "lockstep bridged".into(),
            None => "lockstep".into(),
            Some(r) if bridged => format!("realtime bridged {r} Hz"),
            Some(r) => format!("realtime {r} Hz"),
        };
        format!(
            "{} {mode} {} n={}",
            if bridged {
                "fleet"
            } else {
                self.transport.name()
            },
            if self.spin { "spin" } else { "block" },
            self.n
        )
    }

    /// Whether `self` is the all-local fleet config that bridged config `b` compares with.
    fn local_twin_of(&self, b: &Config) -> bool {
        self.transport == Transport::Fleet
            && b.transport == Transport::FleetBridged
            && self.n == b.n
            && self.rate_hz == b.rate_hz
            && self.spin == b.spin
    }
}

fn configs(cli: &Cli) -> Vec<Config> {
    let mut v = Vec::new();
    let lockstep_steps = if cli.quick { 300 } else { cli.lockstep_steps };
    let mut lock_ns = if cli.quick {
        vec![1, 4, 16]
    } else {
        cli.ns.clone()
    };
    lock_ns.dedup();
    let rt_ns: Vec<usize> = if cli.quick {
        vec![1, 4]
    } else {
        cli.ns.clone()
    };
    let c = |transport, n, rate_hz, steps, spin| Config {
        transport,
        n,
        rate_hz,
        steps,
        spin,
    };
    let bridged = |n: usize| !cli.no_bridged && n == bridged::N;
    for &n in &lock_ns {
        for t in [
            Transport::InProcess,
            Transport::Fleet,
            Transport::BareIox,
            Transport::IoxGate,
            Transport::IoxBoard,
            Transport::Uds,
            Transport::Futex,
        ] {
            v.push(c(t, n, None, lockstep_steps, false));
            // Right after its all-local twin: both see the machine in the same state.
            if t == Transport::Fleet && bridged(n) {
                v.push(c(Transport::FleetBridged, n, None, lockstep_steps, false));
            }
        }
    }
    let spin_ns: Vec<usize> = if cli.no_spin {
        vec![]
    } else if cli.quick {
        vec![1]
    } else {
        cli.spin_ns.clone()
    };
    for &n in &spin_ns {
        for t in [Transport::Fleet, Transport::BareIox] {
            v.push(c(t, n, None, lockstep_steps, true));
        }
    }
    for &rate in &cli.rates {
        for &n in &rt_ns {
            let goal = (n == 4 && rate == 1000.0) || (n == 64 && rate == 100.0);
            // Only the fleet's goal configs need the full minute, and the futex-limit row
            // that the n = 4 goal compares misses with; the other baselines measure the same
            // loop's distribution, for which a few seconds are plenty.
            let steps = |t: Transport| {
                let seconds = if cli.quick {
                    // 100 steps at 100 Hz: the smoke run checks rows, not distributions.
                    (100.0 / rate).max(0.2)
                } else if goal && matches!(t, Transport::Fleet | Transport::Futex) {
                    cli.goal_seconds
                } else {
                    cli.other_seconds
                };
                (seconds * rate).round() as u64
            };
            for t in [
                Transport::Fleet,
                Transport::BareIox,
                Transport::IoxGate,
                Transport::IoxBoard,
                Transport::Uds,
                Transport::Futex,
            ] {
                v.push(c(t, n, Some(rate), steps(t), false));
                if t == Transport::Fleet && bridged(n) {
                    // The other configs' length: the goal's minute is the local fleet's.
                    let s = steps(Transport::BareIox);
                    v.push(c(Transport::FleetBridged, n, Some(rate), s, false));
                }
            }
            if spin_ns.contains(&n) && rate == 1000.0 {
                for t in [Transport::Fleet, Transport::BareIox] {
                    v.push(c(t, n, Some(rate), steps(Transport::BareIox), true));
                }
            }
        }
    }
    let matches = |c: &Config| {
        cli.only
            .as_ref()
            .is_none_or(|o| c.label().contains(o.as_str()))
    };
    if cli.bridged {
        // A pair stays when either half matches --only.
        let pairs: Vec<(usize, usize)> = v
            .iter()
            .enumerate()
            .filter(|(_, b)| b.transport == Transport::FleetBridged)
            .filter_map(|(bi, b)| {
                let li = v.iter().position(|l| l.local_twin_of(b))?;
                (matches(b) || matches(&v[li])).then_some((li, bi))
            })
            .collect();
        let keep: Vec<bool> = (0..v.len())
            .map(|i| pairs.iter().any(|&(l, b)| i == l || i == b))
            .collect();
        let mut keep = keep.into_iter();
        v.retain(|_| keep.next().unwrap_or(false));
    } else {
        v.retain(matches);
    }
    v
}

struct Env {
    bin_dir: PathBuf,
    self_exe: PathBuf,
    tmp: PathBuf,
    cpus: usize,
    pin: bool,
    rt_priority: Option<i32>,
    quick: bool,
    gate_spin_us: u64,
    gate_driver_yield_poll_us: u64,
    gate_echo_yield_poll_us: u64,
    board_data: baseline::BoardData,
    board_poses_block: bool,
    plant_yield_poll_us: Option<u64>,
    agent_yield_poll_us: Option<u64>,
    /// Whether the fleet's formation-agent writes `--stats-json` (older builds do not: their
    /// rows then have no loop CPU).
    agent_stats: bool,
}

/// Removes the bench's scratch directory on every exit path.
struct TmpDir(PathBuf);

impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn bench(cli: &Cli) -> anyhow::Result<()> {
    procs::watch_signals();
    let self_exe = std::env::current_exe().context("locating formation-bench")?;
    let bin_dir = match &cli.bin_dir {
        Some(d) => d.clone(),
        None => self_exe
            .parent()
            .context("formation-bench has no parent directory")?
            .to_owned(),
    };
    for b in ["formation-plant", "formation-agent"] {
        if !bin_dir.join(b).is_file() {
            bail!(
                "{} not found in {} (build with `cargo build --release --bins` or pass --bin-dir)",
                b,
                bin_dir.display()
            );
        }
    }
    if cli.ns.iter().any(|&n| n == 0 || n > 256) {
        bail!("--ns: fleet sizes must be 1..=256");
    }
    if cli.rates.iter().any(|&r| !(r > 0.0 && r <= 100_000.0)) {
        bail!("--rates: rates must be in (0, 100000] Hz");
    }
    let agent_stats = procs::help_mentions(&bin_dir.join("formation-agent"), "--stats-json");
    if !agent_stats {
        tracing::warn!(
            "{}/formation-agent has no --stats-json (an older build): the fleet rows get no \
             loop CPU",
            bin_dir.display()
        );
    }
    if let Some(dir) = &cli.keep_logs {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--keep-logs: creating {}", dir.display()))?;
    }
    let tmp = std::env::temp_dir().join(format!("formation-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let _tmp_guard = TmpDir(tmp.clone());
    let mut machine = Machine::probe();
    let env = Env {
        bin_dir,
        self_exe,
        tmp,
        cpus: machine.cpus,
        pin: cli.pin,
        rt_priority: cli.rt_priority,
        quick: cli.quick,
        gate_spin_us: cli.gate_spin_us,
        gate_driver_yield_poll_us: cli.gate_driver_yield_poll_us,
        gate_echo_yield_poll_us: cli.gate_echo_yield_poll_us,
        board_data: cli.board_data,
        board_poses_block: cli.board_poses_block,
        plant_yield_poll_us: cli.plant_yield_poll_us,
        agent_yield_poll_us: cli.agent_yield_poll_us,
        agent_stats,
    };
    let configs = configs(cli);
    if cli.bridged && configs.is_empty() {
        bail!(
            "--bridged: no bridged config selected (they are n = {} only: add it to --ns; \
             check --only)",
            bridged::N
        );
    }
    let bridge_bin = env.bin_dir.join("formation-bridge");
    if configs
        .iter()
        .any(|c| c.transport == Transport::FleetBridged)
        && !bridge_bin.is_file()
    {
        bail!(
            "formation-bridge not found in {} for the bridged rows (build with `cargo build \
             --release --bins`, pass --bin-dir, or skip them with --no-bridged)",
            env.bin_dir.display()
        );
    }
    let rounds = cli.rounds as usize;
    let total = configs.len() * rounds;
    let mut rows = Vec::new();
    let mut failed = Vec::new();
    'rounds: for round in 1..=rounds {
        let order: Vec<usize> = if round % 2 == 1 {
            (0..configs.len()).collect()
        } else {
            (0..configs.len()).rev().collect()
        };
        // Listed in config order whatever order they ran in.
        let mut of_round: Vec<(usize, report::Row)> = Vec::new();
        for i in order {
            if procs::interrupted() {
                rows.extend(sorted(of_round));
                break 'rounds;
            }
            let cfg = &configs[i];
            let label = if rounds > 1 {
                format!("{} (round {round} of {rounds})", cfg.label())
            } else {
                cfg.label()
            };
            let done = rows.len() + of_round.len() + failed.len();
            tracing::info!("[{}/{total}] {label}", done + 1);
            // Each run its own prefix, scenario and files.
            let idx = (round - 1) * configs.len() + i;
            let ran = run_config(&env, idx, cfg);
            if let Some(dir) = &cli.keep_logs {
                if let Err(e) = keep_files(&env.tmp, idx, dir) {
                    tracing::warn!("--keep-logs: {e:#}");
                }
            }
            match ran {
                Ok(mut row) => {
                    row.round = round;
                    of_round.push((i, row));
                }
                Err(e) if procs::interrupted() => {
                    tracing::warn!("{label}: {e:#}");
                    rows.extend(sorted(of_round));
                    break 'rounds;
                }
                Err(e) => {
                    tracing::error!("{label} failed: {e:#}");
                    failed.push(label);
                }
            }
        }
        rows.extend(sorted(of_round));
    }
    // The rows measured before a Ctrl-C or SIGTERM are still reported.
    let interrupted = procs::interrupted().then(|| {
        format!(
            "interrupted after {} of {total} configs had run ({} measured, in the report)",
            rows.len() + failed.len(),
            rows.len()
        )
    });
    machine.load_end = machine::load1();
    report::add_ratios_by_round(&mut rows);
    let goals = report::goals_over_rounds(&rows);
    let table = report::table(&machine, &rows, &goals);
    if let Some(out) = &cli.out {
        std::fs::write(out, &table).with_context(|| format!("writing {}", out.display()))?;
    }
    if cli.json {
        let doc = serde_json::json!({ "machine": machine, "rows": rows, "goals": goals });
        println!(
            "{}",
            serde_json::to_string_pretty(&doc).context("encoding the report")?
        );
    } else {
        println!("{table}");
    }
    if let Some(why) = interrupted {
        bail!("{why}");
    }
    if !failed.is_empty() {
        bail!("{} config(s) failed: {}", failed.len(), failed.join("; "));
    }
    Ok(())
}

/// Copies config `idx`'s files (`cfgIDX.*`, `cfgIDX-*`) from the scratch directory to `dir`.
fn keep_files(tmp: &Path, idx: usize, dir: &Path) -> anyhow::Result<()> {
    let (dot, dash) = (format!("cfg{idx}."), format!("cfg{idx}-"));
    let entries = std::fs::read_dir(tmp).with_context(|| format!("reading {}", tmp.display()))?;
    for entry in entries {
        let entry = entry.with_context(|| format!("reading {}", tmp.display()))?;
        let name = entry.file_name();
        let Some(text) = name.to_str() else { continue };
        // The sockets of the uds rows are not files worth keeping.
        if !(text.starts_with(&dot) || text.starts_with(&dash)) || text.ends_with(".sock") {
            continue;
        }
        let to = dir.join(&name);
        std::fs::copy(entry.path(), &to)
            .with_context(|| format!("copying {} to {}", entry.path().display(), to.display()))?;
    }
    Ok(())
}

/// A round's rows in config order.
fn sorted(mut of_round: Vec<(usize, report::Row)>) -> impl Iterator<Item = report::Row> {
    of_round.sort_by_key(|(i, _)| *i);
    of_round.into_iter().map(|(_, row)| row)
}

fn scenario_for(env: &Env, idx: usize, cfg: &Config) -> anyhow::Result<PathBuf> {
    let name = format!("cfg{idx}");
    let text = match cfg.rate_hz {
        // The paper's experiment itself when it is the config asked for.
        None if cfg.n == 4 && cfg.steps == 6000 && !env.quick => scen::PAPER_ELLIPSE.to_owned(),
        None => scen::ring(cfg.n, 0.01, cfg.steps as f64 * 0.01),
        // The simulated period follows the tick rate, so simulated time keeps pace.
        Some(rate) => scen::ring(cfg.n, 1.0 / rate, cfg.steps as f64 / rate),
    };
    scen::write(&env.tmp, &name, &text)
}

fn child(bin: &Path) -> Command {
    let mut c = Command::new(bin);
    // Children log warnings only: their info lines are not what the bench measures.
    c.env("FORMATION_LOG", "warn")
        .env("IOX2_LOG_LEVEL", "Error");
    c
}

fn run_config(env: &Env, idx: usize, cfg: &Config) -> anyhow::Result<Row> {
    let prefix = format!("fbench{}_{idx}_", std::process::id());
    let stats = env.tmp.join(format!("cfg{idx}.json"));
    let log = |who: &str| env.tmp.join(format!("cfg{idx}-{who}.log"));
    let pin = |i: usize| env.pin.then_some(i % env.cpus);
    let expected = cfg.steps as f64 / cfg.rate_hz.unwrap_or(1000.0);
    let timeout = Duration::from_secs_f64(expected * 3.0 + 120.0);

    // Host B of a bridged config: its own prefix (not one that starts with host A's).
    let prefix_b = format!("fbenchb{}_{idx}_", std::process::id());
    let bridge_json = |host: &str| env.tmp.join(format!("cfg{idx}-bridge{host}.json"));
    // Each agent's or echo's loop window (formation::stats::LoopCpu); none when the row's
    // loop CPU cannot be summed (the bridges have no window; an older formation-agent).
    let mut peer_stats: Vec<PathBuf> = Vec::new();
    let mut windowed = true;

    let cpu0 = procs::children_cpu_us();
    let mut kids = Children::default();
    match cfg.transport {
        Transport::Fleet | Transport::FleetBridged => {
            let scenario = scenario_for(env, idx, cfg)?;
            let run = format!("bench{idx}");
            let bridged = cfg.transport == Transport::FleetBridged;
            let remote = |id: usize| bridged && bridged::REMOTE.contains(&id);
            if bridged {
                // The bridges first, so that the remote processes' stand-in ports exist
                // early (as launch.sh does). A listens, B connects.
                let ep = format!("tcp/127.0.0.1:{}", bridged::free_port()?);
                for (host, pfx, role) in [("A", &prefix, "--listen"), ("B", &prefix_b, "--connect")]
                {
                    let mut c = child(&env.bin_dir.join("formation-bridge"));
                    c.arg("--scenario")
                        .arg(&scenario)
                        .args(["--run", &run, "--prefix", pfx, role, &ep])
                        .arg("--stats-json")
                        .arg(bridge_json(host));
                    kids.spawn_service(
                        &format!("bridge {host}"),
                        c,
                        &log(&format!("bridge{host}")),
                    )?;
                }
            }
            let common = |c: &mut Command, prefix: &str| {
                c.arg("--scenario")
                    .arg(&scenario)
                    .args(["--run", &run, "--prefix", prefix]);
                if cfg.spin {
                    c.arg("--spin");
                }
                if let Some(p) = env.rt_priority {
                    c.args(["--rt-priority", &p.to_string()]);
                }
            };
            for i in 0..cfg.n {
                let mut c = child(&env.bin_dir.join("formation-agent"));
                common(&mut c, if remote(i + 1) { &prefix_b } else { &prefix });
                c.args(["--id", &(i + 1).to_string()]);
                if let Some(cpu) = pin(1 + i) {
                    c.args(["--pin-cpu", &cpu.to_string()]);
                }
                if let Some(us) = env.agent_yield_poll_us {
                    c.args(["--yield-poll-us", &us.to_string()]);
                }
                if env.agent_stats {
                    let json = env.tmp.join(format!("cfg{idx}-agent{i}.json"));
                    c.arg("--stats-json").arg(&json);
                    peer_stats.push(json);
                }
                kids.spawn(&format!("agent {}", i + 1), c, &log(&format!("agent{i}")))?;
            }
            windowed = env.agent_stats && !bridged;
            let mut c = child(&env.bin_dir.join("formation-plant"));
            common(&mut c, &prefix);
            c.arg("--stats-json").arg(&stats);
            c.args(["--connect-timeout", "120"]);
            match cfg.rate_hz {
                None => c.arg("--lockstep"),
                Some(r) => c.args(["--rate-hz", &r.to_string()]),
            };
            if let Some(cpu) = pin(0) {
                c.args(["--pin-cpu", &cpu.to_string()]);
            }
            if let Some(us) = env.plant_yield_poll_us {
                c.args(["--yield-poll-us", &us.to_string()]);
            }
            kids.spawn("plant", c, &log("plant"))?;
        }
        Transport::BareIox
        | Transport::IoxGate
        | Transport::IoxBoard
        | Transport::Futex
        | Transport::Uds => {
            let (driver, echo, addr) = match cfg.transport {
                Transport::BareIox | Transport::IoxGate | Transport::IoxBoard => {
                    ("iox-driver", "iox-echo", prefix.clone())
                }
                Transport::Futex => ("futex-driver", "futex-echo", prefix.clone()),
                _ => {
                    let sock = env.tmp.join(format!("cfg{idx}.sock"));
                    ("uds-driver", "uds-echo", sock.display().to_string())
                }
            };
            let gate_args = |c: &mut Command| {
                if matches!(cfg.transport, Transport::IoxGate | Transport::IoxBoard) {
                    c.arg("--gate");
                }
                if cfg.transport == Transport::IoxBoard {
                    c.args(["--board", &env.board_data.arg()]);
                    if env.board_poses_block {
                        c.arg("--poses-block");
                    }
                }
                if matches!(
                    cfg.transport,
                    Transport::IoxGate | Transport::IoxBoard | Transport::Futex
                ) {
                    c.args(["--gate-spin-us", &env.gate_spin_us.to_string()]);
                    c.args([
                        "--driver-yield-poll-us",
                        &env.gate_driver_yield_poll_us.to_string(),
                    ]);
                    c.args([
                        "--echo-yield-poll-us",
                        &env.gate_echo_yield_poll_us.to_string(),
                    ]);
                }
            };
            let mut c = child(&env.self_exe);
            c.args(["role", driver, "--n", &cfg.n.to_string()])
                .args(["--steps", &cfg.steps.to_string(), "--prefix", &addr])
                .arg("--stats-json")
                .arg(&stats);
            if let Some(r) = cfg.rate_hz {
                c.args(["--rate-hz", &r.to_string()]);
            }
            if cfg.spin {
                c.arg("--spin");
            }
            gate_args(&mut c);
            if let Some(cpu) = pin(0) {
                c.args(["--pin-cpu", &cpu.to_string()]);
            }
            // The driver first: the socket loop's echoes connect to its listening socket.
            kids.spawn("driver", c, &log("driver"))?;
            for i in 0..cfg.n {
                let mut c = child(&env.self_exe);
                c.args([
                    "role",
                    echo,
                    "--n",
                    &cfg.n.to_string(),
                    "--id",
                    &i.to_string(),
                ])
                .args([
                    "--total-steps",
                    &cfg.steps.to_string(),
                    "--prefix",
                    &addr,
                ]);
                if cfg.spin {
                    c.arg("--spin");
                }
                gate_args(&mut c);
                if let Some(cpu) = pin(1 + i) {
                    c.args(["--pin-cpu", &cpu.to_string()]);
                }
                let json = env.tmp.join(format!("cfg{idx}-echo{i}.json"));
                c.arg("--stats-json").arg(&json);
                peer_stats.push(json);
                kids.spawn(&format!("echo {i}"), c, &log(&format!("echo{i}")))?;
            }
        }
        Transport::InProcess => {
            let scenario = scenario_for(env, idx, cfg)?;
            let mut c = child(&env.self_exe);
            c.args(["role", "in-process", "--scenario"])
                .arg(&scenario)
                .arg("--stats-json")
                .arg(&stats);
            kids.spawn("in-process", c, &log("inproc"))?;
        }
    }
    let waited = kids.wait_all(timeout);
    // The bridges (if any) outlive the fleet; SIGTERM makes them write their stats. They are
    // reaped before the CPU time is read, so it includes theirs.
    let stopped = kids.stop_services(Duration::from_secs(15));
    drop(kids);
    let cpu = procs::children_cpu_us() - cpu0;
    let iox = matches!(
        cfg.transport,
        Transport::Fleet
            | Transport::FleetBridged
            | Transport::BareIox
            | Transport::IoxGate
            | Transport::IoxBoard
    );
    let hops = iox || cfg.transport == Transport::Futex;
    if iox && (waited.is_err() || stopped.is_err()) {
        procs::reclaim_dead_nodes(&prefix);
        if cfg.transport == Transport::FleetBridged {
            procs::reclaim_dead_nodes(&prefix_b);
        }
    }
    procs::remove_iceoryx2_leftovers(&prefix);
    procs::remove_iceoryx2_leftovers(&prefix_b);
    waited?;
    stopped?;
    let text =
        std::fs::read_to_string(&stats).with_context(|| format!("reading {}", stats.display()))?;
    let s: LoopStats =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", stats.display()))?;
    let (windows, loop_cpu) = if windowed {
        let peers = procs::peer_stats(&peer_stats)?;
        if matches!(cfg.transport, Transport::Fleet) {
            if let Some(line) = procs::agents_wake_summary(&peers) {
                tracing::info!("  {line}");
            }
        }
        let windows: Vec<LoopCpu> = peers.into_iter().map(|p| p.window).collect();
        let loop_cpu = procs::loop_cpu_us(s.loop_cpu_us, &windows);
        (windows, loop_cpu)
    } else {
        (Vec::new(), None)
    };
    let mut row = Row::new(cfg.transport.name(), cfg.spin, &s, (cpu, loop_cpu), hops);
    (row.allocs_per_step_plant, row.allocs_per_step_agent) =
        procs::allocations_per_step(s.loop_allocations, s.steps, &windows);
    // The split of the loop CPU: none where the sum has none (no window of the plant's).
    if loop_cpu.is_some() {
        (
            row.loop_cpu_us_per_step_plant,
            row.loop_cpu_us_per_step_agent,
        ) = procs::loop_cpu_per_step(s.loop_cpu_us, s.steps, &windows);
    }
    if cfg.transport == Transport::FleetBridged {
        let b = bridged::stats(&bridge_json("A"), &bridge_json("B"))?;
        tracing::info!(
            "  bridge hop p50/p99: poses {:.1}/{:.1} µs ({} imported on B), commands {:.1}/{:.1} µs \
             ({} imported on A)",
            b.poses.hop_us.p50,
            b.poses.hop_us.p99,
            b.poses.imported,
            b.commands.hop_us.p50,
            b.commands.hop_us.p99,
            b.commands.imported
        );
        row.bridge = Some(b);
    }
    tracing::info!(
        "  p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs, {} misses, {:.0} steps/s, CPU µs/step: \
         {:.1} run, {} loop",
        row.latency_us.p50,
        row.latency_us.p99,
        row.latency_us.max,
        row.misses,
        row.steps_per_s,
        row.run_cpu_us_per_step,
        row.loop_cpu_us_per_step
            .map_or_else(|| "-".to_owned(), |v| format!("{v:.1}"))
    );
    Ok(row)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(args: &[&str]) -> Vec<String> {
        let cli = Cli::parse_from(std::iter::once("formation-bench").chain(args.iter().copied()));
        configs(&cli).iter().map(Config::label).collect()
    }

    #[test]
    fn bridged_rows_follow_their_local_twins() {
        let all = labels(&["--quick"]);
        for (local, bridged) in [
            (
                "fleet lockstep block n=4",
                "fleet lockstep bridged block n=4",
            ),
            (
                "fleet realtime 100 Hz block n=4",
                "fleet realtime bridged 100 Hz block n=4",
            ),
            (
                "fleet realtime 1000 Hz block n=4",
                "fleet realtime bridged 1000 Hz block n=4",
            ),
        ] {
            let i = all.iter().position(|l| l == local).expect(local);
            assert_eq!(all.get(i + 1).map(String::as_str), Some(bridged), "{all:?}");
        }
        assert_eq!(all.iter().filter(|l| l.contains("bridged")).count(), 3);
        let none = labels(&["--quick", "--no-bridged"]);
        assert!(none.iter().all(|l| !l.contains("bridged")), "{none:?}");
        assert_eq!(none.len() + 3, all.len());
    }

    #[test]
    fn bridged_selects_pairs_either_half_matching_only() {
        let pair = |mode: &str| {
            vec![
                format!("fleet {mode} block n=4"),
                format!("fleet {} block n=4", mode.replacen(' ', " bridged ", 1)),
            ]
        };
        let args = ["--ns", "4", "--only", "fleet lockstep", "--bridged"];
        assert_eq!(
            labels(&args),
            vec![
                "fleet lockstep block n=4",
                "fleet lockstep bridged block n=4"
            ]
        );
        let args = ["--ns", "4", "--rates", "100", "--only", "fleet realtime"];
        assert_eq!(
            labels(&[&args[..], &["--bridged"]].concat()),
            pair("realtime 100 Hz")
        );
        let args = [
            "--ns",
            "1,4",
            "--only",
            "realtime bridged 1000",
            "--bridged",
        ];
        assert_eq!(labels(&args), pair("realtime 1000 Hz"));
        assert_eq!(labels(&["--ns", "4", "--bridged"]).len(), 6);
        assert!(labels(&["--ns", "1,16", "--bridged"]).is_empty());
        // Without --bridged, --only is a plain substring filter.
        assert_eq!(
            labels(&["--ns", "4", "--only", "bridged"]),
            vec![
                "fleet lockstep bridged block n=4",
                "fleet realtime bridged 100 Hz block n=4",
                "fleet realtime bridged 1000 Hz block n=4"
            ]
        );
    }
}
