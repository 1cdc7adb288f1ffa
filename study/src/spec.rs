//! Study files: a base scenario, fixed overrides, the axes to vary, random starts.
//!
//! ```toml
//! name = "coupling-l"                          # optional; default: the file stem
//! description = "…"                            # optional
//! scenario = "../scenarios/paper-ellipse.toml" # the base, relative to this file
//! tolerance = 0.005                            # settling tolerance, m; default 5 mm
//!
//! [set]                                        # optional fixed overrides of the base
//! duration = 120.0
//! disturbances = []
//!
//! [[axes]]                                     # any number; the grid is their product
//! param = "gains.l"                            # a parameter path (see `param`)
//! values = [0.0, 1.0, 2.0]                     # … or
//! # range = { from = 0.0, to = 8.0, count = 17, scale = "linear" }   # or "log"
//!
//! [random_starts]                              # optional: every grid point from `count`
//! count = 100                                  # seeded random initial poses, each robot
//! distance = [1.0, 3.0]                        # uniformly 1–3 m off its reference at t = 0,
//! heading_error = [-3.14, 3.14]                # in a uniform direction, heading error θ − θ_r
//! seed = 1                                     # uniform in this range (default [−π, π])
//!
//! [sample]                                     # optional: `count` random points of the axes
//! count = 200                                  # (uniform in each range or list) instead of
//! seed = 7                                     # the full grid
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::param::ParamPath;
use crate::StudyError;

/// Most runs one study may expand to: a typo (`count = 1e9`) must not start a week of work.
pub const MAX_RUNS: usize = 1_000_000;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StudyFile {
    name: Option<String>,
    description: Option<String>,
    scenario: String,
    tolerance: Option<f64>,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    axes: Vec<AxisFile>,
    random_starts: Option<StartsFile>,
    sample: Option<SampleFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisFile {
    param: String,
    values: Option<Vec<f64>>,
    range: Option<RangeFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeFile {
    from: f64,
    to: f64,
    count: u32,
    #[serde(default)]
    scale: Scale,
}

/// How a range's points are spaced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Evenly.
    #[default]
    Linear,
    /// Evenly in log(value); both ends > 0.
    Log,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartsFile {
    count: u32,
    distance: [f64; 2],
    heading_error: Option<[f64; 2]>,
    seed: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SampleFile {
    count: u32,
    seed: u64,
}

/// The values an axis takes.
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    /// Exactly these, in this order.
    List(Vec<f64>),
    /// `count` points from `from` to `to` inclusive.
    Range {
        /// First point.
        from: f64,
        /// Last point.
        to: f64,
        /// Number of points (≥ 1).
        count: usize,
        /// Spacing.
        scale: Scale,
    },
}

impl Values {
    /// The grid points, in order.
    pub fn points(&self) -> Vec<f64> {
        match self {
            Values::List(v) => v.clone(),
            Values::Range {
                from,
                to,
                count,
                scale,
            } => (0..*count)
                .map(|i| {
                    let u = if *count == 1 {
                        0.0
                    } else {
                        i as f64 / (*count - 1) as f64
                    };
                    match scale {
                        Scale::Linear => from + u * (to - from),
                        Scale::Log => (from.ln() + u * (to.ln() - from.ln())).exp(),
                    }
                })
                .collect(),
        }
    }

    /// Number of grid points.
    pub fn len(&self) -> usize {
        match self {
            Values::List(v) => v.len(),
            Values::Range { count, .. } => *count,
        }
    }

    /// True when the axis has no point (refused on reading).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One varied parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// The parameter path as written, e.g. `gains.l`; also the results.csv column.
    pub name: String,
    /// The parsed path.
    pub path: ParamPath,
    /// Its values.
    pub values: Values,
}

/// Seeded random initial poses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RandomStarts {
    /// Starts per grid point.
    pub count: usize,
    /// Distance of each robot from its reference position at t = 0, m: uniform in [min, max].
    pub distance: [f64; 2],
    /// Heading error θ − θ_r at t = 0, rad: uniform in [min, max]; default [−π, π].
    pub heading_error: [f64; 2],
    /// The study's seed; start j uses ChaCha8 stream j of it.
    pub seed: u64,
}

/// A seeded random sample of the axes instead of their grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Number of points.
    pub count: usize,
    /// Seed.
    pub seed: u64,
}

/// A parsed, checked study.
#[derive(Clone, Debug)]
pub struct Study {
    /// The study's name.
    pub name: String,
    /// Free text.
    pub description: Option<String>,
    /// The study file.
    pub origin: PathBuf,
    /// The base scenario file.
    pub scenario_path: PathBuf,
    /// Its text.
    pub scenario_text: String,
    /// Settling tolerance, m.
    pub tolerance: f64,
    /// Fixed overrides (parameter path → TOML value), applied before the axes.
    pub set: Vec<(ParamPath, toml::Value)>,
    /// The axes, outermost first.
    pub axes: Vec<Axis>,
    /// Random starts, if any.
    pub starts: Option<RandomStarts>,
    /// A random sample instead of the grid, if given.
    pub sample: Option<Sample>,
}

impl Study {
    /// Reads the study at `path` and its base scenario.
    pub fn load(path: &Path) -> Result<Study, StudyError> {
        let text = std::fs::read_to_string(path).map_err(|source| StudyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Study::parse(&text, path)
    }

    /// Parses study `text` found at `path` (the base scenario is relative to its directory).
    pub fn parse(text: &str, path: &Path) -> Result<Study, StudyError> {
        let origin = path.display().to_string();
        let bad = |field: &str, message: String| StudyError::Invalid {
            origin: origin.clone(),
            field: field.to_owned(),
            message,
        };
        let f: StudyFile = toml::from_str(text).map_err(|e| StudyError::Syntax {
            origin: origin.clone(),
            message: e.to_string().trim().to_owned(),
        })?;
        let scenario_path = path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&f.scenario);
        let scenario_text =
            std::fs::read_to_string(&scenario_path).map_err(|source| StudyError::Read {
                path: scenario_path.clone(),
                source,
            })?;
        let tolerance = f
            .tolerance
            .unwrap_or(formation::record::summary::DEFAULT_TOL);
        if !(tolerance.is_finite() && tolerance > 0.0) {
            return Err(bad("tolerance", format!("must be > 0, got {tolerance}")));
        }
        let mut set = Vec::new();
        for (key, value) in f.set {
            let path = ParamPath::parse(&key).map_err(|m| bad(&format!("set.{key}"), m))?;
            set.push((path, value));
        }
        let mut axes = Vec::new();
        for (i, a) in f.axes.into_iter().enumerate() {
            let field = |k: &str| format!("axes[{i}].{k}");
            let path = ParamPath::parse(&a.param).map_err(|m| bad(&field("param"), m))?;
            let values = match (a.values, a.range) {
                (Some(v), None) => {
                    if v.is_empty() {
                        return Err(bad(&field("values"), "needs at least one value".into()));
                    }
                    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                        return Err(bad(&field("values"), format!("must be finite, got {x}")));
                    }
                    Values::List(v)
                }
                (None, Some(r)) => {
                    if !(r.from.is_finite() && r.to.is_finite()) {
                        return Err(bad(
                            &field("range"),
                            format!("from and to must be finite, got {} and {}", r.from, r.to),
                        ));
                    }
                    if r.count == 0 {
                        return Err(bad(&field("range.count"), "must be ≥ 1, got 0".into()));
                    }
                    if r.scale == Scale::Log && !(r.from > 0.0 && r.to > 0.0) {
                        return Err(bad(
                            &field("range"),
                            format!(
                                "a log range needs from, to > 0, got {} and {}",
                                r.from, r.to
                            ),
                        ));
                    }
                    Values::Range {
                        from: r.from,
                        to: r.to,
                        count: r.count as usize,
                        scale: r.scale,
                    }
                }
                (Some(_), Some(_)) => {
                    return Err(bad(
                        &field("range"),
                        "give either `values` or `range`, not both".into(),
                    ))
                }
                (None, None) => {
                    return Err(bad(
                        &format!("axes[{i}]"),
                        "needs `values` or `range`".into(),
                    ))
                }
            };
            if axes.iter().any(|x: &Axis| x.name == a.param) {
                return Err(bad(&field("param"), format!("{} is varied twice", a.param)));
            }
            axes.push(Axis {
                name: a.param,
                path,
                values,
            });
        }
        let starts = match f.random_starts {
            None => None,
            Some(s) => {
                let [lo, hi] = s.distance;
                if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi) {
                    return Err(bad(
                        "random_starts.distance",
                        format!("must be [min, max] with 0 ≤ min ≤ max, got [{lo}, {hi}]"),
                    ));
                }
                if s.count == 0 {
                    return Err(bad("random_starts.count", "must be ≥ 1, got 0".into()));
                }
                let pi = std::f64::consts::PI;
                let heading_error = s.heading_error.unwrap_or([-pi, pi]);
                let [lo, hi] = heading_error;
                if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                    return Err(bad(
                        "random_starts.heading_error",
                        format!("must be [min, max] with min ≤ max, got [{lo}, {hi}]"),
                    ));
                }
                Some(RandomStarts {
                    count: s.count as usize,
                    distance: s.distance,
                    heading_error,
                    seed: s.seed,
                })
            }
        };
        let sample = match f.sample {
            None => None,
            Some(_) if axes.is_empty() => {
                return Err(bad(
                    "sample",
                    "needs at least one [[axes]] to sample".into(),
                ))
            }
            Some(s) if s.count == 0 => {
                return Err(bad("sample.count", "must be ≥ 1, got 0".into()))
            }
            Some(s) => Some(Sample {
                count: s.count as usize,
                seed: s.seed,
            }),
        };
        let name = f.name.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "study".to_owned())
        });
        let study = Study {
            name,
            description: f.description,
            origin: path.to_path_buf(),
            scenario_path,
            scenario_text,
            tolerance,
            set,
            axes,
            starts,
            sample,
        };
        let points = study.points();
        let runs = points.saturating_mul(study.starts.map_or(1, |s| s.count));
        if runs > MAX_RUNS {
            return Err(bad(
                "axes",
                format!("expands to {runs} runs, more than {MAX_RUNS}"),
            ));
        }
        Ok(study)
    }

    /// Number of parameter points: the grid's size, or the sample's.
    pub fn points(&self) -> usize {
        match self.sample {
            Some(s) => s.count,
            None => self
                .axes
                .iter()
                .fold(1usize, |n, a| n.saturating_mul(a.values.len())),
        }
    }

    /// Number of runs: points × random starts.
    pub fn run_count(&self) -> usize {
        self.points() * self.starts.map_or(1, |s| s.count)
    }
}
