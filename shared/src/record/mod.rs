//! What a run records: one row per step, as written to run.csv and drawn in the plots.

use crate::kinematics::{Command, Pose};
use crate::reference::RefSample;

/// Everything recorded at step k: the pose after the disturbance at t_k, the command computed
/// from it (after the clamp) and the references at t_k. Agents in id order 1..=n.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRow {
    /// Step index k.
    pub k: u64,
    /// t_k = k·h, s.
    pub t: f64,
    /// Poses p_i(t_k).
    pub poses: Vec<Pose>,
    /// Commands held on [t_k, t_{k+1}), after the actuator clamp.
    pub commands: Vec<Command>,
    /// References p_r,i(t_k) with v_r, ω_r.
    pub refs: Vec<RefSample>,
}

/// A disturbance as it was applied, for marking in plots and the summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AppliedDisturbance {
    /// Time it was applied, s.
    pub t: f64,
    /// Agent id (1-based).
    pub agent: usize,
}
