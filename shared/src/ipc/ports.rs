//! Opening a run's services and ports: every participant applies the same [`ServiceLimits`],
//! which is what lets processes start in any order; one opener per data channel, one for event
//! services, and the data port + event port pairs every sender and receiver of a channel holds.

use super::{
    boxed, iox_service_name, port_err, service_err, Channel, ChannelLimits, FleetSpec, IpcError,
    Service, ServiceKind, ServiceLimits,
};
use crate::msg::{PoseStateEntry, PosesHeader, StepRecordHeader, StepRobotEntry};
use core::fmt::Debug;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{EventId, IceoryxSend, ZeroCopySend};
use iceoryx2::service::port_factory::publisher::PortFactoryPublisher;
use iceoryx2::service::port_factory::subscriber::PortFactorySubscriber;

type PubSubBuilder<P, H, S = Service> =
    iceoryx2::service::builder::publish_subscribe::Builder<P, H, S>;

/// Applies one channel's limits. Every participant applies the same values, which is what lets
/// `open_or_create` succeed in any start order (iceoryx2 rejects an open that asks for more
/// than the creator configured).
///
/// Generic over the service flavour so that a multi-threaded participant (the bridge, on
/// `ipc_threadsafe`, which shares every resource with `ipc`) opens the very same services.
pub fn with_limits<
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
    S: iceoryx2::service::Service,
>(
    builder: PubSubBuilder<P, H, S>,
    limits: &ChannelLimits,
    max_nodes: usize,
) -> PubSubBuilder<P, H, S> {
    builder
        .max_publishers(limits.max_publishers)
        .max_subscribers(limits.max_subscribers)
        .subscriber_max_buffer_size(limits.max_buffer)
        .history_size(limits.history)
        .subscriber_max_borrowed_samples(2)
        .max_nodes(max_nodes)
        // Overwrite the oldest sample of a full buffer instead of blocking the publisher.
        .enable_safe_overflow(true)
}

/// Event id iceoryx2 emits on an event service when a notifier is created. Data notifications
/// use the default id 0; receivers treat every wake-up alike and re-check their state.
pub(super) const NOTIFIER_CREATED_EVENT: usize = 1;

type EventFactory<S = Service> = iceoryx2::service::port_factory::event::PortFactory<S>;

/// Opens (or creates) the event service paired with a channel, with that channel's limits;
/// generic over the service flavour for the same reason as [`with_limits`].
pub fn open_event<S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &str,
    limits: &ChannelLimits,
    max_nodes: usize,
) -> Result<EventFactory<S>, IpcError> {
    node.service_builder(&iox_service_name(name)?)
        .event()
        .max_notifiers(limits.max_publishers)
        .max_listeners(limits.max_subscribers)
        .max_nodes(max_nodes)
        // Lets a receiver sleep until a peer's notifier appears (see
        // `PlantPorts::wait_for_agents`) instead of polling the port count.
        .notifier_created_event(EventId::new(NOTIFIER_CREATED_EVENT))
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.to_owned(),
            source: boxed(e),
        })
}

pub(super) type PosesFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    [PoseStateEntry],
    PosesHeader,
>;
pub(super) type TelemetryFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    [StepRobotEntry],
    StepRecordHeader,
>;
pub(super) type CommandsFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    crate::msg::CommandMsg,
    (),
>;
type PerturbFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Service,
    crate::msg::PerturbMsg,
    (),
>;

pub(super) fn open_poses(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<PosesFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<[PoseStateEntry]>()
        .user_header::<PosesHeader>();
    with_limits(b, &lim.poses, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

pub(super) fn open_telemetry(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<TelemetryFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<[StepRobotEntry]>()
        .user_header::<StepRecordHeader>();
    with_limits(b, &lim.telemetry, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

pub(super) fn open_commands(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<CommandsFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<crate::msg::CommandMsg>();
    with_limits(b, &lim.commands, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

pub(super) fn open_perturb(
    node: &Node<Service>,
    name: &str,
    lim: &ServiceLimits,
) -> Result<PerturbFactory, IpcError> {
    let b = node
        .service_builder(&iox_service_name(name)?)
        .publish_subscribe::<crate::msg::PerturbMsg>();
    with_limits(b, &lim.perturb, lim.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(name)(boxed(e)))
}

/// A sender's ports on a channel: the publisher, and the notifier that wakes its receivers.
type Sender<P, H> = (Publisher<Service, P, H>, Notifier<Service>);

/// A receiver's ports on a channel: the subscriber, and the listener it sleeps on.
type Receiver<P, H> = (Subscriber<Service, P, H>, Listener<Service>);

/// Creates the publisher `publisher` builds on `channel`'s data service, then a notifier on the
/// paired event service, which wakes the channel's receivers after each publish. The caller
/// keeps the data service's factory if it needs one.
pub(super) fn publisher_with_notifier<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    node: &Node<Service>,
    spec: &FleetSpec,
    channel: Channel,
    lim: &ServiceLimits,
    publisher: PortFactoryPublisher<'_, Service, P, H>,
) -> Result<Sender<P, H>, IpcError> {
    let publisher = publisher
        .create()
        .map_err(|e| port_err("publisher", &spec.name(channel, ServiceKind::Data))(boxed(e)))?;
    let notifier = event_port(node, spec, channel, lim, "notifier", |events| {
        events.notifier_builder().create()
    })?;
    Ok((publisher, notifier))
}

/// Creates the subscriber `subscriber` builds on `channel`'s data service, then a listener on
/// the paired event service, on which it sleeps until a publisher notifies.
pub(super) fn subscriber_with_listener<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    node: &Node<Service>,
    spec: &FleetSpec,
    channel: Channel,
    lim: &ServiceLimits,
    subscriber: PortFactorySubscriber<'_, Service, P, H>,
) -> Result<Receiver<P, H>, IpcError> {
    let subscriber = subscriber
        .create()
        .map_err(|e| port_err("subscriber", &spec.name(channel, ServiceKind::Data))(boxed(e)))?;
    let listener = event_port(node, spec, channel, lim, "listener", |events| {
        events.listener_builder().create()
    })?;
    Ok((subscriber, listener))
}

/// The `port` (notifier or listener) that `create` makes on `channel`'s event service, opened
/// with the channel's limits.
fn event_port<T, E: std::error::Error + Send + Sync + 'static>(
    node: &Node<Service>,
    spec: &FleetSpec,
    channel: Channel,
    lim: &ServiceLimits,
    port: &'static str,
    create: impl FnOnce(&EventFactory) -> Result<T, E>,
) -> Result<T, IpcError> {
    let event = spec.name(channel, ServiceKind::Event);
    create(&open_event(node, &event, lim.of(channel), lim.max_nodes)?)
        .map_err(|e| port_err(port, &event)(boxed(e)))
}

/// A perturb client's ports (the monitor's, a [`PerturbClient`](super::PerturbClient)'s, the
/// injector's): a publisher and a notifier on `perturb`.
pub(super) fn perturb_sender(
    node: &Node<Service>,
    spec: &FleetSpec,
    lim: &ServiceLimits,
) -> Result<Sender<crate::msg::PerturbMsg, ()>, IpcError> {
    let name = spec.name(Channel::Perturb, ServiceKind::Data);
    let service = open_perturb(node, &name, lim)?;
    publisher_with_notifier(
        node,
        spec,
        Channel::Perturb,
        lim,
        service.publisher_builder(),
    )
}
