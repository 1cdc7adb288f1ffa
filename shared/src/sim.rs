//! The fleet's model (references, gains, limits: the controllers' side), the plant's state, and
//! the in-process run: the [`crate::engine`] driven by controllers that answer in this process,
//! the same engine the fleet plant drives, so a lockstep run reproduces it bit for bit.
//!
//! Timing is sample and hold, like a digital controller: at t_k = k·h the plant first applies
//! the disturbances scheduled at t_k, then every controller reads all poses at t_k and computes
//! its command, held constant on [t_k, t_{k+1}); the plant clamps and integrates exactly.

use crate::control::{self, FleetErrors, Gains};
use crate::engine::{self, Flow, Settled, StepEngine, StepView};
use crate::kinematics::{clamp, step_exact, Clamped, Command, Limits, Pose, Reposition};
use crate::membership::{Membership, State};
use crate::record::StepRow;
use crate::reference::{RefSample, Trajectory};
use crate::scenario::{Disturbance, MembershipChange, Scenario, ScenarioError};

/// The controllers' side: references, gains and limits of every agent.
#[derive(Debug)]
pub struct FleetModel {
    /// Reference of agent i (id i+1).
    pub trajectories: Vec<Box<dyn Trajectory>>,
    /// Design parameters of (24)-(26).
    pub gains: Gains,
    /// Actuator limits (23).
    pub limits: Limits,
    /// Control period h, s.
    pub h: f64,
}

impl FleetModel {
    /// The model of a scenario, and the plant state at t = 0.
    pub fn from_scenario(s: &Scenario) -> Result<(Self, PlantState), ScenarioError> {
        let trajectories = s.trajectories()?;
        let poses = s.initial_poses(&trajectories);
        Ok((
            Self {
                trajectories,
                gains: s.gains,
                limits: s.limits,
                h: s.h,
            },
            PlantState::new(poses),
        ))
    }

    /// Number of agents.
    pub fn n(&self) -> usize {
        self.trajectories.len()
    }

    /// t_k = k·h; computed from k (never accumulated) so every process agrees on it.
    pub fn t(&self, k: u64) -> f64 {
        k as f64 * self.h
    }

    /// q_r,j(t_k): the position of agent j's reference at step k, the one value every
    /// process uses for its peers (bit for bit the x, y of [`Trajectory::sample`], tested).
    ///
    /// [`Trajectory::sample`]: crate::reference::Trajectory::sample
    pub fn reference_position(&self, j: usize, k: u64) -> [f64; 2] {
        self.trajectories[j].position(self.t(k))
    }

    /// References of every agent at t_k, into `out` (reused to keep the loop allocation-free).
    pub fn references_into(&self, k: u64, out: &mut Vec<RefSample>) {
        let t = self.t(k);
        out.clear();
        out.extend(self.trajectories.iter().map(|tr| tr.sample(t)));
    }

    /// References of every agent at t_k.
    pub fn references(&self, k: u64) -> Vec<RefSample> {
        let mut v = Vec::with_capacity(self.n());
        self.references_into(k, &mut v);
        v
    }

    /// The commands (24) of every agent: the in-process fleet step, O(n).
    pub fn commands(&self, poses: &[Pose], refs: &[RefSample]) -> Vec<Command> {
        control::commands(poses, refs, &self.gains, &self.limits)
    }
}

/// Steps of peer reference positions an agent computes at once (see [`PeerPositions`]).
pub const PEER_BLOCK: usize = 16;

/// The reference positions q_r,j(t_k) of every agent, computed [`PEER_BLOCK`] steps at a
/// time: all an agent needs of its peers' references (e_j in (25), (26)).
///
/// Computing them step by step cost an agent process ≈ 3 µs per step at n = 64, most of it
/// the first touch of n trajectory objects that the other processes of the fleet had pushed
/// out of the cache since its last step. A block evaluates each trajectory for many steps
/// while it is hot; a step then reads one row of n positions. Each value is
/// [`Trajectory::position`] at t_k = [`FleetModel::t`], bit for bit the x, y of
/// [`Trajectory::sample`] (tested), so the command equals the in-process one.
///
/// Blocks start at steps ≡ `stagger` (mod [`PEER_BLOCK`]): agents given different staggers
/// refill on different steps, so no step pays every agent's refill at once.
///
/// [`Trajectory::position`]: crate::reference::Trajectory::position
/// [`Trajectory::sample`]: crate::reference::Trajectory::sample
#[derive(Clone, Debug)]
pub struct PeerPositions {
    /// First step of the block, once one is computed.
    start: Option<u64>,
    stagger: u64,
    /// Row s (step start + s) holds agent j's position at index s·n + j.
    table: Vec<[f64; 2]>,
}

impl PeerPositions {
    /// An empty table; the first [`Self::at`] computes a block.
    pub fn new(stagger: usize) -> Self {
        Self {
            start: None,
            stagger: (stagger % PEER_BLOCK) as u64,
            table: Vec::new(),
        }
    }

    /// q_r,j(t_k) of every agent j of `model`, index = agent.
    pub fn at(&mut self, model: &FleetModel, k: u64) -> &[[f64; 2]] {
        let n = model.n();
        let block = PEER_BLOCK as u64;
        let start = match self.start {
            Some(s) if (s..s + block).contains(&k) => s,
            _ => {
                let s = k.saturating_sub((k + block - self.stagger) % block);
                self.fill(model, s);
                s
            }
        };
        let row = (k - start) as usize * n;
        &self.table[row..row + n]
    }

    fn fill(&mut self, model: &FleetModel, start: u64) {
        let n = model.n();
        self.table.clear();
        self.table.resize(PEER_BLOCK * n, [0.0, 0.0]);
        for j in 0..n {
            for s in 0..PEER_BLOCK {
                self.table[s * n + j] = model.reference_position(j, start + s as u64);
            }
        }
        self.start = Some(start);
    }
}

/// One agent's controller: the command (24) of agent `i` from the poses of the whole fleet,
/// what a `formation-agent` process computes each step. Keeps its buffers: no allocation per
/// step once it has seen a step.
#[derive(Clone, Debug)]
pub struct AgentController {
    i: usize,
    peers: PeerPositions,
    errors: FleetErrors,
}

impl AgentController {
    /// The controller of agent `i` (0-based) of a fleet of `n`.
    pub fn new(i: usize, n: usize) -> Self {
        Self {
            i,
            peers: PeerPositions::new(i),
            errors: FleetErrors {
                e: Vec::with_capacity(n),
                active: Vec::with_capacity(n),
                ..FleetErrors::default()
            },
        }
    }

    /// The command (24) of this agent at step `k` over the active set: `fleet` gives every
    /// agent's pose and whether it is in the formation (sums (25), (26)), in agent order,
    /// one per agent of `model`. 0 if this agent is not in the set. Bit for bit the
    /// in-process command ([`control::commands_over_into`]): its own reference in full, its
    /// peers' positions from [`PeerPositions`], the errors by [`FleetErrors::update_from`].
    pub fn command(
        &mut self,
        model: &FleetModel,
        k: u64,
        fleet: impl IntoIterator<Item = (Pose, bool)>,
    ) -> Command {
        let peers = self.peers.at(model, k);
        law(self.i, model, k, fleet, peers, &mut self.errors)
    }

    /// [`Self::command`] with the peers' positions of step `k` given, one per agent: the
    /// plant's [`FleetModel::reference_position`] rows that a fleet's agents read from the
    /// step gate instead of computing them (the same bits, so the same command).
    pub fn command_given(
        &mut self,
        model: &FleetModel,
        k: u64,
        fleet: impl IntoIterator<Item = (Pose, bool)>,
        peers: &[[f64; 2]],
    ) -> Command {
        assert_eq!(peers.len(), model.n(), "one position per agent");
        law(self.i, model, k, fleet, peers, &mut self.errors)
    }
}

/// The command (24) of agent `i` at step `k` from the fleet's poses and the peers' reference
/// positions `peers` (agent i's own comes from its full reference sample).
fn law(
    i: usize,
    model: &FleetModel,
    k: u64,
    fleet: impl IntoIterator<Item = (Pose, bool)>,
    peers: &[[f64; 2]],
    errors: &mut FleetErrors,
) -> Command {
    let own = model.trajectories[i].sample(model.t(k));
    let mut pose = Pose::default();
    errors.update_from(
        fleet
            .into_iter()
            .zip(peers)
            .enumerate()
            .map(|(j, ((p, a), q))| {
                let q = if j == i {
                    pose = p;
                    [own.x, own.y]
                } else {
                    *q
                };
                (control::law::error(&p, q), a)
            }),
        &model.gains,
    );
    assert_eq!(errors.n(), model.n(), "one pose per agent");
    control::command(i, &pose, &own, errors, &model.gains, &model.limits)
}

/// The plant's side: the robots' poses and the actuator-clamp counters.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantState {
    /// Pose of agent i (id i+1).
    pub poses: Vec<Pose>,
    /// How often each robot's v was clamped.
    pub clamps_v: Vec<u64>,
    /// How often each robot's ω was clamped.
    pub clamps_w: Vec<u64>,
}

impl PlantState {
    /// A plant with robots at `poses` and no clamp counted yet.
    pub fn new(poses: Vec<Pose>) -> Self {
        let n = poses.len();
        Self {
            poses,
            clamps_v: vec![0; n],
            clamps_w: vec![0; n],
        }
    }

    /// Repositions robot `i` (0-based), like a hand moving it.
    pub fn reposition(&mut self, i: usize, r: &Reposition) {
        self.poses[i] = r.apply(self.poses[i]);
    }

    /// Actuator saturation of every command, counting each clamp.
    pub fn clamp(&mut self, raw: &[Command], limits: &Limits) -> Vec<Command> {
        raw.iter()
            .enumerate()
            .map(|(i, c)| self.clamp_one(i, *c, limits).0)
            .collect()
    }

    /// Actuator saturation of robot `i`'s command, counted; also says what was clamped (the
    /// fleet plant reports it per robot in its telemetry).
    pub fn clamp_one(&mut self, i: usize, raw: Command, limits: &Limits) -> (Command, Clamped) {
        let (out, hit) = clamp(raw, limits);
        self.clamps_v[i] += u64::from(hit.v);
        self.clamps_w[i] += u64::from(hit.w);
        (out, hit)
    }

    /// Integrates every robot exactly over one period with its (clamped) command held.
    pub fn integrate(&mut self, applied: &[Command], h: f64) {
        for (p, c) in self.poses.iter_mut().zip(applied) {
            *p = step_exact(*p, *c, h);
        }
    }

    /// Total clamps of v and ω over the fleet.
    pub fn total_clamps(&self) -> u64 {
        self.clamps_v.iter().sum::<u64>() + self.clamps_w.iter().sum::<u64>()
    }
}

/// Runs steps 0..=`steps` in this process, handing every recorded row to `sink`.
///
/// `disturbances` must be sorted by step. Returns the final plant state (with clamp counts).
pub fn run_in_process(
    model: &FleetModel,
    plant: PlantState,
    disturbances: &[Disturbance],
    steps: u64,
    mut sink: impl FnMut(StepRow),
) -> PlantState {
    run_in_process_raw(model, plant, disturbances, steps, |row, _| sink(row))
}

/// [`run_in_process`] that also hands `sink` the raw commands (24) of the step, before the
/// clamp: what a study compares with ω_max.
pub fn run_in_process_raw(
    model: &FleetModel,
    plant: PlantState,
    disturbances: &[Disturbance],
    steps: u64,
    mut sink: impl FnMut(StepRow, &[Command]),
) -> PlantState {
    run_in_process_members(model, plant, disturbances, &[], steps, |row, raw, _| {
        sink(row, raw)
    })
}

/// [`run_in_process_raw`] with the scenario's membership changes (sorted by step), applied at
/// the step boundary exactly as the fleet plant applies them; `sink` also gets every robot's
/// state in the step.
pub fn run_in_process_members(
    model: &FleetModel,
    plant: PlantState,
    disturbances: &[Disturbance],
    membership: &[MembershipChange],
    steps: u64,
    sink: impl FnMut(StepRow, &[Command], &[State]),
) -> PlantState {
    // Every controller answers in process, so no robot is ever held or stopped.
    let members = Membership::new(model.n(), u32::MAX);
    let mut engine = StepEngine::new(model, plant, disturbances, membership, members);
    let mut driver = InProcess::new(model, sink);
    let Ok(_) = engine::run(&mut engine, &mut driver, steps);
    engine.into_plant()
}

/// Every controller of the fleet, in this process: the references of the step and the
/// commands (24) computed from them, in buffers kept across steps.
#[derive(Debug, Default)]
pub struct Controllers {
    /// References of every agent at the step's t_k.
    pub refs: Vec<RefSample>,
    /// The commands (24) of the step, before the plant's clamp.
    pub raw: Vec<Command>,
    errors: FleetErrors,
}

impl Controllers {
    /// The references of every agent at t_k, into [`Self::refs`].
    pub fn references(&mut self, model: &FleetModel, k: u64) {
        model.references_into(k, &mut self.refs);
    }

    /// The commands (24) of every agent for `step` over its active set, from [`Self::refs`],
    /// into [`Self::raw`] and as every controller's answer.
    pub fn answer(
        &mut self,
        model: &FleetModel,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) {
        control::commands_over_into(
            step.poses,
            &self.refs,
            &model.gains,
            &model.limits,
            step.active,
            &mut self.errors,
            &mut self.raw,
        );
        for (a, c) in answers.iter_mut().zip(&self.raw) {
            *a = Some(*c);
        }
    }
}

/// The [`engine::Driver`] of the in-process run: every controller computes its command (24)
/// in this process, with no clock; each settled step becomes a row for `sink`.
struct InProcess<'m, S> {
    model: &'m FleetModel,
    sink: S,
    controllers: Controllers,
    states: Vec<State>,
}

impl<'m, S: FnMut(StepRow, &[Command], &[State])> InProcess<'m, S> {
    fn new(model: &'m FleetModel, sink: S) -> Self {
        Self {
            model,
            sink,
            controllers: Controllers::default(),
            states: Vec::with_capacity(model.n()),
        }
    }
}

impl<S: FnMut(StepRow, &[Command], &[State])> engine::Driver for InProcess<'_, S> {
    type Error = std::convert::Infallible;

    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> Result<Flow, Self::Error> {
        self.controllers.references(self.model, step.k);
        self.controllers.answer(self.model, step, answers);
        self.states.clear();
        self.states.extend_from_slice(step.states);
        Ok(Flow::Go)
    }

    fn record(&mut self, step: &Settled<'_>) -> Result<(), Self::Error> {
        let c = &self.controllers;
        (self.sink)(step.row(&c.refs), &c.raw, &self.states);
        Ok(())
    }
}
