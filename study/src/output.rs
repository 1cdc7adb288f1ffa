//! results.csv (one row per run) and summary.md (one row per parameter point).
//!
//! Floats are written in Rust's shortest round-trip form, as in run.csv, so the file is a pure
//! function of the results: a parallel study writes the same bytes as a serial one. A time
//! that never settled within its window, or a quantity that does not exist (no collision), is
//! an empty field.

use std::fmt::Write as _;
use std::path::Path;

use crate::metrics::RunResult;
use crate::{Outcome, Study, StudyError};
use formation::record::summary::Settling;

fn opt(x: Option<f64>) -> String {
    x.map_or_else(String::new, |v| format!("{v:?}"))
}

fn pair(p: (usize, usize)) -> String {
    format!("{}-{}", p.0, p.1)
}

fn after_names(prefix: &str, with_event: bool) -> Vec<String> {
    let mut v = Vec::new();
    if with_event {
        v.push(format!("{prefix}_t_s"));
        v.push(format!("{prefix}_agent"));
    }
    for c in [
        "settle_formation_s",
        "settle_tracking_s",
        "max_delta_m",
        "max_e_m",
    ] {
        v.push(format!("{prefix}_{c}"));
    }
    v
}

fn after_values(a: Option<&Settling>, with_event: bool) -> Vec<String> {
    let mut v = Vec::new();
    match a {
        None => v.extend(std::iter::repeat_n(
            String::new(),
            4 + 2 * usize::from(with_event),
        )),
        Some(a) => {
            if with_event {
                v.push(format!("{:?}", a.disturbance.t));
                v.push(a.disturbance.agent.to_string());
            }
            v.push(opt(a.formation));
            v.push(opt(a.tracking));
            v.push(format!("{:?}", a.peak_formation));
            v.push(format!("{:?}", a.peak_tracking));
        }
    }
    v
}

/// The most disturbances any run had (runs of an `n` axis may lose some).
fn disturbance_columns(results: &[RunResult]) -> usize {
    results.iter().map(|r| r.after.len()).max().unwrap_or(0)
}

/// results.csv's text.
pub fn results_csv(study: &Study, results: &[RunResult]) -> String {
    let nd = disturbance_columns(results);
    let mut names: Vec<String> = vec!["run".into(), "start".into()];
    names.extend(study.axes.iter().map(|a| a.name.clone()));
    names.extend(["n".into(), "start_distance_m".into()]);
    names.extend(after_names("start", false));
    for j in 1..=nd {
        names.extend(after_names(&format!("d{j}"), true));
    }
    names.extend(
        [
            "final_max_delta_m",
            "final_max_e_m",
            "converged",
            "clamps_v",
            "clamps_w",
            "max_raw_w",
            "w_max",
            "w_bound",
            "theorem1_failures",
            "min_distance_m",
            "min_distance_t_s",
            "min_distance_pair",
            "collisions",
            "first_collision_t_s",
            "first_collision_pair",
            "arena_exits",
        ]
        .map(String::from),
    );
    let mut out = names.join(",");
    out.push('\n');
    for r in results {
        let mut v: Vec<String> = vec![
            r.spec.index.to_string(),
            r.spec.start.map_or_else(String::new, |s| s.to_string()),
        ];
        v.extend(r.spec.values.iter().map(|x| format!("{x:?}")));
        v.push(r.n.to_string());
        v.push(format!("{:?}", r.start_distance));
        v.extend(after_values(Some(&r.from_start), false));
        for j in 0..nd {
            v.extend(after_values(r.after.get(j), true));
        }
        let closest = r.safety.closest;
        let first = r.safety.collisions.first();
        v.extend([
            format!("{:?}", r.final_formation),
            format!("{:?}", r.final_tracking),
            u8::from(r.converged).to_string(),
            r.clamps_v.to_string(),
            r.clamps_w.to_string(),
            format!("{:?}", r.max_raw_w),
            format!("{:?}", r.w_max),
            format!("{:?}", r.w_bound),
            r.theorem1_failures.to_string(),
            opt(closest.map(|c| c.distance)),
            opt(closest.map(|c| c.t)),
            closest.map_or_else(String::new, |c| pair(c.pair)),
            r.safety.collisions.len().to_string(),
            opt(first.map(|c| c.t_start)),
            first.map_or_else(String::new, |c| pair(c.pair)),
            r.safety.exits.len().to_string(),
        ]);
        out.push_str(&v.join(","));
        out.push('\n');
    }
    out
}

/// Median, min and max of the present values; `None` if none is present.
pub fn spread(values: impl Iterator<Item = Option<f64>>) -> (Option<(f64, f64, f64)>, usize) {
    let mut missing = 0;
    let mut v: Vec<f64> = values
        .filter_map(|x| {
            if x.is_none() {
                missing += 1;
            }
            x
        })
        .collect();
    if v.is_empty() {
        return (None, missing);
    }
    v.sort_by(f64::total_cmp);
    let m = v.len();
    let median = if m % 2 == 1 {
        v[m / 2]
    } else {
        0.5 * (v[m / 2 - 1] + v[m / 2])
    };
    (Some((median, v[0], v[m - 1])), missing)
}

/// Runs grouped by parameter point, in run order.
pub fn groups(results: &[RunResult]) -> Vec<&[RunResult]> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=results.len() {
        if i == results.len() || results[i].spec.values != results[start].spec.values {
            out.push(&results[start..i]);
            start = i;
        }
    }
    out
}

/// Reads one value off a run; `None`: it has none.
pub type Getter = Box<dyn Fn(&RunResult) -> Option<f64> + Sync>;

/// A settling metric of the summary and the figures: a name and how to read it off a run.
pub struct Metric {
    /// Label, e.g. `formation after push 1 (20 s)`.
    pub label: String,
    /// Its value in a run; `None` if it did not settle (or the run has no such event).
    pub get: Getter,
}

/// The settling metrics worth showing: from the start when some run starts off its
/// reference or has no disturbance, and formation and tracking after each disturbance.
pub fn settling_metrics(results: &[RunResult]) -> Vec<Metric> {
    let mut m = Vec::new();
    let nd = disturbance_columns(results);
    if nd == 0 || results.iter().any(|r| r.start_distance > 0.0) {
        m.push(Metric {
            label: "formation from start".into(),
            get: Box::new(|r| r.from_start.formation),
        });
        m.push(Metric {
            label: "tracking from start".into(),
            get: Box::new(|r| r.from_start.tracking),
        });
    }
    for j in 0..nd {
        let t = results
            .iter()
            .find_map(|r| r.after.get(j))
            .map_or(0.0, |a| a.disturbance.t);
        m.push(Metric {
            label: format!("formation after push {} ({t:.0} s)", j + 1),
            get: Box::new(move |r| r.after.get(j).and_then(|a| a.formation)),
        });
        m.push(Metric {
            label: format!("tracking after push {} ({t:.0} s)", j + 1),
            get: Box::new(move |r| r.after.get(j).and_then(|a| a.tracking)),
        });
    }
    m
}

/// A parameter value for reading: at most 6 decimals, no trailing zeros.
pub fn short(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}

/// `median [min, max]` with `d` decimals, and how many runs had no value.
fn cell(s: (Option<(f64, f64, f64)>, usize), total: usize, d: usize) -> String {
    let base = match s.0 {
        None => "—".to_owned(),
        Some((med, lo, hi)) if total - s.1 == 1 || lo == hi => format!("{med:.d$}"),
        Some((med, lo, hi)) => format!("{med:.d$} [{lo:.d$}, {hi:.d$}]"),
    };
    if s.1 > 0 {
        format!("{base} ({} unsettled)", s.1)
    } else {
        base
    }
}

/// summary.md's text.
pub fn summary_md(study: &Study, outcome: &Outcome, figures: &[String]) -> String {
    let results = &outcome.results;
    let mut s = String::new();
    let _ = writeln!(s, "# Study {}\n", study.name);
    if let Some(d) = &study.description {
        let _ = writeln!(s, "{d}\n");
    }
    let starts = study.starts.map_or(1, |x| x.count);
    let _ = writeln!(
        s,
        "Base scenario `{}`; {} runs ({} parameter points × {} start(s)) on {} thread(s) in \
         {:.2} s: {:.1} runs/s, {:.2} ms per run per thread. Settling tolerance {:.1} mm.\n",
        study.scenario_path.display(),
        results.len(),
        study.points(),
        starts,
        outcome.threads,
        outcome.elapsed.as_secs_f64(),
        outcome.runs_per_s(),
        outcome.elapsed.as_secs_f64() * 1e3 * outcome.threads as f64 / results.len().max(1) as f64,
        study.tolerance * 1e3
    );
    if let Some(st) = study.starts {
        let _ = writeln!(
            s,
            "Random starts: each robot {}–{} m off its reference at t = 0, in a uniform \
             direction with a uniform heading error (seed {}).\n",
            st.distance[0], st.distance[1], st.seed
        );
    }
    let metrics = settling_metrics(results);
    let _ = writeln!(
        s,
        "Settling times in s: median [min, max] over the point's runs; \"unsettled\" runs did \
         not stay below the tolerance within the window. Max raw |ω| is the largest command \
         of (24b) before the clamp (ω_max = {}).\n",
        results.first().map_or(0.0, |r| r.w_max)
    );
    let mut head: Vec<String> = study.axes.iter().map(|a| format!("`{}`", a.name)).collect();
    head.push("runs".into());
    head.push("converged".into());
    head.extend(metrics.iter().map(|m| m.label.clone()));
    head.extend(
        [
            "max raw \\|ω\\| [rad/s]",
            "ω clamps",
            "runs with collisions",
            "min distance [mm]",
        ]
        .map(String::from),
    );
    let _ = writeln!(s, "| {} |", head.join(" | "));
    let _ = writeln!(s, "|{}|", vec!["---:"; head.len()].join("|"));
    for g in groups(results) {
        let mut row: Vec<String> = g[0].spec.values.iter().map(|&x| short(x)).collect();
        row.push(g.len().to_string());
        row.push(format!(
            "{}/{}",
            g.iter().filter(|r| r.converged).count(),
            g.len()
        ));
        for m in &metrics {
            row.push(cell(spread(g.iter().map(|r| (m.get)(r))), g.len(), 2));
        }
        row.push(cell(
            spread(g.iter().map(|r| Some(r.max_raw_w))),
            g.len(),
            2,
        ));
        row.push(cell(
            spread(g.iter().map(|r| Some(r.clamps_w as f64))),
            g.len(),
            0,
        ));
        row.push(format!(
            "{}/{}",
            g.iter().filter(|r| !r.safety.collisions.is_empty()).count(),
            g.len()
        ));
        let min = g
            .iter()
            .filter_map(|r| r.safety.closest.map(|c| c.distance))
            .fold(f64::INFINITY, f64::min);
        row.push(if min.is_finite() {
            format!("{:.1}", min * 1e3)
        } else {
            "—".into()
        });
        let _ = writeln!(s, "| {} |", row.join(" | "));
    }
    let collided: Vec<&RunResult> = results
        .iter()
        .filter(|r| !r.safety.collisions.is_empty())
        .collect();
    let exits: usize = results
        .iter()
        .filter(|r| !r.safety.exits.is_empty())
        .count();
    let _ = writeln!(
        s,
        "\n## Safety\n\nThe law has no collision avoidance. Robot radius {} mm. {} of {} runs \
         had at least one collision (centres closer than the sum of the radii); {} runs left \
         the arena{}.",
        results
            .first()
            .and_then(|r| r.safety.spec.radii.first())
            .map_or(0.0, |r| r * 1e3),
        collided.len(),
        results.len(),
        exits,
        if results.iter().any(|r| r.safety.spec.arena.is_some()) {
            ""
        } else {
            " (no arena given)"
        }
    );
    for r in collided.iter().take(10) {
        let c = r.safety.collisions[0];
        let _ = writeln!(
            s,
            "- run {}: {} collision(s), the first between robots {} and {} at {:.2} s",
            r.spec.index,
            r.safety.collisions.len(),
            c.pair.0,
            c.pair.1,
            c.t_start
        );
    }
    if collided.len() > 10 {
        let _ = writeln!(s, "- … {} more runs (see results.csv)", collided.len() - 10);
    }
    if !figures.is_empty() {
        let _ = writeln!(s, "\n## Figures\n");
        for f in figures {
            let _ = writeln!(s, "![{f}]({f})");
        }
    }
    s
}

/// Writes `text` to `dir/name`.
pub fn write(dir: &Path, name: &str, text: &str) -> Result<std::path::PathBuf, StudyError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| StudyError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}
