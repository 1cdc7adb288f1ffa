//! Which assumptions of Theorem 1 a scenario satisfies, checked on the step grid before a run.
//!
//! Every agent's reference is sampled at t_k = k·h, k = 0..=N. A violated assumption is an
//! error (the run is refused unless the user overrides); failures are aggregated into one
//! finding per (agent, assumption) with the first failing time and the worst value.
//!
//! Theorem 1 also needs v_r uniformly continuous, and θ_r is the integral of a bounded ω_r, so
//! neither may jump. Between two samples a jump looks like a fast change; the check tells them
//! apart by bisecting the step (references are pure functions of t): a continuous function's
//! change over h/2³⁰ vanishes, a jump's does not. A formation's heading θ_r,i is lifted onto
//! the leader's, which is defined only while |θ_r,i − θ_L| < π; that is checked too.
//!
//! One warning concerns the paper itself: it claims (27c,d) keep |ω| ≤ ω_max, but the last
//! term of (24b) is v_r·sinc(θ_e)·k·c_γ·γ_i/α and, by Cauchy–Schwarz on (25)-(26),
//! |γ_i|/α ≤ √(1+(n−1)l), so that term is bounded by k·√(1+(n−1)l)·c_γ·v_r — not by c_γ·v_r.
//! With the paper's gains (k = 10, l = 2, n = 4) the bound is ~26·c_γ·v_r, and a robot
//! displaced by 1 m already commands more than ω_max.

use std::f64::consts::PI;
use std::fmt;

use crate::control::{Gains, KChi};
use crate::reference::Trajectory;
use crate::scenario::Scenario;

/// Slack for non-strict inequalities: k_χ = v_max − v_r (the paper's choice) must pass
/// (27c) with equality despite rounding.
const TOL: f64 = 1e-12;

/// A checked assumption.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Assumption {
    /// (27a): c_χ, c_θ, c_γ, k, k_θ > 0.
    GainsPositive,
    /// (27a): k_χ(t) > 0.
    KChiPositive,
    /// (27b): l > 0.
    CouplingPositive,
    /// Theorem 1: v_r(t) ≠ 0; the control law needs v_r(t) > 0.
    VrPositive,
    /// Theorem 1: |v_r(t)| < v_max.
    VrBelowVmax,
    /// Theorem 1: |ω_r(t)| < ω_max.
    WrBelowWmax,
    /// (27c): k_χ(t) ≤ v_max − v_r(t).
    KChiBound,
    /// (27d): k_θ + c_γ·v_r(t) ≤ ω_max − |ω_r(t)|.
    SteeringBudget,
    /// Thm 1: v_r(t) uniformly continuous: no jump (a piecewise path whose pieces have other
    /// speeds, or an offset sideways of a piecewise leader).
    VrContinuous,
    /// (9), (10): θ_r(t) continuous, being ∫ω_r with ω_r bounded (an offset along the track of
    /// a piecewise leader turns it at every joint).
    ThetaContinuous,
    /// The formation form: |θ_r,i − θ_L| < π, where lifting θ_r,i onto the leader's heading is
    /// defined (an offset beyond the leader's turning radius reaches π and flips it by 2π).
    LiftDefined,
    /// Not an assumption: the true worst case |ω_r| + k_θ + k·√(1+(n−1)l)·c_γ·v_r ≤ ω_max.
    SteeringWorstCase,
}

impl Assumption {
    /// Every assumption, in report order.
    pub const ALL: [Assumption; 12] = [
        Assumption::GainsPositive,
        Assumption::KChiPositive,
        Assumption::CouplingPositive,
        Assumption::VrPositive,
        Assumption::VrBelowVmax,
        Assumption::WrBelowWmax,
        Assumption::KChiBound,
        Assumption::SteeringBudget,
        Assumption::VrContinuous,
        Assumption::ThetaContinuous,
        Assumption::LiftDefined,
        Assumption::SteeringWorstCase,
    ];

    /// How the condition reads.
    pub fn describe(self) -> &'static str {
        match self {
            Assumption::GainsPositive => "(27a) c_χ, c_θ, c_γ, k, k_θ > 0",
            Assumption::KChiPositive => "(27a) k_χ(t) > 0",
            Assumption::CouplingPositive => "(27b) l > 0",
            Assumption::VrPositive => "Thm 1: v_r(t) > 0",
            Assumption::VrBelowVmax => "Thm 1: |v_r(t)| < v_max",
            Assumption::WrBelowWmax => "Thm 1: |ω_r(t)| < ω_max",
            Assumption::KChiBound => "(27c) k_χ(t) ≤ v_max − v_r(t)",
            Assumption::SteeringBudget => "(27d) k_θ + c_γ·v_r(t) ≤ ω_max − |ω_r(t)|",
            Assumption::VrContinuous => "Thm 1: v_r(t) uniformly continuous (no jump)",
            Assumption::ThetaContinuous => "θ_r(t) continuous (ω_r bounded, no jump)",
            Assumption::LiftDefined => "formation: |θ_r,i(t) − θ_L(t)| < π (heading lift defined)",
            Assumption::SteeringWorstCase => {
                "|ω| ≤ ω_max for any error: |ω_r| + k_θ + k·√(1+(n−1)l)·c_γ·v_r ≤ ω_max"
            }
        }
    }

    /// Errors refuse the run; the worst-case steering bound is a warning, because the
    /// actuator clamp still enforces (23) and the theorem's proof does not rely on it.
    pub fn severity(self) -> Severity {
        match self {
            Assumption::SteeringWorstCase => Severity::Warning,
            _ => Severity::Error,
        }
    }
}

/// Whether a finding refuses the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    /// An assumption of Theorem 1 fails: the guarantee does not apply.
    Error,
    /// Worth knowing; the run is fine.
    Warning,
}

/// One failed assumption, for one agent (or for the shared gains).
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    /// Which assumption.
    pub assumption: Assumption,
    /// The agent id; `None` for a gain shared by all agents.
    pub agent: Option<usize>,
    /// The quantity concerned, e.g. `k_chi` or `v_r`.
    pub field: String,
    /// First sampled time at which it fails, s.
    pub first_t: f64,
    /// Time of the worst violation, s.
    pub worst_t: f64,
    /// The quantity at `worst_t`.
    pub value: f64,
    /// The bound it must respect at `worst_t`.
    pub bound: f64,
    /// Number of failing samples.
    pub failures: u64,
}

impl Finding {
    /// Error or warning.
    pub fn severity(&self) -> Severity {
        self.assumption.severity()
    }
}

/// The outcome of [`check`].
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// Every finding, in [`Assumption::ALL`] order then by agent.
    pub findings: Vec<Finding>,
    /// Samples per agent (N + 1).
    pub samples: u64,
    /// Number of agents checked.
    pub agents: usize,
}

impl Report {
    /// The findings that refuse a run.
    pub fn errors(&self) -> impl Iterator<Item = &Finding> + '_ {
        self.findings
            .iter()
            .filter(|f| f.severity() == Severity::Error)
    }

    /// The findings that do not.
    pub fn warnings(&self) -> impl Iterator<Item = &Finding> + '_ {
        self.findings
            .iter()
            .filter(|f| f.severity() == Severity::Warning)
    }

    /// True when no assumption of Theorem 1 fails (warnings allowed).
    pub fn is_ok(&self) -> bool {
        self.errors().next().is_none()
    }

    /// The findings for one assumption.
    pub fn of(&self, a: Assumption) -> impl Iterator<Item = &Finding> + '_ {
        self.findings.iter().filter(move |f| f.assumption == a)
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Theorem 1 assumptions, {} agent(s) × {} samples:",
            self.agents, self.samples
        )?;
        for a in Assumption::ALL {
            let mut found = self.of(a).peekable();
            if found.peek().is_none() {
                writeln!(f, "  ✓ {}", a.describe())?;
                continue;
            }
            let mark = match a.severity() {
                Severity::Error => "✗",
                Severity::Warning => "⚠",
            };
            writeln!(f, "  {mark} {}", a.describe())?;
            if a == Assumption::SteeringWorstCase {
                writeln!(
                    f,
                    "      (the paper's claim that (27c,d) bound |ω| is false: (24b)'s last term \
                     reaches k·√(1+(n−1)l)·c_γ·v_r for large errors; the actuator clamp will cut ω)"
                )?;
            }
            for x in found {
                writeln!(f, "      {}", x.line())?;
            }
        }
        write!(f, "{}", self.verdict())
    }
}

impl Report {
    /// One line: whether the theorem's assumptions hold and, if the worst-case steering
    /// warning is raised, that the clamp may cut ω for large errors (which is not a failure).
    pub fn verdict(&self) -> String {
        let e = self.errors().count();
        let scope = format!("{} agent(s) × {} samples", self.agents, self.samples);
        if e > 0 {
            let which: std::collections::BTreeSet<_> =
                self.errors().map(|x| x.assumption.describe()).collect();
            let which: Vec<_> = which.into_iter().collect();
            return format!(
                "Theorem 1: {e} failure(s) of its assumptions ({scope}): {}",
                which.join("; ")
            );
        }
        let worst = self.warnings().max_by(|a, b| a.value.total_cmp(&b.value));
        match worst {
            None => format!("Theorem 1: every assumption holds ({scope})"),
            Some(x) => format!(
                "Theorem 1: every assumption holds ({scope}). Note: for large errors (24b) can \
                 command |ω| up to {:.2} rad/s, above ω_max = {}; the actuator clamp then cuts ω \
                 (counted in summary.txt), the guarantee is unaffected",
                x.value, x.bound
            ),
        }
    }

    /// What to show by default: every failing assumption with its agents, times and sizes
    /// (nothing when all hold), then [`Self::verdict`]. The full table is the `Display`.
    pub fn brief(&self) -> String {
        let mut out = String::new();
        let mut last = None;
        for x in self.errors() {
            if last != Some(x.assumption) {
                out.push_str(&format!("  ✗ {}\n", x.assumption.describe()));
                last = Some(x.assumption);
            }
            out.push_str(&format!("      {}\n", x.line()));
        }
        out.push_str(&self.verdict());
        out
    }
}

impl Finding {
    /// `agent 2: jump of v_r [m/s] = 0.030000 vs bound 0.000001 at t = 20.00 s (…)`.
    pub fn line(&self) -> String {
        let who = match self.agent {
            Some(id) => format!("agent {id}"),
            None => "all agents".to_owned(),
        };
        format!(
            "{who}: {} = {:.6} vs bound {:.6} at t = {:.2} s (first at t = {:.2} s, {} sample(s))",
            self.field, self.value, self.bound, self.worst_t, self.first_t, self.failures
        )
    }
}

/// Accumulates failures of one (agent, assumption) over the samples.
struct Tally {
    assumption: Assumption,
    field: &'static str,
    first_t: f64,
    worst: Option<(f64, f64, f64, f64)>, // (excess, t, value, bound)
    failures: u64,
}

impl Tally {
    fn new(assumption: Assumption, field: &'static str) -> Self {
        Self {
            assumption,
            field,
            first_t: f64::NAN,
            worst: None,
            failures: 0,
        }
    }

    /// Records `value` against `bound`; `excess > 0` (or NaN) means the sample fails.
    fn record(&mut self, t: f64, value: f64, bound: f64, excess: f64) {
        if excess <= 0.0 {
            return;
        }
        if self.failures == 0 {
            self.first_t = t;
        }
        self.failures += 1;
        // NaN excess (a non-finite reference) counts as the worst possible.
        let e = if excess.is_nan() {
            f64::INFINITY
        } else {
            excess
        };
        if self.worst.is_none_or(|(w, ..)| e > w) {
            self.worst = Some((e, t, value, bound));
        }
    }

    fn finish(self, agent: Option<usize>, out: &mut Vec<Finding>) {
        if let Some((_, t, value, bound)) = self.worst {
            out.push(Finding {
                assumption: self.assumption,
                agent,
                field: self.field.to_owned(),
                first_t: self.first_t,
                worst_t: t,
                value,
                bound,
                failures: self.failures,
            });
        }
    }
}

/// The largest |ω| (24b) can command for any error state, rad/s: |ω_r| + k_θ +
/// k·√(1+(n−1)l)·c_γ·|v_r|, where √(1+(n−1)l) bounds |γ_i|/α (Cauchy–Schwarz on (25), (26)).
pub fn worst_case_steering(g: &Gains, n: usize, v_r: f64, w_r: f64) -> f64 {
    let gamma_gain = g.k * (1.0 + (n.saturating_sub(1) as f64) * g.l).max(0.0).sqrt();
    w_r.abs() + g.k_theta + gamma_gain * g.c_gamma * v_r.abs()
}

/// Checks Theorem 1's assumptions for `scenario` with its `trajectories` (index i is agent
/// id i + 1, as returned by [`Scenario::trajectories`]).
pub fn check(scenario: &Scenario, trajectories: &[Box<dyn Trajectory>]) -> Report {
    let g = &scenario.gains;
    let lim = &scenario.limits;
    let n = trajectories.len();
    let steps = scenario.steps();
    let mut findings = Vec::new();

    for (field, v) in [
        ("c_chi", g.c_chi),
        ("c_theta", g.c_theta),
        ("c_gamma", g.c_gamma),
        ("k", g.k),
        ("k_theta", g.k_theta),
    ] {
        let mut t = Tally::new(Assumption::GainsPositive, field);
        t.record(0.0, v, 0.0, if v > 0.0 { 0.0 } else { 1.0 });
        t.finish(None, &mut findings);
    }
    let mut t = Tally::new(Assumption::CouplingPositive, "l");
    t.record(0.0, g.l, 0.0, if g.l > 0.0 { 0.0 } else { 1.0 });
    t.finish(None, &mut findings);

    let mut per_agent: Vec<Finding> = Vec::new();
    let mut samples = Vec::new();
    for (i, tr) in trajectories.iter().enumerate() {
        let id = scenario.agents.get(i).map_or(i + 1, |a| a.id);
        let mut kchi_pos = Tally::new(Assumption::KChiPositive, "k_chi");
        let mut vr_pos = Tally::new(Assumption::VrPositive, "v_r");
        let mut vr_max = Tally::new(Assumption::VrBelowVmax, "|v_r|");
        let mut wr_max = Tally::new(Assumption::WrBelowWmax, "|ω_r|");
        let mut c27 = Tally::new(Assumption::KChiBound, "k_chi");
        let mut d27 = Tally::new(Assumption::SteeringBudget, "k_theta + c_gamma·v_r");
        let mut worst = Tally::new(Assumption::SteeringWorstCase, "worst |ω|");
        let mut v_jump = Tally::new(Assumption::VrContinuous, "jump of v_r [m/s]");
        let mut th_jump = Tally::new(Assumption::ThetaContinuous, "jump of θ_r [rad]");
        let mut lift = Tally::new(Assumption::LiftDefined, "|θ_r − θ_L| [rad]");
        samples.clear();
        samples.extend((0..=steps).map(|k| tr.sample(k as f64 * scenario.h)));
        for (k, r) in samples.iter().enumerate() {
            let t = k as f64 * scenario.h;
            let (v, w) = (r.v, r.w.abs());
            let kchi = g.k_chi.at(v, lim.v_max);
            // Written as `bound − value` with the failing side as `> 0` via negation, so a NaN
            // anywhere makes the comparison fail rather than pass.
            kchi_pos.record(t, kchi, 0.0, fails(kchi > 0.0, kchi));
            vr_pos.record(t, v, 0.0, fails(v > 0.0, v));
            vr_max.record(
                t,
                v.abs(),
                lim.v_max,
                fails(v.abs() < lim.v_max, v.abs() - lim.v_max),
            );
            wr_max.record(t, w, lim.w_max, fails(w < lim.w_max, w - lim.w_max));
            let b = lim.v_max - v;
            c27.record(t, kchi, b, fails(kchi <= b + TOL, kchi - b));
            let val = g.k_theta + g.c_gamma * v;
            let b = lim.w_max - w;
            d27.record(t, val, b, fails(val <= b + TOL, val - b));
            let val = worst_case_steering(g, n, v, w);
            worst.record(
                t,
                val,
                lim.w_max,
                fails(val <= lim.w_max + TOL, val - lim.w_max),
            );
            if let Some(guide) = tr.leader_heading(t) {
                let gap = (r.theta - guide).abs();
                lift.record(t, gap, PI, fails(gap < PI - LIFT_MARGIN, gap - PI));
            }
        }
        for jump in jumps(tr.as_ref(), &samples, scenario.h) {
            let tally = match jump.of {
                Jumping::Speed => &mut v_jump,
                Jumping::Heading => &mut th_jump,
            };
            let size = jump.size.abs();
            tally.record(jump.t, size, JUMP_TOL, size - JUMP_TOL);
        }
        for tally in [
            kchi_pos, vr_pos, vr_max, wr_max, c27, d27, v_jump, th_jump, lift, worst,
        ] {
            tally.finish(Some(id), &mut per_agent);
        }
    }
    // A constant k_χ ≤ 0 is a gain error, already reported once for all agents.
    if let KChi::Constant(c) = g.k_chi {
        if c <= 0.0 {
            per_agent.retain(|f| f.assumption != Assumption::KChiPositive);
            let mut t = Tally::new(Assumption::KChiPositive, "k_chi");
            t.record(0.0, c, 0.0, 1.0);
            t.finish(None, &mut findings);
        }
    }
    findings.extend(per_agent);
    findings.sort_by_key(|f| (f.assumption, f.agent));
    Report {
        findings,
        samples: steps + 1,
        agents: n,
    }
}

/// `0` when `ok`, else a positive excess (at least the smallest positive number, so that a
/// failing sample with a zero difference still counts).
fn fails(ok: bool, e: f64) -> f64 {
    if ok {
        0.0
    } else {
        e.abs().max(f64::MIN_POSITIVE)
    }
}

/// Smallest jump of v_r (m/s) or θ_r (rad) refused: far above rounding, far below anything a
/// robot would notice.
const JUMP_TOL: f64 = 1e-6;
/// Halvings of a suspect step: h/2³⁰ ≈ 10 ps at h = 10 ms, where a continuous reference
/// changes by nothing measurable and a jump by its whole size.
const BISECTIONS: u32 = 30;
/// |θ_r − θ_L| this close to π counts as reaching it: the 2π copy is then a coin toss.
const LIFT_MARGIN: f64 = 1e-9;

/// Which quantity jumps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Jumping {
    Speed,
    Heading,
}

/// A jump found inside one step.
#[derive(Clone, Copy, Debug)]
struct Jump {
    of: Jumping,
    /// Where bisection located it, s.
    t: f64,
    /// The change across the last bisected interval.
    size: f64,
}

/// The jumps of v_r and θ_r of `tr` between its samples `s` (at k·h), by step.
///
/// A step is suspect when its change of v_r differs from a neighbouring step's by more than
/// [`JUMP_TOL`] / 2 (smooth: they differ by ≈ h²·v̈_r), or when θ_r moves away from the
/// trapezoid of ω_r by that much (smooth: ≈ h³·ω̈_r; a jump of ω_r, which Theorem 1 allows,
/// by at most h·|Δω_r|/2). Only suspects are bisected, so smooth references cost no extra
/// samples.
fn jumps(tr: &dyn Trajectory, s: &[crate::reference::RefSample], h: f64) -> Vec<Jump> {
    let mut out = Vec::new();
    let dv: Vec<f64> = s.windows(2).map(|w| w[1].v - w[0].v).collect();
    for (k, w) in s.windows(2).enumerate() {
        let (t0, t1) = (k as f64 * h, (k + 1) as f64 * h);
        let prev = if k > 0 { dv[k - 1] } else { 0.0 };
        let next = dv.get(k + 1).copied().unwrap_or(0.0);
        if (dv[k] - prev).abs() > JUMP_TOL / 2.0 || (dv[k] - next).abs() > JUMP_TOL / 2.0 {
            let (t, size) = bisect(t0, t1, w[0].v, w[1].v, |t| tr.sample(t).v);
            if size.abs() > JUMP_TOL {
                out.push(Jump {
                    of: Jumping::Speed,
                    t,
                    size,
                });
            }
        }
        let defect = w[1].theta - w[0].theta - 0.5 * (w[0].w + w[1].w) * h;
        if defect.abs() > JUMP_TOL / 2.0 {
            let (t, size) = bisect(t0, t1, w[0].theta, w[1].theta, |t| tr.sample(t).theta);
            if size.abs() > JUMP_TOL {
                out.push(Jump {
                    of: Jumping::Heading,
                    t,
                    size,
                });
            }
        }
    }
    out
}

/// Halves [a, b] [`BISECTIONS`] times, keeping the half across which `f` changes more; returns
/// the final interval's midpoint and the change of `f` across it.
fn bisect(mut a: f64, mut b: f64, mut fa: f64, mut fb: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    for _ in 0..BISECTIONS {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        let fm = f(m);
        if (fm - fa).abs() >= (fb - fm).abs() {
            (b, fb) = (m, fm);
        } else {
            (a, fa) = (m, fm);
        }
    }
    (0.5 * (a + b), fb - fa)
}

#[cfg(test)]
mod tests;
