//! The plant's step, one engine for every mode: the in-process run, lockstep and real time all
//! drive [`run`], so they apply the same disturbances, requests, membership policy, clamp and
//! integration by construction. Only the [`Driver`] differs: where the commands come from
//! (computed in this process, or exchanged with agent processes) and the clock (none, or ticks).
//!
//! Step k, at the boundary t_k = k·h (sample and hold, see [`crate::sim`]):
//! 1. [`Driver::before`]: the driver may end the run here (a termination request) or hold it
//!    (lockstep back-pressure);
//! 2. [`StepEngine::disturb`]: the scenario's repositionings of step k;
//! 3. [`Driver::requests`]: the operator's requests, through [`StepEngine::request_reposition`]
//!    and [`StepEngine::apply`];
//! 4. [`StepEngine::open`]: the scenario's leave/join changes of step k, then the step's set in
//!    the formation is announced (its epoch);
//! 5. [`Driver::tick`], [`Driver::observe`] (a physical plant's measured poses, see
//!    [`StepEngine::physical`]) and [`Driver::exchange`]: the controllers answer from the poses
//!    of step k ([`StepView`]);
//! 6. [`StepEngine::settle`]: zero-order hold, stop after misses, rejoin ([`Membership`]), then
//!    the actuator clamp (23);
//! 7. [`Driver::record`]: the settled step ([`Settled`]), to record or publish;
//! 8. [`StepEngine::finish`]: the next step's states, and the exact integration over
//!    [t_k, t_{k+1}) unless k is the last step or the plant is physical.

use crate::kinematics::{Clamped, Command, Pose, Reposition};
use crate::membership::{Change, Event, Membership, State};
use crate::record::StepRow;
use crate::reference::RefSample;
use crate::scenario::{Disturbance, MembershipChange};
use crate::sim::{FleetModel, PlantState};

/// Whether the run goes on after a driver's phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Go on with the step.
    Go,
    /// End the run before this step (a termination request): the step is not recorded.
    Stop,
}

/// How a run of [`run`] ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ended {
    /// Steps recorded.
    pub steps: u64,
    /// The driver stopped it before its last step.
    pub interrupted: bool,
}

/// What the controllers see of step k.
#[derive(Debug)]
pub struct StepView<'a> {
    /// Step index.
    pub k: u64,
    /// t_k = k·h, s.
    pub t: f64,
    /// The membership epoch of the step.
    pub epoch: u64,
    /// Pose of every robot at t_k.
    pub poses: &'a [Pose],
    /// State of every robot in the step.
    pub states: &'a [State],
    /// Which robots are in the formation (the set the law runs over).
    pub active: &'a [bool],
}

/// What the plant made of one robot's answer in a step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Robot {
    /// The command held on [t_k, t_{k+1}), after the policy and the clamp.
    pub applied: Command,
    /// What the clamp cut.
    pub clamped: Clamped,
    /// The robot's state in the step.
    pub state: State,
    /// What the policy changed for the next step.
    pub change: Change,
    /// Stands still by the plant's decision (see [`Membership::halted`]).
    pub halted: bool,
    /// Moved at this boundary (by the scenario or a request).
    pub repositioned: bool,
}

/// A settled step, for [`Driver::record`].
#[derive(Debug)]
pub struct Settled<'a> {
    /// Step index.
    pub k: u64,
    /// t_k, s.
    pub t: f64,
    /// Poses at t_k (before the integration).
    pub poses: &'a [Pose],
    /// Every robot's outcome.
    pub robots: &'a [Robot],
    /// The applied commands, the same as in `robots`.
    pub applied: &'a [Command],
}

impl Settled<'_> {
    /// The record row of the step, with the references `refs` of t_k.
    pub fn row(&self, refs: &[RefSample]) -> StepRow {
        StepRow {
            k: self.k,
            t: self.t,
            poses: self.poses.to_vec(),
            commands: self.applied.to_vec(),
            refs: refs.to_vec(),
        }
    }
}

/// Why a repositioning request is refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// A value is NaN or infinite.
    NonFinite,
    /// The move is beyond the plant's bound.
    OverTheBound {
        /// Distance moved, m.
        dist: f64,
        /// Heading change, rad.
        turn: f64,
    },
}

/// The plant's state across steps: the robots, their membership and the scenario's schedule.
#[derive(Debug)]
pub struct StepEngine<'a> {
    model: &'a FleetModel,
    plant: PlantState,
    members: Membership,
    disturbances: &'a [Disturbance],
    membership: &'a [MembershipChange],
    next_disturbance: usize,
    next_member: usize,
    k: u64,
    integrate: bool,
    log: bool,
    logged_epoch: Option<u64>,
    states: Vec<State>,
    active: Vec<bool>,
    repositioned: Vec<bool>,
    robots: Vec<Robot>,
    applied: Vec<Command>,
}

impl<'a> StepEngine<'a> {
    /// An engine for `model` starting from `plant`, with the scenario's repositionings and
    /// membership changes (each sorted by step) and the robots' `members`.
    pub fn new(
        model: &'a FleetModel,
        plant: PlantState,
        disturbances: &'a [Disturbance],
        membership: &'a [MembershipChange],
        members: Membership,
    ) -> Self {
        let n = model.n();
        Self {
            model,
            plant,
            members,
            disturbances,
            membership,
            next_disturbance: 0,
            next_member: 0,
            k: 0,
            integrate: true,
            log: false,
            logged_epoch: None,
            states: Vec::with_capacity(n),
            active: Vec::with_capacity(n),
            repositioned: vec![false; n],
            robots: vec![Robot::default(); n],
            applied: vec![Command::default(); n],
        }
    }

    /// Logs every membership change and new epoch (the fleet plant's log); off by default, so
    /// that a study's thousands of runs stay quiet.
    pub fn with_log(mut self, on: bool) -> Self {
        self.log = on;
        self
    }

    /// A physical plant (real robots, `formation-ros2 robots`): the robots move themselves, so
    /// the engine never integrates; the driver sets the measured poses in [`Driver::observe`].
    pub fn physical(mut self) -> Self {
        self.integrate = false;
        self
    }

    /// Sets robot `i`'s measured pose (a physical plant's observation).
    pub fn observe(&mut self, i: usize, pose: Pose) {
        self.plant.poses[i] = pose;
    }

    /// The model the engine steps.
    pub fn model(&self) -> &FleetModel {
        self.model
    }

    /// The robots and their clamp counts.
    pub fn plant(&self) -> &PlantState {
        &self.plant
    }

    /// The membership (misses, time out of the formation).
    pub fn members(&self) -> &Membership {
        &self.members
    }

    /// Poses now.
    pub fn poses(&self) -> &[Pose] {
        &self.plant.poses
    }

    /// The plant state at the end of the run.
    pub fn into_plant(self) -> PlantState {
        self.plant
    }

    /// Opens the boundary of step `k`: applies the scenario's repositionings of the step.
    pub fn disturb(&mut self, k: u64) {
        self.k = k;
        self.repositioned.iter_mut().for_each(|r| *r = false);
        while let Some(d) = self.disturbances.get(self.next_disturbance) {
            if d.step > k {
                break;
            }
            if d.step == k {
                self.plant.reposition(d.agent - 1, &d.push);
                self.repositioned[d.agent - 1] = true;
            }
            self.next_disturbance += 1;
        }
    }

    /// Repositions robot `i` (0-based) at this boundary if `r` is finite and moves it no more
    /// than `max` (m, rad) from where it is.
    pub fn request_reposition(
        &mut self,
        i: usize,
        r: &Reposition,
        max: (f64, f64),
    ) -> Result<(), Refusal> {
        if !r.is_finite() {
            return Err(Refusal::NonFinite);
        }
        let now = self.plant.poses[i];
        let after = r.apply(now);
        let dist = (after.x - now.x).hypot(after.y - now.y);
        let turn = (after.theta - now.theta).abs();
        if dist > max.0 || turn > max.1 {
            return Err(Refusal::OverTheBound { dist, turn });
        }
        self.plant.reposition(i, r);
        self.repositioned[i] = true;
        Ok(())
    }

    /// Applies an operator's leave or join of robot `i` (0-based) at this boundary.
    pub fn apply(&mut self, i: usize, event: Event) -> Change {
        let change = self.members.apply(i, event);
        if self.log {
            log_change(self.k, i + 1, event.name(), "operator request", change);
        }
        change
    }

    /// Closes the boundary: applies the scenario's leave/join changes of the step and
    /// announces the set in the formation.
    pub fn open(&mut self) {
        let k = self.k;
        while let Some(c) = self.membership.get(self.next_member) {
            if c.step > k {
                break;
            }
            if c.step == k {
                let change = self.members.apply(c.agent - 1, c.event);
                if self.log {
                    log_change(k, c.agent, c.event.name(), "the scenario", change);
                }
            }
            self.next_member += 1;
        }
        let epoch = self.members.announce();
        if self.log && self.logged_epoch != Some(epoch) {
            log_epoch(k, epoch, &self.members);
            self.logged_epoch = Some(epoch);
        }
        let n = self.model.n();
        self.states.clear();
        self.states.extend((0..n).map(|i| self.members.state(i)));
        self.members.active_into(&mut self.active);
    }

    /// What the controllers see of the step.
    pub fn view(&self) -> StepView<'_> {
        StepView {
            k: self.k,
            t: self.model.t(self.k),
            epoch: self.members.epoch(),
            poses: &self.plant.poses,
            states: &self.states,
            active: &self.active,
        }
    }

    /// Settles every robot's command from its controller's answer (`None`: none by the
    /// deadline): the membership policy, then the actuator clamp (23).
    pub fn settle(&mut self, answers: &[Option<Command>]) {
        for (i, answer) in answers.iter().enumerate() {
            let state = self.members.state(i);
            let (cmd, change) = self.members.settle(i, *answer);
            let (applied, clamped) = self.plant.clamp_one(i, cmd, &self.model.limits);
            self.applied[i] = applied;
            self.robots[i] = Robot {
                applied,
                clamped,
                state,
                change,
                halted: self.members.halted(i),
                repositioned: self.repositioned[i],
            };
        }
    }

    /// The settled step.
    pub fn settled(&self) -> Settled<'_> {
        Settled {
            k: self.k,
            t: self.model.t(self.k),
            poses: &self.plant.poses,
            robots: &self.robots,
            applied: &self.applied,
        }
    }

    /// Ends the step: every robot moves to its next state, and unless `last` (or the plant is
    /// physical), the plant integrates exactly over one period with the applied commands held.
    pub fn finish(&mut self, last: bool) {
        self.members.end_step();
        if self.integrate && !last {
            self.plant.integrate(&self.applied, self.model.h);
        }
    }
}

/// Where a step's commands come from and where it goes: the only part of a run that differs
/// between the in-process run, lockstep and real time.
pub trait Driver {
    /// What the transport can fail with.
    type Error;

    /// Before step `k`'s boundary: [`Flow::Stop`] ends the run here.
    fn before(&mut self, _k: u64) -> Result<Flow, Self::Error> {
        Ok(Flow::Go)
    }

    /// The requests that arrived for this boundary, applied through `engine`.
    fn requests(&mut self, _engine: &mut StepEngine<'_>) -> Result<(), Self::Error> {
        Ok(())
    }

    /// Waits for step `k`'s tick; [`Flow::Stop`] if interrupted.
    fn tick(&mut self, _k: u64) -> Result<Flow, Self::Error> {
        Ok(Flow::Go)
    }

    /// A physical plant's measured poses of the step, set through
    /// [`StepEngine::observe`] after the tick.
    fn observe(&mut self, _engine: &mut StepEngine<'_>) -> Result<(), Self::Error> {
        Ok(())
    }

    /// Every controller's answer to `step` into `answers` (`None`: no answer by the
    /// deadline); [`Flow::Stop`] if interrupted.
    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> Result<Flow, Self::Error>;

    /// The settled step.
    fn record(&mut self, step: &Settled<'_>) -> Result<(), Self::Error>;
}

/// Runs steps 0..=`steps` of `engine`, driven by `driver`.
pub fn run<D: Driver>(
    engine: &mut StepEngine<'_>,
    driver: &mut D,
    steps: u64,
) -> Result<Ended, D::Error> {
    let mut answers = vec![None; engine.model.n()];
    let ended = |steps, interrupted| Ended { steps, interrupted };
    for k in 0..=steps {
        if driver.before(k)? == Flow::Stop {
            return Ok(ended(k, true));
        }
        engine.disturb(k);
        driver.requests(engine)?;
        engine.open();
        if driver.tick(k)? == Flow::Stop {
            return Ok(ended(k, true));
        }
        driver.observe(engine)?;
        if driver.exchange(&engine.view(), &mut answers)? == Flow::Stop {
            return Ok(ended(k, true));
        }
        engine.settle(&answers);
        driver.record(&engine.settled())?;
        engine.finish(k == steps);
    }
    Ok(ended(steps + 1, false))
}

/// Logs what a leave or join request of `who` did to robot `agent` (1-based) at step `k`.
fn log_change(k: u64, agent: usize, event: &str, who: &str, change: Change) {
    match change {
        Change::Left => tracing::info!("step {k}: robot {agent} leaves the formation ({who})"),
        Change::Joined => tracing::info!("step {k}: robot {agent} joins the formation ({who})"),
        _ => tracing::info!(
            "step {k}: {event} of robot {agent} ({who}) changes nothing: it is {}",
            "already in that state or waits for its controller"
        ),
    }
}

fn log_epoch(k: u64, epoch: u64, members: &Membership) {
    let ids: Vec<String> = (0..members.n())
        .filter(|&i| members.state(i).in_formation())
        .map(|i| (i + 1).to_string())
        .collect();
    tracing::info!(
        "step {k}: membership epoch {epoch}: robots in the formation: {}",
        if ids.is_empty() {
            "none".to_owned()
        } else {
            ids.join(", ")
        }
    );
}

#[cfg(test)]
mod tests;
