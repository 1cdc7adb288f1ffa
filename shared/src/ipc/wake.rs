//! The step gate: one wake-up for all agents and one back to the plant per step, through two
//! futex words in a shared-memory segment of the run.
//!
//! The data of a step (poses, commands) moves elsewhere (iceoryx2 samples, or the gate's own
//! payload `T`); the gate only says "step k is out" and "everyone expected has answered k".
//! Each side sleeps on one 32-bit futex word (shared, not private, so it works across
//! processes), and each step costs one `FUTEX_WAKE` in each direction:
//!
//! - **broadcast**: the plant [`arm`](PlantGate::arm)s the fan-in of step k, publishes the
//!   step's data, then [`release`](PlantGate::release)s it: it stores k, increments the
//!   `generation` word and wakes every agent sleeping on it with one `FUTEX_WAKE(INT_MAX)`.
//! - **coalesced fan-in**: each agent publishes its answer, then
//!   [`arrive`](AgentGate::arrive)s for k: it marks its own slot and decrements a counter
//!   tagged with k; only the agent that takes it to zero increments the `done` word and wakes
//!   the plant (`FUTEX_WAKE(1)`), so the plant wakes once per step, not n times.
//!
//! # Shared words
//!
//! | word         | written by           | meaning                                                  |
//! |--------------|----------------------|----------------------------------------------------------|
//! | `generation` | plant (`fetch_add`)  | futex of the agents: +1 per release, never repeats soon  |
//! | `published`  | plant                | last released step + 1 (0: none yet)                     |
//! | `done`       | completing agent     | futex of the plant: +1 per completed fan-in              |
//! | `fanin`      | plant, agents (CAS)  | `(k as u32) << 32 \| agents still expected for step k`     |
//! | `slots[i]`   | plant, agent i (CAS) | `k \| PENDING` while agent i is expected for k, `k` once it arrived |
//!
//! # Why no wake-up is lost
//!
//! Both waits are eventcounts: the waiter loads the futex word, then checks its condition, and
//! sleeps with `FUTEX_WAIT(word, value it loaded)`. The kernel compares the word with that value
//! under the futex bucket lock and only then queues the waiter, and a waker always changes the
//! word *before* its `FUTEX_WAKE`. So either the change happened before the kernel's compare
//! (the wait returns `EAGAIN` at once and the loop re-checks), or the waiter is queued before
//! the wake and is woken by it. That is why the agents' word is a counter incremented on every
//! release rather than the step number: a value that did not change (step 0 after the initial
//! 0) would let a waiter that loaded it just before the release sleep through it.
//!
//! Memory ordering: the plant's `release` increments `generation` with `Release` after every
//! write of the step (the data, the armed fan-in); an agent loads it with `Acquire`, so once it
//! sees the new generation it sees the data and the armed slots. An agent's `arrive` CASes its
//! slot and the tagged counter with `AcqRel`; the CASes of one step form one release sequence
//! on `fanin`, and the plant's `Acquire` load that reads the final `(k, 0)` synchronises with
//! every agent of the step, so it sees every agent's writes made before its `arrive` (its
//! command). The completing agent increments `done` with `Release` after its CAS, and the plant
//! loads `done` (`Acquire`) *before* it checks `fanin`: if it loaded the new `done` it sees the
//! completion, and if it loaded the old one its futex wait cannot sleep through the wake.
//! `arm` stores the tagged counter before the slots (`Release`), so an agent that finds its
//! slot armed for k also finds the counter tagged with k.
//!
//! # Faults
//!
//! - Every wait takes a timeout and returns [`Wait::TimedOut`] at it, or [`Wait::Late`] if what
//!   it waited for was there when the kernel ended the sleep at the timeout (a wake-up lost or
//!   not yet sent); a signal that interrupts the futex (`EINTR`) returns [`Wait::Interrupted`].
//!   Either way the caller re-checks its data and decides: nothing here loops forever.
//! - A dead or absent agent never completes the fan-in, so the plant's wait times out; the
//!   plant leaves it out of the next `arm` if its policy says so. [`PlantGate::missing`]
//!   names who did not arrive.
//! - An agent arriving twice for k finds its slot already `k` ([`Arrival::Duplicate`]); one
//!   arriving for an older step, or one the plant did not expect, finds no `k | PENDING` in its
//!   slot ([`Arrival::NotExpected`]); one whose slot was armed but whose counter CAS comes after
//!   the plant re-armed sees another tag and is not counted either. None of them can
//!   decrement another step's counter, so none can complete a step early.
//!
//! # Segment
//!
//! One POSIX shared-memory segment per run, built with iceoryx2's own
//! `iceoryx2_cal::dynamic_storage::posix_shared_memory` (which hands out `&T` of the shared
//! `T` safely), named under the fleet's iceoryx2 prefix: `/dev/shm/<prefix><type hash>_<run>.step_gate`,
//! so prefix isolation and prefix cleanup cover it. Every side opens it with `open_or_create`
//! (start order does not matter); the plant takes ownership and resets the words, so a segment
//! left by a crashed plant is reused, and the plant's clean exit removes it.

use core::sync::atomic::Ordering;
use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{FileName, SemanticString, ZeroCopySend};
use iceoryx2_bb_concurrency::atomic::{AtomicU32, AtomicU64};
use iceoryx2_cal::dynamic_storage::posix_shared_memory::{Builder, Configuration, Storage};
use iceoryx2_cal::dynamic_storage::{
    DynamicStorage, DynamicStorageBuilder, DynamicStorageOpenOrCreateError,
};
use iceoryx2_cal::named_concept::{
    NamedConceptBuilder, NamedConceptConfiguration, NamedConceptMgmt,
};
use rustix::io::Errno;
use rustix::thread::futex;

use super::{Deadline, FleetPayload, MAX_FLEET};

/// Agents one gate can hold (the fleet's largest size).
pub const GATE_MAX_AGENTS: u32 = MAX_FLEET;

const SLOTS: usize = MAX_FLEET as usize;

/// Marks a slot whose agent is expected and has not arrived yet.
const PENDING: u64 = 1 << 63;

/// The plant word of a segment that a leaving agent is removing (no plant on this host).
const REMOVING: u32 = u32::MAX;

/// The plant word after an agent took over the segment of a plant that died (SIGKILL): no
/// plant, like 0, but not a plant that left, so agents do not take it for the end of the run.
const PLANT_DIED: u32 = u32::MAX - 1;

/// Suffix of the gate's shared-memory file.
const SUFFIX: &[u8] = b".step_gate";

/// How long an open waits for a peer that is creating the segment at the same moment.
const OPEN_TIMEOUT: Duration = Duration::from_secs(2);

/// Errors of the step gate.
#[derive(Debug, thiserror::Error)]
pub enum WakeError {
    /// The prefix or run cannot name a shared-memory file.
    #[error("cannot name the step gate of run {run:?} under prefix {prefix:?}: use 1..=64 characters of [A-Za-z0-9_-] each")]
    InvalidName {
        /// The iceoryx2 prefix.
        prefix: String,
        /// The run name.
        run: String,
    },
    /// The fleet size is outside 1..=[`GATE_MAX_AGENTS`].
    #[error("step gate: fleet size n = {n} is not supported (1..={GATE_MAX_AGENTS})")]
    InvalidFleetSize {
        /// Requested size.
        n: u32,
    },
    /// An agent id is not below the gate's capacity (or the plant's n).
    #[error("step gate: agent id {id} is out of range (n = {n})")]
    InvalidAgentId {
        /// The id.
        id: u32,
        /// The bound it broke.
        n: u32,
    },
    /// A step number does not fit the slot encoding (k < 2^63).
    #[error("step gate: step {k} is out of range (k < 2^63)")]
    InvalidStep {
        /// The step.
        k: u64,
    },
    /// The plant waited for a step it did not arm.
    #[error("step gate: waiting for step {k}, but the armed step is {armed:?}")]
    NotArmed {
        /// The step waited for.
        k: u64,
        /// The step armed last.
        armed: Option<u64>,
    },
    /// Opening or creating the shared-memory segment failed.
    #[error("cannot open or create the step gate {name:?}: {source:?}")]
    Segment {
        /// The segment's file name.
        name: String,
        /// iceoryx2's reason.
        source: DynamicStorageOpenOrCreateError,
    },
    /// A futex call failed for a reason other than a timeout, a signal or a changed word.
    #[error("step gate: futex {op} failed: {source}")]
    Futex {
        /// "wait" or "wake".
        op: &'static str,
        /// The kernel's reason.
        source: std::io::Error,
    },
}

/// How a bounded wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// What was waited for happened (agents: the generation moved on; plant: the fan-in of
    /// the step completed).
    Ready,
    /// The timeout passed first.
    TimedOut,
    /// What was waited for had happened, but the sleep ended only at its timeout, the
    /// `Instant` it ran out at: its wake-up was lost, or the waker had not yet sent it
    /// (preempted between the change and its `FUTEX_WAKE`). The data is there, as with
    /// [`Wait::Ready`]; the caller counts it (a change after the deadline owed no wake-up).
    Late(Instant),
    /// A signal interrupted the wait (`EINTR`): check for a shutdown request, then re-check.
    Interrupted,
}

/// What an agent's [`AgentGate::arrive`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// Counted; others are still expected.
    Counted,
    /// Counted as the last expected agent: this call woke the plant.
    Completed,
    /// This agent had already arrived for this step; not counted again.
    Duplicate,
    /// The plant does not (or no longer) expect this agent for this step: an old step, a step
    /// not armed yet, or an agent left out of the expected set. Not counted.
    NotExpected,
}

/// A generation the agent has seen, for [`AgentGate::wait`]: take it *before* checking the
/// data, wait on it *after* finding nothing new.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Token(u32);

/// The gate's words, each hot word on its own cache line so the plant's and the agents'
/// traffic do not share one.
#[derive(Debug, ZeroCopySend)]
#[type_name("formation::StepGateWordsV2")]
#[repr(C)]
struct Words {
    generation: AtomicU32,
    plant: AtomicU32,
    published: AtomicU64,
    _line0: [u64; 6],
    done: AtomicU32,
    _pad1: u32,
    fanin: AtomicU64,
    _line1: [u64; 6],
    slots: [AtomicU64; SLOTS],
    joined: [AtomicU32; SLOTS],
}

impl Words {
    fn new() -> Self {
        Self {
            generation: AtomicU32::new(0),
            plant: AtomicU32::new(0),
            published: AtomicU64::new(0),
            _line0: [0; 6],
            done: AtomicU32::new(0),
            _pad1: 0,
            fanin: AtomicU64::new(0),
            _line1: [0; 6],
            slots: core::array::from_fn(|_| AtomicU64::new(0)),
            joined: core::array::from_fn(|_| AtomicU32::new(0)),
        }
    }
}

/// What the segment holds: the gate's words and a payload `T` the users share (the unit type
/// when the data moves elsewhere, e.g. through iceoryx2).
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
struct Shared<T: ZeroCopySend> {
    words: Words,
    payload: T,
}

/// Bounds of a payload that can live in the gate's segment: plain shared data (atomics),
/// `#[repr(C)]`, no `Drop`, and a constructor for whoever creates the segment.
pub trait GatePayload: Debug + Default + Send + Sync + ZeroCopySend {}

impl<T: Debug + Default + Send + Sync + ZeroCopySend> GatePayload for T {}

fn fanin_word(k: u64, remaining: u32) -> u64 {
    (u64::from(k as u32) << 32) | u64::from(remaining)
}

/// The segment's name under `prefix`: iceoryx2's file naming puts the prefix first, so
/// `/dev/shm/<prefix><type hash>_<run>.step_gate`.
fn segment_config<T: GatePayload>(
    prefix: &str,
    run: &str,
) -> Result<(FileName, Configuration<Shared<T>>), WakeError> {
    let invalid = || WakeError::InvalidName {
        prefix: prefix.to_owned(),
        run: run.to_owned(),
    };
    if !super::valid_token(prefix) || !super::valid_token(run) {
        return Err(invalid());
    }
    let prefix = FileName::new(prefix.as_bytes()).map_err(|_| invalid())?;
    let suffix = FileName::new(SUFFIX).map_err(|_| invalid())?;
    let name = FileName::new(run.as_bytes()).map_err(|_| invalid())?;
    let cfg = Configuration::default().prefix(&prefix).suffix(&suffix);
    Ok((name, cfg))
}

/// Removes every step gate segment (of the fleet's payload type) under `prefix`, for the last
/// process of a prefix, when no node of it is left: a gate then serves no one, and a SIGKILLed
/// fleet's would otherwise stay in `/dev/shm` (the next launch's cleanup of dead nodes only
/// knows iceoryx2's own files). Returns how many it removed.
pub(crate) fn remove_unused_segments(prefix: &str) -> Result<usize, WakeError> {
    let (_, cfg) = segment_config::<FleetPayload>(prefix, "any")?;
    let names =
        <Storage<Shared<FleetPayload>> as NamedConceptMgmt>::list_cfg(&cfg).unwrap_or_default();
    let mut removed = 0;
    for name in &names {
        // SAFETY: no node of the prefix exists (the caller checked), so no process of it has
        // the segment mapped; removal only unlinks its name.
        #[allow(unsafe_code)]
        let res =
            unsafe { <Storage<Shared<FleetPayload>> as NamedConceptMgmt>::remove_cfg(name, &cfg) };
        if res.unwrap_or(false) {
            removed += 1;
        }
    }
    Ok(removed)
}

fn open_segment<T: GatePayload>(
    prefix: &str,
    run: &str,
    owner: bool,
) -> Result<Storage<Shared<T>>, WakeError> {
    let (name, cfg) = segment_config::<T>(prefix, run)?;
    Builder::<Shared<T>>::new(&name)
        .config(&cfg)
        .has_ownership(owner)
        .timeout(OPEN_TIMEOUT)
        .initializer(|value, _| {
            value.write(Shared {
                words: Words::new(),
                payload: T::default(),
            });
            true
        })
        .open_or_create()
        .map_err(|source| WakeError::Segment {
            name: format!("{prefix}<type hash>_{run}.step_gate"),
            source,
        })
}

fn timespec(d: Duration) -> futex::Timespec {
    futex::Timespec {
        tv_sec: d.as_secs().min(i64::MAX as u64) as i64,
        tv_nsec: i64::from(d.subsec_nanos()),
    }
}

/// Polls `ready` for up to `spin`; whether it became true.
fn spin_until(spin: Duration, mut ready: impl FnMut() -> bool) -> bool {
    if spin.is_zero() {
        return false;
    }
    let start = Instant::now();
    loop {
        for _ in 0..32 {
            if ready() {
                return true;
            }
            core::hint::spin_loop();
        }
        if start.elapsed() >= spin {
            return false;
        }
    }
}

/// Waits a [`YieldPoll`] sleeps at once after one of its yields lost the CPU to a hog.
const CONTENDED_SKIP: u32 = 1000;

/// A yield that gave the CPU away for longer than this gave it to a process that ran out a
/// scheduler slice (a hog): the fleet's own processes hand it back within tens to hundreds of
/// µs, a busy loop here after about 4 ms.
const CONTENDED_YIELD: Duration = Duration::from_millis(1);

/// A `sched_yield` poll before a futex sleep, which steps aside when the CPU is contended. A
/// process that yields stays runnable: when a CPU hog shares its vCPU (a build, another fleet),
/// the hog runs out its slice (milliseconds) before the poller is picked again, where a sleeper
/// woken by the futex would have preempted it. Two busy loops beside a 4-robot lockstep fleet
/// took its p50 from 31-38 µs to 3 973-3 983 µs with a 20 µs agent poll that did not step
/// aside (docs/benchmarks.md). So once a yield took longer than [`CONTENDED_YIELD`], the next
/// [`CONTENDED_SKIP`] waits sleep at once, and the poll is tried again after them.
#[derive(Debug, Default)]
struct YieldPoll {
    poll: Duration,
    skip: std::cell::Cell<u32>,
}

impl YieldPoll {
    /// Polls `ready` with `sched_yield` between checks for up to the poll (at most `timeout`);
    /// whether it became true.
    fn until(&self, timeout: Duration, mut ready: impl FnMut() -> bool) -> bool {
        let poll = self.poll.min(timeout);
        if poll.is_zero() {
            return false;
        }
        if let Some(left) = self.skip.get().checked_sub(1) {
            self.skip.set(left);
            return false;
        }
        // One clock read per yield: the reading after a yield is the next one's "before".
        let start = Instant::now();
        let mut before = start;
        loop {
            if ready() {
                return true;
            }
            if before.duration_since(start) >= poll {
                return false;
            }
            std::thread::yield_now();
            let after = Instant::now();
            if after.duration_since(before) > CONTENDED_YIELD {
                self.skip.set(CONTENDED_SKIP);
                return ready();
            }
            before = after;
        }
    }
}

/// Sleeps on `word` until `ready(value of word)` holds or `timeout` passes. `ready` is checked
/// after each load of the word and before each sleep (see the module docs for why that order
/// loses no wake-up).
fn futex_wait_until(
    word: &core::sync::atomic::AtomicU32,
    timeout: Duration,
    mut ready: impl FnMut(u32) -> bool,
) -> Result<Wait, WakeError> {
    // The clock is read where the word did not do: a wake-up that brought what was waited for
    // needs no reading.
    let mut deadline = Deadline::after(timeout);
    // Whether the kernel ended the last sleep at its timeout rather than by a wake-up.
    let mut ran_out = false;
    loop {
        let seen = word.load(Ordering::Acquire);
        if ready(seen) {
            return Ok(if ran_out {
                Wait::Late(deadline.at())
            } else {
                Wait::Ready
            });
        }
        let left = deadline.left();
        if left.is_zero() {
            return Ok(Wait::TimedOut);
        }
        match futex::wait(word, futex::Flags::empty(), seen, Some(&timespec(left))) {
            // Woken, or the word changed before the kernel compared it: re-check. A timeout
            // re-checks too, and the deadline then ends the loop.
            Ok(()) | Err(Errno::AGAIN) => ran_out = false,
            Err(Errno::TIMEDOUT) => ran_out = true,
            Err(Errno::INTR) => {
                let seen = word.load(Ordering::Acquire);
                return Ok(if ready(seen) {
                    Wait::Ready
                } else {
                    Wait::Interrupted
                });
            }
            Err(e) => {
                return Err(WakeError::Futex {
                    op: "wait",
                    source: e.into(),
                })
            }
        }
    }
}

fn wake(word: &core::sync::atomic::AtomicU32, count: u32) -> Result<usize, WakeError> {
    futex::wake(word, futex::Flags::empty(), count).map_err(|e| WakeError::Futex {
        op: "wake",
        source: e.into(),
    })
}

/// The plant's side of the gate: arms, releases and waits for each step.
///
/// ```no_run
/// # fn demo() -> Result<(), formation::ipc::WakeError> {
/// use std::time::Duration;
/// use formation::ipc::{PlantGate, Wait};
/// let mut gate = PlantGate::<()>::create("fleet_prefix", "run-1", 4)?;
/// for k in 0..100 {
///     gate.arm(k, 0..4)?;          // before the step's data is visible
///     // ... publish the poses of step k ...
///     gate.release(k)?;            // one FUTEX_WAKE for all agents
///     match gate.wait_arrivals(k, Duration::from_secs(5))? {
///         Wait::Ready | Wait::Late(_) => { /* all 4 answered: take the commands */ }
///         Wait::TimedOut | Wait::Interrupted => { /* re-check; gate.missing(k) names who */ }
///     }
/// }
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct PlantGate<T: GatePayload = ()> {
    storage: Storage<Shared<T>>,
    n: u32,
    epoch: u32,
    armed: Option<u64>,
    /// Who was expected for the armed step (a bit per id): a slot not armed keeps a stale step.
    expected: [u64; SLOTS / 64],
    spin: Duration,
    yield_poll: YieldPoll,
}

impl<T: GatePayload> PlantGate<T> {
    /// Opens (or creates) the gate of `run` under the iceoryx2 `prefix` for `n` agents, takes
    /// ownership of it (dropping the gate removes the segment) and resets it: no step
    /// released, none armed.
    pub fn create(prefix: &str, run: &str, n: u32) -> Result<Self, WakeError> {
        if n == 0 || n > GATE_MAX_AGENTS {
            return Err(WakeError::InvalidFleetSize { n });
        }
        let storage = open_segment::<T>(prefix, run, true)?;
        storage.acquire_ownership();
        let w = &storage.get().words;
        for s in &w.slots {
            s.store(0, Ordering::Relaxed);
        }
        w.fanin.store(0, Ordering::Relaxed);
        // A new epoch (never 0): agents that joined a crashed plant's gate must join again.
        let epoch = match w.plant.load(Ordering::Relaxed) {
            PLANT_DIED | REMOVING => 1,
            e => e.wrapping_add(1).max(1),
        };
        w.plant.store(epoch, Ordering::Relaxed);
        // Release: an agent that sees published = 0 after this sees the cleared slots.
        w.published.store(0, Ordering::Release);
        // The generation is never reset: a waiter that loaded an old value must see a change.
        w.generation.fetch_add(1, Ordering::Release);
        wake(&w.generation, i32::MAX as u32)?;
        Ok(Self {
            storage,
            n,
            epoch,
            armed: None,
            expected: [0; SLOTS / 64],
            spin: Duration::ZERO,
            yield_poll: YieldPoll::default(),
        })
    }

    /// Polls with `sched_yield` for up to `poll` before sleeping in
    /// [`PlantGate::wait_arrivals`] (default: none): gives the CPU to an agent that is ready
    /// to run, and returns without a futex sleep and wake when the fan-in completes meanwhile.
    pub fn set_yield_poll(&mut self, poll: Duration) {
        self.yield_poll.poll = poll;
    }

    /// Arms step `k` (see [`PlantGate::arm`]) for the agents that have joined this plant's
    /// gate ([`PlantGate::joined`]); returns how many.
    pub fn arm_joined(&mut self, k: u64) -> Result<u32, WakeError> {
        let mut ids = [0u32; SLOTS];
        let mut m = 0;
        for id in 0..self.n {
            if self.joined(id) {
                ids[m] = id;
                m += 1;
            }
        }
        self.arm(k, ids[..m].iter().copied())
    }

    /// Whether agent `id` has joined this plant's gate ([`AgentGate::join`]) and so arrives
    /// on it; agents that have not (remote ones behind a bridge, or not started yet) answer
    /// only through the commands service.
    pub fn joined(&self, id: u32) -> bool {
        id < self.n && self.words().joined[id as usize].load(Ordering::Acquire) == self.epoch
    }

    /// Polls for up to `spin` before sleeping in [`PlantGate::wait_arrivals`] (default: none).
    pub fn with_spin(mut self, spin: Duration) -> Self {
        self.spin = spin;
        self
    }

    fn words(&self) -> &Words {
        &self.storage.get().words
    }

    /// The payload shared with the agents.
    pub fn payload(&self) -> &T {
        &self.storage.get().payload
    }

    /// Fleet size this gate was created for.
    pub fn n(&self) -> u32 {
        self.n
    }

    /// Arms the fan-in of step `k` for the agents `expected` (ids below n; duplicates count
    /// once) and returns how many are expected. Call it **before** any data of step k can
    /// reach an agent: an agent that arrives for k before this is not counted. Arming a new
    /// step ends the fan-in of the previous one (late arrivals for it are not counted).
    pub fn arm(
        &mut self,
        k: u64,
        expected: impl IntoIterator<Item = u32>,
    ) -> Result<u32, WakeError> {
        if k >= PENDING {
            return Err(WakeError::InvalidStep { k });
        }
        let mut set = [0u64; SLOTS / 64];
        let mut count = 0u32;
        for id in expected {
            if id >= self.n {
                return Err(WakeError::InvalidAgentId { id, n: self.n });
            }
            let (word, bit) = ((id / 64) as usize, 1u64 << (id % 64));
            if set[word] & bit == 0 {
                set[word] |= bit;
                count += 1;
            }
        }
        let w = self.words();
        // The counter first, then the slots with Release: an agent that finds its slot armed
        // for k also finds the counter tagged with k.
        w.fanin.store(fanin_word(k, count), Ordering::Relaxed);
        for id in 0..self.n as usize {
            if set[id / 64] & (1 << (id % 64)) != 0 {
                w.slots[id].store(k | PENDING, Ordering::Release);
            }
        }
        self.armed = Some(k);
        self.expected = set;
        Ok(count)
    }

    /// Releases step `k` to the agents: records it as published and wakes every agent
    /// sleeping in [`AgentGate::wait`] with one `FUTEX_WAKE`. Call it after the step's data
    /// is written (sent). Returns how many sleepers the kernel woke.
    pub fn release(&self, k: u64) -> Result<usize, WakeError> {
        let w = self.words();
        w.published.store(k + 1, Ordering::Release);
        w.generation.fetch_add(1, Ordering::Release);
        wake(&w.generation, i32::MAX as u32)
    }

    /// Whether every agent expected for step `k` has arrived.
    pub fn complete(&self, k: u64) -> bool {
        self.words().fanin.load(Ordering::Acquire) == fanin_word(k, 0)
    }

    /// Waits until every agent expected for the armed step `k` has arrived, at most
    /// `timeout` (after an optional spin, see [`PlantGate::with_spin`]).
    pub fn wait_arrivals(&self, k: u64, timeout: Duration) -> Result<Wait, WakeError> {
        if self.armed != Some(k) {
            return Err(WakeError::NotArmed {
                k,
                armed: self.armed,
            });
        }
        if spin_until(self.spin.min(timeout), || self.complete(k)) {
            return Ok(Wait::Ready);
        }
        if self.yield_poll.until(timeout, || self.complete(k)) {
            return Ok(Wait::Ready);
        }
        let w = self.words();
        futex_wait_until(&w.done, timeout, |_| self.complete(k))
    }

    /// Agents still expected for the armed step `k` (None if `k` is not the armed step).
    pub fn remaining(&self, k: u64) -> Option<u32> {
        let v = self.words().fanin.load(Ordering::Acquire);
        (self.armed == Some(k) && v >> 32 == u64::from(k as u32)).then_some(v as u32)
    }

    /// Whether agent `id` was expected for the armed step `k` and has arrived.
    pub fn arrived(&self, id: u32, k: u64) -> bool {
        id < self.n
            && self.armed == Some(k)
            && self.expected[id as usize / 64] & (1 << (id % 64)) != 0
            && self.words().slots[id as usize].load(Ordering::Acquire) == k
    }

    /// The ids expected for step `k` that have not arrived, for a stall report.
    pub fn missing(&self, k: u64) -> Vec<u32> {
        let w = self.words();
        (0..self.n)
            .filter(|&id| w.slots[id as usize].load(Ordering::Acquire) == k | PENDING)
            .collect()
    }
}

impl<T: GatePayload> PlantGate<T> {
    /// Says the plant is gone (epoch 0) and wakes every agent sleeping on the gate, so they
    /// stop waiting on it at once; for the agents on it, the end of the run. Only the first
    /// call does anything (the drop calls it too).
    pub fn leave(&mut self) {
        if self.epoch == 0 {
            return;
        }
        self.epoch = 0;
        let w = self.words();
        w.plant.store(0, Ordering::Release);
        w.generation.fetch_add(1, Ordering::Release);
        if let Err(e) = wake(&w.generation, i32::MAX as u32) {
            tracing::warn!("step gate: waking the agents on the plant's exit failed: {e}");
        }
    }
}

impl<T: GatePayload> Drop for PlantGate<T> {
    fn drop(&mut self) {
        self.leave();
    }
}

/// One agent's side of the gate: waits for releases and arrives after answering.
///
/// ```no_run
/// # fn demo() -> Result<(), formation::ipc::WakeError> {
/// use std::time::Duration;
/// use formation::ipc::{AgentGate, Wait};
/// let gate = AgentGate::<()>::open("fleet_prefix", "run-1", 2)?;
/// let mut last = None;
/// loop {
///     let token = gate.token();                    // before checking the data
///     if let Some(k) = gate.published().filter(|&k| Some(k) != last) {
///         // ... read the poses of step k, publish the command ...
///         gate.arrive(k)?;                         // the last one wakes the plant
///         last = Some(k);
///         continue;
///     }
///     match gate.wait(token, Duration::from_secs(5))? {
///         Wait::Ready => {}
///         Wait::Late(_) => { /* released, but the sleep ran out: count a late wake-up */ }
///         // timed out or interrupted: check the plant is alive, a shutdown request, ...
///         Wait::TimedOut | Wait::Interrupted => {}
///     }
/// }
/// # }
/// ```
#[derive(Debug)]
pub struct AgentGate<T: GatePayload = ()> {
    storage: Storage<Shared<T>>,
    id: u32,
    spin: Duration,
    yield_poll: YieldPoll,
}

impl<T: GatePayload> AgentGate<T> {
    /// Opens (or creates, if the plant is not there yet) the gate of `run` under `prefix` as
    /// agent `id` (0-based, below [`GATE_MAX_AGENTS`]; the plant only counts ids below its n).
    pub fn open(prefix: &str, run: &str, id: u32) -> Result<Self, WakeError> {
        if id >= GATE_MAX_AGENTS {
            return Err(WakeError::InvalidAgentId {
                id,
                n: GATE_MAX_AGENTS,
            });
        }
        let storage = open_segment::<T>(prefix, run, false)?;
        Ok(Self {
            storage,
            id,
            spin: Duration::ZERO,
            yield_poll: YieldPoll::default(),
        })
    }

    /// Polls for up to `spin` before sleeping in [`AgentGate::wait`] (default: none).
    pub fn with_spin(mut self, spin: Duration) -> Self {
        self.spin = spin;
        self
    }

    /// Polls with `sched_yield` for up to `poll` before sleeping in [`AgentGate::wait`]
    /// (after the spin, if any; default: none).
    pub fn set_yield_poll(&mut self, poll: Duration) {
        self.yield_poll.poll = poll;
    }

    fn words(&self) -> &Words {
        &self.storage.get().words
    }

    /// The payload shared with the plant.
    pub fn payload(&self) -> &T {
        &self.storage.get().payload
    }

    /// This agent's id.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The epoch of the plant that holds the gate now (0: no plant; a new one per plant).
    pub fn plant_epoch(&self) -> u32 {
        match self.words().plant.load(Ordering::Acquire) {
            REMOVING | PLANT_DIED => 0,
            e => e,
        }
    }

    /// Whether the gate has no plant because its plant died (an agent took the segment over
    /// with [`AgentGate::take_over_removal`]), rather than because it left.
    pub fn plant_died(&self) -> bool {
        self.words().plant.load(Ordering::Acquire) == PLANT_DIED
    }

    /// Joins the gate of the plant of `epoch` (from [`AgentGate::plant_epoch`]): from the
    /// next step it arms, that plant expects this agent's [`AgentGate::arrive`] instead of a
    /// wake-up through the commands service.
    pub fn join(&self, epoch: u32) {
        self.words().joined[self.id as usize].store(epoch, Ordering::Release);
    }

    /// After the plant of `epoch` died without removing the gate (SIGKILL): takes the
    /// segment over so that dropping this gate removes it. Only one agent wins (a CAS of the
    /// epoch to "plant died"); returns whether it was this one.
    pub fn take_over_removal(&self, epoch: u32) -> bool {
        // Epoch 0 (no plant ever held it here: the plant is remote) becomes REMOVING, so that
        // one leaving agent removes a segment that only agents used.
        let to = if epoch == 0 { REMOVING } else { PLANT_DIED };
        let won = self
            .words()
            .plant
            .compare_exchange(epoch, to, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if won {
            self.storage.acquire_ownership();
        }
        won
    }

    /// The current generation, to wait on after checking the data.
    pub fn token(&self) -> Token {
        Token(self.words().generation.load(Ordering::Acquire))
    }

    /// The step the plant released last (None before the first).
    pub fn published(&self) -> Option<u64> {
        self.words()
            .published
            .load(Ordering::Acquire)
            .checked_sub(1)
    }

    /// Waits until the plant releases a step after `token` was taken, at most `timeout`
    /// (after an optional spin, see [`AgentGate::with_spin`]). Returns at once if it already
    /// has. [`Wait::Ready`] says only that something was released: re-check the data.
    pub fn wait(&self, token: Token, timeout: Duration) -> Result<Wait, WakeError> {
        let w = self.words();
        if spin_until(self.spin.min(timeout), || {
            w.generation.load(Ordering::Acquire) != token.0
        }) {
            return Ok(Wait::Ready);
        }
        if self
            .yield_poll
            .until(timeout, || w.generation.load(Ordering::Acquire) != token.0)
        {
            return Ok(Wait::Ready);
        }
        futex_wait_until(&w.generation, timeout, |g| g != token.0)
    }

    /// Marks this agent's arrival for step `k`, after its answer is published. The agent that
    /// completes the expected set wakes the plant ([`Arrival::Completed`]).
    pub fn arrive(&self, k: u64) -> Result<Arrival, WakeError> {
        if k >= PENDING {
            return Err(WakeError::InvalidStep { k });
        }
        let w = self.words();
        match w.slots[self.id as usize].compare_exchange(
            k | PENDING,
            k,
            Ordering::AcqRel,
            Ordering::Acquire,
        ) {
            Ok(_) => {}
            Err(now) if now == k => return Ok(Arrival::Duplicate),
            Err(_) => return Ok(Arrival::NotExpected),
        }
        let tag = u64::from(k as u32);
        let counted = w
            .fanin
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |v| {
                (v >> 32 == tag && v as u32 > 0).then(|| v - 1)
            });
        match counted {
            Ok(v) if v as u32 == 1 => {
                w.done.fetch_add(1, Ordering::Release);
                wake(&w.done, 1)?;
                Ok(Arrival::Completed)
            }
            Ok(_) => Ok(Arrival::Counted),
            // The plant re-armed between our slot and our count: it no longer waits for k.
            Err(_) => Ok(Arrival::NotExpected),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prefix(tag: &str) -> String {
        format!("fmgate{}_{tag}_", std::process::id())
    }

    #[test]
    fn arrived_means_expected_for_the_armed_step_and_there() {
        let p = prefix("arrived");
        let mut plant = PlantGate::<()>::create(&p, "r", 3).expect("plant gate");
        let a: Vec<AgentGate> = (0..3)
            .map(|i| AgentGate::open(&p, "r", i).expect("agent gate"))
            .collect();
        // Agent 2 is not armed for step 0: its slot still says 0 from the reset.
        plant.arm(0, [0, 1]).expect("arm");
        plant.release(0).expect("release");
        assert_eq!(a[0].arrive(0).expect("arrive"), Arrival::Counted);
        assert!(plant.arrived(0, 0));
        assert!(!plant.arrived(1, 0), "armed, not arrived");
        assert!(!plant.arrived(2, 0), "not armed for step 0");
        assert!(!plant.arrived(0, 1), "step 1 is not armed");
        plant.arm(1, [0, 1, 2]).expect("arm");
        assert!(!plant.arrived(0, 1), "armed again, not arrived");
        assert_eq!(a[2].arrive(1).expect("arrive"), Arrival::Counted);
        assert!(plant.arrived(2, 1));
    }

    #[test]
    fn a_step_completes_only_when_every_expected_agent_arrived_once() {
        let p = prefix("once");
        let mut plant = PlantGate::<()>::create(&p, "r", 3).expect("plant gate");
        let a: Vec<AgentGate> = (0..3)
            .map(|i| AgentGate::open(&p, "r", i).expect("agent gate"))
            .collect();
        assert_eq!(plant.arm(0, [0, 1, 1, 2]).expect("arm"), 3);
        plant.release(0).expect("release");
        assert_eq!(a[0].published(), Some(0));
        assert_eq!(a[0].arrive(0).expect("arrive"), Arrival::Counted);
        assert_eq!(a[0].arrive(0).expect("arrive"), Arrival::Duplicate);
        assert_eq!(plant.remaining(0), Some(2));
        assert_eq!(
            plant
                .wait_arrivals(0, Duration::from_millis(20))
                .expect("wait"),
            Wait::TimedOut
        );
        assert_eq!(plant.missing(0), vec![1, 2]);
        assert_eq!(a[1].arrive(0).expect("arrive"), Arrival::Counted);
        assert_eq!(a[2].arrive(0).expect("arrive"), Arrival::Completed);
        assert_eq!(
            plant.wait_arrivals(0, Duration::ZERO).expect("wait"),
            Wait::Ready
        );
        assert!(plant.missing(0).is_empty());
    }

    #[test]
    fn late_unexpected_and_early_arrivals_are_not_counted() {
        let p = prefix("late");
        let mut plant = PlantGate::<()>::create(&p, "r", 2).expect("plant gate");
        let a0 = AgentGate::<()>::open(&p, "r", 0).expect("agent 0");
        let a1 = AgentGate::<()>::open(&p, "r", 1).expect("agent 1");
        // Step 5 armed for both; agent 1 never answers (dead), the plant gives up.
        plant.arm(5, [0, 1]).expect("arm");
        assert_eq!(a0.arrive(5).expect("arrive"), Arrival::Counted);
        assert_eq!(
            plant
                .wait_arrivals(5, Duration::from_millis(10))
                .expect("wait"),
            Wait::TimedOut
        );
        // Step 6 only expects agent 0: agent 1's late answer to 5 and its answer to 6 do not
        // count, nor does an arrival for a step not armed yet.
        plant.arm(6, [0]).expect("arm");
        assert_eq!(a1.arrive(5).expect("arrive"), Arrival::NotExpected);
        assert_eq!(a1.arrive(6).expect("arrive"), Arrival::NotExpected);
        assert_eq!(a0.arrive(7).expect("arrive"), Arrival::NotExpected);
        assert_eq!(plant.remaining(6), Some(1));
        assert_eq!(a0.arrive(6).expect("arrive"), Arrival::Completed);
        assert!(plant.complete(6));
        assert!(matches!(
            plant.wait_arrivals(5, Duration::ZERO),
            Err(WakeError::NotArmed { k: 5, .. })
        ));
        assert!(matches!(
            plant.arm(7, [2]),
            Err(WakeError::InvalidAgentId { id: 2, n: 2 })
        ));
        assert_eq!(plant.arm(7, []).expect("arm"), 0);
        assert!(plant.complete(7));
    }

    #[test]
    fn a_change_found_only_at_the_timeout_is_late_not_ready() {
        let word = core::sync::atomic::AtomicU32::new(0);
        // Nothing changes and no one wakes: the timeout.
        assert_eq!(
            futex_wait_until(&word, Duration::from_millis(5), |_| false).expect("wait"),
            Wait::TimedOut
        );
        // There before the first look: ready, no sleep.
        assert_eq!(
            futex_wait_until(&word, Duration::from_millis(5), |_| true).expect("wait"),
            Wait::Ready
        );
        // Not there at the first look, there once the sleep ran out, with no wake-up in
        // between (what a lost one looks like): late. (A spurious return of the futex before
        // the timeout finds it not there yet and sleeps on.)
        let timeout = Duration::from_millis(50);
        let start = Instant::now();
        let looks = std::cell::Cell::new(0);
        let ready = |_| {
            looks.set(looks.get() + 1);
            looks.get() > 1 && start.elapsed() >= timeout
        };
        let wait = futex_wait_until(&word, timeout, ready).expect("wait");
        let Wait::Late(deadline) = wait else {
            panic!("late, not {wait:?}");
        };
        assert!(deadline >= start + timeout && deadline <= Instant::now());
        assert!(looks.get() >= 2, "one look before the sleep, one after it");
    }

    #[test]
    fn an_agent_waits_for_a_release_after_its_token() {
        let p = prefix("tok");
        let plant = PlantGate::<()>::create(&p, "r", 1).expect("plant gate");
        let a = AgentGate::<()>::open(&p, "r", 0).expect("agent gate");
        let t = a.token();
        assert_eq!(a.published(), None);
        assert_eq!(
            a.wait(t, Duration::from_millis(10)).expect("wait"),
            Wait::TimedOut
        );
        plant.release(0).expect("release");
        assert_eq!(a.wait(t, Duration::ZERO).expect("wait"), Wait::Ready);
        assert_eq!(a.published(), Some(0));
    }

    #[test]
    fn the_segment_lives_under_the_prefix_and_goes_with_the_plant() {
        let p = prefix("seg");
        let files = || -> Vec<String> {
            std::fs::read_dir("/dev/shm")
                .map(|d| {
                    d.flatten()
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .filter(|n| n.starts_with(&p))
                        .collect()
                })
                .unwrap_or_default()
        };
        // An agent first (it creates the segment), then the plant takes it over.
        let a = AgentGate::<()>::open(&p, "run-7", 0).expect("agent gate");
        let plant = PlantGate::<()>::create(&p, "run-7", 1).expect("plant gate");
        let names = files();
        assert_eq!(names.len(), 1, "{names:?}");
        assert!(names[0].ends_with("_run-7.step_gate"), "{names:?}");
        drop(plant);
        drop(a);
        assert!(files().is_empty(), "{:?}", files());
        assert!(matches!(
            PlantGate::<()>::create("a/b", "r", 1),
            Err(WakeError::InvalidName { .. })
        ));
        assert!(matches!(
            PlantGate::<()>::create(&p, "r", 0),
            Err(WakeError::InvalidFleetSize { n: 0 })
        ));
    }
}
