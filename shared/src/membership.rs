//! Who is in the formation: each robot's state as the plant sees it, and the fleet's
//! membership epoch.
//!
//! The plant owns this and announces it with every step's poses, so every agent evaluates
//! (24)-(26) over the same active set in the same step (see [`crate::control::commands_over`]).
//! Every change happens at a step boundary: operator and scripted events before step k's poses
//! are published ([`Membership::apply`]), the plant's verdict on late controllers after step
//! k's commands are collected ([`Membership::settle`]), taking effect in step k + 1
//! ([`Membership::end_step`]). The epoch grows by one whenever the set of robots in the
//! formation differs from the one announced last, so one step's poses name one set.

use serde::{Deserialize, Serialize};

use crate::kinematics::Command;

/// One robot's membership state; the `u32` is its wire value in the poses entry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum State {
    /// Its controller answers; it is in the formation.
    #[default]
    Active = 0,
    /// Its controller missed the last deadline(s); the robot keeps its last command
    /// (zero-order hold) and stays in the formation.
    Held = 1,
    /// Its controller missed too many deadlines in a row (or never came): the robot stands
    /// still and is out of the formation until its controller answers again.
    Stopped = 2,
    /// Parked by an operator or the scenario (`leave`): stands still, out of the formation,
    /// until a `join`.
    Left = 3,
}

impl State {
    /// Whether the robot counts in the sums of (25), (26): a held robot still moves with its
    /// last command, so the others keep the formation with it.
    #[inline]
    pub fn in_formation(self) -> bool {
        matches!(self, State::Active | State::Held)
    }

    /// The state of a wire value, `None` for an unknown one.
    #[inline]
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            0 => Some(State::Active),
            1 => Some(State::Held),
            2 => Some(State::Stopped),
            3 => Some(State::Left),
            _ => None,
        }
    }

    /// Lower-case name, as in logs and docs.
    pub fn name(self) -> &'static str {
        match self {
            State::Active => "active",
            State::Held => "held",
            State::Stopped => "stopped",
            State::Left => "left",
        }
    }
}

/// An operator's or the scenario's request about one robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    /// Park the robot: out of the formation, commanded 0.
    Leave,
    /// Take a parked robot back into the formation.
    Join,
}

impl Event {
    /// Lower-case name, as in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Event::Leave => "leave",
            Event::Join => "join",
        }
    }
}

/// What [`Membership::settle`] or [`Membership::apply`] changed, for the log.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Change {
    /// Nothing worth a log line.
    #[default]
    None,
    /// Stopped in this step after too many consecutive misses; out from the next step.
    Stopped,
    /// A stopped robot's controller answered: it rejoins in the next step.
    Back,
    /// Left the formation (operator or scenario).
    Left,
    /// Joined the formation (operator or scenario).
    Joined,
    /// The request changed nothing (e.g. `join` of a robot that is not parked).
    Ignored,
}

#[derive(Clone, Debug, Default)]
struct Robot {
    now: State,
    next: State,
    last: Command,
    consecutive_misses: u32,
    misses: u64,
    steps_out: u64,
}

/// The fleet's membership: every robot's state and the epoch.
#[derive(Clone, Debug)]
pub struct Membership {
    robots: Vec<Robot>,
    stop_after: u32,
    epoch: u64,
    announced: Vec<bool>,
}

impl Membership {
    /// `n` active robots, stopped after more than `stop_after` consecutive misses; epoch 0.
    pub fn new(n: usize, stop_after: u32) -> Self {
        Self {
            robots: vec![Robot::default(); n],
            stop_after,
            epoch: 0,
            announced: vec![true; n],
        }
    }

    /// Starts robot `i` (0-based) stopped: its controller is not there yet; it joins when
    /// its controller answers (`--start-without`).
    pub fn start_without(&mut self, i: usize) {
        let r = &mut self.robots[i];
        r.now = State::Stopped;
        r.next = State::Stopped;
        self.announced[i] = false;
    }

    /// Number of robots.
    pub fn n(&self) -> usize {
        self.robots.len()
    }

    /// State of robot `i` in the current step.
    pub fn state(&self, i: usize) -> State {
        self.robots[i].now
    }

    /// The epoch of the current step.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Which robots are in the formation in the current step, into `out`.
    pub fn active_into(&self, out: &mut Vec<bool>) {
        out.clear();
        out.extend(self.robots.iter().map(|r| r.now.in_formation()));
    }

    /// Deadline misses of robot `i` over the run (not counted while it is parked).
    pub fn misses(&self, i: usize) -> u64 {
        self.robots[i].misses
    }

    /// Steps robot `i` spent out of the formation (stopped or left) so far.
    pub fn steps_out(&self, i: usize) -> u64 {
        self.robots[i].steps_out
    }

    /// Applies `event` to robot `i` at the boundary before the current step's poses.
    pub fn apply(&mut self, i: usize, event: Event) -> Change {
        let r = &mut self.robots[i];
        let change = match (event, r.now) {
            (Event::Leave, State::Left) | (Event::Join, State::Active | State::Held) => {
                Change::Ignored
            }
            // A stopped robot rejoins by its controller answering, not by a request.
            (Event::Join, State::Stopped) => Change::Ignored,
            (Event::Leave, _) => {
                r.now = State::Left;
                Change::Left
            }
            (Event::Join, State::Left) => {
                r.now = State::Active;
                r.consecutive_misses = 0;
                Change::Joined
            }
        };
        r.next = r.now;
        change
    }

    /// Announces the current step: bumps the epoch if the set in the formation differs from
    /// the one announced last. Call once per step, after [`Self::apply`], before publishing.
    pub fn announce(&mut self) -> u64 {
        let changed = self
            .robots
            .iter()
            .zip(&self.announced)
            .any(|(r, &a)| r.now.in_formation() != a);
        if changed {
            self.epoch += 1;
            for (a, r) in self.announced.iter_mut().zip(&self.robots) {
                *a = r.now.in_formation();
            }
        }
        self.epoch
    }

    /// The command robot `i` gets in the current step given its controller's answer `cmd`
    /// (`None`: missed the deadline), and its state for the next step.
    ///
    /// In the formation: `cmd`, else its last command (zero-order hold) up to `stop_after`
    /// misses in a row, then 0 and stopped from the next step. Out of the formation: 0; a
    /// stopped robot whose controller answers is active from the next step.
    pub fn settle(&mut self, i: usize, cmd: Option<Command>) -> (Command, Change) {
        let stop_after = self.stop_after;
        let r = &mut self.robots[i];
        match (r.now, cmd) {
            (State::Left, _) => {
                r.next = State::Left;
                (Command::default(), Change::None)
            }
            (State::Stopped, Some(_)) => {
                r.consecutive_misses = 0;
                r.last = Command::default();
                r.next = State::Active;
                (Command::default(), Change::Back)
            }
            (State::Stopped, None) => {
                r.misses += 1;
                r.consecutive_misses = r.consecutive_misses.saturating_add(1);
                r.next = State::Stopped;
                (Command::default(), Change::None)
            }
            (State::Active | State::Held, Some(c)) => {
                r.consecutive_misses = 0;
                r.last = c;
                r.next = State::Active;
                (c, Change::None)
            }
            (State::Active | State::Held, None) => {
                r.misses += 1;
                r.consecutive_misses = r.consecutive_misses.saturating_add(1);
                if r.consecutive_misses > stop_after {
                    r.next = State::Stopped;
                    (Command::default(), Change::Stopped)
                } else {
                    r.next = State::Held;
                    (r.last, Change::None)
                }
            }
        }
    }

    /// Whether robot `i` stands still by the plant's decision in the current step: stopped,
    /// or stopped by the miss of this step (valid after [`Self::settle`]).
    pub fn halted(&self, i: usize) -> bool {
        let r = &self.robots[i];
        r.now == State::Stopped || (r.now != State::Left && r.next == State::Stopped)
    }

    /// Closes the current step: counts the steps out of the formation and moves every robot
    /// to the state [`Self::settle`] decided for the next step.
    pub fn end_step(&mut self) {
        for r in &mut self.robots {
            if !r.now.in_formation() {
                r.steps_out += 1;
            }
            r.now = r.next;
        }
    }
}

/// The telemetry flags ([`crate::msg::StepRobotEntry::flags`]) that carry `state`.
#[cfg(feature = "ipc")]
pub fn flags_of(state: State) -> u32 {
    use crate::msg::{FLAG_HELD, FLAG_LEFT, FLAG_OUT};
    match state {
        State::Active => 0,
        State::Held => FLAG_HELD,
        State::Stopped => FLAG_OUT,
        State::Left => FLAG_LEFT | FLAG_OUT,
    }
}

/// The state [`flags_of`] encoded in telemetry flags.
#[cfg(feature = "ipc")]
pub fn state_of_flags(flags: u32) -> State {
    use crate::msg::{FLAG_HELD, FLAG_LEFT, FLAG_OUT};
    if flags & FLAG_LEFT != 0 {
        State::Left
    } else if flags & FLAG_OUT != 0 {
        State::Stopped
    } else if flags & FLAG_HELD != 0 {
        State::Held
    } else {
        State::Active
    }
}

/// The run.csv columns of the robots' states: `state_1..state_n`.
pub fn state_column_names(n: usize) -> Vec<String> {
    (1..=n).map(|i| format!("state_{i}")).collect()
}

/// Accumulates each robot's steps out of the formation from the recorded states.
#[derive(Clone, Debug, Default)]
pub struct TimeOut {
    steps: Vec<u64>,
}

impl TimeOut {
    /// No step counted yet for `n` robots.
    pub fn new(n: usize) -> Self {
        Self { steps: vec![0; n] }
    }

    /// Counts one step with robot states `states`.
    pub fn add(&mut self, states: impl IntoIterator<Item = State>) {
        for (c, s) in self.steps.iter_mut().zip(states) {
            *c += u64::from(!s.in_formation());
        }
    }

    /// Seconds out of the formation per robot, at control period `h`.
    pub fn seconds(&self, h: f64) -> Vec<f64> {
        self.steps.iter().map(|&k| k as f64 * h).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(m: &mut Membership, cmds: &[Option<Command>]) -> Vec<(Command, Change)> {
        let out = (0..m.n()).map(|i| m.settle(i, cmds[i])).collect();
        m.end_step();
        m.announce();
        out
    }

    #[test]
    fn a_silent_controller_is_held_then_stopped_then_rejoins_one_step_after_it_answers() {
        let c = Command::new(0.1, 0.2);
        let mut m = Membership::new(2, 2);
        assert_eq!(m.announce(), 0);
        assert_eq!(step(&mut m, &[Some(c), Some(c)])[0], (c, Change::None));
        assert_eq!(step(&mut m, &[None, Some(c)])[0], (c, Change::None));
        assert_eq!(m.state(0), State::Held);
        assert_eq!(m.epoch(), 0, "a held robot stays in the formation");
        assert_eq!(step(&mut m, &[None, Some(c)])[0], (c, Change::None));
        assert_eq!(
            step(&mut m, &[None, Some(c)])[0],
            (Command::default(), Change::Stopped)
        );
        assert_eq!(m.state(0), State::Stopped);
        assert_eq!(m.epoch(), 1, "the next step announces the smaller set");
        let mut a = Vec::new();
        m.active_into(&mut a);
        assert_eq!(a, [false, true]);
        assert_eq!(
            step(&mut m, &[None, Some(c)])[0],
            (Command::default(), Change::None)
        );
        assert_eq!(m.steps_out(0), 1);
        // Back: its command of this step was computed outside the set and is not applied.
        assert_eq!(
            step(&mut m, &[Some(c), Some(c)])[0],
            (Command::default(), Change::Back)
        );
        assert_eq!(m.state(0), State::Active);
        assert_eq!(m.epoch(), 2);
        assert_eq!(m.misses(0), 4);
        assert_eq!(m.steps_out(0), 2);
        assert_eq!(step(&mut m, &[Some(c), Some(c)])[0], (c, Change::None));
    }

    #[test]
    fn leave_and_join_take_effect_in_the_step_they_are_applied_and_bump_the_epoch_once() {
        let c = Command::new(0.05, 0.0);
        let mut m = Membership::new(3, 10);
        m.announce();
        assert_eq!(m.apply(1, Event::Leave), Change::Left);
        assert_eq!(m.apply(1, Event::Leave), Change::Ignored);
        assert_eq!(m.announce(), 1);
        assert_eq!(m.announce(), 1, "one bump per change of the set");
        let r = step(&mut m, &[Some(c), Some(c), Some(c)]);
        assert_eq!(r[1], (Command::default(), Change::None));
        assert_eq!(r[0].0, c);
        // A parked robot's silence is no miss.
        step(&mut m, &[Some(c), None, Some(c)]);
        assert_eq!(m.misses(1), 0);
        assert_eq!(m.state(1), State::Left);
        assert_eq!(m.apply(1, Event::Join), Change::Joined);
        assert_eq!(m.apply(1, Event::Join), Change::Ignored);
        assert_eq!(m.announce(), 2);
        assert_eq!(step(&mut m, &[Some(c), Some(c), Some(c)])[1].0, c);
        assert_eq!(m.steps_out(1), 2);
    }

    #[test]
    fn leave_then_join_at_one_boundary_leaves_the_epoch_alone() {
        let mut m = Membership::new(2, 10);
        m.announce();
        m.apply(0, Event::Leave);
        m.apply(0, Event::Join);
        assert_eq!(m.announce(), 0);
    }

    #[test]
    fn a_robot_started_without_its_controller_joins_when_it_answers_and_join_does_not_force_it() {
        let c = Command::new(0.05, 0.0);
        let mut m = Membership::new(2, 10);
        m.start_without(1);
        assert_eq!(m.announce(), 0, "epoch 0 already names the smaller set");
        assert_eq!(m.apply(1, Event::Join), Change::Ignored);
        assert!(m.halted(1));
        step(&mut m, &[Some(c), None]);
        assert_eq!(m.state(1), State::Stopped);
        assert_eq!(step(&mut m, &[Some(c), Some(c)])[1].1, Change::Back);
        assert_eq!(m.state(1), State::Active);
        assert_eq!(m.epoch(), 1);
    }

    #[test]
    fn a_parked_robot_can_be_parked_while_stopped_and_a_stopped_one_halts() {
        let mut m = Membership::new(1, 0);
        m.announce();
        assert_eq!(m.settle(0, None), (Command::default(), Change::Stopped));
        assert!(m.halted(0));
        m.end_step();
        assert_eq!(m.apply(0, Event::Leave), Change::Left);
        assert!(!m.halted(0));
        assert_eq!(
            m.settle(0, Some(Command::new(0.1, 0.0))).0,
            Command::default()
        );
    }

    #[test]
    #[cfg(feature = "ipc")]
    fn telemetry_flags_carry_the_state_and_time_out_counts_stopped_and_left() {
        let all = [State::Active, State::Held, State::Stopped, State::Left];
        for s in all {
            assert_eq!(state_of_flags(flags_of(s) | crate::msg::FLAG_CLAMPED_V), s);
        }
        let mut t = TimeOut::new(4);
        t.add(all);
        t.add(all);
        assert_eq!(t.seconds(0.5), [0.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn wire_values_round_trip() {
        for s in [State::Active, State::Held, State::Stopped, State::Left] {
            assert_eq!(State::from_wire(s as u32), Some(s));
        }
        assert_eq!(State::from_wire(4), None);
    }
}
