//! Rows, ratios, goals and the table.

use std::fmt::Write as _;

use formation::stats::{LoopStats, Percentiles};
use serde::Serialize;

use crate::bridged::BridgeStats;
use crate::machine::Machine;

/// One measured config.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Which round of `--rounds` measured it, from 1.
    pub round: usize,
    /// "fleet", "fleet-bridged", "bare-iox2", "iox2-gate", "iox2-board", "futex-limit", "uds"
    /// or "in-process".
    pub transport: String,
    /// "lockstep" or "realtime".
    pub mode: String,
    /// "block" (sleep until notified) or "spin" (busy-poll).
    pub wait: String,
    /// Robots (echoes).
    pub n: usize,
    /// Wall-clock rate in real time.
    pub rate_hz: Option<f64>,
    /// Timed steps.
    pub steps: u64,
    /// Loop latency, µs.
    pub latency_us: Percentiles,
    /// Deadline misses summed over robots (real time only; 0 in lockstep).
    pub misses: u64,
    /// CPU time of all processes of the config (user + system) over their whole lives (start
    /// and exit included: getrusage(RUSAGE_CHILDREN) once they are reaped) per step, µs.
    pub run_cpu_us_per_step: f64,
    /// CPU time of all processes of the config over their loop windows (each process's
    /// CLOCK_PROCESS_CPUTIME_ID from its first step to its last, summed) per step, µs; None
    /// where a process has no window (the bridges of fleet-bridged rows, an older agent).
    pub loop_cpu_us_per_step: Option<f64>,
    /// The plant's (driver's) part of [`Self::loop_cpu_us_per_step`]: its loop window's CPU
    /// per step, µs.
    pub loop_cpu_us_per_step_plant: Option<f64>,
    /// An agent's (echo's) loop CPU per step of its own window, µs, the mean over them.
    pub loop_cpu_us_per_step_agent: Option<f64>,
    /// Heap allocations of the plant (driver) per step in its loop window; None where its
    /// binary does not count them.
    pub allocs_per_step_plant: Option<f64>,
    /// Heap allocations per step of an agent (echo) in its loop window, the mean over them;
    /// None where one is not counted (an older agent) or there is none (in-process).
    pub allocs_per_step_agent: Option<f64>,
    /// Steps per second of wall time.
    pub steps_per_s: f64,
    /// Wake-ups of the plant's (driver's) command wait per step.
    pub plant_wakeups_per_step: f64,
    /// Hops (fleet, fleet-bridged and bare iceoryx2): poses published → agent awake, compute,
    /// return; µs.
    pub hops_us: Option<[Percentiles; 3]>,
    /// This row's p50 ÷ the bare iceoryx2 p50 of the same n, mode, rate and wait.
    pub vs_bare: Option<f64>,
    /// This row's p50 ÷ the futex-limit p50 of the same n, mode and rate (blocking rows).
    pub vs_limit: Option<f64>,
    /// This row's loop CPU µs/step ÷ the futex-limit row's (blocking rows): the goal's ratio.
    pub loop_cpu_vs_limit: Option<f64>,
    /// This row's run CPU µs/step ÷ the futex-limit row's (blocking rows).
    pub run_cpu_vs_limit: Option<f64>,
    /// The socket loop's p50 of the same n, mode and rate ÷ this row's p50 (fleet rows).
    pub socket_over_fleet: Option<f64>,
    /// This row's p50 ÷ the all-local fleet p50 of the same n, mode, rate and wait
    /// (fleet-bridged rows).
    pub vs_local: Option<f64>,
    /// What the two bridges measured (fleet-bridged rows).
    pub bridge: Option<BridgeStats>,
}

impl Row {
    /// A row from a driver's or the plant's statistics and the config's CPU µs (whole run,
    /// loop windows).
    pub fn new(
        transport: &str,
        spin: bool,
        s: &LoopStats,
        (run_cpu_us, loop_cpu_us): (f64, Option<f64>),
        hops: bool,
    ) -> Self {
        let steps = s.steps.max(1);
        Self {
            round: 1,
            transport: transport.into(),
            mode: s.mode.clone(),
            wait: if spin { "spin" } else { "block" }.into(),
            n: s.n,
            rate_hz: s.rate_hz.map(f64::round),
            steps: s.steps,
            latency_us: s.loop_latency_us,
            misses: s.misses.iter().sum(),
            run_cpu_us_per_step: run_cpu_us / steps as f64,
            loop_cpu_us_per_step: loop_cpu_us.map(|us| us / steps as f64),
            loop_cpu_us_per_step_plant: None,
            loop_cpu_us_per_step_agent: None,
            allocs_per_step_plant: None,
            allocs_per_step_agent: None,
            steps_per_s: s.steps_per_s,
            plant_wakeups_per_step: s.plant_wakeups as f64 / steps as f64,
            hops_us: hops.then_some([s.hop_wake_us, s.hop_compute_us, s.hop_return_us]),
            vs_bare: None,
            vs_limit: None,
            loop_cpu_vs_limit: None,
            run_cpu_vs_limit: None,
            socket_over_fleet: None,
            vs_local: None,
            bridge: None,
        }
    }

    fn same_loop(&self, o: &Row) -> bool {
        self.n == o.n && self.mode == o.mode && self.rate_hz == o.rate_hz
    }
}

/// Fills in the ratios.
pub fn add_ratios(rows: &mut [Row]) {
    let snapshot = rows.to_vec();
    for r in rows.iter_mut() {
        let limit = snapshot
            .iter()
            .find(|l| l.transport == "futex-limit" && l.same_loop(r) && l.wait == "block");
        if let Some(l) = limit.filter(|_| r.wait == "block" && r.transport != "in-process") {
            r.vs_limit = Some(r.latency_us.p50 / l.latency_us.p50);
            r.run_cpu_vs_limit = Some(r.run_cpu_us_per_step / l.run_cpu_us_per_step);
            r.loop_cpu_vs_limit = r
                .loop_cpu_us_per_step
                .zip(l.loop_cpu_us_per_step)
                .map(|(a, b)| a / b);
        }
        if [
            "fleet",
            "fleet-bridged",
            "bare-iox2",
            "iox2-gate",
            "iox2-board",
        ]
        .contains(&r.transport.as_str())
        {
            r.vs_bare = snapshot
                .iter()
                .find(|b| b.transport == "bare-iox2" && b.same_loop(r) && b.wait == r.wait)
                .map(|b| r.latency_us.p50 / b.latency_us.p50);
        }
        if r.transport == "fleet" && r.wait == "block" {
            r.socket_over_fleet = snapshot
                .iter()
                .find(|u| u.transport == "uds" && u.same_loop(r))
                .map(|u| u.latency_us.p50 / r.latency_us.p50);
        }
        if r.transport == "fleet-bridged" {
            r.vs_local = local_twin(&snapshot, r).map(|l| r.latency_us.p50 / l.latency_us.p50);
        }
    }
}

/// Fills in the ratios of each round against the rows of the same round: `rows` in round
/// order, as `formation-bench --rounds` collects them.
pub fn add_ratios_by_round(rows: &mut [Row]) {
    rows.chunk_by_mut(|a, b| a.round == b.round)
        .for_each(add_ratios);
}

/// The all-local fleet row a fleet-bridged row compares with.
fn local_twin<'a>(rows: &'a [Row], bridged: &Row) -> Option<&'a Row> {
    rows.iter().find(|l| {
        l.transport == "fleet"
            && l.round == bridged.round
            && l.same_loop(bridged)
            && l.wait == bridged.wait
    })
}

/// One goal of the issue, judged from the rows.
#[derive(Clone, Debug, Serialize)]
pub struct Goal {
    /// The goal.
    pub goal: String,
    /// Met, missed, or not measured in this run.
    pub verdict: String,
    /// The figures it was judged on.
    pub measured: String,
    /// The ratio judged, for the goals that compare one (the median over the rounds of
    /// `--rounds`); None for the others.
    pub value: Option<f64>,
    /// How `value` is judged.
    #[serde(skip)]
    bound: Option<Bound>,
}

/// The threshold of a ratio goal.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Bound {
    AtMost(f64),
    Above(f64),
}

impl Bound {
    fn holds(self, v: f64) -> bool {
        match self {
            Bound::AtMost(b) => v <= b,
            Bound::Above(b) => v > b,
        }
    }
}

impl Goal {
    /// A goal judged by `verdict` alone (not a single ratio).
    fn plain(goal: impl Into<String>, verdict: String, measured: String) -> Self {
        Self {
            goal: goal.into(),
            verdict,
            measured,
            value: None,
            bound: None,
        }
    }

    /// A goal on ratio `value` against `bound`.
    fn ratio(goal: impl Into<String>, value: f64, bound: Bound, measured: String) -> Self {
        Self {
            goal: goal.into(),
            verdict: verdict(bound.holds(value)),
            measured,
            value: Some(value),
            bound: Some(bound),
        }
    }
}

fn find<'a>(rows: &'a [Row], t: &str, mode: &str, n: usize, rate: Option<f64>) -> Option<&'a Row> {
    rows.iter().find(|r| {
        r.transport == t && r.mode == mode && r.n == n && r.rate_hz == rate && r.wait == "block"
    })
}

fn verdict(ok: bool) -> String {
    if ok { "met" } else { "MISSED" }.into()
}

/// The goals.
pub fn goals(rows: &[Row]) -> Vec<Goal> {
    let mut g = Vec::new();
    let none = |goal: &str| Goal::plain(goal, "not measured".into(), "-".into());
    let goal = "n = 4 at 1 kHz: 0 misses in 60 s, p99 < 250 µs";
    g.push(match find(rows, "fleet", "realtime", 4, Some(1000.0)) {
        Some(r) => Goal::plain(
            goal,
            verdict(r.misses == 0 && r.latency_us.p99 < 250.0 && r.steps >= 60_000),
            format!(
                "{} misses in {} steps ({:.0} s), p99 {:.1} µs",
                r.misses,
                r.steps,
                r.steps as f64 / 1000.0,
                r.latency_us.p99
            ),
        ),
        None => none(goal),
    });
    let goal = "n = 64 at 100 Hz: 0 misses in 60 s";
    g.push(match find(rows, "fleet", "realtime", 64, Some(100.0)) {
        Some(r) => Goal::plain(
            goal,
            verdict(r.misses == 0 && r.steps >= 6_000),
            format!(
                "{} misses in {} steps, p99 {:.1} µs",
                r.misses, r.steps, r.latency_us.p99
            ),
        ),
        None => none(goal),
    });
    for r in rows
        .iter()
        .filter(|r| r.transport == "fleet" && r.mode == "lockstep" && r.wait == "block")
    {
        if let Some(v) = r.vs_bare {
            g.push(Goal::ratio(
                format!(
                    "n = {}: fleet p50 ≤ 1.5 × bare iceoryx2 p50 (lockstep)",
                    r.n
                ),
                v,
                Bound::AtMost(1.5),
                format!("{v:.2}×"),
            ));
        }
        if let Some(v) = r.socket_over_fleet {
            g.push(Goal::ratio(
                format!(
                    "n = {}: fleet faster than the socket loop (lockstep p50)",
                    r.n
                ),
                v,
                Bound::Above(1.0),
                format!("socket/fleet {v:.2}×"),
            ));
        }
    }
    // Issue 11, part 2: the fleet against the futex limit and the socket loop.
    for r in rows
        .iter()
        .filter(|r| r.transport == "fleet" && r.mode == "lockstep" && r.wait == "block")
    {
        let bound = if r.n <= 4 { 1.15 } else { 1.3 };
        if let Some(v) = r.vs_limit.filter(|_| r.n >= 4) {
            g.push(Goal::ratio(
                format!(
                    "n = {}: fleet p50 ≤ {bound} × futex-limit p50 (lockstep)",
                    r.n
                ),
                v,
                Bound::AtMost(bound),
                format!("{v:.2}×"),
            ));
        }
        if let Some(l) = find(rows, "futex-limit", &r.mode, r.n, r.rate_hz) {
            g.push(cpu_goal(r, l));
        }
        if let Some(v) = r.socket_over_fleet.filter(|_| r.n == 64) {
            g.push(Goal::ratio(
                "n = 64: fleet p50 ≤ 0.7 × socket-loop p50 (lockstep)",
                1.0 / v,
                Bound::AtMost(0.7),
                format!("{:.2}×", 1.0 / v),
            ));
        }
    }
    for n in [4, 64] {
        if let Some(r) = find(rows, "fleet", "lockstep", n, None) {
            g.push(Goal::plain(
                format!("lockstep steps/s, n = {n}"),
                "reported".into(),
                format!("{:.0} steps/s", r.steps_per_s),
            ));
        }
    }
    g
}

/// The goals over the rounds of `formation-bench --rounds`: for one round, [`goals`]. Over
/// several, each ratio goal is judged on the median of its rounds' ratios, and any other goal
/// is missed if it was missed in any round (one table on a shared VM is not a verdict:
/// docs/benchmarks.md, "How much the n = 64 ratios move").
pub fn goals_over_rounds(rows: &[Row]) -> Vec<Goal> {
    let mut rounds: Vec<usize> = rows.iter().map(|r| r.round).collect();
    rounds.dedup();
    if rounds.len() <= 1 {
        return goals(rows);
    }
    let per_round: Vec<Vec<Goal>> = rounds
        .iter()
        .map(|&k| {
            let of_round: Vec<Row> = rows.iter().filter(|r| r.round == k).cloned().collect();
            goals(&of_round)
        })
        .collect();
    let mut names: Vec<&str> = Vec::new();
    for g in per_round.iter().flatten() {
        if !names.contains(&g.goal.as_str()) {
            names.push(&g.goal);
        }
    }
    names
        .iter()
        .map(|&name| {
            let seen: Vec<(usize, &Goal)> = rounds
                .iter()
                .zip(&per_round)
                .filter_map(|(&k, gs)| gs.iter().find(|g| g.goal == name).map(|g| (k, g)))
                .collect();
            combine(name, &seen)
        })
        .collect()
}

/// One goal over the rounds that judged it (`(round, goal)`).
fn combine(name: &str, seen: &[(usize, &Goal)]) -> Goal {
    let ratios: Vec<f64> = seen.iter().filter_map(|(_, g)| g.value).collect();
    if let Some(bound) = seen.iter().find_map(|(_, g)| g.bound) {
        if !ratios.is_empty() {
            let m = median(&ratios);
            let met = ratios.iter().filter(|&&v| bound.holds(v)).count();
            let list: Vec<String> = ratios.iter().map(|v| format!("{v:.2}")).collect();
            return Goal::ratio(
                name,
                m,
                bound,
                format!(
                    "median {m:.2}× of {} rounds ({}; met in {met})",
                    ratios.len(),
                    list.join(" / ")
                ),
            );
        }
    }
    let any = |v: &str| seen.iter().any(|(_, g)| g.verdict == v);
    let verdict = if any("MISSED") {
        "MISSED"
    } else if any("met") {
        "met"
    } else if any("reported") {
        "reported"
    } else {
        "not measured"
    };
    if verdict == "not measured" {
        return Goal::plain(name, verdict.into(), "-".into());
    }
    let measured: Vec<String> = seen
        .iter()
        .map(|(k, g)| format!("round {k}: {}", g.measured))
        .collect();
    Goal::plain(name, verdict.into(), measured.join(" | "))
}

/// The median of `v` (not empty): the mean of the middle two for an even count.
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let mid = s.len() / 2;
    if s.len().is_multiple_of(2) {
        (s[mid - 1] + s[mid]) / 2.0
    } else {
        s[mid]
    }
}

/// The CPU goal of fleet row `r` against its futex-limit row `l`: judged on the loop
/// windows, which leave out start and exit; not measured without them.
fn cpu_goal(r: &Row, l: &Row) -> Goal {
    let goal = format!(
        "n = {}: fleet loop CPU/step ≤ 1.3 × futex-limit (lockstep)",
        r.n
    );
    let run = format!(
        "whole run {:.1} against {:.1} µs/step, {}×",
        r.run_cpu_us_per_step,
        l.run_cpu_us_per_step,
        opt(r.run_cpu_vs_limit, 2)
    );
    match r.loop_cpu_vs_limit {
        Some(v) => Goal::ratio(
            goal,
            v,
            Bound::AtMost(1.3),
            format!(
                "{v:.2}× (loop {} against {} µs/step; {run})",
                opt(r.loop_cpu_us_per_step, 1),
                opt(l.loop_cpu_us_per_step, 1),
            ),
        ),
        None => Goal::plain(
            goal,
            "not measured".into(),
            format!("no loop CPU for the fleet or the limit row; {run}"),
        ),
    }
}

/// A section of `title` with one line per row that has either figure of `pick` (the plant's
/// or driver's, an agent's or echo's), each `width` wide with `decimals`.
fn plant_and_agent(
    s: &mut String,
    rows: &[Row],
    title: &str,
    pick: impl Fn(&Row) -> (Option<f64>, Option<f64>),
    (width, decimals): (usize, usize),
) {
    let shown: Vec<&Row> = rows
        .iter()
        .filter(|r| pick(r).0.is_some() || pick(r).1.is_some())
        .collect();
    if !shown.is_empty() {
        let _ = writeln!(s, "\n{title}");
    }
    for r in shown {
        let (plant, agent) = pick(r);
        let _ = writeln!(
            s,
            "  {} {:<8} {:<5} n={:<2} rate={:<5}  plant {:>width$}   agent {:>width$}",
            who(rows, r),
            r.mode,
            r.wait,
            r.n,
            opt(r.rate_hz, 0),
            opt(plant, decimals),
            opt(agent, decimals),
        );
    }
}

/// A row's transport in a line of its own, with its round when `rows` has several, padded to
/// one width.
fn who(rows: &[Row], r: &Row) -> String {
    if rows.iter().any(|r| r.round > 1) {
        format!("{:<17}", format!("r{} {}", r.round, r.transport))
    } else {
        format!("{:<13}", r.transport)
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.prec$}"))
}

/// The table of `rows`, one line each.
fn rows_table(s: &mut String, rows: &[&Row]) {
    let _ = writeln!(
        s,
        "| transport     | mode     | wait  |  n | rate Hz | steps  |     p50 |     p90 |     p99 |   p99.9 |     max | misses | run CPU µs/step | loop CPU µs/step | steps/s | wakes/step | ÷bare | ÷limit | loop CPU÷limit | socket/fleet |"
    );
    let _ = writeln!(
        s,
        "|---------------|----------|-------|---:|--------:|-------:|--------:|--------:|--------:|--------:|--------:|-------:|----------------:|-----------------:|--------:|-----------:|------:|-------:|---------------:|-------------:|"
    );
    for r in rows {
        let p = &r.latency_us;
        let _ = writeln!(
            s,
            "| {:<13} | {:<8} | {:<5} | {:>2} | {:>7} | {:>6} | {:>7.1} | {:>7.1} | {:>7.1} | {:>7.1} | {:>7.1} | {:>6} | {:>15.1} | {:>16} | {:>7.0} | {:>10.2} | {:>5} | {:>6} | {:>14} | {:>12} |",
            r.transport,
            r.mode,
            r.wait,
            r.n,
            opt(r.rate_hz, 0),
            r.steps,
            p.p50,
            p.p90,
            p.p99,
            p.p999,
            p.max,
            r.misses,
            r.run_cpu_us_per_step,
            opt(r.loop_cpu_us_per_step, 1),
            r.steps_per_s,
            r.plant_wakeups_per_step,
            opt(r.vs_bare, 2),
            opt(r.vs_limit, 2),
            opt(r.loop_cpu_vs_limit, 2),
            opt(r.socket_over_fleet, 2),
        );
    }
}

/// The human-readable report.
pub fn table(machine: &Machine, rows: &[Row], goals: &[Goal]) -> String {
    let mut s = machine.header();
    s.push_str("\nlatencies in µs: poses of step k published → all n commands of step k held\n");
    s.push_str(
        "CPU µs/step summed over the config's processes: run = their whole lives (start and exit \
         included), loop = each one's first step to its last\n\n",
    );
    let rounds = rows.iter().map(|r| r.round).max().unwrap_or(1);
    if rounds > 1 {
        for k in 1..=rounds {
            let _ = writeln!(
                s,
                "round {k} of {rounds}, its configs run {}:",
                if k % 2 == 1 {
                    "in order"
                } else {
                    "in reverse order"
                }
            );
            let of_round: Vec<&Row> = rows.iter().filter(|r| r.round == k).collect();
            rows_table(&mut s, &of_round);
            s.push('\n');
        }
    } else {
        rows_table(&mut s, &rows.iter().collect::<Vec<_>>());
    }
    s.push_str("\nhops (p50 / p99 µs): wake = poses published → agent awake; compute = awake → command published; return = published → taken by the plant\n");
    for r in rows.iter().filter(|r| r.hops_us.is_some()) {
        if let Some([w, c, ret]) = &r.hops_us {
            let _ = writeln!(
                s,
                "  {} {:<8} {:<5} n={:<2} rate={:<5}  wake {:>7.1} / {:>7.1}   compute {:>7.1} / {:>7.1}   return {:>7.1} / {:>7.1}",
                who(rows, r),
                r.mode,
                r.wait,
                r.n,
                opt(r.rate_hz, 0),
                w.p50,
                w.p99,
                c.p50,
                c.p99,
                ret.p50,
                ret.p99
            );
        }
    }
    plant_and_agent(
        &mut s,
        rows,
        "loop CPU µs per step, split: the plant or driver, and an agent or echo (the mean over \
         them, each over its own window)",
        |r| (r.loop_cpu_us_per_step_plant, r.loop_cpu_us_per_step_agent),
        (8, 1),
    );
    plant_and_agent(
        &mut s,
        rows,
        "heap allocations per step in the loop windows (all threads of each process): the \
         plant or driver, and an agent or echo (the mean over them)",
        |r| (r.allocs_per_step_plant, r.allocs_per_step_agent),
        (6, 2),
    );
    let bridged: Vec<&Row> = rows.iter().filter(|r| r.bridge.is_some()).collect();
    if let Some(b) = bridged.first().and_then(|r| r.bridge.as_ref()) {
        let _ = writeln!(
            s,
            "\nbridged (fleet-bridged rows): agents {:?} of {} on a second iceoryx2 prefix (\"host B\") behind a second\n\
             formation-bridge, joined to the plant's (\"host A\") over {}; one machine, so both \"hosts\"\n\
             share its CPUs and clock; run CPU µs/step includes both bridges, which have no loop window (loop CPU: -).\n\
             loop p50 / p99 µs against the all-local fleet row (×p50 / ×p99); bridge hop p50 / p99 µs = published by the\n\
             origin process → published by the importing bridge (poses: B's import, commands: A's import)",
            b.remote_agents,
            bridged.first().map_or(0, |r| r.n),
            b.link
        );
    }
    for r in bridged {
        let Some(b) = &r.bridge else { continue };
        let local = local_twin(rows, r);
        let p = &r.latency_us;
        let _ = writeln!(
            s,
            "  {:<8} {:<5} n={:<2} rate={:<5}  loop {:>7.1} / {:>7.1} vs local {} / {} (×{} / ×{})   \
             hop: poses {:>7.1} / {:>7.1} ({} imported), commands {:>7.1} / {:>7.1} ({} imported){}",
            r.mode,
            r.wait,
            r.n,
            opt(r.rate_hz, 0),
            p.p50,
            p.p99,
            opt(local.map(|l| l.latency_us.p50), 1),
            opt(local.map(|l| l.latency_us.p99), 1),
            opt(r.vs_local, 2),
            opt(local.map(|l| p.p99 / l.latency_us.p99), 2),
            b.poses.hop_us.p50,
            b.poses.hop_us.p99,
            b.poses.imported,
            b.commands.hop_us.p50,
            b.commands.hop_us.p99,
            b.commands.imported,
            if b.poses.lost + b.commands.lost + b.poses.untimed + b.commands.untimed > 0 {
                format!(
                    "; lost {} poses, {} commands; untimed {} / {}",
                    b.poses.lost, b.commands.lost, b.poses.untimed, b.commands.untimed
                )
            } else {
                String::new()
            }
        );
    }
    s.push_str("\ngoals:\n");
    for g in goals {
        let _ = writeln!(s, "  [{}] {} — {}", g.verdict, g.goal, g.measured);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(transport: &str, p50: f64, run_cpu: f64, loop_cpu: Option<f64>) -> Row {
        let s = LoopStats {
            n: 4,
            steps: 100,
            mode: "lockstep".into(),
            loop_latency_us: Percentiles {
                p50,
                ..Percentiles::default()
            },
            ..LoopStats::default()
        };
        Row::new(transport, false, &s, (run_cpu, loop_cpu), false)
    }

    #[test]
    fn cpu_ratio_and_goal_are_on_the_loop_windows() {
        let mut rows = vec![
            row("fleet", 20.0, 90_000.0, Some(24_000.0)),
            row("futex-limit", 10.0, 30_000.0, Some(20_000.0)),
        ];
        add_ratios(&mut rows);
        let cpu_goal_of = |rows: &[Row]| {
            goals(rows)
                .into_iter()
                .find(|g| g.goal.contains("loop CPU/step"))
                .expect("CPU goal")
        };
        let f = &rows[0];
        assert_eq!(f.run_cpu_us_per_step, 900.0);
        assert_eq!(f.loop_cpu_us_per_step, Some(240.0));
        assert_eq!(f.run_cpu_vs_limit, Some(3.0));
        assert_eq!(f.loop_cpu_vs_limit, Some(1.2));
        let cpu = cpu_goal_of(&rows);
        assert_eq!(cpu.verdict, "met", "{cpu:?}");
        assert!(cpu.measured.contains("240.0 against 200.0"), "{cpu:?}");
        assert!(cpu.measured.contains("3.00×"), "{cpu:?}");
        let t = table(&Machine::probe(), &rows, &goals(&rows));
        assert!(
            t.contains("loop CPU µs/step") && t.contains("run CPU µs/step"),
            "{t}"
        );

        // A row without a loop window (an older agent) is not judged on its whole run.
        rows[0] = row("fleet", 20.0, 90_000.0, None);
        add_ratios(&mut rows);
        assert_eq!(rows[0].loop_cpu_vs_limit, None);
        let cpu = cpu_goal_of(&rows);
        assert_eq!(cpu.verdict, "not measured", "{cpu:?}");
    }

    #[test]
    fn allocations_are_printed_only_where_counted() {
        let win = |steps, allocs| formation::stats::LoopCpu {
            id: 1,
            steps,
            loop_cpu_us: 1.0,
            loop_allocations: allocs,
        };
        let peers = [win(100, Some(100)), win(50, Some(100))];
        assert_eq!(
            crate::procs::allocations_per_step(Some(200), 100, &peers),
            (Some(2.0), Some(1.5))
        );
        // One agent that does not count leaves the agents' mean unknown, not smaller.
        let some_uncounted = [win(100, Some(100)), win(100, None)];
        assert_eq!(
            crate::procs::allocations_per_step(None, 100, &some_uncounted),
            (None, None)
        );
        assert_eq!(
            crate::procs::allocations_per_step(Some(5), 0, &[]),
            (Some(5.0), None)
        );
        let mut rows = vec![
            row("fleet", 20.0, 900.0, Some(240.0)),
            row("uds", 30.0, 1.0, None),
        ];
        (rows[0].allocs_per_step_plant, rows[0].allocs_per_step_agent) = (Some(2.0), Some(1.0));
        let t = table(&Machine::probe(), &rows, &[]);
        assert!(t.contains("plant   2.00   agent   1.00"), "{t}");
        assert!(
            !t.contains("split"),
            "no split where none was measured: {t}"
        );
        assert_eq!(t.matches("plant   ").count(), 1, "{t}");
    }

    #[test]
    fn loop_cpu_splits_into_plant_and_agent_means() {
        let win = |steps, cpu| formation::stats::LoopCpu {
            id: 1,
            steps,
            loop_cpu_us: cpu,
            loop_allocations: None,
        };
        let peers = [win(100, 300.0), win(50, 250.0)];
        assert_eq!(
            crate::procs::loop_cpu_per_step(Some(1000.0), 100, &peers),
            (Some(10.0), Some(4.0))
        );
        assert_eq!(
            crate::procs::loop_cpu_per_step(None, 100, &peers),
            (None, Some(4.0))
        );
        let mut rows = vec![row("fleet", 20.0, 900.0, Some(240.0))];
        (
            rows[0].loop_cpu_us_per_step_plant,
            rows[0].loop_cpu_us_per_step_agent,
        ) = (Some(12.5), Some(3.5));
        let t = table(&Machine::probe(), &rows, &[]);
        assert!(t.contains("plant     12.5   agent      3.5"), "{t}");
    }

    #[test]
    fn rounds_compare_within_a_round_and_judge_on_the_median() {
        // Three rounds, fleet ÷ limit p50 = 1.0, 2.0, 1.2 and loop CPU 1.1, 1.4, 1.2.
        let mut rows = Vec::new();
        for (k, (p50, cpu)) in [(10.0, 110.0), (20.0, 140.0), (12.0, 120.0)]
            .into_iter()
            .enumerate()
        {
            for mut r in [
                row("fleet", p50, 0.0, Some(cpu * 100.0)),
                row("futex-limit", 10.0, 0.0, Some(10_000.0)),
            ] {
                r.round = k + 1;
                rows.push(r);
            }
        }
        add_ratios_by_round(&mut rows);
        let ratios: Vec<Option<f64>> = rows
            .iter()
            .filter(|r| r.transport == "fleet")
            .map(|r| r.vs_limit)
            .collect();
        assert_eq!(ratios, [Some(1.0), Some(2.0), Some(1.2)]);
        let goals = goals_over_rounds(&rows);
        let p50 = goals
            .iter()
            .find(|g| g.goal.contains("futex-limit p50"))
            .expect("p50 goal");
        // The bound at n = 4 is 1.15: met in round 1 only, missed on the median of 1.2.
        assert_eq!(p50.value, Some(1.2));
        assert_eq!(p50.verdict, "MISSED", "{p50:?}");
        assert!(
            p50.measured
                .contains("median 1.20× of 3 rounds (1.00 / 2.00 / 1.20; met in 1)"),
            "{p50:?}"
        );
        let cpu = goals
            .iter()
            .find(|g| g.goal.contains("loop CPU/step"))
            .expect("CPU goal");
        assert_eq!(cpu.verdict, "met", "{cpu:?}");
        assert!(cpu.measured.contains("met in 2"), "{cpu:?}");
        // Each goal once, as in one round.
        assert_eq!(goals.len(), goals_over_rounds(&rows[..2]).len());
        let steps = goals
            .iter()
            .find(|g| g.goal.starts_with("lockstep steps/s"))
            .expect("steps/s");
        assert_eq!(steps.verdict, "reported");
        assert_eq!(steps.measured.matches("round ").count(), 3, "{steps:?}");
        let t = table(&Machine::probe(), &rows, &goals);
        assert!(
            t.contains("round 2 of 3, its configs run in reverse order"),
            "{t}"
        );
    }
}
