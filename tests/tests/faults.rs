//! Faults injected into real fleet processes: SIGKILL and SIGSTOP of an agent, the monitor's
//! and the plant's death, SIGKILL of everything (20 times), intruders, bad samples, overload,
//! and a process of another user.
//!
//! The fleets run one at a time ([`serial`]): on a loaded two-core machine, parallel real-time
//! fleets would only measure each other. Every figure printed as "measured:" is what
//! docs/faults.md reports; none is asserted, since wall-clock figures depend on the machine.

use std::process::Command;
use std::time::{Duration, Instant};

use formation::ipc::{probe, Injector};
use formation::msg::{CommandMsg, PerturbMsg, PoseStateEntry};
use formation::record::errors::max_formation_error;
use formation_tests::*;

const SCENARIO: &str = "faults-20s.toml";
/// Steps of faults-20s.toml: 20 s at h = 0.01, k = 0..=2000.
const STEPS: usize = 2000;

/// launch.sh's longest run here: a 20 s fleet, on a loaded machine.
const FINISH: Duration = Duration::from_secs(180);

fn every_step_recorded_and_finite(rec: &Record) {
    assert_eq!(rec.raw.len(), STEPS + 1, "run.csv keeps every step");
    for (k, r) in rec.raw.iter().enumerate() {
        assert!(
            r.iter().all(|v| v.is_finite()),
            "step {k} has a non-finite value"
        );
    }
}

#[test]
fn an_agent_killed_with_sigkill_is_held_then_stopped_and_rejoins_when_restarted() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("kill", SCENARIO, &[]);
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(3));
    let victim = fleet.pid("formation-agent", " --id 2 ");
    let k_kill = fleet.step();
    signal(victim, "-KILL");
    std::thread::sleep(Duration::from_secs(3));
    let k_restart = fleet.step();
    let t_restart = Instant::now();
    let again = fleet.agent(2, &[]);
    let again = again.wait_output(Duration::from_secs(120));
    let rejoin_wall = t_restart.elapsed();
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(
        again.status.success(),
        "the restarted agent 2 ran to the end:\n{}",
        text(&again)
    );
    assert!(
        !out.status.success(),
        "launch.sh reports the killed agent in its status"
    );
    assert!(
        log.contains("agent 2 (pid") && log.contains("killed by SIGKILL"),
        "launch.sh names the killed agent:\n{log}"
    );
    assert!(
        log.contains("stopped after 10 consecutive deadline misses"),
        "the plant stops robot 2:\n{log}"
    );
    // Said by the plant's doctor thread, off the loop (plant/src/doctor.rs).
    assert!(
        log.contains("robot 2's controller process is dead"),
        "the plant tells a dead controller from a silent one:\n{log}"
    );
    assert!(
        log.contains("robot 2's controller is back"),
        "the plant sees agent 2 rejoin:\n{log}"
    );
    // The restarted agent takes its command board's writer (the dead one's was cleaned when
    // its node was created), and the plant logs each new writer it trusts.
    let writers = log
        .lines()
        .filter(|l| l.contains("robot 2's commands come from its board"))
        .count();
    assert_eq!(
        writers, 2,
        "the plant takes robot 2's commands from the board of both agent 2 processes:\n{log}"
    );

    let rec = record(&dir);
    every_step_recorded_and_finite(&rec);
    let (first, last) = rec.outage(2, k_kill as usize);
    eprintln!(
        "measured: SIGKILL at step ~{k_kill}, first miss at step {first} (+{}), \
         stopped from step {} on, restarted at step ~{k_restart}, commands again from step {} \
         (+{} after the restart, {:.2} s wall clock for the restarted agent's whole run)",
        first as i64 - k_kill as i64,
        first + 10,
        last + 1,
        (last + 1) as i64 - k_restart as i64,
        rejoin_wall.as_secs_f64()
    );
    assert!(last + 1 < STEPS, "agent 2 answered again before the end");
    // Robot 2 stands still while stopped: its pose does not change.
    let (x2, y2) = (column(&rec.header, "x_2"), column(&rec.header, "y_2"));
    for k in (first + 12)..last {
        let (a, b) = (&rec.raw[k], &rec.raw[k + 1]);
        assert_eq!(
            (a[x2], a[y2]),
            (b[x2], b[y2]),
            "robot 2 moved at step {k} while stopped"
        );
    }
    for robot in [1, 3, 4] {
        let misses = rec.missed(robot).iter().filter(|&&m| m).count();
        assert!(misses < STEPS / 20, "robot {robot} missed {misses} steps");
    }
    let peak = rec.rows[first..=last]
        .iter()
        .map(max_formation_error)
        .fold(0.0, f64::max);
    let end = max_formation_error(rec.rows.last().expect("rows"));
    let others = rec.rows[first..=last]
        .iter()
        .map(|r| formation_error_among(r, &[1, 3, 4]))
        .fold(0.0, f64::max);
    eprintln!(
        "measured: formation error peak {peak:.4} m during the outage, {end:.4} m at the end; \
         among robots 1, 3, 4 during the outage at most {others:.4} m"
    );
    assert!(
        end < peak / 4.0 && end < 0.02,
        "formation recovers: {end} m at the end vs {peak} m peak"
    );
    let summary = std::fs::read_to_string(dir.join("summary.txt")).expect("summary.txt");
    assert!(
        summary.contains(&format!("outage: robot 2 missed steps {first}..={last}")),
        "the summary lists the outage:\n{summary}"
    );
}

#[test]
fn an_agent_stopped_with_sigstop_is_held_then_stopped_and_recovers_on_sigcont() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("stop", SCENARIO, &[]);
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(3));
    let victim = fleet.pid("formation-agent", " --id 3 ");
    let k_stop = fleet.step();
    signal(victim, "-STOP");
    std::thread::sleep(Duration::from_secs(3));
    let k_cont = fleet.step();
    signal(victim, "-CONT");
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(out.status.success(), "nothing died:\n{log}");
    assert!(
        log.contains("robot 3 stopped after 10 consecutive deadline misses")
            && log.contains("robot 3's controller is back"),
        "the plant stops robot 3 and sees it back:\n{log}"
    );
    assert!(
        log.contains("robot 3's controller process is alive but silent"),
        "the plant tells a stopped controller from a dead one:\n{log}"
    );
    let rec = record(&dir);
    every_step_recorded_and_finite(&rec);
    let (first, last) = rec.outage(3, k_stop as usize);
    eprintln!(
        "measured: SIGSTOP at step ~{k_stop}, first miss at step {first} (+{}), SIGCONT at \
         step ~{k_cont}, commands again from step {} (+{})",
        first as i64 - k_stop as i64,
        last + 1,
        (last + 1) as i64 - k_cont as i64
    );
    let end = max_formation_error(rec.rows.last().expect("rows"));
    assert!(end < 0.02, "formation recovers: {end} m at the end");
    let summary = std::fs::read_to_string(dir.join("summary.txt")).expect("summary.txt");
    assert!(summary.contains("outage: robot 3"), "{summary}");
}

#[test]
fn the_monitor_dying_does_not_disturb_the_loop_and_a_new_one_attaches() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("monitor", SCENARIO, &[]);
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(2));
    signal(fleet.pid("formation-monitor", " record "), "-KILL");
    std::thread::sleep(Duration::from_secs(2));
    let k_attach = fleet.step();
    let mut cmd = Command::new(bin("formation-monitor"));
    cmd.arg("watch")
        .arg("--scenario")
        .arg(&fleet.scenario)
        .args(["--run", &fleet.run, "--hz", "1"])
        .env("FORMATION_PREFIX", &fleet.prefix);
    let watch = Proc::spawn("formation-monitor watch", &mut cmd);
    let watched = watch.wait_output(Duration::from_secs(120));
    let (out, log, _) = fleet.finish(FINISH);
    assert!(
        log.contains("monitor (pid") && log.contains("the fleet goes on"),
        "launch.sh reports the dead recorder and goes on:\n{log}"
    );
    assert!(!out.status.success(), "and says so in its status");
    assert!(
        log.contains(&format!("ran {} of {} steps", STEPS + 1, STEPS + 1)),
        "the plant ran to the end:\n{log}"
    );
    let w = text(&watched);
    assert!(watched.status.success(), "watch:\n{w}");
    assert!(
        w.contains("the fleet finished its run"),
        "the new monitor (attached at step ~{k_attach}) follows the fleet to its end:\n{w}"
    );
    let misses = log
        .lines()
        .find(|l| l.contains("deadline misses:"))
        .unwrap_or("(no line)");
    eprintln!("measured: plant with its recorder SIGKILLed at ~2 s: {misses}");
}

#[test]
fn agents_notice_a_dead_plant_and_launch_sh_reports_it() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    // Agents and plant by hand: launch.sh would stop the agents before they notice.
    let prefix = unique_prefix("plantdies");
    let run = format!("plantdies-{}", std::process::id());
    let s = scenario(SCENARIO);
    let agents: Vec<Proc> = (1..=4)
        .map(|i| {
            let mut cmd = Command::new(bin("formation-agent"));
            cmd.arg("--scenario")
                .arg(&s)
                .args([
                    "--id",
                    &i.to_string(),
                    "--run",
                    &run,
                    "--plant-timeout",
                    "2",
                ])
                .env("FORMATION_PREFIX", &prefix);
            Proc::spawn(&format!("agent {i}"), &mut cmd)
        })
        .collect();
    let mut cmd = Command::new(bin("formation-plant"));
    cmd.arg("--scenario")
        .arg(&s)
        .args(["--run", &run])
        .env("FORMATION_PREFIX", &prefix);
    let plant = Proc::spawn("plant", &mut cmd);
    let end = Instant::now() + Duration::from_secs(90);
    while probe(&prefix, &run, Duration::from_millis(500))
        .ok()
        .flatten()
        .is_none()
    {
        assert!(Instant::now() < end, "time never started");
    }
    std::thread::sleep(Duration::from_secs(1));
    signal(plant.pid(), "-KILL");
    let killed = Instant::now();
    drop(plant);
    for a in agents {
        let name = a.name.clone();
        let out = a.wait_output(Duration::from_secs(30));
        let t = killed.elapsed();
        assert_eq!(
            out.status.code(),
            Some(1),
            "{name} exits 1:\n{}",
            text(&out)
        );
        assert!(
            text(&out).contains("the plant is gone"),
            "{name} says why:\n{}",
            text(&out)
        );
        eprintln!(
            "measured: {name} exited {:.2} s after the plant's SIGKILL (--plant-timeout 2)",
            t.as_secs_f64()
        );
    }
    assert!(processes_mentioning(&run).is_empty());
    // The dead plant's resources stay until the next node of the prefix is created, which
    // removes them (iceoryx2's cleanup on node creation): a probe is such a node.
    let _ = probe(&prefix, &run, Duration::ZERO);
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "{leaks:#?}");

    let fleet = Fleet::start("plantdies-launch", SCENARIO, &["--no-record"]);
    fleet.wait_for_time();
    signal(fleet.pid("formation-plant", " --run "), "-KILL");
    let (out, log, _) = fleet.finish(FINISH);
    assert!(!out.status.success(), "launch.sh exits non-zero:\n{log}");
    assert!(
        log.contains("plant (pid") && log.contains("killed by SIGKILL"),
        "launch.sh names the dead plant:\n{log}"
    );
}

/// Files of `prefix` in /dev/shm and /tmp/iceoryx2 (and /tmp itself).
fn count_files(prefix: &str) -> usize {
    iox2_files(prefix).len()
}

#[test]
fn twenty_sigkills_of_the_whole_fleet_leave_nothing_growing_and_the_next_launch_is_clean() {
    let _one = serial();
    watchdog(Duration::from_secs(420));
    let prefix = unique_prefix("killall");
    let run = format!("killall-{}", std::process::id());
    let dir = temp_dir("killall");
    let s = scenario(SCENARIO);
    let mut counts = Vec::new();
    let t0 = Instant::now();
    for cycle in 0..20 {
        let fleet = Proc::spawn(
            &format!("launch.sh cycle {cycle}"),
            launch(&prefix, &[s.to_str().expect("utf-8"), "--run", &run])
                .arg("--out")
                .arg(dir.join("out")),
        );
        // Time must be running in this cycle's plant: the previous cycle's dead plant leaves
        // its last poses sample readable, so one sample proves nothing, a newer one does.
        let end = Instant::now() + Duration::from_secs(90);
        let step = || {
            probe(&prefix, &run, Duration::from_millis(300))
                .ok()
                .flatten()
                .map(|i| i.k)
        };
        loop {
            assert!(Instant::now() < end, "cycle {cycle}: time never started");
            let Some(k1) = step() else { continue };
            std::thread::sleep(Duration::from_millis(200));
            if step().is_some_and(|k2| k2 > k1) {
                break;
            }
        }
        // Everything at once: launch.sh, recorder, agents, plant.
        sigkill_all_mentioning(&run);
        let _ = fleet.wait_output(Duration::from_secs(30));
        counts.push(count_files(&prefix));
    }
    eprintln!(
        "measured: 20 SIGKILL cycles in {:.1} s; files of the prefix after each: {counts:?}",
        t0.elapsed().as_secs_f64()
    );
    // How many files a killed fleet leaves depends on the instant it dies (the first cycle
    // may be caught earlier); a leak shows as growth from the first ten cycles to the last
    // ten (one file per cycle would add ten).
    let early = counts[..10].iter().max().copied().unwrap_or(0);
    let late = counts[10..].iter().max().copied().unwrap_or(0);
    assert!(
        late <= early + 2,
        "leftovers grow across cycles: {counts:?}"
    );
    // The next launch of the same scenario and run starts and ends cleanly.
    let fleet = Proc::spawn(
        "launch.sh after the kills",
        launch(
            &prefix,
            &[
                scenario("ellipse-10s.toml").to_str().expect("utf-8"),
                "--lockstep",
                "--run",
                &run,
            ],
        )
        .arg("--out")
        .arg(dir.join("clean")),
    );
    let res = fleet.wait_output(Duration::from_secs(180));
    assert!(res.status.success(), "clean run failed:\n{}", text(&res));
    assert!(processes_mentioning(&run).is_empty());
    let leaks = remove_prefix_files(&prefix);
    // A process SIGKILLed while it was creating its node can leave that node's monitor files
    // before the node is registered, and iceoryx2's dead-node cleanup cannot recognise them
    // (seen once in CI: one node's two files after 20 cycles). They are bounded by the kills
    // that land mid-creation, not by the runs; anything else left is a leak.
    let (monitors, others): (Vec<_>, Vec<_>) = leaks.iter().partition(|p| {
        p.to_string_lossy().contains("/nodes/") && p.to_string_lossy().contains(".node_monitor")
    });
    assert!(others.is_empty(), "after a clean run: {others:#?}");
    assert!(monitors.len() <= 4, "after a clean run: {monitors:#?}");
    for m in &monitors {
        let _ = std::fs::remove_file(m);
    }
}

#[test]
fn a_second_agent_of_a_taken_id_and_an_agent_of_another_scenario_are_refused() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("intruder", SCENARIO, &[]);
    fleet.wait_for_time();
    let twin = fleet.agent(3, &[]).wait_output(Duration::from_secs(30));
    let t = text(&twin);
    assert_eq!(twin.status.code(), Some(1), "the twin is refused:\n{t}");
    assert!(
        t.contains("agent 3 (--id 3)") && t.contains(&fleet.run) && t.contains("already running"),
        "the refusal names the id and the run:\n{t}"
    );
    let mut cmd = Command::new(bin("formation-agent"));
    cmd.arg("--scenario")
        .arg(scenario("faults-other.toml"))
        .args(["--id", "1", "--run", &fleet.run, "--start-timeout", "20"])
        .env("FORMATION_PREFIX", &fleet.prefix);
    let other =
        Proc::spawn("agent of another scenario", &mut cmd).wait_output(Duration::from_secs(60));
    let o = text(&other);
    assert!(!other.status.success(), "refused:\n{o}");
    // Its id is taken too; either refusal names the reason.
    assert!(
        o.contains("another scenario") || o.contains("already running"),
        "the refusal says why:\n{o}"
    );
    let mut cmd = Command::new(bin("formation-monitor"));
    cmd.arg("record")
        .arg("--scenario")
        .arg(scenario("faults-other.toml"))
        .args(["--run", &fleet.run, "--out"])
        .arg(temp_dir("intruder-rec"))
        .env("FORMATION_PREFIX", &fleet.prefix);
    let rec =
        Proc::spawn("recorder of another scenario", &mut cmd).wait_output(Duration::from_secs(60));
    let r = text(&rec);
    assert!(!rec.status.success(), "refused:\n{r}");
    assert!(
        r.contains("scenario"),
        "the refusal names the scenario:\n{r}"
    );
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(out.status.success(), "the fleet is untouched:\n{log}");
    let rec = record(&dir);
    every_step_recorded_and_finite(&rec);
}

#[test]
fn non_finite_and_out_of_range_samples_are_rejected_counted_and_never_integrated() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("badsamples", SCENARIO, &[]);
    fleet.wait_for_time();
    let spec = fleet.spec();
    let mut inj = Injector::create(&spec).expect("injector joins");
    // Commands keep no history: a sample sent before the plant's subscriber has connected to
    // the new publisher is lost, so give the connection a moment (generous for a loaded box).
    std::thread::sleep(Duration::from_secs(1));
    let k = inj
        .current_step(Duration::from_secs(5))
        .expect("poses")
        .expect("a step");
    let cmd = |agent_id, k, v, w| CommandMsg {
        k,
        scenario_hash: spec.scenario_hash,
        v,
        w,
        agent_id,
        ..Default::default()
    };
    let mut sent_commands = 0;
    for c in [
        cmd(0, k + 5, f64::NAN, 0.0),
        cmd(1, k + 5, 0.05, f64::INFINITY),
        cmd(2, k + 5, f64::NEG_INFINITY, f64::NAN),
        cmd(99, k + 5, 0.05, 0.0),
        cmd(0, u64::MAX / 2, 0.05, 0.0),
        cmd(1, 0, 0.05, 0.0),
    ] {
        inj.command(c).expect("command sent");
        sent_commands += 1;
        // The plant buffers 4 commands per publisher and drops the oldest beyond that.
        std::thread::sleep(Duration::from_millis(100));
    }
    let header = |k| poses_header(&spec, k);
    let good = vec![PoseStateEntry::default(); spec.n as usize];
    let mut nan = good.clone();
    nan[1].pose.x = f64::NAN;
    let mut inf = good.clone();
    inf[0].pose.theta = f64::INFINITY;
    inj.poses(header(k + 30), &nan).expect("poses sent");
    inj.poses(header(k + 31), &inf).expect("poses sent");
    // A step far beyond the scenario's last: accepting it would make every later real step
    // look stale to the agents.
    inj.poses(header(1_000_000_000), &good).expect("poses sent");
    for p in [
        PerturbMsg::by(0, f64::NAN, 0.0, 0.0),
        PerturbMsg::by(1, 2.0, 0.0, 0.0),
        PerturbMsg::by(2, 0.0, 0.0, 4.0),
    ] {
        let mut p = p;
        p.scenario_hash = spec.scenario_hash;
        inj.perturb(p).expect("perturb sent");
    }
    drop(inj);
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(out.status.success(), "the fleet ran to the end:\n{log}");
    assert_eq!(
        log.matches("refused a perturb request").count(),
        2,
        "the plant refuses the 2 m and the 4 rad request:\n{log}"
    );
    // The plant's line reads "rejected samples: formation/R/commands: 3 non-finite, 1 unknown
    // agent, 1 future step, 1 late; formation/R/perturb: 1 non-finite, 2 over the bound".
    let plant = log
        .lines()
        .find(|l| l.contains("[plant]") && l.contains("rejected samples:"))
        .unwrap_or_default();
    let count = |service: &str, label: &str| rejected_count(plant, service, label);
    // Each reason of each service has its own count: 3 non-finite commands (NaN, inf,
    // -inf/NaN), agent 99, one far in the future, one for step 0 (late); the NaN perturb, which
    // the transport refuses before the bound check, and the two beyond the bound.
    assert!(count("/commands", "non-finite") >= 3, "{plant}\n{log}");
    assert!(count("/commands", "unknown agent") >= 1, "{plant}\n{log}");
    assert!(count("/commands", "future step") >= 1, "{plant}\n{log}");
    assert!(count("/commands", "late") >= 1, "{plant}\n{log}");
    assert_eq!(count("/perturb", "non-finite"), 1, "{plant}\n{log}");
    assert_eq!(count("/perturb", "over the bound"), 2, "{plant}\n{log}");
    // The first of each reason is logged with its detail, whatever came before it.
    for first in [
        "rejected sample (non-finite)",
        "rejected sample (unknown agent)",
        "rejected sample (future step)",
        "rejected sample (late)",
        "rejected sample (over the bound)",
    ] {
        assert!(log.contains(first), "{first} logged:\n{log}");
    }
    assert!(
        log.contains("rejected sample (beyond the last step)") && log.contains("/poses"),
        "agents reject the non-finite and out-of-range poses:\n{log}"
    );
    eprintln!("measured: injected {sent_commands} bad commands, 3 bad poses, 3 bad perturbs");
    let rec = record(&dir);
    every_step_recorded_and_finite(&rec);
    let worst = rec.rows.iter().map(max_formation_error).fold(0.0, f64::max);
    assert!(
        worst < 5e-3,
        "no bad sample moved a robot: formation error {worst} m"
    );
    for robot in 1..=4 {
        let misses = rec.missed(robot).iter().filter(|&&m| m).count();
        assert!(misses < STEPS / 20, "robot {robot} missed {misses} steps");
    }
}

#[test]
fn an_overloaded_machine_degrades_real_time_gracefully_and_recovers() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let fleet = Fleet::start("overload", SCENARIO, &[]);
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(2));
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let hogs: Vec<Proc> = (0..cores * 2)
        .map(|i| {
            Proc::spawn(
                &format!("cpu hog {i}"),
                Command::new("sh").args(["-c", "while :; do :; done"]),
            )
        })
        .collect();
    let k_load = fleet.step();
    std::thread::sleep(Duration::from_secs(6));
    let k_unload = fleet.step();
    drop(hogs);
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(out.status.success(), "no crash under load:\n{log}");
    let rec = record(&dir);
    every_step_recorded_and_finite(&rec);
    let misses: usize = (1..=4)
        .map(|r| rec.missed(r).iter().filter(|&&m| m).count())
        .sum();
    let after: usize = (1..=4)
        .map(|r| {
            rec.missed(r)[k_unload as usize + 100..]
                .iter()
                .filter(|&&m| m)
                .count()
        })
        .sum();
    eprintln!(
        "measured: {} CPU hogs from step ~{k_load} to ~{k_unload}: {misses} deadline misses in \
         all, {after} from 1 s after the load went; plant: {}",
        cores * 2,
        log.lines()
            .find(|l| l.contains("deadline misses:"))
            .unwrap_or("(no line)")
    );
    let end = max_formation_error(rec.rows.last().expect("rows"));
    assert!(end < 0.02, "formation recovers after the load: {end} m");
}

#[test]
fn a_process_of_another_user_cannot_perturb_the_fleet() {
    let _one = serial();
    watchdog(Duration::from_secs(300));
    let is_root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| o.stdout.starts_with(b"0\n"));
    let have = |tool: &str| {
        Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !is_root || !have("useradd") || !have("userdel") || !have("runuser") {
        skip(
            "a_process_of_another_user_cannot_perturb_the_fleet",
            "needs root, useradd, userdel and runuser to create a second user",
        );
        return;
    }
    let user = format!("fmt{}", std::process::id() % 100_000);
    let created = Command::new("useradd")
        .args(["--no-create-home", "--shell", "/bin/sh", &user])
        .status()
        .is_ok_and(|s| s.success());
    if !created {
        skip(
            "a_process_of_another_user_cannot_perturb_the_fleet",
            &format!("useradd {user} failed"),
        );
        return;
    }
    struct RemoveUser(String);
    impl Drop for RemoveUser {
        fn drop(&mut self) {
            let _ = Command::new("userdel").arg(&self.0).status();
        }
    }
    let _user = RemoveUser(user.clone());
    // The other user needs a copy of the tool it may execute.
    let tools = temp_dir("otheruser");
    let monitor = tools.join("formation-monitor");
    std::fs::copy(bin("formation-monitor"), &monitor).expect("copy formation-monitor");
    let _ = Command::new("chmod")
        .arg("-R")
        .arg("a+rx")
        .arg(&tools)
        .status();

    let fleet = Fleet::start("otheruser", SCENARIO, &[]);
    fleet.wait_for_time();
    std::thread::sleep(Duration::from_secs(1));
    // What README promises: every file owner-only, iceoryx2's per-prefix node counter too.
    let open = not_owner_only(&fleet.prefix);
    assert!(open.is_empty(), "files others may open: {open:#?}");
    assert!(
        iox2_files(&fleet.prefix)
            .iter()
            .any(|f| f.to_string_lossy().ends_with("global_mgmt")),
        "the node counter exists while the fleet runs, so its mode was checked"
    );
    let poke = Command::new("runuser")
        .args(["-u", &user, "--"])
        .arg("env")
        .arg(format!("FORMATION_PREFIX={}", fleet.prefix))
        .arg(&monitor)
        .args([
            "perturb",
            "--run",
            &fleet.run,
            "--agent",
            "1",
            "--by",
            "0.2,0",
            "--timeout",
            "2",
        ])
        .output()
        .expect("runuser runs");
    let p = text(&poke);
    let (out, log, dir) = fleet.finish(FINISH);
    assert!(
        !poke.status.success(),
        "the other user's perturb must fail:\n{p}"
    );
    eprintln!(
        "measured: other user's perturb: {}",
        p.lines().last().unwrap_or("")
    );
    assert!(out.status.success(), "{log}");
    let rec = record(&dir);
    let x1 = column(&rec.header, "x_1");
    let jump = rec
        .raw
        .windows(2)
        .any(|w| (w[1][x1] - w[0][x1]).abs() > 0.1);
    assert!(!jump, "robot 1 did not move by the other user's request");
}
