use super::*;
use crate::control::{KChi, Saturation};
use crate::reference::Direction;
use proptest::prelude::*;

const SCENARIOS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios");

/// A small valid file; the broken-file table mutates it one line at a time.
const BASE: &str = r#"h = 0.01
duration = 1.0

[limits]
v_max = 0.1
w_max = 1.7

[gains]
c_chi = 10.0
c_theta = 1.0
c_gamma = 2.0
k = 2.0
l = 1.0
k_theta = 0.4
k_chi = "vmax_minus_vr"

[[agents]]
id = 1
reference = { type = "circle", radius = 0.5, period = 60.0 }

[[agents]]
id = 2
reference = { type = "line", start = [0.0, 0.0], heading = 0.0, speed = 0.05 }

[[disturbances]]
t = 0.5
agent = 2
by = { dx = 0.1, dy = 0.0 }
"#;

fn shipped() -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(SCENARIOS)
        .expect("scenarios directory")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn the_base_file_of_the_broken_file_table_is_valid() {
    let s = Scenario::parse(BASE, "base.toml").expect("valid");
    assert_eq!(s.name, "base");
    assert_eq!(s.n(), 2);
    assert_eq!(s.steps(), 100);
}

#[test]
fn every_shipped_scenario_parses_and_meets_every_assumption_of_theorem_1() {
    let files = shipped();
    assert!(
        files.len() >= 5,
        "expected at least 5 scenarios, found {files:?}"
    );
    for f in files {
        let s = Scenario::load(&f).unwrap_or_else(|e| panic!("{e}"));
        let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
        let report = crate::validate::check(&s, &tr);
        assert!(report.is_ok(), "{}:\n{report}", f.display());
        assert_eq!(s.initial_poses(&tr).len(), s.n());
    }
}

#[test]
fn the_paper_scenario_holds_exactly_the_numbers_of_section_v() {
    let s =
        Scenario::load(format!("{SCENARIOS}/paper-ellipse.toml")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.name, "paper-ellipse");
    assert_eq!((s.h, s.duration, s.steps()), (0.01, 60.0, 6000));
    assert_eq!((s.limits.v_max, s.limits.w_max), (0.1, 1.7));
    let g = s.gains;
    assert_eq!(
        (g.c_chi, g.c_gamma, g.k, g.c_theta),
        (10.0, 10.0, 10.0, 1.0)
    );
    assert_eq!((g.k_theta, g.l), (0.4, 2.0));
    assert_eq!(g.k_chi, KChi::VmaxMinusVr { margin: 0.0 });
    assert_eq!(g.saturation, Saturation::Tanh);
    assert_eq!(s.n(), 4);
    assert!(s.leader.is_none());
    for (i, a) in s.agents.iter().enumerate() {
        assert_eq!(a.id, i + 1);
        assert_eq!(a.initial, None, "robots start on their references");
        let want = ReferenceSpec::Ellipse {
            center: [0.0, 0.0],
            a: 0.6,
            b: 0.3,
            period: 60.0,
            phase: [0.0, 0.35, 0.7, 1.05][i],
            direction: Direction::Ccw,
            rotation: 0.0,
        };
        assert_eq!(a.motion, Motion::Reference(want));
        assert!(((i as f64) * 0.35 - [0.0, 0.35, 0.7, 1.05][i]).abs() < 1e-15);
    }
    let d: Vec<_> = s
        .disturbances
        .iter()
        .map(|d| (d.step, d.agent, d.push))
        .collect();
    assert_eq!(
        d,
        vec![
            (
                2000,
                2,
                Push::By {
                    dx: 0.0,
                    dy: 0.15,
                    dtheta: 0.0
                }
            ),
            (
                4100,
                1,
                Push::By {
                    dx: -0.15,
                    dy: 0.0,
                    dtheta: 0.0
                }
            ),
        ]
    );
    assert_eq!(s.disturbances_at(4100).count(), 1);
    assert_eq!(s.disturbances_at(4099).count(), 0);
}

#[test]
fn the_paper_robots_start_on_their_ellipse_points_at_t_0() {
    let s =
        Scenario::load(format!("{SCENARIOS}/paper-ellipse.toml")).unwrap_or_else(|e| panic!("{e}"));
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    for (i, p) in s.initial_poses(&tr).iter().enumerate() {
        let phi = i as f64 * 0.35;
        assert!((p.x - 0.6 * (-phi).cos()).abs() < 1e-12);
        assert!((p.y - 0.3 * (-phi).sin()).abs() < 1e-12);
    }
}

/// (case, replace this, by this, field path named, line named).
const BROKEN: &[(&str, &str, &str, &str, usize)] = &[
    ("missing field", "w_max = 1.7\n", "", "limits.w_max", 4),
    (
        "wrong type",
        "v_max = 0.1",
        "v_max = \"fast\"",
        "limits.v_max",
        5,
    ),
    (
        "unknown key",
        "k_theta = 0.4",
        "k_theta = 0.4\nk_tehta = 0.4",
        "gains.k_tehta",
        15,
    ),
    (
        "syntax error",
        "v_max = 0.1",
        "v_max = = 0.1",
        "limits.v_max",
        5,
    ),
    ("non-positive h", "h = 0.01", "h = 0.0", "h", 1),
    (
        "duration off the grid",
        "duration = 1.0",
        "duration = 1.005",
        "duration",
        2,
    ),
    (
        "negative period",
        "period = 60.0",
        "period = -3",
        "agents[0].reference.period",
        19,
    ),
    (
        "unknown primitive",
        "type = \"circle\"",
        "type = \"spiral\"",
        "agents[0].reference.type",
        19,
    ),
    (
        "line with speed 0",
        "speed = 0.05",
        "speed = 0.0",
        "agents[1].reference.speed",
        23,
    ),
    ("duplicate ids", "id = 2", "id = 1", "agents[1].id", 22),
    ("id out of range", "id = 2", "id = 3", "agents[1].id", 22),
    ("negative id", "id = 2", "id = -2", "agents[1].id", 22),
    (
        "offset without a formation",
        "reference = { type = \"line\", start = [0.0, 0.0], heading = 0.0, speed = 0.05 }",
        "offset = { offset = [0.0, 0.1] }",
        "agents[1].offset",
        23,
    ),
    (
        "agent with neither reference nor offset",
        "reference = { type = \"line\", start = [0.0, 0.0], heading = 0.0, speed = 0.05 }",
        "",
        "agents[1]",
        21,
    ),
    (
        "bad k_chi word",
        "k_chi = \"vmax_minus_vr\"",
        "k_chi = \"max\"",
        "gains.k_chi",
        15,
    ),
    (
        "margin with a constant k_chi",
        "k_chi = \"vmax_minus_vr\"",
        "k_chi = 0.01\nk_chi_margin = 0.0",
        "gains.k_chi_margin",
        16,
    ),
    (
        "disturbance of an unknown agent",
        "agent = 2",
        "agent = 3",
        "disturbances[0].agent",
        27,
    ),
    (
        "disturbance off the step grid",
        "t = 0.5",
        "t = 0.505",
        "disturbances[0].t",
        26,
    ),
    (
        "disturbance after the end",
        "t = 0.5",
        "t = 2.0",
        "disturbances[0].t",
        26,
    ),
    (
        "disturbance with both by and to",
        "by = { dx = 0.1, dy = 0.0 }",
        "by = { dx = 0.1, dy = 0.0 }\nto = { x = 0.0, y = 0.0, theta = 0.0 }",
        "disturbances[0].to",
        29,
    ),
    (
        "disturbance with neither",
        "by = { dx = 0.1, dy = 0.0 }",
        "",
        "disturbances[0]",
        25,
    ),
    (
        "initial pose missing theta",
        "id = 1\n",
        "id = 1\ninitial = { x = 0.0, y = 0.0 }\n",
        "agents[0].initial.theta",
        19,
    ),
];

#[test]
fn every_broken_file_is_refused_with_its_file_line_and_field() {
    let mut wrong = Vec::new();
    for &(case, from, to, path, line) in BROKEN {
        assert!(BASE.contains(from), "{case}: base lacks {from:?}");
        let text = BASE.replacen(from, to, 1);
        let err = match Scenario::parse(&text, "scenarios/broken.toml") {
            Ok(_) => {
                wrong.push(format!("{case}: accepted"));
                continue;
            }
            Err(e) => e,
        };
        let msg = err.to_string();
        let Some(at) = err.location() else {
            wrong.push(format!("{case}: no location: {msg}"));
            continue;
        };
        let prefix = format!("scenarios/broken.toml:{line}:{}: {path}: ", at.col);
        if at.path != path || at.line != line || !msg.starts_with(&prefix) {
            wrong.push(format!("{case}: want {path} at line {line}, got {msg}"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn a_negative_period_reads_like_a_compiler_diagnostic() {
    let text = BASE.replacen("period = 60.0", "period = -3", 1);
    let e = Scenario::parse(&text, "scenarios/x.toml")
        .err()
        .map(|e| e.to_string());
    let e = e.unwrap_or_default();
    assert!(e.starts_with("scenarios/x.toml:19:"), "{e}");
    assert!(e.contains("agents[0].reference.period"), "{e}");
    assert!(e.contains("-3"), "{e}");
}

#[test]
fn zero_agents_are_refused_naming_the_agents_field() {
    let text = BASE.split("[[agents]]").next().unwrap_or_default();
    let e = Scenario::parse(text, "z.toml").err();
    let e = e.map(|e| e.to_string()).unwrap_or_default();
    assert!(e.starts_with("z.toml:1:1: agents:"), "{e}");
}

#[test]
fn ids_may_appear_in_any_order_and_agents_come_back_sorted_by_id() {
    let text = BASE
        .replacen("id = 1", "id = 9", 1)
        .replacen("id = 2", "id = 1", 1)
        .replacen("id = 9", "id = 2", 1);
    let s = Scenario::parse(&text, "o.toml").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.agents[0].id, 1);
    assert!(matches!(
        &s.agents[0].motion,
        Motion::Reference(ReferenceSpec::Line { .. })
    ));
}

#[test]
fn an_absolute_push_keeps_the_continuous_heading_nearest_the_robot() {
    let d = Disturbance {
        step: 0,
        t: 0.0,
        agent: 1,
        push: Push::To {
            x: 1.0,
            y: 2.0,
            theta: 0.1,
        },
    };
    let p = d.apply(Pose::new(0.0, 0.0, 4.0 * std::f64::consts::PI + 0.3));
    assert_eq!((p.x, p.y), (1.0, 2.0));
    assert!((p.theta - (4.0 * std::f64::consts::PI + 0.1)).abs() < 1e-12);
}

#[test]
fn the_hash_is_fnv1a_of_the_exact_bytes() {
    assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
    assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    let a = Scenario::parse(BASE, "a.toml").unwrap_or_else(|e| panic!("{e}"));
    let b =
        Scenario::parse(&format!("{BASE}# comment\n"), "a.toml").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(a.hash(), fnv1a(BASE.as_bytes()));
    assert_ne!(a.hash(), b.hash(), "a comment is a different file");
}

#[test]
fn an_explicit_name_overrides_the_file_stem() {
    let s = Scenario::parse(&format!("name = \"x\"\n{BASE}"), "dir/y.toml")
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.name, "x");
}

#[test]
fn a_missing_file_is_an_io_error_naming_the_path() {
    let e = Scenario::load("/nonexistent/s.toml")
        .err()
        .map(|e| e.to_string());
    assert!(e
        .unwrap_or_default()
        .starts_with("/nonexistent/s.toml: cannot read"));
}

fn mutate(base: &str, edits: &[(usize, usize, String)]) -> String {
    let mut s = base.to_owned();
    for (at, del, ins) in edits {
        if s.is_empty() {
            s.push_str(ins);
            continue;
        }
        let mut a = at % s.len();
        while !s.is_char_boundary(a) {
            a -= 1;
        }
        let mut b = (a + del % 8).min(s.len());
        while !s.is_char_boundary(b) {
            b -= 1;
        }
        s.replace_range(a..b, ins);
    }
    s
}

proptest! {
    #[test]
    fn parsing_arbitrary_text_never_panics(text in "\\PC{0,200}") {
        let _ = Scenario::parse(&text, "fuzz.toml");
    }

    #[test]
    fn parsing_a_mutated_valid_file_never_panics(
        edits in proptest::collection::vec((any::<usize>(), any::<usize>(), "[-=\\[\\]{}\",.0-9a-z_ \n]{0,6}"), 1..5),
        which in 0usize..2,
    ) {
        let base = if which == 0 { BASE } else { include_str!("../../../scenarios/breathing-platoon.toml") };
        let text = mutate(base, &edits);
        let _ = Scenario::parse(&text, "fuzz.toml");
    }
}

#[test]
fn a_file_whose_constant_k_chi_breaks_27c_parses_but_fails_validation() {
    let text = BASE.replacen("k_chi = \"vmax_minus_vr\"", "k_chi = 0.08", 1);
    let s = Scenario::parse(&text, "c.toml").unwrap_or_else(|e| panic!("{e}"));
    let tr = s.trajectories().unwrap_or_else(|e| panic!("{e}"));
    let r = crate::validate::check(&s, &tr);
    let agents: Vec<_> = r
        .of(crate::validate::Assumption::KChiBound)
        .map(|f| (f.agent, f.field.clone()))
        .collect();
    assert_eq!(
        agents,
        [(Some(1), "k_chi".into()), (Some(2), "k_chi".into())],
        "{r}"
    );
}

#[test]
#[ignore = "prints the diagnostics of the broken-file table for eyeballing"]
fn print_broken_file_diagnostics() {
    for &(_, from, to, _, _) in BROKEN {
        if let Err(e) = Scenario::parse(&BASE.replacen(from, to, 1), "scenarios/broken.toml") {
            println!("{e}");
        }
    }
    let s = Scenario::parse(
        &BASE.replacen("k_chi = \"vmax_minus_vr\"", "k_chi = 0.08", 1),
        "c.toml",
    );
    if let Ok(s) = s {
        if let Ok(tr) = s.trajectories() {
            println!("{}", crate::validate::check(&s, &tr));
        }
    }
    let s = Scenario::load(format!("{SCENARIOS}/paper-ellipse.toml"));
    if let Ok(s) = s {
        if let Ok(tr) = s.trajectories() {
            println!("{}", crate::validate::check(&s, &tr));
        }
    }
}

#[test]
fn safety_defaults_to_e_pucks_without_an_arena_and_reads_radii_and_the_arena() {
    let s = Scenario::parse(BASE, "base.toml").expect("valid");
    assert_eq!(s.safety, crate::record::SafetySpec::epucks(2));
    let text = BASE.replace("id = 2\n", "id = 2\nradius = 0.1\n")
        + "[safety]\nradius = 0.05\narena = { x = [-1.0, 2.0], y = [-0.5, 0.5] }\n";
    let s = Scenario::parse(&text, "safety.toml").expect("valid");
    assert_eq!(s.safety.radii, vec![0.05, 0.1]);
    let a = s.safety.arena.expect("arena");
    assert_eq!((a.x_min, a.x_max, a.y_min, a.y_max), (-1.0, 2.0, -0.5, 0.5));
    for (extra, field) in [
        ("[safety]\nradius = 0.0\n", "safety.radius: must be > 0"),
        (
            "[safety]\narena = { x = [1.0, -1.0], y = [-1.0, 1.0] }\n",
            "safety.arena.x: must be [min, max] with min < max",
        ),
        ("[safety]\nradius = 0.05\nwalls = 4\n", "walls"),
    ] {
        let e = Scenario::parse(&(BASE.to_owned() + extra), "bad.toml").expect_err(extra);
        assert!(e.to_string().contains(field), "{extra}: {e}");
    }
    let e = Scenario::parse(
        &BASE.replace("id = 2\n", "id = 2\nradius = -1\n"),
        "bad.toml",
    )
    .expect_err("negative radius");
    assert!(
        e.to_string().contains("agents[1].radius: must be > 0"),
        "{e}"
    );
}

#[test]
fn membership_events_are_parsed_sorted_and_every_bad_field_is_named() {
    let with = |m: &str| format!("{BASE}\n{m}");
    let ok = with(
        "[[membership]]\nt = 0.8\nagent = 1\nevent = \"join\"\n\n\
         [[membership]]\nt = 0.2\nagent = 1\nevent = \"leave\"\n",
    );
    let s = Scenario::parse(&ok, "m.toml").expect("valid");
    let got: Vec<(u64, usize, Event)> = s
        .membership
        .iter()
        .map(|m| (m.step, m.agent, m.event))
        .collect();
    assert_eq!(got, [(20, 1, Event::Leave), (80, 1, Event::Join)]);
    for (m, field, says) in [
        (
            "[[membership]]\nt = 0.2\nagent = 1\nevent = \"jion\"\n",
            "membership[0].event",
            "must be \"leave\" or \"join\", got \"jion\"",
        ),
        (
            "[[membership]]\nt = 0.2\nagent = 3\nevent = \"leave\"\n",
            "membership[0].agent",
            "no agent with id 3",
        ),
        (
            "[[membership]]\nt = 0.205\nagent = 1\nevent = \"leave\"\n",
            "membership[0].t",
            "step grid",
        ),
        (
            "[[membership]]\nt = 5.0\nagent = 1\nevent = \"leave\"\n",
            "membership[0].t",
            "must be in [0, duration",
        ),
        (
            "[[membership]]\nt = 0.2\nagent = 1\nevent = \"leave\"\nwho = 2\n",
            "membership[0]",
            "who",
        ),
    ] {
        let e = Scenario::parse(&with(m), "m.toml")
            .expect_err(m)
            .to_string();
        assert!(e.contains(field) && e.contains(says), "{m}: {e}");
    }
}
