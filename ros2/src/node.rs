//! ROS 2 nodes, publishers and subscriptions on one Zenoh session, in rmw_zenoh's format:
//! every entity is announced by its liveliness token, every put carries the attachment.

use crate::msgs;
use crate::rmw::{
    self, check_name, fully_qualified, qos_keep_last, topic_key, Attachment, EntityKind, NodeInfo,
    RosType,
};
use anyhow::Context;
use serde::Serialize;
use std::path::PathBuf;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// How this process joins the ROS 2 network.
#[derive(Debug, Clone, Default)]
pub struct ZenohOptions {
    /// Endpoints to connect to (a `rmw_zenohd` router, or a robot's).
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// A Zenoh configuration file to start from (e.g. the one `ZENOH_SESSION_CONFIG_URI`
    /// names for the robots' nodes).
    pub config: Option<PathBuf>,
}

/// Depth of the KEEP_LAST history announced in the tokens (rclcpp's usual 10).
const DEPTH: u32 = 10;

/// rmw_zenoh's default session, as docs/design.md tabulates it: peer mode, the local router
/// `tcp/localhost:7447` when nothing else is given, multicast scouting off.
pub fn open_session(opts: &ZenohOptions) -> anyhow::Result<zenoh::Session> {
    let mut cfg = match &opts.config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow::anyhow!("--zenoh-config {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
        cfg.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
    };
    let list = |eps: &[String]| serde_json::to_string(eps).unwrap_or_else(|_| "[]".into());
    if opts.config.is_none() {
        set(&mut cfg, "mode", "\"peer\"".into())?;
        set(&mut cfg, "scouting/multicast/enabled", "false".into())?;
        let connect = if opts.connect.is_empty() && opts.listen.is_empty() {
            vec!["tcp/localhost:7447".to_owned()]
        } else {
            opts.connect.clone()
        };
        set(&mut cfg, "connect/endpoints", list(&connect))?;
        set(&mut cfg, "listen/endpoints", list(&opts.listen))?;
        // A robot or router that is not up yet is retried, as rmw_zenoh's sessions do.
        set(
            &mut cfg,
            "connect/retry",
            "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }".into(),
        )?;
    } else {
        if !opts.connect.is_empty() {
            set(&mut cfg, "connect/endpoints", list(&opts.connect))?;
        }
        if !opts.listen.is_empty() {
            set(&mut cfg, "listen/endpoints", list(&opts.listen))?;
        }
    }
    zenoh::open(cfg)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))
}

/// Checks Zenoh endpoints: `tcp/HOST:PORT` (the only transport compiled in).
pub fn check_endpoints(flag: &str, eps: &[String]) -> Result<(), formation::app::AppError> {
    for ep in eps {
        let ok = ep
            .strip_prefix("tcp/")
            .and_then(|rest| rest.rsplit_once(':'))
            .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
        if !ok {
            return Err(formation::app::AppError::BadInput(format!(
                "{flag} {ep}: expected tcp/HOST:PORT"
            )));
        }
    }
    Ok(())
}

/// The session's entity counter and identity, shared by its nodes.
pub struct Graph {
    session: zenoh::Session,
    domain: u32,
    zid: String,
    zid_le: [u8; 16],
    next_id: u32,
}

impl Graph {
    /// The graph of `session` in ROS domain `domain`.
    pub fn new(session: zenoh::Session, domain: u32) -> Self {
        let zid = session.zid();
        Self {
            zid: zid.to_string(),
            zid_le: zid.to_le_bytes(),
            session,
            domain,
            next_id: 0,
        }
    }

    /// The Zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Declares node `name` in namespace `ns` (its `NN` token).
    pub fn node(&mut self, ns: &str, name: &str) -> anyhow::Result<RosNode> {
        let namespace = if ns.trim_matches('/').is_empty() {
            "/".to_owned()
        } else {
            check_name("namespace", ns)?;
            format!("/{}", ns.trim_matches('/'))
        };
        check_name("node name", name)?;
        let info = NodeInfo {
            domain: self.domain,
            session: self.zid.clone(),
            node_id: self.take_id(),
            namespace,
            name: name.to_owned(),
        };
        let token = self.declare_token(info.node_token())?;
        Ok(RosNode {
            info,
            _token: token,
        })
    }

    fn take_id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    fn declare_token(&self, key: String) -> anyhow::Result<LivelinessToken> {
        self.session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring liveliness token {key}: {e}"))
    }

    /// A publisher of `ty` on `topic` (relative to the node's namespace) of `node`.
    pub fn publisher(
        &mut self,
        node: &RosNode,
        topic: &str,
        ty: RosType,
    ) -> anyhow::Result<RosPublisher> {
        check_name("topic", topic)?;
        let fqn = fully_qualified(&node.info.namespace, topic);
        let id = self.take_id();
        let key = topic_key(self.domain, &fqn, &ty);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            // RELIABLE + KEEP_LAST: never block the loop on a slow robot; Zenoh drops instead.
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring publisher {key}: {e}"))?;
        let token = self.declare_token(node.info.entity_token(
            id,
            EntityKind::Publisher,
            &fqn,
            &ty,
            &qos_keep_last(DEPTH),
        ))?;
        Ok(RosPublisher {
            publisher,
            _token: token,
            sequence: 0,
            gid: rmw::gid(self.zid_le, id),
            fqn,
        })
    }

    /// A subscription to `ty` on `topic` of `node`; `on_sample` runs on a Zenoh thread for
    /// every sample with its payload and attachment (if well formed).
    pub fn subscribe(
        &mut self,
        node: &RosNode,
        topic: &str,
        ty: RosType,
        on_sample: impl Fn(&[u8], Option<Attachment>) + Send + Sync + 'static,
    ) -> anyhow::Result<RosSubscription> {
        check_name("topic", topic)?;
        let fqn = fully_qualified(&node.info.namespace, topic);
        let id = self.take_id();
        let key = topic_key(self.domain, &fqn, &ty);
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                let att = sample
                    .attachment()
                    .and_then(|a| Attachment::from_bytes(&a.to_bytes()));
                on_sample(&payload, att);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring subscriber {key}: {e}"))?;
        let token = self.declare_token(node.info.entity_token(
            id,
            EntityKind::Subscription,
            &fqn,
            &ty,
            &qos_keep_last(DEPTH),
        ))?;
        Ok(RosSubscription {
            _subscriber: subscriber,
            _token: token,
            fqn,
        })
    }
}

/// A ROS 2 node: lives as long as its token.
pub struct RosNode {
    /// What its token says.
    pub info: NodeInfo,
    _token: LivelinessToken,
}

/// A ROS 2 publisher.
pub struct RosPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: LivelinessToken,
    sequence: i64,
    gid: [u8; 16],
    /// Fully qualified topic name.
    pub fqn: String,
}

impl RosPublisher {
    /// Publishes `msg` (CDR with encapsulation header) with the attachment; returns the
    /// source timestamp it carries [ns since the UNIX epoch].
    pub fn put<T: Serialize>(&mut self, msg: &T) -> anyhow::Result<i64> {
        let payload = msgs::encode(msg).with_context(|| format!("encoding for {}", self.fqn))?;
        self.sequence += 1;
        let att = Attachment {
            sequence: self.sequence,
            timestamp_ns: rmw::unix_ns(),
            gid: self.gid,
        };
        self.publisher
            .put(payload)
            .attachment(att.to_bytes().to_vec())
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.fqn))?;
        Ok(att.timestamp_ns)
    }
}

/// A ROS 2 subscription: receives while it lives.
pub struct RosSubscription {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _token: LivelinessToken,
    /// Fully qualified topic name.
    pub fqn: String,
}
