//! Lockstep under stress: no participant ever loses a step, the recorder included.
//!
//! The two failures these tests were written for (docs/iceoryx2-notes.md, "Lost wake-ups"):
//! a wake-up lost inside iceoryx2 0.10 stalled a lockstep fleet for its 5 s timeout (about 1
//! run in 150 beside a build), and a recorder starved of CPU lost its oldest records while
//! the plant ran thousands of steps ahead (about 1 in 50). The first test makes the second
//! failure certain; the second runs fleets back to back under load for a bounded time.
//! `FORMATION_STRESS_STEPS` raises the second test's step budget (e.g. 1000000 for the long
//! run quoted in docs/benchmarks.md).

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use formation_tests::*;

/// Starts a lockstep fleet (recorder, n agents, plant) of `scenario` as separate processes,
/// the way launch.sh does, and returns them recorder first.
fn spawn_fleet(
    prefix: &str,
    run: &str,
    scenario: &std::path::Path,
    out: &std::path::Path,
) -> Vec<Proc> {
    let s = scenario.to_str().expect("utf-8 path");
    let common = |cmd: &mut Command| {
        cmd.env("FORMATION_PREFIX", prefix)
            .env("IOX2_LOG_LEVEL", "Error")
            .env("FORMATION_TRACE_DIR", out);
    };
    let mut procs = Vec::new();
    let mut rec = Command::new(bin("formation-monitor"));
    rec.args([
        "record",
        "--scenario",
        s,
        "--run",
        run,
        "--lockstep",
        "--out",
    ])
    .arg(out);
    common(&mut rec);
    procs.push(Proc::spawn("recorder", &mut rec));
    for i in 1..=4 {
        let mut a = Command::new(bin("formation-agent"));
        a.args(["--scenario", s, "--id", &i.to_string(), "--run", run]);
        common(&mut a);
        procs.push(Proc::spawn(&format!("agent {i}"), &mut a));
    }
    let mut plant = Command::new(bin("formation-plant"));
    plant.args([
        "--scenario",
        s,
        "--run",
        run,
        "--lockstep",
        "--wait-recorder",
    ]);
    common(&mut plant);
    procs.push(Proc::spawn("plant", &mut plant));
    procs
}

/// The sum of the numbers that end the text before `marker` on the lines of `log` that hold
/// it: the counts of the plant's end-of-run lines.
fn count_before(log: &str, marker: &str) -> u64 {
    log.lines()
        .filter_map(|l| {
            // Only the lines that say so: split() would return every other line whole, and
            // sum whatever number ends it.
            l.split_once(marker)?
                .0
                .split_whitespace()
                .last()?
                .parse::<u64>()
                .ok()
        })
        .sum()
}

/// The steps an agent's log names as its stalled arrivals ("... step(s) 12, 40").
fn stalled_steps_of(log: &str) -> Vec<u64> {
    log.lines()
        .filter(|l| l.contains(" arrival(s) that completed a step"))
        .filter_map(|l| l.rsplit_once("step(s) "))
        .flat_map(|(_, list)| {
            list.split(", ")
                .filter_map(|k| k.trim().parse().ok())
                .collect::<Vec<u64>>()
        })
        .collect()
}

/// What follows the count on the plant's late wake-up line ([`LateWakeup::count_line`]).
const LATE_COUNT: &str = " late wake-up(s): sleep(s) that ran out";

/// The step a plant's late wake-up note is about ("step 404: robot(s) ...").
fn step_of_note(note: &str) -> u64 {
    note.strip_prefix("step ")
        .and_then(|r| r.split_once(':'))
        .and_then(|(k, _)| k.parse().ok())
        .unwrap_or_else(|| panic!("a late wake-up note without its step: {note}"))
}

#[test]
fn a_late_note_and_a_stalled_arrival_name_the_same_step() {
    // The plant's note as the plant formats it, the agent's line as formation-agent logs it.
    let note = formation::ipc::LateWakeup {
        k: 404,
        on_gate: true,
        slice: Duration::from_millis(1),
        robots: vec![1, 2, 3, 4],
        published_before_deadline: Duration::from_micros(966),
    }
    .to_string();
    assert_eq!(step_of_note(&note), 404, "{note}");
    let count = format!(" WARN {}", formation::ipc::LateWakeup::count_line(3));
    assert_eq!(count_before(&count, LATE_COUNT), 3, "{count}");
    assert!(note.contains("on the step gate"), "{note}");
    let agent_log = " INFO agent 3: 2 arrival(s) that completed a step came over 200 µs after \
                     the command (preempted in between; the plant waited that much longer): \
                     step(s) 12, 404\n INFO agent 3: last step 6000 done";
    assert_eq!(stalled_steps_of(agent_log), vec![12, 404]);
    assert_eq!(
        count_before(agent_log, " arrival(s) that completed a step"),
        2
    );
}

/// Waits for every process of a fleet; returns the plant's log and whether all exited 0.
fn finish(procs: Vec<Proc>) -> (String, Vec<(String, bool, String)>) {
    let mut plant_log = String::new();
    let mut results = Vec::new();
    for p in procs {
        let name = p.name.clone();
        let out = p.wait_output(Duration::from_secs(120));
        let log = text(&out);
        if name == "plant" {
            plant_log = log.clone();
        }
        results.push((name, out.status.success(), log));
    }
    (plant_log, results)
}

/// Byte equality, reporting the row count and the first row that differs.
fn assert_same_csv(got: &[u8], expected: &[u8], what: &str) {
    if got == expected {
        return;
    }
    let (g, e) = (
        String::from_utf8_lossy(got),
        String::from_utf8_lossy(expected),
    );
    let first = g.lines().zip(e.lines()).position(|(a, b)| a != b).map_or(
        "none (one is a prefix of the other)".to_owned(),
        |i| {
            format!(
                "row {i}:\n  fleet      {}\n  in-process {}",
                g.lines().nth(i).unwrap_or_default(),
                e.lines().nth(i).unwrap_or_default()
            )
        },
    );
    panic!(
        "{what}: run.csv differs from the in-process run ({} rows vs {}); first difference: {first}",
        g.lines().count(),
        e.lines().count()
    );
}

fn assert_all_ok(results: &[(String, bool, String)], what: &str) {
    for (name, ok, log) in results {
        assert!(ok, "{what}: {name} failed:\n{log}");
    }
}

/// paper-ellipse, ten times as long: long enough that the recorder can be stopped mid-run.
fn long_scenario(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(scenario("paper-ellipse.toml")).expect("scenario");
    let longer = text.replacen("duration = 60.0", "duration = 600.0", 1);
    assert_ne!(longer, text, "paper-ellipse.toml sets duration = 60.0");
    let path = dir.join("paper-ellipse-600s.toml");
    std::fs::write(&path, longer).expect("write scenario");
    path
}

#[test]
fn a_recorder_stopped_for_a_second_holds_a_lockstep_run_and_records_every_step() {
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("stress_rec");
    let dir = temp_dir("stress_rec");
    let s = long_scenario(&dir);
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let out = dir.join("fleet");
    std::fs::create_dir_all(&out).expect("out dir");
    let run = format!("stressrec-{}", std::process::id());
    let procs = spawn_fleet(&prefix, &run, &s, &out);
    // Stop the recorder once it writes, for longer than the plant needs for the whole run
    // (60 001 steps at > 10 000 steps/s) and less than the lockstep timeout (5 s).
    let partial = out.join("run.csv.partial");
    let start = Instant::now();
    while !partial.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the recorder never wrote"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    procs[0].signal(19); // SIGSTOP
    std::thread::sleep(Duration::from_millis(1500));
    procs[0].signal(18); // SIGCONT
    let (plant_log, results) = finish(procs);
    assert_all_ok(&results, "the stopped-recorder run");
    assert!(
        plant_log.contains("for a recorder to catch up"),
        "the plant held for the recorder:\n{plant_log}"
    );
    let got = std::fs::read(out.join("run.csv")).expect("the recorder wrote run.csv");
    assert_same_csv(&got, &expected, "the stopped-recorder run");
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

#[test]
fn lockstep_fleets_back_to_back_under_load_lose_no_step() {
    let budget: u64 = std::env::var("FORMATION_STRESS_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60_000);
    let time_limit = if budget > 60_000 {
        Duration::from_secs(3600 * 4)
    } else {
        Duration::from_secs(90)
    };
    // The long run's budget is hours, not the 300 s a CI run gets (a fixed 300 s aborted
    // `FORMATION_STRESS_STEPS=1000000`).
    watchdog(time_limit + Duration::from_secs(210));
    let s = scenario("paper-ellipse.toml");
    let dir = temp_dir("stress_loop");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    // Two busy loops: the failures showed up when the fleet had less CPU than it wanted.
    let stop = Arc::new(AtomicBool::new(false));
    let hogs: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    let start = Instant::now();
    let (mut runs, mut steps, mut late, mut raced, mut stalled) = (0u64, 0u64, 0u64, 0u64, 0u64);
    // The agents' own late wake-ups: poses found only after a gate sleep ran out.
    let mut agents_late = 0u64;
    // The plant's note on each late wake-up (its first few per run): how late, and where.
    let mut notes = Vec::new();
    // Two fleets at a time, each with its own prefix and run name.
    while steps < budget && start.elapsed() < time_limit {
        let pair: Vec<_> = (0..2)
            .map(|j| {
                let prefix = unique_prefix(&format!("stress{runs}_{j}"));
                let run = format!("stress-{}-{runs}-{j}", std::process::id());
                let out = dir.join(&run);
                std::fs::create_dir_all(&out).expect("out dir");
                (
                    prefix.clone(),
                    out.clone(),
                    spawn_fleet(&prefix, &run, &s, &out),
                )
            })
            .collect();
        for (prefix, out, procs) in pair {
            let (plant_log, results) = finish(procs);
            assert_all_ok(&results, &format!("run {runs}"));
            let got = std::fs::read(out.join("run.csv")).expect("run.csv");
            assert_same_csv(&got, &expected, &format!("run {runs}"));
            let late_here = count_before(&plant_log, LATE_COUNT);
            late += late_here;
            raced += count_before(&plant_log, " sleep(s) ran out as the commands");
            stalled += results
                .iter()
                .map(|(_, _, log)| count_before(log, " arrival(s) that completed a step"))
                .sum::<u64>();
            agents_late += results
                .iter()
                .filter(|(name, _, _)| name.starts_with("agent"))
                .map(|(_, _, log)| count_before(log, " poses sample(s) found only"))
                .sum::<u64>();
            // A late wake-up on the step gate has one cause the protocol allows: the agent
            // that completed the step stalled between its command and its arrival (the gate
            // loses no wake-up: docs/wake.md). That agent names the step.
            let stalled_steps: Vec<u64> = results
                .iter()
                .flat_map(|(_, _, log)| stalled_steps_of(log))
                .collect();
            let run_notes: Vec<&str> = plant_log
                .lines()
                .filter_map(|l| l.split_once("late wake-up: ").map(|(_, note)| note))
                .collect();
            // The plant's count covers every note it logs: a count that no longer parses
            // shows here the first time a run has a late wake-up.
            assert!(
                late_here >= run_notes.len() as u64,
                "run {runs}: {} late wake-up note(s) but a count of {late_here} in the plant's \
                 log:\n{plant_log}",
                run_notes.len()
            );
            for note in run_notes {
                let k = step_of_note(note);
                let explained = stalled_steps.contains(&k);
                assert!(
                    explained || !note.contains("on the step gate"),
                    "run {runs}: a late wake-up on the step gate that no stalled arrival \
                     explains: {note}\nplant log:\n{plant_log}"
                );
                notes.push(format!(
                    "run {runs}: {note}{}",
                    if explained {
                        " (the step's last arrival stalled)"
                    } else {
                        ""
                    }
                ));
            }
            steps += 6001;
            let leaks = remove_prefix_files(&prefix);
            assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
            let _ = std::fs::remove_dir_all(&out);
        }
        runs += 1;
    }
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().expect("busy loop");
    }
    eprintln!(
        "stress: {} lockstep fleets, {steps} steps in {:.1} s under 2 busy loops, 0 lost; \
         {late} late wake-up(s) (sleeps that ran out with commands owed), {raced} sleep(s) that \
         ran out as the commands came, {stalled} arrival(s) that completed a step over 200 µs \
         after their command; the agents: {agents_late} poses sample(s) found only after a \
         bounded sleep ran out",
        runs * 2,
        start.elapsed().as_secs_f64()
    );
    for note in &notes {
        eprintln!("stress: late wake-up, {note}");
    }
    assert!(steps >= 6001 * 2, "ran at least one pair");
}
