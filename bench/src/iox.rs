//! The transport's own limit: a bare iceoryx2 round trip 1 → n → 1 with the fleet's payloads
//! and wake-up mechanism (pub-sub sample + event notify, the receiver sleeping in its
//! listener), and nothing else: no control law, no validation, no telemetry.
//!
//! With `--gate` the samples move exactly the same way, but the wake-ups go through the step
//! gate of `formation::ipc::wake` (one futex wake for all echoes, one back from the last),
//! instead of the event services: what the fleet would gain from the gate.

use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use formation::ipc::{AgentGate, PlantGate, Wait};
use formation::msg::{monotonic_ns, CommandMsg, PoseStateEntry, PosesHeader};
use formation::stats::LoopWindow;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::ipc;

use crate::baseline::{DriverArgs, EchoArgs, Ticker};

type S = ipc::Service;
type Poses = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    S,
    [PoseStateEntry],
    PosesHeader,
>;
type Cmds = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, CommandMsg, ()>;
type Events = iceoryx2::service::port_factory::event::PortFactory<S>;

pub(crate) struct Services {
    pub(crate) node: Node<S>,
    poses: Poses,
    poses_ev: Events,
    pub(crate) cmds: Cmds,
    cmds_ev: Events,
}

impl Services {
    /// The driver's poses publisher and commands subscriber.
    #[allow(clippy::type_complexity)]
    pub(crate) fn driver_ports(
        &self,
        n: usize,
    ) -> anyhow::Result<(
        Publisher<S, [PoseStateEntry], PosesHeader>,
        Subscriber<S, CommandMsg, ()>,
    )> {
        let publisher = self
            .poses
            .publisher_builder()
            .initial_max_slice_len(n)
            .create()
            .context("poses publisher")?;
        let sub = self
            .cmds
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .context("commands subscriber")?;
        Ok((publisher, sub))
    }

    /// An echo's poses subscriber.
    pub(crate) fn echo_subscriber(
        &self,
    ) -> anyhow::Result<Subscriber<S, [PoseStateEntry], PosesHeader>> {
        self.poses
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .context("poses subscriber")
    }

    /// An echo's commands publisher.
    pub(crate) fn echo_publisher(&self) -> anyhow::Result<Publisher<S, CommandMsg, ()>> {
        self.cmds
            .publisher_builder()
            .create()
            .context("commands publisher")
    }
}

pub(crate) fn open(prefix: &str, n: usize, name: &str) -> anyhow::Result<Services> {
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
        .publish_subscribe::<[PoseStateEntry]>()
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

/// Run name of the step gate under the config's prefix.
const GATE_RUN: &str = "bench";

/// How the driver wakes the echoes and is woken back.
// One value per process, never moved in a loop: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum DriverWake {
    /// The poses event service (one notify → n sends) and a listener on the commands event.
    Events {
        notifier: Notifier<S>,
        listener: Listener<S>,
    },
    /// The step gate.
    Gate(PlantGate),
}

/// The "plant" side: publishes `n` poses per step, collects `n` commands.
pub fn driver(a: &DriverArgs) -> anyhow::Result<()> {
    if let Some(data) = a.gate.board {
        return crate::board::driver(a, data);
    }
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let sv = open(&a.prefix, n, "driver")?;
    let (publisher, sub) = sv.driver_ports(n)?;
    let mut wake = if a.gate.on {
        let mut gate = PlantGate::create(&a.prefix, GATE_RUN, n as u32)
            .context("creating the step gate")?
            .with_spin(a.gate.spin());
        gate.set_yield_poll(a.gate.driver_yield_poll());
        DriverWake::Gate(gate)
    } else {
        DriverWake::Events {
            notifier: sv
                .poses_ev
                .notifier_builder()
                .create()
                .context("poses notifier")?,
            listener: sv
                .cmds_ev
                .listener_builder()
                .create()
                .context("commands listener")?,
        }
    };
    // Echoes create their last port (notifier; with the gate, the commands publisher) last:
    // once all exist, every echo is subscribed.
    let end = std::time::Instant::now() + Duration::from_secs(60);
    let last_ports = || {
        if a.gate.on {
            sv.cmds.dynamic_config().number_of_publishers()
        } else {
            sv.cmds_ev.dynamic_config().number_of_notifiers()
        }
    };
    while last_ports() < n || sv.poses.dynamic_config().number_of_subscribers() < n {
        if std::time::Instant::now() >= end {
            bail!("the {n} echoes did not connect within 60 s");
        }
        sv.node
            .wait(Duration::from_millis(2))
            .map_err(|e| anyhow!("interrupted: {e:?}"))?;
    }

    let poses = pose_states(n);
    let mut stats = crate::baseline::DriverStats::new(n, a);
    let mut seen = vec![false; n];
    let mut ticker = Ticker::new(a.rate_hz);
    let mut cmd_rx = Vec::with_capacity(n);
    for k in 0..a.warmup + a.steps {
        stats.begin(k);
        let tick = ticker.wait(&mut stats);
        if let DriverWake::Gate(gate) = &mut wake {
            // Before the sample can reach an echo, so that its arrival counts.
            gate.arm(k, 0..n as u32).context("arming the fan-in")?;
        }
        let t_pub = send_poses(&publisher, k, &poses)?;
        seen.iter_mut().for_each(|s| *s = false);
        let mut got = 0;
        let mut last = t_pub;
        cmd_rx.clear();
        let mut drain = |got: &mut usize| -> anyhow::Result<bool> {
            *got = take_commands(&sub, k, &mut seen, &mut cmd_rx, &mut last)?;
            Ok(*got >= n)
        };
        match &wake {
            DriverWake::Events { notifier, listener } => {
                notifier.notify().context("notifying poses")?;
                while got < n {
                    let ((), w) = wait_for(listener, a.spin, a.timeout(), "commands", || {
                        Ok(drain(&mut got)?.then_some(()))
                    })?;
                    stats.wakeups += w;
                }
            }
            DriverWake::Gate(gate) => {
                release_and_wait(gate, k, a.timeout(), &mut stats.wakeups)?;
                // Every echo sent its command before it arrived.
                if !drain(&mut got)? {
                    bail!("step {k}: all {n} echoes arrived, but only {got} commands came");
                }
            }
        }
        if k >= a.warmup {
            stats.record(t_pub, last, tick, &cmd_rx);
        }
    }
    stats.write(a)
}

/// How an echo is woken.
#[allow(clippy::large_enum_variant)]
enum EchoWake {
    Events(Listener<S>, Notifier<S>),
    Gate(AgentGate),
}

/// One "agent": answers each poses sample with one command, no law.
pub fn echo(a: &EchoArgs) -> anyhow::Result<()> {
    if let Some(data) = a.gate.board {
        return crate::board::echo(a, data);
    }
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let sv = open(&a.prefix, n, &format!("echo-{}", a.id))?;
    let gate = if a.gate.on {
        let mut gate = AgentGate::open(&a.prefix, GATE_RUN, a.id as u32)
            .context("opening the step gate")?
            .with_spin(a.gate.spin());
        gate.set_yield_poll(a.gate.echo_yield_poll());
        Some(gate)
    } else {
        None
    };
    let listener = match gate {
        None => Some(
            sv.poses_ev
                .listener_builder()
                .create()
                .context("poses listener")?,
        ),
        Some(_) => None,
    };
    let sub = sv.echo_subscriber()?;
    let publisher = sv.echo_publisher()?;
    let wake = match (gate, listener) {
        (Some(gate), _) => EchoWake::Gate(gate),
        (None, Some(listener)) => EchoWake::Events(
            listener,
            sv.cmds_ev
                .notifier_builder()
                .create()
                .context("commands notifier")?,
        ),
        (None, None) => bail!("an echo needs a listener or a gate"),
    };
    let mut copy: Vec<PoseStateEntry> = Vec::with_capacity(n);
    let mut last_k = None;
    let total = a.total_steps;
    let mut window = LoopWindow::default();
    loop {
        let mut poll = || newest_poses(&sub, last_k, &mut copy);
        let (k, t_wake) = match &wake {
            EchoWake::Events(listener, _) => {
                wait_for(listener, a.spin, a.timeout(), "poses", poll)?.0
            }
            EchoWake::Gate(gate) => loop {
                // The token before the check: a release after it ends the wait at once.
                let token = gate.token();
                if let Some(v) = poll()? {
                    break v;
                }
                if gate
                    .wait(token, a.timeout())
                    .context("waiting for a step")?
                    == Wait::TimedOut
                {
                    bail!("nothing on poses for {:.0} s", a.timeout().as_secs_f64());
                }
            },
        };
        window.step();
        last_k = Some(k);
        let cmd = echo_command(k, a.id, &copy, t_wake);
        publisher.send_copy(cmd).context("sending a command")?;
        match &wake {
            EchoWake::Events(_, notifier) => {
                notifier.notify().context("notifying the command")?;
            }
            EchoWake::Gate(gate) => {
                gate.arrive(k).context("arriving")?;
            }
        }
        if k + 1 >= total {
            return a.write_stats(&mut window);
        }
    }
}

/// The poses every iceoryx2 driver sends, as the fleet's entries.
pub(crate) fn pose_states(n: usize) -> Vec<PoseStateEntry> {
    crate::baseline::poses(n)
        .into_iter()
        .map(|pose| PoseStateEntry {
            pose,
            ..PoseStateEntry::default()
        })
        .collect()
}

/// The header of step `k`'s poses of `n` robots, published at `t_publish_ns`.
pub(crate) fn poses_header(k: u64, n: usize, t_publish_ns: u64) -> PosesHeader {
    PosesHeader {
        k,
        scenario_hash: 0,
        t: 0.0,
        t_publish_ns,
        epoch: 0,
        n: n as u32,
        _reserved: 0,
    }
}

/// Publishes step `k`'s `poses`; returns their publish time, taken once the sample is loaned
/// (the loan is not part of the loop latency).
pub(crate) fn send_poses(
    publisher: &Publisher<S, [PoseStateEntry], PosesHeader>,
    k: u64,
    poses: &[PoseStateEntry],
) -> anyhow::Result<u64> {
    let mut sample = publisher
        .loan_slice_uninit(poses.len())
        .context("loaning a poses sample")?;
    let t_pub = monotonic_ns();
    *sample.user_header_mut() = poses_header(k, poses.len(), t_pub);
    sample
        .write_from_slice(poses)
        .send()
        .context("sending poses")?;
    Ok(t_pub)
}

/// Releases step `k` on the gate and sleeps until every echo has arrived, counting wake-ups.
pub(crate) fn release_and_wait(
    gate: &PlantGate,
    k: u64,
    timeout: Duration,
    wakeups: &mut u64,
) -> anyhow::Result<()> {
    gate.release(k).context("releasing the step")?;
    loop {
        *wakeups += 1;
        match gate
            .wait_arrivals(k, timeout)
            .context("waiting for the echoes")?
        {
            Wait::Ready | Wait::Late(_) => return Ok(()),
            Wait::Interrupted => {}
            Wait::TimedOut => bail!(
                "step {k}: echoes {:?} did not arrive within {:.0} s",
                gate.missing(k),
                timeout.as_secs_f64()
            ),
        }
    }
}

/// Takes every buffered command, keeping the first of each echo for step `k` in `cmd_rx` with
/// its receive time (`last`: the latest); returns how many echoes have answered.
pub(crate) fn take_commands(
    sub: &Subscriber<S, CommandMsg, ()>,
    k: u64,
    seen: &mut [bool],
    cmd_rx: &mut Vec<(CommandMsg, u64)>,
    last: &mut u64,
) -> anyhow::Result<usize> {
    while let Some(s) = sub.receive().context("receiving a command")? {
        let c = *s.payload();
        let id = c.agent_id as usize;
        if c.k == k && id < seen.len() && !seen[id] {
            seen[id] = true;
            let rx = monotonic_ns();
            *last = (*last).max(rx);
            cmd_rx.push((c, rx));
        }
    }
    Ok(cmd_rx.len())
}

/// Takes every buffered poses sample and copies the newest one after `last_k` into `copy`;
/// its step and the time it was taken.
pub(crate) fn newest_poses(
    sub: &Subscriber<S, [PoseStateEntry], PosesHeader>,
    last_k: Option<u64>,
    copy: &mut Vec<PoseStateEntry>,
) -> anyhow::Result<Option<(u64, u64)>> {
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
}

/// An echo's answer to step `k`: no law, the first pose's x as its speed.
pub(crate) fn echo_command(
    k: u64,
    id: usize,
    poses: &[PoseStateEntry],
    t_wake_ns: u64,
) -> CommandMsg {
    CommandMsg {
        k,
        scenario_hash: 0,
        v: poses.first().map_or(0.0, |p| p.pose.x),
        w: 0.0,
        t_wake_ns,
        t_publish_ns: monotonic_ns(),
        agent_id: id as u32,
        _reserved: 0,
    }
}
