//! The law (24)-(26) against its own proof: Theorem 1's identities and Lyapunov decrease.

use formation::control::{lyapunov, pairwise, FleetErrors, Gains};
use formation::kinematics::{Command, Limits, Pose};
use formation::reference::{RefSample, Trajectory};
use formation::sim::{run_in_process, FleetModel, PlantState};
use proptest::prelude::*;

fn paper_gains() -> Gains {
    Gains::paper()
}

const LIMITS: Limits = Limits {
    v_max: 0.1,
    w_max: 1.7,
};

/// A circle written out by hand, independent of the library's references.
#[derive(Debug)]
struct Circle {
    r: f64,
    omega: f64,
    phase: f64,
}

impl Trajectory for Circle {
    fn sample(&self, t: f64) -> RefSample {
        let u = self.omega * t - self.phase;
        RefSample {
            x: self.r * u.cos(),
            y: self.r * u.sin(),
            theta: u + std::f64::consts::FRAC_PI_2,
            v: self.r * self.omega,
            w: self.omega,
        }
    }
}

fn state(n: usize) -> impl Strategy<Value = (Vec<Pose>, Vec<RefSample>)> {
    let pose =
        (-3.0..3.0f64, -3.0..3.0f64, -12.0..12.0f64).prop_map(|(x, y, t)| Pose::new(x, y, t));
    let reference = (
        -2.0..2.0f64,
        -2.0..2.0f64,
        -12.0..12.0f64,
        0.01..0.06f64,
        -0.3..0.3f64,
    )
        .prop_map(|(x, y, theta, v, w)| RefSample { x, y, theta, v, w });
    (
        proptest::collection::vec(pose, n),
        proptest::collection::vec(reference, n),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn det_m_n_equals_the_closed_form_of_45(n in 1usize..=8, l in 0.01..20.0f64, seed in proptest::collection::vec(-10.0..10.0f64, 8)) {
        let m = lyapunov::m_n(&seed[..n], l);
        let det = m.determinant();
        let closed = lyapunov::det_m_n_closed_form(n, l);
        prop_assert!((det - closed).abs() <= 1e-9 * closed.abs().max(1.0), "n={n} l={l}: {det} vs {closed}");
        prop_assert!(closed > 0.0);
    }

    #[test]
    fn sigma_of_19_equals_21_and_is_antisymmetric((poses, refs) in state(2)) {
        let a = pairwise::sigma(&poses[0], &refs[0], &poses[1], &refs[1]);
        let b = pairwise::sigma_from_e_xy(&poses[0], &refs[0], &poses[1], &refs[1]);
        let c = pairwise::sigma(&poses[1], &refs[1], &poses[0], &refs[0]);
        prop_assert!((a - b).norm() < 1e-12);
        prop_assert!((a + c).norm() < 1e-12);
    }

    #[test]
    fn the_fast_law_equals_the_pairwise_law(n in 1usize..=12, (poses, refs) in state(12), l in 0.1..5.0f64) {
        let gains = Gains { l, ..paper_gains() };
        let fast = formation::control::commands(&poses[..n], &refs[..n], &gains, &LIMITS);
        let slow = pairwise::commands(&poses[..n], &refs[..n], &gains, &LIMITS);
        let errs = FleetErrors::new(&poses[..n], &refs[..n], &gains);
        prop_assert!((errs.alpha - pairwise::alpha(&poses[..n], &refs[..n], &gains)).abs() < 1e-10);
        for (f, s) in fast.iter().zip(&slow) {
            prop_assert!((f.v - s.v).abs() < 1e-12 && (f.w - s.w).abs() < 1e-10, "{f:?} vs {s:?}");
        }
    }

    #[test]
    fn lyapunov_derivative_29_is_non_positive_and_matches_its_closed_form((poses, refs) in state(5)) {
        let gains = paper_gains();
        let cmds = formation::control::commands(&poses, &refs, &gains, &LIMITS);
        let by_chain_rule = lyapunov::v_dot(&poses, &refs, &cmds, &gains);
        let closed = lyapunov::v_dot_closed_form(&poses, &refs, &gains, &LIMITS);
        prop_assert!((by_chain_rule - closed).abs() <= 1e-9 * closed.abs().max(1e-3), "{by_chain_rule} vs {closed}");
        prop_assert!(by_chain_rule <= 1e-12);
    }

    #[test]
    fn the_last_term_of_24b_respects_the_corrected_bound(n in 2usize..=8, (poses, refs) in state(8), l in 0.1..5.0f64) {
        // |k c_γ v_r γ_i / α| ≤ k √(1+(n−1)l) c_γ v_r: the bound the paper's (27d) misses.
        let gains = Gains { l, ..paper_gains() };
        let errs = FleetErrors::new(&poses[..n], &refs[..n], &gains);
        for i in 0..n {
            let gamma = errs.chi_gamma(i, poses[i].theta, l)[1];
            let term = gains.k * gains.c_gamma * refs[i].v * gamma / errs.alpha;
            let bound = gains.k * (1.0 + (n as f64 - 1.0) * l).sqrt() * gains.c_gamma * refs[i].v;
            prop_assert!(term.abs() <= bound * (1.0 + 1e-12));
        }
    }
}

#[test]
fn det_m_n_of_a_single_robot_is_one_not_nan() {
    // M_1 = I₂: nothing couples a lone robot.
    for l in [0.1, 2.0, 20.0] {
        assert_eq!(lyapunov::det_m_n_closed_form(1, l), 1.0);
        assert_eq!(lyapunov::m_n(&[0.7], l).determinant(), 1.0);
    }
}

#[test]
fn the_papers_27d_does_not_keep_omega_within_its_limit() {
    // One robot 1 m to the right of its +x path (y − 1), the others on theirs, paper gains, n = 4.
    let refs: Vec<RefSample> = (0..4)
        .map(|i| RefSample {
            x: i as f64 * 0.1,
            y: 0.0,
            theta: 0.0,
            v: 0.05,
            w: 0.0,
        })
        .collect();
    let mut poses: Vec<Pose> = refs.iter().map(|r| Pose::new(r.x, r.y, r.theta)).collect();
    poses[0].y -= 1.0;
    let cmds = formation::control::commands(&poses, &refs, &paper_gains(), &LIMITS);
    assert!(
        cmds[0].w > LIMITS.w_max,
        "ω = {} should exceed ω_max",
        cmds[0].w
    );
}

fn circle_model(n: usize, gains: Gains, h: f64) -> FleetModel {
    FleetModel {
        trajectories: (0..n)
            .map(|i| {
                Box::new(Circle {
                    r: 0.5,
                    omega: std::f64::consts::TAU / 60.0,
                    phase: 0.3 * i as f64,
                }) as Box<dyn Trajectory>
            })
            .collect(),
        gains,
        limits: LIMITS,
        h,
    }
}

#[test]
fn lyapunov_function_is_non_increasing_along_a_fine_step_run() {
    let model = circle_model(4, paper_gains(), 1e-3);
    let refs0 = model.references(0);
    // Metres off, headings near ±π from the references.
    let offs = [
        (2.0, -1.0, 3.1),
        (-1.5, 0.5, -3.1),
        (0.3, 2.2, 2.9),
        (-0.7, -1.8, -2.8),
    ];
    let mut poses: Vec<Pose> = refs0
        .iter()
        .zip(offs)
        .map(|(r, (dx, dy, dt))| Pose::new(r.x + dx, r.y + dy, r.theta + dt))
        .collect();
    let mut v_prev = lyapunov::v(&poses, &refs0, &model.gains);
    let v0 = v_prev;
    let steps = 60_000;
    for k in 0..steps {
        let refs = model.references(k);
        // Clamp off: the theorem speaks of the law's own commands.
        let cmds: Vec<Command> = model.commands(&poses, &refs);
        for (p, c) in poses.iter_mut().zip(&cmds) {
            *p = formation::kinematics::step_exact(*p, *c, model.h);
        }
        let v_now = lyapunov::v(&poses, &model.references(k + 1), &model.gains);
        // Sample and hold adds O(h²) per step; nothing larger may appear.
        assert!(
            v_now <= v_prev + 1e-7,
            "V rose at step {k}: {v_prev} -> {v_now}"
        );
        v_prev = v_now;
    }
    assert!(
        v_prev < 0.05 * v0,
        "V should have decreased substantially: {v0} -> {v_prev}"
    );
}

#[test]
fn from_random_starts_metres_away_every_robot_converges_with_the_clamp_on() {
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = |lo: f64, hi: f64| {
        // xorshift64*: a fixed seed keeps the test deterministic.
        rng ^= rng >> 12;
        rng ^= rng << 25;
        rng ^= rng >> 27;
        let u = (rng.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    };
    let mut clamps = 0;
    for trial in 0..4 {
        let model = circle_model(4, paper_gains(), 0.01);
        let poses: Vec<Pose> = model
            .references(0)
            .iter()
            .map(|r| {
                Pose::new(
                    r.x + uniform(-2.0, 2.0),
                    r.y + uniform(-2.0, 2.0),
                    r.theta + uniform(-3.0, 3.0),
                )
            })
            .collect();
        let mut last = None;
        let end = run_in_process(&model, PlantState::new(poses), &[], 60_000, |row| {
            last = Some(row)
        });
        let row = last.expect("rows were recorded");
        for (i, (p, r)) in row.poses.iter().zip(&row.refs).enumerate() {
            let e = ((r.x - p.x).powi(2) + (r.y - p.y).powi(2)).sqrt();
            assert!(e < 1e-3, "trial {trial}: robot {} still {e} m off", i + 1);
            assert!(
                (r.theta - p.theta).abs() < 1e-2,
                "trial {trial}: robot {} heading off",
                i + 1
            );
        }
        for i in 0..4 {
            for j in i + 1..4 {
                let d = |a: (f64, f64), b: (f64, f64)| {
                    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
                };
                let dr = d(
                    (row.refs[i].x, row.refs[i].y),
                    (row.refs[j].x, row.refs[j].y),
                );
                let da = d(
                    (row.poses[i].x, row.poses[i].y),
                    (row.poses[j].x, row.poses[j].y),
                );
                assert!(
                    (dr - da).abs() < 1e-3,
                    "trial {trial}: δ_{}{} = {}",
                    i + 1,
                    j + 1,
                    dr - da
                );
            }
        }
        clamps += end.total_clamps();
    }
    // Starts metres away saturate ω: the runs must really have exercised the clamp.
    assert!(clamps > 0, "no clamp was active in any trial");
}

/// The fast form as it was before the active set existed: the oracle the all-active law must
/// reproduce bit for bit.
fn old_fast_commands(poses: &[Pose], refs: &[RefSample], gains: &Gains) -> Vec<Command> {
    let n = poses.len();
    let e: Vec<[f64; 2]> = poses
        .iter()
        .zip(refs)
        .map(|(p, r)| [r.x - p.x, r.y - p.y])
        .collect();
    let mut sum = [0.0, 0.0];
    let mut sq = 0.0;
    for ei in &e {
        sum[0] += ei[0];
        sum[1] += ei[1];
        sq += ei[0] * ei[0] + ei[1] * ei[1];
    }
    let nf = n as f64;
    let mean = [sum[0] / nf, sum[1] / nf];
    let mut spread = 0.0;
    for ei in &e {
        let d = [ei[0] - mean[0], ei[1] - mean[1]];
        spread += d[0] * d[0] + d[1] * d[1];
    }
    let alpha = (gains.k * gains.k + sq + gains.l * nf * spread).sqrt();
    (0..n)
        .map(|i| {
            let ei = e[i];
            let w = [
                ei[0] + gains.l * nf * (ei[0] - mean[0]),
                ei[1] + gains.l * nf * (ei[1] - mean[1]),
            ];
            let (s, c) = poses[i].theta.sin_cos();
            let (chi, gamma) = (c * w[0] + s * w[1], -s * w[0] + c * w[1]);
            let r = &refs[i];
            let theta_e = r.theta - poses[i].theta;
            let k_chi = gains.k_chi.at(r.v, LIMITS.v_max);
            let phi = gains.saturation;
            let v = r.v * theta_e.cos() + phi.phi(k_chi, gains.c_chi, chi);
            let w = r.w
                + phi.phi(gains.k_theta, gains.c_theta, theta_e)
                + r.v * formation::kinematics::sinc(theta_e) * gains.k * gains.c_gamma * gamma
                    / alpha;
            Command { v, w }
        })
        .collect()
}

fn bits(c: &[Command]) -> Vec<(u64, u64)> {
    c.iter().map(|c| (c.v.to_bits(), c.w.to_bits())).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn the_all_active_law_is_the_old_law_bit_for_bit(n in 1usize..=12, (poses, refs) in state(12), l in 0.1..5.0f64) {
        let gains = Gains { l, ..paper_gains() };
        let all = vec![true; n];
        let old = old_fast_commands(&poses[..n], &refs[..n], &gains);
        let over = formation::control::commands_over(&poses[..n], &refs[..n], &gains, &LIMITS, &all);
        prop_assert_eq!(bits(&old), bits(&over));
        let plain = formation::control::commands(&poses[..n], &refs[..n], &gains, &LIMITS);
        prop_assert_eq!(bits(&old), bits(&plain));
    }

    #[test]
    fn the_fast_law_over_an_active_set_equals_the_pairwise_law(
        n in 1usize..=12, (poses, refs) in state(12), l in 0.1..5.0f64,
        mask in proptest::collection::vec(any::<bool>(), 12),
    ) {
        let gains = Gains { l, ..paper_gains() };
        let active = &mask[..n];
        let fast = formation::control::commands_over(&poses[..n], &refs[..n], &gains, &LIMITS, active);
        let slow = pairwise::commands_over(&poses[..n], &refs[..n], &gains, &LIMITS, active);
        let errs = FleetErrors::over(&poses[..n], &refs[..n], &gains, active);
        prop_assert_eq!(errs.members, active.iter().filter(|&&a| a).count());
        prop_assert!((errs.alpha - pairwise::alpha_over(&poses[..n], &refs[..n], &gains, active)).abs() < 1e-10);
        for (i, (f, s)) in fast.iter().zip(&slow).enumerate() {
            if !active[i] {
                prop_assert_eq!(*f, Command::default());
                prop_assert_eq!(*s, Command::default());
            }
            prop_assert!((f.v - s.v).abs() < 1e-12 && (f.w - s.w).abs() < 1e-10, "{f:?} vs {s:?}");
        }
    }

    #[test]
    fn the_law_over_an_active_set_is_the_law_of_the_smaller_fleet(
        n in 1usize..=12, (poses, refs) in state(12), l in 0.1..5.0f64,
        mask in proptest::collection::vec(any::<bool>(), 12),
    ) {
        // Robots outside A are not there for (24)-(26): the same law with n = |A|, bit for bit.
        let gains = Gains { l, ..paper_gains() };
        let active = &mask[..n];
        let over = formation::control::commands_over(&poses[..n], &refs[..n], &gains, &LIMITS, active);
        let idx: Vec<usize> = (0..n).filter(|&i| active[i]).collect();
        let sub_p: Vec<Pose> = idx.iter().map(|&i| poses[i]).collect();
        let sub_r: Vec<RefSample> = idx.iter().map(|&i| refs[i]).collect();
        let sub = formation::control::commands(&sub_p, &sub_r, &gains, &LIMITS);
        let picked: Vec<Command> = idx.iter().map(|&i| over[i]).collect();
        prop_assert_eq!(bits(&picked), bits(&sub));
    }

    #[test]
    fn the_last_term_of_24b_over_an_active_set_respects_the_bound_of_m(
        n in 2usize..=8, (poses, refs) in state(8), l in 0.1..5.0f64,
        mask in proptest::collection::vec(any::<bool>(), 8),
    ) {
        // |k c_γ v_r γ_i / α| ≤ k √(1+(m−1)l) c_γ v_r with m = |A|: the bound shrinks with A.
        let gains = Gains { l, ..paper_gains() };
        let active = &mask[..n];
        let errs = FleetErrors::over(&poses[..n], &refs[..n], &gains, active);
        let m = errs.members as f64;
        for i in (0..n).filter(|&i| active[i]) {
            let gamma = errs.chi_gamma(i, poses[i].theta, l)[1];
            let term = gains.k * gains.c_gamma * refs[i].v * gamma / errs.alpha;
            let bound = gains.k * (1.0 + (m - 1.0) * l).sqrt() * gains.c_gamma * refs[i].v;
            prop_assert!(term.abs() <= bound * (1.0 + 1e-12));
        }
    }
}
