//! What can go wrong in the transport ([`IpcError`]), and the mappers that box iceoryx2's many
//! error enums into it, naming the service, port or operation.

use super::WakeError;

/// Boxed iceoryx2 error: its many error enums share no type, and callers only print them.
pub type Iox2Error = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong while setting up or using the transport.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The run name cannot become part of a service name.
    #[error("invalid run name {run:?}: use 1..=64 characters of [A-Za-z0-9_-]")]
    InvalidRunName {
        /// The rejected name.
        run: String,
    },
    /// The prefix is not a valid file name for iceoryx2.
    #[error("invalid iceoryx2 prefix {prefix:?}: use 1..=64 characters of [A-Za-z0-9_-]")]
    InvalidPrefix {
        /// The rejected prefix.
        prefix: String,
    },
    /// The fleet size is outside what the layer supports.
    #[error("fleet size n = {n} is not supported (1..={max})")]
    InvalidFleetSize {
        /// Requested size.
        n: u32,
        /// Largest supported size.
        max: u32,
    },
    /// The agent id is not below the fleet size.
    #[error("agent id {agent_id} is out of range for a fleet of n = {n}")]
    InvalidAgentId {
        /// Requested id.
        agent_id: u32,
        /// Fleet size.
        n: u32,
    },
    /// Creating the iceoryx2 node failed.
    #[error("cannot create iceoryx2 node {node:?}: {source}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Opening or creating a service failed.
    #[error("cannot open or create service {service:?}: {source}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Creating a port (publisher, subscriber, listener, notifier) failed.
    #[error("cannot create {port} on service {service:?}: {source}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// Loaning, sending, receiving, notifying or waiting failed.
    #[error("{op} on service {service:?} failed: {source}")]
    Io {
        /// Operation.
        op: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        source: Iox2Error,
    },
    /// A blocking wait was interrupted by SIGINT/SIGTERM: the process should shut down.
    #[error("wait on service {service:?} interrupted by a signal")]
    Interrupted {
        /// Service name.
        service: String,
    },
    /// Another live process already holds this role in this run (a second agent with a taken
    /// id, a second plant).
    #[error(
        "{role} of fleet '{run}' is already running (live iceoryx2 node {node:?} under prefix \
         {prefix:?}); refusing to join twice. Stop the running one first."
    )]
    RoleTaken {
        /// The role, as a person would name it: "agent 3", "the plant".
        role: String,
        /// Run name.
        run: String,
        /// The iceoryx2 node name.
        node: String,
        /// The iceoryx2 prefix.
        prefix: String,
    },
    /// The step gate (see [`wake`](super::wake)) failed.
    #[error(transparent)]
    StepGate(#[from] WakeError),
    /// A slice passed to a publish call does not have one entry per robot.
    #[error("{what} has {got} entries but the fleet has n = {n}")]
    WrongLength {
        /// What was being published.
        what: &'static str,
        /// Entries given.
        got: usize,
        /// Fleet size.
        n: u32,
    },
    /// A monitor read a service its ports were not created to subscribe to.
    #[error(
        "this monitor does not subscribe to {service:?}: MonitorPorts::create subscribes to \
         poses, commands and telemetry, create_reading to telemetry and what its Reads name, \
         create_telemetry and create_recorder to telemetry only"
    )]
    NotSubscribed {
        /// The service.
        service: String,
    },
}

/// Boxes any iceoryx2 error into [`Iox2Error`].
pub fn boxed<E: std::error::Error + Send + Sync + 'static>(e: E) -> Iox2Error {
    Box::new(e)
}

pub(super) fn service_err(name: &str) -> impl FnOnce(Iox2Error) -> IpcError + '_ {
    move |source| IpcError::Service {
        service: name.to_owned(),
        source,
    }
}

pub(super) fn port_err<'a>(
    port: &'static str,
    service: &'a str,
) -> impl FnOnce(Iox2Error) -> IpcError + 'a {
    move |source| IpcError::Port {
        port,
        service: service.to_owned(),
        source,
    }
}

pub(super) fn io_err<'a>(
    op: &'static str,
    service: &'a str,
) -> impl FnOnce(Iox2Error) -> IpcError + 'a {
    move |source| IpcError::Io {
        op,
        service: service.to_owned(),
        source,
    }
}
