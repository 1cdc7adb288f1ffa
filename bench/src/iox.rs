//! The transport's own limit: a bare iceoryx2 round trip 1 → n → 1 with the fleet's payloads
//! and wake-up mechanism (pub-sub sample + event notify, the receiver sleeping in its
//! listener), and nothing else: no control law, no validation, no telemetry.

use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use formation::msg::{monotonic_ns, CommandMsg, PoseEntry, PosesHeader};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::service::ipc;

use crate::roles::{DriverArgs, EchoArgs, Ticker};

type S = ipc::Service;
type Poses =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [PoseEntry], PosesHeader>;
type Cmds = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, CommandMsg, ()>;
type Events = iceoryx2::service::port_factory::event::PortFactory<S>;

struct Services {
    node: Node<S>,
    poses: Poses,
    poses_ev: Events,
    cmds: Cmds,
    cmds_ev: Events,
}

fn open(prefix: &str, n: usize, name: &str) -> anyhow::Result<Services> {
    formation::ipc::init_iceoryx2_logging();
    let cfg = formation::ipc::config(prefix)?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| anyhow!("node name {name}: {e:?}"))?)
        .config(&cfg)
        .create::<S>()
        .context("creating the iceoryx2 node")?;
    let sname = |s: &str| ServiceName::new(s).map_err(|e| anyhow!("service name {s}: {e:?}"));
    let peers = n + 1;
    let poses = node
        .service_builder(&sname("bench/poses")?)
        .publish_subscribe::<[PoseEntry]>()
        .user_header::<PosesHeader>()
        .max_publishers(1)
        .max_subscribers(n)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .max_nodes(peers)
        .enable_safe_overflow(true)
        .open_or_create()
        .context("opening the poses service")?;
    let cmds = node
        .service_builder(&sname("bench/commands")?)
        .publish_subscribe::<CommandMsg>()
        .max_publishers(n)
        .max_subscribers(1)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .max_nodes(peers)
        .enable_safe_overflow(true)
        .open_or_create()
        .context("opening the commands service")?;
    let event = |s: &str| -> anyhow::Result<Events> {
        node.service_builder(&sname(s)?)
            .event()
            .max_notifiers(peers)
            .max_listeners(peers)
            .max_nodes(peers)
            .open_or_create()
            .with_context(|| format!("opening event service {s}"))
    };
    let poses_ev = event("bench/poses.event")?;
    let cmds_ev = event("bench/commands.event")?;
    Ok(Services {
        node,
        poses,
        poses_ev,
        cmds,
        cmds_ev,
    })
}

/// Sleeps in the listener (or spins on `poll`) until `poll` yields; `what` names the wait.
fn wait_for<T>(
    listener: &Listener<S>,
    spin: bool,
    timeout: Duration,
    what: &str,
    mut poll: impl FnMut() -> anyhow::Result<Option<T>>,
) -> anyhow::Result<(T, u64)> {
    let mut wakeups = 0;
    let start = std::time::Instant::now();
    let mut polls: u32 = 0;
    loop {
        if let Some(v) = poll()? {
            if spin {
                listener
                    .try_wait(|_| {})
                    .context("clearing notifications")?;
            }
            return Ok((v, wakeups));
        }
        if spin {
            polls = polls.wrapping_add(1);
            if polls.is_multiple_of(4096) && start.elapsed() > timeout {
                bail!("nothing on {what} for {:.0} s", timeout.as_secs_f64());
            }
            std::hint::spin_loop();
        } else {
            if listener
                .timed_wait(|_| {}, timeout)
                .with_context(|| format!("waiting on {what}"))?
                == 0
                && start.elapsed() >= timeout
            {
                bail!("nothing on {what} for {:.0} s", timeout.as_secs_f64());
            }
            wakeups += 1;
        }
    }
}

/// The "plant" side: publishes `n` poses per step, collects `n` commands.
pub fn driver(a: &DriverArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let sv = open(&a.prefix, n, "driver")?;
    let publisher = sv
        .poses
        .publisher_builder()
        .initial_max_slice_len(n)
        .create()
        .context("poses publisher")?;
    let notifier = sv
        .poses_ev
        .notifier_builder()
        .create()
        .context("poses notifier")?;
    let sub = sv
        .cmds
        .subscriber_builder()
        .buffer_size(4)
        .create()
        .context("commands subscriber")?;
    let listener = sv
        .cmds_ev
        .listener_builder()
        .create()
        .context("commands listener")?;
    // Echoes create their notifier last: once all exist, every echo is subscribed.
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while sv.cmds_ev.dynamic_config().number_of_notifiers() < n
        || sv.poses.dynamic_config().number_of_subscribers() < n
    {
        if std::time::Instant::now() >= end {
            bail!("the {n} echoes did not connect within 60 s");
        }
        sv.node
            .wait(Duration::from_millis(2))
            .map_err(|e| anyhow!("interrupted: {e:?}"))?;
    }

    let poses: Vec<PoseEntry> = (0..n)
        .map(|i| PoseEntry {
            x: i as f64,
            y: -(i as f64),
            theta: 0.5,
        })
        .collect();
    let mut stats = crate::roles::DriverStats::new(n, a);
    let mut seen = vec![false; n];
    let mut ticker = Ticker::new(a.rate_hz);
    for k in 0..a.warmup + a.steps {
        let tick = ticker.wait(&mut stats);
        let mut sample = publisher
            .loan_slice_uninit(n)
            .context("loaning a poses sample")?;
        let t_pub = monotonic_ns();
        *sample.user_header_mut() = PosesHeader {
            k,
            scenario_hash: 0,
            t: 0.0,
            t_publish_ns: t_pub,
            n: n as u32,
            _reserved: 0,
        };
        sample
            .write_from_slice(&poses)
            .send()
            .context("sending poses")?;
        notifier.notify().context("notifying poses")?;
        seen.iter_mut().for_each(|s| *s = false);
        let mut got = 0;
        let mut last = t_pub;
        let mut cmd_rx = Vec::with_capacity(n);
        while got < n {
            let ((), w) = wait_for(&listener, a.spin, a.timeout(), "commands", || {
                while let Some(s) = sub.receive().context("receiving a command")? {
                    let c = *s.payload();
                    let id = c.agent_id as usize;
                    if c.k == k && id < n && !seen[id] {
                        seen[id] = true;
                        got += 1;
                        let rx = monotonic_ns();
                        last = last.max(rx);
                        cmd_rx.push((c, rx));
                    }
                }
                Ok((got >= n).then_some(()))
            })?;
            stats.wakeups += w;
        }
        if k >= a.warmup {
            stats.record(t_pub, last, tick, &cmd_rx);
        }
    }
    stats.write(a)
}

/// One "agent": answers each poses sample with one command, no law.
pub fn echo(a: &EchoArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let sv = open(&a.prefix, n, &format!("echo-{}", a.id))?;
    let listener = sv
        .poses_ev
        .listener_builder()
        .create()
        .context("poses listener")?;
    let sub = sv
        .poses
        .subscriber_builder()
        .buffer_size(2)
        .create()
        .context("poses subscriber")?;
    let publisher = sv
        .cmds
        .publisher_builder()
        .create()
        .context("commands publisher")?;
    let notifier = sv
        .cmds_ev
        .notifier_builder()
        .create()
        .context("commands notifier")?;
    let mut copy: Vec<PoseEntry> = Vec::with_capacity(n);
    let mut last_k = None;
    let total = a.total_steps;
    loop {
        let ((k, t_wake), _) = wait_for(&listener, a.spin, a.timeout(), "poses", || {
            let mut newest = None;
            while let Some(s) = sub.receive().context("receiving poses")? {
                let k = s.user_header().k;
                if last_k.is_some_and(|l| k <= l) {
                    continue;
                }
                // A consumer reads the poses; copying them out is the least it does.
                copy.clear();
                copy.extend_from_slice(s.payload());
                newest = Some((k, monotonic_ns()));
            }
            Ok(newest)
        })?;
        last_k = Some(k);
        let cmd = CommandMsg {
            k,
            scenario_hash: 0,
            v: copy.first().map_or(0.0, |p| p.x),
            w: 0.0,
            t_wake_ns: t_wake,
            t_publish_ns: monotonic_ns(),
            agent_id: a.id as u32,
            _reserved: 0,
        };
        publisher.send_copy(cmd).context("sending a command")?;
        notifier.notify().context("notifying the command")?;
        if k + 1 >= total {
            return Ok(());
        }
    }
}
