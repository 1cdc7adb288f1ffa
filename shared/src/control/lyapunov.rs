//! The objects of Theorem 1's proof: the Lyapunov function (28), its derivative (29) along the
//! closed loop, and the matrix M_n (43) with its determinant (45).
//!
//! These serve the tests that check the law against its own proof; nothing here runs in the
//! control loop.

use nalgebra::{DMatrix, Matrix2, Vector2};

use super::{pairwise, Gains};
use crate::kinematics::{Command, Limits, Pose};
use crate::reference::RefSample;

/// S (18c).
fn s_matrix() -> Matrix2<f64> {
    Matrix2::new(0.0, -1.0, 1.0, 0.0)
}

/// V (28).
pub fn v(poses: &[Pose], refs: &[RefSample], gains: &Gains) -> f64 {
    let a = pairwise::alpha(poses, refs, gains);
    let th: f64 = poses
        .iter()
        .zip(refs)
        .map(|(p, r)| (r.theta - p.theta).powi(2))
        .sum();
    gains.k * gains.c_gamma * a + 0.5 * th - gains.k * gains.k * gains.c_gamma
}

/// dV/dt along (18a,b) and (22) for the given commands: the first line of (29), by the chain
/// rule, with no use of the law's structure.
pub fn v_dot(poses: &[Pose], refs: &[RefSample], cmds: &[Command], gains: &Gains) -> f64 {
    let n = poses.len();
    let s = s_matrix();
    let theta_e = |i: usize| refs[i].theta - poses[i].theta;
    // [v_r cos θ_e − v, v_r sin θ_e] of (18a).
    let u = |i: usize| {
        let te = theta_e(i);
        Vector2::new(refs[i].v * te.cos() - cmds[i].v, refs[i].v * te.sin())
    };
    let mut quad = 0.0;
    for i in 0..n {
        let e = pairwise::e_xy(&poses[i], &refs[i]);
        let e_dot = -cmds[i].w * s * e + u(i); // (18a)
        quad += e.dot(&e_dot);
    }
    for i in 0..n {
        for j in i + 1..n {
            let sg = pairwise::sigma(&poses[i], &refs[i], &poses[j], &refs[j]);
            let sg_dot = -(cmds[i].w + cmds[j].w) * s * sg
                + pairwise::rot(poses[j].theta).transpose() * u(i)
                - pairwise::rot(poses[i].theta).transpose() * u(j); // (22)
            quad += gains.l * sg.dot(&sg_dot);
        }
    }
    let a = pairwise::alpha(poses, refs, gains);
    let mut d = gains.k * gains.c_gamma / a * quad;
    for i in 0..n {
        d += theta_e(i) * (refs[i].w - cmds[i].w); // (18b)
    }
    d
}

/// The last line of (29): −Σ (k c_γ/α · χ_i φ(c_χ χ_i) + θ_e,i φ(c_θ θ_e,i)).
pub fn v_dot_closed_form(
    poses: &[Pose],
    refs: &[RefSample],
    gains: &Gains,
    limits: &Limits,
) -> f64 {
    let a = pairwise::alpha(poses, refs, gains);
    let phi = gains.saturation;
    (0..poses.len())
        .map(|i| {
            let chi = pairwise::chi_gamma(i, poses, refs, gains.l).x;
            let te = refs[i].theta - poses[i].theta;
            let k_chi = gains.k_chi.at(refs[i].v, limits.v_max);
            -(gains.k * gains.c_gamma / a * chi * phi.phi(k_chi, gains.c_chi, chi)
                + te * phi.phi(gains.k_theta, gains.c_theta, te))
        })
        .sum()
}

/// p = l / (1 + (n−1) l) (40).
pub fn p_gain(n: usize, l: f64) -> f64 {
    l / (1.0 + (n as f64 - 1.0) * l)
}

/// M_n (43): block (i, j) is −p R(θ_j − θ_i) for i ≠ j, I₂ on the diagonal, so that
/// M_n e_xy stacks e_xy,i − p Σ_j R(θ_j − θ_i) e_xy,j.
pub fn m_n(thetas: &[f64], l: f64) -> DMatrix<f64> {
    let n = thetas.len();
    let p = p_gain(n, l);
    let mut m = DMatrix::identity(2 * n, 2 * n);
    for i in 0..n {
        for j in 0..n {
            if i != j {
                let b = -p * pairwise::rot(thetas[j] - thetas[i]);
                m.view_mut((2 * i, 2 * j), (2, 2)).copy_from(&b);
            }
        }
    }
    m
}

/// det(M_n) = (n−1)² (p − 1/(n−1))² (p+1)^{2(n−1)} (45), evaluated as
/// ((n−1)p − 1)² (p+1)^{2(n−1)} so that n = 1 (M_1 = I₂) gives 1 instead of 0·∞.
pub fn det_m_n_closed_form(n: usize, l: f64) -> f64 {
    let p = p_gain(n, l);
    let m = n as f64 - 1.0;
    (m * p - 1.0).powi(2) * (p + 1.0).powi(2 * (n as i32 - 1))
}
