//! What the bridge puts on the network besides the samples: key expressions, presence
//! tokens and the per-sample attachment.

use formation::ipc::{service_name, Channel, ServiceKind};

/// Zenoh key of a channel's samples: the iceoryx2 service name itself,
/// `formation/{run}/{channel}`, so a sample keeps its address across hosts.
pub fn data_key(run: &str, channel: Channel) -> String {
    service_name(run, channel, ServiceKind::Data)
}

/// Key expression matching every presence token of a run.
pub fn presence_selector(run: &str) -> String {
    format!("formation/{run}/presence/**")
}

/// A participant of the fleet as the bridges announce it to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// The agent with this wire id (0-based; robot `id + 1` of the scenario).
    Agent(u32),
    /// The plant.
    Plant,
    /// The `index`-th monitor (recorder or watcher) with a telemetry subscription.
    Monitor(u32),
}

impl Role {
    fn token(self) -> String {
        match self {
            Role::Agent(i) => format!("agent-{i}"),
            Role::Plant => "plant".to_owned(),
            Role::Monitor(i) => format!("monitor-{i}"),
        }
    }

    fn parse(s: &str) -> Option<Self> {
        if s == "plant" {
            return Some(Role::Plant);
        }
        if let Some(i) = s.strip_prefix("agent-") {
            return i.parse().ok().map(Role::Agent);
        }
        s.strip_prefix("monitor-")?.parse().ok().map(Role::Monitor)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Agent(i) => write!(f, "agent {}", i + 1),
            Role::Plant => f.write_str("plant"),
            Role::Monitor(i) => write!(f, "monitor #{}", i + 1),
        }
    }
}

/// Liveliness token key of `role` announced by the bridge with Zenoh id `zid`:
/// `formation/{run}/presence/{zid}/{role}`. The token vanishes when that bridge's session
/// does (exit, crash, lost link), which is how the other side learns the role is gone.
pub fn presence_key(run: &str, zid: &str, role: Role) -> String {
    format!("formation/{run}/presence/{zid}/{}", role.token())
}

/// The `(zid, role)` of a presence key of `run`, the inverse of [`presence_key`].
pub fn parse_presence(run: &str, key: &str) -> Option<(String, Role)> {
    let rest = key.strip_prefix("formation/")?.strip_prefix(run)?;
    let rest = rest.strip_prefix("/presence/")?;
    let (zid, role) = rest.split_once('/')?;
    (!zid.is_empty()).then(|| Role::parse(role).map(|r| (zid.to_owned(), r)))?
}

/// Size of the attachment every bridged sample carries.
pub const ATTACHMENT_LEN: usize = 16;

/// What a bridge attaches to each sample it sends: the sender's boot id (hashed) and the
/// CLOCK_MONOTONIC time of the send. A receiver with the same boot id shares the sender's
/// clock (two network namespaces of one machine) and can time the network hop; on another
/// machine the clocks are unrelated and the receiver says so instead of timing it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Hash of `/proc/sys/kernel/random/boot_id` of the sender.
    pub boot: u64,
    /// Send time on the sender's CLOCK_MONOTONIC [ns].
    pub t_send_ns: u64,
}

impl Attachment {
    /// Little-endian bytes: boot, then t_send_ns.
    pub fn to_bytes(self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0; ATTACHMENT_LEN];
        b[..8].copy_from_slice(&self.boot.to_le_bytes());
        b[8..].copy_from_slice(&self.t_send_ns.to_le_bytes());
        b
    }

    /// Parses [`Self::to_bytes`]; `None` for any other length.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.len() != ATTACHMENT_LEN {
            return None;
        }
        let (boot, t) = b.split_at(8);
        Some(Self {
            boot: u64::from_le_bytes(boot.try_into().ok()?),
            t_send_ns: u64::from_le_bytes(t.try_into().ok()?),
        })
    }
}

/// This machine's boot id, hashed (FNV-1a); 0 if it cannot be read, which no other machine
/// matches by accident only with probability 2⁻⁶⁴.
pub fn boot_id() -> u64 {
    let id = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap_or_default();
    id.trim().bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presence_keys_round_trip_and_foreign_ones_are_refused() {
        for role in [
            Role::Agent(0),
            Role::Agent(63),
            Role::Plant,
            Role::Monitor(2),
        ] {
            let key = presence_key("run-1", "a1b2", role);
            assert_eq!(
                parse_presence("run-1", &key),
                Some(("a1b2".to_owned(), role))
            );
            assert_eq!(parse_presence("run-2", &key), None);
            assert_eq!(parse_presence("run", &key), None);
        }
        assert_eq!(parse_presence("r", "formation/r/presence/z/agent-x"), None);
        assert_eq!(parse_presence("r", "formation/r/presence//plant"), None);
        assert_eq!(parse_presence("r", "formation/r/poses"), None);
    }

    #[test]
    fn data_keys_are_the_service_names() {
        assert_eq!(data_key("r1", Channel::Poses), "formation/r1/poses");
        assert_eq!(data_key("r1", Channel::Telemetry), "formation/r1/telemetry");
    }

    #[test]
    fn attachments_round_trip() {
        let a = Attachment {
            boot: 0xdead_beef,
            t_send_ns: 42,
        };
        assert_eq!(Attachment::from_bytes(&a.to_bytes()), Some(a));
        assert_eq!(Attachment::from_bytes(&[0; 15]), None);
        assert_eq!(boot_id(), boot_id());
    }
}
