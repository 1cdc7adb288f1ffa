//! Which received poses and telemetry samples a receiver takes: its own scenario, a newer step,
//! one entry per robot, finite poses in a known state; every refusal counted in [`RejectStats`].

use super::{FleetSpec, Reason, RejectStats};

/// Checks a slice sample's scenario, step order and length; shared by every receiver of
/// poses and telemetry. Returns whether to accept.
pub(super) fn accept_step(
    stats: &mut RejectStats,
    service: &str,
    last_k: Option<u64>,
    (k, hash, n_header, len): (u64, u64, u32, usize),
    spec: &FleetSpec,
) -> bool {
    if hash != spec.scenario_hash {
        stats.last_foreign_hash = Some(hash);
        stats.reject(
            Reason::ForeignScenario,
            service,
            format_args!(
                "step {k} has scenario hash {hash:#018x}, expected {:#018x}",
                spec.scenario_hash
            ),
        );
        return false;
    }
    if n_header != spec.n || len != spec.n as usize {
        stats.reject(
            Reason::WrongLength,
            service,
            format_args!(
                "step {k} has n = {n_header} and {len} entries, expected {}",
                spec.n
            ),
        );
        return false;
    }
    if let Some(last) = last_k {
        if k <= last {
            stats.reject(
                Reason::StaleStep,
                service,
                format_args!("step {k} is not newer than step {last}"),
            );
            return false;
        }
    }
    true
}

/// Checks what [`accept_step`] cannot see of a poses sample: a step beyond the scenario's
/// last (`last_step`), or a non-finite pose. Either would poison the receiver: a huge k makes
/// every later real step look stale, a NaN pose makes a NaN command. Returns whether to accept.
pub(super) fn accept_pose_values(
    stats: &mut RejectStats,
    service: &str,
    k: u64,
    last_step: Option<u64>,
    poses: &[crate::msg::PoseStateEntry],
) -> bool {
    if let Some(last) = last_step.filter(|&last| k > last) {
        stats.reject(
            Reason::BeyondLastStep,
            service,
            format_args!("step {k} is beyond the scenario's last step {last}"),
        );
        return false;
    }
    // One pass without an early exit, which the compiler keeps free of branches (every agent
    // checks all n robots every step); the passes below only name the first offender.
    let valid = poses.iter().fold(true, |ok, e| {
        let p = &e.pose;
        ok & p.x.is_finite() & p.y.is_finite() & p.theta.is_finite() & e.state().is_ok()
    });
    if valid {
        return true;
    }
    let bad = poses
        .iter()
        .map(|e| e.pose)
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()));
    if let Some(i) = bad {
        stats.reject(
            Reason::NonFinite,
            service,
            format_args!(
                "step {k}: robot {} has a non-finite pose {:?}",
                i + 1,
                poses[i].pose
            ),
        );
        return false;
    }
    if let Some(i) = poses.iter().position(|e| e.state().is_err()) {
        stats.reject(
            Reason::UnknownState,
            service,
            format_args!(
                "step {k}: robot {} has the unknown membership state {}",
                i + 1,
                poses[i].state
            ),
        );
        return false;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_beyond_the_last_step_or_not_finite_are_rejected_and_counted() {
        let mut stats = RejectStats::default();
        let good =
            [crate::msg::PoseStateEntry::new(0.1, 0.2, 0.3, crate::membership::State::Active); 2];
        assert!(accept_pose_values(&mut stats, "s", 5, Some(10), &good));
        assert!(!accept_pose_values(&mut stats, "s", 11, Some(10), &good));
        let mut nan = good;
        nan[1].pose.theta = f64::NAN;
        assert!(!accept_pose_values(&mut stats, "s", 5, Some(10), &nan));
        let mut inf = good;
        inf[0].pose.x = f64::INFINITY;
        assert!(!accept_pose_values(&mut stats, "s", 5, None, &inf));
        let mut odd = good;
        odd[0].state = 9;
        assert!(!accept_pose_values(&mut stats, "s", 5, None, &odd));
        assert_eq!(stats.count(Reason::BeyondLastStep), 1);
        assert_eq!(stats.count(Reason::NonFinite), 2);
        assert_eq!(stats.count(Reason::UnknownState), 1);
    }
}
