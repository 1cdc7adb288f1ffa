//! `formation-ros2 expose`: the simulated fleet seen from ROS 2.
//!
//! Every robot's pose goes out as `nav_msgs/msg/Odometry` on `/<ns_i>/odom` once per step
//! (read as a monitor reads it: the plant never waits for this process). For each robot
//! named by `--control`, this process joins the fleet as that robot's agent and answers each
//! step's poses with the newest `geometry_msgs/msg/Twist` from `/<ns_i>/cmd_vel`; a robot
//! whose ROS controller has been silent for `--cmd-timeout` gets no command, so the plant
//! holds and then stops it like any silent controller.

use crate::msgs::{self, Odometry, Time, Twist};
use crate::node::{open_session, Graph, RosPublisher, ZenohOptions};
use crate::rmw;
use anyhow::Context;
use formation::app::Loaded;
use formation::ipc::{AgentPorts, FleetSpec, IpcError, MonitorPorts, Reads};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Everything `expose` is told.
#[derive(Debug, Clone)]
pub struct ExposeOptions {
    /// The fleet.
    pub spec: FleetSpec,
    /// ROS namespace of robot i.
    pub namespaces: Vec<String>,
    /// Odometry topic, relative to each namespace.
    pub odom_topic: String,
    /// Command topic, relative to each namespace.
    pub cmd_topic: String,
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// How to join the ROS 2 network.
    pub zenoh: ZenohOptions,
    /// 0-based ids of the robots controlled from ROS.
    pub control: Vec<usize>,
    /// Age beyond which a cmd_vel is no longer used.
    pub cmd_timeout: Duration,
    /// How long to wait for the plant's first poses.
    pub start_timeout: Duration,
    /// Where to write the counts (JSON).
    pub stats_json: Option<PathBuf>,
}

/// The newest cmd_vel of one robot.
#[derive(Debug, Default)]
struct Latest {
    twist: Option<(Twist, Instant)>,
    received: u64,
    malformed: u64,
}

/// What one controlled robot's agent did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControlReport {
    /// 1-based robot id.
    pub robot: usize,
    /// cmd_vel messages received.
    pub cmd_vel_received: u64,
    /// cmd_vel messages that did not decode (dropped).
    pub cmd_vel_malformed: u64,
    /// Steps answered with a command.
    pub commands_sent: u64,
    /// Steps left unanswered because the newest cmd_vel was older than --cmd-timeout.
    pub steps_without_fresh_cmd_vel: u64,
}

/// What an `expose` run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ExposeReport {
    /// Steps whose odometry was published.
    pub odom_steps: u64,
    /// Per controlled robot.
    pub control: Vec<ControlReport>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Publishes the fleet's odometry and serves the controlled robots until the last step, the
/// plant's disappearance or a signal.
pub fn run(loaded: Loaded, opts: ExposeOptions) -> anyhow::Result<()> {
    let n = loaded.model.n();
    let last_step = loaded.scenario.steps();
    let session = open_session(&opts.zenoh)?;
    let mut graph = Graph::new(session, opts.domain);
    let mut nodes = Vec::new();
    let mut odom = Vec::with_capacity(n);
    let mut subs = Vec::new();
    let mut latest = Vec::new();
    for (i, ns) in opts.namespaces.iter().enumerate() {
        let node = graph.node(ns, "formation_sim")?;
        let publisher = graph.publisher(&node, &opts.odom_topic, rmw::ODOMETRY)?;
        tracing::info!("robot {}: odometry on {}", i + 1, publisher.fqn);
        odom.push((
            node.info.namespace.trim_start_matches('/').to_owned(),
            publisher,
        ));
        if opts.control.contains(&i) {
            let cell = Arc::new(Mutex::new(Latest::default()));
            let sink = Arc::clone(&cell);
            let sub = graph.subscribe(&node, &opts.cmd_topic, rmw::TWIST, move |p, _| {
                let mut l = lock(&sink);
                match msgs::decode::<Twist>(p) {
                    Ok(t) if t.linear.x.is_finite() && t.angular.z.is_finite() => {
                        l.twist = Some((t, Instant::now()));
                        l.received += 1;
                    }
                    _ => l.malformed += 1,
                }
            })?;
            tracing::info!("robot {}: controlled from {}", i + 1, sub.fqn);
            subs.push(sub);
            latest.push((i, cell));
        }
        nodes.push(node);
    }

    let mut agents = Vec::new();
    for (i, cell) in &latest {
        let (i, cell) = (*i, Arc::clone(cell));
        let spec = opts.spec.clone();
        let (cmd_timeout, start_timeout) = (opts.cmd_timeout, opts.start_timeout);
        agents.push(
            std::thread::Builder::new()
                .name(format!("agent-{}", i + 1))
                .spawn(move || serve_robot(&spec, i, &cell, last_step, cmd_timeout, start_timeout))
                .context("starting an agent thread")?,
        );
    }

    let mut report = ExposeReport::default();
    let odom_result = publish_odometry(&opts, &mut odom, last_step, &mut report);
    for a in agents {
        match a.join() {
            Ok(Ok(c)) => report.control.push(c),
            Ok(Err(e)) => tracing::error!("{e:#}"),
            Err(_) => tracing::error!("an agent thread panicked"),
        }
    }
    for (i, cell) in &latest {
        let l = lock(cell);
        if let Some(c) = report.control.iter_mut().find(|c| c.robot == i + 1) {
            c.cmd_vel_received = l.received;
            c.cmd_vel_malformed = l.malformed;
        }
    }
    for c in &report.control {
        tracing::info!(
            "robot {}: {} cmd_vel received ({} malformed), {} commands sent, {} step(s) without a fresh cmd_vel",
            c.robot,
            c.cmd_vel_received,
            c.cmd_vel_malformed,
            c.commands_sent,
            c.steps_without_fresh_cmd_vel
        );
    }
    if let Some(path) = &opts.stats_json {
        let json = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    drop(subs);
    drop(nodes);
    odom_result
}

/// The odometry loop: a monitor of the fleet's poses (woken on the poses' own cadence by
/// polling at half the control period, since monitors are woken only every 16 steps).
fn publish_odometry(
    opts: &ExposeOptions,
    odom: &mut [(String, RosPublisher)],
    last_step: u64,
    report: &mut ExposeReport,
) -> anyhow::Result<()> {
    // Poses and telemetry: a commands subscriber would cost every agent a delivery per step.
    let reads = Reads {
        poses: true,
        commands: false,
    };
    let mut ports = MonitorPorts::create_reading(&opts.spec, reads)
        .with_context(|| format!("watching fleet '{}'", opts.spec.run))?;
    let n = odom.len();
    let mut speeds = vec![(0.0, 0.0); n];
    let poll = Duration::from_millis(2);
    let start = Instant::now();
    let mut last_seen = None::<Instant>;
    loop {
        if ports.node().wait(poll).is_err() {
            return Ok(());
        }
        while let Some(rec) = ports.try_recv_telemetry().context("receiving telemetry")? {
            for (s, r) in speeds.iter_mut().zip(&rec.robots) {
                *s = (r.v, r.w);
            }
        }
        let mut frames = Vec::new();
        while let Some(frame) = ports.try_recv_poses().context("receiving poses")? {
            frames.push((frame.header.k, frame.poses.clone()));
        }
        if frames.is_empty() {
            let since = last_seen.unwrap_or(start);
            let limit = if last_seen.is_some() {
                Duration::from_secs(5)
            } else {
                opts.start_timeout
            };
            if since.elapsed() > limit {
                anyhow::bail!(
                    "no poses from the plant of fleet '{}' for {:.0} s",
                    opts.spec.run,
                    limit.as_secs_f64()
                );
            }
            continue;
        }
        last_seen = Some(Instant::now());
        for (k, poses) in frames {
            let stamp = Time::from_unix_ns(rmw::unix_ns());
            for (((ns, publisher), p), (v, w)) in odom.iter_mut().zip(&poses).zip(&speeds) {
                let msg = Odometry::planar(
                    stamp,
                    "world",
                    &format!("{ns}/base_link"),
                    p.pose.x,
                    p.pose.y,
                    p.pose.theta,
                    *v,
                    *w,
                );
                publisher.put(&msg)?;
            }
            report.odom_steps += 1;
            if k >= last_step {
                tracing::info!("last step {k} published");
                return Ok(());
            }
        }
    }
}

/// Robot `i`'s agent: answers each step's poses with the newest fresh cmd_vel.
fn serve_robot(
    spec: &FleetSpec,
    i: usize,
    cell: &Mutex<Latest>,
    last_step: u64,
    cmd_timeout: Duration,
    start_timeout: Duration,
) -> anyhow::Result<ControlReport> {
    let id = u32::try_from(i).context("robot id")?;
    let mut ports = AgentPorts::create(spec, id).with_context(|| {
        format!(
            "robot {} joining fleet '{}' as its controller",
            i + 1,
            spec.run
        )
    })?;
    ports.set_last_step(last_step);
    let mut report = ControlReport {
        robot: i + 1,
        ..ControlReport::default()
    };
    let mut timeout = start_timeout;
    loop {
        let k = match ports.wait_poses(Some(timeout)) {
            Ok(Some(_)) => match ports.last_poses() {
                Some(f) => f.header.k,
                None => continue,
            },
            Ok(None) => anyhow::bail!(
                "robot {}: no poses from the plant of fleet '{}' for {:.1} s",
                i + 1,
                spec.run,
                timeout.as_secs_f64()
            ),
            Err(IpcError::Interrupted { .. }) => return Ok(report),
            Err(e) => return Err(e).context("waiting for poses"),
        };
        timeout = Duration::from_secs(5);
        let fresh = lock(cell)
            .twist
            .filter(|(_, at)| at.elapsed() <= cmd_timeout)
            .map(|(t, _)| t);
        match fresh {
            Some(t) => {
                ports
                    .publish_command(k, t.linear.x, t.angular.z)
                    .context("publishing the command")?;
                report.commands_sent += 1;
            }
            None => report.steps_without_fresh_cmd_vel += 1,
        }
        if k >= last_step {
            // As formation-agent: keep the ports a moment so the plant reads the last command.
            let _ = ports.node().wait(Duration::from_millis(500));
            return Ok(report);
        }
    }
}
