//! A study's runs: the grid (or sample) of parameter points times the random starts, each
//! turned into a scenario.
//!
//! Order: the first axis varies slowest, the random starts fastest, so run r is
//! (point r / starts, start r % starts). Start j of every point uses ChaCha8 stream j of the
//! study's seed: every parameter point sees the same starts.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use formation::kinematics::Pose;
use formation::scenario::Scenario;

use crate::spec::{Study, Values};
use crate::StudyError;

/// One run of a study.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    /// Position in the study, 0-based.
    pub index: usize,
    /// The value of each axis, in axis order.
    pub values: Vec<f64>,
    /// The random start's number, if the study has random starts.
    pub start: Option<usize>,
}

/// A run ready to go: its spec, scenario, and the robots' mean start distance.
#[derive(Debug)]
pub struct Prepared {
    /// What it varies.
    pub spec: RunSpec,
    /// The scenario to run.
    pub scenario: Scenario,
    /// Mean distance of the robots from their reference positions at t = 0, m.
    pub start_distance: f64,
}

impl Study {
    /// The parameter points, in run order.
    pub fn parameter_points(&self) -> Vec<Vec<f64>> {
        match self.sample {
            Some(s) => {
                let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
                (0..s.count)
                    .map(|_| {
                        self.axes
                            .iter()
                            .map(|a| match &a.values {
                                Values::List(v) => v[rng.gen_range(0..v.len())],
                                Values::Range {
                                    from, to, scale, ..
                                } => {
                                    let u: f64 = rng.gen();
                                    match scale {
                                        crate::spec::Scale::Linear => from + u * (to - from),
                                        crate::spec::Scale::Log => {
                                            (from.ln() + u * (to.ln() - from.ln())).exp()
                                        }
                                    }
                                }
                            })
                            .collect()
                    })
                    .collect()
            }
            None => {
                let mut points = vec![Vec::new()];
                for a in &self.axes {
                    let values = a.values.points();
                    points = points
                        .into_iter()
                        .flat_map(|p| {
                            values.iter().map(move |&x| {
                                let mut q = p.clone();
                                q.push(x);
                                q
                            })
                        })
                        .collect();
                }
                points
            }
        }
    }

    /// Every run, in order.
    pub fn runs(&self) -> Vec<RunSpec> {
        let starts = self.starts.map_or(1, |s| s.count);
        self.parameter_points()
            .into_iter()
            .flat_map(|values| (0..starts).map(move |j| (values.clone(), j)))
            .enumerate()
            .map(|(index, (values, j))| RunSpec {
                index,
                values,
                start: self.starts.map(|_| j),
            })
            .collect()
    }

    /// The scenario of `run`: the base with `set`, the axis values and the random start.
    pub fn prepare(&self, run: &RunSpec) -> Result<Prepared, StudyError> {
        let origin = format!(
            "{} (run {} of study {})",
            self.scenario_path.display(),
            run.index,
            self.origin.display()
        );
        let bad = |field: String, message: String| StudyError::Invalid {
            origin: self.origin.display().to_string(),
            field,
            message,
        };
        let mut doc: toml::Table =
            toml::from_str(&self.scenario_text).map_err(|e| StudyError::Syntax {
                origin: self.scenario_path.display().to_string(),
                message: e.to_string().trim().to_owned(),
            })?;
        for (path, value) in &self.set {
            path.set_value(&mut doc, value.clone(), true)
                .map_err(|m| bad(format!("set.{path}"), m))?;
        }
        for (i, (axis, &x)) in self.axes.iter().zip(&run.values).enumerate() {
            axis.path
                .set_number(&mut doc, x)
                .map_err(|m| bad(format!("axes[{i}].param"), m))?;
        }
        let text = toml::to_string(&doc).map_err(|e| StudyError::Syntax {
            origin: origin.clone(),
            message: e.to_string(),
        })?;
        let mut scenario =
            Scenario::parse(&text, &origin).map_err(|source| StudyError::Scenario {
                run: run.index,
                values: describe(self, &run.values),
                source: Box::new(source),
            })?;
        // The origin above would give the scenario a run-specific default name; keep the base's.
        scenario.name = doc
            .get("name")
            .and_then(toml::Value::as_str)
            .map_or_else(|| stem(&self.scenario_path), str::to_owned);
        let trajectories = scenario
            .trajectories()
            .map_err(|source| StudyError::Scenario {
                run: run.index,
                values: describe(self, &run.values),
                source: Box::new(source),
            })?;
        if let (Some(s), Some(j)) = (self.starts, run.start) {
            let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
            rng.set_stream(j as u64);
            for (a, tr) in scenario.agents.iter_mut().zip(&trajectories) {
                let r = tr.sample(0.0);
                let d = if s.distance[1] > s.distance[0] {
                    rng.gen_range(s.distance[0]..=s.distance[1])
                } else {
                    s.distance[0]
                };
                let phi = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
                let [h0, h1] = s.heading_error;
                let dtheta = if h1 > h0 { rng.gen_range(h0..=h1) } else { h0 };
                a.initial = Some(Pose::new(
                    r.x + d * phi.cos(),
                    r.y + d * phi.sin(),
                    r.theta + dtheta,
                ));
            }
        }
        let poses = scenario.initial_poses(&trajectories);
        let start_distance = poses
            .iter()
            .zip(&trajectories)
            .map(|(p, tr)| {
                let r = tr.sample(0.0);
                (p.x - r.x).hypot(p.y - r.y)
            })
            .sum::<f64>()
            / poses.len().max(1) as f64;
        Ok(Prepared {
            spec: run.clone(),
            scenario,
            start_distance,
        })
    }
}

fn stem(p: &std::path::Path) -> String {
    p.file_stem().map_or_else(
        || "scenario".to_owned(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// `gains.l = 2, h = 0.01` for messages.
pub fn describe(study: &Study, values: &[f64]) -> String {
    study
        .axes
        .iter()
        .zip(values)
        .map(|(a, x)| format!("{} = {x}", a.name))
        .collect::<Vec<_>>()
        .join(", ")
}
