//! A process that is neither robot 3's controller nor the plant publishes well-formed commands
//! for robot 3 (right hash, current k) and poses during a live lockstep fleet: nothing it sends
//! is applied, it is counted under its own reason, and agent 3 is not blamed.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use formation::ipc::{probe, FleetSpec, Injector};
use formation::membership::State;
use formation::msg::{CommandMsg, PoseStateEntry};
use formation_tests::*;

/// Whether iceoryx2 refuses this process the writer of robot 3's command board, which agent 3
/// holds (a blackboard has one writer): waits up to 20 s for the agent to take it.
fn robot_3s_board_writer_is_refused(spec: &FleetSpec) -> bool {
    use iceoryx2::prelude::*;
    let config = formation::ipc::config(&spec.prefix).expect("config");
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .expect("the spoofer's node");
    let name = formation::ipc::board_name(&spec.run, 2);
    let name = ServiceName::new(&name).expect("service name");
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while std::time::Instant::now() < end {
        let board = node
            .service_builder(&name)
            .blackboard_opener::<u32>()
            .max_readers(2)
            .max_nodes(4)
            .open();
        if let Ok(board) = board {
            if board.dynamic_config().number_of_writers() == 1 {
                let taken = board.writer_builder().create();
                eprintln!(
                    "measured: a second writer on robot 3's board: {:?}",
                    taken.as_ref().err()
                );
                return matches!(
                    taken,
                    Err(iceoryx2::port::writer::WriterCreateError::ExceedsMaxSupportedWriters)
                );
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("agent 3 did not take its command board within 20 s");
}

/// The last step of tests/scenarios/spoof-lockstep.toml (120 s at 100 Hz).
const LAST_STEP: u64 = 12_000;

#[test]
fn spoofed_commands_and_poses_change_nothing_and_blame_no_agent() {
    watchdog(Duration::from_secs(300));
    let prefix = unique_prefix("spoof");
    let dir = temp_dir("spoof");
    let s = scenario("spoof-lockstep.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    let run = format!("spoof-{}", std::process::id());
    let out = dir.join("fleet");
    let fleet = lockstep_fleet(&prefix, &s, &run, &out);
    let info = loop {
        if let Ok(Some(info)) = probe(&prefix, &run, Duration::from_millis(200)) {
            break info;
        }
    };
    let spec = FleetSpec {
        prefix: prefix.clone(),
        run: run.clone(),
        n: info.n,
        scenario_hash: info.scenario_hash,
    };
    let board_refused = robot_3s_board_writer_is_refused(&spec);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let spoofer = {
        let (stop, sent, spec) = (stop.clone(), sent.clone(), spec.clone());
        std::thread::spawn(move || {
            let mut inj = Injector::create(&spec).expect("the spoofer joins");
            let far = vec![PoseStateEntry::new(5.0, -5.0, 1.0, State::Active); spec.n as usize];
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(k)) = inj.current_step(Duration::from_millis(50)) else {
                    continue;
                };
                // What agent 3 would send, but with another command: the right hash, the
                // open step k, robot 3.
                let spoof = CommandMsg {
                    k,
                    scenario_hash: spec.scenario_hash,
                    v: 0.1,
                    w: 1.7,
                    agent_id: 2,
                    ..Default::default()
                };
                // Far enough ahead that the fleet (on the step gate, ~12 000 steps/s) has
                // not published that step when the sample arrives: a step the agents already
                // have is rejected as stale before its sender is looked at.
                let poses = poses_header(&spec, (k + 50).min(LAST_STEP));
                if inj.command(spoof).is_ok() && inj.poses(poses, &far).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                // A spoofer, not a flood: its notifications add notifiers to the agents' and
                // the plant's listeners, and iceoryx2 0.10 loses wake-ups when notifiers race
                // (docs/iceoryx2-notes.md), so each costs a bounded-wait slice. Unthrottled
                // the run took 272 s, at one pair per 2 ms 3.6 s and 232 s (loaded machine).
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let res = fleet.wait_output(Duration::from_secs(240));
    stop.store(true, Ordering::Relaxed);
    spoofer.join().expect("spoofer thread");
    let log = text(&res);
    assert!(res.status.success(), "launch.sh failed:\n{log}");
    let sent = sent.load(Ordering::Relaxed);
    let got = std::fs::read(out.join("run.csv")).expect("the fleet wrote run.csv");
    assert!(
        got == expected,
        "run.csv differs from the in-process run: a spoofed sample was applied"
    );

    let plant = log
        .lines()
        .find(|l| l.contains("[plant]") && l.contains("rejected samples:"))
        .unwrap_or_default();
    let spoofed = rejected_count(plant, "/commands", "not from the robot's controller");
    let duplicates = rejected_count(plant, "/commands", "duplicate");
    let agents: u64 = log
        .lines()
        .filter(|l| l.contains("rejected samples:") && !l.contains("[plant]"))
        .map(|l| rejected_count(l, "/poses", "not from the plant"))
        .sum();
    eprintln!(
        "measured: spoofer sent {sent} command+poses pairs; plant rejected {spoofed} commands as \
         not from robot 3's controller ({duplicates} duplicates); agents rejected {agents} poses \
         as not from the plant"
    );
    assert!(
        board_refused,
        "the spoofer took robot 3's command board from its agent"
    );
    assert!(sent > 0, "the spoofer sent nothing:\n{log}");
    assert!(spoofed > 0, "the plant counts the spoofed commands:\n{log}");
    assert_eq!(duplicates, 0, "agent 3 was blamed for a duplicate:\n{log}");
    assert!(agents > 0, "agents count the spoofed poses:\n{log}");
    // The first rejection of each kind names the sender: our node and our pid.
    let me = format!("pid {}", std::process::id());
    let named = |what: &str| {
        log.lines()
            .any(|l| l.contains(what) && l.contains(&format!("{run}/injector")) && l.contains(&me))
    };
    assert!(
        named("not from robot 3's controller"),
        "the plant names the spoofer:\n{log}"
    );
    assert!(
        named("not from the fleet's plant"),
        "an agent names the spoofer:\n{log}"
    );
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}
