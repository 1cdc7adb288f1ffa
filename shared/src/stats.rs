//! Latency statistics of the control loop, kept in HDR histograms (1 ns resolution, 3
//! significant digits) so that tails are exact enough to quote p99.9, and the CPU time a
//! process spends in its loop ([`LoopWindow`]).

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Percentiles of one latency, in microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Number of samples.
    pub count: u64,
    /// Median, µs.
    pub p50: f64,
    /// 90th percentile, µs.
    pub p90: f64,
    /// 99th percentile, µs.
    pub p99: f64,
    /// 99.9th percentile, µs.
    pub p999: f64,
    /// Largest sample, µs.
    pub max: f64,
    /// Mean, µs.
    pub mean: f64,
}

/// A histogram of nanosecond latencies.
#[derive(Clone, Debug)]
pub struct LatencyHistogram(Histogram<u64>);

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram that auto-resizes (no sample is ever dropped for being too large).
    pub fn new() -> Self {
        let mut h = Histogram::new(3).expect("3 significant digits is a valid precision");
        h.auto(true);
        Self(h)
    }

    /// Adds one latency in nanoseconds.
    pub fn record(&mut self, ns: u64) {
        // With auto-resize only a value of u64::MAX can fail; saturate instead of losing it.
        let _ = self.0.record(ns.min(u64::MAX / 2));
    }

    /// Adds every sample of another histogram.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        let _ = self.0.add(&other.0);
    }

    /// The percentiles, in µs.
    pub fn percentiles(&self) -> Percentiles {
        let h = &self.0;
        let us = |v: u64| v as f64 / 1e3;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            mean: h.mean() / 1e3,
        }
    }
}

/// What the plant measured over one fleet run (`formation-plant --stats-json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopStats {
    /// Robots.
    pub n: usize,
    /// Steps run.
    pub steps: u64,
    /// "lockstep" or "realtime".
    pub mode: String,
    /// Wall-clock tick rate in real time, Hz.
    pub rate_hz: Option<f64>,
    /// Wall time from the first tick to the last step, s.
    pub elapsed_s: f64,
    /// Steps per second of wall time.
    pub steps_per_s: f64,
    /// Poses of step k published → the plant holds all n commands of step k.
    pub loop_latency_us: Percentiles,
    /// Poses published → an agent awake with them (per agent and step).
    pub hop_wake_us: Percentiles,
    /// An agent's wake-up → its command published (the law and the publish).
    pub hop_compute_us: Percentiles,
    /// Command published → taken by the plant.
    pub hop_return_us: Percentiles,
    /// Deadline misses per robot.
    pub misses: Vec<u64>,
    /// Ticks that started more than one period late.
    pub overruns: u64,
    /// How often the plant woke in its command wait.
    pub plant_wakeups: u64,
    /// CPU time of the plant process (all its threads) from time started to the last step,
    /// µs (see [`LoopWindow`]); None in a file written before it was measured.
    #[serde(default)]
    pub loop_cpu_us: Option<f64>,
    /// Heap allocations of the plant process (all threads) in the same window; None when not
    /// counted (a file written before they were).
    #[serde(default)]
    pub loop_allocations: Option<u64>,
    /// Commands the plant took from the robots' command boards, not from `commands` samples;
    /// None in a file written before the boards.
    #[serde(default)]
    pub board_commands: Option<u64>,
    /// Commands of robots arrived on the step gate that the plant found on their boards only
    /// after a bounded sleep on the commands listener ran out: a wake-up the plant lost by
    /// itself (0 when healthy); None in a file written before it was counted.
    #[serde(default)]
    pub unread_arrivals: Option<u64>,
}

/// CPU time of this process so far, all threads (`CLOCK_PROCESS_CPUTIME_ID`), ns.
///
/// Unlike getrusage over a whole child, it can be read at any point of the process's life, so
/// the start and exit of a process (node creation, listings, teardown) can be left out of a
/// figure meant to describe its loop.
pub fn process_cpu_ns() -> u64 {
    crate::msg::clock_ns(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// The counting allocator a binary of the fleet installs, so that its loop window can tell how
/// often the process allocated (`#[global_allocator] static A: &StatsAlloc<System> =
/// &INSTRUMENTED_SYSTEM;` in `formation-agent`, `formation-plant` and `formation-bench`): two
/// sequentially consistent atomic adds per allocation and two per free, on counters of its own.
pub use stats_alloc::{StatsAlloc, INSTRUMENTED_SYSTEM};

/// Heap allocations (alloc and realloc calls) of this process so far, all threads; None when
/// its binary does not install [`INSTRUMENTED_SYSTEM`] as the global allocator (its counters
/// then stay 0, while a process that installed it has allocated long before any loop starts:
/// its argument parsing alone does).
pub fn process_allocations() -> Option<u64> {
    let s = INSTRUMENTED_SYSTEM.stats();
    let n = (s.allocations + s.reallocations) as u64;
    (n > 0).then_some(n)
}

/// µs of CPU between two [`process_cpu_ns`] readings (0 if the clock did not advance).
fn cpu_us_between(start_ns: u64, stop_ns: u64) -> f64 {
    stop_ns.saturating_sub(start_ns) as f64 / 1e3
}

/// A process's loop window: its CPU time ([`process_cpu_ns`]) and its heap allocations
/// ([`process_allocations`]) from the start of its first step to the end of its last, and the
/// steps in it. Two clock reads in all (start and stop): the counting in between is an add.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopWindow {
    start_ns: Option<u64>,
    stop_ns: Option<u64>,
    allocs_start: Option<u64>,
    allocs_stop: Option<u64>,
    steps: u64,
}

impl LoopWindow {
    /// A window that starts now (the plant: time starts), with no step counted.
    pub fn started() -> Self {
        let mut w = Self::default();
        w.start();
        w
    }

    fn start(&mut self) {
        self.allocs_start = process_allocations();
        self.start_ns = Some(process_cpu_ns());
    }

    /// A step begins (or was taken): the first one starts the window; each is counted.
    pub fn step(&mut self) {
        if self.start_ns.is_none() {
            self.start();
        }
        self.steps += 1;
    }

    /// The last step is done: ends the window. Only the first call counts, so an exit path
    /// that stops again after the last step leaves the window as it was.
    pub fn stop(&mut self) {
        if self.start_ns.is_some() && self.stop_ns.is_none() {
            self.stop_ns = Some(process_cpu_ns());
            self.allocs_stop = process_allocations();
        }
    }

    /// Steps counted by [`Self::step`].
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// CPU µs from the start to the stop (to now if not stopped yet); 0 if it never started.
    pub fn cpu_us(&self) -> f64 {
        self.start_ns.map_or(0.0, |start| {
            cpu_us_between(start, self.stop_ns.unwrap_or_else(process_cpu_ns))
        })
    }

    /// Heap allocations from the start to the stop (to now if not stopped yet); None if it
    /// never started or the binary does not count them ([`process_allocations`]).
    pub fn allocations(&self) -> Option<u64> {
        let start = self.allocs_start?;
        let stop = match self.stop_ns {
            Some(_) => self.allocs_stop?,
            None => process_allocations()?,
        };
        Some(stop.saturating_sub(start))
    }

    /// What an agent or echo reports of the window, as process `id`.
    pub fn report(&self, id: usize) -> LoopCpu {
        LoopCpu {
            id,
            steps: self.steps,
            loop_cpu_us: self.cpu_us(),
            loop_allocations: self.allocations(),
        }
    }
}

/// One process's CPU over its loop window: what every agent (`formation-agent --stats-json`)
/// and every echo of formation-bench's baseline loops writes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopCpu {
    /// The process's id as on its command line (an agent's `--id`: 1..=n; an echo's: 0..n).
    pub id: usize,
    /// Steps in the window: poses taken and answered.
    pub steps: u64,
    /// CPU time of the process (all threads) from its first poses taken to its last command
    /// published, µs.
    pub loop_cpu_us: f64,
    /// Heap allocations of the process (all threads) in the same window; None from a binary
    /// that does not count them (the bench's echoes, an older agent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_allocations: Option<u64>,
}

/// One (service, reason) count of rejected samples.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectedCount {
    /// The iceoryx2 service the samples came on.
    pub service: String,
    /// Why they were dropped (`formation::ipc::Reason::label`).
    pub reason: String,
    /// How many.
    pub count: u64,
}

/// What one agent measured over its run (`formation-agent --stats-json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AgentStats {
    /// Id, steps answered and the loop window's CPU.
    #[serde(flatten)]
    pub window: LoopCpu,
    /// Wake-ups of the poses wait by a notification (≈ one per step when healthy).
    #[serde(default)]
    pub wakeups: u64,
    /// Bounded sleeps of the poses wait that ran out without a wake-up.
    #[serde(default)]
    pub sleeps_ran_out: u64,
    /// Poses found only after a bounded wait that was owed a wake-up ran out (the plant had
    /// released a step meanwhile, or a listener sleep): a wake-up lost or late.
    #[serde(default)]
    pub late_wakeups: u64,
    /// Steps the agent's arrival completed the fan-in over 200 µs after its command's
    /// stamp: preempted in between, so the plant's wake-up came that much later.
    #[serde(default)]
    pub stalled_arrivals: u64,
    /// Rejected samples per service and reason.
    #[serde(default)]
    pub rejected: Vec<RejectedCount>,
    /// Samples skipped because a newer one was already buffered (not rejections).
    #[serde(default)]
    pub superseded: u64,
    /// Steps whose peers' reference positions came from the plant's rows on the step gate.
    #[serde(default)]
    pub peer_rows_shared: u64,
    /// Steps whose peers' positions the agent computed itself (no row for the step: the
    /// first step, a plant that writes none, a remote plant, a reader that lagged).
    #[serde(default)]
    pub peer_rows_computed: u64,
    /// Whether the agent wrote its commands on its command board (a plant on its host).
    #[serde(default)]
    pub on_board: bool,
    /// Commands it also published as `commands` samples: all of them off the board, and on
    /// it only while someone besides the plant subscribed.
    #[serde(default)]
    pub command_samples: u64,
    /// How long it polled the step gate with `sched_yield` before each sleep at the end of the
    /// run, µs: its own `--yield-poll-us`, else what its plant asked
    /// (`formation-plant --agent-yield-poll-us`).
    #[serde(default)]
    pub yield_poll_us: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Spins until the process clock has advanced by `ns`, for 2 s of wall time at most (a
    /// clock that never advances fails the caller's assert instead of hanging the test).
    fn burn(ns: u64) {
        let t0 = process_cpu_ns();
        let wall = std::time::Instant::now();
        let mut x = 0u64;
        while process_cpu_ns() < t0 + ns && wall.elapsed().as_secs() < 2 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }

    #[test]
    fn process_clock_advances_under_a_busy_loop() {
        let t0 = process_cpu_ns();
        burn(20_000_000);
        let t1 = process_cpu_ns();
        assert!(t1 - t0 >= 20_000_000, "{t0} → {t1}");
    }

    // Not testable here: that a sleep adds nothing. The test harness runs other tests on other
    // threads of this process meanwhile, and their CPU is (rightly) on this clock.
    #[test]
    fn process_clock_counts_other_threads() {
        // A per-thread clock would not move on this thread while another one burns.
        let t0 = process_cpu_ns();
        std::thread::spawn(|| burn(30_000_000))
            .join()
            .expect("burning thread");
        assert!(process_cpu_ns() - t0 >= 30_000_000);
    }

    #[test]
    fn window_starts_at_the_first_step_and_keeps_its_first_stop() {
        let mut w = LoopWindow::default();
        assert_eq!((w.steps(), w.cpu_us()), (0, 0.0));
        w.stop();
        assert_eq!(w.cpu_us(), 0.0, "a stop before the first step ends nothing");
        burn(5_000_000); // before the window: not in it
        w.step();
        burn(10_000_000);
        w.step();
        w.stop();
        let us = w.cpu_us();
        assert!((10_000.0..1_000_000.0).contains(&us), "{us} µs");
        burn(10_000_000);
        w.stop();
        assert_eq!(w.cpu_us(), us, "a second stop moved the window");
        assert_eq!(
            w.report(3),
            LoopCpu {
                id: 3,
                steps: 2,
                loop_cpu_us: us,
                loop_allocations: None,
            }
        );
        assert_eq!(cpu_us_between(5_000, 2_000), 0.0);
    }

    #[test]
    fn agent_stats_round_trip_and_read_as_loop_cpu() {
        let s = AgentStats {
            window: LoopCpu {
                id: 7,
                steps: 3001,
                loop_cpu_us: 12_345.5,
                loop_allocations: Some(3001),
            },
            wakeups: 2990,
            sleeps_ran_out: 4,
            late_wakeups: 1,
            stalled_arrivals: 2,
            rejected: vec![RejectedCount {
                service: "formation/r/poses".into(),
                reason: "stale step".into(),
                count: 2,
            }],
            superseded: 5,
            peer_rows_shared: 2990,
            peer_rows_computed: 11,
            on_board: true,
            command_samples: 0,
            yield_poll_us: 20,
        };
        let json = serde_json::to_string(&s).expect("encodes");
        assert!(json.contains("\"loop_cpu_us\":12345.5"), "{json}");
        assert_eq!(
            serde_json::from_str::<AgentStats>(&json).expect("decodes"),
            s
        );
        // The bench reads agents' and echoes' files alike, as LoopCpu.
        let w: LoopCpu = serde_json::from_str(&json).expect("decodes as LoopCpu");
        assert_eq!(w, s.window);
        let echo = serde_json::to_string(&s.window).expect("encodes");
        let a: AgentStats = serde_json::from_str(&echo).expect("an echo's file as AgentStats");
        assert_eq!((a.window, a.wakeups, a.rejected.len()), (s.window, 0, 0));
    }

    // This test binary does not install the counting allocator: nothing may pass for a count.
    #[test]
    fn allocations_are_none_where_the_allocator_is_not_installed() {
        let _v = std::hint::black_box(vec![0u8; 64]);
        assert_eq!(process_allocations(), None);
        let mut w = LoopWindow::started();
        w.step();
        w.stop();
        assert_eq!(w.allocations(), None);
        let json = serde_json::to_string(&w.report(1)).expect("encodes");
        assert!(!json.contains("loop_allocations"), "{json}");
    }

    #[test]
    fn loop_stats_without_loop_cpu_still_parse() {
        let mut v = serde_json::to_value(LoopStats::default()).expect("encodes");
        let o = v.as_object_mut().expect("object");
        o.remove("loop_cpu_us");
        o.remove("loop_allocations");
        let s: LoopStats = serde_json::from_value(v).expect("old file parses");
        assert_eq!((s.loop_cpu_us, s.loop_allocations), (None, None));
    }
}
