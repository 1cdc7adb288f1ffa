//! Zenoh → iceoryx2: samples of other hosts published on this host, and the local stand-ins
//! for the other hosts' agents.
//!
//! Runs inside Zenoh's callbacks (one lock per sample), so a sample goes from the socket to
//! shared memory without another thread's wake-up in between.

use crate::keys::{parse_presence, Attachment, Role};
use crate::opaque::{u32_at, u64_at};
use crate::ports::{AgentProxy, ImportPub, PublishError, Services};
use crate::stats::{index, Stats};
use formation::ipc::Channel;
use formation::msg::{monotonic_ns, CommandMsg, PerturbMsg, PosesHeader, StepRecordHeader};
use iceoryx2::port::notifier::Notifier;
use std::collections::{BTreeMap, BTreeSet};
use std::mem::offset_of;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use crate::ports::Svc;

/// Offset of the origin's publish timestamp in a channel's bytes (user header first).
pub fn t_publish_offset(c: Channel) -> usize {
    match c {
        Channel::Poses => offset_of!(PosesHeader, t_publish_ns),
        Channel::Commands => offset_of!(CommandMsg, t_publish_ns),
        Channel::Perturb => offset_of!(PerturbMsg, t_publish_ns),
        Channel::Telemetry => offset_of!(StepRecordHeader, t_publish_ns),
        Channel::Progress => offset_of!(formation::msg::ProgressMsg, t_publish_ns),
        Channel::PerturbReply => offset_of!(formation::msg::PerturbReply, t_publish_ns),
    }
}

/// State of the import side, behind one mutex shared by Zenoh's callbacks.
pub struct Import {
    services: Arc<Services>,
    run: String,
    own_zid: String,
    boot: u64,
    n: u32,
    publishers: [Option<ImportPub>; 4],
    notifiers: [Option<Notifier<Svc>>; 4],
    proxies: BTreeMap<u32, AgentProxy>,
    claims: BTreeSet<(String, Role)>,
    remote_monitors: Arc<AtomicUsize>,
    /// What the import side counted and timed.
    pub stats: Stats,
    /// Remote agents ever stood in for (wire ids).
    pub agents_seen: BTreeSet<u32>,
    /// Presence tokens of other bridges seen appearing or vanishing.
    pub peer_events: u64,
    warned: [u64; 4],
}

impl Import {
    /// Publishers and notifiers for every imported channel; commands get theirs per remote
    /// agent, when the agent's presence arrives.
    pub fn new(
        services: Arc<Services>,
        run: &str,
        own_zid: &str,
        imported: &[Channel],
        remote_monitors: Arc<AtomicUsize>,
    ) -> anyhow::Result<Self> {
        let mut publishers: [Option<ImportPub>; 4] = Default::default();
        let mut notifiers: [Option<Notifier<Svc>>; 4] = Default::default();
        for &c in imported {
            if c != Channel::Commands {
                publishers[index(c)] = Some(services.import_publisher(c)?);
            }
            notifiers[index(c)] = Some(services.notifier(c)?);
        }
        Ok(Self {
            n: services.limits.n,
            services,
            run: run.to_owned(),
            own_zid: own_zid.to_owned(),
            boot: crate::keys::boot_id(),
            publishers,
            notifiers,
            proxies: BTreeMap::new(),
            claims: BTreeSet::new(),
            remote_monitors,
            stats: Stats::default(),
            agents_seen: BTreeSet::new(),
            peer_events: 0,
            warned: [0; 4],
        })
    }

    fn warn(&mut self, c: Channel, what: std::fmt::Arguments) {
        let w = &mut self.warned[index(c)];
        *w += 1;
        if w.is_power_of_two() {
            tracing::warn!(count = *w, "{} from the network: {what}", c.as_str());
        }
    }

    /// Publishes one sample of channel `c` received from another host, then wakes the local
    /// receivers of `c`.
    pub fn on_sample(&mut self, c: Channel, bytes: &[u8], attachment: Option<&[u8]>) {
        let n = self.n;
        let publisher = if c == Channel::Commands {
            let id = u32_at(bytes, offset_of!(CommandMsg, agent_id));
            match id.filter(|&i| i < n) {
                Some(i) => match self.proxies.get(&i) {
                    Some(p) => Some(&p.commands),
                    None => {
                        // Commands of an agent whose presence has not arrived yet (it is
                        // announced every 100 ms): dropped rather than sent through a port the
                        // plant would count as another agent.
                        self.stats.of(c).publish_failed += 1;
                        self.warn(
                            c,
                            format_args!("command of agent {} before its presence; dropped", i + 1),
                        );
                        return;
                    }
                },
                None => {
                    self.stats.of(c).malformed += 1;
                    self.warn(c, format_args!("command with agent id {id:?} (n = {n})"));
                    return;
                }
            }
        } else {
            self.publishers[index(c)].as_ref()
        };
        let Some(publisher) = publisher else {
            return;
        };
        let service = self.services.name(c).to_owned();
        match publisher.publish(bytes, n as usize, &service) {
            Ok(()) => {}
            Err(PublishError::Malformed { .. }) => {
                self.stats.of(c).malformed += 1;
                self.warn(c, format_args!("malformed sample of {} bytes", bytes.len()));
                return;
            }
            Err(PublishError::Ipc(e)) => {
                self.stats.of(c).publish_failed += 1;
                self.warn(c, format_args!("{e}"));
                return;
            }
        }
        if let Some(notifier) = &self.notifiers[index(c)] {
            if let Err(e) = notifier.notify() {
                self.warn(c, format_args!("notify failed: {e:?}"));
            }
        }
        let now = monotonic_ns();
        let s = self.stats.of(c);
        s.imported += 1;
        match attachment.and_then(Attachment::from_bytes) {
            Some(a) if a.boot == self.boot => {
                s.transit.record(now.saturating_sub(a.t_send_ns));
                if let Some(t) = u64_at(bytes, t_publish_offset(c)) {
                    s.hop.record(now.saturating_sub(t));
                }
            }
            _ => s.untimed += 1,
        }
    }

    /// A presence token of another bridge appeared (`alive`) or vanished.
    pub fn on_presence(&mut self, key: &str, alive: bool) {
        let Some((zid, role)) = parse_presence(&self.run, key) else {
            tracing::debug!("ignoring presence key {key}");
            return;
        };
        if zid == self.own_zid {
            return;
        }
        self.peer_events += 1;
        let changed = if alive {
            self.claims.insert((zid.clone(), role))
        } else {
            self.claims.remove(&(zid.clone(), role))
        };
        if changed {
            let how = if alive { "joined" } else { "left" };
            tracing::info!("remote {role} {how} (bridge {zid})");
        }
        self.reconcile();
    }

    /// Makes the stand-ins match the claims: one proxy per remote agent, whichever host
    /// announces it.
    fn reconcile(&mut self) {
        let wanted: BTreeSet<u32> = self
            .claims
            .iter()
            .filter_map(|(_, r)| match r {
                Role::Agent(i) if *i < self.n => Some(*i),
                _ => None,
            })
            .collect();
        self.proxies.retain(|i, _| {
            let keep = wanted.contains(i);
            if !keep {
                tracing::info!(
                    "agent {} is no longer reachable; its stand-in ports are closed",
                    i + 1
                );
            }
            keep
        });
        for &i in &wanted {
            if self.proxies.contains_key(&i) {
                continue;
            }
            match self.services.agent_proxy() {
                Ok(p) => {
                    self.proxies.insert(i, p);
                    self.agents_seen.insert(i);
                    tracing::info!("agent {} is remote: this bridge stands in for it", i + 1);
                }
                Err(e) => tracing::error!("cannot stand in for remote agent {}: {e}", i + 1),
            }
        }
        let monitors = self
            .claims
            .iter()
            .filter(|(_, r)| matches!(r, Role::Monitor(_)))
            .count();
        self.remote_monitors.store(monitors, Ordering::Release);
    }
}
