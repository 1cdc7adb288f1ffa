//! The plant's answer to every perturb request, and the client that waits for it.
//!
//! A request (`perturb`, [`PerturbMsg`]) carries a client-chosen `request_id`; the plant
//! answers each one it reads on `formation/{run}/perturb_reply` ([`PerturbReply`]: accepted at
//! step k with the new pose, or refused with a [`PerturbStatus`]) and notifies
//! `perturb_reply.event` (event id 0) after each. Publish-subscribe rather than iceoryx2's
//! request-response: the plant already reads requests on a subscriber whose layout clients in
//! other languages know, and every waiting client filters the replies by its own ids.

use super::{
    boxed, create_node, io_err, perturb_sender, publisher_with_notifier, robot,
    subscriber_with_listener, wait_err, Channel, FleetSpec, IpcError, Reason, Service, ServiceKind,
    ServiceLimits,
};
use crate::msg::{monotonic_ns, PerturbMsg, PerturbReply, PerturbStatus, PoseEntry};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, PortFactory};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

type ReplyFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, PerturbReply, ()>;

fn open_replies(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<ReplyFactory, IpcError> {
    let b = node
        .service_builder(&super::iox_service_name(name)?)
        .publish_subscribe::<PerturbReply>();
    super::with_limits(b, &lim.perturb_reply, lim.max_nodes)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.to_owned(),
            source: boxed(e),
        })
}

/// The refusal of a request that no plant could apply whatever its robots' poses (another
/// scenario, no such robot, unknown kind, NaN or infinite values), with its detail; `None`
/// for a well-formed request, whose size the plant still checks against its bound.
pub fn wire_refusal(p: &PerturbMsg, spec: &FleetSpec) -> Option<(PerturbStatus, String)> {
    let who = robot(p.agent_id);
    if p.scenario_hash != spec.scenario_hash {
        return Some((
            PerturbStatus::ForeignScenario,
            format!(
                "request {} for robot {who} has scenario hash {:#018x}, the fleet's is {:#018x}",
                p.request_id, p.scenario_hash, spec.scenario_hash
            ),
        ));
    }
    if p.agent_id >= spec.n {
        return Some((
            PerturbStatus::UnknownAgent,
            format!(
                "request {}: robot {who} does not exist (the fleet has 1..={})",
                p.request_id, spec.n
            ),
        ));
    }
    if let Err(kind) = p.kind() {
        return Some((
            PerturbStatus::UnknownKind,
            format!(
                "request {} for robot {who}: kind {kind} (0 = by, 1 = to)",
                p.request_id
            ),
        ));
    }
    if !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()) {
        return Some((
            PerturbStatus::NonFinite,
            format!(
                "request {} for robot {who}: x = {}, y = {}, theta = {}",
                p.request_id, p.x, p.y, p.theta
            ),
        ));
    }
    None
}

/// The rejection reason a refusal is counted under.
pub fn reason_of(status: PerturbStatus) -> Option<Reason> {
    Some(match status {
        PerturbStatus::Accepted => return None,
        PerturbStatus::ForeignScenario => Reason::ForeignScenario,
        PerturbStatus::UnknownAgent => Reason::UnknownAgent,
        PerturbStatus::UnknownKind => Reason::UnknownKind,
        PerturbStatus::NonFinite => Reason::NonFinite,
        PerturbStatus::OverTheBound => Reason::OverTheBound,
        PerturbStatus::NotSupported => Reason::NotSupported,
    })
}

/// The plant's reply publisher (owned by [`super::PlantPorts`]).
pub(crate) struct PerturbReplies {
    publisher: Publisher<Service, PerturbReply, ()>,
    notifier: Notifier<Service>,
    name: String,
}

impl PerturbReplies {
    pub(crate) fn create(node: &Node<Service>, spec: &FleetSpec) -> Result<Self, IpcError> {
        let lim = ServiceLimits::for_fleet(spec.n);
        let name = spec.name(Channel::PerturbReply, ServiceKind::Data);
        let (publisher, notifier) = publisher_with_notifier(
            node,
            spec,
            Channel::PerturbReply,
            &lim,
            open_replies(node, &name, &lim)?.publisher_builder(),
        )?;
        Ok(Self {
            publisher,
            notifier,
            name,
        })
    }

    /// Publishes `reply` (stamped now) and wakes the waiting clients.
    pub(crate) fn send(&self, mut reply: PerturbReply) -> Result<(), IpcError> {
        reply.t_publish_ns = monotonic_ns();
        self.publisher
            .send_copy(reply)
            .map_err(|e| io_err("send", &self.name)(boxed(e)))?;
        self.notifier
            .notify()
            .map_err(|e| io_err("notify", &self.name)(boxed(e)))?;
        Ok(())
    }
}

/// The reply to a request of robot `agent_id` at step `k`, time `t`, with `pose`.
pub fn reply(
    request: &PerturbMsg,
    scenario_hash: u64,
    (k, t): (u64, f64),
    pose: PoseEntry,
    status: PerturbStatus,
) -> PerturbReply {
    PerturbReply {
        request_id: request.request_id,
        scenario_hash,
        k,
        t,
        pose,
        t_publish_ns: 0,
        agent_id: request.agent_id,
        status: status as u32,
    }
}

/// A client of `perturb`: sends requests and waits for the plant's replies to them.
pub struct PerturbClient {
    // Ports before the node: fields drop in declaration order.
    publisher: Publisher<Service, PerturbMsg, ()>,
    notifier: Notifier<Service>,
    replies: Subscriber<Service, PerturbReply, ()>,
    listener: Listener<Service>,
    node: Node<Service>,
    spec: FleetSpec,
    names: [String; 2],
    pid: u64,
}

static NEXT_REQUEST: AtomicU32 = AtomicU32::new(1);

impl PerturbClient {
    /// Joins the run of `spec` as a monitor node with a perturb publisher and a reply
    /// subscriber; the subscriber exists before any request is sent, so no reply is missed.
    pub fn create(spec: &FleetSpec) -> Result<Self, IpcError> {
        let node = create_node(spec, "monitor")?;
        let lim = ServiceLimits::for_fleet(spec.n);
        let names = [
            spec.name(Channel::Perturb, ServiceKind::Data),
            spec.name(Channel::PerturbReply, ServiceKind::Data),
        ];
        let (replies, listener) = subscriber_with_listener(
            &node,
            spec,
            Channel::PerturbReply,
            &lim,
            open_replies(&node, &names[1], &lim)?.subscriber_builder(),
        )?;
        let (publisher, notifier) = perturb_sender(&node, spec, &lim)?;
        Ok(Self {
            publisher,
            notifier,
            replies,
            listener,
            node,
            spec: spec.clone(),
            names,
            pid: u64::from(std::process::id()),
        })
    }

    /// Sends `request` stamped with the fleet's hash (unless `keep_hash`), the time and a
    /// fresh request id (pid in the high half, a counter in the low half); returns the id.
    pub fn send(&mut self, mut request: PerturbMsg, keep_hash: bool) -> Result<u64, IpcError> {
        if !keep_hash {
            request.scenario_hash = self.spec.scenario_hash;
        }
        request.request_id =
            self.pid << 32 | u64::from(NEXT_REQUEST.fetch_add(1, Ordering::Relaxed));
        request.t_publish_ns = monotonic_ns();
        self.publisher
            .send_copy(request)
            .map_err(|e| io_err("send", &self.names[0])(boxed(e)))?;
        self.notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names[0])(boxed(e)))?;
        Ok(request.request_id)
    }

    /// Waits up to `timeout` for the reply to request `id`; `None` if none came. Replies to
    /// other clients' requests are skipped. A termination request is [`IpcError::Interrupted`].
    pub fn wait_reply(
        &mut self,
        id: u64,
        timeout: Duration,
    ) -> Result<Option<PerturbReply>, IpcError> {
        let end = Instant::now() + timeout;
        loop {
            while let Some(s) = self
                .replies
                .receive()
                .map_err(|e| io_err("receive", &self.names[1])(boxed(e)))?
            {
                if s.payload().request_id == id {
                    return Ok(Some(*s.payload()));
                }
            }
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Bounded: a wake-up can be lost (docs/iceoryx2-notes.md); the samples are the truth.
            let res =
                super::timed_wait(&self.listener, |_| {}, left.min(Duration::from_millis(50)));
            super::not_a_termination(res, &self.node).map_err(|e| wait_err(&self.names[1], e))?;
        }
    }

    /// Whether a plant (or anything else) publishes replies on this run: a fleet without one
    /// (an older plant, or a remote one behind `formation-bridge`) will not answer.
    pub fn has_replier(&self) -> Result<bool, IpcError> {
        let lim = ServiceLimits::for_fleet(self.spec.n);
        let f = open_replies(&self.node, &self.names[1], &lim)?;
        Ok(f.dynamic_config().number_of_publishers() > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_refusals_name_their_reason() {
        let spec = FleetSpec {
            prefix: "p".into(),
            run: "r".into(),
            n: 4,
            scenario_hash: 7,
        };
        let ok = PerturbMsg {
            scenario_hash: 7,
            ..PerturbMsg::by(3, 0.1, 0.0, 0.0)
        };
        assert_eq!(wire_refusal(&ok, &spec), None);
        let status = |p: PerturbMsg| wire_refusal(&p, &spec).map(|(s, _)| s);
        assert_eq!(
            status(PerturbMsg {
                scenario_hash: 8,
                ..ok
            }),
            Some(PerturbStatus::ForeignScenario)
        );
        assert_eq!(
            status(PerturbMsg { agent_id: 4, ..ok }),
            Some(PerturbStatus::UnknownAgent)
        );
        assert_eq!(
            status(PerturbMsg { kind: 7, ..ok }),
            Some(PerturbStatus::UnknownKind)
        );
        assert_eq!(
            status(PerturbMsg {
                theta: f64::NAN,
                ..ok
            }),
            Some(PerturbStatus::NonFinite)
        );
        for s in PerturbStatus::ALL {
            assert_eq!(reason_of(s).is_none(), s == PerturbStatus::Accepted);
        }
    }
}
