//! One bridge: a Zenoh session, the import callbacks, and the export loop on the main thread.

use crate::cli::Channels;
use crate::import::{t_publish_offset, Import};
use crate::keys::{data_key, presence_key, presence_selector, Attachment, Role};
use crate::opaque::u64_at;
use crate::ports::{ExportSub, Services, Svc};
use crate::presence::has_local_consumer;
use crate::presence::local_roles;
use crate::stats::{index, BridgeReport, ChannelStats, Stats};
use anyhow::Context;
use formation::ipc::{Channel, FleetSpec};
use formation::msg::monotonic_ns;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use iceoryx2::waitset::WaitSetRunResult;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

/// Everything a bridge is told.
#[derive(Debug, Clone)]
pub struct Options {
    /// The fleet (prefix, run, n).
    pub spec: FleetSpec,
    /// Zenoh endpoints to listen on.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// Channels sent to other hosts.
    pub export: Channels,
    /// Channels taken from other hosts.
    pub import: Channels,
    /// Where to write the report on exit.
    pub stats_json: Option<PathBuf>,
    /// Zenoh configuration file to start from.
    pub zenoh_config: Option<PathBuf>,
}

/// How often the export loop re-reads this host's participants when nothing else wakes it.
const PRESENCE_PERIOD: Duration = Duration::from_millis(100);

fn zenoh_config(opts: &Options) -> anyhow::Result<zenoh::Config> {
    let mut cfg = match &opts.zenoh_config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow::anyhow!("--zenoh-config {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
        cfg.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
    };
    set(&mut cfg, "mode", "\"peer\"".into())?;
    let list = |eps: &[String]| serde_json::to_string(eps).unwrap_or_else(|_| "[]".into());
    if !opts.listen.is_empty() || opts.zenoh_config.is_none() {
        set(&mut cfg, "listen/endpoints", list(&opts.listen))?;
    }
    if !opts.connect.is_empty() || opts.zenoh_config.is_none() {
        set(&mut cfg, "connect/endpoints", list(&opts.connect))?;
    }
    if opts.zenoh_config.is_none() {
        // Peers are exactly the endpoints given: no multicast discovery, so two fleets (or
        // two tests) on one network never find each other by accident.
        set(&mut cfg, "scouting/multicast/enabled", "false".into())?;
        // Zenoh's low-latency transport skips its QoS priority queues and batching stages:
        // p50 of the bridged lockstep loop 400 -> 340 us here (two runs each, side by side).
        // Every bridge must agree, and every bridge is this binary.
        set(&mut cfg, "transport/unicast/lowlatency", "true".into())?;
        set(&mut cfg, "transport/unicast/qos/enabled", "false".into())?;
        // A lost peer is retried quickly: a restarted bridge rejoins within a few steps.
        set(
            &mut cfg,
            "connect/retry",
            "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }".into(),
        )?;
    }
    Ok(cfg)
}

fn check_endpoints(eps: &[String], flag: &str) -> anyhow::Result<()> {
    for ep in eps {
        let ok = ep
            .strip_prefix("tcp/")
            .and_then(|rest| rest.rsplit_once(':'))
            .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
        if !ok {
            return Err(formation::app::AppError::BadInput(format!(
                "{flag} {ep}: expected tcp/HOST:PORT (the bridge speaks TCP only)"
            ))
            .into());
        }
    }
    Ok(())
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic in one Zenoh callback must not silence the bridge: the state is still sound
    // (every update is a single insert or counter bump).
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs the bridge until SIGINT/SIGTERM.
pub fn run(opts: Options) -> anyhow::Result<()> {
    check_endpoints(&opts.listen, "--listen")?;
    check_endpoints(&opts.connect, "--connect")?;
    if opts.listen.is_empty() && opts.connect.is_empty() && opts.zenoh_config.is_none() {
        return Err(formation::app::AppError::BadInput(
            "give --listen tcp/ADDR:PORT or --connect tcp/HOST:PORT (or --zenoh-config FILE): \
             a bridge with no peer has nothing to bridge"
                .into(),
        )
        .into());
    }
    let started = Instant::now();
    let spec = &opts.spec;
    // Node creation also reclaims the ports a bridge killed mid-run left behind.
    let node = crate::ports::create_node(spec)?;
    let services = Arc::new(
        Services::open(&node, spec)
            .with_context(|| format!("opening the services of fleet '{}'", spec.run))?,
    );

    let session = zenoh::open(zenoh_config(&opts)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot start Zenoh: {e}"))?;
    let zid = session.zid().to_string();
    let remote_monitors = Arc::new(AtomicUsize::new(0));
    let import = Arc::new(Mutex::new(Import::new(
        services.clone(),
        &spec.run,
        &zid,
        &opts.import.0,
        remote_monitors.clone(),
    )?));

    let imp = import.clone();
    let presence_sub = session
        .liveliness()
        .declare_subscriber(presence_selector(&spec.run))
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == SampleKind::Put;
            lock(&imp).on_presence(sample.key_expr().as_str(), alive);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot watch the other bridges' presence: {e}"))?;

    tracing::info!(
        "bridge of fleet '{}' up: zenoh id {zid}, listening on {:?}, connecting to {:?}, \
         exporting [{}], importing [{}]",
        spec.run,
        opts.listen,
        opts.connect,
        opts.export.names().join(","),
        opts.import.names().join(",")
    );

    let export_stats = export_loop(
        &node,
        &services,
        &session,
        &opts,
        &zid,
        &remote_monitors,
        &import,
    )?;

    drop(presence_sub);
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the Zenoh session: {e}");
    }
    let mut stats = export_stats;
    let imp = lock(&import);
    stats.merge(&imp.stats);
    let report = BridgeReport {
        run: spec.run.clone(),
        zid,
        listen: opts.listen.clone(),
        connect: opts.connect.clone(),
        export: opts.export.names(),
        import: opts.import.names(),
        seconds: started.elapsed().as_secs_f64(),
        remote_agents_seen: imp.agents_seen.iter().map(|i| i + 1).collect(),
        peer_events: imp.peer_events,
        channels: stats.reports(),
    };
    drop(imp);
    for (name, c) in &report.channels {
        if c.exported + c.imported > 0 {
            tracing::info!(
                "{name}: exported {}, imported {}, own skipped {}, malformed {}, failed {}, \
                 hop p50 {:.1} µs p99 {:.1} µs (n = {})",
                c.exported,
                c.imported,
                c.skipped_own,
                c.malformed,
                c.publish_failed,
                c.hop_us.p50,
                c.hop_us.p99,
                c.hop_us.count
            );
        }
    }
    if let Some(path) = &opts.stats_json {
        write_report(path, &report)?;
    }
    Ok(())
}

fn write_report(path: &std::path::Path, report: &BridgeReport) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(report).context("encoding the bridge report")?;
    let tmp = path.with_extension("json.partial");
    std::fs::write(&tmp, json).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    tracing::info!("bridge report written to {}", path.display());
    Ok(())
}

/// iceoryx2 → Zenoh, and this host's presence. Sleeps in a WaitSet on the exported channels'
/// event services (every local publish notifies them) with a [`PRESENCE_PERIOD`] tick.
fn export_loop(
    node: &iceoryx2::node::Node<Svc>,
    services: &Services,
    session: &zenoh::Session,
    opts: &Options,
    zid: &str,
    remote_monitors: &AtomicUsize,
    import: &Arc<Mutex<Import>>,
) -> anyhow::Result<Stats> {
    let run = &opts.spec.run;
    let own = *node.id();
    let boot = crate::keys::boot_id();
    let mut stats = Stats::default();

    let waitset = WaitSetBuilder::new()
        .create::<Svc>()
        .map_err(|e| anyhow::anyhow!("cannot create the bridge's WaitSet: {e:?}"))?;
    let mut listeners = Vec::new();
    let mut subs: [Option<ExportSub>; 4] = Default::default();
    let mut publishers = BTreeMap::new();
    for &c in &opts.export.0 {
        listeners.push(services.listener(c)?);
        // Telemetry is subscribed only while a remote monitor exists: the plant waits for a
        // telemetry subscriber as "the recorder is there", and an idle bridge must not be one.
        if c != Channel::Telemetry {
            subs[index(c)] = Some(services.export_subscriber(c)?);
        }
        let key = data_key(run, c);
        let p = session
            .declare_publisher(key.clone())
            // Lossless, like the shared-memory fleet in lockstep: a full queue waits rather
            // than drops (Zenoh closes a link blocked for longer than its own timeout).
            .congestion_control(CongestionControl::Block)
            // One sample per network message, never batched: latency over throughput.
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot publish {key}: {e}"))?;
        publishers.insert(index(c), p);
    }
    let mut guards = Vec::new();
    for l in &listeners {
        guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| anyhow::anyhow!("cannot attach a listener to the WaitSet: {e:?}"))?,
        );
    }
    let _tick = waitset
        .attach_interval(PRESENCE_PERIOD)
        .map_err(|e| anyhow::anyhow!("cannot attach the presence tick: {e:?}"))?;

    let mut tokens: BTreeMap<Role, LivelinessToken> = BTreeMap::new();
    let mut imports: [Option<zenoh::pubsub::Subscriber<()>>; 4] = Default::default();
    // None: the first pass of the loop refreshes presence before it waits or exports.
    let mut last_presence: Option<Instant> = None;
    let mut buf = Vec::new();
    let mut put_errors = 0_u64;
    let mut unmatched: [Vec<(Vec<u8>, Option<u64>)>; 4] = Default::default();
    loop {
        if last_presence.is_none_or(|t| t.elapsed() >= PRESENCE_PERIOD) {
            last_presence = Some(Instant::now());
            // First the subscriptions, then presence, and both before the first export: the
            // other side knows this host's agents (and stands in for them) before their first
            // command arrives. Roles are read before the subscriptions follow the consumers:
            // an agent counts once it has its command publisher, which it creates after its
            // poses subscriber, so the poses subscription is declared (and reaches the
            // plant's host) before the agent's token does.
            let roles = local_roles(node, services, run);
            follow_consumers(
                session,
                node,
                services,
                &opts.import,
                run,
                import,
                &mut imports,
            )?;
            announce(session, roles, run, zid, &mut tokens);
            let wanted = opts.export.contains(Channel::Telemetry)
                && remote_monitors.load(Ordering::Acquire) > 0;
            let slot = &mut subs[index(Channel::Telemetry)];
            if wanted && slot.is_none() {
                *slot = Some(services.export_subscriber(Channel::Telemetry)?);
                tracing::info!("a remote monitor is attached: exporting telemetry");
            } else if !wanted && slot.is_some() {
                *slot = None;
                tracing::info!("no remote monitor left: telemetry export paused");
            }
        }
        let res = waitset
            .wait_and_process_once(|_| CallbackProgression::Continue)
            .map_err(|e| anyhow::anyhow!("the bridge's WaitSet failed: {e:?}"))?;
        if matches!(
            res,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            tracing::info!("bridge of fleet '{run}': signal received, leaving");
            break;
        }
        // Clear the wake-ups before draining: a publish after the drain wakes the next wait.
        for l in &listeners {
            let _ = l.try_wait(|_| {});
        }
        for &c in &opts.export.0 {
            let (Some(sub), Some(p)) = (&subs[index(c)], publishers.get(&index(c))) else {
                continue;
            };
            let s = stats.of(c);
            // Samples taken while no remote subscriber was known are sent once one is: Zenoh
            // drops a put that matches no subscriber, and in lockstep a lost step-0 command
            // stalls the fleet (seen: host B "exported 2" commands, host A imported 0, the
            // plant waited 5 s for agents 3 and 4).
            let held = &mut unmatched[index(c)];
            if !held.is_empty() && matches_remote(p) {
                for (bytes, t) in held.drain(..) {
                    put(p, &bytes, boot, c, &mut put_errors, s, t);
                }
            }
            let d = sub.drain(&own, services.name(c), &mut buf, &mut |bytes| {
                if !held.is_empty() || !matches_remote(p) {
                    if held.len() == UNMATCHED_KEPT {
                        held.remove(0);
                    }
                    held.push((bytes.to_vec(), u64_at(bytes, t_publish_offset(c))));
                    return;
                }
                let t = u64_at(bytes, t_publish_offset(c));
                put(p, bytes, boot, c, &mut put_errors, s, t);
            })?;
            s.exported += d.forwarded;
            s.skipped_own += d.skipped_own;
        }
    }
    drop(guards);
    drop(imports);
    Ok(stats)
}

/// Samples of one channel kept while no remote subscriber is known (the newest).
const UNMATCHED_KEPT: usize = 64;

/// Whether Zenoh knows a subscriber of `p`'s key on another host (a failed query counts as
/// yes: the put then goes out as before).
fn matches_remote(p: &zenoh::pubsub::Publisher<'_>) -> bool {
    p.matching_status().wait().map_or(true, |m| m.matching())
}

/// Sends one exported sample, now or once held (see the export loop).
fn put(
    p: &zenoh::pubsub::Publisher<'_>,
    bytes: &[u8],
    boot: u64,
    c: Channel,
    put_errors: &mut u64,
    s: &mut ChannelStats,
    t_publish: Option<u64>,
) {
    let att = Attachment {
        boot,
        t_send_ns: monotonic_ns(),
    };
    match p
        .put(bytes.to_vec())
        .attachment(att.to_bytes().to_vec())
        .wait()
    {
        Ok(()) => {
            if let Some(t) = t_publish {
                s.export_dwell.record(monotonic_ns().saturating_sub(t));
            }
        }
        Err(e) => {
            *put_errors += 1;
            if put_errors.is_power_of_two() {
                tracing::warn!(count = *put_errors, "sending {}: {e}", c.as_str());
            }
        }
    }
}

/// Subscribes to an imported channel on Zenoh while this host has a consumer of it (a
/// subscriber other than the bridge's own ports), and unsubscribes when the last one leaves:
/// a host without a plant then receives no commands, a host without a monitor no telemetry.
fn follow_consumers(
    session: &zenoh::Session,
    node: &iceoryx2::node::Node<Svc>,
    services: &Services,
    imported: &Channels,
    run: &str,
    import: &Arc<Mutex<Import>>,
    subs: &mut [Option<zenoh::pubsub::Subscriber<()>>; 4],
) -> anyhow::Result<()> {
    for &c in &imported.0 {
        let wanted = has_local_consumer(node, services, c);
        let slot = &mut subs[index(c)];
        if wanted && slot.is_none() {
            let imp = import.clone();
            let key = data_key(run, c);
            let sub = session
                .declare_subscriber(key.clone())
                // Our own puts never come back to us: a sample does not loop to its host.
                .allowed_origin(Locality::Remote)
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes();
                    let att = sample.attachment().map(|a| a.to_bytes());
                    lock(&imp).on_sample(c, &bytes, att.as_deref());
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
            tracing::debug!("importing {}: this host has a consumer", c.as_str());
            *slot = Some(sub);
        } else if !wanted && slot.is_some() {
            tracing::debug!("not importing {}: no consumer on this host", c.as_str());
            *slot = None;
        }
    }
    Ok(())
}

/// Declares a presence token per local role and undeclares the tokens of roles gone.
fn announce(
    session: &zenoh::Session,
    roles: std::collections::BTreeSet<Role>,
    run: &str,
    zid: &str,
    tokens: &mut BTreeMap<Role, LivelinessToken>,
) {
    tokens.retain(|r, _| {
        let keep = roles.contains(r);
        if !keep {
            tracing::info!("local {r} left; telling the other hosts");
        }
        keep
    });
    for r in roles {
        if tokens.contains_key(&r) {
            continue;
        }
        match session
            .liveliness()
            .declare_token(presence_key(run, zid, r))
            .wait()
        {
            Ok(t) => {
                tracing::info!("local {r} is here; telling the other hosts");
                tokens.insert(r, t);
            }
            Err(e) => tracing::warn!("cannot announce local {r}: {e}"),
        }
    }
}
