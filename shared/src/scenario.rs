//! Scenario files: who drives which reference, with which limits and gains, for how long,
//! and which robots get pushed when.
//!
//! # Format (TOML; every table rejects unknown keys)
//!
//! ```toml
//! name = "demo"            # optional; default: the file stem
//! description = "…"        # optional, free text
//! h = 0.01                 # control period, s, > 0
//! duration = 60.0          # s, > 0, a multiple of h (within 1e-9 relative)
//!
//! [limits]
//! v_max = 0.1              # m/s, > 0
//! w_max = 1.7              # rad/s, > 0
//!
//! [gains]                  # (24)-(26); positivity is reported by `validate`, not here
//! c_chi = 10.0             # 1/m
//! c_theta = 1.0            # 1/rad
//! c_gamma = 10.0           # 1/m
//! k = 10.0                 # m
//! l = 2.0                  # coupling, dimensionless
//! k_theta = 0.4            # rad/s
//! k_chi = "vmax_minus_vr"  # or a constant in m/s, e.g. 0.02
//! k_chi_margin = 0.0       # m/s, ≥ 0, only with "vmax_minus_vr"; default 0
//! saturation = "tanh"      # "tanh" (default) | "atan" | "rational"
//!
//! [formation]              # optional: a virtual leader for `offset` agents
//! leader = { type = "circle", radius = 1.0, period = 120.0 }
//!
//! [[agents]]               # ids 1..=n, each exactly once, in any order
//! id = 1
//! reference = { type = "ellipse", a = 0.6, b = 0.3, period = 60.0 }
//! initial = { x = 0.6, y = 0.0, theta = 1.5708 }   # optional; default: the reference at t = 0
//!
//! [[agents]]
//! id = 2
//! offset = { offset = [-0.3, 0.0], breathe = { amplitude = [0.1, 0.0], period = 30.0 } }
//!
//! [[disturbances]]         # optional, any number
//! t = 20.0                 # s, on the step grid (t/h an integer within 1e-9), 0 ≤ t ≤ duration
//! agent = 2                # an agent id
//! by = { dx = 0.0, dy = 0.15, dtheta = 0.0 }   # m, m, rad (dtheta defaults to 0) …
//! # to = { x = 0.0, y = 0.0, theta = 0.0 }     # … or an absolute pose: exactly one of the two
//!
//! [[membership]]           # optional, any number: a robot leaves or rejoins the formation
//! t = 10.0                 # s, on the step grid, 0 ≤ t ≤ duration (as for disturbances)
//! agent = 2                # an agent id
//! event = "leave"          # "leave" (parked: out of (25)-(26), commanded 0) | "join"
//!
//! [safety]                 # optional: what the end-of-run safety report checks against
//! radius = 0.037           # m, > 0, every robot's (default: the E-puck's 37 mm); an agent's
//!                          # own `radius = …` in its [[agents]] block overrides it
//! arena = { x = [-1.0, 1.0], y = [-0.75, 0.75] }   # m, min < max; default: no arena
//! ```
//!
//! Errors name `file:line:column: field.path: reason`; array positions in field paths are
//! 0-based positions in the file (`agents[1]` is the second `[[agents]]` block, whatever
//! its id).

mod compat;
mod error;
mod file;
mod locate;

#[cfg(test)]
mod tests;

use std::path::Path;

pub use compat::{BreatheSpec, OffsetSpec};
pub use error::{Location, ScenarioError};
pub use file::{GainsSpec, KChiSpec};

use crate::control::Gains;
use crate::kinematics::{Limits, Pose, Reposition};
use crate::membership::Event;
use crate::record::safety::{Arena, SafetySpec, EPUCK_RADIUS};
use crate::reference::{ReferenceSpec, Trajectory};
use file::{FileSpec, PoseSpec};
use locate::{line_col, FieldPath, SpanTree};

/// Relative tolerance for "duration is a multiple of h" and "t is on the step grid": the
/// decimal values people write (41 s at h = 0.01 s) are not exact binary multiples.
const GRID_TOL: f64 = 1e-9;

/// Upper limit on N = duration / h: a typo such as `h = 1e-9` would otherwise make
/// validation and the run loop for days.
pub const MAX_STEPS: u64 = 100_000_000;

/// What an agent follows.
#[derive(Clone, Debug, PartialEq)]
pub enum Motion {
    /// Its own reference trajectory.
    Reference(ReferenceSpec),
    /// A place in the formation around the scenario's virtual leader.
    Offset(OffsetSpec),
}

/// One robot of the scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Agent {
    /// Agent id, 1..=n.
    pub id: usize,
    /// The trajectory it tracks.
    pub motion: Motion,
    /// Its pose at t = 0; `None`: on its reference (x_r(0), y_r(0), θ_r(0)).
    pub initial: Option<Pose>,
}

/// How a disturbance moves a robot: the same [`Reposition`] the plant applies to a live
/// `perturb` request, so scheduled and manual pushes cannot drift apart.
pub type Push = Reposition;

/// A manual repositioning of one robot, as in the paper's Section V experiment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance {
    /// Step index k (t = k·h) before whose control computation the robot is moved.
    pub step: u64,
    /// The time written in the file, s.
    pub t: f64,
    /// The agent id.
    pub agent: usize,
    /// The displacement.
    pub push: Push,
}

impl Disturbance {
    /// The pose after the push of a robot currently at `current`.
    pub fn apply(&self, current: Pose) -> Pose {
        self.push.apply(current)
    }
}

/// A scripted membership change: robot `agent` leaves or rejoins the formation at step
/// `step`, applied by the in-process run and the fleet plant at the same step boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MembershipChange {
    /// Step index k before whose poses the change is applied.
    pub step: u64,
    /// The time written in the file, s.
    pub t: f64,
    /// The agent id.
    pub agent: usize,
    /// Leave or join.
    pub event: Event,
}

/// A parsed and range-checked scenario.
///
/// Fields are public so tests and tools can vary a parameter (`s.gains.l = 0.5`,
/// `s.duration = 5.0`). [`Disturbance::step`] was computed for the parsed `h`; change `h`
/// only together with the disturbances.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name: the file's `name`, or the file stem of its origin.
    pub name: String,
    /// Free-text description.
    pub description: Option<String>,
    /// Control period h, s (> 0).
    pub h: f64,
    /// Run length, s (a multiple of h).
    pub duration: f64,
    /// Actuator limits (23), identical for every robot.
    pub limits: Limits,
    /// Design parameters of (24)-(26).
    pub gains: Gains,
    /// The virtual leader of `offset` agents.
    pub leader: Option<ReferenceSpec>,
    /// The agents, in id order (`agents[i].id == i + 1`).
    pub agents: Vec<Agent>,
    /// The disturbances, sorted by step (file order within a step).
    pub disturbances: Vec<Disturbance>,
    /// The scripted membership changes, sorted by step (file order within a step).
    pub membership: Vec<MembershipChange>,
    /// Robot radii and the arena, for the safety report.
    pub safety: SafetySpec,
    origin: String,
    hash: u64,
}

impl Scenario {
    /// Reads and parses the scenario file at `path`.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Scenario::parse(&text, &path.display().to_string())
    }

    /// Parses scenario `text`; `origin` (usually the file path) names the file in errors and
    /// provides the default name.
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let cx = Cx {
            text,
            origin,
            tree: SpanTree::parse(text),
        };
        let spec: FileSpec = toml::from_str(text).map_err(|e| cx.toml_error(&e))?;
        cx.build(spec)
    }

    /// The file (or origin) the scenario was read from.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Number of control steps N = round(duration / h).
    pub fn steps(&self) -> u64 {
        (self.duration / self.h).round() as u64
    }

    /// Number of agents n.
    pub fn n(&self) -> usize {
        self.agents.len()
    }

    /// The disturbances applied at step `k`.
    pub fn disturbances_at(&self, k: u64) -> impl Iterator<Item = &Disturbance> + '_ {
        self.disturbances.iter().filter(move |d| d.step == k)
    }

    /// A stable 64-bit FNV-1a hash of the file's exact bytes.
    ///
    /// Processes of one run compare it to refuse a peer started with another scenario
    /// file, so it must agree across processes and builds: std's `DefaultHasher` is seeded
    /// per process and unspecified across releases, FNV-1a is fixed by its definition.
    pub fn hash(&self) -> u64 {
        self.hash
    }

    /// The reference trajectory of every agent: index i is agent id i + 1.
    pub fn trajectories(&self) -> Result<Vec<Box<dyn Trajectory>>, ScenarioError> {
        self.agents
            .iter()
            .map(|a| {
                let built = match &a.motion {
                    Motion::Reference(r) => compat::build(r),
                    Motion::Offset(o) => match &self.leader {
                        Some(leader) => compat::build_formation(leader, o),
                        None => Err(compat::BuildFailure {
                            field: None,
                            message: "an offset agent needs a [formation] leader".into(),
                        }),
                    },
                };
                built.map_err(|f| self.unlocated(&format!("agent {}", a.id), f))
            })
            .collect()
    }

    /// The virtual leader's trajectory, if the scenario has a `[formation]`.
    pub fn leader_trajectory(&self) -> Result<Option<Box<dyn Trajectory>>, ScenarioError> {
        self.leader
            .as_ref()
            .map(|l| compat::build(l).map_err(|f| self.unlocated("formation.leader", f)))
            .transpose()
    }

    /// Every agent's pose at t = 0: its `initial`, else on its reference at t = 0.
    /// `trajectories` must come from [`Scenario::trajectories`].
    pub fn initial_poses(&self, trajectories: &[Box<dyn Trajectory>]) -> Vec<Pose> {
        self.agents
            .iter()
            .zip(trajectories)
            .map(|(a, tr)| {
                a.initial.unwrap_or_else(|| {
                    let r = tr.sample(0.0);
                    Pose::new(r.x, r.y, r.theta)
                })
            })
            .collect()
    }

    // Parsing already built every trajectory once, so this is reached only after a caller
    // changed the public fields; the file position is no longer meaningful.
    fn unlocated(&self, what: &str, f: compat::BuildFailure) -> ScenarioError {
        ScenarioError::Reference {
            at: Location {
                origin: self.origin.clone(),
                line: 0,
                col: 0,
                path: match f.field {
                    Some(field) => format!("{what}.{field}"),
                    None => what.to_owned(),
                },
            },
            message: f.message,
        }
    }
}

/// FNV-1a, 64 bit.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Parsing context: the text, its name and its span tree.
struct Cx<'a> {
    text: &'a str,
    origin: &'a str,
    tree: Option<SpanTree>,
}

impl Cx<'_> {
    fn location(&self, path: &FieldPath, offset: Option<usize>) -> Location {
        let offset = offset
            .or_else(|| {
                self.tree
                    .as_ref()
                    .and_then(|t| t.span_of(path))
                    .map(|s| s.start)
            })
            .unwrap_or(0);
        let (line, col) = line_col(self.text, offset);
        Location {
            origin: self.origin.to_owned(),
            line,
            col,
            path: path.to_string(),
        }
    }

    fn invalid(&self, path: &FieldPath, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            at: self.location(path, None),
            message: message.into(),
        }
    }

    fn toml_error(&self, e: &toml::de::Error) -> ScenarioError {
        let offset = e.span().map(|s| s.start);
        let mut path = match (&self.tree, offset) {
            (Some(t), Some(o)) => t.path_at(o),
            (None, Some(o)) => guess_path(self.text, o),
            (_, None) => FieldPath::root(),
        };
        let message = e.message().trim().replace('\n', "; ");
        // serde names the missing or unknown key only in the message; the span is the
        // enclosing table's (missing) or the key's (unknown, already in `path`).
        if let Some(field) = backticked_after(&message, "missing field ") {
            path = path.key(field);
        }
        ScenarioError::Syntax {
            at: self.location(&path, offset),
            message,
        }
    }

    fn positive(&self, path: &FieldPath, v: f64) -> Result<f64, ScenarioError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(path, format!("must be > 0, got {v}")))
        }
    }

    fn finite(&self, path: &FieldPath, v: f64) -> Result<f64, ScenarioError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(path, format!("must be finite, got {v}")))
        }
    }

    fn pose(&self, path: &FieldPath, p: PoseSpec) -> Result<Pose, ScenarioError> {
        Ok(Pose::new(
            self.finite(&path.key("x"), p.x)?,
            self.finite(&path.key("y"), p.y)?,
            self.finite(&path.key("theta"), p.theta)?,
        ))
    }

    /// The `[safety]` table with the agents' own radii (index i: agent id i + 1).
    fn safety(
        &self,
        spec: Option<file::SafetyFileSpec>,
        own: &[Option<f64>],
    ) -> Result<SafetySpec, ScenarioError> {
        let p = FieldPath::root().key("safety");
        let (radius, arena) = spec.map_or((None, None), |s| (s.radius, s.arena));
        let radius = match radius {
            Some(r) => self.positive(&p.key("radius"), r)?,
            None => EPUCK_RADIUS,
        };
        let arena = match arena {
            None => None,
            Some(a) => {
                let pa = p.key("arena");
                for (axis, [lo, hi]) in [("x", a.x), ("y", a.y)] {
                    self.finite(&pa.key(axis), lo)?;
                    self.finite(&pa.key(axis), hi)?;
                    if lo >= hi {
                        return Err(self.invalid(
                            &pa.key(axis),
                            format!("must be [min, max] with min < max, got [{lo}, {hi}]"),
                        ));
                    }
                }
                Some(Arena {
                    x_min: a.x[0],
                    x_max: a.x[1],
                    y_min: a.y[0],
                    y_max: a.y[1],
                })
            }
        };
        Ok(SafetySpec {
            radii: own.iter().map(|r| r.unwrap_or(radius)).collect(),
            arena,
        })
    }

    /// Converts a build failure of the description at `path` into a located error.
    fn reference_error(&self, path: &FieldPath, f: compat::BuildFailure) -> ScenarioError {
        let mut at = path.clone();
        if let Some(field) = &f.field {
            for part in field.split('.') {
                match part.split_once('[') {
                    Some((k, rest)) => {
                        at = at.key(k);
                        if let Ok(i) = rest.trim_end_matches(']').parse() {
                            at = at.index(i);
                        }
                    }
                    None => at = at.key(part),
                }
            }
        }
        ScenarioError::Reference {
            at: self.location(&at, None),
            message: f.message,
        }
    }

    fn build(&self, f: FileSpec) -> Result<Scenario, ScenarioError> {
        let root = FieldPath::root();
        let h = self.positive(&root.key("h"), f.h)?;
        let duration = self.positive(&root.key("duration"), f.duration)?;
        let ratio = duration / h;
        if (ratio - ratio.round()).abs() > GRID_TOL * ratio.max(1.0) || ratio.round() < 1.0 {
            return Err(self.invalid(
                &root.key("duration"),
                format!("must be a positive multiple of h = {h}, got {duration} ({ratio} steps)"),
            ));
        }
        if ratio.round() > MAX_STEPS as f64 {
            return Err(self.invalid(
                &root.key("duration"),
                format!("more than {MAX_STEPS} steps of h = {h} s; is h mistyped?"),
            ));
        }
        let steps = ratio.round() as u64;

        let lim = root.key("limits");
        let limits = Limits {
            v_max: self.positive(&lim.key("v_max"), f.limits.v_max)?,
            w_max: self.positive(&lim.key("w_max"), f.limits.w_max)?,
        };

        let g = root.key("gains");
        let gs = f.gains;
        for (name, v) in [
            ("c_chi", gs.c_chi),
            ("c_theta", gs.c_theta),
            ("c_gamma", gs.c_gamma),
            ("k", gs.k),
            ("l", gs.l),
            ("k_theta", gs.k_theta),
        ] {
            self.finite(&g.key(name), v)?;
        }
        match (gs.k_chi, gs.k_chi_margin) {
            (KChiSpec::Constant(c), None) => {
                self.finite(&g.key("k_chi"), c)?;
            }
            (KChiSpec::Constant(_), Some(_)) => {
                return Err(self.invalid(
                    &g.key("k_chi_margin"),
                    "only applies with k_chi = \"vmax_minus_vr\"",
                ))
            }
            (KChiSpec::VmaxMinusVr, Some(m)) if !(m.is_finite() && m >= 0.0) => {
                return Err(self.invalid(&g.key("k_chi_margin"), format!("must be ≥ 0, got {m}")))
            }
            (KChiSpec::VmaxMinusVr, _) => {}
        }
        let gains = gs.to_gains();

        let leader = f.formation.map(|fm| fm.leader);
        if let Some(l) = &leader {
            compat::build(l)
                .map_err(|e| self.reference_error(&root.key("formation").key("leader"), e))?;
        }

        let ag = root.key("agents");
        let n = f.agents.len();
        if n == 0 {
            return Err(self.invalid(&ag, "at least one [[agents]] entry is required"));
        }
        let mut slots: Vec<Option<(usize, Agent)>> = vec![None; n];
        let mut radii: Vec<Option<f64>> = vec![None; n];
        for (i, a) in f.agents.into_iter().enumerate() {
            let p = ag.index(i);
            let id = usize::try_from(a.id).unwrap_or(usize::MAX);
            if id == 0 || id > n {
                return Err(self.invalid(
                    &p.key("id"),
                    format!("must be in 1..={n} (there are {n} agents), got {}", a.id),
                ));
            }
            if let Some((first, _)) = &slots[id - 1] {
                return Err(self.invalid(
                    &p.key("id"),
                    format!("duplicate id {id} (also agents[{first}])"),
                ));
            }
            let motion = match (a.reference, a.offset) {
                (Some(r), None) => {
                    compat::build(&r).map_err(|e| self.reference_error(&p.key("reference"), e))?;
                    Motion::Reference(r)
                }
                (None, Some(o)) => {
                    let Some(l) = &leader else {
                        return Err(self.invalid(
                            &p.key("offset"),
                            "an offset needs a [formation] table with a leader",
                        ));
                    };
                    compat::build_formation(l, &o)
                        .map_err(|e| self.reference_error(&p.key("offset"), e))?;
                    Motion::Offset(o)
                }
                (Some(_), Some(_)) => {
                    return Err(self.invalid(
                        &p.key("offset"),
                        "give either `reference` or `offset`, not both",
                    ))
                }
                (None, None) => {
                    return Err(self.invalid(&p, "needs either `reference` or `offset`"))
                }
            };
            let initial = a
                .initial
                .map(|q| self.pose(&p.key("initial"), q))
                .transpose()?;
            let radius = a
                .radius
                .map(|r| self.positive(&p.key("radius"), r))
                .transpose()?;
            radii[id - 1] = radius;
            slots[id - 1] = Some((
                i,
                Agent {
                    id,
                    motion,
                    initial,
                },
            ));
        }
        // n unique ids in 1..=n fill every slot.
        let agents: Vec<Agent> = slots.into_iter().flatten().map(|(_, a)| a).collect();

        let ds = root.key("disturbances");
        let mut disturbances = Vec::with_capacity(f.disturbances.len());
        for (i, d) in f.disturbances.into_iter().enumerate() {
            let p = ds.index(i);
            let (k, t) = self.grid_step(&p.key("t"), d.t, h, duration, steps)?;
            let agent = self.agent_id(&p.key("agent"), d.agent, n)?;
            let push = match (d.by, d.to) {
                (Some(b), None) => Push::By {
                    dx: self.finite(&p.key("by").key("dx"), b.dx)?,
                    dy: self.finite(&p.key("by").key("dy"), b.dy)?,
                    dtheta: self.finite(&p.key("by").key("dtheta"), b.dtheta)?,
                },
                (None, Some(q)) => {
                    let to = self.pose(&p.key("to"), q)?;
                    Push::To {
                        x: to.x,
                        y: to.y,
                        theta: to.theta,
                    }
                }
                (Some(_), Some(_)) => {
                    return Err(self.invalid(&p.key("to"), "give either `by` or `to`, not both"))
                }
                (None, None) => return Err(self.invalid(&p, "needs either `by` or `to`")),
            };
            disturbances.push(Disturbance {
                step: k,
                t,
                agent,
                push,
            });
        }
        disturbances.sort_by_key(|d| d.step);

        let ms = root.key("membership");
        let mut membership = Vec::with_capacity(f.membership.len());
        for (i, m) in f.membership.into_iter().enumerate() {
            let p = ms.index(i);
            let (step, t) = self.grid_step(&p.key("t"), m.t, h, duration, steps)?;
            let agent = self.agent_id(&p.key("agent"), m.agent, n)?;
            let event = match m.event.as_str() {
                "leave" => Event::Leave,
                "join" => Event::Join,
                other => {
                    return Err(self.invalid(
                        &p.key("event"),
                        format!("must be \"leave\" or \"join\", got \"{other}\""),
                    ))
                }
            };
            membership.push(MembershipChange {
                step,
                t,
                agent,
                event,
            });
        }
        membership.sort_by_key(|m| m.step);
        let safety = self.safety(f.safety, &radii)?;

        let name = f.name.unwrap_or_else(|| {
            Path::new(self.origin)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| self.origin.to_owned())
        });
        Ok(Scenario {
            name,
            description: f.description,
            h,
            duration,
            limits,
            gains,
            leader,
            agents,
            disturbances,
            membership,
            safety,
            origin: self.origin.to_owned(),
            hash: fnv1a(self.text.as_bytes()),
        })
    }
}

impl Cx<'_> {
    /// The step k of a time `t` that must lie on the grid of h within [0, duration].
    fn grid_step(
        &self,
        path: &FieldPath,
        t: f64,
        h: f64,
        duration: f64,
        steps: u64,
    ) -> Result<(u64, f64), ScenarioError> {
        let t = self.finite(path, t)?;
        let k = t / h;
        if (k - k.round()).abs() > GRID_TOL * k.abs().max(1.0) {
            return Err(self.invalid(
                path,
                format!("must be on the step grid (a multiple of h = {h}), got {t}"),
            ));
        }
        if k.round() < 0.0 || k.round() as u64 > steps {
            return Err(self.invalid(
                path,
                format!("must be in [0, duration = {duration}], got {t}"),
            ));
        }
        Ok((k.round() as u64, t))
    }

    /// An agent id that must be in 1..=n.
    fn agent_id(&self, path: &FieldPath, id: u64, n: usize) -> Result<usize, ScenarioError> {
        let agent = usize::try_from(id).unwrap_or(usize::MAX);
        if agent == 0 || agent > n {
            return Err(self.invalid(path, format!("no agent with id {id} (ids are 1..={n})")));
        }
        Ok(agent)
    }
}

/// The text between the backticks following `prefix` in `message`.
fn backticked_after<'m>(message: &'m str, prefix: &str) -> Option<&'m str> {
    let rest = &message[message.find(prefix)? + prefix.len()..];
    let rest = rest.strip_prefix('`')?;
    rest.split('`').next()
}

/// A best-effort field path for a syntax error, where no span tree exists: the last table
/// header before `offset` and the key on the offending line.
fn guess_path(text: &str, offset: usize) -> FieldPath {
    let (line_no, _) = line_col(text, offset);
    let mut path = FieldPath::root();
    let mut counts: Vec<(String, usize)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        let is_last = i + 1 == line_no;
        if let Some(h) = l.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let h = h.trim().to_owned();
            let idx = match counts.iter_mut().find(|(k, _)| *k == h) {
                Some((_, c)) => {
                    *c += 1;
                    *c - 1
                }
                None => {
                    counts.push((h.clone(), 1));
                    0
                }
            };
            path = FieldPath::root().key(&h).index(idx);
        } else if let Some(h) = l.strip_prefix('[').and_then(|r| r.split(']').next()) {
            path = h.split('.').fold(FieldPath::root(), |p, k| p.key(k.trim()));
        } else if is_last {
            if let Some((k, _)) = l.split_once('=') {
                let k = k.trim();
                if !k.is_empty()
                    && k.chars()
                        .all(|c| c.is_alphanumeric() || c == '_' || c == '-')
                {
                    path = path.key(k);
                }
            }
        }
        if is_last {
            break;
        }
    }
    path
}
