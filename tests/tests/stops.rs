//! Every stop is clean: a live fleet stopped at random moments, by the terminal's SIGINT to the
//! whole process group and by SIGTERM to launch.sh, ends in order (the plant's end report, the
//! recorder's summary, no robot stopped for misses) and leaves no iceoryx2 file of its prefix,
//! not even the prefix's node counter; files are owner-only while it runs; and the dead nodes
//! of a SIGKILLed fleet are gone after the next launch of the prefix.
//!
//! `FORMATION_STOP_RUNS` (default 50) sets how many stops the loop makes.

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Command;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use formation::ipc::probe;
use formation_tests::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// One fleet at a time: parallel real-time fleets on two cores would only measure each other.
fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Waits until the recorder has its first frames (time runs), for a minute at most.
fn wait_for_time(out: &Path) {
    let started = Instant::now();
    while !out.join("run.csv.partial").exists() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the fleet never started"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `kill -SIG -- -PGID`: what a terminal's Ctrl-C does to its foreground process group.
fn signal_group(pgid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, "--", &format!("-{pgid}")])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill {sig} -- -{pgid}");
}

/// A small xorshift, seeded from the clock (printed, so a failing sequence can be told).
struct Moments(u64);

impl Moments {
    fn next_ms(&mut self, max: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % (max + 1)
    }
}

/// The plant's `--stop-after-misses` default.
const STOP_AFTER_MISSES: u64 = 10;

/// The plant's "step K: robot I stopped after 10 consecutive deadline misses" lines, with K.
fn stopped_for_misses(log: &str) -> Vec<(u64, String)> {
    log.lines()
        .filter(|l| l.starts_with("[plant]") && l.contains("consecutive deadline misses"))
        .filter_map(|l| {
            let k = l.split("step ").nth(1)?.split(':').next()?.parse().ok()?;
            Some((k, l.to_owned()))
        })
        .collect()
}

#[test]
fn a_live_fleet_stopped_at_random_moments_ends_in_order_and_leaves_nothing() {
    let _one = serial();
    let runs: u64 = std::env::var("FORMATION_STOP_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    watchdog(Duration::from_secs(120 + 30 * runs));
    let s = scenario("ellipse-10s.toml");
    let s = s.to_str().expect("utf-8 path");
    let dir = temp_dir("stops");
    let seed = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1)
        | 1;
    let mut moments = Moments(seed);
    let t0 = Instant::now();
    let mut ended_at = Vec::new();
    let mut before_signal = Vec::new();
    for i in 0..runs {
        let prefix = unique_prefix(&format!("stop{i}"));
        let run = format!("stop{i}-{}", std::process::id());
        let out = dir.join(format!("run{i}"));
        let mut cmd = launch(&prefix, &[s, "--run", &run]);
        // Its own process group, as a terminal's foreground job.
        cmd.arg("--out").arg(&out).process_group(0);
        let fleet = Proc::spawn(&format!("launch.sh (stop {i})"), &mut cmd);
        wait_for_time(&out);
        if i == 0 {
            let open = not_owner_only(&prefix);
            assert!(open.is_empty(), "files others may use: {open:#?}");
            assert!(
                iox2_files(&prefix)
                    .iter()
                    .any(|f| f.to_string_lossy().ends_with("global_mgmt")),
                "the node counter exists while the fleet runs (so its mode was checked)"
            );
        }
        let wait = moments.next_ms(1000);
        std::thread::sleep(Duration::from_millis(wait));
        // The step the plant is at when the signal goes: a robot stopped for a streak of misses
        // that began before it is the loaded machine's doing (see faults.rs), not the stop's.
        let k_signal = probe(&prefix, &run, Duration::from_secs(2))
            .ok()
            .flatten()
            .map_or(0, |info| info.k);
        let by_terminal = i % 2 == 0;
        if by_terminal {
            signal_group(fleet.pid(), "-INT");
        } else {
            signal(fleet.pid(), "-TERM");
        }
        let how = if by_terminal {
            "SIGINT to the group"
        } else {
            "SIGTERM to launch.sh"
        };
        let res = fleet.wait_output(Duration::from_secs(60));
        let t = text(&res);
        let ctx = format!("stop {i} ({how}, {wait} ms after time started, seed {seed:#x})");
        assert_eq!(
            res.status.code(),
            Some(if by_terminal { 130 } else { 143 }),
            "{ctx}:\n{t}"
        );
        assert!(
            t.lines()
                .any(|l| l.starts_with("[plant]") && l.contains("clamps:")),
            "{ctx}: the plant's end report is missing:\n{t}"
        );
        for (k, line) in stopped_for_misses(&t) {
            // A streak that began at the probe's step began before the signal: that step's
            // poses were out before it was sent, and a stopping agent still answers them (seen
            // once: the whole machine stalled 314 ms from step 55, the probe read 56).
            assert!(
                k <= k_signal + STOP_AFTER_MISSES,
                "{ctx}: a robot was stopped for misses that began after the signal at step \
                 {k_signal}: {line}\n{t}"
            );
            before_signal.push(format!("stop {i}: {line}"));
        }
        assert!(!t.contains("panicked"), "{ctx}:\n{t}");
        let summary = std::fs::read_to_string(out.join("summary.txt"))
            .unwrap_or_else(|e| panic!("{ctx}: summary.txt: {e}\n{t}"));
        let note = summary
            .lines()
            .find(|l| l.starts_with("stopped: the plant ended the run"))
            .unwrap_or_else(|| panic!("{ctx}: the recorder saw no end of run:\n{summary}\n{t}"));
        let rec = record(&out);
        let last = rec.rows.last().map(|r| r.k).expect("rows");
        assert_eq!(
            rec.rows.len() as u64,
            last + 1,
            "{ctx}: every step up to the plant's last is recorded"
        );
        assert!(
            note.contains(&format!("after step {last} ")),
            "{ctx}: {note}"
        );
        ended_at.push(last);
        let procs = processes_mentioning(&run);
        assert!(procs.is_empty(), "{ctx}: processes left: {procs:#?}");
        let left = iox2_files(&prefix);
        assert!(
            left.is_empty(),
            "{ctx}: iceoryx2 files left: {left:#?}\n{t}"
        );
        let _ = std::fs::remove_dir_all(&out);
    }
    eprintln!(
        "measured: {runs} stops in {:.1} s (seed {seed:#x}), each with its plant's report, \
         every step recorded and 0 files left; last steps: {ended_at:?}; robots stopped for \
         misses that began before the signal: {before_signal:?}",
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_dead_nodes_of_a_sigkilled_fleet_are_removed_by_the_next_launch_of_the_prefix() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let prefix = unique_prefix("deadnodes");
    let dir = temp_dir("deadnodes");
    let s = scenario("ellipse-10s.toml");
    let s = s.to_str().expect("utf-8 path");
    let killed = format!("deadnodes-{}", std::process::id());
    let out = dir.join("killed");
    let fleet = Proc::spawn(
        "launch.sh (to be SIGKILLed)",
        launch(&prefix, &[s, "--run", &killed])
            .arg("--out")
            .arg(&out),
    );
    wait_for_time(&out);
    let gone = sigkill_all_mentioning(&killed);
    let _ = fleet.wait_output(Duration::from_secs(30));
    assert!(gone, "the killed fleet is still running");
    let nodes = |prefix: &str| -> Vec<_> {
        iox2_files(prefix)
            .into_iter()
            .filter(|p| p.to_string_lossy().contains("/nodes/"))
            .collect()
    };
    let dead = nodes(&prefix);
    assert!(
        !dead.is_empty(),
        "a SIGKILLed fleet leaves its node entries"
    );
    // Another run of the same prefix: its start removes every dead node of the prefix.
    let next = format!("deadnodes-next-{}", std::process::id());
    let res = Proc::spawn(
        "launch.sh (the next launch)",
        launch(&prefix, &[s, "--lockstep", "--run", &next])
            .arg("--out")
            .arg(dir.join("next")),
    )
    .wait_output(Duration::from_secs(180));
    let t = text(&res);
    assert!(res.status.success(), "the next launch failed:\n{t}");
    assert!(processes_mentioning(&next).is_empty());
    let left = iox2_files(&prefix);
    eprintln!(
        "measured: {} node file(s) left by the SIGKILLed fleet, {} file(s) of the prefix after \
         the next launch",
        dead.len(),
        left.len()
    );
    assert!(left.is_empty(), "after the next launch: {left:#?}\n{t}");
    let _ = std::fs::remove_dir_all(&dir);
}
