//! The step gate (`formation::ipc::wake`) across processes: the plant in the test process,
//! agents in child processes (this test binary re-executed as [`child_agent`]), many steps
//! with random delays, one agent SIGKILLed mid-run and one stopped and continued. Every wait
//! is bounded; the plant asserts that no step is lost (each expected agent's answer to step k
//! is in the segment when the fan-in completes), each agent that it skipped no step, and the
//! prefix holds no file afterwards.

use std::process::Command;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use formation::ipc::{AgentGate, PlantGate, Wait};
use formation_tests::{iox2_files, signal, text, unique_prefix, watchdog, Proc};

#[path = "../../shared/tests/support/gate_board.rs"]
mod gate_board;
use gate_board::answer;

const ROLE_ENV: &str = "FORMATION_WAKE_GATE_AGENT";

/// Room for up to 8 agents.
type Board = gate_board::Board<8>;

/// The agent's side when this binary runs as a child (`FORMATION_WAKE_GATE_AGENT` =
/// "prefix,id,steps"); a no-op in the normal test run.
#[test]
fn child_agent() {
    let Ok(spec) = std::env::var(ROLE_ENV) else {
        return;
    };
    let parts: Vec<&str> = spec.split(',').collect();
    let (prefix, id, steps): (&str, u32, u64) = (
        parts[0],
        parts[1].parse().expect("id"),
        parts[2].parse().expect("steps"),
    );
    let gate = AgentGate::<Board>::open(prefix, "r", id).expect("agent gate");
    let mut rng = 0x2545_f491_4f6c_dd1d_u64 ^ u64::from(id);
    let mut seen: Option<u64> = None;
    loop {
        let token = gate.token();
        if let Some(k) = gate.published().filter(|&k| Some(k) != seen) {
            assert_eq!(
                k,
                seen.map_or(0, |s| s + 1),
                "agent {id} skipped from {seen:?} to {k}"
            );
            assert_eq!(
                gate.payload().value.load(Relaxed),
                k * 7,
                "data of step {k}"
            );
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            match rng % 32 {
                0 => std::thread::sleep(Duration::from_micros(rng % 500)),
                1..=4 => std::thread::yield_now(),
                _ => {}
            }
            gate.payload().answers[id as usize].store(answer(k, id), Relaxed);
            gate.arrive(k).expect("arrive");
            seen = Some(k);
            if k + 1 == steps {
                println!("agent {id}: answered {steps} steps");
                return;
            }
            continue;
        }
        match gate.wait(token, Duration::from_secs(30)).expect("wait") {
            Wait::Ready | Wait::Interrupted => {}
            Wait::Late(_) => panic!("agent {id}: a release after {seen:?} woke no one for 30 s"),
            Wait::TimedOut => panic!("agent {id}: no step for 30 s after {seen:?}"),
        }
    }
}

fn spawn_agent(prefix: &str, id: u32, steps: u64) -> Proc {
    let exe = std::env::current_exe().expect("test binary");
    let mut cmd = Command::new(exe);
    cmd.args(["child_agent", "--exact", "--nocapture", "--test-threads=1"])
        .env(ROLE_ENV, format!("{prefix},{id},{steps}"));
    Proc::spawn(&format!("agent {id}"), &mut cmd)
}

#[test]
fn agents_in_processes_lose_no_step_when_one_is_killed_and_one_stopped() {
    watchdog(Duration::from_secs(240));
    let (n, steps, kill_at, stop_at) = (5u32, 20_000u64, 4_000u64, 9_000u64);
    let (victim, sleeper) = (4u32, 1u32);
    let prefix = unique_prefix("wake_gate");
    let mut plant = PlantGate::<Board>::create(&prefix, "r", n).expect("plant gate");
    let mut agents: Vec<Option<Proc>> = (0..n)
        .map(|id| Some(spawn_agent(&prefix, id, steps)))
        .collect();
    let mut expected: Vec<u32> = (0..n).collect();
    let mut timeouts = Vec::new();
    for k in 0..steps {
        if k == kill_at {
            let p = agents[victim as usize].take().expect("victim");
            signal(p.pid(), "-KILL");
            drop(p);
        }
        plant.arm(k, expected.iter().copied()).expect("arm");
        plant.payload().value.store(k * 7, Relaxed);
        plant.release(k).expect("release");
        if k == stop_at {
            // Stopped in the middle of a step, then continued: late, not lost.
            let p = agents[sleeper as usize].as_ref().expect("sleeper");
            signal(p.pid(), "-STOP");
            std::thread::sleep(Duration::from_millis(50));
            signal(p.pid(), "-CONT");
        }
        // Step 0 waits for the children to start.
        let limit = Duration::from_secs(if k == 0 { 60 } else { 5 });
        let start = Instant::now();
        loop {
            match plant.wait_arrivals(k, limit).expect("wait") {
                Wait::Ready => break,
                Wait::Late(_) => panic!("step {k}: the fan-in completed but woke no one in time"),
                Wait::Interrupted if start.elapsed() < limit => {}
                Wait::Interrupted | Wait::TimedOut => {
                    let missing = plant.missing(k);
                    timeouts.push((k, missing.clone()));
                    expected.retain(|id| !missing.contains(id));
                    break;
                }
            }
        }
        for &id in &expected {
            let got = plant.payload().answers[id as usize].load(Relaxed);
            assert_eq!(got, answer(k, id), "step {k}: answer of agent {id}");
        }
    }
    assert_eq!(
        timeouts,
        vec![(kill_at, vec![victim])],
        "only the killed agent's first missing step may time out"
    );
    for (id, p) in agents.into_iter().enumerate() {
        let Some(p) = p else { continue };
        let out = p.wait_output(Duration::from_secs(30));
        assert!(out.status.success(), "agent {id}:\n{}", text(&out));
        assert!(
            text(&out).contains(&format!("agent {id}: answered {steps} steps")),
            "agent {id}:\n{}",
            text(&out)
        );
    }
    drop(plant);
    let left = iox2_files(&prefix);
    assert!(left.is_empty(), "files left under the prefix: {left:?}");
}
