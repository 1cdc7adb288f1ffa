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

/// A scenario of `body` (agents or a formation) with loose limits and gains, so that only the
/// assumption under test can fail.
fn scenario_of(body: &str) -> Scenario {
    let text = format!(
        "h = 0.01\nduration = 40.0\n[limits]\nv_max = 0.5\nw_max = 3.0\n\
         [gains]\nc_chi = 1.0\nc_theta = 1.0\nc_gamma = 0.1\nk = 1.0\nl = 1.0\nk_theta = 0.1\n\
         k_chi = \"vmax_minus_vr\"\n{body}"
    );
    Scenario::parse(&text, "test.toml").unwrap_or_else(|e| panic!("{e}"))
}

fn checked(body: &str) -> Report {
    let s = scenario_of(body);
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    check(&s, &tr)
}

const ARC_LEADER: &str = r#"
[formation]
leader = { type = "piecewise", start = [0.0, 0.0], heading = 0.0, segments = [
  { type = "straight", length = 1.0, speed = 0.1 },
  { type = "arc", radius = 0.3, angle = 3.0, speed = 0.1 },
  { type = "straight", length = 1.0, speed = 0.1 },
] }
"#;

#[test]
fn a_piecewise_path_whose_pieces_change_speed_is_refused_with_time_and_size() {
    let r = checked(
        r#"
[[agents]]
id = 1
reference = { type = "piecewise", start = [0.0, 0.0], heading = 0.0, segments = [
  { type = "straight", length = 1.0, speed = 0.05 },
  { type = "straight", length = 1.0, speed = 0.08 },
] }
"#,
    );
    assert!(!r.is_ok(), "{r}");
    let f: Vec<_> = r.of(Assumption::VrContinuous).collect();
    assert_eq!(f.len(), 1, "{r}");
    // The joint is at 1 m / 0.05 m/s = 20 s; the path repeats every 20 + 12.5 s.
    assert_eq!(f[0].agent, Some(1));
    assert!((f[0].first_t - 20.0).abs() < 1e-6, "{r}");
    assert!((f[0].value - 0.03).abs() < 1e-9, "{r}");
    assert_eq!(r.of(Assumption::ThetaContinuous).count(), 0, "{r}");
    let text = r.to_string();
    assert!(
        text.contains("✗ Thm 1: v_r(t) uniformly continuous")
            && text.contains("agent 1: jump of v_r [m/s] = 0.030000")
            && text.contains("t = 20.00 s"),
        "{text}"
    );
}

#[test]
fn an_offset_along_the_track_of_a_piecewise_leader_makes_its_heading_jump_45_degrees() {
    let r = checked(&format!(
        "{ARC_LEADER}\n[[agents]]\nid = 1\noffset = {{ offset = [0.0, 0.0] }}\n\
         [[agents]]\nid = 2\noffset = {{ offset = [-0.3, 0.0] }}\n"
    ));
    let f: Vec<_> = r.of(Assumption::ThetaContinuous).collect();
    assert_eq!(f.len(), 1, "only the offset agent:\n{r}");
    assert_eq!(f[0].agent, Some(2));
    // Entering the arc (ω_L = 1/3 rad/s) at 10 s: ω_L·d_x = −0.1 m/s sideways against 0.1 along.
    assert!((f[0].first_t - 10.0).abs() < 1e-6, "{r}");
    assert!(
        (f[0].value - std::f64::consts::FRAC_PI_4).abs() < 1e-6,
        "{r}"
    );
    // Leaving the arc it jumps back: two joints per lap.
    assert!(f[0].failures >= 2, "{r}");
    // Along the track nothing changes the speed: v_r = √(v² + (ω_L d_x)²) jumps too, by 41 mm/s.
    let v: Vec<_> = r.of(Assumption::VrContinuous).collect();
    assert_eq!(v.len(), 1, "{r}");
    assert!((v[0].value - (0.1f64.hypot(0.1) - 0.1)).abs() < 1e-6, "{r}");
}

#[test]
fn a_sideways_offset_on_a_piecewise_leader_makes_v_r_jump() {
    let r = checked(&format!(
        "{ARC_LEADER}\n[[agents]]\nid = 1\noffset = {{ offset = [0.0, 0.1] }}\n"
    ));
    let f: Vec<_> = r.of(Assumption::VrContinuous).collect();
    assert_eq!(f.len(), 1, "{r}");
    // 0.1 m/s on the straight, (0.3 − 0.1)/0.3 · 0.1 m/s on the arc.
    assert!((f[0].value - 0.1 / 3.0).abs() < 1e-9, "{r}");
    assert!((f[0].first_t - 10.0).abs() < 1e-6, "{r}");
    assert_eq!(r.of(Assumption::ThetaContinuous).count(), 0, "{r}");
}

#[test]
fn omega_r_may_jump_at_joints_of_equal_speed_pieces() {
    let s = Scenario::load(format!("{SCENARIOS}/piecewise-corners.toml"))
        .unwrap_or_else(|e| panic!("{e}"));
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    assert!(r.is_ok(), "{r}");
    for a in [
        Assumption::VrContinuous,
        Assumption::ThetaContinuous,
        Assumption::LiftDefined,
    ] {
        assert_eq!(r.of(a).count(), 0, "{r}");
    }
}

#[test]
fn an_offset_beyond_the_leaders_turning_radius_breaks_the_heading_lift() {
    // Left of a left-turning circle of radius 0.3, 0.5 m out: the agent runs backwards.
    let leader = "[formation]\nleader = { type = \"circle\", center = [0.0, 0.0], radius = 0.3, \
                  period = 60.0 }\n";
    let r = checked(&format!(
        "{leader}[[agents]]\nid = 1\noffset = {{ offset = [0.0, 0.5] }}\n\
         [[agents]]\nid = 2\noffset = {{ offset = [0.0, 0.2] }}\n"
    ));
    let f: Vec<_> = r.of(Assumption::LiftDefined).collect();
    assert_eq!(f.len(), 1, "{r}");
    assert_eq!((f[0].agent, f[0].first_t), (Some(1), 0.0), "{r}");
    assert!((f[0].value - std::f64::consts::PI).abs() < 1e-9, "{r}");
    assert!(
        r.to_string()
            .contains("✗ formation: |θ_r,i(t) − θ_L(t)| < π"),
        "{r}"
    );
}

#[test]
fn every_shipped_scenario_has_continuous_references() {
    for entry in std::fs::read_dir(SCENARIOS).unwrap_or_else(|e| panic!("{e}")) {
        let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
        if path.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
        let r = check(&s, &tr);
        assert!(r.is_ok(), "{}:\n{r}", path.display());
    }
}

#[test]
fn the_default_report_of_the_paper_is_one_verdict_that_names_the_clamp_not_a_contradiction() {
    let s = paper();
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = check(&s, &tr);
    let brief = r.brief();
    assert_eq!(brief.lines().count(), 1, "{brief}");
    assert!(
        brief.starts_with("Theorem 1: every assumption holds (4 agent(s) × 6001 samples)")
            && brief.contains("up to 17.08 rad/s, above ω_max = 1.7")
            && brief.contains("the actuator clamp then cuts ω"),
        "{brief}"
    );
    assert!(
        !brief.contains('⚠') && !brief.contains("warning"),
        "{brief}"
    );
}

#[test]
fn the_default_report_of_a_refused_scenario_lists_each_failing_agent() {
    let mut s = paper();
    s.gains.k_theta = 1.3;
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let brief = check(&s, &tr).brief();
    assert!(brief.contains("✗ (27d)"), "{brief}");
    for id in 1..=4 {
        assert!(
            brief.contains(&format!("agent {id}: k_theta + c_gamma·v_r")),
            "{brief}"
        );
    }
    assert!(
        brief.ends_with("Theorem 1: 4 failure(s) of its assumptions (4 agent(s) × 6001 samples): (27d) k_θ + c_γ·v_r(t) ≤ ω_max − |ω_r(t)|"),
        "{brief}"
    );
}
