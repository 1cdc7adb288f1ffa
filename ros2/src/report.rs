//! What a `formation-ros2` run measured, written as JSON by `--stats-json`.

use formation::stats::{LatencyHistogram, Percentiles};
use serde::Serialize;

/// A latency histogram that also counts negative intervals: two hosts' UNIX clocks are only
/// as close as NTP keeps them, so a source timestamp may lie in the receiver's future.
#[derive(Debug, Clone, Default)]
pub struct Hist {
    h: LatencyHistogram,
    negative: u64,
}

impl Hist {
    /// Adds one interval [ns].
    pub fn record_ns(&mut self, ns: i64) {
        match u64::try_from(ns) {
            Ok(v) => self.h.record(v),
            Err(_) => self.negative += 1,
        }
    }

    /// Percentiles in µs (negative intervals left out).
    pub fn percentiles_us(&self) -> Percentiles {
        self.h.percentiles()
    }

    /// Intervals that were negative (clock offset between hosts).
    pub fn negative(&self) -> u64 {
        self.negative
    }
}

/// One robot of a `robots` run.
#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    /// ROS namespace.
    pub namespace: String,
    /// Pose messages received.
    pub poses_received: u64,
    /// Pose messages that did not decode or held non-finite values (dropped).
    pub malformed: u64,
    /// Pose messages without the rmw_zenoh attachment (used, but not timed).
    pub untimed: u64,
    /// The robot's source timestamp (attachment) → received here [µs]; across hosts only as
    /// good as their clock synchronisation.
    pub pose_transit_us: Percentiles,
    /// Age of the newest pose when the poses of a step were published [µs]: transit plus the
    /// wait for the next tick (up to a robot's publish period).
    pub pose_age_us: Percentiles,
    /// Poses published → this robot's command taken from its agent [µs] (what
    /// `cmd_latency_us_i` of run.csv records).
    pub command_latency_us: Percentiles,
    /// The agent's command published → its Twist put on Zenoh [µs] (one host's clock).
    pub command_out_us: Percentiles,
    /// Steps without this robot's command before the deadline.
    pub misses: u64,
    /// Steps in which the robot's newest pose was older than --pose-timeout (sent v = ω = 0).
    pub lost_steps: u64,
}

/// A whole `robots` run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// `robots`.
    pub mode: String,
    /// Robots.
    pub n: usize,
    /// Steps served.
    pub steps: u64,
    /// Tick rate.
    pub rate_hz: f64,
    /// Wall-clock duration of the loop.
    pub elapsed_s: f64,
    /// Poses published → all n commands taken [µs].
    pub loop_latency_us: Percentiles,
    /// Per robot.
    pub robots: Vec<RobotReport>,
}
