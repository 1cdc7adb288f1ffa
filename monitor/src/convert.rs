//! From the plant's telemetry frame to the rows, extras and counters the record module writes.
//!
//! The frame carries what the in-process run records at step k (pose after the disturbance at
//! t_k, the clamped command held on [t_k, t_{k+1})); t_k and the references are recomputed from
//! the same scenario with the same code ([`FleetModel::t`], [`FleetModel::references`]), so a
//! lockstep fleet's run.csv equals the in-process one byte for byte.

use formation::ipc::StepRecordFrame;
use formation::kinematics::{Command, Pose};
use formation::msg::{FLAG_CLAMPED_V, FLAG_CLAMPED_W, FLAG_REPOSITIONED, FLAG_STOPPED};
use formation::record::{AppliedDisturbance, StepRow};
use formation::sim::FleetModel;
use std::fmt;

/// The run.csv row of one telemetry frame.
pub fn step_row(model: &FleetModel, frame: &StepRecordFrame) -> StepRow {
    let k = frame.header.k;
    StepRow {
        k,
        t: model.t(k),
        poses: frame
            .robots
            .iter()
            .map(|r| Pose {
                x: r.pose.x,
                y: r.pose.y,
                theta: r.pose.theta,
            })
            .collect(),
        commands: frame
            .robots
            .iter()
            .map(|r| Command { v: r.v, w: r.w })
            .collect(),
        refs: model.references(k),
    }
}

/// Names of the real-time extra columns for `n` robots, after the schema's own.
pub fn extra_names(n: usize) -> Vec<String> {
    let mut names: Vec<String> = (1..=n).map(|i| format!("missed_{i}")).collect();
    names.push("loop_latency_us".to_owned());
    names.extend((1..=n).map(|i| format!("cmd_latency_us_{i}")));
    names
}

/// Values of the extra columns of one frame, in the order of [`extra_names`].
pub fn extra_values(frame: &StepRecordFrame) -> Vec<f64> {
    let mut v: Vec<f64> = frame
        .robots
        .iter()
        .map(|r| f64::from(u8::from(r.missed != 0)))
        .collect();
    v.push(frame.header.loop_latency_ns as f64 / 1e3);
    v.extend(frame.robots.iter().map(|r| r.cmd_latency_ns as f64 / 1e3));
    v
}

/// What the run's summary and plots need beyond the rows: where robots were repositioned and
/// how often the plant clamped each robot's commands.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    /// One entry per robot and step flagged [`FLAG_REPOSITIONED`].
    pub disturbances: Vec<AppliedDisturbance>,
    /// Steps with v clamped, per robot.
    pub clamps_v: Vec<u64>,
    /// Steps with ω clamped, per robot.
    pub clamps_w: Vec<u64>,
    /// Deadline misses, per robot.
    pub misses: Vec<u64>,
    /// Every run of consecutive missed steps of a robot, in the order they ended.
    pub outages: Vec<Outage>,
    /// The outage each robot is in now, if any.
    open: Vec<Option<Outage>>,
}

/// A robot's run of consecutive steps without a command from its controller: a controller
/// killed, stopped, or too slow. The plant held, then stopped, the robot meanwhile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    /// Robot id as in the scenario (1..=n).
    pub robot: usize,
    /// First missed step and its t_k [s].
    pub first: (u64, f64),
    /// Last missed step and its t_k [s].
    pub last: (u64, f64),
    /// Steps missed.
    pub steps: u64,
    /// Of those, steps the robot spent stopped.
    pub stopped: u64,
    /// Whether the run ended before the controller answered again.
    pub unfinished: bool,
}

impl fmt::Display for Outage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "outage: robot {} missed steps {}..={} (t = {:.2} s to {:.2} s), {} steps, stopped for {}",
            self.robot, self.first.0, self.last.0, self.first.1, self.last.1, self.steps, self.stopped
        )?;
        if self.unfinished {
            write!(f, "; its controller had not answered when the run ended")?;
        }
        Ok(())
    }
}

impl Counters {
    /// Zero counters for `n` robots.
    pub fn new(n: usize) -> Self {
        Self {
            disturbances: Vec::new(),
            clamps_v: vec![0; n],
            clamps_w: vec![0; n],
            misses: vec![0; n],
            outages: Vec::new(),
            open: vec![None; n],
        }
    }

    /// Closes the outages still open at the end of the recording.
    pub fn finish(&mut self) {
        for o in self.open.iter_mut().filter_map(Option::take) {
            self.outages.push(Outage {
                unfinished: true,
                ..o
            });
        }
    }

    /// Counts the flags of one frame; `t` is its t_k.
    pub fn add(&mut self, frame: &StepRecordFrame, t: f64) {
        for (i, r) in frame.robots.iter().enumerate() {
            if r.flags & FLAG_REPOSITIONED != 0 {
                self.disturbances
                    .push(AppliedDisturbance { t, agent: i + 1 });
            }
            let bump = |c: &mut Vec<u64>, hit: bool| {
                if let Some(x) = c.get_mut(i) {
                    *x += u64::from(hit);
                }
            };
            bump(&mut self.clamps_v, r.flags & FLAG_CLAMPED_V != 0);
            bump(&mut self.clamps_w, r.flags & FLAG_CLAMPED_W != 0);
            bump(&mut self.misses, r.missed != 0);
            let Some(open) = self.open.get_mut(i) else {
                continue;
            };
            let stopped = u64::from(r.flags & FLAG_STOPPED != 0);
            match (open.as_mut(), r.missed != 0) {
                (Some(o), true) => {
                    o.last = (frame.header.k, t);
                    o.steps += 1;
                    o.stopped += stopped;
                }
                (None, true) => {
                    *open = Some(Outage {
                        robot: i + 1,
                        first: (frame.header.k, t),
                        last: (frame.header.k, t),
                        steps: 1,
                        stopped,
                        unfinished: false,
                    });
                }
                (Some(_), false) => self.outages.extend(open.take()),
                (None, false) => {}
            }
        }
    }
}

/// Steps missing from a recording, as ranges of k.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Gaps {
    /// Missing ranges `first..=last`, in order.
    pub ranges: Vec<(u64, u64)>,
    next: u64,
}

impl Gaps {
    /// Notes that step `k` arrived (steps arrive in increasing order).
    pub fn saw(&mut self, k: u64) {
        if k > self.next {
            self.ranges.push((self.next, k - 1));
        }
        self.next = self.next.max(k + 1);
    }

    /// Closes the recording at its last step `last`: steps after the last one seen are missing.
    pub fn finish(&mut self, last: u64) {
        if last >= self.next {
            self.ranges.push((self.next, last));
            self.next = last + 1;
        }
    }

    /// Number of missing steps.
    pub fn missing(&self) -> u64 {
        self.ranges.iter().map(|(a, b)| b - a + 1).sum()
    }

    /// The ranges as `3..=7, 12` (at most `max` of them, then `…`).
    pub fn describe(&self, max: usize) -> String {
        let mut parts: Vec<String> = self
            .ranges
            .iter()
            .take(max)
            .map(|&(a, b)| {
                if a == b {
                    a.to_string()
                } else {
                    format!("{a}..={b}")
                }
            })
            .collect();
        if self.ranges.len() > max {
            parts.push("…".to_owned());
        }
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::msg::{PoseEntry, StepRecordHeader, StepRobotEntry};
    use formation::scenario::Scenario;

    const SCENARIO: &str = r#"
h = 0.01
duration = 0.05
[limits]
v_max = 0.1
w_max = 1.7
[gains]
c_chi = 10.0
c_theta = 1.0
c_gamma = 10.0
k = 10.0
l = 2.0
k_theta = 0.4
k_chi = "vmax_minus_vr"
saturation = "tanh"
[[agents]]
id = 1
reference = { type = "ellipse", center = [0.0, 0.0], a = 0.6, b = 0.3, period = 60.0, phase = 0.0, direction = "ccw" }
[[agents]]
id = 2
reference = { type = "ellipse", center = [0.0, 0.0], a = 0.6, b = 0.3, period = 60.0, phase = 0.35, direction = "ccw" }
"#;

    fn model() -> FleetModel {
        let s = Scenario::parse(SCENARIO, "test.toml").expect("scenario");
        FleetModel::from_scenario(&s).expect("model").0
    }

    fn frame(k: u64) -> StepRecordFrame {
        let robot = |i: u32, flags, missed| StepRobotEntry {
            pose: PoseEntry {
                x: 0.5 + f64::from(i),
                y: -0.25,
                theta: 1.0 / 3.0,
            },
            v: 0.1,
            w: -1.7,
            cmd_latency_ns: 12_345,
            missed,
            flags,
        };
        StepRecordFrame {
            header: StepRecordHeader {
                k,
                t: 99.0, // ignored: t_k comes from the model
                loop_latency_ns: 250_500,
                n: 2,
                ..StepRecordHeader::default()
            },
            robots: vec![
                robot(0, FLAG_CLAMPED_V | FLAG_CLAMPED_W, 0),
                robot(1, FLAG_REPOSITIONED, 1),
            ],
        }
    }

    #[test]
    fn a_frame_becomes_the_row_of_the_in_process_run() {
        let m = model();
        let row = step_row(&m, &frame(3));
        assert_eq!(row.k, 3);
        assert_eq!(row.t.to_bits(), m.t(3).to_bits());
        assert_eq!(row.poses[1], Pose::new(1.5, -0.25, 1.0 / 3.0));
        assert_eq!(row.commands[0], Command::new(0.1, -1.7));
        assert_eq!(row.refs, m.references(3));
    }

    #[test]
    fn extras_carry_misses_and_latencies_in_microseconds() {
        assert_eq!(
            extra_names(2),
            [
                "missed_1",
                "missed_2",
                "loop_latency_us",
                "cmd_latency_us_1",
                "cmd_latency_us_2"
            ]
        );
        assert_eq!(extra_values(&frame(0)), [0.0, 1.0, 250.5, 12.345, 12.345]);
    }

    #[test]
    fn flags_become_disturbances_and_clamp_counts() {
        let mut c = Counters::new(2);
        c.add(&frame(0), 0.0);
        c.add(&frame(1), 0.01);
        assert_eq!(c.clamps_v, [2, 0]);
        assert_eq!(c.clamps_w, [2, 0]);
        assert_eq!(c.misses, [0, 2]);
        assert_eq!(
            c.disturbances,
            [
                AppliedDisturbance { t: 0.0, agent: 2 },
                AppliedDisturbance { t: 0.01, agent: 2 }
            ]
        );
    }

    #[test]
    fn gaps_count_dropped_leading_and_trailing_steps() {
        let mut g = Gaps::default();
        for k in [2, 3, 4, 7, 9] {
            g.saw(k);
        }
        g.finish(12);
        assert_eq!(g.ranges, [(0, 1), (5, 6), (8, 8), (10, 12)]);
        assert_eq!(g.missing(), 8);
        assert_eq!(g.describe(3), "0..=1, 5..=6, 8, …");
        let mut none = Gaps::default();
        (0..=5).for_each(|k| none.saw(k));
        none.finish(5);
        assert_eq!(none.missing(), 0);
    }

    #[test]
    fn runs_of_missed_steps_become_outages_listed_with_their_stopped_steps() {
        let mut c = Counters::new(2);
        // Robot 1 misses steps 2..=5 and is stopped for the last two; misses 8 to the end.
        for k in 0..10u64 {
            let mut f = frame(k);
            let missed = (2..=5).contains(&k) || k >= 8;
            f.robots[0].missed = u32::from(missed);
            f.robots[0].flags = if (4..=5).contains(&k) {
                FLAG_STOPPED
            } else {
                0
            };
            f.robots[1].missed = 0;
            c.add(&f, k as f64 * 0.01);
        }
        c.finish();
        assert_eq!(c.outages.len(), 2, "{:?}", c.outages);
        let o = c.outages[0];
        assert_eq!(
            (o.robot, o.first.0, o.last.0, o.steps, o.stopped),
            (1, 2, 5, 4, 2)
        );
        assert!(!o.unfinished);
        assert!(c.outages[1].unfinished);
        let text = o.to_string();
        assert!(
            text.starts_with("outage: robot 1 missed steps 2..=5"),
            "{text}"
        );
    }
}
