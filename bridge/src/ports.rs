//! The bridge's iceoryx2 side: the fleet's services opened with byte twins of the wire types
//! (see [`crate::opaque`]), on `ipc_threadsafe` so that Zenoh's callback threads can publish
//! directly. `ipc_threadsafe` differs from the fleet's `ipc` only in how a process guards its
//! own port handles; the shared memory, the event sockets and the service names are the same,
//! so both flavours meet on one service.

use crate::opaque::{
    CommandBytes, PerturbBytes, PoseBytes, PosesHeaderBytes, StepHeaderBytes, StepRobotBytes, Twin,
};
use anyhow::Context;
use formation::ipc::{
    boxed, iox_service_name, open_event, service_name, with_limits, Channel, FleetSpec, IpcError,
    ServiceKind, ServiceLimits, TELEMETRY_BUFFER,
};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::header::payload_header::PayloadHeader;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

/// The service flavour of the bridge (see the module docs).
pub type Svc = iceoryx2::service::ipc_threadsafe::Service;

/// The node id type of [`Svc`].
pub type NodeId = iceoryx2::identifiers::UniqueNodeId;

/// The fleet's four pub-sub services and their event services, as the bridge sees them.
pub struct Services {
    /// Poses: `[PoseEntry]` + `PosesHeader`.
    pub poses: PubSubFactory<Svc, [PoseBytes], PosesHeaderBytes>,
    /// Commands: `CommandMsg`.
    pub commands: PubSubFactory<Svc, CommandBytes, ()>,
    /// Perturb requests: `PerturbMsg`.
    pub perturb: PubSubFactory<Svc, PerturbBytes, ()>,
    /// Telemetry: `[StepRobotEntry]` + `StepRecordHeader`.
    pub telemetry: PubSubFactory<Svc, [StepRobotBytes], StepHeaderBytes>,
    events: [EventFactory<Svc>; 4],
    /// Limits every fleet process applies.
    pub limits: ServiceLimits,
    names: [String; 4],
}

fn svc_err(name: &str) -> impl FnOnce(Iox2) -> IpcError + '_ {
    move |source| IpcError::Service {
        service: name.to_owned(),
        source,
    }
}

type Iox2 = formation::ipc::Iox2Error;

fn port_err<'a>(port: &'static str, name: &'a str) -> impl FnOnce(Iox2) -> IpcError + 'a {
    move |source| IpcError::Port {
        port,
        service: name.to_owned(),
        source,
    }
}

/// Why a local publish of an imported sample failed.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The bytes do not make a sample of this channel.
    #[error("malformed {channel} sample of {len} bytes")]
    Malformed {
        /// Channel name.
        channel: &'static str,
        /// Bytes received.
        len: usize,
    },
    /// iceoryx2 refused the loan, send or notify.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// The error for a channel the bridge does not carry (see [`Channel::BRIDGED`]).
fn not_bridged(port: &'static str, service: &str) -> IpcError {
    port_err(port, service)(boxed(std::io::Error::other(
        "formation-bridge does not carry this channel",
    )))
}

impl Services {
    /// Opens (or creates) every service of the run with the fleet's limits, so the bridge may
    /// start before or after the processes it serves.
    pub fn open(node: &Node<Svc>, spec: &FleetSpec) -> Result<Self, IpcError> {
        let lim = ServiceLimits::for_fleet(spec.n);
        let names = Channel::BRIDGED.map(|c| service_name(&spec.run, c, ServiceKind::Data));
        let [pn, cn, un, tn] = &names;
        let poses = with_limits(
            node.service_builder(&iox_service_name(pn)?)
                .publish_subscribe::<[PoseBytes]>()
                .user_header::<PosesHeaderBytes>(),
            &lim.poses,
            lim.max_nodes,
        )
        .open_or_create()
        .map_err(|e| svc_err(pn)(boxed(e)))?;
        let commands = with_limits(
            node.service_builder(&iox_service_name(cn)?)
                .publish_subscribe::<CommandBytes>(),
            &lim.commands,
            lim.max_nodes,
        )
        .open_or_create()
        .map_err(|e| svc_err(cn)(boxed(e)))?;
        let perturb = with_limits(
            node.service_builder(&iox_service_name(un)?)
                .publish_subscribe::<PerturbBytes>(),
            &lim.perturb,
            lim.max_nodes,
        )
        .open_or_create()
        .map_err(|e| svc_err(un)(boxed(e)))?;
        let telemetry = with_limits(
            node.service_builder(&iox_service_name(tn)?)
                .publish_subscribe::<[StepRobotBytes]>()
                .user_header::<StepHeaderBytes>(),
            &lim.telemetry,
            lim.max_nodes,
        )
        .open_or_create()
        .map_err(|e| svc_err(tn)(boxed(e)))?;
        let channel_limits = [lim.poses, lim.commands, lim.perturb, lim.telemetry];
        let mut events = Vec::with_capacity(4);
        for (c, l) in Channel::BRIDGED.iter().zip(&channel_limits) {
            let name = service_name(&spec.run, *c, ServiceKind::Event);
            events.push(open_event(node, &name, l, lim.max_nodes)?);
        }
        let events: [EventFactory<Svc>; 4] = events
            .try_into()
            .map_err(|_| svc_err("events")(boxed(std::fmt::Error)))?;
        Ok(Self {
            poses,
            commands,
            perturb,
            telemetry,
            events,
            limits: lim,
            names,
        })
    }

    /// The data service name of a channel.
    pub fn name(&self, c: Channel) -> &str {
        &self.names[crate::stats::index(c)]
    }

    fn event(&self, c: Channel) -> &EventFactory<Svc> {
        &self.events[crate::stats::index(c)]
    }

    /// A listener on a channel's event service (the export side sleeps on these).
    pub fn listener(&self, c: Channel) -> Result<Listener<Svc>, IpcError> {
        self.event(c)
            .listener_builder()
            .create()
            .map_err(|e| port_err("listener", self.name(c))(boxed(e)))
    }

    /// A notifier on a channel's event service (the import side wakes local receivers).
    pub fn notifier(&self, c: Channel) -> Result<Notifier<Svc>, IpcError> {
        self.event(c)
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", self.name(c))(boxed(e)))
    }

    /// A subscriber that copies a channel's local samples out for export, with the largest
    /// buffer the channel allows so a burst between two wake-ups loses nothing.
    pub fn export_subscriber(&self, c: Channel) -> Result<ExportSub, IpcError> {
        let e = |e| port_err("subscriber", self.name(c))(boxed(e));
        Ok(match c {
            Channel::Poses => ExportSub::Poses(
                self.poses
                    .subscriber_builder()
                    .buffer_size(self.limits.poses.max_buffer)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Commands => ExportSub::Commands(
                self.commands
                    .subscriber_builder()
                    .buffer_size(self.limits.commands.max_buffer)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Perturb => ExportSub::Perturb(
                self.perturb
                    .subscriber_builder()
                    .buffer_size(self.limits.perturb.max_buffer)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Telemetry => ExportSub::Telemetry(
                self.telemetry
                    .subscriber_builder()
                    .buffer_size(TELEMETRY_BUFFER)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Progress | Channel::PerturbReply => {
                return Err(not_bridged("subscriber", c.as_str()))
            }
        })
    }

    /// A publisher for samples of a channel imported from Zenoh.
    pub fn import_publisher(&self, c: Channel) -> Result<ImportPub, IpcError> {
        let n = self.limits.n as usize;
        let e = |e| port_err("publisher", self.name(c))(boxed(e));
        Ok(match c {
            Channel::Poses => ImportPub::Poses(
                self.poses
                    .publisher_builder()
                    .initial_max_slice_len(n)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Commands => {
                ImportPub::Commands(self.commands.publisher_builder().create().map_err(e)?)
            }
            Channel::Perturb => {
                ImportPub::Perturb(self.perturb.publisher_builder().create().map_err(e)?)
            }
            Channel::Telemetry => ImportPub::Telemetry(
                self.telemetry
                    .publisher_builder()
                    .initial_max_slice_len(n)
                    .create()
                    .map_err(e)?,
            ),
            Channel::Progress | Channel::PerturbReply => {
                return Err(not_bridged("publisher", c.as_str()))
            }
        })
    }

    /// The ports that stand in for one remote agent: a command publisher (its commands are
    /// published through it) and a poses subscriber (never read). The plant counts an agent
    /// as connected by exactly these two ports, so a remote agent counts once it is here.
    pub fn agent_proxy(&self) -> Result<AgentProxy, IpcError> {
        let cmd = self
            .commands
            .publisher_builder()
            .create()
            .map_err(|e| port_err("publisher", self.name(Channel::Commands))(boxed(e)))?;
        let poses = self
            .poses
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| port_err("subscriber", self.name(Channel::Poses))(boxed(e)))?;
        Ok(AgentProxy {
            commands: ImportPub::Commands(cmd),
            _poses: poses,
        })
    }
}

/// See [`Services::agent_proxy`].
pub struct AgentProxy {
    /// Publishes the remote agent's commands.
    pub commands: ImportPub,
    _poses: Subscriber<Svc, [PoseBytes], PosesHeaderBytes>,
}

/// An export subscriber of one channel.
pub enum ExportSub {
    /// Poses.
    Poses(Subscriber<Svc, [PoseBytes], PosesHeaderBytes>),
    /// Commands.
    Commands(Subscriber<Svc, CommandBytes, ()>),
    /// Perturb requests.
    Perturb(Subscriber<Svc, PerturbBytes, ()>),
    /// Telemetry.
    Telemetry(Subscriber<Svc, [StepRobotBytes], StepHeaderBytes>),
}

/// Outcome of [`ExportSub::drain`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Drained {
    /// Samples handed to the sink.
    pub forwarded: u64,
    /// Samples skipped because this bridge had published them itself.
    pub skipped_own: u64,
}

impl ExportSub {
    /// Hands every pending sample not published by node `own` to `sink` as its bytes (user
    /// header first, then the payload), reusing `buf`.
    pub fn drain(
        &self,
        own: &NodeId,
        service: &str,
        buf: &mut Vec<u8>,
        sink: &mut dyn FnMut(&[u8]),
    ) -> Result<Drained, IpcError> {
        let mut d = Drained::default();
        let recv_err = |e| IpcError::Io {
            op: "receive",
            service: service.to_owned(),
            source: boxed(e),
        };
        loop {
            buf.clear();
            let origin = match self {
                ExportSub::Poses(s) => take_slice(s, buf),
                ExportSub::Commands(s) => take_one(s, buf),
                ExportSub::Perturb(s) => take_one(s, buf),
                ExportSub::Telemetry(s) => take_slice(s, buf),
            }
            .map_err(recv_err)?;
            let Some(origin) = origin else {
                break;
            };
            if &origin == own {
                d.skipped_own += 1;
            } else {
                sink(buf);
                d.forwarded += 1;
            }
        }
        Ok(d)
    }
}

/// An import publisher of one channel.
pub enum ImportPub {
    /// Poses.
    Poses(Publisher<Svc, [PoseBytes], PosesHeaderBytes>),
    /// Commands.
    Commands(Publisher<Svc, CommandBytes, ()>),
    /// Perturb requests.
    Perturb(Publisher<Svc, PerturbBytes, ()>),
    /// Telemetry.
    Telemetry(Publisher<Svc, [StepRobotBytes], StepHeaderBytes>),
}

/// Splits `bytes` into a header twin and `[E]` twins; `None` unless it is exactly a header
/// plus whole elements, and at most `max` of them.
fn split<H: Twin, E: Twin>(bytes: &[u8], max: usize) -> Option<(H, Vec<E>)> {
    let body = bytes.get(H::SIZE..)?;
    if !body.len().is_multiple_of(E::SIZE) || body.len() / E::SIZE > max {
        return None;
    }
    let elems = body
        .chunks_exact(E::SIZE)
        .map(E::from_bytes)
        .collect::<Option<Vec<E>>>()?;
    Some((H::from_bytes(&bytes[..H::SIZE])?, elems))
}

/// A failed iceoryx2 operation and its name, for [`PublishError::Ipc`].
type OpError = (&'static str, Iox2);

fn send_slice<E: Twin, H: Twin>(
    p: &Publisher<Svc, [E], H>,
    h: H,
    elems: &[E],
) -> Result<(), OpError> {
    let mut s = p
        .loan_slice_uninit(elems.len())
        .map_err(|e| ("loan", boxed(e)))?;
    *s.user_header_mut() = h;
    s.write_from_slice(elems)
        .send()
        .map(|_| ())
        .map_err(|e| ("send", boxed(e)))
}

fn send_one<T: Twin>(p: &Publisher<Svc, T, ()>, v: T) -> Result<(), OpError> {
    p.loan_uninit()
        .map_err(|e| ("loan", boxed(e)))?
        .write_payload(v)
        .send()
        .map(|_| ())
        .map_err(|e| ("send", boxed(e)))
}

/// Appends one pending slice sample (header bytes, then each entry's) to `buf`; returns the
/// node that published it, or `None` if nothing is pending.
fn take_slice<E: Twin, H: Twin>(
    s: &Subscriber<Svc, [E], H>,
    buf: &mut Vec<u8>,
) -> Result<Option<NodeId>, iceoryx2::port::ReceiveError> {
    Ok(s.receive()?.map(|x| {
        buf.extend_from_slice(x.user_header().bytes());
        x.payload()
            .iter()
            .for_each(|p| buf.extend_from_slice(p.bytes()));
        x.header().node_id()
    }))
}

/// [`take_slice`] for a channel of single values without a user header.
fn take_one<T: Twin>(
    s: &Subscriber<Svc, T, ()>,
    buf: &mut Vec<u8>,
) -> Result<Option<NodeId>, iceoryx2::port::ReceiveError> {
    Ok(s.receive()?.map(|x| {
        buf.extend_from_slice(x.payload().bytes());
        x.header().node_id()
    }))
}

impl ImportPub {
    /// Publishes `bytes` (as produced by [`ExportSub::drain`] on the sending host) as one
    /// local sample; `max_len` bounds the slice length (the fleet's n).
    pub fn publish(&self, bytes: &[u8], max_len: usize, service: &str) -> Result<(), PublishError> {
        let malformed = |channel| PublishError::Malformed {
            channel,
            len: bytes.len(),
        };
        match self {
            ImportPub::Poses(p) => {
                let (h, elems) = split(bytes, max_len).ok_or_else(|| malformed("poses"))?;
                send_slice(p, h, &elems)
            }
            ImportPub::Telemetry(p) => {
                let (h, elems) = split(bytes, max_len).ok_or_else(|| malformed("telemetry"))?;
                send_slice(p, h, &elems)
            }
            ImportPub::Commands(p) => {
                let v = CommandBytes::from_bytes(bytes).ok_or_else(|| malformed("commands"))?;
                send_one(p, v)
            }
            ImportPub::Perturb(p) => {
                let v = PerturbBytes::from_bytes(bytes).ok_or_else(|| malformed("perturb"))?;
                send_one(p, v)
            }
        }
        .map_err(|(op, e)| {
            PublishError::Ipc(IpcError::Io {
                op,
                service: service.to_owned(),
                source: e,
            })
        })
    }
}

/// Opens the bridge's node: `{run}/bridge`, one per run and host (a second bridge would
/// forward everything twice, so it is refused like a second plant).
pub fn create_node(spec: &FleetSpec) -> anyhow::Result<Node<Svc>> {
    formation::ipc::create_node::<Svc>(spec, "bridge")
        .with_context(|| format!("bridge joining fleet '{}'", spec.run))
}
