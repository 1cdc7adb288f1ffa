//! Tracking errors (11a,b) and formation errors (47), evaluated on recorded rows.
//!
//! These are the world-frame errors the paper plots in Fig. 2, not the body-frame errors the
//! law works with.

use super::StepRow;
use crate::kinematics::Pose;
use crate::reference::RefSample;

/// World-frame tracking error of one agent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrackingError {
    /// e_x = x_r − x, m.
    pub e_x: f64,
    /// e_y = y_r − y, m.
    pub e_y: f64,
    /// θ_e = θ_r − θ, rad; not wrapped, because θ is continuous and the law is not
    /// 2π-periodic in θ_e.
    pub theta_e: f64,
}

impl TrackingError {
    /// |e_i|, the Euclidean norm of the position error, m.
    pub fn norm(&self) -> f64 {
        self.e_x.hypot(self.e_y)
    }
}

/// (11a,b)
pub fn tracking_error(pose: &Pose, reference: &RefSample) -> TrackingError {
    TrackingError {
        e_x: reference.x - pose.x,
        e_y: reference.y - pose.y,
        theta_e: reference.theta - pose.theta,
    }
}

/// (11a,b) for every agent of a row, in agent order.
pub fn tracking_errors(row: &StepRow) -> Vec<TrackingError> {
    row.poses
        .iter()
        .zip(&row.refs)
        .map(|(p, r)| tracking_error(p, r))
        .collect()
}

/// Δ_ij, the Euclidean distance between two positions (47).
pub fn distance(xi: f64, yi: f64, xj: f64, yj: f64) -> f64 {
    (xi - xj).hypot(yi - yj)
}

/// The agent pairs (i, j), i < j, 0-based, in the order i = 0..n, j = i+1..n.
///
/// This is the order of the `delta_i_j` columns in run.csv and of [`formation_errors`].
pub fn pairs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).flat_map(move |i| (i + 1..n).map(move |j| (i, j)))
}

/// δ_ij = Δ_r,ij − Δ_ij for agents `i` and `j` (0-based) of a row (47).
///
/// # Panics
/// If `i` or `j` is not an agent of the row.
pub fn formation_error(row: &StepRow, i: usize, j: usize) -> f64 {
    let (ri, rj) = (&row.refs[i], &row.refs[j]);
    let (pi, pj) = (&row.poses[i], &row.poses[j]);
    distance(ri.x, ri.y, rj.x, rj.y) - distance(pi.x, pi.y, pj.x, pj.y)
}

/// δ_ij (47) for every pair i < j, in the order of [`pairs`].
pub fn formation_errors(row: &StepRow) -> Vec<f64> {
    pairs(row.poses.len())
        .map(|(i, j)| formation_error(row, i, j))
        .collect()
}

/// max over i < j of |δ_ij|, m; 0 for a single agent (there is no pair).
pub fn max_formation_error(row: &StepRow) -> f64 {
    pairs(row.poses.len())
        .map(|(i, j)| formation_error(row, i, j).abs())
        .fold(0.0, f64::max)
}

/// max over i of |e_i|, the Euclidean norm of (11a), m; 0 for an empty row.
pub fn max_tracking_error(row: &StepRow) -> f64 {
    row.poses
        .iter()
        .zip(&row.refs)
        .map(|(p, r)| tracking_error(p, r).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Command;

    fn reference(x: f64, y: f64, theta: f64) -> RefSample {
        RefSample {
            x,
            y,
            theta,
            v: 0.05,
            w: 0.0,
        }
    }

    fn row(poses: Vec<Pose>, refs: Vec<RefSample>) -> StepRow {
        StepRow {
            k: 0,
            t: 0.0,
            commands: vec![Command::default(); poses.len()],
            poses,
            refs,
        }
    }

    #[test]
    fn tracking_error_is_reference_minus_actual_and_theta_is_not_wrapped() {
        let e = tracking_error(&Pose::new(1.0, 2.0, -3.0), &reference(1.3, 1.6, 4.0));
        assert!((e.e_x - 0.3).abs() < 1e-12);
        assert!((e.e_y + 0.4).abs() < 1e-12);
        assert_eq!(e.theta_e, 7.0);
        assert!((e.norm() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn pairs_are_in_csv_order() {
        let p: Vec<_> = pairs(4).collect();
        assert_eq!(p, vec![(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]);
        assert_eq!(pairs(1).count(), 0);
        assert_eq!(pairs(64).count(), 64 * 63 / 2);
    }

    #[test]
    fn formation_error_is_reference_distance_minus_actual_distance() {
        // Reference distances 1 (0–1), 1 (0–2), √2 (1–2); agent 2 is 0.2 m too far along y.
        let refs = vec![
            reference(0.0, 0.0, 0.0),
            reference(1.0, 0.0, 0.0),
            reference(0.0, 1.0, 0.0),
        ];
        let poses = vec![
            Pose::new(0.0, 0.0, 0.0),
            Pose::new(1.0, 0.0, 0.0),
            Pose::new(0.0, 1.2, 0.0),
        ];
        let r = row(poses, refs);
        let d = formation_errors(&r);
        assert_eq!(d.len(), 3);
        assert!(d[0].abs() < 1e-12);
        assert!((d[1] + 0.2).abs() < 1e-12);
        assert!((d[2] - (2f64.sqrt() - 1.2f64.hypot(1.0))).abs() < 1e-12);
        assert!((max_formation_error(&r) - 0.2).abs() < 1e-12);
        assert!((max_tracking_error(&r) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn a_translated_formation_has_no_formation_error_but_tracking_error() {
        let refs = vec![reference(0.0, 0.0, 0.0), reference(0.3, 0.4, 0.0)];
        let poses = vec![Pose::new(1.0, 1.0, 0.0), Pose::new(1.3, 1.4, 0.0)];
        let r = row(poses, refs);
        assert!(max_formation_error(&r) < 1e-12);
        assert!((max_tracking_error(&r) - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_single_agent_has_no_formation_error() {
        let r = row(
            vec![Pose::new(1.0, 0.0, 0.0)],
            vec![reference(0.0, 0.0, 0.0)],
        );
        assert_eq!(max_formation_error(&r), 0.0);
        assert_eq!(max_tracking_error(&r), 1.0);
    }
}
