//! The rmw_zenoh wire format (ros2/rmw_zenoh, docs/design.md): the key expression of a topic,
//! the attachment every published sample carries, and the liveliness tokens that make
//! entities visible to `ros2 topic list` / `ros2 node list`.

use std::fmt::Write as _;

/// A ROS 2 message type as rmw_zenoh names it on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    /// ROS name, e.g. `geometry_msgs/msg/Twist`.
    pub ros_name: &'static str,
    /// REP-2016 type hash, `RIHS01_` + 64 lowercase hex digits.
    pub hash: &'static str,
}

impl RosType {
    /// The type name "as declared in DDS when encoded in CDR": `pkg::msg::dds_::Name_`.
    pub fn dds_name(&self) -> String {
        let mut parts = self.ros_name.split('/');
        let (pkg, kind, name) = (
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
        );
        format!("{pkg}::{kind}::dds_::{name}_")
    }
}

// Type hashes: computed with rosbags 0.11.9 (`get_typestore(Stores.ROS2_JAZZY).hash_rihs01(..)`,
// identical for ROS2_KILTED), which hashes the Jazzy interface definitions the way
// rosidl_generator_type_description does; std_msgs/msg/String's matches the example of
// rmw_zenoh's design document, and `clients/python/tests/ros2_hashes.py` (run by the ros2
// test) recomputes all of them. ROS 2 Humble has no type hashes: these keys are Jazzy and later.

/// `geometry_msgs/msg/Twist` (Jazzy, Kilted).
pub const TWIST: RosType = RosType {
    ros_name: "geometry_msgs/msg/Twist",
    hash: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
};

/// `nav_msgs/msg/Odometry` (Jazzy, Kilted).
pub const ODOMETRY: RosType = RosType {
    ros_name: "nav_msgs/msg/Odometry",
    hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};

/// `geometry_msgs/msg/Pose2D` (Jazzy, Kilted).
pub const POSE2D: RosType = RosType {
    ros_name: "geometry_msgs/msg/Pose2D",
    hash: "RIHS01_d68efa5b46e70f7b16ca23085474fdac5a44b638783ec42f661da64da4724ccc",
};

/// `std_msgs/msg/String`: only for checking against the design document's examples.
pub const STRING: RosType = RosType {
    ros_name: "std_msgs/msg/String",
    hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
};

/// Why a ROS name is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Not a valid ROS 2 topic or namespace name.
    #[error(
        "{what} {name:?}: use [A-Za-z0-9_] tokens separated by '/', not starting with a digit"
    )]
    Invalid {
        /// What the name is (namespace, topic).
        what: &'static str,
        /// The name given.
        name: String,
    },
}

/// Checks `name` as ROS 2 names are checked (design.ros2.org, topic and service names):
/// tokens of `[A-Za-z0-9_]`, not starting with a digit, no empty token, no `__`.
pub fn check_name(what: &'static str, name: &str) -> Result<(), NameError> {
    let body = name.strip_prefix('/').unwrap_or(name);
    let ok = !body.is_empty()
        && !body.contains("__")
        && body.split('/').all(|t| {
            !t.is_empty()
                && !t.starts_with(|c: char| c.is_ascii_digit())
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        });
    if ok {
        Ok(())
    } else {
        Err(NameError::Invalid {
            what,
            name: name.to_owned(),
        })
    }
}

/// The fully qualified name of topic `topic` in namespace `ns` (`""` or `/` = the root):
/// `/ns/topic`, or `topic` itself when it is absolute.
pub fn fully_qualified(ns: &str, topic: &str) -> String {
    if topic.starts_with('/') {
        return topic.to_owned();
    }
    let ns = ns.trim_matches('/');
    if ns.is_empty() {
        format!("/{topic}")
    } else {
        format!("/{ns}/{topic}")
    }
}

/// Topic key expression: `<domain_id>/<fully qualified name without the leading slash>/<type
/// name>/<type hash>` (design.md, "Topic and Service name mapping to Zenoh key expressions").
pub fn topic_key(domain: u32, fqn: &str, ty: &RosType) -> String {
    format!(
        "{domain}/{}/{}/{}",
        fqn.trim_start_matches('/'),
        ty.dds_name(),
        ty.hash
    )
}

/// `/` replaced by `%`, the empty name by `%` (design.md: "A mangled name is the name with
/// each `/` characters replaced by `%`"; an unset namespace or enclave is just `%`).
pub fn mangle(name: &str) -> String {
    if name.is_empty() || name == "/" {
        "%".to_owned()
    } else {
        name.replace('/', "%")
    }
}

/// What a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// A node (`NN`).
    Node,
    /// A message publisher (`MP`).
    Publisher,
    /// A message subscription (`MS`).
    Subscription,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// The QoS chunk of a token for RELIABLE, VOLATILE, KEEP_LAST with `depth`: rmw_zenoh writes
/// only the fields that differ from its default profile (reliable, volatile, keep last 42,
/// infinite deadline, lifespan and lease, automatic liveliness), so this profile reads
/// `::,<depth>:,:,:,,` (the design document's examples have depth 10 and 7).
pub fn qos_keep_last(depth: u32) -> String {
    format!("::,{depth}:,:,:,,")
}

/// A ROS 2 node as a liveliness token sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session id as rmw_zenoh prints it (lowercase hex, no leading zeros: the
    /// `Display` of a Zenoh id).
    pub session: String,
    /// The node's id within the session (rmw_zenoh counts entities of a context from 0).
    pub node_id: u32,
    /// Namespace, e.g. `/robot1` or `/`.
    pub namespace: String,
    /// Node name.
    pub name: String,
}

impl NodeInfo {
    /// `@ros2_lv/<domain>/<session>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<name>`.
    pub fn node_token(&self) -> String {
        self.token(self.node_id, EntityKind::Node)
    }

    fn token(&self, entity_id: u32, kind: EntityKind) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{entity_id}/{}/%/{}/{}",
            self.domain,
            self.session,
            self.node_id,
            kind.code(),
            mangle(&self.namespace),
            self.name
        )
    }

    /// The token of a publisher or subscription `entity_id` of this node on topic `fqn`:
    /// the node's chunks, then `<mangled fqn>/<type name>/<type hash>/<qos>`.
    pub fn entity_token(
        &self,
        entity_id: u32,
        kind: EntityKind,
        fqn: &str,
        ty: &RosType,
        qos: &str,
    ) -> String {
        let mut t = self.token(entity_id, kind);
        let _ = write!(t, "/{}/{}/{}/{qos}", mangle(fqn), ty.dds_name(), ty.hash);
        t
    }
}

/// Length of the attachment of every rmw_zenoh publication.
pub const ATTACHMENT_LEN: usize = 33;

/// The attachment of a publication (design.md, "Publishers"): sequence number, source
/// timestamp and publisher GID. rmw_zenoh drops a sample without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Sequence number of the publisher, from 1.
    pub sequence: i64,
    /// Source timestamp, ns since the UNIX epoch.
    pub timestamp_ns: i64,
    /// Publisher GID.
    pub gid: [u8; 16],
}

impl Attachment {
    /// 8 B sequence (i64 LE), 8 B timestamp (i64 LE), 1 B GID length (16), 16 B GID.
    pub fn to_bytes(&self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0u8; ATTACHMENT_LEN];
        b[0..8].copy_from_slice(&self.sequence.to_le_bytes());
        b[8..16].copy_from_slice(&self.timestamp_ns.to_le_bytes());
        b[16] = 16;
        b[17..33].copy_from_slice(&self.gid);
        b
    }

    /// The inverse of [`Self::to_bytes`]; `None` unless the bytes are exactly that layout.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.len() != ATTACHMENT_LEN || b[16] != 16 {
            return None;
        }
        Some(Self {
            sequence: i64::from_le_bytes(b[0..8].try_into().ok()?),
            timestamp_ns: i64::from_le_bytes(b[8..16].try_into().ok()?),
            gid: b[17..33].try_into().ok()?,
        })
    }
}

/// A publisher GID: the session id with the entity id folded into its last four bytes, so
/// every publisher of a session has its own.
pub fn gid(session_le: [u8; 16], entity_id: u32) -> [u8; 16] {
    let mut g = session_le;
    for (b, e) in g[12..].iter_mut().zip(entity_id.to_le_bytes()) {
        *b ^= e;
    }
    g
}

/// Nanoseconds since the UNIX epoch now (the attachment's and a message header's clock).
pub fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    // Every expected string below is copied from ros2/rmw_zenoh docs/design.md (rolling,
    // commit 2feea92b2e423b74ae2a4c0171c56ac851db45af).

    #[test]
    fn topic_keys_are_the_design_documents_examples() {
        assert_eq!(
            topic_key(0, &fully_qualified("", "chatter"), &STRING),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            topic_key(0, &fully_qualified("/robot1", "chatter"), &STRING),
            "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            topic_key(3, &fully_qualified("robot_2/", "cmd_vel"), &TWIST),
            format!(
                "3/robot_2/cmd_vel/geometry_msgs::msg::dds_::Twist_/{}",
                TWIST.hash
            )
        );
        assert_eq!(ODOMETRY.dds_name(), "nav_msgs::msg::dds_::Odometry_");
    }

    #[test]
    fn liveliness_tokens_are_the_design_documents_examples() {
        let listener = NodeInfo {
            domain: 2,
            session: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            namespace: "/".into(),
            name: "listener".into(),
        };
        assert_eq!(
            listener.node_token(),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        assert_eq!(
            listener.entity_token(10, EntityKind::Subscription, "/chatter", &STRING, &qos_keep_last(10)),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
        );
        let talker = NodeInfo {
            session: "8b20917502ee955ac4476e0266340d5c".into(),
            name: "talker".into(),
            ..listener
        };
        assert_eq!(
            talker.entity_token(10, EntityKind::Publisher, "/chatter", &STRING, &qos_keep_last(7)),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
        let namespaced = NodeInfo {
            namespace: "/fleet/robot_1".into(),
            ..talker
        };
        assert!(namespaced
            .entity_token(3, EntityKind::Publisher, "/fleet/robot_1/cmd_vel", &TWIST, &qos_keep_last(10))
            .starts_with("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/3/MP/%/%fleet%robot_1/talker/%fleet%robot_1%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_"));
    }

    #[test]
    fn the_attachment_is_33_bytes_in_the_documented_order() {
        let a = Attachment {
            sequence: 0x0102_0304_0506_0708,
            timestamp_ns: 1_765_000_000_123_456_789,
            gid: [7; 16],
        };
        let b = a.to_bytes();
        assert_eq!(b.len(), 33);
        assert_eq!(b[0], 0x08, "sequence number little-endian");
        assert_eq!(&b[8..16], &1_765_000_000_123_456_789i64.to_le_bytes());
        assert_eq!(b[16], 16, "GID length");
        assert_eq!(Attachment::from_bytes(&b), Some(a));
        assert_eq!(Attachment::from_bytes(&b[..32]), None);
        let mut bad = b;
        bad[16] = 8;
        assert_eq!(Attachment::from_bytes(&bad), None);
        assert_ne!(gid([1; 16], 1), gid([1; 16], 2));
    }

    #[test]
    fn ros_names_are_checked() {
        for ok in ["robot1", "/robot1", "fleet/robot_1", "/a/b_c"] {
            assert!(check_name("namespace", ok).is_ok(), "{ok}");
        }
        for bad in ["", "/", "1robot", "a//b", "a b", "a__b", "café"] {
            let e = check_name("namespace", bad).unwrap_err();
            assert!(e.to_string().contains(&format!("{bad:?}")), "{e}");
        }
    }
}
