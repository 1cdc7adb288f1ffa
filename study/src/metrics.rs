//! One run of a study, in process, and what is measured of it.

use formation::record::safety::SafetyReport;
use formation::record::summary::Settling;
use formation::record::{AppliedDisturbance, StepRow, Summary};
use formation::sim::{run_in_process_raw, FleetModel};
use formation::validate;

use crate::expand::{Prepared, RunSpec};
use crate::StudyError;

/// What one run achieved.
#[derive(Clone, Debug, PartialEq)]
pub struct RunResult {
    /// The run.
    pub spec: RunSpec,
    /// Number of robots.
    pub n: usize,
    /// Mean distance of the robots from their references at t = 0, m.
    pub start_distance: f64,
    /// From t = 0 to the first disturbance (or the end); its disturbance is the start
    /// (t = 0, agent 0).
    pub from_start: Settling,
    /// After each disturbance, in time order.
    pub after: Vec<Settling>,
    /// max|δ_ij| at the last step, m.
    pub final_formation: f64,
    /// max|e_i| at the last step, m.
    pub final_tracking: f64,
    /// Steps × robots in which v was clamped.
    pub clamps_v: u64,
    /// Steps × robots in which ω was clamped.
    pub clamps_w: u64,
    /// Largest |ω| the law (24b) commanded before the clamp, rad/s.
    pub max_raw_w: f64,
    /// ω_max, rad/s.
    pub w_max: f64,
    /// Largest worst-case |ω| bound of the validation report over the run,
    /// |ω_r| + k_θ + k·√(1+(n−1)l)·c_γ·v_r, rad/s.
    pub w_bound: f64,
    /// Both final errors below the tolerance.
    pub converged: bool,
    /// Assumptions of Theorem 1 that fail (the study runs them anyway).
    pub theorem1_failures: usize,
    /// Collisions, closest approach, arena exits.
    pub safety: SafetyReport,
}

/// Runs `p` to its end and measures it; `tolerance` is the settling tolerance, m.
pub fn run(p: &Prepared, tolerance: f64) -> Result<RunResult, StudyError> {
    let s = &p.scenario;
    let fail = |source| StudyError::Scenario {
        run: p.spec.index,
        values: String::new(),
        source: Box::new(source),
    };
    let (model, plant) = FleetModel::from_scenario(s).map_err(fail)?;
    let theorem1_failures = validate::check(s, &model.trajectories).errors().count();
    let n = model.n();
    let steps = s.steps();
    let mut rows: Vec<StepRow> = Vec::with_capacity(usize::try_from(steps + 1).unwrap_or(0));
    let (mut max_raw_w, mut w_bound) = (0.0f64, 0.0f64);
    let end = run_in_process_raw(&model, plant, &s.disturbances, steps, |row, raw| {
        for (c, r) in raw.iter().zip(&row.refs) {
            max_raw_w = max_raw_w.max(c.w.abs());
            w_bound = w_bound.max(validate::worst_case_steering(&model.gains, n, r.v, r.w));
        }
        rows.push(row);
    });
    // The start is an event like a disturbance: settling from t = 0 up to the first push.
    let mut events = vec![AppliedDisturbance { t: 0.0, agent: 0 }];
    events.extend(s.disturbances.iter().map(|d| AppliedDisturbance {
        t: model.t(d.step),
        agent: d.agent,
    }));
    let summary = Summary::with_tolerances(
        &rows,
        &events,
        end.clamps_v.clone(),
        end.clamps_w.clone(),
        tolerance,
        tolerance,
    );
    let mut after = summary.settling.clone();
    // The summary sorts by time; the start marker (agent 0) is first among those at t = 0.
    let at = after
        .iter()
        .position(|a| a.disturbance.agent == 0)
        .unwrap_or(0);
    let from_start = after.remove(at);
    let final_tracking = summary
        .final_tracking
        .iter()
        .map(|e| e.position)
        .fold(0.0, f64::max);
    Ok(RunResult {
        spec: p.spec.clone(),
        n,
        start_distance: p.start_distance,
        from_start,
        after,
        final_formation: summary.final_max_formation,
        final_tracking,
        clamps_v: end.clamps_v.iter().sum(),
        clamps_w: end.clamps_w.iter().sum(),
        max_raw_w,
        w_max: s.limits.w_max,
        w_bound,
        converged: summary.final_max_formation < tolerance && final_tracking < tolerance,
        theorem1_failures,
        safety: SafetyReport::new(&rows, &s.safety),
    })
}
