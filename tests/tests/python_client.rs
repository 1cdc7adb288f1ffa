//! The fleet from foreign code: the Python client (clients/python, official iceoryx2 0.10.0
//! bindings) on a live fleet and on a replay, and run.mcap read by the Python `mcap` reader.
//!
//! The venv comes from clients/python/setup-venv.sh ([`python`]). These tests skip (with a printed reason)
//! only when pip cannot reach the package index and FORMATION_REQUIRE_PYTHON is not 1; CI sets
//! it, so there a missing venv fails.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use formation_tests::*;

fn assert_clean(prefix: &str, run: &str) {
    let procs = processes_mentioning(run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

/// What collect.py wrote: (k, flattened poses) per sample, the step after which it perturbed,
/// and the plant's reply (status, step).
type Collected = (Vec<(usize, Vec<f64>)>, Option<usize>, Option<(u32, usize)>);

fn read_collected(path: &Path) -> Collected {
    let text = std::fs::read_to_string(path).expect("collect.py output");
    let mut samples = Vec::new();
    let mut perturb = None;
    let mut reply = None;
    for line in text.lines() {
        let mut it = line.split(' ');
        match it.next() {
            Some("perturb") => perturb = it.next().and_then(|k| k.parse().ok()),
            Some("reply") => {
                let mut num = || it.next().and_then(|v| v.parse::<usize>().ok());
                reply = num().zip(num()).map(|(s, k)| (s as u32, k));
            }
            Some(k) => samples.push((
                k.parse().expect("step"),
                it.map(|v| v.parse().expect("float")).collect(),
            )),
            None => {}
        }
    }
    (samples, perturb, reply)
}

/// Asserts every collected sample equals run.csv's poses of its step, bit for bit.
fn assert_matches_run_csv(samples: &[(usize, Vec<f64>)], run_csv: &Path, n: usize) {
    let (h, rows) = read_run(run_csv);
    let cols: Vec<usize> = (1..=n)
        .flat_map(|i| ["x", "y", "theta"].map(|c| format!("{c}_{i}")))
        .map(|c| column(&h, &c))
        .collect();
    for (k, poses) in samples {
        let row = &rows[*k];
        let want: Vec<f64> = cols.iter().map(|&c| row[c]).collect();
        assert_eq!(poses, &want, "poses of step {k} differ from run.csv");
    }
}

/// One channel of run.mcap: topic, schema name, schema encoding, message encoding, messages.
type McapChannel = (String, String, String, String, u64);

/// run.mcap as the Python `mcap` reader sees it: its channels and the metadata line.
fn mcap_channels(py: &Path, mcap: &Path) -> (Vec<McapChannel>, String) {
    let out = Command::new(py)
        .arg(helper("mcap_check.py"))
        .arg(mcap)
        .output()
        .expect("mcap_check.py runs");
    assert!(out.status.success(), "mcap_check.py:\n{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let mut channels = Vec::new();
    let mut meta = String::new();
    for line in stdout.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        if f[0] == "metadata" {
            meta = line.to_owned();
        } else {
            channels.push((
                f[0].to_owned(),
                f[1].to_owned(),
                f[2].to_owned(),
                f[3].to_owned(),
                f[4].parse().expect("count"),
            ));
        }
    }
    (channels, meta)
}

#[test]
fn python_client_receives_the_recorded_poses_its_disturbance_is_applied_and_mcap_reads_back() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("pyclient");
    let dir = temp_dir("pyclient");
    let s = scenario("ellipse-10s.toml");
    let run = format!("pyclient-{}", std::process::id());
    let out = dir.join("fleet");
    let collected = dir.join("collected.txt");
    let fleet = Proc::spawn(
        "launch.sh (real time)",
        launch(&prefix, &[s.to_str().expect("utf-8 path"), "--run", &run])
            .arg("--out")
            .arg(&out),
    );
    // Robot 3 (wire id 2) moved by 8 cm in x after step 300; the scenario's own push is on
    // robot 2 at 6 s.
    let client = Proc::spawn(
        "collect.py (poses)",
        Command::new(&py)
            .arg(helper("collect.py"))
            .args(["--run", &run, "--channel", "poses", "--until-k", "1000"])
            .args(["--perturb", "300,2,0.08,0"])
            .arg("--out")
            .arg(&collected)
            .env("FORMATION_PREFIX", &prefix),
    );
    let res = fleet.wait_output(Duration::from_secs(120));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));
    let c = client.wait_output(Duration::from_secs(30));
    assert!(c.status.success(), "collect.py failed:\n{}", text(&c));

    let (samples, perturbed_after, reply) = read_collected(&collected);
    // Real time at 100 Hz with a 16-sample buffer: the client keeps up with almost every step.
    assert!(
        samples.len() > 800,
        "the client received only {} of 1001 steps",
        samples.len()
    );
    assert!(
        samples.windows(2).all(|w| w[0].0 < w[1].0),
        "steps in order"
    );
    assert_matches_run_csv(&samples, &out.join("run.csv"), 4);

    let k_sent = perturbed_after.expect("the client sent its disturbance");
    let (h, rows) = read_run(&out.join("run.csv"));
    let x3 = column(&h, "x_3");
    let jump = rows
        .windows(2)
        .position(|w| (w[1][x3] - w[0][x3] - 0.08).abs() < 0.005)
        .map(|j| j + 1)
        .expect("robot 3 jumped by the client's 8 cm");
    assert!(
        jump > k_sent && jump <= k_sent + 20,
        "sent after step {k_sent}, applied at step {jump}"
    );
    assert_eq!(
        reply,
        Some((0, jump)),
        "the plant's reply: accepted (status 0) at the step run.csv shows the jump"
    );

    let (channels, meta) = mcap_channels(&py, &out.join("run.mcap"));
    let json = ("jsonschema", "json");
    let mut want = vec![
        ("/poses", "foxglove.PosesInFrame", json),
        ("/references", "foxglove.PosesInFrame", json),
        ("/commands", "formation.Commands", json),
        ("/telemetry", "formation.Telemetry", json),
        ("/errors", "formation.Errors", json),
        ("/plot", "formation.Plot", json),
        ("/scene", "foxglove.SceneUpdate", ("protobuf", "protobuf")),
    ];
    let odom: Vec<String> = (1..=4).map(|i| format!("/robot_{i}/odom")).collect();
    for topic in &odom {
        want.push((topic, "nav_msgs/msg/Odometry", ("ros2msg", "cdr")));
    }
    let got: Vec<(&str, &str, (&str, &str))> = channels
        .iter()
        .map(|c| (c.0.as_str(), c.1.as_str(), (c.2.as_str(), c.3.as_str())))
        .collect();
    assert_eq!(got, want, "channels, schemas and encodings of run.mcap");
    for (topic, _, _, _, count) in &channels {
        assert_eq!(*count, rows.len() as u64, "{topic}: one message per step");
    }
    assert!(meta.contains(&format!("run={run}")), "{meta}");
    assert!(meta.contains("n=4"), "{meta}");
    assert_clean(&prefix, &run);
}

#[test]
fn a_replayed_recording_reaches_python_record_and_watch_as_a_live_fleet_does() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("replay");
    let dir = temp_dir("replay");
    let s = scenario("ellipse-10s.toml");
    let s_arg = s.to_str().expect("utf-8 path");
    let run = format!("replay-{}", std::process::id());
    let orig = dir.join("orig");
    let res = lockstep_fleet(&prefix, &s, &run, &orig).wait_output(Duration::from_secs(120));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));

    // As fast as possible, to a recorder and the Python client, both attached before step 0.
    let monitor = bin("formation-monitor");
    let collected = dir.join("collected.txt");
    let rerecorded = dir.join("re");
    let client = Proc::spawn(
        "collect.py (telemetry)",
        Command::new(&py)
            .arg(helper("collect.py"))
            .args(["--run", &run, "--channel", "telemetry", "--until-k", "1000"])
            .arg("--out")
            .arg(&collected)
            .env("FORMATION_PREFIX", &prefix),
    );
    let recorder = Proc::spawn(
        "record (replay)",
        Command::new(&monitor)
            .args(["record", "--lockstep", "--run", &run, "--scenario", s_arg])
            .arg("--out")
            .arg(&rerecorded)
            .env("FORMATION_PREFIX", &prefix),
    );
    let replay = Command::new(&monitor)
        .arg("replay")
        .arg(&orig)
        .args(["--speed", "max", "--wait-for-subscribers", "2"])
        .env("FORMATION_PREFIX", &prefix)
        .output()
        .expect("formation-monitor replay runs");
    assert!(replay.status.success(), "replay failed:\n{}", text(&replay));
    assert!(
        text(&replay).contains("replayed 1001 of 1001 steps"),
        "{}",
        text(&replay)
    );
    let r = recorder.wait_output(Duration::from_secs(30));
    assert!(r.status.success(), "record failed:\n{}", text(&r));
    let c = client.wait_output(Duration::from_secs(30));
    assert!(c.status.success(), "collect.py failed:\n{}", text(&c));

    let (samples, _, _) = read_collected(&collected);
    let ks: Vec<usize> = samples.iter().map(|s| s.0).collect();
    assert_eq!(ks, (0..=1000).collect::<Vec<_>>(), "every step, in order");
    assert_matches_run_csv(&samples, &orig.join("run.csv"), 4);
    let a = std::fs::read(orig.join("run.csv")).expect("run.csv");
    let b = std::fs::read(rerecorded.join("run.csv")).expect("re-recorded run.csv");
    assert!(
        a == b,
        "the recording of the replay differs from the recording"
    );

    // At 10× (1 s for the 10 s run), watch sees the whole run end as it would a fleet's.
    let watch = Proc::spawn(
        "watch (replay)",
        Command::new(&monitor)
            .args(["watch", "--run", &run, "--scenario", s_arg, "--hz", "10"])
            .env("FORMATION_PREFIX", &prefix),
    );
    let replay = Command::new(&monitor)
        .arg("replay")
        .arg(&orig)
        .args(["--speed", "10", "--wait-for-subscribers", "1"])
        .env("FORMATION_PREFIX", &prefix)
        .output()
        .expect("formation-monitor replay runs");
    assert!(replay.status.success(), "replay failed:\n{}", text(&replay));
    let said = text(&replay);
    let secs: f64 = said
        .split(" in ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no duration in: {said}"));
    assert!(
        (0.95..3.0).contains(&secs),
        "10 simulated seconds at 10x took {secs} s"
    );
    let w = watch.wait_output(Duration::from_secs(30));
    let log = text(&w);
    assert!(w.status.success(), "watch failed:\n{log}");
    assert!(log.contains("step 1000/1000"), "{log}");
    assert!(log.contains("the fleet finished its run"), "{log}");
    assert_clean(&prefix, &run);
}
