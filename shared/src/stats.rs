//! Latency statistics of the control loop, kept in HDR histograms (1 ns resolution, 3
//! significant digits) so that tails are exact enough to quote p99.9.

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
}
