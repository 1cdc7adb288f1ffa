//! What the fleet's plant shares with the agents on its host in the step gate's segment,
//! besides the wake-ups: the peers' reference positions ([`PeerTable`]), how long its
//! agents poll the gate with `sched_yield` before they sleep on it, and who else is on the
//! poses and commands services ([`OtherPorts`]).
//!
//! The poll is the plant's to choose because only the plant knows the pace. In lockstep the
//! next step's poses follow an agent's command within tens of µs, so an agent that polls that
//! long finds them without sleeping and being woken (a context switch each way, and on this
//! guest often a halted vCPU's 35–40 µs wake-up). In real time the next poses are a period
//! away and a poll only burns CPU. An agent's own `--yield-poll-us` overrides it.
//!
//! The port counts are the plant's to take because iceoryx2 0.10 counts a service's ports by
//! scanning its whole port table and then bumping the table's generation counter with a
//! compare-exchange: a write. Agents that each counted two services every step wrote the
//! same two lines 2n times a step; the plant counts once a step for all of them.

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
    /// The agents' poll in ns; written by the plant before time starts and read-only after.
    agent_poll_ns: AtomicU64,
    /// [`OtherPorts`] as bits; 0 before the plant's first count. Written only when a port
    /// comes or goes, so the line it shares with the poll stays apart from words that change.
    other_ports: AtomicU64,
    _line: [u64; 6],
    peers: PeerTable,
}

/// Who besides the plant and the agents' own ports is on the fleet's services, as the plant
/// counted before it released its last step: what an agent on the plant's gate needs to
/// know to skip work nobody else needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct OtherPorts {
    /// Poses has a publisher besides the plant's (a spoofer, a probe): an agent drains its
    /// whole buffer rather than stopping at the plant's newest sample.
    pub(crate) poses_publishers: bool,
    /// Commands has a subscriber besides the plant's (a client, the bridge): an agent on a
    /// read board publishes its command as a sample as well.
    pub(crate) command_subscribers: bool,
}

impl OtherPorts {
    const COUNTED: u64 = 1;
    const POSES_PUBLISHERS: u64 = 2;
    const COMMAND_SUBSCRIBERS: u64 = 4;

    /// From the port counts of poses' publishers and commands' subscribers, the plant's
    /// included.
    pub(crate) fn from_counts(poses_publishers: usize, command_subscribers: usize) -> Self {
        Self {
            poses_publishers: poses_publishers != 1,
            command_subscribers: command_subscribers != 1,
        }
    }

    fn bits(self) -> u64 {
        let bit = |set: bool, bit: u64| if set { bit } else { 0 };
        Self::COUNTED
            | bit(self.poses_publishers, Self::POSES_PUBLISHERS)
            | bit(self.command_subscribers, Self::COMMAND_SUBSCRIBERS)
    }

    fn from_bits(bits: u64) -> Option<Self> {
        (bits & Self::COUNTED != 0).then_some(Self {
            poses_publishers: bits & Self::POSES_PUBLISHERS != 0,
            command_subscribers: bits & Self::COMMAND_SUBSCRIBERS != 0,
        })
    }
}

impl FleetPayload {
    /// The peers' positions.
    pub fn peers(&self) -> &PeerTable {
        &self.peers
    }

    /// Empties the peers' rows, asks no poll and forgets the port counts: called by the plant
    /// that owns the gate, before its first step, so nothing of an earlier plant under the
    /// same name stays.
    pub(crate) fn reset(&self, scenario_hash: u64, n: u32) {
        self.agent_poll_ns.store(0, Ordering::Relaxed);
        self.other_ports.store(0, Ordering::Relaxed);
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

    /// Records the plant's count of the other ports, before it releases a step (the release
    /// orders it before the agents' reads); stores only a change.
    pub(crate) fn set_other_ports(&self, others: OtherPorts) {
        let bits = others.bits();
        if self.other_ports.load(Ordering::Relaxed) != bits {
            self.other_ports.store(bits, Ordering::Relaxed);
        }
    }

    /// The plant's last count of the other ports (`None` before its first).
    pub(crate) fn other_ports(&self) -> Option<OtherPorts> {
        OtherPorts::from_bits(self.other_ports.load(Ordering::Relaxed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn other_ports_round_trip_and_start_uncounted() {
        let p = FleetPayload::default();
        assert_eq!(p.other_ports(), None);
        for (pubs, subs) in [(1, 1), (2, 1), (1, 3), (0, 0)] {
            let o = OtherPorts::from_counts(pubs, subs);
            assert_eq!(o.poses_publishers, pubs != 1);
            assert_eq!(o.command_subscribers, subs != 1);
            p.set_other_ports(o);
            assert_eq!(p.other_ports(), Some(o));
        }
        p.reset(7, 4);
        assert_eq!(p.other_ports(), None);
    }
}
