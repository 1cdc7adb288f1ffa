//! Minimal reproduction of a lost wake-up in iceoryx2 0.10's default event (`ipc` services:
//! a Unix datagram socket plus a shared notification state per listener), found by the
//! lockstep stress loop (docs/iceoryx2-notes.md, "Lost wake-ups with several notifiers").
//!
//! The race, in iceoryx2-cal 0.10 `event/common.rs`: a notifier moves the listener's state
//! IDLE → PENDING, sends its datagram, then PENDING → NOTIFIED. If the listener stores IDLE
//! after its previous wake, the notifier passes IDLE → PENDING and sends, the listener's
//! `empty_buffer` swallows that datagram, the listener blocks again, and only then the
//! notifier completes PENDING → NOTIFIED, the listener sleeps on an empty socket in state
//! NOTIFIED: every later notifier sees NOTIFIED and sends nothing. The listener wakes only at
//! its timeout. One listener with one notifier cannot hit it in lockstep (the notifier's next
//! notify waits for the listener's answer); the plant's command listener has n notifiers.
//!
//! The window is a preemption of the notifier between its `sendto` and its compare-exchange,
//! so this only shows up under CPU contention and not on every run. The test is ignored by
//! default because it measures iceoryx2, not this crate, and asserts the bug's absence. So
//! far it has NOT reproduced the bug: 2.6 million rounds of three threads beside a busy loop
//! on the 2-vCPU guest passed, while fleets of processes hit it about once in 150 runs (the
//! evidence is the fleet's step trace, docs/iceoryx2-notes.md). It is kept as the smallest
//! shape of the race, to run with more load or more notifiers:
//! `RACE_SECONDS=240 cargo test --release -p formation --test ipc iceoryx2_event_race -- --ignored
//! --nocapture`.

use iceoryx2::prelude::*;
use iceoryx2::service::ipc_threadsafe;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const NOTIFIERS: usize = 3;
/// A wait that took this long although every notifier had notified lost its wake-up.
const STALL: Duration = Duration::from_millis(200);

#[test]
#[ignore = "reproduces a race inside iceoryx2 0.10 under CPU load; run with --ignored"]
fn every_notification_wakes_a_listener_with_several_notifiers() {
    let seconds: u64 = std::env::var("RACE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let mut config = iceoryx2::config::Config::default();
    let prefix = format!("fmrace{}_", std::process::id());
    config.global.prefix = FileName::new(prefix.as_bytes()).expect("prefix");
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc_threadsafe::Service>()
        .expect("node");
    let service = node
        .service_builder(&ServiceName::new("race/event").expect("name"))
        .event()
        .max_notifiers(NOTIFIERS)
        .max_listeners(1)
        .open_or_create()
        .expect("event service");
    let listener = service.listener_builder().create().expect("listener");
    // The plant's side of the fleet in miniature: one "go" event to every notifier thread
    // (poses), one shared event back (commands), a round per step.
    let go = node
        .service_builder(&ServiceName::new("race/go").expect("name"))
        .event()
        .max_notifiers(1)
        .max_listeners(NOTIFIERS)
        .open_or_create()
        .expect("go service");
    let go_notifier = go.notifier_builder().create().expect("go notifier");
    let stop = Arc::new(AtomicBool::new(false));
    let notified = Arc::new(AtomicU64::new(0));
    let mut threads = Vec::new();
    for i in 0..NOTIFIERS {
        let notifier = service
            .notifier_builder()
            .default_event_id(EventId::new(i + 1))
            .create()
            .expect("notifier");
        let go_listener = go.listener_builder().create().expect("go listener");
        let (stop, notified) = (stop.clone(), notified.clone());
        threads.push(std::thread::spawn(move || {
            while !stop.load(Ordering::Acquire) {
                // A lost "go" only delays this thread: the next round's go wakes it.
                if go_listener
                    .timed_wait(|_| {}, Duration::from_millis(50))
                    .expect("go wait")
                    > 0
                {
                    notifier.notify().expect("notify");
                    notified.fetch_add(1, Ordering::AcqRel);
                }
            }
        }));
    }
    // Busy loops, as a build would: the race needs a notifier preempted after its sendto.
    for _ in 0..2 {
        let stop = stop.clone();
        threads.push(std::thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                std::hint::black_box(x);
            }
        }));
    }

    let end = Instant::now() + Duration::from_secs(seconds);
    let (mut rounds, mut lost) = (0u64, Vec::new());
    while Instant::now() < end {
        rounds += 1;
        go_notifier.notify().expect("go");
        let mut got = 0;
        let target = notified.load(Ordering::Acquire) + NOTIFIERS as u64;
        while got < NOTIFIERS as u64 {
            let t = Instant::now();
            let n = listener
                .timed_wait(|_| {}, Duration::from_secs(1))
                .expect("wait");
            let slept = t.elapsed();
            // Every notifier of the round had notified, yet this wait slept to its timeout.
            if n > 0 && slept >= STALL && notified.load(Ordering::Acquire) >= target {
                lost.push((rounds, slept, n));
            }
            got += n;
            if n == 0 && slept >= Duration::from_millis(900) {
                break; // a "go" was lost on the other side: start the next round
            }
        }
    }
    stop.store(true, Ordering::Release);
    for t in threads {
        t.join().expect("thread");
    }
    println!(
        "{rounds} rounds of {NOTIFIERS} notifications; {} wait(s) slept through pending \
         notifications (round, slept, events then taken): {lost:?}",
        lost.len()
    );
    assert!(lost.is_empty(), "iceoryx2 lost {} wake-up(s)", lost.len());
}
