//! The run record's file outputs on a synthetic run: run.csv round trip, summary, PNG plots.

use std::f64::consts::PI;
use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use formation::kinematics::{Command, Pose};
use formation::record::plot::{plot_errors, plot_paths, ERRORS_SIZE, PATHS_SIZE};
use formation::record::{csv, read_csv, AppliedDisturbance, CsvWriter, RecordError, StepRow};
use formation::record::{errors, SafetySpec, Summary};
use formation::reference::RefSample;

const H: f64 = 0.02;
const T_END: f64 = 60.0;

/// A platoon going once round an ellipse and back, like the paper's Section V: agent i trails
/// on the ellipse and the spacing breathes in time. The actual poses carry an initial error and
/// a jump at each disturbance, decaying faster in the formation than in the tracking.
fn synthetic_run(n: usize, disturbances: &[AppliedDisturbance]) -> Vec<StepRow> {
    let steps = (T_END / H).round() as u64;
    (0..=steps)
        .map(|k| {
            let t = k as f64 * H;
            // Out on the first half, back on the second: s runs 0 → 1 → 0.
            let s = 0.5 * (1.0 - (2.0 * PI * t / T_END).cos());
            let dir = if t < T_END / 2.0 { 1.0 } else { -1.0 };
            let mut refs = Vec::with_capacity(n);
            let mut poses = Vec::with_capacity(n);
            for i in 0..n {
                let spacing = 0.25 + 0.05 * (2.0 * PI * t / 20.0).sin();
                let phi = 2.0 * PI * s - spacing * i as f64;
                let (x, y) = (0.8 * phi.cos(), 0.45 * phi.sin());
                let theta =
                    (0.45 * phi.cos()).atan2(-0.8 * phi.sin()) + if dir < 0.0 { PI } else { 0.0 };
                refs.push(RefSample {
                    x,
                    y,
                    theta,
                    v: 0.05,
                    w: 0.1,
                });
                // Initial error 4 cm along x, decaying with τ = 5 s.
                let mut ex = 0.04 * (-t / 5.0).exp() * (1.0 + 0.2 * i as f64);
                let mut ey = -0.02 * (-t / 5.0).exp();
                for d in disturbances.iter().filter(|d| t >= d.t) {
                    let tau = t - d.t;
                    let tracking = (-tau / 6.0).exp();
                    if d.agent == i + 1 {
                        ex += 0.12 * tracking * (0.3 + 0.7 * (-tau / 1.5).exp());
                        ey += -0.08 * tracking * (0.3 + 0.7 * (-tau / 1.5).exp());
                    } else {
                        // The others move towards the displaced one and then back.
                        let pull = 0.3 * tracking * (1.0 - (-tau / 1.5).exp());
                        ex += 0.12 * pull;
                        ey += -0.08 * pull;
                    }
                }
                poses.push(Pose::new(x - ex, y - ey, theta - 0.3 * ex));
            }
            StepRow {
                k,
                t,
                poses,
                commands: vec![Command::new(0.05, 0.1); n],
                refs,
            }
        })
        .collect()
}

fn paper_disturbances() -> Vec<AppliedDisturbance> {
    vec![
        AppliedDisturbance { t: 20.0, agent: 2 },
        AppliedDisturbance { t: 41.0, agent: 1 },
    ]
}

fn out_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    fs::create_dir_all(&dir).expect("create test output dir");
    dir
}

/// Width and height from a PNG's IHDR chunk, checking the signature.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = fs::read(path).expect("read png");
    assert!(bytes.len() > 33, "{} is too short", path.display());
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is no PNG",
        path.display()
    );
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

#[test]
fn both_plots_are_pngs_of_the_expected_size() {
    let dist = paper_disturbances();
    let rows = synthetic_run(4, &dist);
    let dir = out_dir("plots4");
    let (paths, errs) = (dir.join("paths.png"), dir.join("errors.png"));
    let _ = fs::remove_file(&paths);
    let _ = fs::remove_file(&errs);
    plot_paths(&paths, &rows, &dist).expect("plot paths");
    plot_errors(&errs, &rows, &dist).expect("plot errors");
    assert_eq!(png_size(&paths), PATHS_SIZE);
    assert_eq!(png_size(&errs), ERRORS_SIZE);
}

#[test]
fn plotting_nothing_or_into_a_missing_dir_is_an_error() {
    let dir = out_dir("plots-bad");
    let e = plot_paths(&dir.join("empty.png"), &[], &[]).expect_err("no rows");
    assert!(matches!(e, RecordError::Plot { .. }), "{e}");
    let rows = synthetic_run(2, &[]);
    let e = plot_errors(&dir.join("no/such/dir/e.png"), &rows[..10], &[]).expect_err("no dir");
    assert!(e.to_string().contains("no/such/dir"), "{e}");
}

#[test]
fn sixty_four_agents_plot_with_a_truncated_legend() {
    let dist = [AppliedDisturbance { t: 20.0, agent: 7 }];
    let rows = synthetic_run(64, &dist);
    let dir = out_dir("plots64");
    plot_paths(&dir.join("paths.png"), &rows, &dist).expect("plot paths");
    plot_errors(&dir.join("errors.png"), &rows, &dist).expect("plot errors");
    assert_eq!(png_size(&dir.join("errors.png")), ERRORS_SIZE);
}

#[test]
fn run_csv_round_trips_and_matches_format_row() {
    let dist = paper_disturbances();
    let rows = synthetic_run(4, &dist);
    let extras = vec!["deadline_miss".to_string(), "latency_us".to_string()];
    let path = out_dir("csv").join("run.csv");
    let file = fs::File::create(&path).expect("create run.csv");
    let four = SafetySpec::epucks(4);
    let mut w = CsvWriter::new(BufWriter::new(file), &four, &extras).expect("header");
    let mut expected = csv::header(&four, &extras);
    for r in &rows {
        let ex = [(r.k % 7 == 0) as u8 as f64, 100.0 + r.t];
        w.write_row(r, &ex).expect("write row");
        expected.push_str(&csv::format_row(r, &four, &ex));
    }
    w.into_inner().expect("flush");
    assert_eq!(fs::read_to_string(&path).expect("read back"), expected);

    let (names, values) = read_csv(&path).expect("parse run.csv");
    assert_eq!(names.len(), csv::column_count(&four, 2));
    assert_eq!(values.len(), rows.len());
    let col = |name: &str| names.iter().position(|n| n == name).expect(name);
    let (d14, tx3) = (col("delta_1_4"), col("theta_r_3"));
    for (r, v) in rows.iter().zip(&values) {
        assert_eq!(v[0].to_bits(), r.t.to_bits());
        assert_eq!(v[d14].to_bits(), errors::formation_error(r, 0, 3).to_bits());
        assert_eq!(v[tx3].to_bits(), r.refs[2].theta.to_bits());
    }
}

#[test]
fn summary_of_the_synthetic_run_sees_formation_settle_before_tracking() {
    let dist = paper_disturbances();
    let rows = synthetic_run(4, &dist);
    let s = Summary::new(&rows, &dist, vec![0, 12, 0, 3], vec![5, 0, 0, 0]);
    for st in &s.settling {
        let f = st.formation.expect("formation settles");
        let t = st.tracking.expect("tracking settles");
        assert!(f < t, "formation {f} s, tracking {t} s");
    }
    let text = s.to_string();
    assert!(
        text.contains("disturbance at 20.00 s (agent 2): formation settled after"),
        "{text}"
    );
    assert!(text.contains("disturbance at 41.00 s (agent 1)"), "{text}");
}
