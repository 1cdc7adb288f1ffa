//! The fleet plant's side of [`Membership`]: scripted changes at their step, and the log line
//! of every new epoch.

use formation::membership::{Change, Event, Membership};
use formation::msg::{PerturbKind, PerturbMsg};
use formation::scenario::MembershipChange;

/// Applies an operator's `leave` or `join` request (`formation-monitor leave|join`, a perturb
/// request of kind 2 or 3) at the boundary before step `k`; false if `p` is none (a
/// repositioning, handled by the caller). A request for a robot the fleet does not have is
/// refused and logged.
pub fn apply_request(members: &mut Membership, p: &PerturbMsg, k: u64) -> bool {
    let event = match p.kind() {
        Ok(PerturbKind::Leave) => Event::Leave,
        Ok(PerturbKind::Join) => Event::Join,
        _ => return false,
    };
    let i = p.agent_id as usize;
    if i >= members.n() {
        tracing::warn!(
            "step {k}: refused a {} request: robot {} does not exist (the fleet has 1..={})",
            event.name(),
            i + 1,
            members.n()
        );
        return true;
    }
    let change = members.apply(i, event);
    log_request(k, i + 1, event.name(), "operator request", change);
    true
}

/// Applies the scenario's membership changes of step `k` (`changes` sorted by step; `next`
/// is the first not yet applied).
pub fn apply_scheduled(
    members: &mut Membership,
    changes: &[MembershipChange],
    next: &mut usize,
    k: u64,
) {
    while let Some(c) = changes.get(*next) {
        if c.step > k {
            break;
        }
        if c.step == k {
            let change = members.apply(c.agent - 1, c.event);
            log_request(k, c.agent, c.event.name(), "the scenario", change);
        }
        *next += 1;
    }
}

/// Logs what a leave or join request of `who` did to robot `agent` (1-based) at step `k`.
pub fn log_request(k: u64, agent: usize, event: &str, who: &str, change: Change) {
    match change {
        Change::Left => tracing::info!("step {k}: robot {agent} leaves the formation ({who})"),
        Change::Joined => tracing::info!("step {k}: robot {agent} joins the formation ({who})"),
        _ => tracing::info!(
            "step {k}: {event} of robot {agent} ({who}) changes nothing: it is {}",
            "already in that state or waits for its controller"
        ),
    }
}

/// Announces step `k`'s membership; logs the set when the epoch is new (`last`: the epoch
/// logged last).
pub fn announce(members: &mut Membership, last: &mut Option<u64>, k: u64) {
    let epoch = members.announce();
    if *last == Some(epoch) {
        return;
    }
    *last = Some(epoch);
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
