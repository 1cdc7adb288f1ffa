//! Back-pressure from the recorders in lockstep.
//!
//! Lockstep promises a complete record, but telemetry is a bounded, overwriting buffer (the
//! plant must never block on a subscriber in real time), and a lockstep plant runs as fast as
//! the fleet allows: a recorder that gets no CPU for a while (a busy machine) used to lose
//! its oldest records while the plant ran on. So each recorder acknowledges how far it has
//! got on the `progress` channel ([`ProgressMsg`]), and a lockstep plant does not run more
//! than [`RECORDER_WINDOW`] steps ahead of the slowest recorder it can see.
//!
//! The acknowledgement also closes the start rendezvous: a recorder publishes its first one
//! (`k_next = 0`) only after its telemetry subscriber exists, and the lockstep plant starts
//! step 0 only when every recorder has sent one, so no early step can be published before a
//! recorder is connected.

use super::{
    boxed, io_err, iox_service_name, publisher_with_notifier, subscriber_with_listener, wait_err,
    with_limits, FleetSpec, IpcError, Service, ServiceKind, ServiceLimits,
};
use super::{Channel, Reason, RejectStats};
use crate::msg::{monotonic_ns, ProgressMsg};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{CallbackProgression, Node, PortFactory};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Steps a lockstep plant may run ahead of the slowest recorder: a quarter of the telemetry
/// buffer, so a recorder keeps 3/4 of its buffer as slack while its acknowledgement travels.
pub const RECORDER_WINDOW: u64 = super::TELEMETRY_BUFFER as u64 / 4;

/// A recorder acknowledges after at most this many new steps (and at the end), so the
/// acknowledgement costs one small publish per this many steps.
pub const ACK_EVERY: u64 = RECORDER_WINDOW / 4;

type ProgressFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, ProgressMsg, ()>;

fn open_progress(
    node: &Node<Service>,
    spec: &FleetSpec,
    lim: &ServiceLimits,
) -> Result<ProgressFactory, IpcError> {
    let name = spec.name(Channel::Progress, ServiceKind::Data);
    let b = node
        .service_builder(&iox_service_name(&name)?)
        .publish_subscribe::<ProgressMsg>();
    with_limits(b, &lim.progress, lim.max_nodes)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.clone(),
            source: boxed(e),
        })
}

/// A recorder's side: tells the plant how far it has got.
pub struct ProgressPublisher {
    // Ports before the factory: fields drop in declaration order.
    publisher: Publisher<Service, ProgressMsg, ()>,
    notifier: Notifier<Service>,
    _service: ProgressFactory,
    spec: FleetSpec,
    name: String,
    acked: Option<u64>,
}

impl ProgressPublisher {
    /// Opens the progress channel of `spec`'s run on `node`. Create it before the telemetry
    /// subscriber, and call [`Self::ack`]`(0)` after, so the plant sees this recorder before
    /// time starts and waits for it to be connected.
    pub fn create(node: &Node<Service>, spec: &FleetSpec) -> Result<Self, IpcError> {
        let lim = ServiceLimits::for_fleet(spec.n);
        let name = spec.name(Channel::Progress, ServiceKind::Data);
        let service = open_progress(node, spec, &lim)?;
        let (publisher, notifier) = publisher_with_notifier(
            node,
            spec,
            Channel::Progress,
            &lim,
            service.publisher_builder(),
        )?;
        Ok(Self {
            publisher,
            notifier,
            _service: service,
            spec: spec.clone(),
            name,
            acked: None,
        })
    }

    /// Acknowledges every step before `k_next` if that is at least [`ACK_EVERY`] beyond the
    /// last acknowledgement, or it is the first one, or `force` (which repeats the last one
    /// too: a plant that subscribed after it never saw it). Returns whether it published.
    pub fn ack(&mut self, k_next: u64, force: bool) -> Result<bool, IpcError> {
        let due = force
            || match self.acked {
                None => true,
                Some(last) => k_next >= last + ACK_EVERY,
            };
        if !due {
            return Ok(false);
        }
        self.publisher
            .send_copy(ProgressMsg {
                k_next,
                scenario_hash: self.spec.scenario_hash,
                t_publish_ns: monotonic_ns(),
            })
            .map_err(|e| io_err("send", &self.name)(boxed(e)))?;
        self.notifier
            .notify()
            .map_err(|e| io_err("notify", &self.name)(boxed(e)))?;
        self.acked = Some(k_next);
        Ok(true)
    }
}

/// Why a [`RecorderGate`] hold returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Gate {
    /// Every recorder present is far enough (or there is none).
    Open,
    /// No recorder moved for the whole timeout.
    Stalled {
        /// The slowest recorder's acknowledgement (`None`: it has sent none).
        slowest: Option<u64>,
        /// Recorders present.
        recorders: usize,
    },
}

/// How far the recorders present have got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Floor {
    /// Recorders that publish progress.
    present: usize,
    /// The slowest acknowledgement; `None` while a recorder present has sent none.
    slowest: Option<u64>,
}

impl Floor {
    fn reaches(&self, needed: u64) -> bool {
        self.present == 0 || self.slowest.is_some_and(|s| s >= needed)
    }
}

/// The plant's side: knows how far each recorder has got.
pub struct RecorderGate {
    subscriber: Subscriber<Service, ProgressMsg, ()>,
    listener: Listener<Service>,
    service: ProgressFactory,
    spec: FleetSpec,
    name: String,
    event_name: String,
    /// Acknowledgements by publisher port id.
    acked: BTreeMap<u128, u64>,
    /// The last floor read from the channel.
    floor: Option<Floor>,
    holds: u64,
}

impl RecorderGate {
    /// Opens the progress channel as the plant.
    pub fn create(node: &Node<Service>, spec: &FleetSpec) -> Result<Self, IpcError> {
        let lim = ServiceLimits::for_fleet(spec.n);
        let name = spec.name(Channel::Progress, ServiceKind::Data);
        let service = open_progress(node, spec, &lim)?;
        let (subscriber, listener) = subscriber_with_listener(
            node,
            spec,
            Channel::Progress,
            &lim,
            service.subscriber_builder(),
        )?;
        let event_name = spec.name(Channel::Progress, ServiceKind::Event);
        Ok(Self {
            subscriber,
            listener,
            service,
            spec: spec.clone(),
            name,
            event_name,
            acked: BTreeMap::new(),
            floor: None,
            holds: 0,
        })
    }

    /// Recorders attached now (their progress publishers), connected or not yet.
    pub fn recorders(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// How often the plant had to wait for a recorder.
    pub fn holds(&self) -> u64 {
        self.holds
    }

    /// Takes the pending acknowledgements and forgets recorders that left.
    fn refresh(&mut self, stats: &mut RejectStats) -> Result<Floor, IpcError> {
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| io_err("receive", &self.name)(boxed(e)))?
        {
            let msg = *sample.payload();
            let from = sample.header().publisher_id().value();
            drop(sample);
            if msg.scenario_hash != self.spec.scenario_hash {
                stats.reject(
                    Reason::ForeignScenario,
                    &self.name,
                    format_args!("progress with scenario hash {:#018x}", msg.scenario_hash),
                );
                continue;
            }
            let entry = self.acked.entry(from).or_insert(0);
            *entry = (*entry).max(msg.k_next);
        }
        let mut present = Vec::new();
        self.service.dynamic_config().list_publishers(|details| {
            present.push(details.publisher_id.value());
            CallbackProgression::Continue
        });
        self.acked.retain(|id, _| present.contains(id));
        let slowest = present
            .iter()
            .map(|id| self.acked.get(id).copied())
            .try_fold(u64::MAX, |min, ack| ack.map(|a| min.min(a)));
        let floor = Floor {
            present: present.len(),
            slowest,
        };
        self.floor = Some(floor);
        Ok(floor)
    }

    /// Holds time before step 0 until every recorder present has acknowledged once, so none
    /// misses the first steps (see the module docs).
    pub fn hold_start(
        &mut self,
        node: &Node<Service>,
        timeout: Duration,
        stats: &mut RejectStats,
        wake: impl FnMut() -> Result<(), IpcError>,
    ) -> Result<Gate, IpcError> {
        self.hold_until(0, node, timeout, stats, wake)
    }

    /// Holds step `k` until every recorder present holds all steps before
    /// `k + 1 − RECORDER_WINDOW`, or none moved for `timeout`. Reads the channel only when
    /// `k` reaches the last known floor plus the window, so an open gate costs a comparison.
    /// `wake` runs before each sleep: a recorder asleep between its wake-ups must hear of
    /// the steps waiting for it.
    pub fn hold_step(
        &mut self,
        k: u64,
        node: &Node<Service>,
        timeout: Duration,
        stats: &mut RejectStats,
        wake: impl FnMut() -> Result<(), IpcError>,
    ) -> Result<Gate, IpcError> {
        let needed = (k + 1).saturating_sub(RECORDER_WINDOW);
        if self.floor.is_some_and(|f| f.reaches(needed)) {
            return Ok(Gate::Open);
        }
        self.hold_until(needed, node, timeout, stats, wake)
    }

    fn hold_until(
        &mut self,
        needed: u64,
        node: &Node<Service>,
        timeout: Duration,
        stats: &mut RejectStats,
        mut wake: impl FnMut() -> Result<(), IpcError>,
    ) -> Result<Gate, IpcError> {
        let mut best = None;
        let mut last_progress = Instant::now();
        let mut held = false;
        loop {
            let floor = self.refresh(stats)?;
            if floor.reaches(needed) {
                return Ok(Gate::Open);
            }
            if floor.slowest > best {
                best = floor.slowest;
                last_progress = Instant::now();
            }
            if last_progress.elapsed() >= timeout {
                return Ok(Gate::Stalled {
                    slowest: floor.slowest,
                    recorders: floor.present,
                });
            }
            if !held {
                held = true;
                self.holds += 1;
            }
            wake()?;
            // Bounded: a recorder that leaves sends nothing, and a wake-up can be lost.
            let res = super::timed_wait(&self.listener, |_| {}, GATE_SLICE);
            super::not_a_termination(res, node).map_err(|e| wait_err(&self.event_name, e))?;
        }
    }
}

/// Longest sleep of a held plant before it re-reads the recorders' progress.
const GATE_SLICE: Duration = Duration::from_millis(5);
