//! Studies: expansion, determinism across thread counts, and the paper's claim about l.

use std::path::{Path, PathBuf};

use formation_study::{execute, output, prepare_all, Study};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A study file in a temporary directory whose base is the shipped paper-ellipse scenario.
fn study(name: &str, body: &str) -> Study {
    let dir = std::env::temp_dir().join(format!("formation-study-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let base = repo().join("scenarios/paper-ellipse.toml");
    let text = format!("scenario = {:?}\n{body}", base.display().to_string());
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, &text).expect("write study");
    let s = Study::load(&path);
    let _ = std::fs::remove_dir_all(&dir);
    s.unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_grid_expands_in_axis_order_with_reproducible_starts() {
    let body = "[[axes]]\nparam = \"gains.l\"\nvalues = [1.0, 2.0]\n\
                [[axes]]\nparam = \"disturbances[0].size\"\nrange = { from = 0.1, to = 0.3, count = 3 }\n\
                [random_starts]\ncount = 4\ndistance = [0.5, 1.0]\nseed = 9\n";
    let s = study("grid", body);
    let runs = s.runs();
    assert_eq!((s.points(), s.run_count(), runs.len()), (6, 24, 24));
    // First axis slowest, random starts fastest.
    let l: Vec<f64> = runs.iter().map(|r| r.values[0]).collect();
    assert_eq!(&l[..12], &[1.0; 12]);
    assert_eq!(&l[12..], &[2.0; 12]);
    let size: Vec<f64> = runs.iter().step_by(4).map(|r| r.values[1]).collect();
    let want = [0.1, 0.2, 0.3, 0.1, 0.2, 0.3];
    for (a, b) in size.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{size:?}");
    }
    let starts: Vec<Option<usize>> = runs.iter().take(8).map(|r| r.start).collect();
    let want: Vec<Option<usize>> = [0, 1, 2, 3, 0, 1, 2, 3].map(Some).to_vec();
    assert_eq!(starts, want);
    assert!(runs.iter().enumerate().all(|(i, r)| r.index == i));

    // The values land in the scenario; a start is the same every time and at every point.
    let p5 = s.prepare(&runs[5]).expect("run 5");
    assert_eq!(p5.scenario.gains.l, 1.0);
    let by = p5.scenario.disturbances[0].push;
    assert_eq!(
        by,
        formation::kinematics::Reposition::By {
            dx: 0.0,
            dy: 0.2,
            dtheta: 0.0
        }
    );
    let poses = |i: usize| -> Vec<_> {
        let p = s.prepare(&runs[i]).expect("run");
        p.scenario.agents.iter().map(|a| a.initial).collect()
    };
    assert_eq!(poses(5), poses(5));
    assert_eq!(poses(1), poses(13), "start 1 at l = 1 and at l = 2");
    assert_ne!(poses(1), poses(2), "starts differ from each other");
    let d = p5.start_distance;
    assert!((0.5..=1.0).contains(&d), "mean start distance {d}");

    // Another seed, other starts; a sample instead of the grid is reproducible too.
    let other = study("grid2", &body.replace("seed = 9", "seed = 10"));
    let q: Vec<_> = other
        .prepare(&other.runs()[1])
        .expect("run")
        .scenario
        .agents
        .iter()
        .map(|a| a.initial)
        .collect();
    assert_ne!(q, poses(1));
    let sampled = format!("{body}[sample]\ncount = 5\nseed = 3\n");
    let (a, b) = (study("s1", &sampled), study("s2", &sampled));
    assert_eq!(a.run_count(), 20);
    assert_eq!(a.runs(), b.runs());
    assert!(a
        .runs()
        .iter()
        .all(|r| (1.0..=2.0).contains(&r.values[0]) && (0.1..=0.3).contains(&r.values[1])));
}

#[test]
fn bad_study_input_names_the_field() {
    let dir = std::env::temp_dir().join(format!("formation-study-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let base = repo().join("scenarios/paper-ellipse.toml");
    let cases = [
        ("[[axes]]\nparam = \"gains.l\"\n", "axes[0]"),
        (
            "[[axes]]\nparam = \"gains..l\"\nvalues = [1.0]\n",
            "axes[0].param",
        ),
        (
            "[[axes]]\nparam = \"gains.l\"\nrange = { from = 1.0, to = 2.0, count = 0 }\n",
            "axes[0].range.count",
        ),
        (
            "[random_starts]\ncount = 3\ndistance = [2.0, 1.0]\nseed = 1\n",
            "random_starts.distance",
        ),
        (
            "[[axes]]\nparam = \"gains.l\"\nvalues = [1.0]\nbogus = 1\n",
            "bogus",
        ),
    ];
    for (body, field) in cases {
        let path = dir.join("bad.toml");
        std::fs::write(
            &path,
            format!("scenario = {:?}\n{body}", base.display().to_string()),
        )
        .expect("write");
        let e = Study::load(&path).expect_err(body).to_string();
        assert!(e.contains(field), "{body}: {e}");
        assert_eq!(Study::load(&path).expect_err(body).exit_code(), 2);
    }
    // A value the scenario refuses is reported for its run, before anything runs.
    let path = dir.join("bad-run.toml");
    let body = "[[axes]]\nparam = \"limits.w_max\"\nvalues = [1.0, -1.0]\n";
    std::fs::write(
        &path,
        format!("scenario = {:?}\n{body}", base.display().to_string()),
    )
    .expect("write");
    let s = Study::load(&path).expect("parses");
    let e = prepare_all(&s).expect_err("w_max = -1");
    assert!(e.to_string().contains("run 1 (limits.w_max = -1)"), "{e}");
    assert!(e.to_string().contains("limits.w_max: must be > 0"), "{e}");
    assert_eq!(e.exit_code(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_parallel_study_writes_the_same_results_as_a_serial_one() {
    let s = study(
        "parallel",
        "[set]\nduration = 24.0\n\
         disturbances = [{ t = 20.0, agent = 2, by = { dx = 0.0, dy = 0.15 } }]\n\
         [[axes]]\nparam = \"gains.l\"\nvalues = [0.5, 2.0, 6.0]\n\
         [random_starts]\ncount = 3\ndistance = [0.0, 0.3]\nseed = 5\n",
    );
    let prepared = prepare_all(&s).expect("prepare");
    let serial = execute(&s, &prepared, 1, &|| {}).expect("serial");
    let parallel = execute(&s, &prepared, 2, &|| {}).expect("parallel");
    assert_eq!(parallel.threads, 2);
    let (a, b) = (
        output::results_csv(&s, &serial.results),
        output::results_csv(&s, &parallel.results),
    );
    assert_eq!(a.lines().count(), 10, "{a}");
    assert!(a == b, "results.csv differs:\n{a}\n---\n{b}");
    // The push at 20 s is in every row, with its settling columns.
    assert!(a
        .lines()
        .next()
        .is_some_and(|h| h.contains("d1_settle_formation_s")));
}

#[test]
fn coupling_l_study_formation_settles_faster_after_the_20_s_push_as_l_grows() {
    let s = Study::load(&repo().join("studies/coupling-l.toml")).expect("shipped study");
    let prepared = prepare_all(&s).expect("prepare");
    let out = execute(&s, &prepared, 0, &|| {}).expect("run");
    // Median over the starts of the formation settling after push 1; never settled = ∞.
    let medians: Vec<(f64, f64)> = output::groups(&out.results)
        .into_iter()
        .map(|g| {
            let mut v: Vec<f64> = g
                .iter()
                .map(|r| r.after[0].formation.unwrap_or(f64::INFINITY))
                .collect();
            v.sort_by(f64::total_cmp);
            (g[0].spec.values[0], v[v.len() / 2])
        })
        .collect();
    eprintln!("l, median formation settling after the 20 s push: {medians:?}");
    assert!(medians.len() >= 5);
    for w in medians.windows(2) {
        assert!(
            w[1].1 <= w[0].1,
            "settling grows from l = {} to l = {}: {medians:?}",
            w[0].0,
            w[1].0
        );
    }
    let (first, last) = (medians[0].1, medians[medians.len() - 1].1);
    assert!(
        last < 0.5 * first,
        "l = 8 is not much faster than l = 0: {medians:?}"
    );
}
