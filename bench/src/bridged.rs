//! The bridged fleet: the same n = 4 loop with two of the robots on a second "host" (another
//! iceoryx2 prefix) joined to the plant's by two `formation-bridge` processes over Zenoh TCP
//! on loopback, and what the bridges measured.

use std::collections::BTreeMap;
use std::net::{Ipv4Addr, TcpListener};
use std::path::Path;

use anyhow::Context;
use formation::stats::Percentiles;
use serde::{Deserialize, Serialize};

/// Fleet size of the bridged configs.
pub const N: usize = 4;

/// Agents (1-based ids) on host B, behind the second bridge.
pub const REMOTE: [usize; 2] = [3, 4];

/// What the rows say about the link.
pub const LINK: &str = "Zenoh TCP on loopback (127.0.0.1)";

/// A TCP port on 127.0.0.1 that nothing listens on right now, for host A's bridge. Another
/// process may take it before the bridge does; the bridge then fails and the config with it.
pub fn free_port() -> anyhow::Result<u16> {
    let l = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).context("finding a free TCP port")?;
    Ok(l.local_addr().context("reading the free port")?.port())
}

/// The part of formation-bridge's `--stats-json` the bench reads (bridge/src/stats.rs).
#[derive(Debug, Deserialize)]
struct BridgeReport {
    channels: BTreeMap<String, ChannelReport>,
}

#[derive(Debug, Deserialize)]
struct ChannelReport {
    imported: u64,
    malformed: u64,
    publish_failed: u64,
    untimed: u64,
    hop_us: Percentiles,
}

/// One direction through the bridges, as measured by the importing bridge.
#[derive(Clone, Debug, Serialize)]
pub struct Hop {
    /// Samples published on the importing host.
    pub imported: u64,
    /// Samples dropped as malformed or refused by iceoryx2 on the importing host.
    pub lost: u64,
    /// Imported samples not timed (no shared clock; 0 on one machine).
    pub untimed: u64,
    /// Published by the origin process on the other host → published by the importing
    /// bridge, µs.
    pub hop_us: Percentiles,
}

/// What both bridges of a bridged row measured.
#[derive(Clone, Debug, Serialize)]
pub struct BridgeStats {
    /// How the two hosts are joined.
    pub link: String,
    /// Agents behind the bridge (1-based ids).
    pub remote_agents: Vec<usize>,
    /// Plant → remote agents: the poses, imported by host B's bridge.
    pub poses: Hop,
    /// Remote agents → plant: their commands, imported by host A's bridge.
    pub commands: Hop,
}

fn read(path: &Path) -> anyhow::Result<BridgeReport> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn hop(report: &BridgeReport, channel: &str, path: &Path) -> anyhow::Result<Hop> {
    let c = report
        .channels
        .get(channel)
        .with_context(|| format!("{} has no channel {channel}", path.display()))?;
    Ok(Hop {
        imported: c.imported,
        lost: c.malformed + c.publish_failed,
        untimed: c.untimed,
        hop_us: c.hop_us,
    })
}

/// The poses hop from B's report and the commands hop from A's.
pub fn stats(a_json: &Path, b_json: &Path) -> anyhow::Result<BridgeStats> {
    let a = read(a_json)?;
    let b = read(b_json)?;
    Ok(BridgeStats {
        link: LINK.into(),
        remote_agents: REMOTE.to_vec(),
        poses: hop(&b, "poses", b_json)?,
        commands: hop(&a, "commands", a_json)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_ports_are_ports() {
        assert!(free_port().is_ok_and(|p| p > 0));
    }

    #[test]
    fn a_bridge_report_is_read_per_direction() {
        let dir = std::env::temp_dir().join(format!("fbench-bridged-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let pct = |p50: f64| {
            format!(
                "{{\"count\": 10, \"p50\": {p50}, \"p90\": 1.0, \"p99\": 2.0, \"p999\": 3.0, \
                 \"max\": 4.0, \"mean\": 1.0}}"
            )
        };
        let chan = |imported: u64, p50: f64| {
            format!(
                "{{\"exported\": 0, \"imported\": {imported}, \"skipped_own\": 0, \
                 \"malformed\": 1, \"publish_failed\": 0, \"untimed\": 0, \
                 \"export_dwell_us\": {e}, \"transit_us\": {e}, \"hop_us\": {h}}}",
                e = pct(0.0),
                h = pct(p50)
            )
        };
        let report = |poses: u64, commands: u64| {
            format!(
                "{{\"run\": \"r\", \"seconds\": 1.0, \"channels\": {{\"poses\": {}, \
                 \"commands\": {}}}}}",
                chan(poses, 11.0),
                chan(commands, 22.0)
            )
        };
        let (a, b) = (dir.join("a.json"), dir.join("b.json"));
        std::fs::write(&a, report(0, 600)).expect("write a");
        std::fs::write(&b, report(300, 0)).expect("write b");
        let s = stats(&a, &b).expect("reports parse");
        assert_eq!((s.poses.imported, s.poses.hop_us.p50), (300, 11.0));
        assert_eq!((s.commands.imported, s.commands.hop_us.p50), (600, 22.0));
        assert_eq!(s.commands.lost, 1);
        assert!(stats(&a, &dir.join("missing.json")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
