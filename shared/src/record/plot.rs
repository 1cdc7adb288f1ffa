//! PNG figures in the manner of the paper: Fig. 1 (reference paths solid, actual paths dotted,
//! start and end marked '×') and Fig. 2 (tracking errors (11a,b) and formation errors (47)
//! over time, disturbances dashed).
//!
//! Text is drawn with DejaVu Sans compiled into the binary (crate `dejavu`), registered with
//! plotters' ab_glyph backend, so plotting needs no system fonts or fontconfig.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

use super::errors::{formation_errors, pairs, tracking_errors};
use super::{AppliedDisturbance, RecordError, StepRow};

/// Pixel size of the paths figure.
pub const PATHS_SIZE: (u32, u32) = (1100, 900);
/// Pixel size of the errors figure.
pub const ERRORS_SIZE: (u32, u32) = (1200, 1500);

/// Points per series at most: more than the pixels across, so nothing visible is lost.
const MAX_POINTS: usize = 2000;
/// Points per panel at most, so that 64 agents (2016 pairs) still draw in seconds.
const MAX_PANEL_POINTS: usize = 400_000;
/// Fewest points per series however many series there are.
const MIN_POINTS: usize = 200;
/// See `summary::T_EPS`.
const T_EPS: f64 = 1e-9;

/// The font family every figure uses (registered by [`ensure_font`]).
pub const FONT: &str = "sans-serif";
const LEGEND_WIDTH: u32 = 190;
const LEGEND_ROW: i32 = 24;

/// Registers the embedded DejaVu Sans as [`FONT`] (once per process); other figures of the
/// project call it too, so that they look like these.
pub fn ensure_font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bad = |_| "the embedded DejaVu Sans does not parse".to_string();
            register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).map_err(bad)?;
            register_font(FONT, FontStyle::Bold, dejavu::sans::bold()).map_err(bad)?;
            register_font(FONT, FontStyle::Italic, dejavu::sans::oblique()).map_err(bad)?;
            register_font(FONT, FontStyle::Oblique, dejavu::sans::oblique()).map_err(bad)
        })
        .clone()
}

/// Colour of agent or pair `i`: the tab10 palette, then golden-angle hues.
pub fn color(i: usize) -> RGBColor {
    const TAB10: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    match TAB10.get(i) {
        Some(c) => *c,
        None => {
            let hue = (i as f64 * 0.618_033_988_75).fract();
            let (r, g, b) = HSLColor(hue, 0.7, 0.42).to_backend_color().rgb;
            RGBColor(r, g, b)
        }
    }
}

/// Row indices to draw: an even stride of at most `max_points`, the last row, and the rows on
/// either side of every disturbance so that jumps stay sharp.
fn sample_indices(
    rows: &[StepRow],
    disturbances: &[AppliedDisturbance],
    max_points: usize,
) -> Vec<usize> {
    let n = rows.len();
    if n == 0 {
        return Vec::new();
    }
    let stride = n.div_ceil(max_points.max(1)).max(1);
    let mut idx: Vec<usize> = (0..n).step_by(stride).collect();
    idx.push(n - 1);
    for d in disturbances {
        let k = first_at(rows, d.t);
        if k > 0 {
            idx.push(k - 1);
        }
        if k < n {
            idx.push(k);
        }
    }
    idx.sort_unstable();
    idx.dedup();
    idx
}

/// Index of the first row at or after `t`.
fn first_at(rows: &[StepRow], t: f64) -> usize {
    rows.partition_point(|r| r.t < t - T_EPS)
}

fn plot_err(path: &Path, msg: impl std::fmt::Display) -> RecordError {
    RecordError::Plot {
        path: path.to_path_buf(),
        msg: msg.to_string(),
    }
}

/// Attaches the image path to a plotting backend's error.
trait At<T> {
    fn at(self, path: &Path) -> Result<T, RecordError>;
}

impl<T, E: std::fmt::Display> At<T> for Result<T, E> {
    fn at(self, path: &Path) -> Result<T, RecordError> {
        self.map_err(|e| plot_err(path, e))
    }
}

fn check_rows(path: &Path, rows: &[StepRow]) -> Result<usize, RecordError> {
    let n = rows.first().map_or(0, |r| r.poses.len());
    if rows.is_empty() || n == 0 {
        return Err(plot_err(path, "no rows or no agents to plot"));
    }
    if let Some(r) = rows
        .iter()
        .find(|r| r.poses.len() != n || r.refs.len() != n)
    {
        return Err(plot_err(
            path,
            format!(
                "step {} has {} poses and {} references, the first step {n}",
                r.k,
                r.poses.len(),
                r.refs.len()
            ),
        ));
    }
    Ok(n)
}

/// A legend entry's key.
enum Key {
    Line(RGBAColor),
    Dotted(RGBColor),
    Dashed(RGBColor),
    Cross(RGBColor),
    Square(RGBColor),
    Ring(RGBColor),
}

/// Draws a legend column at the top of `area`; entries past what fits are summarised.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    entries: &[(Key, String)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = (FONT, 18).into_font();
    let text = TextStyle::from(font.clone()).pos(Pos::new(HPos::Left, VPos::Center));
    let (_, h) = area.dim_in_pixel();
    let mut y = 30;
    area.draw(&Text::new(
        title.to_string(),
        (12, y),
        TextStyle::from(font.style(FontStyle::Bold)).pos(Pos::new(HPos::Left, VPos::Center)),
    ))?;
    let fits = ((h as i32 - y - LEGEND_ROW) / LEGEND_ROW).max(1) as usize;
    let shown = if entries.len() > fits {
        fits - 1
    } else {
        entries.len()
    };
    for (key, label) in &entries[..shown] {
        y += LEGEND_ROW;
        let (x0, x1) = (14, 50);
        match key {
            Key::Line(c) => {
                area.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(3)))?;
            }
            Key::Dotted(c) => {
                for x in (x0..=x1).step_by(6) {
                    area.draw(&Circle::new((x, y), 2, c.filled()))?;
                }
            }
            Key::Dashed(c) => {
                for x in (x0..x1).step_by(10) {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + 6, y)],
                        c.stroke_width(1),
                    ))?;
                }
            }
            Key::Cross(c) => area.draw(&Cross::new((32, y), 6, c.stroke_width(2)))?,
            Key::Square(c) => area.draw(&Rectangle::new(
                [(26, y - 6), (38, y + 6)],
                c.stroke_width(2),
            ))?,
            Key::Ring(c) => area.draw(&Circle::new((32, y), 6, c.stroke_width(2)))?,
        }
        area.draw(&Text::new(label.clone(), (x1 + 10, y), text.clone()))?;
    }
    if shown < entries.len() {
        y += LEGEND_ROW;
        area.draw(&Text::new(
            format!("… {} more", entries.len() - shown),
            (14, y),
            text,
        ))?;
    }
    Ok(())
}

fn paths_builder<'a, 'b, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
) -> ChartBuilder<'a, 'b, DB> {
    let mut b = ChartBuilder::on(area);
    b.margin(20).x_label_area_size(55).y_label_area_size(80);
    b
}

/// Tick labels per axis of the paths figure (plotters' default, stated so that the decimals
/// are computed for the ticks plotters draws).
const PATH_LABELS: usize = 11;

/// Decimals that label every tick plotters draws on `range` with at most `labels` labels
/// exactly: as many as the step between its ticks needs (0.5 → 1, 0.25 → 2, 2 → 0).
///
/// The ticks are plotters' own key points (the mesh asks for the same ones), not a guess of
/// its step, so a step of 0.5 is never labelled with whole numbers.
fn tick_decimals(range: &std::ops::Range<f64>, labels: usize) -> usize {
    use plotters::coord::ranged1d::Ranged;
    use plotters::coord::types::RangedCoordf64;
    let keys = RangedCoordf64::from(range.clone()).key_points(labels);
    let step = keys
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    if !step.is_finite() {
        return 3;
    }
    (0..=9)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() <= 1e-6 * scaled.max(1.0)
        })
        .unwrap_or(9)
}

/// A tick label with `decimals` decimals, and never "-0".
fn tick(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        "0".to_string()
    } else {
        s
    }
}

/// The labels one figure's formatters produced, per axis, as (tick value, label) in drawing
/// order: what a test reads to check what the figure shows.
#[derive(Debug, Default)]
struct Labels {
    x: std::cell::RefCell<Vec<(f64, String)>>,
    y: std::cell::RefCell<Vec<(f64, String)>>,
}

impl Labels {
    fn x(&self, v: f64, decimals: usize) -> String {
        let s = tick(v, decimals);
        self.x.borrow_mut().push((v, s.clone()));
        s
    }

    fn y(&self, v: f64, decimals: usize) -> String {
        let s = tick(v, decimals);
        self.y.borrow_mut().push((v, s.clone()));
        s
    }
}

/// The figure's title: its kind and the run (the name of the directory it is written to).
fn title(kind: &str, path: &Path) -> String {
    match path
        .parent()
        .and_then(Path::file_name)
        .and_then(|n| n.to_str())
    {
        Some(run) if !run.is_empty() => format!("{kind} — {run}"),
        _ => kind.to_string(),
    }
}

const TITLE_SIZE: u32 = 26;

/// Extends `[lo, hi]` to cover `span_px` pixels at `m_per_px`, about its centre.
fn centred(lo: f64, hi: f64, m_per_px: f64, span_px: u32) -> std::ops::Range<f64> {
    let c = 0.5 * (lo + hi);
    let half = 0.5 * m_per_px * f64::from(span_px);
    c - half..c + half
}

/// Fig. 1: per agent the reference path solid and the actual path dotted in one colour, the
/// actual start marked '×' and the end '□', the position right after each disturbance ringed;
/// equal axes; titled with the run (the directory's name).
///
/// The references are drawn over the actual paths, lighter, so that an actual path lying on
/// its reference (or a shared closed curve) stays visible. The actual path is broken at the
/// disturbances of its agent, where the robot was moved.
pub fn plot_paths(
    path: &Path,
    rows: &[StepRow],
    disturbances: &[AppliedDisturbance],
) -> Result<(), RecordError> {
    draw_paths(path, rows, disturbances, &Labels::default())
}

fn draw_paths(
    path: &Path,
    rows: &[StepRow],
    disturbances: &[AppliedDisturbance],
    labels: &Labels,
) -> Result<(), RecordError> {
    let n = check_rows(path, rows)?;
    ensure_font().at(path)?;
    let idx = sample_indices(rows, disturbances, MAX_POINTS);

    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for r in rows {
        let refs = r.refs.iter().map(|q| (q.x, q.y));
        for (x, y) in r.poses.iter().map(|p| (p.x, p.y)).chain(refs) {
            if x.is_finite() && y.is_finite() {
                (x_lo, x_hi, y_lo, y_hi) = (x_lo.min(x), x_hi.max(x), y_lo.min(y), y_hi.max(y));
            }
        }
    }
    if x_lo > x_hi {
        return Err(plot_err(path, "no finite position to plot"));
    }

    let root = BitMapBackend::new(path, PATHS_SIZE).into_drawing_area();
    root.fill(&WHITE).at(path)?;
    let root = root
        .titled(&title("paths", path), (FONT, TITLE_SIZE))
        .at(path)?;
    let (w, _) = root.dim_in_pixel();
    let (plot_area, legend_area) = root.split_horizontally(w - LEGEND_WIDTH);

    // The pixel size of the plotting area fixes the ranges that make 1 m equal on both axes.
    let (pw, ph) = paths_builder(&plot_area)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .at(path)?
        .plotting_area()
        .dim_in_pixel();
    let span = (x_hi - x_lo).max(y_hi - y_lo).max(1e-3);
    let pad = 0.06 * span;
    let m_per_px = ((x_hi - x_lo + 2.0 * pad) / f64::from(pw.max(1)))
        .max((y_hi - y_lo + 2.0 * pad) / f64::from(ph.max(1)));
    let (xr, yr) = (
        centred(x_lo, x_hi, m_per_px, pw),
        centred(y_lo, y_hi, m_per_px, ph),
    );
    let (x_dec, y_dec) = (
        tick_decimals(&xr, PATH_LABELS),
        tick_decimals(&yr, PATH_LABELS),
    );
    let mut chart = paths_builder(&plot_area)
        .build_cartesian_2d(xr, yr)
        .at(path)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style((FONT, 18))
        .axis_desc_style((FONT, 22))
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(TRANSPARENT)
        .x_labels(PATH_LABELS)
        .y_labels(PATH_LABELS)
        .x_label_formatter(&|v| labels.x(*v, x_dec))
        .y_label_formatter(&|v| labels.y(*v, y_dec))
        .draw()
        .at(path)?;

    let stroke = if n <= 16 { 2 } else { 1 };
    for i in 0..n {
        let c = color(i);
        // Segments of the actual path between this agent's disturbances.
        let mut cuts: Vec<usize> = disturbances
            .iter()
            .filter(|d| d.agent == i + 1)
            .map(|d| first_at(rows, d.t))
            .filter(|&k| k > 0 && k < rows.len())
            .collect();
        cuts.sort_unstable();
        cuts.dedup();
        let mut start = 0;
        for end in cuts.iter().copied().chain(std::iter::once(rows.len())) {
            let seg: Vec<(f64, f64)> = idx
                .iter()
                .filter(|&&k| k >= start && k < end)
                .map(|&k| (rows[k].poses[i].x, rows[k].poses[i].y))
                .collect();
            chart
                .draw_series(DottedLineSeries::new(seg, 0, 6, move |p| {
                    Circle::new(p, 2, c.filled())
                }))
                .at(path)?;
            start = end;
        }
        let ring = cuts.iter().map(|&k| {
            let p = rows[k].poses[i];
            Circle::new((p.x, p.y), 7, c.stroke_width(2))
        });
        chart.draw_series(ring).at(path)?;
    }
    // References last, lighter, so they neither hide the actual paths nor vanish under them.
    for i in 0..n {
        chart
            .draw_series(LineSeries::new(
                idx.iter().map(|&k| (rows[k].refs[i].x, rows[k].refs[i].y)),
                color(i).mix(REFERENCE_ALPHA).stroke_width(stroke),
            ))
            .at(path)?;
    }
    // Start and end markers on top of everything: after a lap they coincide.
    for i in 0..n {
        let c = color(i);
        let (p0, p1) = (rows[0].poses[i], rows[rows.len() - 1].poses[i]);
        chart
            .draw_series(std::iter::once(Cross::new(
                (p0.x, p0.y),
                7,
                c.stroke_width(2),
            )))
            .at(path)?;
        chart
            .draw_series(std::iter::once(
                EmptyElement::at((p1.x, p1.y))
                    + Rectangle::new([(-6, -6), (6, 6)], c.stroke_width(2)),
            ))
            .at(path)?;
    }

    let mut entries: Vec<(Key, String)> = vec![
        (Key::Line(BLACK.mix(REFERENCE_ALPHA)), "reference".into()),
        (Key::Dotted(BLACK), "actual".into()),
        (Key::Cross(BLACK), "start".into()),
        (Key::Square(BLACK), "end".into()),
    ];
    if !disturbances.is_empty() {
        entries.push((Key::Ring(BLACK), "moved to".into()));
    }
    entries.extend((0..n).map(|i| (Key::Line(color(i).to_rgba()), format!("robot {}", i + 1))));
    draw_legend(&legend_area, "paths", &entries).at(path)?;
    root.present().at(path)?;
    tracing::debug!(path = %path.display(), agents = n, points = idx.len(), "paths plotted");
    Ok(())
}

/// Opacity of the reference paths, drawn over the actual ones.
const REFERENCE_ALPHA: f64 = 0.45;

/// One panel of the errors figure: a y-axis label and one value per series per row.
struct Panel {
    label: &'static str,
    series: Vec<Vec<(f64, f64)>>,
}

/// Fig. 2: stacked panels over time of e_x,i, e_y,i, θ_e,i (11a,b) and δ_ij (47), one line per
/// agent or pair, with a dashed vertical line at each disturbance; titled with the run. Pairs
/// take colours after the robots' (δ 1,2 is not robot 1's blue).
pub fn plot_errors(
    path: &Path,
    rows: &[StepRow],
    disturbances: &[AppliedDisturbance],
) -> Result<(), RecordError> {
    draw_errors(path, rows, disturbances, &Labels::default())
}

/// Tick labels of the errors figure's axes, at most.
const ERROR_T_LABELS: usize = 12;
const ERROR_Y_LABELS: usize = 6;

/// The colour of pair `p` of `n` robots: after the robots' colours.
fn pair_color(n: usize, p: usize) -> RGBColor {
    color(n + p)
}

fn draw_errors(
    path: &Path,
    rows: &[StepRow],
    disturbances: &[AppliedDisturbance],
    labels: &Labels,
) -> Result<(), RecordError> {
    let n = check_rows(path, rows)?;
    ensure_font().at(path)?;
    let n_pairs = n * (n - 1) / 2;
    let budget = |series: usize| (MAX_PANEL_POINTS / series.max(1)).clamp(MIN_POINTS, MAX_POINTS);

    let idx_e = sample_indices(rows, disturbances, budget(n));
    let tracking: Vec<_> = idx_e
        .iter()
        .map(|&k| (rows[k].t, tracking_errors(&rows[k])))
        .collect();
    let agent_series = |f: fn(&super::errors::TrackingError) -> f64| -> Vec<Vec<(f64, f64)>> {
        (0..n)
            .map(|i| tracking.iter().map(|(t, e)| (*t, f(&e[i]))).collect())
            .collect()
    };
    let idx_d = sample_indices(rows, disturbances, budget(n_pairs));
    let deltas: Vec<_> = idx_d
        .iter()
        .map(|&k| (rows[k].t, formation_errors(&rows[k])))
        .collect();
    let panels = [
        Panel {
            label: "e_x,i [m]",
            series: agent_series(|e| e.e_x),
        },
        Panel {
            label: "e_y,i [m]",
            series: agent_series(|e| e.e_y),
        },
        Panel {
            label: "θ_e,i [rad]",
            series: agent_series(|e| e.theta_e),
        },
        Panel {
            label: "δ_ij [m]",
            series: (0..n_pairs)
                .map(|p| deltas.iter().map(|(t, d)| (*t, d[p])).collect())
                .collect(),
        },
    ];

    let t0 = rows[0].t;
    let t1 = rows[rows.len() - 1].t.max(t0 + 1e-6);
    let root = BitMapBackend::new(path, ERRORS_SIZE).into_drawing_area();
    root.fill(&WHITE).at(path)?;
    let root = root
        .titled(&title("errors", path), (FONT, TITLE_SIZE))
        .at(path)?;
    let (w, _) = root.dim_in_pixel();
    let (left, right) = root.split_horizontally(w - LEGEND_WIDTH);
    let areas = left.split_evenly((panels.len(), 1));
    let legend_areas = right.split_evenly((panels.len(), 1));

    for (p, (panel, area)) in panels.iter().zip(&areas).enumerate() {
        let last = p + 1 == panels.len();
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for (_, v) in panel.series.iter().flatten() {
            if v.is_finite() {
                (lo, hi) = (lo.min(*v), hi.max(*v));
            }
        }
        let pad = ((hi - lo) * 0.08).max(1e-4);
        let (lo, hi) = (lo - pad, hi + pad);
        let mut chart = ChartBuilder::on(area)
            .margin_top(12)
            .margin_bottom(if last { 8 } else { 4 })
            .margin_left(12)
            .margin_right(24)
            .x_label_area_size(if last { 55 } else { 30 })
            .y_label_area_size(95)
            .build_cartesian_2d(t0..t1, lo..hi)
            .at(path)?;
        let (t_dec, y_dec) = (
            tick_decimals(&(t0..t1), ERROR_T_LABELS),
            tick_decimals(&(lo..hi), ERROR_Y_LABELS),
        );
        let fmt_t = |v: &f64| labels.x(*v, t_dec);
        let fmt_y = |v: &f64| labels.y(*v, y_dec);
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.label)
            .label_style((FONT, 17))
            .axis_desc_style((FONT, 21))
            .bold_line_style(BLACK.mix(0.12))
            .light_line_style(TRANSPARENT)
            .y_labels(ERROR_Y_LABELS)
            .x_labels(ERROR_T_LABELS)
            .x_label_formatter(&fmt_t)
            .y_label_formatter(&fmt_y);
        if last {
            mesh.x_desc("t [s]");
        }
        mesh.draw().at(path)?;

        let stroke = if panel.series.len() <= 16 { 2 } else { 1 };
        for (s, pts) in panel.series.iter().enumerate() {
            let c = if last { pair_color(n, s) } else { color(s) };
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(stroke)))
                .at(path)?;
        }
        for d in disturbances {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(d.t, lo), (d.t, hi)],
                    8,
                    6,
                    BLACK.mix(0.7).stroke_width(1),
                ))
                .at(path)?;
            if p == 0 {
                let grey = BLACK.mix(0.8);
                let label = TextStyle::from((FONT, 16).into_font())
                    .pos(Pos::new(HPos::Left, VPos::Top))
                    .color(&grey);
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("  robot {} moved", d.agent),
                        (d.t, hi),
                        label,
                    )))
                    .at(path)?;
            }
        }
    }

    let mut agents: Vec<(Key, String)> = (0..n)
        .map(|i| (Key::Line(color(i).to_rgba()), format!("robot {}", i + 1)))
        .collect();
    if !disturbances.is_empty() {
        agents.push((Key::Dashed(BLACK), "disturbance".into()));
    }
    draw_legend(&legend_areas[0], "robots", &agents).at(path)?;
    let pair_entries: Vec<(Key, String)> = pairs(n)
        .enumerate()
        .map(|(p, (i, j))| {
            (
                Key::Line(pair_color(n, p).to_rgba()),
                format!("δ {},{}", i + 1, j + 1),
            )
        })
        .collect();
    draw_legend(&legend_areas[panels.len() - 1], "δ_ij", &pair_entries).at(path)?;
    root.present().at(path)?;
    tracing::debug!(path = %path.display(), agents = n, "errors plotted");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Command, Pose};
    use crate::reference::RefSample;

    #[test]
    fn ticks_have_the_decimals_their_step_needs_and_no_negative_zero() {
        assert_eq!(tick_decimals(&(0.0..100.0), 11), 0);
        assert_eq!(tick_decimals(&(-2.6..2.6), 11), 1);
        assert_eq!(tick_decimals(&(-0.26..0.26), 11), 2);
        assert_eq!(tick_decimals(&(0.0..0.4), 6), 1);
        assert_eq!(tick_decimals(&(-0.013..0.02), 6), 2);
        assert_eq!(tick(20.0, 0), "20");
        assert_eq!(tick(0.5, 1), "0.5");
        assert_eq!(tick(-1e-17, 2), "0");
        assert_eq!(tick(-0.0, 1), "0");
        assert_eq!(tick(-0.4, 1), "-0.4");
    }

    /// Robots starting 1.5–2.5 m off a circle of radius 0.6, closing in over 20 s: axes from
    /// about −3 to 2.5 m, where plotters steps its ticks by 0.5.
    fn far_start_run() -> Vec<StepRow> {
        let starts = [(2.5, 0.0), (0.0, -2.5), (-1.5, 1.5), (1.8, 2.0)];
        (0..=2000u64)
            .map(|k| {
                let t = k as f64 * 0.01;
                let decay = (-t / 4.0).exp();
                let refs: Vec<RefSample> = (0..4)
                    .map(|i| {
                        let a = 0.3 * t + i as f64;
                        RefSample {
                            x: 0.6 * a.cos(),
                            y: 0.6 * a.sin(),
                            theta: a + std::f64::consts::FRAC_PI_2,
                            v: 0.18,
                            w: 0.3,
                        }
                    })
                    .collect();
                let poses = refs
                    .iter()
                    .zip(starts)
                    .map(|(r, (dx, dy))| Pose::new(r.x + dx * decay, r.y + dy * decay, r.theta))
                    .collect();
                StepRow {
                    k,
                    t,
                    poses,
                    commands: vec![Command { v: 0.1, w: 0.0 }; 4],
                    refs,
                }
            })
            .collect()
    }

    /// Every label states its tick's value (to the tick step's precision), and no two ticks of
    /// one axis share a label.
    fn assert_labels_exact(axis: &str, labels: &[(f64, String)]) {
        assert!(labels.len() >= 3, "{axis}: too few labels {labels:?}");
        let mut seen = std::collections::BTreeMap::new();
        for (v, s) in labels {
            let parsed: f64 = s
                .parse()
                .unwrap_or_else(|_| panic!("{axis}: label {s:?} is not a number"));
            assert!(
                (parsed - v).abs() < 1e-9 * v.abs().max(1.0),
                "{axis}: tick {v} labelled {s:?}; all: {labels:?}"
            );
            if let Some(other) = seen.insert(s.clone(), *v) {
                assert!(
                    (other - v).abs() < 1e-12,
                    "{axis}: ticks {other} and {v} both labelled {s:?}"
                );
            }
        }
    }

    #[test]
    fn a_plot_with_half_metre_ticks_labels_them_with_their_decimal() {
        let dir = std::env::temp_dir().join(format!("formation-plot-ticks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let rows = far_start_run();
        let paths = Labels::default();
        let d = [AppliedDisturbance { t: 10.0, agent: 2 }];
        let out = draw_paths(&dir.join("paths.png"), &rows, &d, &paths);
        let errors = Labels::default();
        let out2 = draw_errors(&dir.join("errors.png"), &rows, &d, &errors);
        let _ = std::fs::remove_dir_all(&dir);
        out.expect("paths plotted");
        out2.expect("errors plotted");
        let (x, y) = (paths.x.into_inner(), paths.y.into_inner());
        assert_labels_exact("paths x", &x);
        assert_labels_exact("paths y", &y);
        // The case of the report: ticks 0.5 apart, labelled "1.5", "-2.5", ….
        assert!(
            y.iter().any(|(_, s)| s.ends_with(".5")),
            "no half-metre tick on y: {y:?}"
        );
        assert_labels_exact("errors t", &errors.x.into_inner());
        assert_labels_exact("errors y", &errors.y.into_inner());
    }

    #[test]
    fn titles_name_the_run_directory() {
        assert_eq!(
            title("paths", Path::new("runs/paper-1/paths.png")),
            "paths — paper-1"
        );
        assert_eq!(title("errors", Path::new("errors.png")), "errors");
    }

    #[test]
    fn pair_colours_differ_from_every_robot_colour() {
        for n in [2, 4, 5, 16] {
            for p in 0..n * (n - 1) / 2 {
                assert!(
                    (0..n).all(|i| color(i) != pair_color(n, p)),
                    "n = {n}, pair {p}"
                );
            }
        }
    }

    #[test]
    fn sampling_keeps_the_ends_and_both_sides_of_a_disturbance() {
        let rows: Vec<StepRow> = (0..10_001)
            .map(|k| StepRow {
                k,
                t: k as f64 / 100.0,
                poses: vec![],
                commands: vec![],
                refs: vec![],
            })
            .collect();
        let d = [AppliedDisturbance { t: 20.01, agent: 1 }];
        let idx = sample_indices(&rows, &d, 2000);
        assert!(idx.len() <= 2003, "{}", idx.len());
        assert_eq!((idx[0], idx[idx.len() - 1]), (0, 10_000));
        assert!(idx.contains(&2000) && idx.contains(&2001));
        assert!(idx.windows(2).all(|w| w[0] < w[1]));
    }
}
