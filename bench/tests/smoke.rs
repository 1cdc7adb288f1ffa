//! Runs `formation-bench --quick --json` against the release binaries and checks that every
//! config produced a row with finite numbers, the bridged n = 4 rows (and their bridges' hop
//! statistics) included. No wall-clock figure is asserted: CI machines
//! are as noisy as they come.

use std::process::Command;

fn numbers_are_finite(v: &serde_json::Value, path: &str) {
    match v {
        serde_json::Value::Number(n) => {
            let f = n.as_f64().expect("number");
            assert!(f.is_finite(), "{path} = {f}");
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numbers_are_finite(x, &format!("{path}[{i}]"));
            }
        }
        serde_json::Value::Object(o) => {
            for (k, x) in o {
                numbers_are_finite(x, &format!("{path}.{k}"));
            }
        }
        _ => {}
    }
}

#[test]
fn quick_run_has_every_row_and_no_nan() {
    // Always (re)built: a stale formation-agent from an older commit would be benchmarked.
    let dir = formation_tests::bin_dir();
    let out = Command::new(env!("CARGO_BIN_EXE_formation-bench"))
        .args(["--quick", "--json", "--bin-dir"])
        .arg(&dir)
        .output()
        .expect("running formation-bench");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "formation-bench failed:\n{stderr}");
    let stdout = String::from_utf8(out.stdout).expect("utf-8");
    assert!(
        !stdout.contains("NaN") && !stdout.contains("null,\n      \"p"),
        "{stdout}"
    );
    let doc: serde_json::Value = serde_json::from_str(&stdout).expect("JSON report");
    numbers_are_finite(&doc, "report");
    let rows = doc["rows"].as_array().expect("rows");
    let has = |t: &str, mode: &str, wait: &str, n: u64, rate: Option<f64>| {
        rows.iter().any(|r| {
            r["transport"] == t
                && r["mode"] == mode
                && r["wait"] == wait
                && r["n"] == n
                && r["rate_hz"].as_f64() == rate
                && r["steps"].as_u64().is_some_and(|s| s > 0)
        })
    };
    for r in rows {
        // serde_json writes a NaN as null: every latency and rate figure must be a number.
        for k in ["p50", "p90", "p99", "p999", "max"] {
            assert!(r["latency_us"][k].is_number(), "{k} of {r}");
        }
        for k in ["run_cpu_us_per_step", "steps_per_s", "misses"] {
            assert!(r[k].is_number(), "{k} of {r}");
        }
        // Every process of a row but the bridges measures its loop window: the fleet's plant
        // and agents, the baselines' driver and echoes, the in-process step.
        let loop_cpu = r["loop_cpu_us_per_step"].as_f64();
        if r["transport"] == "fleet-bridged" {
            assert!(r["loop_cpu_us_per_step"].is_null(), "loop CPU of {r}");
        } else {
            assert!(loop_cpu.is_some_and(|c| c > 0.0), "loop CPU of {r}");
        }
        // The fleet's plant and agents count their heap allocations: the plant loans its poses
        // and telemetry samples every step; an agent writes its command on its board and, with
        // no other subscriber on `commands`, loans nothing.
        if r["transport"] == "fleet" {
            let plant = r["allocs_per_step_plant"].as_f64();
            assert!(plant.is_some_and(|a| a >= 1.0), "plant allocations of {r}");
            let agent = r["allocs_per_step_agent"].as_f64();
            assert!(agent.is_some_and(|a| a < 0.5), "agent allocations of {r}");
        }
    }
    let mut missing = Vec::new();
    // Every loop but the in-process step, which has no real-time rows.
    let loops = [
        "fleet",
        "bare-iox2",
        "iox2-gate",
        "iox2-board",
        "uds",
        "futex-limit",
    ];
    for n in [1, 4, 16] {
        for t in std::iter::once("in-process").chain(loops) {
            if !has(t, "lockstep", "block", n, None) {
                missing.push(format!("{t} lockstep n={n}"));
            }
        }
    }
    for t in ["fleet", "bare-iox2"] {
        if !has(t, "lockstep", "spin", 1, None) || !has(t, "realtime", "spin", 1, Some(1000.0)) {
            missing.push(format!("{t} spin n=1"));
        }
    }
    for rate in [100.0, 1000.0] {
        for n in [1, 4] {
            for t in loops {
                if !has(t, "realtime", "block", n, Some(rate)) {
                    missing.push(format!("{t} realtime {rate} Hz n={n}"));
                }
            }
        }
    }
    // n = 4 with agents 3 and 4 behind two formation-bridge processes, next to the local row.
    for rate in [None, Some(100.0), Some(1000.0)] {
        let mode = if rate.is_some() {
            "realtime"
        } else {
            "lockstep"
        };
        if !has("fleet-bridged", mode, "block", 4, rate) {
            missing.push(format!("fleet-bridged {mode} {rate:?} n=4"));
        }
    }
    // Every blocking row but in-process is compared with the futex limit of its loop.
    for r in rows
        .iter()
        .filter(|r| r["wait"] == "block" && r["transport"] != "in-process")
    {
        assert!(r["vs_limit"].is_number(), "vs_limit of {r}");
        assert!(r["run_cpu_vs_limit"].is_number(), "run_cpu_vs_limit of {r}");
        if r["transport"] != "fleet-bridged" {
            assert!(
                r["loop_cpu_vs_limit"].is_number(),
                "loop_cpu_vs_limit of {r}"
            );
        }
    }
    // The CPU goal is judged on the loop windows at every n of the fleet's lockstep rows.
    let goals = doc["goals"].as_array().expect("goals");
    for n in [4, 16] {
        let g = goals
            .iter()
            .find(|g| {
                g["goal"]
                    .as_str()
                    .is_some_and(|t| t.starts_with(&format!("n = {n}: fleet loop CPU/step")))
            })
            .unwrap_or_else(|| panic!("no loop CPU goal for n = {n}: {goals:?}"));
        assert_ne!(g["verdict"], "not measured", "{g}");
    }
    for r in rows.iter().filter(|r| r["transport"] == "fleet-bridged") {
        assert!(r["vs_local"].is_number(), "vs_local of {r}");
        let b = &r["bridge"];
        assert_eq!(b["remote_agents"], serde_json::json!([3, 4]), "{r}");
        // Counts, not timings: both directions went through the bridges and were timed.
        for dir in ["poses", "commands"] {
            assert!(
                b[dir]["imported"].as_u64().is_some_and(|c| c > 0),
                "{dir} of {r}"
            );
            for k in ["p50", "p99"] {
                assert!(b[dir]["hop_us"][k].is_number(), "{dir} {k} of {r}");
            }
            assert!(
                b[dir]["hop_us"]["count"].as_u64().is_some_and(|c| c > 0),
                "{dir} hop count of {r}"
            );
        }
    }
    for r in rows.iter().filter(|r| r["transport"] != "fleet-bridged") {
        assert!(r["bridge"].is_null(), "bridge stats on a local row: {r}");
    }
    assert!(missing.is_empty(), "rows missing: {missing:?}\n{stdout}");
    assert!(!doc["goals"].as_array().expect("goals").is_empty());
    assert!(doc["machine"]["cpus"].as_u64().is_some_and(|c| c > 0));
}

/// SIGTERM (what `timeout` sends) mid-run: the bench stops its fleet, removes every iceoryx2
/// file of its configs and its temporary folder, reports the interruption and exits with 130.
/// Before, the default action killed the bench alone and its config's files stayed in
/// /dev/shm.
#[test]
fn sigterm_stops_the_bench_and_leaves_nothing_behind() {
    use formation_tests::{iox2_files, processes_mentioning, Proc};
    use std::time::{Duration, Instant};
    let dir = formation_tests::bin_dir();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_formation-bench"));
    // A lockstep fleet far longer than the test: only the signal ends it.
    cmd.args([
        "--ns",
        "4",
        "--only",
        "fleet lockstep",
        "--no-bridged",
        "--no-spin",
        "--lockstep-steps",
        "100000000",
        "--bin-dir",
    ])
    .arg(&dir);
    let bench = Proc::spawn("formation-bench", &mut cmd);
    // Its configs' prefixes (main.rs, run_config): fbench<pid>_<config>_.
    let prefix = format!("fbench{}_", bench.pid());
    let tmp = std::env::temp_dir().join(format!("formation-bench-{}", bench.pid()));
    let end = Instant::now() + Duration::from_secs(60);
    // Running: the fleet's processes are up and have their iceoryx2 files.
    while processes_mentioning(&prefix).len() < 5 || iox2_files(&prefix).is_empty() {
        assert!(
            Instant::now() < end,
            "the fleet did not start within 60 s: {:?}",
            processes_mentioning(&prefix)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(500));
    bench.signal(15);
    let out = bench.wait_output(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(130),
        "exit status; stderr:\n{stderr}"
    );
    assert!(
        stderr.contains("interrupted after 0 of 1 configs"),
        "no interruption report; stderr:\n{stderr}"
    );
    let left = processes_mentioning(&prefix);
    assert!(left.is_empty(), "processes left running: {left:#?}");
    let files = iox2_files(&prefix);
    assert!(files.is_empty(), "iceoryx2 files left: {files:#?}");
    assert!(!tmp.exists(), "{} left behind", tmp.display());
}

/// `--rounds 2`: every config runs once per round, each round's rows are listed in config
/// order, the ratios compare rows of the same round, and a ratio goal is judged on the median
/// of its rounds. Nothing about the figures themselves is asserted.
#[test]
fn rounds_repeat_every_config_and_compare_within_a_round() {
    let dir = formation_tests::bin_dir();
    let out = Command::new(env!("CARGO_BIN_EXE_formation-bench"))
        .args([
            "--ns",
            "4",
            "--only",
            "lockstep",
            "--no-bridged",
            "--no-spin",
            "--lockstep-steps",
            "100",
            "--rounds",
            "2",
            "--json",
            "--bin-dir",
        ])
        .arg(&dir)
        .output()
        .expect("running formation-bench");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "formation-bench failed:\n{stderr}");
    // The second round runs its configs in reverse order.
    let started: Vec<&str> = stderr
        .lines()
        .filter_map(|l| l.split_once("] ").map(|(_, label)| label))
        .filter(|l| l.contains("(round "))
        .collect();
    assert_eq!(started.len(), 14, "{stderr}");
    let first = started[0].replace("(round 1 of 2)", "");
    assert_eq!(started[13].replace("(round 2 of 2)", ""), first, "{stderr}");
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    let rows = doc["rows"].as_array().expect("rows");
    let of_round =
        |k: u64| -> Vec<&serde_json::Value> { rows.iter().filter(|r| r["round"] == k).collect() };
    let (r1, r2) = (of_round(1), of_round(2));
    assert_eq!(r1.len(), 7);
    let transports = |rs: &[&serde_json::Value]| -> Vec<String> {
        rs.iter().map(|r| r["transport"].to_string()).collect()
    };
    assert_eq!(
        transports(&r1),
        transports(&r2),
        "both rounds in config order"
    );
    let mut p50_ratios = Vec::new();
    for rs in [&r1, &r2] {
        let p50 = |t: &str| {
            rs.iter()
                .find(|r| r["transport"] == t)
                .and_then(|r| r["latency_us"]["p50"].as_f64())
                .expect("p50")
        };
        let fleet = rs
            .iter()
            .find(|r| r["transport"] == "fleet")
            .expect("fleet");
        let ratio = fleet["vs_limit"].as_f64().expect("vs_limit");
        let expected = p50("fleet") / p50("futex-limit");
        assert!((ratio - expected).abs() <= 1e-9 * expected, "{fleet}");
        p50_ratios.push(ratio);
    }
    let goal = doc["goals"]
        .as_array()
        .expect("goals")
        .iter()
        .find(|g| {
            g["goal"]
                .as_str()
                .is_some_and(|s| s.contains("futex-limit p50"))
        })
        .expect("the p50 goal");
    let median = (p50_ratios[0] + p50_ratios[1]) / 2.0;
    let value = goal["value"].as_f64().expect("value");
    assert!((value - median).abs() <= 1e-9 * median, "{goal}");
    assert!(
        goal["measured"]
            .as_str()
            .is_some_and(|m| m.starts_with("median ") && m.contains("of 2 rounds")),
        "{goal}"
    );
}

/// One n = 4 lockstep fleet config of 100 steps with `--keep-logs keep`.
fn bench_keeping_logs(keep: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_formation-bench"))
        .args([
            "--ns",
            "4",
            "--only",
            "fleet lockstep block n=4",
            "--no-bridged",
            "--no-spin",
            "--lockstep-steps",
            "100",
            "--keep-logs",
        ])
        .arg(keep)
        .arg("--bin-dir")
        .arg(formation_tests::bin_dir())
        .output()
        .expect("running formation-bench")
}

#[test]
fn keep_logs_keeps_each_configs_logs_and_stats_after_it_ran() {
    let keep = formation_tests::temp_dir("bench_keep_logs");
    let out = bench_keeping_logs(&keep);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "formation-bench failed:\n{stderr}");
    let read = |name: &str| {
        std::fs::read_to_string(keep.join(name))
            .unwrap_or_else(|e| panic!("{name} kept in {}: {e}", keep.display()))
    };
    let plant: serde_json::Value = serde_json::from_str(&read("cfg0.json")).expect("plant JSON");
    assert_eq!(plant["n"], 4, "{plant}");
    for i in 0..4 {
        let agent: serde_json::Value =
            serde_json::from_str(&read(&format!("cfg0-agent{i}.json"))).expect("agent JSON");
        assert_eq!(agent["id"], i + 1, "{agent}");
        assert!(agent["steps"].as_u64().is_some_and(|s| s > 0), "{agent}");
        read(&format!("cfg0-agent{i}.log"));
    }
    read("cfg0-plant.log");
    assert!(
        read("cfg0.toml").contains("[[agents]]"),
        "the scenario kept"
    );
    let _ = std::fs::remove_dir_all(&keep);

    // A folder that cannot be made fails at once, naming the option, before any config runs.
    let file = formation_tests::temp_dir("bench_keep_logs_bad").join("a-file");
    std::fs::write(&file, "").expect("write");
    let out = bench_keeping_logs(&file.join("sub"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("--keep-logs"),
        "names the option:\n{stderr}"
    );
    assert!(!stderr.contains("[1/"), "ran a config first:\n{stderr}");
    let _ = std::fs::remove_dir_all(file.parent().expect("parent"));
}
