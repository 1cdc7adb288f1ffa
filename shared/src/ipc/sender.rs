//! Who may publish what: a robot's commands come only from its controller, poses only from
//! the fleet's plant.
//!
//! iceoryx2 0.10 stamps every sample with its publisher's port id and node id
//! (`sample.header()`), and the node's name is in the node directory. A slot (robot i's
//! commands, the poses) binds to the first publisher whose node holds the slot's role (the
//! agent's node `{run}/agent-{i-1}`, the plant's `{run}/plant`, or `{run}/bridge` standing in
//! for either). While that publisher is connected every other one is refused, even one whose
//! node carries the same name; once it is gone (its process left or died and was cleaned), the
//! next publisher of the role binds: a restarted agent takes its robot back.

use super::directory::{self, Life};
use super::Service;
use iceoryx2::identifiers::{UniqueNodeId, UniquePublisherId};
use iceoryx2::node::Node;
use iceoryx2::prelude::CallbackProgression;
use std::fmt;

/// Who published a sample: its port, its node and, when the node directory tells, the node's
/// name and process id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Origin {
    /// The publishing port.
    pub publisher: UniquePublisherId,
    /// Its node.
    pub node: UniqueNodeId,
    /// The node's name (`{run}/{role}` for the fleet's own processes).
    pub name: Option<String>,
    /// The node's process.
    pub pid: Option<i32>,
    /// Whether the node was alive when it was looked up.
    pub alive: bool,
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "publisher {} of node {}", self.publisher, self.node)?;
        match &self.name {
            Some(name) => write!(f, " {name:?}")?,
            None => f.write_str(" (not in the node directory)")?,
        }
        if let Some(pid) = self.pid {
            write!(f, ", pid {pid}")?;
        }
        Ok(())
    }
}

/// What [`Senders::check`] decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// From the slot's bound publisher.
    Accept,
    /// From a new publisher of the slot's role, now bound (its first sample is accepted).
    Bound,
    /// From anyone else.
    Refuse,
}

/// The binding of each slot to one publisher (see the module documentation).
#[derive(Debug, Default)]
pub(crate) struct Senders {
    bound: Vec<Option<UniquePublisherId>>,
    // Every publisher seen so far, looked up once: the node directory is a directory read.
    seen: Vec<Origin>,
}

impl Senders {
    pub(crate) fn new(slots: usize) -> Self {
        Self {
            bound: vec![None; slots],
            seen: Vec::new(),
        }
    }

    /// Checks a sample of `publisher` (node `node`) for `slot`. `may_hold(role)` says whether a
    /// node of role `role` (its name without the `{run}/` prefix) may bind the slot;
    /// `connected(p)` whether publisher `p` is still a port of the service.
    pub(crate) fn check(
        &mut self,
        slot: usize,
        publisher: UniquePublisherId,
        node: UniqueNodeId,
        me: &Node<Service>,
        run: &str,
        may_hold: impl Fn(&str) -> bool,
        connected: impl Fn(UniquePublisherId) -> bool,
    ) -> Verdict {
        let Some(bound) = self.bound.get(slot).copied() else {
            return Verdict::Refuse;
        };
        if bound == Some(publisher) {
            return Verdict::Accept;
        }
        let origin = self.origin(publisher, node, me);
        let prefix = format!("{run}/");
        let role = origin.name.as_deref().and_then(|n| n.strip_prefix(&prefix));
        if !origin.alive || !role.is_some_and(&may_hold) {
            return Verdict::Refuse;
        }
        if let Some(old) = bound {
            let old_alive = self
                .seen
                .iter()
                .find(|o| o.publisher == old)
                .is_some_and(|o| node_alive(me, o.node));
            if connected(old) && old_alive {
                return Verdict::Refuse;
            }
        }
        self.bound[slot] = Some(publisher);
        Verdict::Bound
    }

    /// Looks up every publisher in `publishers` not seen yet, so that the first sample of each
    /// costs no lookup in the node directory. Called before time starts:
    /// a fleet of 64 whose agents each listed the directory on the plant's first poses, and
    /// whose plant listed it once per agent's first command, stalled its first step for
    /// 0.3 s (formation-bench, n = 64 at 100 Hz: about 2 000 misses in step 0 alone).
    pub(crate) fn prime(
        &mut self,
        publishers: &[(UniquePublisherId, UniqueNodeId)],
        me: &Node<Service>,
    ) {
        let new: Vec<(UniquePublisherId, UniqueNodeId)> = publishers
            .iter()
            .copied()
            .filter(|(p, _)| !self.seen.iter().any(|o| o.publisher == *p))
            .collect();
        if new.is_empty() {
            return;
        }
        // Only what the directory had is kept: a publisher whose node's details were not
        // written yet is looked up again at its first sample.
        self.seen
            .extend(look_up(&new, me).into_iter().filter(|o| o.name.is_some()));
    }

    /// The robots (0-based) whose controller, `{run}/agent-{i}`, was seen alive publishing:
    /// agents on this host (a remote one publishes through its host's bridge).
    pub(crate) fn local_agents(&self, run: &str) -> Vec<u32> {
        let stem = format!("{run}/agent-");
        let mut ids: Vec<u32> = self
            .seen
            .iter()
            .filter(|o| o.alive)
            .filter_map(|o| o.name.as_deref()?.strip_prefix(stem.as_str())?.parse().ok())
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// The publishers of `service` now, for [`Self::prime`].
    pub(crate) fn publishers_of<P, H>(
        service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, P, H>,
    ) -> Vec<(UniquePublisherId, UniqueNodeId)>
    where
        P: fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
        H: fmt::Debug + iceoryx2::prelude::ZeroCopySend,
    {
        use iceoryx2::prelude::PortFactory;
        let mut out = Vec::new();
        service.dynamic_config().list_publishers(|d| {
            out.push((d.publisher_id, d.node_id));
            CallbackProgression::Continue
        });
        out
    }

    /// The origin of `publisher`, looked up in the node directory on first sight.
    pub(crate) fn origin(
        &mut self,
        publisher: UniquePublisherId,
        node: UniqueNodeId,
        me: &Node<Service>,
    ) -> &Origin {
        if let Some(i) = self.seen.iter().position(|o| o.publisher == publisher) {
            return &self.seen[i];
        }
        let origin = look_up(&[(publisher, node)], me)
            .pop()
            .expect("one origin per publisher");
        self.seen.push(origin);
        self.seen.last().expect("just pushed")
    }
}

/// The origins of `publishers`, each looked up in the node directory by its node's id (a few
/// system calls, see [`super::directory`]; a listing of the directory cost each agent of a
/// fleet of 64 about half of the fleet's details files); an origin whose node is not in the
/// directory has no name and is not alive.
fn look_up(publishers: &[(UniquePublisherId, UniqueNodeId)], me: &Node<Service>) -> Vec<Origin> {
    publishers
        .iter()
        .map(|&(publisher, node)| {
            let details = directory::details_of::<Service>(me.config(), node.value());
            Origin {
                publisher,
                node,
                pid: node.pid::<Service>().ok().map(|p| p.value()),
                alive: details.is_some() && node_alive(me, node),
                name: details.map(|d| d.name),
            }
        })
        .collect()
}

/// Whether `p` is still a publisher of `service`.
pub(crate) fn publishes<P, H>(
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, P, H>,
    p: UniquePublisherId,
) -> bool
where
    P: fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
    H: fmt::Debug + iceoryx2::prelude::ZeroCopySend,
{
    use iceoryx2::prelude::PortFactory;
    let mut found = false;
    service.dynamic_config().list_publishers(|d| {
        found |= d.publisher_id == p;
        CallbackProgression::Continue
    });
    found
}

fn node_alive(me: &Node<Service>, node: UniqueNodeId) -> bool {
    directory::life_of::<Service>(me.config(), node.value()) == Life::Alive
}
