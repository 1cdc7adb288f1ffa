//! Stress of the step gate (`formation::ipc::wake`) with threads: one plant, n agents, each on
//! its own mapping of the run's segment, many steps with random delays on both sides, an agent
//! that dies mid-run and one that answers late and twice. Every wait is bounded; the plant
//! asserts that no step is lost (every expected agent's command of step k is there when the
//! fan-in completes) and the agents that no released step is skipped.

use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::thread;
use std::time::Duration;

use formation::ipc::{AgentGate, Arrival, PlantGate, Wait};
use iceoryx2_bb_concurrency::atomic::AtomicU64;

#[path = "support/gate_board.rs"]
mod gate_board;
use gate_board::answer;

/// Room for up to 16 agents.
type Board = gate_board::Board<16>;

/// A small xorshift: delays only need to be irregular, not good random numbers.
struct Jitter(u64);

impl Jitter {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Mostly nothing, sometimes a spin, rarely a sleep: the interleavings a loaded machine
    /// makes.
    fn pause(&mut self) {
        match self.next() % 64 {
            0 => thread::sleep(Duration::from_micros(self.next() % 300)),
            1..=8 => thread::yield_now(),
            9..=16 => (0..self.next() % 2000).for_each(|_| std::hint::spin_loop()),
            _ => {}
        }
    }
}

fn prefix(tag: &str) -> String {
    format!("fmgatet{}_{tag}_", std::process::id())
}

/// Agent `id`: answers every step it sees until `last` (or until `die_at`, where it stops
/// without answering); returns the steps it answered.
fn agent(gate: AgentGate<Board>, last: u64, die_at: Option<u64>, seed: u64) -> Vec<u64> {
    let mut jitter = Jitter(seed);
    let mut seen = None;
    let mut answered = Vec::new();
    let id = gate.id();
    loop {
        let token = gate.token();
        if let Some(k) = gate.published().filter(|&k| Some(k) != seen) {
            if die_at == Some(k) {
                return answered;
            }
            let b = gate.payload();
            assert_eq!(b.value.load(Relaxed), k * 7, "agent {id}: data of step {k}");
            jitter.pause();
            b.answers[id as usize].store(answer(k, id), Relaxed);
            let arrival = gate.arrive(k).expect("arrive");
            assert!(
                matches!(arrival, Arrival::Counted | Arrival::Completed),
                "agent {id} step {k}: {arrival:?}"
            );
            answered.push(k);
            seen = Some(k);
            if k == last {
                return answered;
            }
            continue;
        }
        match gate.wait(token, Duration::from_secs(20)).expect("wait") {
            Wait::Ready | Wait::Interrupted => {}
            Wait::Late(_) => panic!("agent {id}: a release after {seen:?} woke no one for 20 s"),
            Wait::TimedOut => panic!("agent {id}: no step for 20 s after {seen:?}"),
        }
    }
}

#[test]
fn many_steps_with_random_delays_lose_none() {
    let (n, steps) = (6u32, 20_000u64);
    let p = prefix("many");
    let mut plant = PlantGate::<Board>::create(&p, "r", n).expect("plant gate");
    let agents: Vec<_> = (0..n)
        .map(|id| {
            let gate = AgentGate::<Board>::open(&p, "r", id).expect("agent gate");
            thread::spawn(move || agent(gate, steps - 1, None, 0x9e37_79b9 + u64::from(id)))
        })
        .collect();
    let mut jitter = Jitter(0x1234_5678);
    for k in 0..steps {
        assert_eq!(plant.arm(k, 0..n).expect("arm"), n);
        plant.payload().value.store(k * 7, Relaxed);
        plant.release(k).expect("release");
        jitter.pause();
        let w = plant
            .wait_arrivals(k, Duration::from_secs(20))
            .expect("wait");
        assert_eq!(w, Wait::Ready, "step {k}: missing {:?}", plant.missing(k));
        for id in 0..n {
            let got = plant.payload().answers[id as usize].load(Relaxed);
            assert_eq!(got, answer(k, id), "step {k}: answer of agent {id}");
        }
    }
    for (id, a) in agents.into_iter().enumerate() {
        let answered = a.join().expect("agent thread");
        assert_eq!(
            answered,
            (0..steps).collect::<Vec<_>>(),
            "agent {id} skipped a step"
        );
    }
}

#[test]
fn a_dead_agent_times_the_plant_out_once_and_the_others_lose_nothing() {
    let (n, steps, dies) = (4u32, 3_000u64, 1_000u64);
    let p = prefix("dead");
    let mut plant = PlantGate::<Board>::create(&p, "r", n).expect("plant gate");
    let agents: Vec<_> = (0..n)
        .map(|id| {
            let gate = AgentGate::<Board>::open(&p, "r", id).expect("agent gate");
            let die = (id == 2).then_some(dies);
            thread::spawn(move || agent(gate, steps - 1, die, 77 + u64::from(id)))
        })
        .collect();
    let mut expected: Vec<u32> = (0..n).collect();
    let mut timeouts = Vec::new();
    for k in 0..steps {
        plant.arm(k, expected.iter().copied()).expect("arm");
        plant.payload().value.store(k * 7, Relaxed);
        plant.release(k).expect("release");
        match plant
            .wait_arrivals(k, Duration::from_secs(2))
            .expect("wait")
        {
            Wait::Ready => {}
            Wait::Late(_) => panic!("step {k}: the fan-in completed but woke no one for 2 s"),
            Wait::TimedOut | Wait::Interrupted => {
                // The plant's policy: leave out who did not answer.
                let missing = plant.missing(k);
                timeouts.push((k, missing.clone()));
                expected.retain(|id| !missing.contains(id));
            }
        }
        for &id in &expected {
            let got = plant.payload().answers[id as usize].load(Relaxed);
            assert_eq!(got, answer(k, id), "step {k}: answer of agent {id}");
        }
    }
    // A slow agent could time out too on a loaded machine; the dead one must, at its step.
    assert!(
        timeouts.contains(&(dies, vec![2])),
        "the dead agent's step: {timeouts:?}"
    );
    for (id, a) in agents.into_iter().enumerate() {
        let answered = a.join().expect("agent thread");
        let want: Vec<u64> = if id == 2 {
            (0..dies).collect()
        } else {
            (0..steps).collect()
        };
        assert_eq!(answered, want, "agent {id}");
    }
}

#[test]
fn late_and_repeated_arrivals_race_the_plant_without_completing_a_step_early() {
    // A zombie arrives again and again for the previous step and twice for the current one
    // while the plant re-arms; the honest agent arrives once. A step may only complete
    // after the honest agent's answer is there.
    let (steps, n) = (20_000u64, 2u32);
    let p = prefix("zombie");
    let mut plant = PlantGate::<Board>::create(&p, "r", n).expect("plant gate");
    let honest = AgentGate::<Board>::open(&p, "r", 0).expect("agent 0");
    let zombie = AgentGate::<Board>::open(&p, "r", 1).expect("agent 1");
    let stop = Arc::new(AtomicU64::new(0));
    let z = {
        let stop = Arc::clone(&stop);
        thread::spawn(move || {
            let mut dup = 0u64;
            while stop.load(Relaxed) == 0 {
                if let Some(k) = zombie.published() {
                    for s in [k.saturating_sub(1), k, k] {
                        if zombie.arrive(s).expect("arrive") == Arrival::Duplicate {
                            dup += 1;
                        }
                    }
                }
                thread::yield_now();
            }
            dup
        })
    };
    let h = thread::spawn(move || agent(honest, steps - 1, None, 4242));
    let mut zombie_counted = 0;
    for k in 0..steps {
        let gate = &mut plant;
        // The zombie is expected every other step only.
        let set: &[u32] = if k % 2 == 0 { &[0, 1] } else { &[0] };
        gate.arm(k, set.iter().copied()).expect("arm");
        gate.payload().value.store(k * 7, Relaxed);
        gate.release(k).expect("release");
        loop {
            match gate
                .wait_arrivals(k, Duration::from_secs(20))
                .expect("wait")
            {
                Wait::Ready => break,
                Wait::Interrupted => {}
                Wait::Late(_) => panic!("step {k}: the fan-in completed but woke no one for 20 s"),
                Wait::TimedOut => panic!("step {k}: missing {:?}", gate.missing(k)),
            }
        }
        let got = gate.payload().answers[0].load(Relaxed);
        assert_eq!(
            got,
            answer(k, 0),
            "step {k} completed before the honest agent"
        );
        if k % 2 == 0 {
            zombie_counted += 1;
        }
    }
    stop.store(1, Relaxed);
    let dup = z.join().expect("zombie");
    assert_eq!(h.join().expect("honest").len() as u64, steps);
    assert!(dup > 0, "the zombie never arrived twice");
    assert_eq!(zombie_counted, steps / 2);
}
