//! The study's figures, drawn like the run figures (same font, palette, grid):
//! `settling.png` (settling times against the varied parameter, median line and min/max band
//! over the random starts), `omega.png` (the largest raw |ω| against ω_max), and for two axes
//! `heatmap.png` (the first settling metric over the grid).

use std::path::{Path, PathBuf};

use formation::record::plot::{color, ensure_font, FONT};
use formation::record::RecordError;
use plotters::prelude::*;

use crate::metrics::RunResult;
use crate::output::{groups, settling_metrics, spread, Metric};
use crate::Study;

const SIZE: (u32, u32) = (1400, 800);
const LEGEND_WIDTH: u32 = 360;

fn err(path: &Path, e: impl std::fmt::Display) -> RecordError {
    RecordError::Plot {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

/// One line of a figure: per x, the median and the band.
struct Line {
    label: String,
    points: Vec<(f64, f64, f64, f64)>,
    dashed: bool,
}

/// The x value of a run group: the first axis, or (no axis) the run's start distance.
fn x_of(study: &Study, g: &[RunResult]) -> f64 {
    if study.axes.is_empty() {
        g[0].start_distance
    } else {
        g[0].spec.values[0]
    }
}

/// Groups to draw against x: per parameter point, or per run when nothing is varied.
fn x_groups<'a>(study: &Study, results: &'a [RunResult]) -> Vec<&'a [RunResult]> {
    if study.axes.is_empty() {
        results.chunks(1).collect()
    } else {
        groups(results)
    }
}

fn line_of(
    study: &Study,
    results: &[RunResult],
    label: String,
    get: &dyn Fn(&RunResult) -> Option<f64>,
) -> Line {
    let mut points: Vec<(f64, f64, f64, f64)> = x_groups(study, results)
        .into_iter()
        .filter_map(|g| {
            let (s, _) = spread(g.iter().map(get));
            s.map(|(m, lo, hi)| (x_of(study, g), m, lo, hi))
        })
        .collect();
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    Line {
        label,
        points,
        dashed: false,
    }
}

fn draw_lines(
    path: &Path,
    x_label: &str,
    y_label: &str,
    title: &str,
    lines: &[Line],
    scatter: bool,
) -> Result<(), RecordError> {
    ensure_font().map_err(|e| err(path, e))?;
    let pts = || lines.iter().flat_map(|l| l.points.iter());
    let (mut x0, mut x1) = pts().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let y1 = pts().fold(0.0f64, |a, p| a.max(p.3));
    if x0 > x1 {
        (x0, x1) = (0.0, 1.0);
    }
    if x1 - x0 < 1e-9 {
        (x0, x1) = (x0 - 0.5, x1 + 0.5);
    }
    let pad = 0.03 * (x1 - x0);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let (plot_area, legend_area) = root.split_horizontally(SIZE.0 - LEGEND_WIDTH);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(x0 - pad..x1 + pad, 0.0..(y1 * 1.08).max(1e-3))
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style((FONT, 18))
        .axis_desc_style((FONT, 22))
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(TRANSPARENT)
        .draw()
        .map_err(|e| err(path, e))?;
    for (i, l) in lines.iter().enumerate() {
        let c = if l.dashed { BLACK } else { color(i) };
        if !scatter && l.points.iter().any(|p| p.2 < p.3) {
            let mut band: Vec<(f64, f64)> = l.points.iter().map(|p| (p.0, p.3)).collect();
            band.extend(l.points.iter().rev().map(|p| (p.0, p.2)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.18).filled())))
                .map_err(|e| err(path, e))?;
        }
        let series: Vec<(f64, f64)> = l.points.iter().map(|p| (p.0, p.1)).collect();
        let key = if l.points.is_empty() {
            format!("{} (never settled)", l.label)
        } else {
            l.label.clone()
        };
        let y = 40 + 28 * i as i32;
        legend_area
            .draw(&PathElement::new(vec![(8, y), (40, y)], c.stroke_width(3)))
            .map_err(|e| err(path, e))?;
        legend_area
            .draw(&Text::new(
                key,
                (48, y - 9),
                (FONT, 17).into_font().color(&BLACK),
            ))
            .map_err(|e| err(path, e))?;
        if l.dashed {
            chart
                .draw_series(DashedLineSeries::new(series, 10, 6, c.stroke_width(2)))
                .map_err(|e| err(path, e))?;
        } else {
            if !scatter {
                chart
                    .draw_series(LineSeries::new(series.clone(), c.stroke_width(2)))
                    .map_err(|e| err(path, e))?;
            }
            chart
                .draw_series(series.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(|e| err(path, e))?;
        }
    }
    root.present().map_err(|e| err(path, e))?;
    Ok(())
}

/// Viridis from five stops, linear in between: colour of `u` ∈ [0, 1].
fn ramp(u: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let u = u.clamp(0.0, 1.0) * 4.0;
    let i = (u.floor() as usize).min(3);
    let f = u - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |x: f64, y: f64| (x + f * (y - x)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn heatmap(
    path: &Path,
    study: &Study,
    results: &[RunResult],
    m: &Metric,
) -> Result<(), RecordError> {
    ensure_font().map_err(|e| err(path, e))?;
    let xs = study.axes[0].values.points();
    let ys = study.axes[1].values.points();
    let cells: Vec<(usize, usize, Option<f64>)> = groups(results)
        .into_iter()
        .filter_map(|g| {
            let v = &g[0].spec.values;
            let i = xs.iter().position(|x| *x == v[0])?;
            let j = ys.iter().position(|y| *y == v[1])?;
            Some((i, j, spread(g.iter().map(|r| (m.get)(r))).0.map(|s| s.0)))
        })
        .collect();
    let (lo, hi) = cells
        .iter()
        .filter_map(|c| c.2)
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let title = format!("{} [s], median (grey: unsettled)", m.label);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..xs.len() as f64, 0.0..ys.len() as f64)
        .map_err(|e| err(path, e))?;
    let label = |v: &[f64], at: f64| {
        let i = at.floor() as usize;
        match v.get(i) {
            Some(&x) if (at - i as f64 - 0.5).abs() < 1e-6 => crate::output::short(x),
            _ => String::new(),
        }
    };
    let (xl, yl) = (|at: &f64| label(&xs, *at), |at: &f64| label(&ys, *at));
    chart
        .configure_mesh()
        .x_desc(study.axes[0].name.as_str())
        .y_desc(study.axes[1].name.as_str())
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 22))
        .disable_mesh()
        .x_labels(2 * xs.len() + 1)
        .y_labels(2 * ys.len() + 1)
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .draw()
        .map_err(|e| err(path, e))?;
    let span = (hi - lo).max(1e-12);
    chart
        .draw_series(cells.iter().map(|&(i, j, v)| {
            let c = match v {
                Some(v) => ramp((v - lo) / span),
                None => RGBColor(200, 200, 200),
            };
            Rectangle::new(
                [(i as f64, j as f64), (i as f64 + 1.0, j as f64 + 1.0)],
                c.filled(),
            )
        }))
        .map_err(|e| err(path, e))?;
    if xs.len() * ys.len() <= 400 {
        chart
            .draw_series(cells.iter().filter_map(|&(i, j, v)| {
                v.map(|v| {
                    // Dark text on the bright end of the ramp, white on the dark end.
                    let ink = if (v - lo) / span > 0.6 { BLACK } else { WHITE };
                    Text::new(
                        format!("{v:.1}"),
                        (i as f64 + 0.35, j as f64 + 0.6),
                        (FONT, 15).into_font().color(&ink),
                    )
                })
            }))
            .map_err(|e| err(path, e))?;
    }
    root.present().map_err(|e| err(path, e))?;
    Ok(())
}

/// Draws the figures the study's shape allows into `dir`; returns their file names.
pub fn draw(dir: &Path, study: &Study, results: &[RunResult]) -> Result<Vec<String>, RecordError> {
    let mut out = Vec::new();
    if results.is_empty() || study.axes.len() > 2 || study.sample.is_some() {
        return Ok(out);
    }
    let scatter = study.axes.is_empty();
    let x_label = match study.axes.first() {
        Some(a) => a.name.clone(),
        None => "mean start distance from the reference [m]".to_owned(),
    };
    let metrics = settling_metrics(results);
    if study.axes.len() <= 1 {
        let lines: Vec<Line> = metrics
            .iter()
            .map(|m| line_of(study, results, m.label.clone(), &*m.get))
            .collect();
        let p: PathBuf = dir.join("settling.png");
        draw_lines(
            &p,
            &x_label,
            "settling time [s]",
            &format!(
                "{}: time until below {:.0} mm",
                study.name,
                study.tolerance * 1e3
            ),
            &lines,
            scatter,
        )?;
        out.push("settling.png".to_owned());
        let mut w = vec![
            line_of(study, results, "max raw |ω| of (24b)".into(), &|r| {
                Some(r.max_raw_w)
            }),
            line_of(study, results, "ω_max".into(), &|r| Some(r.w_max)),
        ];
        w[1].dashed = true;
        let p = dir.join("omega.png");
        draw_lines(
            &p,
            &x_label,
            "|ω| [rad/s]",
            &format!("{}: largest steering command before the clamp", study.name),
            &w,
            scatter,
        )?;
        out.push("omega.png".to_owned());
    } else if let Some(m) = metrics.iter().find(|m| m.label.starts_with("formation")) {
        heatmap(&dir.join("heatmap.png"), study, results, m)?;
        out.push("heatmap.png".to_owned());
    }
    Ok(out)
}
