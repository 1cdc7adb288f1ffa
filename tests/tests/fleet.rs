//! The fleet as users run it: launch.sh starting real plant, agent and monitor processes.

use std::time::{Duration, Instant};

use formation::record::errors::{max_formation_error, max_tracking_error};
use formation_tests::*;

/// Asserts the run left no process and no iceoryx2 file behind.
fn assert_clean(prefix: &str, run: &str) {
    let procs = processes_mentioning(run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

#[test]
fn lockstep_fleet_records_the_in_process_run_byte_for_byte() {
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("lockstep");
    let dir = temp_dir("lockstep");
    let s = scenario("paper-ellipse.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let run = format!("lockstep-{}", std::process::id());
    let out = dir.join("fleet");
    let got = lockstep_fleet_csv(&prefix, &s, &run, &out);
    assert_eq!(got.len(), expected.len(), "run.csv sizes differ");
    assert!(got == expected, "run.csv differs from the in-process run");
    for f in ["paths.png", "errors.png", "run.mcap", "summary.txt"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    assert_clean(&prefix, &run);
}

#[test]
fn real_time_fleet_at_100_hz_stays_within_a_millimetre_of_the_in_process_run() {
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("realtime");
    let dir = temp_dir("realtime");
    let s = scenario("ellipse-10s.toml");
    in_process_csv(&s, &dir.join("in-process"));
    let run = format!("realtime-{}", std::process::id());
    let out = dir.join("fleet");
    let fleet = Proc::spawn(
        "launch.sh (real time)",
        launch(&prefix, &[s.to_str().expect("utf-8 path"), "--run", &run])
            .arg("--out")
            .arg(&out),
    );
    let res = fleet.wait_output(Duration::from_secs(120));
    let log = text(&res);
    assert!(res.status.success(), "launch.sh failed:\n{log}");
    assert!(
        log.contains("deadline misses:"),
        "the plant reports its deadline misses:\n{log}"
    );

    let (h_ip, ip) = read_run(&dir.join("in-process").join("run.csv"));
    let (h_rt, rt) = read_run(&out.join("run.csv"));
    assert_eq!(ip.len(), rt.len(), "one row per step in both runs");
    assert!(
        h_rt.starts_with(&h_ip),
        "the fleet's columns extend the in-process schema"
    );
    assert!(
        h_rt.iter().any(|c| c.starts_with("missed_")),
        "deadline-miss columns"
    );
    let misses: f64 = (1..=4)
        .map(|i| column(&h_rt, &format!("missed_{i}")))
        .map(|c| rt.iter().map(|r| r[c]).sum::<f64>())
        .sum();
    eprintln!("deadline misses in 10 s at 100 Hz: {misses}");
    let t = column(&h_ip, "t");
    let mut worst: f64 = 0.0;
    for (a, b) in ip.iter().zip(&rt).filter(|(a, _)| a[t] < 6.0) {
        for i in 1..=4 {
            let (x, y) = (
                column(&h_ip, &format!("x_{i}")),
                column(&h_ip, &format!("y_{i}")),
            );
            worst = worst.max((a[x] - b[x]).hypot(a[y] - b[y]));
        }
    }
    assert!(
        worst < 1e-3,
        "real-time poses drift {worst} m from the in-process run before 6 s"
    );
    assert_clean(&prefix, &run);
}

#[test]
fn perturb_moves_a_robot_of_a_running_fleet_and_the_formation_recovers() {
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("perturb");
    let dir = temp_dir("perturb");
    let s = scenario("ellipse-perturb.toml");
    let run = format!("perturb-{}", std::process::id());
    let out = dir.join("fleet");
    let fleet = Proc::spawn(
        "launch.sh (perturb)",
        launch(&prefix, &[s.to_str().expect("utf-8 path"), "--run", &run])
            .arg("--out")
            .arg(&out),
    );
    // Pushed once the recorder has written 2 s of the run: on a loaded machine the fleet may
    // take seconds to start, so a fixed sleep could push it at t = 0.7 s.
    let partial = out.join("run.csv.partial");
    let started = Instant::now();
    while std::fs::read_to_string(&partial).map_or(0, |s| s.lines().count()) < 201 {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the recorder wrote no 2 s of the run within 60 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let poke = std::process::Command::new(bin("formation-monitor"))
        .args(["perturb", "--run", &run, "--agent", "2", "--by", "0,0.12"])
        .env("FORMATION_PREFIX", &prefix)
        .output()
        .expect("formation-monitor perturb runs");
    assert!(poke.status.success(), "perturb failed:\n{}", text(&poke));
    let res = fleet.wait_output(Duration::from_secs(120));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));

    let (h, rows) = read_run(&out.join("run.csv"));
    let y2 = column(&h, "y_2");
    let t = column(&h, "t");
    let jump = rows
        .windows(2)
        .position(|w| (w[1][y2] - w[0][y2]).abs() > 0.1)
        .expect("robot 2 jumped by the requested 0.12 m");
    let t_jump = rows[jump + 1][t];
    assert!((2.0..10.0).contains(&t_jump), "the jump came at {t_jump} s");
    let rows = formation::record::csv::rows_from_csv(&h, &rows).expect("rows");
    let after = &rows[jump + 1];
    assert!(max_tracking_error(after) > 0.1);
    let last = rows.last().expect("rows");
    let delta = max_formation_error(last);
    assert!(
        delta < 5e-3,
        "formation error {delta} m at the end: not recovered"
    );
    assert_clean(&prefix, &run);
}

#[test]
fn sigint_stops_launch_sh_and_leaves_nothing_behind() {
    watchdog(Duration::from_secs(120));
    let prefix = unique_prefix("sigint");
    let dir = temp_dir("sigint");
    let s = scenario("paper-ellipse.toml");
    let run = format!("sigint-{}", std::process::id());
    let fleet = Proc::spawn(
        "launch.sh (SIGINT)",
        launch(&prefix, &[s.to_str().expect("utf-8 path"), "--run", &run])
            .arg("--out")
            .arg(dir.join("fleet")),
    );
    std::thread::sleep(Duration::from_secs(4));
    assert!(
        !processes_mentioning(&run).is_empty(),
        "the fleet is running"
    );
    fleet.signal(2);
    let res = fleet.wait_output(Duration::from_secs(30));
    assert!(
        !res.status.success(),
        "an interrupted launch.sh reports it in its status"
    );
    assert!(
        text(&res).contains("interrupted"),
        "says it was interrupted:\n{}",
        text(&res)
    );
    assert_clean(&prefix, &run);
}

#[test]
fn two_fleets_of_one_scenario_run_side_by_side_without_crosstalk() {
    watchdog(Duration::from_secs(240));
    // One prefix for both, like two users' default launches: only the run names differ.
    let prefix = unique_prefix("side");
    let dir = temp_dir("side");
    let s = scenario("paper-ellipse.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let fleets: Vec<(String, Proc)> = ["a", "b"]
        .iter()
        .map(|tag| {
            let run = format!("side-{tag}-{}", std::process::id());
            let p = Proc::spawn(
                &format!("fleet {tag}"),
                launch(
                    &prefix,
                    &[s.to_str().expect("utf-8 path"), "--lockstep", "--run", &run],
                )
                .arg("--out")
                .arg(dir.join(tag)),
            );
            (run, p)
        })
        .collect();
    let mut runs = Vec::new();
    for (run, p) in fleets {
        let res = p.wait_output(Duration::from_secs(180));
        let log = text(&res);
        assert!(res.status.success(), "{run} failed:\n{log}");
        assert!(
            !log.contains("rejected samples"),
            "{run} saw foreign samples:\n{log}"
        );
        runs.push(run);
    }
    for tag in ["a", "b"] {
        let got = std::fs::read(dir.join(tag).join("run.csv")).expect("run.csv");
        assert!(
            got == expected,
            "fleet {tag}'s run.csv differs from the in-process run"
        );
    }
    for run in &runs {
        assert!(processes_mentioning(run).is_empty());
    }
    assert!(remove_prefix_files(&prefix).is_empty());
}

#[test]
fn a_fleet_of_64_robot_processes_starts_and_matches_the_in_process_run() {
    watchdog(Duration::from_secs(300));
    let prefix = unique_prefix("fleet64");
    let dir = temp_dir("fleet64");
    let s = scenario("fleet-64.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let run = format!("fleet64-{}", std::process::id());
    let out = dir.join("fleet");
    let res = lockstep_fleet(&prefix, &s, &run, &out).wait_output(Duration::from_secs(240));
    let log = text(&res);
    assert!(res.status.success(), "launch.sh failed:\n{log}");
    let got = std::fs::read(out.join("run.csv")).expect("the fleet wrote run.csv");
    assert!(
        got == expected,
        "run.csv of the 64-robot fleet differs from the in-process run"
    );
    // The plant read the fan-in twice, once to decide to sleep and once to choose where: an
    // arrival between the two sent it to the commands listener, which no agent on the gate
    // notifies, with that robot's command on its board. At n = 64 that cost 1 step in 30-100 a
    // 1-7 ms slice (p99 7-8 ms); 201 steps here met it every time.
    assert!(
        !log.contains("lay unread on their boards"),
        "the plant slept on the listener with a command on a board:\n{log}"
    );
    assert_clean(&prefix, &run);
}

/// The agents take their peers' reference positions from the plant's rows on the step gate
/// (every step but the first, whose rows the plant writes only after releasing it), and the
/// run is still the in-process run byte for byte: the rows hold the very bits an agent
/// would compute.
#[test]
fn agents_take_their_peers_positions_from_the_plant_and_the_run_is_unchanged() {
    watchdog(Duration::from_secs(240));
    let dir = temp_dir("peer-rows");
    let s = scenario("paper-ellipse.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let fleet = Fleet::start(
        "peer-rows",
        "paper-ellipse.toml",
        &["--lockstep", "--only", "plant,monitor"],
    );
    let stats: Vec<_> = (1..=4)
        .map(|i| dir.join(format!("agent-{i}.json")))
        .collect();
    let agents: Vec<Proc> = stats
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let f = f.to_str().expect("utf-8 path");
            // Agent 4 polls as long as it is told, the others as long as the plant asks.
            match i + 1 {
                4 => fleet.agent(4, &["--stats-json", f, "--yield-poll-us", "0"]),
                id => fleet.agent(id, &["--stats-json", f]),
            }
        })
        .collect();
    // The agents first: they end with the plant's run, and `finish` wants no process left.
    for a in agents {
        let a = a.wait_output(Duration::from_secs(180));
        assert!(a.status.success(), "an agent failed:\n{}", text(&a));
    }
    // `finish` asserts that no process and no iceoryx2 file of the fleet is left.
    let (res, log, out) = fleet.finish(Duration::from_secs(60));
    assert!(res.status.success(), "launch.sh failed:\n{log}");
    let got = std::fs::read(out.join("run.csv")).expect("the fleet wrote run.csv");
    assert!(got == expected, "run.csv differs from the in-process run");
    for f in &stats {
        let json = std::fs::read_to_string(f).expect("agent stats written");
        let st: formation::stats::AgentStats = serde_json::from_str(&json).expect("agent stats");
        assert_eq!(
            (st.peer_rows_shared, st.peer_rows_computed),
            (6000, 1),
            "{}: steps 1..=6000 from the plant's rows, step 0 computed",
            f.display()
        );
        // The agent writes its command on its board and, with no other subscriber on
        // `commands`, loans no sample (iceoryx2 0.10 allocates one block per loan): its step
        // allocates nothing. What it allocates comes once, in step 0 (the poses' sender looked
        // up in the node directory, the membership log): 7-93 here, more when other fleets'
        // nodes are in the directory. An allocation in every step would add 6 001.
        let (steps, allocs) = (st.window.steps, st.window.loop_allocations);
        let allocs = allocs.expect("formation-agent counts its heap allocations");
        eprintln!(
            "measured: {}: {allocs} heap allocations in {steps} steps",
            f.display()
        );
        assert!(st.on_board, "{}: not on its command board", f.display());
        // A lockstep plant of 4 robots asks for 20 µs (formation-plant --agent-yield-poll-us).
        let poll = if st.window.id == 4 { 0 } else { 20 };
        assert_eq!(st.yield_poll_us, poll, "{}: gate poll", f.display());
        assert_eq!(st.command_samples, 0, "{}: command samples", f.display());
        assert!(
            allocs < steps / 10,
            "{}: {allocs} heap allocations in {steps} steps, expected none per step and a few \
             once",
            f.display()
        );
    }
}

/// Agents on a plant's host write their commands on their command boards and the plant takes
/// every one there; with a subscriber on `commands` besides the plant (a client), each agent
/// also publishes every command as a sample, the client gets them, and the plant does not
/// count those copies as second commands. The run is the in-process run byte for byte.
#[test]
fn commands_go_on_the_boards_and_a_commands_client_still_gets_every_step() {
    watchdog(Duration::from_secs(240));
    let prefix = unique_prefix("boards");
    let dir = temp_dir("boards");
    let s = scenario("paper-ellipse.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let run = format!("boards-{}", std::process::id());
    let loaded = formation::app::load(&s).expect("the scenario loads");
    let spec = formation::app::fleet_spec(&loaded, Some(&run), Some(&prefix)).expect("spec");
    let n = spec.n as usize;
    let last_step = 6000;
    for with_client in [false, true] {
        let out = dir.join(format!("client-{with_client}"));
        std::fs::create_dir_all(&out).expect("out dir");
        // Subscribed before any agent exists, so every command is published.
        let mut client = with_client.then(|| {
            formation::ipc::MonitorPorts::create_reading(
                &spec,
                formation::ipc::Reads {
                    poses: false,
                    commands: true,
                },
            )
            .expect("the client subscribes to commands")
        });
        let stats = |who: &str| out.join(format!("{who}.json"));
        let spawn = |name: &str, program: &str, args: &[&str]| {
            let mut cmd = std::process::Command::new(bin(program));
            cmd.args(["--scenario", s.to_str().expect("utf-8"), "--run", &run])
                .args(args)
                .env("FORMATION_PREFIX", &prefix)
                .env("IOX2_LOG_LEVEL", "Error");
            Proc::spawn(name, &mut cmd)
        };
        let recorder = {
            let mut cmd = std::process::Command::new(bin("formation-monitor"));
            cmd.args([
                "record",
                "--scenario",
                s.to_str().expect("utf-8"),
                "--run",
                &run,
            ])
            .args(["--lockstep", "--out"])
            .arg(&out)
            .env("FORMATION_PREFIX", &prefix)
            .env("IOX2_LOG_LEVEL", "Error");
            Proc::spawn("recorder", &mut cmd)
        };
        let agents: Vec<Proc> = (1..=n)
            .map(|i| {
                let f = stats(&format!("agent-{i}"));
                let args = [
                    "--id",
                    &i.to_string(),
                    "--stats-json",
                    f.to_str().expect("utf-8"),
                ];
                spawn(&format!("agent {i}"), "formation-agent", &args)
            })
            .collect();
        let plant_stats = stats("plant");
        let plant = spawn(
            "plant",
            "formation-plant",
            &[
                "--lockstep",
                "--wait-recorder",
                "--stats-json",
                plant_stats.to_str().expect("utf-8"),
            ],
        );
        // The client drains while the fleet runs: its buffer keeps only the newest commands.
        let mut newest = vec![None::<u64>; n];
        let mut received = 0u64;
        let mut drain = |client: &mut Option<formation::ipc::MonitorPorts>| {
            let Some(c) = client else { return };
            while let Some(cmd) = c.try_recv_command().expect("the client reads commands") {
                assert!(cmd.v.is_finite() && cmd.w.is_finite(), "{cmd:?}");
                let slot = &mut newest[cmd.agent_id as usize];
                *slot = Some(slot.map_or(cmd.k, |k: u64| k.max(cmd.k)));
                received += 1;
            }
        };
        let started = Instant::now();
        while !processes_mentioning(&run).is_empty() && started.elapsed() < Duration::from_secs(150)
        {
            drain(&mut client);
            std::thread::sleep(Duration::from_millis(2));
        }
        let plant = plant.wait_output(Duration::from_secs(30));
        let log = text(&plant);
        assert!(plant.status.success(), "the plant failed:\n{log}");
        for a in agents {
            let a = a.wait_output(Duration::from_secs(30));
            assert!(a.status.success(), "an agent failed:\n{}", text(&a));
        }
        let rec = recorder.wait_output(Duration::from_secs(30));
        assert!(rec.status.success(), "the recorder failed:\n{}", text(&rec));
        drain(&mut client);
        drop(client);
        let got = std::fs::read(out.join("run.csv")).expect("the recorder wrote run.csv");
        assert!(got == expected, "run.csv differs from the in-process run");
        let plant: formation::stats::LoopStats =
            serde_json::from_str(&std::fs::read_to_string(&plant_stats).expect("plant stats"))
                .expect("plant stats parse");
        let steps = last_step + 1;
        eprintln!(
            "measured (client {with_client}): plant took {:?} commands from boards in {} steps; \
             the client received {received}",
            plant.board_commands, plant.steps
        );
        assert_eq!(plant.board_commands, Some(steps * n as u64), "{log}");
        assert_eq!(plant.unread_arrivals, Some(0), "{log}");
        for bad in ["duplicate", "arrived during step", "not from robot"] {
            assert!(
                !log.contains(bad),
                "the plant refused a command ({bad}):\n{log}"
            );
        }
        for i in 1..=n {
            let st: formation::stats::AgentStats = serde_json::from_str(
                &std::fs::read_to_string(stats(&format!("agent-{i}"))).expect("agent stats"),
            )
            .expect("agent stats parse");
            assert!(st.on_board, "agent {i} is not on its board");
            let samples = if with_client { steps } else { 0 };
            assert_eq!(st.command_samples, samples, "agent {i}'s command samples");
            let allocs = st.window.loop_allocations.expect("counted");
            if !with_client {
                // No loan: the step allocates nothing; step 0 a few (see the peer-rows test).
                assert!(
                    allocs < steps / 10,
                    "agent {i}: {allocs} allocations in {steps} steps"
                );
            }
        }
        if with_client {
            assert!(received > 0, "the client received no command");
            assert!(
                newest.iter().all(|k| *k == Some(last_step)),
                "the client's newest commands per robot: {newest:?}"
            );
        }
    }
    assert_clean(&prefix, &run);
}
