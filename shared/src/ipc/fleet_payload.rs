//! What the fleet's plant shares with the agents on its host in the step gate's segment,
//! besides the wake-ups: the peers' reference positions ([`PeerTable`]) and how long its
//! agents poll the gate with `sched_yield` before they sleep on it.
//!
//! The poll is the plant's to choose because only the plant knows the pace. In lockstep the
//! next step's poses follow an agent's command within tens of µs, so an agent that polls that
//! long finds them without sleeping and being woken (a context switch each way, and on this
//! guest often a halted vCPU's 35–40 µs wake-up). In real time the next poses are a period
//! away and a poll only burns CPU. An agent's own `--yield-poll-us` overrides it.

use core::sync::atomic::Ordering;
use std::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_concurrency::atomic::AtomicU64;

use super::PeerTable;

/// The payload of the fleet's gate.
#[derive(Debug, Default, ZeroCopySend)]
#[type_name("formation::FleetGatePayloadV1")]
#[repr(C)]
pub struct FleetPayload {
    /// The agents' poll in ns; written by the plant before time starts and read-only after,
    /// so it never shares a cache line with words that change.
    agent_poll_ns: AtomicU64,
    _line: [u64; 7],
    peers: PeerTable,
}

impl FleetPayload {
    /// The peers' positions.
    pub fn peers(&self) -> &PeerTable {
        &self.peers
    }

    /// Empties the peers' rows and asks no poll: called by the plant that owns the gate,
    /// before its first step, so nothing of an earlier plant under the same name stays.
    pub(crate) fn reset(&self, scenario_hash: u64, n: u32) {
        self.agent_poll_ns.store(0, Ordering::Relaxed);
        self.peers.reset(scenario_hash, n);
    }

    /// Says how long the plant's agents poll before they sleep (see the module docs).
    pub(crate) fn set_agent_poll(&self, poll: Duration) {
        let ns = u64::try_from(poll.as_nanos()).unwrap_or(u64::MAX);
        self.agent_poll_ns.store(ns, Ordering::Relaxed);
    }

    /// How long the plant asks its agents to poll before they sleep.
    pub(crate) fn agent_poll(&self) -> Duration {
        Duration::from_nanos(self.agent_poll_ns.load(Ordering::Relaxed))
    }
}
