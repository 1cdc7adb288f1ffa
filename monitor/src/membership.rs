//! `leave` / `join`: an operator parks a robot of a running fleet (it leaves the formation and
//! stands still) or takes it back, at the plant's next step boundary.
//!
//! The request travels on the perturb service (kind 2 = leave, 3 = join); the plant announces
//! the new set with the next step's poses (epoch + 1), and its telemetry confirms it.

use crate::error::MonitorError;
use crate::perturb::{parse_agent, send_and_confirm, wire_id, Target};
use formation::membership::{state_of_flags, Event, State};
use formation::msg::PerturbMsg;
use std::fmt;

/// What the plant reported after the request.
#[derive(Debug, Clone, PartialEq)]
pub struct Done {
    /// Run name.
    pub run: String,
    /// Robot id, 1-based.
    pub agent: i64,
    /// The request.
    pub event: Event,
    /// Step whose poses first showed the new state.
    pub k: u64,
    /// Its simulated time [s].
    pub t: f64,
}

impl fmt::Display for Done {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.event {
            Event::Leave => "left the formation (parked, commanded 0)",
            Event::Join => "is in the formation again",
        };
        write!(
            f,
            "fleet {:?}: robot {} {what} from step {} (t = {:.3} s)",
            self.run, self.agent, self.k, self.t
        )
    }
}

/// Sends `event` for robot `agent` (the text of `--agent`) and waits until the plant's
/// telemetry shows it: left for `leave`, in the formation for `join`. A `join` of a robot
/// the plant stopped (its controller is missing) is not confirmed until its controller is back.
pub fn run(agent: &str, event: Event, target: &Target) -> Result<Done, MonitorError> {
    let agent = parse_agent(agent)?;
    let message = |n| {
        let id = wire_id(agent, n)?;
        Ok(match event {
            Event::Leave => PerturbMsg::leave(id),
            Event::Join => PerturbMsg::join(id),
        })
    };
    let (done, what): (fn(State) -> bool, &str) = match event {
        Event::Leave => (|s| s == State::Left, "left the formation"),
        Event::Join => (
            |s| s.in_formation(),
            "back in the formation (a stopped robot joins only when its controller answers)",
        ),
    };
    let c = send_and_confirm(
        target,
        agent,
        message,
        |r| done(state_of_flags(r.flags)),
        what,
    )?;
    Ok(Done {
        run: c.run,
        agent,
        event,
        k: c.k,
        t: c.t,
    })
}
