//! `formation-monitor serve` from outside: a Python client speaking foxglove.sdk.v1 (the SDK's
//! name for foxglove.websocket.v1; clients/python/tests/foxglove_client.py, PyPI `websockets`) on
//! a live real-time fleet, and run.mcap's ROS 2 channels read back with mcap-ros2-support
//! (ros2_check.py).
//!
//! Skips like tests/tests/python_client.rs when there is no venv and FORMATION_REQUIRE_PYTHON is
//! not 1 (CI sets it).

use std::collections::HashMap;
use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use formation_tests::*;
use serde_json::Value;

/// Channels `serve` publishes for 4 robots: 6 JSON, /scene, 4 odometry.
const CHANNELS_4: u64 = 11;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn serve(prefix: &str, run: &str, scenario: &Path, port: u16, extra: &[&str]) -> Proc {
    Proc::spawn(
        "formation-monitor serve",
        Command::new(bin("formation-monitor"))
            .args(["serve", "--run", run, "--port", &port.to_string()])
            .arg("--scenario")
            .arg(scenario)
            .args(extra)
            .env("FORMATION_PREFIX", prefix)
            .env("IOX2_LOG_LEVEL", "Error"),
    )
}

fn client(py: &Path, port: u16, topics: &str, out: &Path, extra: &[&str]) -> Proc {
    Proc::spawn(
        "foxglove_client.py",
        Command::new(py)
            .arg(helper("foxglove_client.py"))
            .args([
                "--url",
                &format!("ws://127.0.0.1:{port}"),
                "--topics",
                topics,
            ])
            .arg("--out")
            .arg(out)
            .args(extra),
    )
}

fn assert_clean(prefix: &str, run: &str) {
    let procs = processes_mentioning(run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

/// The number after `label` in serve's report, e.g. "1001 frames received" → 1001.
fn reported(report: &str, label: &str) -> u64 {
    let at = report
        .find(label)
        .unwrap_or_else(|| panic!("no {label:?} in: {report}"));
    report[..at]
        .split_whitespace()
        .last()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number before {label:?} in: {report}"))
}

/// t_k [s] → the message time serve stamps, as `sim_time_ns` computes it.
fn ns_of(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// A float the client wrote as its repr (see `exact` in foxglove_client.py).
fn f(v: &Value) -> f64 {
    v.as_str()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn a_foxglove_client_receives_the_poses_and_errors_run_csv_records() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("foxglove");
    let dir = temp_dir("foxglove");
    let s = scenario("ellipse-10s.toml");
    let run = format!("foxglove-{}", std::process::id());
    let out = dir.join("fleet");
    let got = dir.join("received.jsonl");
    let port = free_port();
    let fleet = Proc::spawn(
        "launch.sh (real time)",
        launch(&prefix, &[s.to_str().expect("utf-8 path"), "--run", &run])
            .arg("--out")
            .arg(&out),
    );
    let server = serve(&prefix, &run, &s, port, &[]);
    let viewer = client(&py, port, "/poses,/errors", &got, &[]);
    let res = fleet.wait_output(Duration::from_secs(120));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));
    let sv = server.wait_output(Duration::from_secs(30));
    let report = text(&sv);
    assert!(sv.status.success(), "serve failed:\n{report}");
    assert!(report.contains("the fleet finished its run"), "{report}");
    let c = viewer.wait_output(Duration::from_secs(30));
    assert!(
        c.status.success(),
        "foxglove_client.py failed:\n{}",
        text(&c)
    );

    let rec = record(&out);
    let k_of: HashMap<u64, usize> = rec
        .col("t")
        .iter()
        .enumerate()
        .map(|(k, &t)| (ns_of(t), k))
        .collect();
    let n = 4;
    let mut seen: HashMap<&str, Vec<usize>> = HashMap::new();
    let lines = std::fs::read_to_string(&got).expect("client output");
    for line in lines.lines() {
        let v: Value = serde_json::from_str(line).expect("a JSON line");
        let ns = v["log_time"].as_u64().expect("log_time");
        let k = *k_of
            .get(&ns)
            .unwrap_or_else(|| panic!("log time {ns} ns is no step's t_k"));
        let row = &rec.raw[k];
        let col = |name: String| row[column(&rec.header, &name)];
        let msg = &v["msg"];
        match v["topic"].as_str() {
            Some("/poses") => {
                seen.entry("/poses").or_default().push(k);
                assert_eq!(msg["frame_id"], "world");
                for i in 0..n {
                    let p = &msg["poses"][i];
                    let id = i + 1;
                    assert_eq!(
                        f(&p["position"]["x"]),
                        col(format!("x_{id}")),
                        "x_{id} at {k}"
                    );
                    assert_eq!(
                        f(&p["position"]["y"]),
                        col(format!("y_{id}")),
                        "y_{id} at {k}"
                    );
                    let (sin, cos) = (col(format!("theta_{id}")) / 2.0).sin_cos();
                    assert_eq!(f(&p["orientation"]["z"]), sin, "q.z of {id} at {k}");
                    assert_eq!(f(&p["orientation"]["w"]), cos, "q.w of {id} at {k}");
                }
            }
            Some("/errors") => {
                seen.entry("/errors").or_default().push(k);
                assert_eq!(msg["k"].as_u64(), Some(k as u64));
                for i in 0..n {
                    let e = &msg["tracking"][i];
                    let id = i + 1;
                    for (field, name) in [("e_x", "e_x"), ("e_y", "e_y"), ("theta_e", "theta_e")] {
                        assert_eq!(
                            f(&e[field]),
                            col(format!("{name}_{id}")),
                            "{name}_{id} at {k}"
                        );
                    }
                }
                let pairs = msg["formation"].as_array().expect("formation pairs");
                assert_eq!(pairs.len(), n * (n - 1) / 2);
                for p in pairs {
                    let (i, j) = (p["i"].as_u64(), p["j"].as_u64());
                    let name = format!("delta_{}_{}", i.unwrap_or(0), j.unwrap_or(0));
                    assert_eq!(f(&p["delta"]), col(name.clone()), "{name} at {k}");
                }
            }
            other => panic!("subscribed to /poses and /errors only, got {other:?}"),
        }
    }
    let steps = rec.raw.len();
    for topic in ["/poses", "/errors"] {
        let ks = seen.get(topic).cloned().unwrap_or_default();
        eprintln!("{topic}: {} of {steps} steps received", ks.len());
        // Real time at 100 Hz: the client is connected within a fraction of the 10 s run.
        assert!(
            ks.len() > 800,
            "{topic}: only {} of {steps} steps",
            ks.len()
        );
        assert!(
            ks.windows(2).all(|w| w[0] < w[1]),
            "{topic}: steps in order"
        );
    }
    assert_eq!(reported(&report, "clients;"), 1, "{report}");
    assert_clean(&prefix, &run);
}

/// Total deadline misses of a real-time run.
fn misses(out: &Path, n: usize) -> usize {
    let rec = record(out);
    (1..=n)
        .map(|i| rec.missed(i).iter().filter(|&&m| m).count())
        .sum()
}

#[test]
fn a_client_that_stops_reading_loses_messages_and_changes_no_deadline_miss() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("fgstall");
    let dir = temp_dir("fgstall");
    let s = scenario("ellipse-10s.toml");
    let s_arg = s.to_str().expect("utf-8 path");
    let pid = std::process::id();
    // One after the other (two fleets starting at once on 2 loaded cores can lose a recorder's
    // first frames): a fleet served to a client that reads, then the same fleet served to a
    // client that stops reading. A small per-client queue, so the stalled client's share
    // overflows quickly.
    let (run_stall, run_base) = (format!("fgstall-{pid}"), format!("fgbase-{pid}"));
    let (out_stall, out_base) = (dir.join("stalled"), dir.join("baseline"));
    let small = ["--backlog", "64"];
    let mut reports = Vec::new();
    let counts = dir.join("stalled.json");
    for (run, out, stall) in [
        (&run_base, &out_base, false),
        (&run_stall, &out_stall, true),
    ] {
        let port = free_port();
        let fleet = Proc::spawn(
            "launch.sh (real time)",
            launch(&prefix, &[s_arg, "--run", run])
                .arg("--out")
                .arg(out),
        );
        let server = serve(&prefix, run, &s, port, &small);
        // The same subscriptions both times, so the server does the same work: one client reads
        // everything; the other stops reading for longer than the run, then reads what is left
        // until the close.
        let viewer = if stall {
            client(&py, port, "all", &counts, &["--stall", "20"])
        } else {
            client(&py, port, "all", &dir.join("reader.jsonl"), &[])
        };
        let res = fleet.wait_output(Duration::from_secs(120));
        assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));
        let sv = server.wait_output(Duration::from_secs(30));
        let report = text(&sv);
        assert!(sv.status.success(), "serve failed:\n{report}");
        reports.push(report);
        let c = viewer.wait_output(Duration::from_secs(60));
        assert!(
            c.status.success(),
            "foxglove_client.py failed:\n{}",
            text(&c)
        );
    }
    let report_stall = &reports[1];
    let v: Value = serde_json::from_str(
        std::fs::read_to_string(&counts)
            .expect("client counts")
            .trim(),
    )
    .expect("counts JSON");
    let received = v["received"].as_u64().expect("received");
    let published = reported(report_stall, "published;");
    eprintln!(
        "stalled client: {received} messages of the {} published ({published} steps × \
         {CHANNELS_4} channels)",
        published * CHANNELS_4
    );
    assert!(published > 800, "{}", report_stall);
    assert!(
        received < published * CHANNELS_4,
        "the client stopped reading, yet it got every message: it was never slow"
    );
    assert_eq!(reported(report_stall, "dropped"), 0, "{}", report_stall);

    let (m_stall, m_base) = (misses(&out_stall, 4), misses(&out_base, 4));
    for (what, out) in [("stalled", &out_stall), ("reading", &out_base)] {
        let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap_or_default();
        for line in summary.lines().filter(|l| l.starts_with("outage")) {
            eprintln!("{what}: {line}");
        }
    }
    eprintln!(
        "deadline misses in 10 s at 100 Hz (4 robots, 4004 commands): {m_stall} with the \
         stalled client, {m_base} with a reading one"
    );
    // Same fleet, same machine, seconds apart: what differs between the runs is load noise, a
    // few misses at most; a server that held up the loop would miss every step.
    assert!(
        m_stall <= m_base + 20,
        "{m_stall} misses with a stalled client against {m_base} with a reading one"
    );
    assert_clean(&prefix, &run_stall);
    assert_clean(&prefix, &run_base);
}

/// A lockstep recording's ROS 2 channels, decoded by mcap-ros2-support from their ros2msg
/// schemas: one nav_msgs/msg/Odometry per robot and step, equal to run.csv.
#[test]
fn run_mcap_odometry_reads_back_with_the_ros2_decoder() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("fgros2");
    let dir = temp_dir("fgros2");
    let s = scenario("ellipse-10s.toml");
    let run = format!("fgros2-{}", std::process::id());
    let out = dir.join("fleet");
    let res = lockstep_fleet(&prefix, &s, &run, &out).wait_output(Duration::from_secs(120));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));
    let dec = Command::new(&py)
        .arg(helper("ros2_check.py"))
        .arg(out.join("run.mcap"))
        .output()
        .expect("ros2_check.py runs");
    assert!(dec.status.success(), "ros2_check.py:\n{}", text(&dec));
    let rec = record(&out);
    let steps = rec.raw.len();
    let mut per_robot = [0usize; 4];
    let stdout = String::from_utf8_lossy(&dec.stdout);
    for line in stdout.lines() {
        let w: Vec<&str> = line.split(' ').collect();
        assert_eq!((w[0], w.len()), ("odom", 12), "{line}");
        let id: usize = w[1]
            .strip_prefix("/robot_")
            .and_then(|r| r.strip_suffix("/odom"))
            .and_then(|i| i.parse().ok())
            .unwrap_or_else(|| panic!("topic {}", w[1]));
        let k = per_robot[id - 1];
        per_robot[id - 1] += 1;
        let row = &rec.raw[k];
        let col = |name: String| row[column(&rec.header, &name)];
        let num = |i: usize| -> f64 { w[i].parse().expect("float") };
        let ns = ns_of(col("t".to_owned()));
        assert_eq!(w[2].parse::<u64>().ok(), Some(ns / 1_000_000_000), "{line}");
        assert_eq!(w[3].parse::<u64>().ok(), Some(ns % 1_000_000_000), "{line}");
        assert_eq!(
            (w[4], w[5]),
            ("world", format!("robot_{id}/base_link").as_str())
        );
        assert_eq!(num(6), col(format!("x_{id}")), "x_{id} at {k}");
        assert_eq!(num(7), col(format!("y_{id}")), "y_{id} at {k}");
        let (sin, cos) = (col(format!("theta_{id}")) / 2.0).sin_cos();
        assert_eq!((num(8), num(9)), (sin, cos), "orientation of {id} at {k}");
        assert_eq!(num(10), col(format!("v_{id}")), "v_{id} at {k}");
        assert_eq!(num(11), col(format!("w_{id}")), "w_{id} at {k}");
    }
    assert_eq!(
        per_robot, [steps; 4],
        "one odometry message per robot and step"
    );
    assert_clean(&prefix, &run);
}
