//! What a bridge counts and times, written as JSON by `--stats-json` when it exits.

use formation::ipc::Channel;
use formation::stats::{LatencyHistogram, Percentiles};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Counters and latencies of one channel through one bridge.
#[derive(Debug, Clone, Default)]
pub struct ChannelStats {
    /// Local samples sent to Zenoh.
    pub exported: u64,
    /// Samples from Zenoh published into the local iceoryx2 service.
    pub imported: u64,
    /// Local samples not exported because this bridge had imported them (loop prevention).
    pub skipped_own: u64,
    /// Samples from Zenoh dropped as malformed (wrong size, no attachment, bad agent id).
    pub malformed: u64,
    /// Samples from Zenoh that could not be published locally (iceoryx2 refused the loan).
    pub publish_failed: u64,
    /// Imported samples whose sender runs on another machine: no shared clock, not timed.
    pub untimed: u64,
    /// Local publish → sent to Zenoh, on this machine's clock [ns].
    pub export_dwell: LatencyHistogram,
    /// Sent by the remote bridge → published here (network + both Zenoh stacks) [ns]; only
    /// when both bridges share a clock.
    pub transit: LatencyHistogram,
    /// Published by the origin process (plant, agent, monitor) on the remote host → published
    /// here by this bridge: the latency the bridge adds to that hop [ns]; only with a shared
    /// clock.
    pub hop: LatencyHistogram,
}

/// Everything a bridge measured, as written to `--stats-json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    /// Run name.
    pub run: String,
    /// This bridge's Zenoh id.
    pub zid: String,
    /// Endpoints it listened on.
    pub listen: Vec<String>,
    /// Endpoints it connected to.
    pub connect: Vec<String>,
    /// Channels exported and imported.
    pub export: Vec<String>,
    /// Channels imported.
    pub import: Vec<String>,
    /// Seconds the bridge ran.
    pub seconds: f64,
    /// Remote agents (1-based ids) this bridge stood in for at some point.
    pub remote_agents_seen: Vec<u32>,
    /// Presence tokens of other bridges (one per remote agent, plant, monitor) seen appearing
    /// or vanishing.
    pub peer_events: u64,
    /// One entry per channel name.
    pub channels: BTreeMap<String, ChannelReport>,
}

/// One channel of [`BridgeReport`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChannelReport {
    /// See [`ChannelStats::exported`].
    pub exported: u64,
    /// See [`ChannelStats::imported`].
    pub imported: u64,
    /// See [`ChannelStats::skipped_own`].
    pub skipped_own: u64,
    /// See [`ChannelStats::malformed`].
    pub malformed: u64,
    /// See [`ChannelStats::publish_failed`].
    pub publish_failed: u64,
    /// See [`ChannelStats::untimed`].
    pub untimed: u64,
    /// See [`ChannelStats::export_dwell`], µs.
    pub export_dwell_us: Percentiles,
    /// See [`ChannelStats::transit`], µs.
    pub transit_us: Percentiles,
    /// See [`ChannelStats::hop`], µs.
    pub hop_us: Percentiles,
}

impl From<&ChannelStats> for ChannelReport {
    fn from(s: &ChannelStats) -> Self {
        Self {
            exported: s.exported,
            imported: s.imported,
            skipped_own: s.skipped_own,
            malformed: s.malformed,
            publish_failed: s.publish_failed,
            untimed: s.untimed,
            export_dwell_us: s.export_dwell.percentiles(),
            transit_us: s.transit.percentiles(),
            hop_us: s.hop.percentiles(),
        }
    }
}

/// The four channels' stats, indexed by [`Channel`].
#[derive(Debug, Clone, Default)]
pub struct Stats {
    per: [ChannelStats; 4],
}

/// Index of a channel in [`Channel::BRIDGED`].
pub fn index(c: Channel) -> usize {
    Channel::BRIDGED.iter().position(|&x| x == c).unwrap_or(0)
}

impl Stats {
    /// The stats of one channel.
    pub fn of(&mut self, c: Channel) -> &mut ChannelStats {
        &mut self.per[index(c)]
    }

    /// Adds another bridge half's stats (export and import keep their own).
    pub fn merge(&mut self, other: &Stats) {
        for (a, b) in self.per.iter_mut().zip(&other.per) {
            a.exported += b.exported;
            a.imported += b.imported;
            a.skipped_own += b.skipped_own;
            a.malformed += b.malformed;
            a.publish_failed += b.publish_failed;
            a.untimed += b.untimed;
            a.export_dwell.merge(&b.export_dwell);
            a.transit.merge(&b.transit);
            a.hop.merge(&b.hop);
        }
    }

    /// Per-channel reports, keyed by channel name.
    pub fn reports(&self) -> BTreeMap<String, ChannelReport> {
        Channel::BRIDGED
            .iter()
            .map(|&c| (c.as_str().to_owned(), (&self.per[index(c)]).into()))
            .collect()
    }
}
