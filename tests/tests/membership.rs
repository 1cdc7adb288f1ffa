//! Graceful degradation with real processes: a robot whose controller dies leaves the
//! formation, the others keep it among themselves, and the robot rejoins when its controller
//! is restarted; a fleet started without a robot; a scripted leave and rejoin that is
//! byte-identical between the in-process run and the lockstep fleet; an operator's leave/join.
//!
//! The outage bound asserted here comes from the law, not from a run: with robot 2 out of the
//! set A = {1, 3, 4}, (24)-(26) over A is the paper's law for n = 3, so V (28) over A does not
//! increase (29). Since V = k c_γ α + ½Σθ_e² − k² c_γ, α(t) ≤ α(t0) + ½Σθ_e(t0)²/(k c_γ), and
//! α² − k² = Σ|e_i|² + l Σ|σ_ij|² bounds |e_i|² and l|δ_ij|² (|σ_ij| = |e_i − e_j|). One
//! millimetre is added for the sampled, real-time plant (the slack the real-time fleet test
//! allows against the in-process run). Before this change robot 2 stayed in every other
//! robot's sums and dragged them (26 mm in a 3 s outage).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use formation::control::Gains;
use formation::record::errors::max_formation_error;
use formation::record::StepRow;
use formation_tests::*;

/// The robots that stay: 1, 3 and 4.
const KEPT: [usize; 3] = [1, 3, 4];

/// Largest |e_i| over the robots in `which`.
fn tracking_among(row: &StepRow, which: &[usize]) -> f64 {
    which
        .iter()
        .map(|&i| {
            let (p, r) = (row.poses[i - 1], &row.refs[i - 1]);
            (r.x - p.x).hypot(r.y - p.y)
        })
        .fold(0.0, f64::max)
}

/// The bound of the module comment at step `row` (the start of the outage): (formation, tracking).
fn lyapunov_bound(row: &StepRow, which: &[usize], g: &Gains) -> (f64, f64) {
    let e: Vec<(f64, f64)> = which
        .iter()
        .map(|&i| {
            let (p, r) = (row.poses[i - 1], &row.refs[i - 1]);
            (r.x - p.x, r.y - p.y)
        })
        .collect();
    let mut a2 = g.k * g.k + e.iter().map(|(x, y)| x * x + y * y).sum::<f64>();
    for (x, a) in e.iter().enumerate() {
        for b in &e[x + 1..] {
            a2 += g.l * ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2));
        }
    }
    let theta: f64 = which
        .iter()
        .map(|&i| 0.5 * (row.refs[i - 1].theta - row.poses[i - 1].theta).powi(2))
        .sum();
    let alpha = a2.sqrt() + theta / (g.k * g.c_gamma);
    let room = (alpha * alpha - g.k * g.k).max(0.0);
    ((room / g.l).sqrt() + 1e-3, room.sqrt() + 1e-3)
}

/// What one outage did to the robots that stayed.
struct Outage {
    /// Largest formation error among them, m.
    formation: f64,
    /// Largest tracking error among them, m.
    tracking: f64,
    /// Whether every step stayed within the bound of its stretch.
    within: bool,
    /// The largest bound of any stretch: (formation, tracking), m.
    bound: (f64, f64),
    /// Stretches with exactly robots 1, 3, 4 in the formation, and the outage's steps outside
    /// them (robot 2 still held in its first misses, or one of 1, 3, 4 stopped under load).
    stretches: usize,
    skipped: usize,
}

/// The outage over steps `first..=last`. With `states` (`state_i` columns of run.csv, this
/// branch), (29) is applied on every stretch in which exactly robots 1, 3, 4 are in the
/// formation, from the errors at the stretch's start; without (binaries that do not record
/// states), the whole window is measured against the bound at its start.
fn outage_among(
    rows: &[StepRow],
    first: usize,
    last: usize,
    g: &Gains,
    states: Option<&[Vec<f64>]>,
) -> Outage {
    let mut o = Outage {
        formation: 0.0,
        tracking: 0.0,
        within: true,
        bound: (0.0, 0.0),
        stretches: 0,
        skipped: 0,
    };
    let exactly_kept = |k: usize| {
        states.is_none_or(|s| (1..=s.len()).all(|i| (s[i - 1][k] < 2.0) == KEPT.contains(&i)))
    };
    let mut bound: Option<(f64, f64)> = None;
    for k in first..=last {
        if !exactly_kept(k) {
            bound = None;
            o.skipped += 1;
            continue;
        }
        let b = *bound.get_or_insert_with(|| {
            o.stretches += 1;
            lyapunov_bound(&rows[k], &KEPT, g)
        });
        let (f, t) = (
            formation_error_among(&rows[k], &KEPT),
            tracking_among(&rows[k], &KEPT),
        );
        o.formation = o.formation.max(f);
        o.tracking = o.tracking.max(t);
        o.bound = (o.bound.0.max(b.0), o.bound.1.max(b.1));
        o.within &= f <= b.0 && t <= b.1;
    }
    o
}

/// Seconds after step `from` until max|δ_ij| over all robots is below 5 mm for the rest of
/// the run; `None` if it never is.
fn settles_after(rows: &[StepRow], from: usize) -> Option<f64> {
    let last_bad = (from..rows.len())
        .rev()
        .find(|&k| max_formation_error(&rows[k]) >= 0.005);
    match last_bad {
        None => Some(0.0),
        Some(k) if k + 1 < rows.len() => Some(rows[k + 1].t - rows[from].t),
        Some(_) => None,
    }
}

/// launch.sh's longest run here: the paper's 60 s experiment, on a loaded machine.
const FINISH: Duration = Duration::from_secs(240);

/// Kills agent 2 at 10 s of the paper's experiment, restarts it at 30 s; returns the record,
/// robot 2's longest run of missed steps, the launch log and the run directory.
///
/// Time is taken from the recorder's first file, not from a probe of the poses, so that the
/// same function measures binaries of another wire version.
fn kill_and_restart(bin_dir: &Path, tag: &str) -> (Record, (usize, usize), String, PathBuf) {
    let fleet = Fleet::start_from(tag, "paper-ellipse.toml", bin_dir, &[]);
    let end = Instant::now() + Duration::from_secs(90);
    while !fleet.out.join("run.csv.partial").exists() {
        assert!(
            Instant::now() < end,
            "fleet {} never started time",
            fleet.run
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(10));
    signal(fleet.pid("formation-agent", " --id 2 "), "-KILL");
    std::thread::sleep(Duration::from_secs(20));
    let again = fleet.agent(2, &[]);
    let again = again.wait_output(Duration::from_secs(120));
    let (_, log, dir) = fleet.finish(FINISH);
    assert!(
        again.status.success(),
        "the restarted agent 2 ran to the end:\n{}",
        text(&again)
    );
    let rec = record(&dir);
    let missed = rec.missed(2);
    let mut best = (0, 0);
    let mut k = 0;
    while k < missed.len() {
        if missed[k] {
            let first = k;
            while k + 1 < missed.len() && missed[k + 1] {
                k += 1;
            }
            if k - first > best.1 - best.0 {
                best = (first, k);
            }
        }
        k += 1;
    }
    assert!(best.1 > best.0, "robot 2 had an outage");
    (rec, best, log, dir)
}

/// The `state_i` columns of a record, if it has them.
fn states(rec: &Record) -> Option<Vec<Vec<f64>>> {
    let n = rec.rows.first()?.poses.len();
    (1..=n)
        .map(|i| {
            let name = format!("state_{i}");
            rec.header.contains(&name).then(|| rec.col(&name))
        })
        .collect()
}

fn report_kill(what: &str, rec: &Record, (first, last): (usize, usize)) -> Outage {
    let g = Gains::paper();
    let st = states(rec);
    let o = outage_among(&rec.rows, first, last, &g, st.as_deref());
    let settle = settles_after(&rec.rows, last + 1);
    eprintln!(
        "measured ({what}): robot 2 out for steps {first}..={last} ({:.2} s); among robots 1, 3, \
         4 during the outage: max formation error {:.4} mm, max tracking error {:.4} mm (bound \
         from (29): {:.4} mm, {:.4} mm); after the restarted controller's first command (step {}) \
         max|δ_ij| over all robots < 5 mm {}; {} stretch(es) with exactly robots 1, 3, 4 in the formation, {} \
         missed step(s) outside them (robot 2 still held, or one of 1, 3, 4 stopped)",
        (last - first + 1) as f64 * 0.01,
        o.formation * 1e3,
        o.tracking * 1e3,
        o.bound.0 * 1e3,
        o.bound.1 * 1e3,
        last + 1,
        settle.map_or("not before the end of the run".to_owned(), |s| format!(
            "after {s:.2} s"
        )),
        o.stretches,
        o.skipped
    );
    o
}

#[test]
fn a_killed_agents_robot_leaves_the_formation_the_others_keep_it_and_it_rejoins_on_restart() {
    let _one = serial();
    watchdog(Duration::from_secs(400));
    let (rec, (first, last), log, dir) = kill_and_restart(&bin_dir(), "member-kill");
    let o = report_kill("this branch", &rec, (first, last));
    assert!(
        log.contains(
            "robot 2 stopped after 10 consecutive deadline misses; it leaves the formation"
        ),
        "the plant stops robot 2 and takes it out:\n{log}"
    );
    assert!(
        log.contains("robot 2's controller is back; it rejoins the formation"),
        "the plant takes robot 2 back:\n{log}"
    );
    let state2 = rec.col("state_2");
    // Held for 10 steps, then out (stopped) until the step after its controller answered.
    assert_eq!(state2[first + 1], 1.0, "held after its first miss");
    assert_eq!(state2[first + 11], 2.0, "stopped after 10 misses");
    assert_eq!(state2[last + 1], 2.0, "the step it answers it is still out");
    assert_eq!(state2[last + 2], 0.0, "active from the next step");
    assert!(
        o.stretches >= 1,
        "robot 2 was out with 1, 3, 4 in at some step"
    );
    assert!(
        o.within,
        "robots 1, 3, 4 kept the formation among themselves: {:.4} mm and {:.4} mm vs the \
         bound {:.4} mm and {:.4} mm",
        o.formation * 1e3,
        o.tracking * 1e3,
        o.bound.0 * 1e3,
        o.bound.1 * 1e3
    );
    // The summary's time out of the formation is what the recorded states say, per robot
    // (robots 1, 3, 4 are out only if a loaded machine made them miss 10 deadlines in a row).
    let per: Vec<String> = (1..=4)
        .map(|i| {
            let out = rec
                .col(&format!("state_{i}"))
                .iter()
                .filter(|&&s| s >= 2.0)
                .count();
            format!("robot {i}: {:.2} s", out as f64 * 0.01)
        })
        .collect();
    let line = format!("time out of the formation: {}", per.join(", "));
    let summary = std::fs::read_to_string(dir.join("summary.txt")).expect("summary.txt");
    assert!(
        summary.contains(&line),
        "{line}\nnot in the summary:\n{summary}"
    );
}

#[test]
fn a_fleet_started_without_a_robot_keeps_the_formation_of_the_others_and_an_operator_parks_one() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start(
        "member-without",
        "faults-20s.toml",
        &["--start-without", "2"],
    );
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(8));
    // Robot 2 was stopped by the plant, not parked: only its controller brings it back.
    let join2 = fleet.monitor(&["join", "--agent", "2", "--timeout", "1"]);
    assert_eq!(join2.status.code(), Some(1), "{}", text(&join2));
    let leave3 = fleet.monitor(&["leave", "--agent", "3"]);
    assert!(leave3.status.success(), "leave:\n{}", text(&leave3));
    std::thread::sleep(Duration::from_secs(2));
    let join3 = fleet.monitor(&["join", "--agent", "3"]);
    assert!(join3.status.success(), "join:\n{}", text(&join3));
    let bad = fleet.monitor(&["leave", "--agent", "9"]);
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad));
    assert!(
        text(&bad).contains("--agent 9: no such robot"),
        "{}",
        text(&bad)
    );
    let (_, log, dir) = fleet.finish(FINISH);
    assert!(
        log.contains("robot 3 leaves the formation (operator request)")
            && log.contains("robot 3 joins the formation (operator request)"),
        "{log}"
    );
    let rec = record(&dir);
    let (s2, s3) = (rec.col("state_2"), rec.col("state_3"));
    assert!(
        s2.iter().all(|&s| s == 2.0),
        "robot 2 is out for the whole run"
    );
    let parked: Vec<usize> = (0..s3.len()).filter(|&k| s3[k] == 3.0).collect();
    let (p0, p1) = (parked[0], parked[parked.len() - 1]);
    assert_eq!(parked.len(), p1 - p0 + 1, "one parked stretch");
    // Before robot 3 was parked, robots 1, 3, 4 ran the 3-robot law from their references.
    let g = Gains::paper();
    let st = states(&rec);
    let o = outage_among(&rec.rows, 0, p0 - 1, &g, st.as_deref());
    eprintln!(
        "measured (started without robot 2): among robots 1, 3, 4 until step {p0}: max \
         formation error {:.4} mm, max tracking error {:.4} mm (bound from (29): {:.4} mm, \
         {:.4} mm); robot 3 parked for steps {p0}..={p1}",
        o.formation * 1e3,
        o.tracking * 1e3,
        o.bound.0 * 1e3,
        o.bound.1 * 1e3
    );
    assert!(o.stretches >= 1 && o.within, "{} stretches", o.stretches);
    // A parked robot stands still.
    let (x3, y3) = (column(&rec.header, "x_3"), column(&rec.header, "y_3"));
    for k in p0..p1 {
        assert_eq!(
            (rec.raw[k][x3], rec.raw[k][y3]),
            (rec.raw[k + 1][x3], rec.raw[k + 1][y3]),
            "robot 3 moved at step {k} while parked"
        );
    }
    let summary = std::fs::read_to_string(dir.join("summary.txt")).expect("summary.txt");
    assert!(summary.contains("robot 2: 20.01 s"), "{summary}");
}

#[test]
fn a_scripted_leave_and_rejoin_is_byte_identical_in_process_and_in_lockstep() {
    let _one = serial();
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("member-lockstep");
    let dir = temp_dir("member-lockstep");
    let s = scenario("membership-20s.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let run = format!("member-lockstep-{}", std::process::id());
    let got = lockstep_fleet_csv(&prefix, &s, &run, &dir.join("fleet"));
    assert!(got == expected, "run.csv differs from the in-process run");
    let rec = record(&dir.join("fleet"));
    let s2 = rec.col("state_2");
    assert_eq!((s2[499], s2[500], s2[1199], s2[1200]), (0.0, 3.0, 3.0, 0.0));
    let ip = std::fs::read_to_string(dir.join("in-process").join("summary.txt")).expect("summary");
    let fl = std::fs::read_to_string(dir.join("fleet").join("summary.txt")).expect("summary");
    let line = "time out of the formation: robot 1: 0.00 s, robot 2: 7.00 s, robot 3: 0.00 s, \
                robot 4: 0.00 s";
    assert!(ip.contains(line) && fl.contains(line), "{ip}\n{fl}");
    let procs = processes_mentioning(&run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

/// The same measurement on other binaries (main's, before this change), for the comparison in
/// docs/faults.md: `FORMATION_BASELINE_BIN_DIR=DIR cargo test --release -p formation-tests
/// --test membership -- --ignored`. Prints only: those binaries drag the others by design.
#[test]
#[ignore = "needs FORMATION_BASELINE_BIN_DIR with another build's binaries"]
fn baseline_the_same_kill_on_other_binaries() {
    let _one = serial();
    watchdog(Duration::from_secs(400));
    let Some(dir) = std::env::var_os("FORMATION_BASELINE_BIN_DIR") else {
        skip("baseline", "FORMATION_BASELINE_BIN_DIR is not set");
        return;
    };
    let (rec, outage, _, _) = kill_and_restart(Path::new(&dir), "member-base");
    report_kill("baseline binaries", &rec, outage);
}
