//! What a receiver keeps of a poses or telemetry sample: a copy out of shared memory.

use crate::msg::{PoseStateEntry, PosesHeader, StepRecordHeader, StepRobotEntry};

/// A received poses sample, copied out of shared memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PosesFrame {
    /// Header as published by the plant.
    pub header: PosesHeader,
    /// One pose per robot, index = agent id.
    pub poses: Vec<PoseStateEntry>,
    /// When this process took the sample [ns, CLOCK_MONOTONIC].
    pub t_receive_ns: u64,
}

/// A received telemetry sample, copied out of shared memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepRecordFrame {
    /// Header as published by the plant.
    pub header: StepRecordHeader,
    /// One entry per robot, index = agent id.
    pub robots: Vec<StepRobotEntry>,
}
