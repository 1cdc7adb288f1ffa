use super::*;
use crate::reference::RefSample;

const SCENARIOS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios");

fn paper() -> Scenario {
    Scenario::load(format!("{SCENARIOS}/paper-ellipse.toml")).unwrap_or_else(|e| panic!("{e}"))
}

/// Straight-line reference at constant speed `v`, turning at `w`: for hand-made violations.
#[derive(Debug)]
struct Steady {
    v: f64,
    w: f64,
}

impl Trajectory for Steady {
    fn sample(&self, t: f64) -> RefSample {
        RefSample {
            x: self.v * t,
            y: 0.0,
            theta: self.w * t,
            v: self.v,
            w: self.w,
        }
    }
}

fn steady(v: f64, w: f64) -> Box<dyn Trajectory> {
    Box::new(Steady { v, w })
}

#[test]
fn the_paper_experiment_meets_every_assumption_but_is_warned_about_its_omega_claim() {
    let s = paper();
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    assert!(r.is_ok(), "{r}");
    let w: Vec<_> = r.warnings().collect();
    assert_eq!(w.len(), 4, "one per robot:\n{r}");
    // Ω = 2π/60; v_r peaks at a·Ω on the minor axis where ω_r = Ω·b/a.
    let om = std::f64::consts::TAU / 60.0;
    let expect = om * 0.3 / 0.6 + 0.4 + 10.0 * 7f64.sqrt() * 10.0 * 0.6 * om;
    for f in w {
        assert_eq!(f.assumption, Assumption::SteeringWorstCase);
        assert_eq!(f.bound, 1.7);
        assert!((f.value - expect).abs() < 1e-3, "{} vs {expect}", f.value);
    }
    let text = r.to_string();
    assert!(
        text.contains("✓ (27c)") && text.contains("✓ (27d)") && text.contains('⚠'),
        "{text}"
    );
}

#[test]
fn a_reference_that_stops_fails_the_positive_speed_assumption_once_per_agent() {
    let s = paper();
    let tr = vec![
        steady(0.05, 0.1),
        steady(0.0, 0.1),
        steady(0.05, 0.1),
        steady(0.05, 0.1),
    ];
    let r = check(&s, &tr);
    assert!(!r.is_ok());
    let f: Vec<_> = r.of(Assumption::VrPositive).collect();
    assert_eq!(f.len(), 1, "{r}");
    assert_eq!(
        (f[0].agent, f[0].first_t, f[0].failures),
        (Some(2), 0.0, 6001)
    );
    assert!(r.to_string().contains("✗ Thm 1: v_r(t) > 0"), "{r}");
}

#[test]
fn a_constant_k_chi_above_v_max_minus_v_r_breaks_27c_for_every_agent() {
    let mut s = paper();
    s.gains.k_chi = KChi::Constant(0.05);
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    let f: Vec<_> = r.of(Assumption::KChiBound).collect();
    assert_eq!(f.len(), 4, "{r}");
    for x in f {
        assert_eq!(x.field, "k_chi");
        assert_eq!(x.value, 0.05);
        // Worst where v_r is largest: v_max − a·Ω.
        assert!((x.bound - (0.1 - 0.6 * std::f64::consts::TAU / 60.0)).abs() < 1e-6);
        assert!(x.first_t <= x.worst_t);
    }
}

#[test]
fn too_large_a_steering_budget_breaks_27d_with_the_time_it_first_fails() {
    let mut s = paper();
    s.gains.k_theta = 1.3;
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    assert_eq!(r.of(Assumption::SteeringBudget).count(), 4, "{r}");
    assert!(r.to_string().contains("✗ (27d)"));
}

#[test]
fn non_positive_gains_and_coupling_are_reported_once_for_all_agents() {
    let mut s = paper();
    s.gains.c_gamma = 0.0;
    s.gains.l = -1.0;
    s.gains.k_chi = KChi::Constant(-0.01);
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    let gains: Vec<_> = r.of(Assumption::GainsPositive).collect();
    assert_eq!(gains.len(), 1);
    assert_eq!((gains[0].field.as_str(), gains[0].agent), ("c_gamma", None));
    assert_eq!(r.of(Assumption::CouplingPositive).count(), 1);
    let kchi: Vec<_> = r.of(Assumption::KChiPositive).collect();
    assert_eq!((kchi.len(), kchi[0].agent), (1, None), "{r}");
}

#[test]
fn references_faster_than_the_robot_break_the_limit_assumptions() {
    let s = paper();
    let tr = vec![
        steady(0.2, 0.1),
        steady(0.05, 2.0),
        steady(0.05, 0.1),
        steady(0.05, 0.1),
    ];
    let r = check(&s, &tr);
    assert_eq!(
        r.of(Assumption::VrBelowVmax)
            .map(|f| f.agent)
            .collect::<Vec<_>>(),
        [Some(1)]
    );
    assert_eq!(
        r.of(Assumption::WrBelowWmax)
            .map(|f| f.agent)
            .collect::<Vec<_>>(),
        [Some(2)]
    );
}

#[test]
fn a_non_finite_reference_fails_rather_than_passes() {
    let s = paper();
    let tr = vec![
        steady(f64::NAN, 0.1),
        steady(0.05, 0.1),
        steady(0.05, 0.1),
        steady(0.05, 0.1),
    ];
    let r = check(&s, &tr);
    assert!(!r.is_ok());
    assert!(r.of(Assumption::VrPositive).any(|f| f.agent == Some(1)));
}

#[test]
fn checking_sixty_four_agents_over_six_thousand_steps_is_quick() {
    let s = paper();
    let tr: Vec<_> = (0..64).map(|_| steady(0.05, 0.1)).collect();
    let t0 = std::time::Instant::now();
    let r = check(&s, &tr);
    assert_eq!(r.samples, 6001);
    // Generous for an unoptimised build on a shared machine.
    assert!(t0.elapsed().as_secs_f64() < 5.0);
}
