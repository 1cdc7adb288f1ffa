//! Round trips over real iceoryx2 shared memory, with threads standing in for the processes.
//!
//! Every test gets its own iceoryx2 prefix, so tests running in parallel (and fleets running on
//! the same machine) never see each other, and checks at the end that nothing with that prefix
//! is left in `/dev/shm` or `/tmp/iceoryx2`.

use formation::ipc::{
    AgentPorts, FleetSpec, IpcError, MonitorPorts, PerturbClient, PlantPorts, Reason,
};
use formation::membership::State;
use formation::msg::{
    PerturbKind, PerturbMsg, PerturbStatus, PoseEntry, PoseStateEntry, StepRobotEntry,
};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const HASH: u64 = 0x5ce7_a210_0000_0001;
const STEPS: u64 = 200;
/// Generous for a debug build on two shared cores; only a hang would hit it.
const STEP_TIMEOUT: Duration = Duration::from_secs(20);

fn unique_prefix(tag: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("fmtest_{}_{nanos}_{tag}_", std::process::id())
}

fn spec(prefix: &str, n: u32) -> FleetSpec {
    FleetSpec {
        prefix: prefix.to_owned(),
        run: "roundtrip".to_owned(),
        n,
        scenario_hash: HASH,
    }
}

/// Test double for the control law: plain arithmetic whose result encodes who answered which
/// step from which poses, so the plant can check every command exactly.
fn test_double_law(agent_id: u32, k: u64, poses: &[PoseStateEntry]) -> (f64, f64) {
    (
        k as f64 + 0.5 * agent_id as f64,
        poses[agent_id as usize].pose.x,
    )
}

fn poses_of_step(n: u32, k: u64) -> Vec<PoseStateEntry> {
    (0..n)
        .map(|i| {
            PoseStateEntry::new(
                k as f64 * 10.0 + i as f64,
                -(i as f64),
                0.01 * k as f64,
                State::Active,
            )
        })
        .collect()
}

fn leftovers(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name().to_string_lossy().contains(prefix) {
                out.push(path.clone());
            }
            if path.is_dir() {
                walk(&path, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

/// Removes the one file iceoryx2 keeps per prefix on purpose, then asserts nothing else is left.
///
/// iceoryx2 0.10 keeps a persistent per-prefix "global management segment" (a node counter,
/// `/dev/shm/<prefix>…node.0_10_0.global_mgmt`) that no node owns, so no drop removes it; the
/// hidden `iceoryx2::testing` helper does. Everything else (node files, service configs, data
/// segments, event sockets) must have been removed by the drops.
pub(crate) fn assert_clean(prefix: &str) {
    let config = formation::ipc::config(prefix).expect("prefix");
    // SAFETY: the prefix is unique to this test and every node of it has been dropped, which
    // is the precondition of removing the segment.
    #[allow(unsafe_code)]
    let removed = unsafe {
        iceoryx2::testing::remove_global_mgmt_segment::<formation::ipc::Service>(&config)
    };
    assert!(removed.is_ok(), "removing the global segment: {removed:?}");
    let left = leftovers(prefix);
    assert!(left.is_empty(), "files left behind: {left:?}");
}

struct AgentReport {
    steps: u64,
    wakeups: u64,
}

fn run_agent(spec: FleetSpec, id: u32, steps: u64) -> Result<AgentReport, IpcError> {
    let mut agent = AgentPorts::create(&spec, id)?;
    for _ in 0..steps {
        let frame = agent
            .wait_poses(Some(STEP_TIMEOUT))?
            .unwrap_or_else(|| panic!("agent {id}: no poses within {STEP_TIMEOUT:?}"));
        let k = frame.header.k;
        let (v, w) = test_double_law(id, k, &frame.poses);
        agent.publish_command(k, v, w)?;
    }
    // A subscriber reads a sample only while its publisher lives: dropping the ports right
    // after the last command can take it away before the plant has read it (seen in about
    // one run in three of the foreign-scenario test). The agent binary lingers the same way.
    std::thread::sleep(Duration::from_millis(300));
    let stats = agent.stats();
    assert!(stats.is_empty(), "agent {id} rejected samples: {stats}");
    Ok(AgentReport {
        steps,
        wakeups: agent.wakeups(),
    })
}

fn lockstep(n: u32) {
    let prefix = unique_prefix(&format!("lock{n}"));
    let spec = spec(&prefix, n);
    {
        // The monitor exists from the start and then reads nothing until the plant is done:
        // the plant must finish anyway, and the monitor must find the newest records.
        let mut monitor = MonitorPorts::create(&spec).expect("monitor ports");

        let plant_spec = spec.clone();
        // The plant keeps its ports until the monitor has read: a subscriber maps a
        // publisher's data segment only while that publisher is alive.
        let (done_tx, done_rx) = mpsc::channel::<()>();
        let (read_tx, read_rx) = mpsc::channel::<()>();
        let plant = thread::spawn(move || -> Result<(u64, u64), IpcError> {
            let mut plant = PlantPorts::create(&plant_spec)?;
            assert!(
                plant.wait_for_agents(STEP_TIMEOUT)?,
                "only {} of {n} agents connected",
                plant.agents_connected()
            );
            let mut latency_sum = 0u64;
            for k in 0..STEPS {
                let poses = poses_of_step(n, k);
                let t_pub = plant.publish_poses(k, k as f64 * 0.01, k, &poses)?;
                let set = plant.wait_commands(Some(Instant::now() + STEP_TIMEOUT))?;
                assert!(
                    set.is_complete(),
                    "step {k}: missing {:?}",
                    set.missing().collect::<Vec<_>>()
                );
                let mut robots = Vec::with_capacity(n as usize);
                for (i, cmd) in set.commands.iter().enumerate() {
                    let cmd = cmd.expect("complete set");
                    assert_eq!((cmd.k, cmd.agent_id as usize), (k, i));
                    assert_eq!((cmd.v, cmd.w), test_double_law(i as u32, k, &poses));
                    assert!(cmd.t_wake_ns >= t_pub && cmd.t_publish_ns >= cmd.t_wake_ns);
                    robots.push(StepRobotEntry {
                        pose: poses[i].pose,
                        v: cmd.v,
                        w: cmd.w,
                        cmd_latency_ns: set.t_receive_ns[i] - t_pub,
                        ..Default::default()
                    });
                }
                let latency = set.t_receive_ns.iter().max().copied().unwrap_or(t_pub) - t_pub;
                latency_sum += latency;
                plant.publish_telemetry(k, k as f64 * 0.01, latency, &robots)?;
            }
            assert!(
                plant.stats().is_empty(),
                "plant rejected samples: {}",
                plant.stats()
            );
            let _ = done_tx.send(());
            let _ = read_rx.recv_timeout(STEP_TIMEOUT);
            Ok((latency_sum / STEPS, plant.wakeups()))
        });

        let agents: Vec<_> = (0..n)
            .map(|id| {
                let s = spec.clone();
                thread::spawn(move || run_agent(s, id, STEPS))
            })
            .collect();
        for (id, a) in agents.into_iter().enumerate() {
            let report = a.join().expect("agent thread panicked").expect("agent ipc");
            assert_eq!(report.steps, STEPS);
            // One wake-up per step; a few spare for notifier-created events at start-up.
            assert!(
                report.wakeups <= STEPS + 4,
                "agent {id} woke {} times in {STEPS} steps",
                report.wakeups
            );
        }
        done_rx
            .recv_timeout(STEP_TIMEOUT * 2)
            .expect("plant finished its steps");

        // The monitor lagged by the whole run: it keeps the newest records, in order, and the
        // plant was never held up by it (it finished while the monitor read nothing).
        let mut ks = Vec::new();
        while let Some(rec) = monitor.try_recv_telemetry().expect("telemetry") {
            assert_eq!(rec.robots.len(), n as usize);
            ks.push(rec.header.k);
        }
        assert_eq!(ks.last(), Some(&(STEPS - 1)), "monitor saw {ks:?}");
        assert!(ks.windows(2).all(|w| w[1] == w[0] + 1), "gaps: {ks:?}");
        // The buffer holds TELEMETRY_BUFFER records: a recorder that lags a whole short run
        // loses none, a longer lag loses the oldest.
        let kept = STEPS.min(formation::ipc::TELEMETRY_BUFFER as u64);
        assert_eq!(
            ks.len() as u64,
            kept,
            "records kept by a monitor lagging the whole run"
        );
        let mut last_poses = None;
        while let Some(p) = monitor.try_recv_poses().expect("poses") {
            last_poses = Some(p.header.k);
        }
        assert_eq!(last_poses, Some(STEPS - 1));
        assert!(monitor.stats().is_empty(), "{}", monitor.stats());
        let _ = read_tx.send(());

        let (mean_latency, plant_wakeups) = plant
            .join()
            .expect("plant thread panicked")
            .expect("plant ipc");
        // At most one wake-up per command notify (+ start-up), i.e. no spinning.
        assert!(plant_wakeups <= STEPS * n as u64 + 4 * n as u64 + 8);
        eprintln!(
            "n = {n}: mean poses→last command latency {:.1} µs over {STEPS} steps (debug build), \
             plant wake-ups {plant_wakeups}",
            mean_latency as f64 / 1e3
        );
    }
    assert_clean(&prefix);
}

#[test]
fn lockstep_1_agent() {
    lockstep(1);
}

#[test]
fn lockstep_4_agents() {
    lockstep(4);
}

#[test]
fn lockstep_16_agents() {
    lockstep(16);
}

#[test]
fn lockstep_64_agents() {
    lockstep(64);
}

#[test]
fn foreign_scenario_is_rejected_and_counted() {
    let prefix = unique_prefix("hash");
    let spec = spec(&prefix, 2);
    {
        let mut plant = PlantPorts::create(&spec).expect("plant");
        let good = {
            let s = spec.clone();
            thread::spawn(move || run_agent(s, 0, 1))
        };
        let foreign = {
            let s = FleetSpec {
                scenario_hash: HASH ^ 0xdead,
                ..spec.clone()
            };
            thread::spawn(move || -> Result<u64, IpcError> {
                let mut agent = AgentPorts::create(&s, 1)?;
                // The plant's poses carry the other hash: this agent must not act on them.
                let got = agent
                    .wait_poses(Some(Duration::from_millis(300)))?
                    .is_some();
                assert!(!got, "foreign agent accepted poses of another scenario");
                // Answer anyway, as a stale process of another run would.
                agent.publish_command(0, 1.0, 1.0)?;
                Ok(agent.stats().count(Reason::ForeignScenario))
            })
        };
        assert!(plant.wait_for_agents(STEP_TIMEOUT).expect("wait"));
        plant
            .publish_poses(0, 0.0, 0, &poses_of_step(2, 0))
            .expect("publish");
        let set = plant
            .wait_commands(Some(Instant::now() + Duration::from_millis(1500)))
            .expect("wait");
        assert_eq!(set.missing().collect::<Vec<_>>(), vec![1]);
        assert!(set.commands[0].is_some());
        let agent_rejections = foreign.join().expect("thread").expect("ipc");
        assert!(agent_rejections >= 1);
        good.join().expect("thread").expect("ipc");
        assert_eq!(plant.stats().count(Reason::ForeignScenario), 1);
    }
    assert_clean(&prefix);
}

#[test]
fn real_time_deadline_returns_with_silent_agent_missing() {
    const N: u32 = 4;
    const SILENT: u32 = 3;
    const RT_STEPS: u64 = 5;
    let deadline = Duration::from_millis(100);
    let prefix = unique_prefix("rt");
    let spec = spec(&prefix, N);
    {
        let mut plant = PlantPorts::create(&spec).expect("plant");
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let silent = {
            let s = spec.clone();
            thread::spawn(move || -> Result<(), IpcError> {
                let _agent = AgentPorts::create(&s, SILENT)?;
                // Connected, never answers: a hung controller.
                let _ = stop_rx.recv();
                Ok(())
            })
        };
        let agents: Vec<_> = (0..N - 1)
            .map(|id| {
                let s = spec.clone();
                thread::spawn(move || run_agent(s, id, RT_STEPS))
            })
            .collect();
        assert!(plant.wait_for_agents(STEP_TIMEOUT).expect("wait"));
        for k in 0..RT_STEPS {
            plant
                .publish_poses(k, 0.0, 0, &poses_of_step(N, k))
                .expect("publish");
            let start = Instant::now();
            let set = plant.wait_commands(Some(start + deadline)).expect("wait");
            let waited = start.elapsed();
            assert_eq!(set.missing().collect::<Vec<_>>(), vec![SILENT]);
            assert_eq!(set.received(), (N - 1) as usize);
            // Never early; how late is the scheduler's business on a shared machine, and a
            // test asserts no wall-clock limit.
            assert!(waited >= deadline, "returned early after {waited:?}");
        }
        // Woken per command notify, not spinning until the deadline.
        assert!(plant.wakeups() <= RT_STEPS * (N as u64 + 2) + 8);
        for a in agents {
            a.join().expect("thread").expect("ipc");
        }
        stop_tx.send(()).expect("silent agent alive");
        silent.join().expect("thread").expect("ipc");
    }
    assert_clean(&prefix);
}

#[test]
fn monitor_perturbs_reach_the_plant_and_monitor_sees_commands() {
    let prefix = unique_prefix("perturb");
    let spec = spec(&prefix, 3);
    {
        let mut plant = PlantPorts::create(&spec).expect("plant");
        let mut monitor = MonitorPorts::create(&spec).expect("monitor");
        monitor
            .perturb(PerturbMsg::by(1, 0.5, -0.5, 0.1))
            .expect("send");
        monitor
            .perturb(PerturbMsg::to(2, 1.0, 2.0, 3.0))
            .expect("send");
        monitor
            .perturb(PerturbMsg::by(9, 0.0, 0.0, 0.0))
            .expect("send");
        monitor
            .perturb(PerturbMsg {
                kind: 7,
                ..PerturbMsg::by(0, 0.0, 0.0, 0.0)
            })
            .expect("send");
        let mut got = Vec::new();
        let mut client = PerturbClient::create(&spec).expect("perturb client");
        let poses = [PoseEntry::default(); 3];
        let answered = client
            .send(PerturbMsg::by(1, 0.0, f64::NAN, 0.0), false)
            .expect("send");
        assert_eq!(
            plant
                .recv_perturbs((7, 0.07), &poses, &mut got)
                .expect("recv"),
            2
        );
        // Refusals are answered by the transport itself, each with its reason.
        let reply = client
            .wait_reply(answered, Duration::from_secs(5))
            .expect("wait")
            .expect("a reply to the NaN request");
        assert_eq!(
            (reply.k, reply.status, reply.agent_id),
            (7, PerturbStatus::NonFinite as u32, 1)
        );
        assert_eq!((got[0].agent_id, got[0].kind()), (1, Ok(PerturbKind::By)));
        assert_eq!(got[0].scenario_hash, HASH);
        assert_eq!((got[1].agent_id, got[1].kind()), (2, Ok(PerturbKind::To)));
        assert_eq!((got[1].x, got[1].y, got[1].theta), (1.0, 2.0, 3.0));
        assert_eq!(plant.stats().count(Reason::UnknownAgent), 1);
        assert_eq!(plant.stats().count(Reason::UnknownKind), 1);
        assert_eq!(plant.stats().count(Reason::NonFinite), 1);
        // The well-formed ones are answered by the caller, here accepted at step 7.
        let accepted = client
            .send(PerturbMsg::by(2, 0.1, 0.0, 0.0), false)
            .expect("send");
        got.clear();
        assert_eq!(
            plant
                .recv_perturbs((8, 0.08), &poses, &mut got)
                .expect("recv"),
            1
        );
        plant
            .answer_perturb(&got[0], (8, 0.08), poses[2], PerturbStatus::Accepted, "")
            .expect("answer");
        let reply = client
            .wait_reply(accepted, Duration::from_secs(5))
            .expect("wait")
            .expect("a reply");
        assert_eq!(
            (reply.request_id, reply.k, reply.status),
            (accepted, 8, PerturbStatus::Accepted as u32)
        );

        // The monitor sees commands in order per agent and drops a repeated step.
        let mut agent = AgentPorts::create(&spec, 1).expect("agent");
        for k in [0, 1, 1] {
            agent.publish_command(k, 0.1, 0.2).expect("command");
        }
        let mut seen = Vec::new();
        while let Some(c) = monitor.try_recv_command().expect("receive") {
            seen.push((c.agent_id, c.k));
        }
        assert_eq!(seen, vec![(1, 0), (1, 1)]);
        assert_eq!(monitor.stats().count(Reason::StaleStep), 1);
    }
    assert_clean(&prefix);
}

#[test]
fn fleets_with_different_prefixes_do_not_see_each_other() {
    let a = unique_prefix("iso_a");
    let b = unique_prefix("iso_b");
    {
        let mut plant = PlantPorts::create(&spec(&a, 1)).expect("plant");
        let _agent = AgentPorts::create(&spec(&b, 1), 0).expect("agent");
        assert!(!plant
            .wait_for_agents(Duration::from_millis(100))
            .expect("wait"));
        assert_eq!(plant.agents_connected(), 0);
    }
    assert_clean(&a);
    assert_clean(&b);
}

/// A command published without its notify (what a wake-up lost inside iceoryx2 looks like to
/// the plant) is still taken by a lockstep wait, which has no deadline: every sleep is
/// bounded and the buffer re-checked, so the step completes instead of hanging.
#[test]
fn a_command_whose_wake_up_is_lost_still_completes_a_lockstep_step() {
    use formation::ipc::{with_limits, ServiceLimits};
    use formation::msg::CommandMsg;
    use iceoryx2::prelude::*;
    let prefix = unique_prefix("lostwake");
    let spec = spec(&prefix, 1);
    {
        let mut plant = PlantPorts::create(&spec).expect("plant");
        plant
            .publish_poses(0, 0.0, 0, &poses_of_step(1, 0))
            .expect("publish");
        // The command comes while the plant sleeps, and without its notify: the plant's
        // listener is never told.
        let sender = {
            let prefix = prefix.clone();
            thread::spawn(move || {
                let lim = ServiceLimits::for_fleet(1);
                // Named as agent 1's node: the plant takes robot 1's commands only from it.
                let node = NodeBuilder::new()
                    .name(&NodeName::new("roundtrip/agent-0").expect("node name"))
                    .config(&formation::ipc::config(&prefix).expect("config"))
                    .create::<formation::ipc::Service>()
                    .expect("node");
                let service = with_limits(
                    node.service_builder(
                        &ServiceName::new("formation/roundtrip/commands").expect("name"),
                    )
                    .publish_subscribe::<CommandMsg>(),
                    &lim.commands,
                    lim.max_nodes,
                )
                .open_or_create()
                .expect("commands service");
                let publisher = service.publisher_builder().create().expect("publisher");
                thread::sleep(Duration::from_millis(200));
                publisher
                    .send_copy(CommandMsg {
                        k: 0,
                        scenario_hash: HASH,
                        v: 0.1,
                        w: 0.2,
                        agent_id: 0,
                        ..CommandMsg::default()
                    })
                    .expect("send");
                // A subscriber reads a sample only while its publisher lives.
                thread::sleep(Duration::from_millis(500));
            })
        };
        let set = plant.wait_commands(None).expect("wait");
        assert!(set.is_complete());
        assert_eq!(set.commands[0].map(|c| (c.v, c.w)), Some((0.1, 0.2)));
        assert_eq!(plant.late_wakeups(), 1);
        assert!(plant.sleeps_ran_out() >= 1);
        sender.join().expect("sender");
    }
    assert_clean(&prefix);
}

/// The plant says on the step gate how long its agents poll before they sleep; an agent
/// follows it, a plant that starts anew in another mode changes it, and an agent's own poll
/// overrides it.
#[test]
fn agents_poll_as_long_as_the_plant_on_the_gate_asks_unless_told_otherwise() {
    let prefix = unique_prefix("poll");
    let spec = spec(&prefix, 2);
    {
        let plant = PlantPorts::create(&spec).expect("plant");
        let mut own = AgentPorts::create(&spec, 0).expect("agent 0");
        let follows = AgentPorts::create(&spec, 1).expect("agent 1");
        assert_eq!(
            follows.yield_poll(),
            Duration::ZERO,
            "a plant that asks nothing"
        );
        plant.set_agent_yield_poll(Duration::from_micros(20));
        own.set_yield_poll(Duration::from_micros(7));
        assert_eq!(follows.yield_poll(), Duration::from_micros(20));
        assert_eq!(own.yield_poll(), Duration::from_micros(7));
        plant.set_agent_yield_poll(Duration::ZERO);
        assert_eq!(follows.yield_poll(), Duration::ZERO);
        assert_eq!(own.yield_poll(), Duration::from_micros(7));
    }
    assert_clean(&prefix);
}

/// Set for the process of [`late_command_in_a_process_of_its_own`]: the prefix to use.
const LATE_CHILD_ENV: &str = "FORMATION_TEST_LATE_COMMAND_PREFIX";

/// A command too late for the step gate goes to the plant's commands listener. iceoryx2 0.10
/// opens a notifier's connections at its first notify after the listeners changed: 193 heap
/// allocations in this one late command before the agent opened them when it joins the gate.
/// Counted in a process of its own, where nothing else allocates meanwhile.
#[test]
fn a_command_too_late_for_the_gate_allocates_nothing() {
    let prefix = unique_prefix("late");
    let exe = std::env::current_exe().expect("test binary");
    let out = std::process::Command::new(exe)
        .args([
            "--exact",
            "ipc_roundtrip::late_command_in_a_process_of_its_own",
            "--ignored",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(LATE_CHILD_ENV, &prefix)
        .output()
        .expect("spawning the test binary");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "the late command's process:\n{text}");
    assert!(
        text.contains("measured: a late command allocated 0 time(s)"),
        "the process ran the late command:\n{text}"
    );
    assert_clean(&prefix);
}

/// The body of [`a_command_too_late_for_the_gate_allocates_nothing`]; does nothing unless that
/// test started it. One thread drives the plant and the agent.
#[test]
#[ignore = "the child process of a_command_too_late_for_the_gate_allocates_nothing"]
fn late_command_in_a_process_of_its_own() {
    let Ok(prefix) = std::env::var(LATE_CHILD_ENV) else {
        return;
    };
    let spec = spec(&prefix, 1);
    // The agent first, as launch.sh starts them: its notifier then knows no listener yet.
    let mut agent = AgentPorts::create(&spec, 0).expect("agent");
    let mut plant = PlantPorts::create(&spec).expect("plant");
    assert!(plant
        .wait_for_agents(STEP_TIMEOUT)
        .expect("waiting for the agent"));
    plant
        .publish_poses(0, 0.0, 0, &poses_of_step(1, 0))
        .expect("publish step 0");
    let k = agent
        .wait_poses(Some(STEP_TIMEOUT))
        .expect("poses")
        .map(|f| f.header.k);
    assert_eq!(k, Some(0));
    // The plant moves on before the agent answers step 0, as after a missed deadline.
    plant
        .publish_poses(1, 0.01, 0, &poses_of_step(1, 1))
        .expect("publish step 1");
    let before = formation::stats::process_allocations().expect("the counting allocator");
    agent
        .publish_command(0, 0.0, 0.0)
        .expect("the late command");
    let after = formation::stats::process_allocations().expect("the counting allocator");
    let notified = agent.trace().events().find_map(|(_, e)| match *e {
        formation::ipc::TraceEvent::CommandSent { k: 0, notified, .. } => Some(notified),
        _ => None,
    });
    assert_eq!(
        notified,
        Some(1),
        "the late command went to the plant's listener"
    );
    let n = after - before;
    println!("measured: a late command allocated {n} time(s)");
    assert_eq!(n, 0, "heap allocations in a command too late for the gate");
}
