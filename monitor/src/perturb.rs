//! `perturb`: reposition one robot of a running fleet at its next step, like a hand moving it.
//!
//! Every value is checked before anything is sent; the robot id against the fleet's n, which
//! is read from a live poses sample, so the scenario file is not needed. The plant's reply
//! (`perturb_reply`) says whether it applied the request, at which step, or why not.

use crate::error::MonitorError;
use crate::fleet;
use formation::ipc::{FleetSpec, IpcError, MonitorPorts, PerturbClient};
use formation::msg::{monotonic_ns, PerturbMsg, PerturbReply, PerturbStatus, StepRobotEntry};
use std::fmt;
use std::time::{Duration, Instant};

/// How the robot is moved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Displacement {
    /// pose += (dx [m], dy [m], dθ [rad]).
    By([f64; 3]),
    /// pose = (x [m], y [m], θ [rad]).
    To([f64; 3]),
}

/// A checked request, not yet matched against the fleet's size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// Robot id as in the scenario, 1-based; may still be out of the fleet's range.
    pub agent: i64,
    /// The move.
    pub how: Displacement,
}

/// Parses `--agent`: an integer (its range is checked against the fleet later).
pub fn parse_agent(text: &str) -> Result<i64, MonitorError> {
    let id = text.trim().parse::<i64>().map_err(|_| {
        MonitorError::BadInput(format!(
            "--agent {text:?}: not a robot id (an integer, 1-based as in the scenario)"
        ))
    })?;
    if id < 1 {
        return Err(MonitorError::BadInput(format!(
            "--agent {id}: robot ids start at 1 (1-based, as in the scenario)"
        )));
    }
    Ok(id)
}

/// Parses a comma-separated list of `min..=3` finite numbers of `flag`; missing trailing
/// components are 0.
fn parse_components(flag: &str, text: &str, min: usize) -> Result<[f64; 3], MonitorError> {
    let want = if min == 3 {
        "X,Y,THETA".to_owned()
    } else {
        "DX,DY[,DTHETA]".to_owned()
    };
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() < min || parts.len() > 3 {
        return Err(MonitorError::BadInput(format!(
            "{flag} {text:?}: {} component(s), expected {want}",
            parts.len()
        )));
    }
    let names = ["x", "y", "theta"];
    let mut out = [0.0; 3];
    for (i, p) in parts.iter().enumerate() {
        let x: f64 = p.parse().map_err(|_| {
            MonitorError::BadInput(format!(
                "{flag} {text:?}: {} = {p:?} is not a number",
                names[i]
            ))
        })?;
        if !x.is_finite() {
            return Err(MonitorError::BadInput(format!(
                "{flag} {text:?}: {} = {p} is not finite",
                names[i]
            )));
        }
        out[i] = x;
    }
    Ok(out)
}

/// Parses `--by DX,DY[,DTHETA]` [m, m, rad]; DTHETA defaults to 0.
pub fn parse_by(text: &str) -> Result<Displacement, MonitorError> {
    parse_components("--by", text, 2).map(Displacement::By)
}

/// Parses `--to X,Y,THETA` [m, m, rad].
pub fn parse_to(text: &str) -> Result<Displacement, MonitorError> {
    parse_components("--to", text, 3).map(Displacement::To)
}

impl Request {
    /// Parses the flags of `perturb`; exactly one of `by` and `to` must be given.
    pub fn parse(agent: &str, by: Option<&str>, to: Option<&str>) -> Result<Self, MonitorError> {
        let agent = parse_agent(agent)?;
        let how = match (by, to) {
            (Some(b), None) => parse_by(b)?,
            (None, Some(t)) => parse_to(t)?,
            _ => {
                return Err(MonitorError::BadInput(
                    "give exactly one of --by DX,DY[,DTHETA] and --to X,Y,THETA".to_owned(),
                ))
            }
        };
        Ok(Self { agent, how })
    }

    /// The wire message for a fleet of `n` robots (agent id `I-1`), or why robot I is not one.
    pub fn message(&self, n: u32) -> Result<PerturbMsg, MonitorError> {
        let id = wire_id(self.agent, n)?;
        Ok(match self.how {
            Displacement::By([dx, dy, dth]) => PerturbMsg::by(id, dx, dy, dth),
            Displacement::To([x, y, th]) => PerturbMsg::to(id, x, y, th),
        })
    }
}

/// The 0-based wire id of robot `agent` (1-based) in a fleet of `n`, or why it is none.
pub fn wire_id(agent: i64, n: u32) -> Result<u32, MonitorError> {
    if agent < 1 || agent > i64::from(n) {
        return Err(MonitorError::BadInput(format!(
            "--agent {agent}: no such robot; the fleet has robots 1..={n}"
        )));
    }
    Ok((agent - 1) as u32)
}

/// What the plant replied (`formation/{run}/perturb_reply`).
#[derive(Debug, Clone, PartialEq)]
pub struct Applied {
    /// Run name.
    pub run: String,
    /// Robot id, 1-based.
    pub agent: i64,
    /// The request's id, as the plant echoed it.
    pub request_id: u64,
    /// Step at which the robot was repositioned.
    pub k: u64,
    /// Its simulated time [s].
    pub t: f64,
    /// The new pose (x [m], y [m], θ [rad]).
    pub pose: [f64; 3],
}

impl fmt::Display for Applied {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "fleet {:?}: request {} accepted: robot {} repositioned at step {} (t = {:.3} s) to x = {:.4} m, y = {:.4} m, θ = {:.4} rad",
            self.run, self.request_id, self.agent, self.k, self.t, self.pose[0], self.pose[1], self.pose[2]
        )
    }
}

/// Where and how long to look for the fleet.
#[derive(Debug, Clone)]
pub struct Target {
    /// iceoryx2 prefix.
    pub prefix: String,
    /// Run name; `None`: the only one running.
    pub run: Option<String>,
    /// How long to wait for the fleet to answer, and then for the plant's reply.
    pub timeout: Duration,
}

/// The refusal of a request as a person reads it.
fn refusal(run: &str, agent: i64, reply: &PerturbReply) -> String {
    let why = match PerturbStatus::from_wire(reply.status) {
        Ok(s) => s.label().to_owned(),
        Err(raw) => format!("status {raw}"),
    };
    format!(
        "fleet {run:?} refused request {} for robot {agent} at step {} (t = {:.3} s): {why}",
        reply.request_id, reply.k, reply.t
    )
}

/// Sends `request` to the fleet and waits for the plant's reply to it: accepted at step k,
/// or refused with its reason ([`MonitorError::Refused`], exit code 3).
///
/// The process must stay up until then anyway: a subscriber reads a publisher's samples only
/// while that publisher is alive, so exiting right after the send could lose the request.
pub fn run(request: Request, target: &Target) -> Result<Applied, MonitorError> {
    let run = fleet::pick_run(&target.prefix, target.run.as_deref())?;
    let info = fleet::probe(&target.prefix, &run, target.timeout)?;
    let msg = request.message(info.n)?;
    let spec = FleetSpec {
        prefix: target.prefix.clone(),
        run: run.clone(),
        n: info.n,
        scenario_hash: info.scenario_hash,
    };
    let mut client = PerturbClient::create(&spec)?;
    let id = client.send(msg, false)?;
    tracing::info!(
        "sent request {id} for robot {} to fleet {run:?}",
        request.agent
    );
    let reply = match client.wait_reply(id, target.timeout) {
        Ok(Some(r)) => r,
        Ok(None) => {
            let why = if client.has_replier()? {
                "its plant did not reply"
            } else {
                "nothing publishes perturb replies on this host (a remote plant behind \
                 formation-bridge, or an older plant); the request may still have been applied"
            };
            return Err(MonitorError::NoFleet(format!(
                "sent request {id} for robot {} to fleet {run:?}, but {why} within {:.1} s",
                request.agent,
                target.timeout.as_secs_f64()
            )));
        }
        Err(IpcError::Interrupted { .. }) => {
            return Err(MonitorError::NoFleet(
                "interrupted before the plant replied to the request".to_owned(),
            ))
        }
        Err(e) => return Err(e.into()),
    };
    if reply.status != PerturbStatus::Accepted as u32 {
        return Err(MonitorError::Refused(refusal(&run, request.agent, &reply)));
    }
    Ok(Applied {
        run,
        agent: request.agent,
        request_id: reply.request_id,
        k: reply.k,
        t: reply.t,
        pose: [reply.pose.x, reply.pose.y, reply.pose.theta],
    })
}

/// The telemetry record in which the plant showed a request done.
#[derive(Debug, Clone)]
pub struct Confirmed {
    /// Run name.
    pub run: String,
    /// Step of the record.
    pub k: u64,
    /// Its simulated time [s].
    pub t: f64,
    /// The robot's entry in it.
    pub robot: StepRobotEntry,
}

/// Sends the request `message(n)` about robot `agent` (1-based) on the perturb service and
/// waits for the first telemetry record published after it in which `done` holds for that
/// robot; `what` names the awaited outcome in the error.
pub fn send_and_confirm(
    target: &Target,
    agent: i64,
    message: impl FnOnce(u32) -> Result<PerturbMsg, MonitorError>,
    done: impl Fn(&StepRobotEntry) -> bool,
    what: &str,
) -> Result<Confirmed, MonitorError> {
    let run = fleet::pick_run(&target.prefix, target.run.as_deref())?;
    let info = fleet::probe(&target.prefix, &run, target.timeout)?;
    let msg = message(info.n)?;
    let spec = FleetSpec {
        prefix: target.prefix.clone(),
        run: run.clone(),
        n: info.n,
        scenario_hash: info.scenario_hash,
    };
    let mut ports = MonitorPorts::create_telemetry(&spec)?;
    let sent_ns = monotonic_ns();
    ports.perturb(msg)?;
    tracing::info!("sent the request for robot {agent} to fleet {run:?}");
    let end = Instant::now() + target.timeout;
    let i = msg.agent_id as usize;
    loop {
        while let Some(f) = ports.try_recv_telemetry()? {
            let Some(r) = f.robots.get(i) else { continue };
            if f.header.t_publish_ns >= sent_ns && done(r) {
                return Ok(Confirmed {
                    run,
                    k: f.header.k,
                    t: f.header.t,
                    robot: *r,
                });
            }
        }
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(MonitorError::NoFleet(format!(
                "sent the request to fleet {run:?}, but its plant did not report robot {agent} \
                 {what} within {:.1} s",
                target.timeout.as_secs_f64()
            )));
        }
        match ports.wait(left.min(Duration::from_millis(100))) {
            Ok(_) => {}
            Err(IpcError::Interrupted { .. }) => {
                return Err(MonitorError::NoFleet(
                    "interrupted before the plant confirmed the request".to_owned(),
                ))
            }
            Err(e) => return Err(e.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::msg::PerturbKind;

    fn bad(r: Result<impl fmt::Debug, MonitorError>) -> String {
        match r {
            Err(e @ MonitorError::BadInput(_)) => {
                assert_eq!(e.exit_code(), 2);
                e.to_string()
            }
            other => panic!("expected bad input, got {other:?}"),
        }
    }

    #[test]
    fn by_takes_two_or_three_components_and_to_exactly_three() {
        assert_eq!(
            parse_by("0.1,-0.2").ok(),
            Some(Displacement::By([0.1, -0.2, 0.0]))
        );
        assert_eq!(
            parse_by(" -0.1, 0.2 ,0.5").ok(),
            Some(Displacement::By([-0.1, 0.2, 0.5]))
        );
        assert_eq!(
            parse_to("1,2,3").ok(),
            Some(Displacement::To([1.0, 2.0, 3.0]))
        );
        assert!(bad(parse_by("0.1")).contains("1 component(s), expected DX,DY[,DTHETA]"));
        assert!(bad(parse_by("1,2,3,4")).contains("4 component(s)"));
        assert!(bad(parse_to("1,2")).contains("--to \"1,2\": 2 component(s), expected X,Y,THETA"));
    }

    #[test]
    fn non_numeric_and_non_finite_values_are_refused_by_name() {
        assert!(bad(parse_by("0.1,abc")).contains("y = \"abc\" is not a number"));
        assert!(bad(parse_to("NaN,0,0")).contains("x = NaN is not finite"));
        assert!(bad(parse_to("0,0,inf")).contains("theta = inf is not finite"));
        assert!(bad(parse_by("1e999,0")).contains("x = 1e999 is not finite"));
        assert!(bad(parse_by(",1")).contains("x = \"\" is not a number"));
    }

    #[test]
    fn agent_must_be_an_integer_and_a_robot_of_the_fleet() {
        assert!(bad(parse_agent("two")).contains("--agent \"two\": not a robot id"));
        assert!(bad(parse_agent("1.5")).contains("not a robot id"));
        let r = Request::parse("7", Some("0.1,0.1"), None).expect("syntax is fine");
        assert_eq!(
            bad(r.message(4)),
            "--agent 7: no such robot; the fleet has robots 1..=4"
        );
        // Below 1 is no robot of any fleet: refused before a fleet is looked for.
        assert_eq!(
            bad(Request::parse("0", None, Some("0,0,0"))),
            "--agent 0: robot ids start at 1 (1-based, as in the scenario)"
        );
        assert!(bad(Request::parse("-3", None, Some("0,0,0"))).contains("--agent -3"));
    }

    #[test]
    fn the_wire_id_is_zero_based() {
        let m = Request::parse("4", Some("0.1,-0.2,0.3"), None)
            .and_then(|r| r.message(4))
            .expect("valid");
        assert_eq!((m.agent_id, m.kind()), (3, Ok(PerturbKind::By)));
        assert_eq!((m.x, m.y, m.theta), (0.1, -0.2, 0.3));
        let m = Request::parse("1", None, Some("1,2,3"))
            .and_then(|r| r.message(1))
            .expect("valid");
        assert_eq!((m.agent_id, m.kind()), (0, Ok(PerturbKind::To)));
    }

    #[test]
    fn exactly_one_of_by_and_to() {
        assert!(bad(Request::parse("1", None, None)).contains("exactly one"));
        assert!(bad(Request::parse("1", Some("0,0"), Some("0,0,0"))).contains("exactly one"));
    }
}
