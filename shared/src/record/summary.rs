//! End-of-run summary: final errors, settling after each disturbance, clamp counts, and
//! (with [`Summary::with_safety`]) collisions, the closest approach and arena exits.

use std::fmt;

use super::errors::{max_formation_error, max_tracking_error, tracking_errors};
use super::safety::{SafetyReport, SafetySpec};
use super::{AppliedDisturbance, StepRow};

/// Default settling tolerance for max|δ_ij| and max|e_i|, m (5 mm).
pub const DEFAULT_TOL: f64 = 0.005;

/// Rows this close before a disturbance's time still count as at it, s: t_k = k·h and the
/// disturbance time may be computed along different float paths.
const T_EPS: f64 = 1e-9;

/// Final tracking error of one agent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FinalError {
    /// |e_i| at the last step, m.
    pub position: f64,
    /// θ_e,i at the last step, rad (not wrapped).
    pub theta_e: f64,
}

/// How long the fleet took to recover from one disturbance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settling {
    /// The disturbance.
    pub disturbance: AppliedDisturbance,
    /// Length of the window considered: until the next later disturbance or the last step, s.
    pub window: f64,
    /// Time after the disturbance from which max|δ_ij| stays below the tolerance for the rest
    /// of the window, s; `None` if it never does.
    pub formation: Option<f64>,
    /// The same for max|e_i|.
    pub tracking: Option<f64>,
    /// Largest max|δ_ij| in the window, m.
    pub peak_formation: f64,
    /// Largest max|e_i| in the window, m.
    pub peak_tracking: f64,
}

/// What a run achieved, computed from its rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    /// Number of agents.
    pub n_agents: usize,
    /// Number of recorded steps; the other fields are empty or 0 when this is 0.
    pub steps: usize,
    /// Time of the last step, s.
    pub t_end: f64,
    /// Final tracking error per agent.
    pub final_tracking: Vec<FinalError>,
    /// max|δ_ij| at the last step, m.
    pub final_max_formation: f64,
    /// Tolerance for the formation settling, m.
    pub tol_formation: f64,
    /// Tolerance for the tracking settling, m.
    pub tol_tracking: f64,
    /// One entry per disturbance, in time order.
    pub settling: Vec<Settling>,
    /// Steps in which v_i was clamped, per agent.
    pub clamps_v: Vec<u64>,
    /// Steps in which ω_i was clamped, per agent.
    pub clamps_w: Vec<u64>,
    /// Collisions, closest approach and arena exits, once [`Summary::with_safety`] added them.
    pub safety: Option<SafetyReport>,
    /// Time each robot spent out of the formation (stopped or left), s, once
    /// [`Summary::with_time_out`] added it.
    pub time_out: Option<Vec<f64>>,
}

impl Summary {
    /// The summary with the default tolerances ([`DEFAULT_TOL`]).
    pub fn new(
        rows: &[StepRow],
        disturbances: &[AppliedDisturbance],
        clamps_v: Vec<u64>,
        clamps_w: Vec<u64>,
    ) -> Self {
        Self::with_tolerances(
            rows,
            disturbances,
            clamps_v,
            clamps_w,
            DEFAULT_TOL,
            DEFAULT_TOL,
        )
    }

    /// The summary with explicit tolerances for the formation and the tracking error, m.
    ///
    /// `rows` must be in time order.
    pub fn with_tolerances(
        rows: &[StepRow],
        disturbances: &[AppliedDisturbance],
        clamps_v: Vec<u64>,
        clamps_w: Vec<u64>,
        tol_formation: f64,
        tol_tracking: f64,
    ) -> Self {
        let last = rows.last();
        let final_tracking = last
            .map(|r| {
                tracking_errors(r)
                    .iter()
                    .map(|e| FinalError {
                        position: e.norm(),
                        theta_e: e.theta_e,
                    })
                    .collect()
            })
            .unwrap_or_default();
        let formation: Vec<f64> = rows.iter().map(max_formation_error).collect();
        let tracking: Vec<f64> = rows.iter().map(max_tracking_error).collect();
        let times: Vec<f64> = rows.iter().map(|r| r.t).collect();

        let mut sorted = disturbances.to_vec();
        sorted.sort_by(|a, b| a.t.total_cmp(&b.t));
        let t_end = last.map_or(0.0, |r| r.t);
        let settling = sorted
            .iter()
            .map(|d| {
                // Simultaneous disturbances share a window: the next one is the next later one.
                let until = sorted
                    .iter()
                    .map(|o| o.t)
                    .find(|&t| t > d.t + T_EPS)
                    .unwrap_or(f64::INFINITY);
                let lo = times.partition_point(|&t| t < d.t - T_EPS);
                let hi = times.partition_point(|&t| t < until - T_EPS);
                let window = if until.is_finite() { until } else { t_end } - d.t;
                let peak = |e: &[f64]| e[lo..hi.max(lo)].iter().copied().fold(0.0, f64::max);
                Settling {
                    disturbance: *d,
                    window: window.max(0.0),
                    formation: settling_time(&times, &formation, lo, hi, tol_formation, d.t),
                    tracking: settling_time(&times, &tracking, lo, hi, tol_tracking, d.t),
                    peak_formation: peak(&formation),
                    peak_tracking: peak(&tracking),
                }
            })
            .collect();

        Self {
            n_agents: last.map_or(0, |r| r.poses.len()),
            steps: rows.len(),
            t_end,
            final_tracking,
            final_max_formation: formation.last().copied().unwrap_or(0.0),
            tol_formation,
            tol_tracking,
            settling,
            clamps_v,
            clamps_w,
            safety: None,
            time_out: None,
        }
    }

    /// The summary with each robot's time out of the formation, s.
    pub fn with_time_out(mut self, time_out: Vec<f64>) -> Self {
        self.time_out = Some(time_out);
        self
    }

    /// The summary with the safety report of `rows` against `spec` (radii and arena).
    pub fn with_safety(mut self, rows: &[StepRow], spec: &SafetySpec) -> Self {
        self.safety = Some(SafetyReport::new(rows, spec));
        self
    }
}

/// Time after `t0` of the first row in `lo..hi` from which `err` stays below `tol` through
/// `hi`; `None` if the window is empty or its last row is not below `tol`.
fn settling_time(
    times: &[f64],
    err: &[f64],
    lo: usize,
    hi: usize,
    tol: f64,
    t0: f64,
) -> Option<f64> {
    if lo >= hi {
        return None;
    }
    let first_settled = match err[lo..hi].iter().rposition(|&e| e >= tol) {
        None => lo,
        Some(j) if lo + j + 1 < hi => lo + j + 1,
        Some(_) => return None,
    };
    Some((times[first_settled] - t0).max(0.0))
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.steps == 0 {
            return writeln!(f, "no steps recorded");
        }
        writeln!(
            f,
            "{} agents, {} steps, t_end = {:.2} s; settling tolerance {:.1} mm (formation), {:.1} mm (tracking)",
            self.n_agents,
            self.steps,
            self.t_end,
            self.tol_formation * 1e3,
            self.tol_tracking * 1e3
        )?;
        writeln!(
            f,
            "{:>6} {:>11} {:>12} {:>9} {:>9}",
            "agent", "|e| [mm]", "θ_e [rad]", "v clamps", "ω clamps"
        )?;
        let count = |c: &[u64], i: usize| c.get(i).map_or("-".to_string(), u64::to_string);
        let rows = self
            .final_tracking
            .len()
            .max(self.clamps_v.len())
            .max(self.clamps_w.len());
        for i in 0..rows {
            let (pos, th) = match self.final_tracking.get(i) {
                Some(e) => (
                    format!("{:.3}", e.position * 1e3),
                    format!("{:.5}", e.theta_e),
                ),
                None => ("-".to_string(), "-".to_string()),
            };
            writeln!(
                f,
                "{:>6} {:>11} {:>12} {:>9} {:>9}",
                i + 1,
                pos,
                th,
                count(&self.clamps_v, i),
                count(&self.clamps_w, i)
            )?;
        }
        writeln!(
            f,
            "final max |δ_ij|: {:.3} mm",
            self.final_max_formation * 1e3
        )?;
        let after = |s: Option<f64>, window: f64| match s {
            Some(t) => format!("after {t:.2} s"),
            None => format!("not within {window:.2} s"),
        };
        for s in &self.settling {
            writeln!(
                f,
                "disturbance at {:.2} s (agent {}): formation settled {}, tracking {}",
                s.disturbance.t,
                s.disturbance.agent,
                after(s.formation, s.window),
                after(s.tracking, s.window)
            )?;
        }
        if let Some(out) = &self.time_out {
            let per: Vec<String> = out
                .iter()
                .enumerate()
                .map(|(i, t)| format!("robot {}: {t:.2} s", i + 1))
                .collect();
            writeln!(f, "time out of the formation: {}", per.join(", "))?;
        }
        if let Some(safety) = &self.safety {
            write!(f, "{safety}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Command, Pose};
    use crate::reference::RefSample;

    /// Two agents whose references sit 1 m apart on the x axis; agent 2 is off by `df` along x
    /// (a formation and a tracking error) and both are shifted by `dy` along y (tracking only).
    fn row(k: u64, df: f64, dy: f64) -> StepRow {
        let r = |x: f64| RefSample {
            x,
            y: 0.0,
            theta: 0.0,
            v: 0.05,
            w: 0.0,
        };
        StepRow {
            k,
            t: k as f64 / 10.0,
            poses: vec![Pose::new(0.0, dy, 0.1), Pose::new(1.0 + df, dy, 0.0)],
            commands: vec![Command::default(); 2],
            refs: vec![r(0.0), r(1.0)],
        }
    }

    fn dist(t: f64, agent: usize) -> AppliedDisturbance {
        AppliedDisturbance { t, agent }
    }

    /// 0–10 s quiet; disturbance at 2 s: formation error 0.1 m decaying to 0 at 3 s, tracking
    /// error decaying to 0 at 5.05 s; disturbance at 6 s that never settles.
    fn run() -> Vec<StepRow> {
        (0..=100)
            .map(|k| {
                let t = k as f64 / 10.0;
                let (df, dy) = match t {
                    t if t < 2.0 - 1e-9 => (0.0, 0.0),
                    t if t < 6.0 - 1e-9 => {
                        ((0.1 * (3.0 - t)).max(0.0), (0.05 * (5.05 - t)).max(0.0))
                    }
                    _ => (0.0, 0.02),
                };
                row(k, df, dy)
            })
            .collect()
    }

    #[test]
    fn settling_times_per_disturbance_window() {
        let rows = run();
        // Given out of order on purpose: the summary sorts them.
        let s = Summary::new(&rows, &[dist(6.0, 1), dist(2.0, 2)], vec![3, 0], vec![1, 7]);
        assert_eq!(s.steps, 101);
        assert_eq!(s.settling.len(), 2);
        let first = &s.settling[0];
        assert_eq!(first.disturbance.agent, 2);
        assert!((first.window - 4.0).abs() < 1e-9);
        // δ = 0.1(3 − t) < 5 mm from t > 2.95, i.e. the row at 3.0 s.
        let f = first.formation.expect("formation settles");
        assert!((f - 1.0).abs() < 1e-9, "{f}");
        // |e| ≥ 0.05(5.05 − t) < 5 mm from t > 4.95, i.e. the row at 5.0 s.
        let t = first.tracking.expect("tracking settles");
        assert!((t - 3.0).abs() < 1e-9, "{t}");
        let second = &s.settling[1];
        assert_eq!(second.formation, Some(0.0));
        assert_eq!(second.tracking, None);
        assert!((s.final_tracking[0].position - 0.02).abs() < 1e-12);
        assert!((s.final_tracking[0].theta_e + 0.1).abs() < 1e-12);
        assert!(s.final_max_formation < 1e-12);

        let text = s.to_string();
        assert!(
            text.contains(
                "disturbance at 2.00 s (agent 2): formation settled after 1.00 s, tracking after 3.00 s"
            ),
            "{text}"
        );
        assert!(text.contains("tracking not within 4.00 s"), "{text}");
        assert!(text.contains("final max |δ_ij|: 0.000 mm"), "{text}");
    }

    #[test]
    fn a_transient_that_comes_back_resets_the_settling() {
        // Below tolerance at first, then a late excursion: settles only after the excursion.
        let rows: Vec<_> = (0..=50)
            .map(|k| row(k, if k == 30 { 0.01 } else { 0.0 }, 0.0))
            .collect();
        let s = Summary::new(&rows, &[dist(1.0, 1)], vec![], vec![]);
        let f = s.settling[0].formation.expect("settles");
        assert!((f - 2.1).abs() < 1e-9, "{f}");
    }

    #[test]
    fn tolerances_and_edge_cases() {
        let rows = run();
        let s = Summary::with_tolerances(&rows, &[dist(2.0, 2)], vec![], vec![], 0.2, 0.2);
        assert_eq!(s.settling[0].formation, Some(0.0));
        // A disturbance after the last step has an empty window.
        let s = Summary::new(&rows, &[dist(20.0, 1)], vec![], vec![]);
        assert_eq!(s.settling[0].formation, None);
        // Two disturbances at once share the window up to the next later one (here the end,
        // and the tracking error from 6 s on never settles).
        let s = Summary::new(&rows, &[dist(2.0, 1), dist(2.0, 2)], vec![], vec![]);
        assert_eq!(
            s.settling[0],
            Settling {
                disturbance: dist(2.0, 1),
                ..s.settling[1]
            }
        );
        assert!((s.settling[0].window - 8.0).abs() < 1e-9);
        assert_eq!(s.settling[0].tracking, None);
        let empty = Summary::new(&[], &[dist(1.0, 1)], vec![], vec![]);
        assert_eq!(empty.to_string(), "no steps recorded\n");
    }
}
