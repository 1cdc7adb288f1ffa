//! The literal pairwise form of (16)-(26): O(n²), kept as the readable reference the fast
//! form in [`super::law`] is tested against.

use nalgebra::{Matrix2, Vector2};

use super::{law::law, Gains};
use crate::kinematics::{Command, Limits, Pose};
use crate::reference::RefSample;

/// R(θ) (17).
pub fn rot(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// e_i = q_r,i − q_i (11a).
pub fn e_world(p: &Pose, r: &RefSample) -> Vector2<f64> {
    Vector2::new(r.x - p.x, r.y - p.y)
}

/// e_xy,i = Rᵀ(θ_i) e_i (16).
pub fn e_xy(p: &Pose, r: &RefSample) -> Vector2<f64> {
    rot(p.theta).transpose() * e_world(p, r)
}

/// σ_ij = Rᵀ(θ_i + θ_j) ε_ij (19).
pub fn sigma(pi: &Pose, ri: &RefSample, pj: &Pose, rj: &RefSample) -> Vector2<f64> {
    let eps = e_world(pi, ri) - e_world(pj, rj); // (14)
    rot(pi.theta + pj.theta).transpose() * eps
}

/// σ_ij = Rᵀ(θ_j) e_xy,i − Rᵀ(θ_i) e_xy,j (21).
pub fn sigma_from_e_xy(pi: &Pose, ri: &RefSample, pj: &Pose, rj: &RefSample) -> Vector2<f64> {
    rot(pj.theta).transpose() * e_xy(pi, ri) - rot(pi.theta).transpose() * e_xy(pj, rj)
}

/// [χ_i γ_i]ᵀ (25), summed pair by pair.
pub fn chi_gamma(i: usize, poses: &[Pose], refs: &[RefSample], l: f64) -> Vector2<f64> {
    chi_gamma_over(i, poses, refs, l, &vec![true; poses.len()])
}

/// [χ_i γ_i]ᵀ (25) with j running over the active set only.
pub fn chi_gamma_over(
    i: usize,
    poses: &[Pose],
    refs: &[RefSample],
    l: f64,
    active: &[bool],
) -> Vector2<f64> {
    let mut cg = e_xy(&poses[i], &refs[i]);
    for j in 0..poses.len() {
        if j != i && active[j] {
            cg += l * rot(poses[j].theta) * sigma(&poses[i], &refs[i], &poses[j], &refs[j]);
        }
    }
    cg
}

/// α (26), summed pair by pair.
pub fn alpha(poses: &[Pose], refs: &[RefSample], gains: &Gains) -> f64 {
    alpha_over(poses, refs, gains, &vec![true; poses.len()])
}

/// α (26) with i and the pairs (i, j) running over the active set only.
pub fn alpha_over(poses: &[Pose], refs: &[RefSample], gains: &Gains, active: &[bool]) -> f64 {
    let a: Vec<usize> = (0..poses.len()).filter(|&i| active[i]).collect();
    let mut s = gains.k * gains.k;
    for &i in &a {
        s += e_xy(&poses[i], &refs[i]).norm_squared();
    }
    for (x, &i) in a.iter().enumerate() {
        for &j in &a[x + 1..] {
            s += gains.l * sigma(&poses[i], &refs[i], &poses[j], &refs[j]).norm_squared();
        }
    }
    s.sqrt()
}

/// Commands (24) of every agent, computed pair by pair.
pub fn commands(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
) -> Vec<Command> {
    commands_over(poses, refs, gains, limits, &vec![true; poses.len()])
}

/// Commands (24) over the active set `active`, pair by pair; inactive agents get 0.
pub fn commands_over(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
    active: &[bool],
) -> Vec<Command> {
    let a = alpha_over(poses, refs, gains, active);
    (0..poses.len())
        .map(|i| {
            if !active[i] {
                return Command::default();
            }
            let cg = chi_gamma_over(i, poses, refs, gains.l, active);
            law(cg.x, cg.y, a, poses[i].theta, &refs[i], gains, limits)
        })
        .collect()
}
