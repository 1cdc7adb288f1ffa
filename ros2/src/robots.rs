//! `formation-ros2 robots`: real ROS 2 robots replace the plant.
//!
//! This process takes the plant's ports (the same iceoryx2 services and wire types as
//! `formation-plant`), so unchanged `formation-agent` processes drive the robots: at every
//! tick it publishes the robots' newest poses (from their `odom` or `Pose2D` topic) as the
//! poses of step k, collects the agents' commands of step k until the next tick, and sends
//! each robot its clamped command as a `geometry_msgs/msg/Twist` on its `cmd_vel`. The robots
//! integrate on their own clocks; nothing here integrates.

use crate::msgs::{self, Odometry, Pose2D, Twist};
use crate::node::{open_session, Graph, RosPublisher, RosSubscription, ZenohOptions};
use crate::report::{Hist, RobotReport, RunReport};
use crate::rmw::{self, Attachment, RosType};
use anyhow::{bail, Context};
use formation::app::Loaded;
use formation::engine::{self, Driver, Flow, Settled, StepEngine, StepView};
use formation::ipc::{FleetSpec, IpcError, PlantPorts};
use formation::kinematics::{nearest_equivalent_angle, Command, Pose};
use formation::membership::{self, Change, Membership};
use formation::msg::{
    monotonic_ns, PoseEntry, PoseStateEntry, StepRobotEntry, FLAG_CLAMPED_V, FLAG_CLAMPED_W,
    FLAG_STOPPED,
};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Which message carries a robot's pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseSource {
    /// `nav_msgs/msg/Odometry` (yaw from the quaternion).
    Odom,
    /// `geometry_msgs/msg/Pose2D`.
    Pose2d,
}

impl PoseSource {
    /// The ROS type.
    pub fn ros_type(self) -> RosType {
        match self {
            PoseSource::Odom => rmw::ODOMETRY,
            PoseSource::Pose2d => rmw::POSE2D,
        }
    }

    /// (x, y, wrapped heading) of a payload.
    fn decode(self, payload: &[u8]) -> Result<(f64, f64, f64), msgs::CdrError> {
        Ok(match self {
            PoseSource::Odom => {
                let o: Odometry = msgs::decode(payload)?;
                let p = o.pose.pose;
                (p.position.x, p.position.y, p.orientation.yaw())
            }
            PoseSource::Pose2d => {
                let p: Pose2D = msgs::decode(payload)?;
                (p.x, p.y, p.theta)
            }
        })
    }
}

/// Everything `robots` is told.
#[derive(Debug, Clone)]
pub struct RobotsOptions {
    /// The fleet (prefix, run, n, scenario hash).
    pub spec: FleetSpec,
    /// ROS namespace of robot i (index i).
    pub namespaces: Vec<String>,
    /// Pose message type.
    pub pose: PoseSource,
    /// Pose topic, relative to each namespace.
    pub pose_topic: String,
    /// Command topic, relative to each namespace.
    pub cmd_topic: String,
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// How to join the ROS 2 network.
    pub zenoh: ZenohOptions,
    /// Wall-clock tick period.
    pub period: Duration,
    /// Consecutive misses after which a robot is stopped.
    pub stop_after_misses: u32,
    /// How long to wait for the agents and every robot's first pose.
    pub connect_timeout: Duration,
    /// A robot whose newest pose is older than this is stopped (v = ω = 0) until it reports.
    pub pose_timeout: Duration,
    /// Whether a recorder must be attached before time starts.
    pub wait_recorder: bool,
    /// Where to write the run's report (JSON).
    pub stats_json: Option<PathBuf>,
}

/// What the pose subscription of one robot has seen.
struct Tracked {
    /// Newest pose, heading unwrapped against the previous one.
    pose: Option<Pose>,
    /// When it arrived.
    t_receive: Option<Instant>,
    /// The heading the scenario expects first (its initial pose), to pick the first turn.
    expected_theta: f64,
    received: u64,
    malformed: u64,
    untimed: u64,
    /// The robot's source timestamp → received here [ns, UNIX clocks of both hosts].
    transit: Hist,
}

fn on_pose(t: &Mutex<Tracked>, source: PoseSource, payload: &[u8], att: Option<Attachment>) {
    let now_unix = rmw::unix_ns();
    let now = Instant::now();
    let mut t = t.lock().unwrap_or_else(PoisonError::into_inner);
    let Ok((x, y, yaw)) = source.decode(payload) else {
        t.malformed += 1;
        return;
    };
    if !(x.is_finite() && y.is_finite() && yaw.is_finite()) {
        t.malformed += 1;
        return;
    }
    let near = t.pose.map_or(t.expected_theta, |p| p.theta);
    t.pose = Some(Pose::new(x, y, nearest_equivalent_angle(yaw, near)));
    t.t_receive = Some(now);
    t.received += 1;
    match att {
        Some(a) => t.transit.record_ns(now_unix - a.timestamp_ns),
        None => t.untimed += 1,
    }
}

/// One robot: its ROS side and the plant's bookkeeping of its controller.
struct Robot {
    namespace: String,
    tracked: Arc<Mutex<Tracked>>,
    cmd: RosPublisher,
    _pose_sub: RosSubscription,
    /// Deadline misses of its controller so far (the plant's [`Membership`] counts them).
    misses: u64,
    lost: bool,
    lost_steps: u64,
    pose_age: Hist,
    cmd_out: Hist,
    cmd_latency: Hist,
}

/// Waits until every robot has reported a pose, or `timeout`; names the silent ones.
fn wait_first_poses(
    robots: &[Robot],
    ports: &PlantPorts,
    timeout: Duration,
) -> anyhow::Result<bool> {
    let end = Instant::now() + timeout;
    loop {
        let silent: Vec<&str> = robots
            .iter()
            .filter(|r| lock(&r.tracked).pose.is_none())
            .map(|r| r.namespace.as_str())
            .collect();
        if silent.is_empty() {
            return Ok(true);
        }
        if Instant::now() >= end {
            bail!(
                "no pose within {:.0} s from robot(s) {}: is the robot driver up, on ROS_DOMAIN_ID \
                 and RMW_IMPLEMENTATION=rmw_zenoh_cpp, and reachable through the Zenoh endpoints given?",
                timeout.as_secs_f64(),
                silent.join(", ")
            );
        }
        if ports.node().wait(Duration::from_millis(20)).is_err() {
            return Ok(false);
        }
    }
}

fn lock(t: &Mutex<Tracked>) -> std::sync::MutexGuard<'_, Tracked> {
    t.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Serves the agents with real robots until the scenario's last step or a signal; the robots
/// are sent v = ω = 0 when it ends, however it ends.
pub fn run(loaded: Loaded, opts: RobotsOptions) -> anyhow::Result<()> {
    let Loaded {
        scenario,
        model,
        mut plant,
    } = loaded;
    let n = model.n();
    if opts.namespaces.len() != n {
        return Err(formation::app::AppError::BadInput(format!(
            "--namespaces: {} given, but {} has {n} robots (one namespace per robot, in id order)",
            opts.namespaces.len(),
            scenario.origin()
        ))
        .into());
    }
    let steps = scenario.steps();
    if !scenario.disturbances.is_empty() {
        tracing::warn!(
            "{} scheduled disturbance(s) of {} are not applied: software cannot move a real \
             robot (push it by hand instead)",
            scenario.disturbances.len(),
            scenario.origin()
        );
    }
    let session = open_session(&opts.zenoh)?;
    let mut graph = Graph::new(session, opts.domain);
    let mut robots = Vec::with_capacity(n);
    let mut nodes = Vec::with_capacity(n);
    for (i, ns) in opts.namespaces.iter().enumerate() {
        let node = graph.node(ns, "formation_plant")?;
        let tracked = Arc::new(Mutex::new(Tracked {
            pose: None,
            t_receive: None,
            expected_theta: plant.poses[i].theta,
            received: 0,
            malformed: 0,
            untimed: 0,
            transit: Hist::default(),
        }));
        let sink = Arc::clone(&tracked);
        let source = opts.pose;
        let pose_sub =
            graph.subscribe(&node, &opts.pose_topic, source.ros_type(), move |p, a| {
                on_pose(&sink, source, p, a);
            })?;
        let cmd = graph.publisher(&node, &opts.cmd_topic, rmw::TWIST)?;
        tracing::info!(
            "robot {}: commands on {}, poses from {} ({})",
            i + 1,
            cmd.fqn,
            pose_sub.fqn,
            source.ros_type().ros_name
        );
        robots.push(Robot {
            namespace: node.info.namespace.clone(),
            tracked,
            cmd,
            _pose_sub: pose_sub,
            misses: 0,
            lost: false,
            lost_steps: 0,
            pose_age: Hist::default(),
            cmd_out: Hist::default(),
            cmd_latency: Hist::default(),
        });
        nodes.push(node);
    }

    let mut ports = PlantPorts::create(&opts.spec)
        .with_context(|| format!("taking the plant's place in fleet '{}'", opts.spec.run))?;
    ports.set_telemetry_wake_every(16);
    tracing::info!(
        "fleet '{}' (prefix {}): waiting for {n} agent(s) and the robots' first poses…",
        opts.spec.run,
        opts.spec.prefix
    );
    let result = serve(&mut ports, &mut robots, &model, &mut plant, steps, &opts);
    // Whatever happened, the robots stop: a robot driver keeps its last cmd_vel otherwise.
    for r in &mut robots {
        if let Err(e) = r.cmd.put(&Twist::unicycle(0.0, 0.0)) {
            tracing::warn!("could not send the stop command to {}: {e:#}", r.namespace);
        }
    }
    // Give Zenoh a moment to flush the stop commands before the session closes.
    std::thread::sleep(Duration::from_millis(100));
    let outcome = result?;
    if let Some(path) = &opts.stats_json {
        let report = RunReport {
            mode: "robots".into(),
            n,
            steps: outcome.steps,
            rate_hz: 1.0 / opts.period.as_secs_f64(),
            elapsed_s: outcome.elapsed_s,
            loop_latency_us: outcome.loop_latency.percentiles_us(),
            robots: robots.iter().map(robot_report).collect(),
        };
        let json = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    drop(nodes);
    Ok(())
}

fn robot_report(r: &Robot) -> RobotReport {
    let t = lock(&r.tracked);
    RobotReport {
        namespace: r.namespace.clone(),
        poses_received: t.received,
        malformed: t.malformed,
        untimed: t.untimed,
        pose_transit_us: t.transit.percentiles_us(),
        pose_age_us: r.pose_age.percentiles_us(),
        command_latency_us: r.cmd_latency.percentiles_us(),
        command_out_us: r.cmd_out.percentiles_us(),
        misses: r.misses,
        lost_steps: r.lost_steps,
    }
}

struct Outcome {
    steps: u64,
    elapsed_s: f64,
    loop_latency: Hist,
}

fn serve(
    ports: &mut PlantPorts,
    robots: &mut [Robot],
    model: &formation::sim::FleetModel,
    plant: &mut formation::sim::PlantState,
    steps: u64,
    opts: &RobotsOptions,
) -> anyhow::Result<Outcome> {
    let n = robots.len();
    let mut outcome = Outcome {
        steps: 0,
        elapsed_s: 0.0,
        loop_latency: Hist::default(),
    };
    match ports.wait_for_agents(opts.connect_timeout) {
        Ok(true) => {}
        Ok(false) => bail!(
            "only {} of {n} agents connected within {:.0} s",
            ports.agents_connected(),
            opts.connect_timeout.as_secs_f64()
        ),
        Err(IpcError::Interrupted { .. }) => return Ok(outcome),
        Err(e) => return Err(e).context("waiting for agents"),
    }
    if !wait_first_poses(robots, ports, opts.connect_timeout)? {
        return Ok(outcome);
    }
    if opts.wait_recorder {
        match ports.wait_for_recorder(opts.connect_timeout) {
            Ok(true) => {}
            Ok(false) => bail!(
                "no recorder attached within {:.0} s",
                opts.connect_timeout.as_secs_f64()
            ),
            Err(IpcError::Interrupted { .. }) => return Ok(outcome),
            Err(e) => return Err(e).context("waiting for the recorder"),
        }
    }
    tracing::info!(
        "all {n} agents and robots are there; time starts (real time at {:.1} Hz, {} steps)",
        1.0 / opts.period.as_secs_f64(),
        steps + 1
    );
    // The scenario's pushes and leave/join events are not applied: software cannot move a
    // real robot, and parking one is an operator's decision on the robot's side.
    let start = std::mem::replace(plant, formation::sim::PlantState::new(Vec::new()));
    let members = Membership::new(n, opts.stop_after_misses);
    let mut engine = StepEngine::new(model, start, &[], &[], members).physical();
    let mut driver = RealRobots {
        ports: &mut *ports,
        robots: &mut *robots,
        opts,
        t0: Instant::now(),
        schedule: formation::ticks::Schedule::new(opts.period),
        deadline: Instant::now(),
        t_pub: 0,
        t_done: 0,
        entries: vec![PoseStateEntry::default(); n],
        telemetry: vec![StepRobotEntry::default(); n],
        perturbs: Vec::new(),
        set: None,
        loop_latency: Hist::default(),
    };
    let ended = engine::run(&mut engine, &mut driver, steps);
    let t0 = driver.t0;
    if driver.schedule.slips() > 0 {
        tracing::warn!(
            "{} tick(s) started more than one period late: the schedule moved on by {:.1} ms in \
             all, and each of those steps got a whole period",
            driver.schedule.slips(),
            driver.schedule.slipped().as_secs_f64() * 1e3
        );
    }
    outcome.loop_latency = std::mem::take(&mut driver.loop_latency);
    for (i, r) in robots.iter_mut().enumerate() {
        r.misses = engine.members().misses(i);
    }
    *plant = engine.into_plant();
    outcome.steps = ended?.steps;
    ports.wake_monitors().context("waking the monitors")?;
    outcome.elapsed_s = t0.elapsed().as_secs_f64();
    let misses: Vec<String> = robots
        .iter()
        .enumerate()
        .filter(|(_, r)| r.misses > 0)
        .map(|(i, r)| format!("robot {}: {}", i + 1, r.misses))
        .collect();
    tracing::info!(
        "ran {} of {} steps in {:.2} s; deadline misses: {}",
        outcome.steps,
        steps + 1,
        outcome.elapsed_s,
        if misses.is_empty() {
            "none".to_owned()
        } else {
            misses.join(", ")
        }
    );
    for (i, r) in robots.iter().enumerate() {
        let t = lock(&r.tracked);
        let transit = t.transit.percentiles_us();
        let age = r.pose_age.percentiles_us();
        tracing::info!(
            "robot {} ({}): {} poses ({} malformed, {} without attachment); pose transit p50 {:.0} µs, \
             pose age at publish p50 {:.0} µs, p99 {:.0} µs; {} step(s) without a fresh pose",
            i + 1,
            r.namespace,
            t.received,
            t.malformed,
            t.untimed,
            transit.p50,
            age.p50,
            age.p99,
            r.lost_steps
        );
    }
    Ok(outcome)
}

/// The [`Driver`] of real robots: the poses are the robots' newest reports, the commands go
/// out as `cmd_vel`; the engine's policy and clamp are the simulated plant's.
struct RealRobots<'a> {
    ports: &'a mut PlantPorts,
    robots: &'a mut [Robot],
    opts: &'a RobotsOptions,
    t0: Instant,
    /// The tick schedule, moved on after a stall (see [`formation::ticks`]).
    schedule: formation::ticks::Schedule,
    /// When the current step's commands are due.
    deadline: Instant,
    t_pub: u64,
    t_done: u64,
    entries: Vec<PoseStateEntry>,
    telemetry: Vec<StepRobotEntry>,
    perturbs: Vec<formation::msg::PerturbMsg>,
    set: Option<formation::ipc::CommandSet>,
    loop_latency: Hist,
}

impl Driver for RealRobots<'_> {
    type Error = anyhow::Error;

    fn requests(&mut self, engine: &mut StepEngine<'_>) -> anyhow::Result<()> {
        let k = engine.view().k;
        let step = (k, engine.model().t(k));
        let poses_now: Vec<PoseEntry> = engine
            .poses()
            .iter()
            .map(|p| PoseEntry {
                x: p.x,
                y: p.y,
                theta: p.theta,
            })
            .collect();
        self.perturbs.clear();
        self.ports
            .recv_perturbs(step, &poses_now, &mut self.perturbs)
            .context("receiving perturb requests")?;
        for p in &self.perturbs {
            let i = p.agent_id as usize;
            self.ports
                .answer_perturb(
                    p,
                    step,
                    poses_now.get(i).copied().unwrap_or_default(),
                    formation::msg::PerturbStatus::NotSupported,
                    &format!(
                        "step {k}: request {} for robot {}: software cannot move a real robot",
                        p.request_id,
                        i + 1
                    ),
                )
                .context("answering a perturb request")?;
        }
        Ok(())
    }

    fn tick(&mut self, k: u64) -> anyhow::Result<Flow> {
        let now = Instant::now();
        let tick = self.schedule.tick(k, now - self.t0);
        self.deadline = self.t0 + tick.deadline;
        if let Some(left) = (self.t0 + tick.at).checked_duration_since(now) {
            if self.ports.node().wait(left).is_err() {
                return Ok(Flow::Stop);
            }
        }
        Ok(Flow::Go)
    }

    fn observe(&mut self, engine: &mut StepEngine<'_>) -> anyhow::Result<()> {
        let k = engine.view().k;
        let now = Instant::now();
        for (i, r) in self.robots.iter_mut().enumerate() {
            let t = lock(&r.tracked);
            // `wait_first_poses` saw every robot report, so `pose` is set.
            let p = t.pose.unwrap_or(engine.poses()[i]);
            let age = t.t_receive.map_or(Duration::MAX, |at| now - at);
            drop(t);
            engine.observe(i, p);
            r.pose_age
                .record_ns(i64::try_from(age.as_nanos()).unwrap_or(i64::MAX));
            let lost = age > self.opts.pose_timeout;
            if lost != r.lost {
                if lost {
                    tracing::warn!(
                        "step {k}: robot {} ({}) sent no pose for {:.0} ms: stopped until it reports again",
                        i + 1,
                        r.namespace,
                        age.as_secs_f64() * 1e3
                    );
                } else {
                    tracing::info!("step {k}: robot {} ({}) reports again", i + 1, r.namespace);
                }
                r.lost = lost;
            }
        }
        Ok(())
    }

    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> anyhow::Result<Flow> {
        for ((e, p), &s) in self.entries.iter_mut().zip(step.poses).zip(step.states) {
            *e = PoseStateEntry::new(p.x, p.y, p.theta, s);
        }
        self.t_pub = self
            .ports
            .publish_poses(step.k, step.t, step.epoch, &self.entries)
            .context("publishing poses")?;
        let set = match self.ports.wait_commands(Some(self.deadline)) {
            Ok(s) => s.clone(),
            Err(IpcError::Interrupted { .. }) => return Ok(Flow::Stop),
            Err(e) => return Err(e).context("collecting commands"),
        };
        self.t_done = monotonic_ns();
        for (a, c) in answers.iter_mut().zip(&set.commands) {
            *a = c.map(|c| Command::new(c.v, c.w));
        }
        self.set = Some(set);
        Ok(Flow::Go)
    }

    fn record(&mut self, step: &Settled<'_>) -> anyhow::Result<()> {
        let Some(set) = self.set.take() else {
            bail!("step {}: settled without an exchange", step.k);
        };
        let k = step.k;
        let mut latest = self.t_pub;
        for (i, r) in self.robots.iter_mut().enumerate() {
            let entry = &mut self.telemetry[i];
            match set.commands[i] {
                Some(_) => {
                    latest = latest.max(set.t_receive_ns[i]);
                    entry.cmd_latency_ns = set.t_receive_ns[i].saturating_sub(self.t_pub);
                    entry.missed = 0;
                    r.cmd_latency.record_ns(entry.cmd_latency_ns as i64);
                }
                None => {
                    entry.cmd_latency_ns = 0;
                    entry.missed = 1;
                }
            }
            let settled = &step.robots[i];
            match settled.change {
                Change::Back => tracing::info!(
                    "step {k}: robot {}'s controller is back; it rejoins the formation at step {}",
                    i + 1,
                    k + 1
                ),
                Change::Stopped => tracing::warn!(
                    "step {k}: robot {} stopped after {} consecutive deadline misses; it leaves \
                     the formation from step {}",
                    i + 1,
                    self.opts.stop_after_misses,
                    k + 1
                ),
                _ => {}
            }
            let mut applied = settled.applied;
            if r.lost {
                applied = Command::default();
                r.lost_steps += 1;
            }
            r.cmd
                .put(&Twist::unicycle(applied.v, applied.w))
                .with_context(|| format!("commanding robot {}", i + 1))?;
            if let Some(c) = set.commands[i] {
                r.cmd_out
                    .record_ns(monotonic_ns() as i64 - c.t_publish_ns as i64);
            }
            let p = step.poses[i];
            *entry = StepRobotEntry {
                pose: PoseEntry {
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                },
                v: applied.v,
                w: applied.w,
                flags: if settled.clamped.v { FLAG_CLAMPED_V } else { 0 }
                    | if settled.clamped.w { FLAG_CLAMPED_W } else { 0 }
                    | if settled.halted || r.lost {
                        FLAG_STOPPED
                    } else {
                        0
                    }
                    | membership::flags_of(settled.state),
                ..*entry
            };
        }
        if !set.is_complete() {
            latest = latest.max(self.t_done);
        }
        let loop_latency = latest - self.t_pub;
        self.loop_latency.record_ns(loop_latency as i64);
        self.ports
            .publish_telemetry(k, step.t, loop_latency, &self.telemetry)
            .context("publishing telemetry")?;
        Ok(())
    }
}
