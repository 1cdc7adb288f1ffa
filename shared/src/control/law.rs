//! The fast form of (24)-(26): O(n) for the whole fleet.
//!
//! With identical couplings l (27b), |σ_ij| = |e_i − e_j| and R(θ_j)σ_ij = Rᵀ(θ_i)(e_i − e_j),
//! so the pairwise sums of (25) and (26) need only the fleet's mean world-frame error ē and
//! the spread Σ|e_i − ē|². Every agent evaluates [`FleetErrors::new`] on the same poses in the
//! same order, so each process computes bit-identical inputs to (24).
//!
//! Over an active set A (robots that left or were stopped drop out) the law is the paper's
//! with the fleet replaced by A: (25) sums over j ∈ A, j ≠ i, (26) over i ∈ A and pairs of A,
//! so n becomes m = |A| in every sum, mean and weight below; an inactive robot is commanded 0.

use super::Gains;
use crate::kinematics::{sinc, Command, Limits, Pose};
use crate::reference::RefSample;

/// World-frame tracking errors of every agent and the fleet-wide sums (25), (26) need.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FleetErrors {
    /// e_i = q_r,i − q_i (11a), world frame, m.
    pub e: Vec<[f64; 2]>,
    /// ē = (1/m) Σ_{j∈A} e_j over the m active agents, m (0 when none is active).
    pub mean: [f64; 2],
    /// α (26) over the active agents.
    pub alpha: f64,
    /// Whether agent i is in the active set A (all true for [`Self::new`]).
    pub active: Vec<bool>,
    /// m = |A|.
    pub members: usize,
}

impl FleetErrors {
    /// Errors (11a) and α (26) for poses `poses` against references `refs` (same order),
    /// every agent active.
    pub fn new(poses: &[Pose], refs: &[RefSample], gains: &Gains) -> Self {
        Self::over(poses, refs, gains, &vec![true; poses.len()])
    }

    /// Errors (11a) and α (26) over the active set `active` (one flag per pose).
    pub fn over(poses: &[Pose], refs: &[RefSample], gains: &Gains, active: &[bool]) -> Self {
        let mut errors = Self::default();
        errors.update_over(poses, refs, gains, active);
        errors
    }

    /// [`FleetErrors::over`] in place: reuses the buffers, so a process that keeps one
    /// `FleetErrors` allocates nothing per step once it has seen n agents.
    pub fn update_over(
        &mut self,
        poses: &[Pose],
        refs: &[RefSample],
        gains: &Gains,
        active: &[bool],
    ) {
        assert_eq!(poses.len(), refs.len(), "one reference per pose");
        assert_eq!(poses.len(), active.len(), "one active flag per pose");
        self.update_from(
            poses
                .iter()
                .zip(refs)
                .zip(active)
                .map(|((p, r), &a)| (error(p, [r.x, r.y]), a)),
            gains,
        );
    }

    /// [`FleetErrors::update_over`] from every agent's error e_i (11a, see [`error`]) and
    /// active flag, in agent order: what an agent process computes straight from a poses
    /// sample, without a pose or reference array of its own. The same sums in the same order
    /// as `update_over`, so the same bits.
    ///
    /// Σ_{i<j∈A}|e_i − e_j|² = m·Σ_{i∈A}|e_i − ē|²: the two-pass form avoids the cancellation
    /// of m·Σ|e_i|² − |Σe_i|² when the whole fleet is far off but in formation.
    pub fn update_from(
        &mut self,
        errors: impl IntoIterator<Item = ([f64; 2], bool)>,
        gains: &Gains,
    ) {
        self.e.clear();
        self.active.clear();
        // Stored first, summed after: one push per vector per robot in a loop of its own
        // costs an agent fewer instructions than pushing inside the sums' loop. The sums keep
        // their order, so their bits.
        for (ei, a) in errors {
            self.e.push(ei);
            self.active.push(a);
        }
        let mut members = 0;
        let mut sum = [0.0, 0.0];
        let mut sq = 0.0;
        for (ei, &a) in self.e.iter().zip(&self.active) {
            if a {
                members += 1;
                sum[0] += ei[0];
                sum[1] += ei[1];
                sq += ei[0] * ei[0] + ei[1] * ei[1];
            }
        }
        let mf = members as f64;
        let mean = if members == 0 {
            [0.0, 0.0]
        } else {
            [sum[0] / mf, sum[1] / mf]
        };
        let mut spread = 0.0;
        for (ei, &a) in self.e.iter().zip(&self.active) {
            if a {
                let d = [ei[0] - mean[0], ei[1] - mean[1]];
                spread += d[0] * d[0] + d[1] * d[1];
            }
        }
        self.mean = mean;
        self.members = members;
        self.alpha = (gains.k * gains.k + sq + gains.l * mf * spread).sqrt(); // (26) over A
    }

    /// Number of agents.
    pub fn n(&self) -> usize {
        self.e.len()
    }

    /// [χ_i γ_i]ᵀ of (25) over A = Rᵀ(θ_i)·(e_i + l·m·(e_i − ē)), for an active agent i.
    pub fn chi_gamma(&self, i: usize, theta_i: f64, l: f64) -> [f64; 2] {
        let nf = self.members as f64;
        let ei = self.e[i];
        let w = [
            ei[0] + l * nf * (ei[0] - self.mean[0]),
            ei[1] + l * nf * (ei[1] - self.mean[1]),
        ];
        let (s, c) = theta_i.sin_cos();
        [c * w[0] + s * w[1], -s * w[0] + c * w[1]]
    }
}

/// e = q_r − q (11a), world frame, of a robot at `pose` with reference position `q_r`.
pub fn error(pose: &Pose, q_r: [f64; 2]) -> [f64; 2] {
    [q_r[0] - pose.x, q_r[1] - pose.y]
}

/// The commands (24a,b) of agent `i`, before any actuator clamp; 0 for an agent outside the
/// active set of `errors`.
pub fn command(
    i: usize,
    pose: &Pose,
    reference: &RefSample,
    errors: &FleetErrors,
    gains: &Gains,
    limits: &Limits,
) -> Command {
    if !errors.active[i] {
        return Command::default();
    }
    let [chi, gamma] = errors.chi_gamma(i, pose.theta, gains.l);
    law(
        chi,
        gamma,
        errors.alpha,
        pose.theta,
        reference,
        gains,
        limits,
    )
}

/// (24a,b) from the coupled errors χ, γ (25) and the normaliser α (26).
pub(crate) fn law(
    chi: f64,
    gamma: f64,
    alpha: f64,
    theta: f64,
    r: &RefSample,
    gains: &Gains,
    limits: &Limits,
) -> Command {
    let theta_e = r.theta - theta; // (11b), never wrapped
    let k_chi = gains.k_chi.at(r.v, limits.v_max);
    let phi = gains.saturation;
    let v = r.v * theta_e.cos() + phi.phi(k_chi, gains.c_chi, chi); // (24a)
    let w = r.w
        + phi.phi(gains.k_theta, gains.c_theta, theta_e)
        + r.v * sinc(theta_e) * gains.k * gains.c_gamma * gamma / alpha; // (24b)
    Command { v, w }
}

/// Commands (24) of every agent, in order: the in-process fleet step.
pub fn commands(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
) -> Vec<Command> {
    commands_over(poses, refs, gains, limits, &vec![true; poses.len()])
}

/// Commands (24) of every agent over the active set `active`; inactive agents get 0.
pub fn commands_over(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
    active: &[bool],
) -> Vec<Command> {
    let mut out = Vec::with_capacity(poses.len());
    commands_over_into(
        poses,
        refs,
        gains,
        limits,
        active,
        &mut FleetErrors::default(),
        &mut out,
    );
    out
}

/// [`commands_over`] into the caller's buffers: `errors` is updated once for the whole fleet
/// and `out` holds the n commands; no allocation once both have held n agents.
pub fn commands_over_into(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
    active: &[bool],
    errors: &mut FleetErrors,
    out: &mut Vec<Command>,
) {
    errors.update_over(poses, refs, gains, active);
    out.clear();
    out.extend((0..poses.len()).map(|i| command(i, &poses[i], &refs[i], errors, gains, limits)));
}
