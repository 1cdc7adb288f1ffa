//! The real `formation-monitor` binary against a fake plant: a thread with `ipc::PlantPorts`
//! publishing what the in-process run computes for a small scenario.
//!
//! Every test has its own iceoryx2 prefix and checks at the end that nothing of it is left in
//! `/dev/shm` or `/tmp/iceoryx2`; child processes are killed on drop and waited for with a
//! hard timeout, so a hang fails the test instead of blocking the suite.

use formation::ipc::{FleetSpec, PlantPorts, StepRecordFrame};
use formation::msg::{
    PerturbStatus, PoseEntry, PoseStateEntry, StepRecordHeader, StepRobotEntry, FLAG_REPOSITIONED,
};
use formation::record::csv::format_row;
use formation::record::output::{write_csv, Extras};
use formation::record::StepRow;
use formation::scenario::Scenario;
use formation::sim::{run_in_process, FleetModel};
use iceoryx2::prelude::{NodeBuilder, NodeName, PortFactory, ServiceName};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const BIN: &str = env!("CARGO_BIN_EXE_formation-monitor");
const RUN: &str = "fake";
/// Only a hang hits these.
const CHILD_TIMEOUT: Duration = Duration::from_secs(60);
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

/// Three robots on the paper's ellipse for 0.3 s (31 steps), robot 2 pushed at 0.1 s.
const SCENARIO: &str = r#"
h = 0.01
duration = 0.3
[limits]
v_max = 0.1
w_max = 1.7
[gains]
c_chi = 10.0
c_theta = 1.0
c_gamma = 10.0
k = 10.0
l = 2.0
k_theta = 0.4
k_chi = "vmax_minus_vr"
saturation = "tanh"
[[agents]]
id = 1
reference = { type = "ellipse", center = [0.0, 0.0], a = 0.6, b = 0.3, period = 60.0, phase = 0.0, direction = "ccw" }
[[agents]]
id = 2
reference = { type = "ellipse", center = [0.0, 0.0], a = 0.6, b = 0.3, period = 60.0, phase = 0.35, direction = "ccw" }
[[agents]]
id = 3
reference = { type = "ellipse", center = [0.0, 0.0], a = 0.6, b = 0.3, period = 60.0, phase = 0.7, direction = "ccw" }
[[disturbances]]
t = 0.1
agent = 2
by = { dx = 0.0, dy = 0.05 }
"#;

fn unique(tag: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("fmmon_{}_{nanos}_{tag}_", std::process::id())
}

/// A scratch directory removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(unique(tag));
        std::fs::create_dir_all(&p).expect("temp dir");
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process killed on drop.
struct ChildGuard(Option<Child>);

impl ChildGuard {
    fn spawn(prefix: &str, args: &[&str]) -> Self {
        let child = Command::new(BIN)
            .args(args)
            .env("FORMATION_PREFIX", prefix)
            .env("FORMATION_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start formation-monitor");
        Self(Some(child))
    }

    /// Waits for the exit, at most [`CHILD_TIMEOUT`].
    fn finish(mut self) -> Output {
        let mut child = self.0.take().expect("child");
        let end = Instant::now() + CHILD_TIMEOUT;
        loop {
            match child.try_wait().expect("try_wait") {
                Some(_) => return child.wait_with_output().expect("output"),
                None if Instant::now() > end => {
                    let _ = child.kill();
                    let out = child.wait_with_output().expect("output");
                    panic!(
                        "formation-monitor hung; stderr:\n{}",
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
                None => thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

struct Fixture {
    dir: TempDir,
    scenario_path: PathBuf,
    scenario: Scenario,
    rows: Vec<StepRow>,
}

fn fixture(tag: &str) -> Fixture {
    let dir = TempDir::new(tag);
    let scenario_path = dir.0.join("small.toml");
    std::fs::write(&scenario_path, SCENARIO).expect("write scenario");
    let scenario = Scenario::load(&scenario_path).expect("scenario");
    let (model, plant) = FleetModel::from_scenario(&scenario).expect("model");
    let mut rows = Vec::new();
    run_in_process(
        &model,
        plant,
        &scenario.disturbances,
        scenario.steps(),
        |r| rows.push(r),
    );
    Fixture {
        dir,
        scenario_path,
        scenario,
        rows,
    }
}

fn spec(prefix: &str, n: usize, hash: u64) -> FleetSpec {
    FleetSpec {
        prefix: prefix.to_owned(),
        run: RUN.to_owned(),
        n: n as u32,
        scenario_hash: hash,
    }
}

/// The telemetry frame the plant publishes for `row`.
fn frame_of(row: &StepRow, scenario: &Scenario) -> StepRecordFrame {
    let robots = row
        .poses
        .iter()
        .zip(&row.commands)
        .enumerate()
        .map(|(i, (p, c))| StepRobotEntry {
            pose: PoseEntry {
                x: p.x,
                y: p.y,
                theta: p.theta,
            },
            v: c.v,
            w: c.w,
            cmd_latency_ns: 40_000,
            missed: 0,
            flags: if scenario.disturbances_at(row.k).any(|d| d.agent == i + 1) {
                FLAG_REPOSITIONED
            } else {
                0
            },
        })
        .collect();
    StepRecordFrame {
        header: StepRecordHeader {
            k: row.k,
            t: row.t,
            n: row.poses.len() as u32,
            loop_latency_ns: 120_000,
            ..Default::default()
        },
        robots,
    }
}

/// Blocks until someone subscribes to the run's telemetry: the recorder is up.
fn wait_for_telemetry_subscriber(prefix: &str) {
    let cfg = formation::ipc::config(prefix).expect("prefix");
    let node = NodeBuilder::new()
        .name(&NodeName::new("test-probe").expect("name"))
        .config(&cfg)
        .create::<formation::ipc::Service>()
        .expect("node");
    let name = formation::ipc::service_name(
        RUN,
        formation::ipc::Channel::Telemetry,
        formation::ipc::ServiceKind::Data,
    );
    let end = Instant::now() + CONNECT_TIMEOUT;
    loop {
        let service = node
            .service_builder(&ServiceName::new(&name).expect("service name"))
            .publish_subscribe::<[StepRobotEntry]>()
            .user_header::<StepRecordHeader>()
            .open();
        if let Ok(s) = service {
            if s.dynamic_config().number_of_subscribers() > 0 {
                return;
            }
        }
        assert!(Instant::now() < end, "the recorder never subscribed");
        thread::sleep(Duration::from_millis(20));
    }
}

/// Publishes the poses and telemetry of every row whose k `keep` accepts, then drops the ports.
fn play(prefix: &str, fx: &Fixture, hash: u64, keep: impl Fn(u64) -> bool) {
    let spec = spec(prefix, fx.scenario.n(), hash);
    let mut plant = PlantPorts::create(&spec).expect("plant");
    for row in fx.rows.iter().filter(|r| keep(r.k)) {
        let f = frame_of(row, &fx.scenario);
        let poses: Vec<PoseStateEntry> = f
            .robots
            .iter()
            .map(|r| PoseStateEntry {
                pose: r.pose,
                ..PoseStateEntry::default()
            })
            .collect();
        plant.publish_poses(row.k, row.t, 0, &poses).expect("poses");
        plant
            .publish_telemetry(row.k, row.t, f.header.loop_latency_ns, &f.robots)
            .expect("telemetry");
        // The monitor's telemetry buffer holds 64 frames; pace a little anyway.
        thread::sleep(Duration::from_millis(1));
    }
}

/// Blocks until the fake plant's services exist.
fn wait_for_fleet(prefix: &str) {
    let end = Instant::now() + CONNECT_TIMEOUT;
    while formation::ipc::list_runs(prefix).expect("list") != [RUN] {
        assert!(Instant::now() < end, "the fake plant never came up");
        thread::sleep(Duration::from_millis(20));
    }
}

fn leftovers(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name().to_string_lossy().contains(prefix) {
                out.push(path.clone());
            }
            if path.is_dir() {
                walk(&path, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

/// Removes the per-prefix segment no node owns (see docs/iceoryx2-notes.md), then checks that
/// the processes and threads of the test left nothing else behind.
fn assert_clean(prefix: &str) {
    let config = formation::ipc::config(prefix).expect("prefix");
    // SAFETY: the prefix is unique to this test and all its processes and ports are gone.
    #[allow(unsafe_code)]
    let removed = unsafe {
        iceoryx2::testing::remove_global_mgmt_segment::<formation::ipc::Service>(&config)
    };
    assert!(removed.is_ok(), "removing the global segment: {removed:?}");
    let left = leftovers(prefix);
    assert!(left.is_empty(), "files left behind: {left:?}");
}

#[test]
fn lockstep_recording_is_byte_identical_to_the_in_process_run() {
    let prefix = unique("rec");
    let fx = fixture("rec");
    let out = fx.dir.0.join("fleet");
    let child = ChildGuard::spawn(
        &prefix,
        &[
            "record",
            "--scenario",
            fx.scenario_path.to_str().expect("utf8 path"),
            "--run",
            RUN,
            "--out",
            out.to_str().expect("utf8 path"),
            "--lockstep",
        ],
    );
    wait_for_telemetry_subscriber(&prefix);
    play(&prefix, &fx, fx.scenario.hash(), |_| true);
    let output = child.finish();
    let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
    assert_eq!(output.status.code(), Some(0), "{stdout}\n{stderr}");

    let reference = fx.dir.0.join("in-process");
    std::fs::create_dir_all(&reference).expect("dir");
    let want = write_csv(
        &reference,
        &fx.rows,
        &fx.scenario.safety,
        &Extras::default(),
    )
    .expect("in-process csv");
    let got = std::fs::read(out.join("run.csv")).expect("recorded run.csv");
    assert_eq!(
        text(&got),
        text(&std::fs::read(want).expect("reference csv")),
        "run.csv differs from the in-process run's"
    );
    assert!(!out.join("run.csv.partial").exists());
    for f in ["paths.png", "errors.png", "summary.txt", "run.mcap"] {
        assert!(out.join(f).is_file(), "{f} missing; {stdout}");
    }
    let summary = std::fs::read_to_string(out.join("summary.txt")).expect("summary");
    assert!(
        summary.contains("disturbance at 0.10 s (agent 2)"),
        "{summary}"
    );
    assert!(!summary.contains("incomplete"), "{summary}");
    assert!(stdout.contains("run recorded in"), "{stdout}");

    let mcap = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    let stats = mcap::Summary::read(&mcap)
        .expect("mcap summary")
        .and_then(|s| s.stats)
        .expect("statistics");
    // The JSON topics, /scene, and one odometry channel per robot.
    let n = fx.rows[0].poses.len();
    let topics = (formation_monitor::mcap_log::TOPICS.len() + 1 + n) as u64;
    assert_eq!(stats.message_count, topics * fx.rows.len() as u64);
    assert_clean(&prefix);
}

#[test]
fn lost_telemetry_and_a_vanished_plant_are_reported_with_exit_1() {
    let prefix = unique("gap");
    let fx = fixture("gap");
    let out = fx.dir.0.join("fleet");
    let last = fx.scenario.steps();
    let child = ChildGuard::spawn(
        &prefix,
        &[
            "record",
            "--scenario",
            fx.scenario_path.to_str().expect("utf8 path"),
            "--run",
            RUN,
            "--out",
            out.to_str().expect("utf8 path"),
            "--idle-timeout",
            "1",
        ],
    );
    wait_for_telemetry_subscriber(&prefix);
    // Steps 5 and 6 lost, and the plant stops two steps early.
    let keep = |k: u64| k != 5 && k != 6 && k + 2 <= last;
    play(&prefix, &fx, fx.scenario.hash(), keep);
    let output = child.finish();
    let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
    assert_eq!(output.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stdout.contains(&format!(
            "incomplete: 4 steps missing of {}: k = 5..=6, {}..={last}",
            last + 1,
            last - 1
        )),
        "{stdout}"
    );
    assert!(stdout.contains("the plant went silent"), "{stdout}");

    // Real-time columns after the schema's, then each robot's membership state; every row
    // that arrived is there, in order.
    let csv = std::fs::read_to_string(out.join("run.csv")).expect("run.csv");
    let mut lines = csv.lines();
    let header = lines.next().expect("header");
    assert!(
        header.ends_with(",missed_1,missed_2,missed_3,loop_latency_us,cmd_latency_us_1,cmd_latency_us_2,cmd_latency_us_3,state_1,state_2,state_3"),
        "{header}"
    );
    let kept: Vec<&StepRow> = fx.rows.iter().filter(|r| keep(r.k)).collect();
    let data: Vec<&str> = lines.collect();
    assert_eq!(data.len(), kept.len());
    for (line, row) in data.iter().zip(kept) {
        let extras = [0.0, 0.0, 0.0, 120.0, 40.0, 40.0, 40.0, 0.0, 0.0, 0.0];
        assert_eq!(
            format!("{line}\n"),
            format_row(row, &fx.scenario.safety, &extras),
            "step {}",
            row.k
        );
    }
    assert_clean(&prefix);
}

#[test]
fn a_fleet_of_another_scenario_is_named_and_refused() {
    let prefix = unique("foreign");
    let fx = fixture("foreign");
    let out = fx.dir.0.join("fleet");
    let child = ChildGuard::spawn(
        &prefix,
        &[
            "record",
            "--scenario",
            fx.scenario_path.to_str().expect("utf8 path"),
            "--run",
            RUN,
            "--out",
            out.to_str().expect("utf8 path"),
            "--lockstep",
        ],
    );
    wait_for_telemetry_subscriber(&prefix);
    let stop = Arc::new(AtomicBool::new(false));
    let player = {
        let (prefix, stop) = (prefix.clone(), stop.clone());
        let n = fx.scenario.n();
        let row = fx.rows[0].clone();
        let scenario = fx.scenario.clone();
        thread::spawn(move || {
            let mut plant = PlantPorts::create(&spec(&prefix, n, 0xdead_beef)).expect("plant");
            let f = frame_of(&row, &scenario);
            let mut k = 0;
            while !stop.load(Ordering::Relaxed) {
                plant
                    .publish_telemetry(k, 0.0, 0, &f.robots)
                    .expect("telemetry");
                k += 1;
                thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let output = child.finish();
    stop.store(true, Ordering::Relaxed);
    player.join().expect("player");
    let stderr = text(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "fleet \"{RUN}\" runs another scenario file (hash 0x00000000deadbeef)"
        )),
        "{stderr}"
    );
    assert!(!out.join("run.csv").exists());
    assert_clean(&prefix);
}

/// A fake plant that publishes poses and telemetry every 5 ms until stopped, applies perturb
/// requests like the plant does (flag in the next telemetry), and returns what it received.
fn serve(prefix: String, n: usize, hash: u64, stop: Arc<AtomicBool>) -> Vec<(u32, u64)> {
    let mut plant = PlantPorts::create(&spec(&prefix, n, hash)).expect("plant");
    let mut received = Vec::new();
    let mut requests = Vec::new();
    let mut k = 0u64;
    while !stop.load(Ordering::Relaxed) {
        requests.clear();
        let poses = vec![PoseStateEntry::default(); n];
        let now = vec![PoseEntry::default(); n];
        let t = k as f64 * 0.01;
        plant
            .recv_perturbs((k, t), &now, &mut requests)
            .expect("perturbs");
        let mut robots = vec![StepRobotEntry::default(); n];
        for p in &requests {
            received.push((p.agent_id, k));
            if p.agent_id == 1 {
                // Robot 2 stands for a refusal: the plant's reply, not a local check.
                plant
                    .answer_perturb(p, (k, t), now[1], PerturbStatus::OverTheBound, "test")
                    .expect("reply");
                continue;
            }
            let pose = PoseEntry {
                x: p.x,
                y: p.y,
                theta: p.theta,
            };
            robots[p.agent_id as usize].flags |= FLAG_REPOSITIONED;
            robots[p.agent_id as usize].pose = pose;
            plant
                .answer_perturb(p, (k, t), pose, PerturbStatus::Accepted, "")
                .expect("reply");
        }
        plant
            .publish_poses(k, k as f64 * 0.01, 0, &poses)
            .expect("poses");
        plant
            .publish_telemetry(k, k as f64 * 0.01, 0, &robots)
            .expect("telemetry");
        k += 1;
        thread::sleep(Duration::from_millis(5));
    }
    received
}

#[test]
fn perturb_refuses_bad_values_and_unknown_robots_and_sends_nothing() {
    let prefix = unique("pbad");
    // No fleet at all: exit 1, and the prefix is named.
    let out = ChildGuard::spawn(&prefix, &["perturb", "--agent", "1", "--by", "0.1,0"]).finish();
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains(&format!("no fleet is running (prefix \"{prefix}\")")),
        "{}",
        text(&out.stderr)
    );

    let stop = Arc::new(AtomicBool::new(false));
    let plant = {
        let (p, s) = (prefix.clone(), stop.clone());
        thread::spawn(move || serve(p, 3, 0x1234, s))
    };
    wait_for_fleet(&prefix);
    let cases: [(&[&str], &str); 4] = [
        (
            &["--agent", "7", "--by", "0.1,0.1"],
            "--agent 7: no such robot; the fleet has robots 1..=3",
        ),
        (
            &["--agent", "0", "--to", "0,0,0"],
            "--agent 0: robot ids start at 1",
        ),
        (
            &["--agent", "2", "--by", "0.1,abc"],
            "y = \"abc\" is not a number",
        ),
        (
            &["--agent", "2", "--to", "1,NaN,0"],
            "y = NaN is not finite",
        ),
    ];
    for (args, message) in cases {
        let mut all = vec!["perturb", "--run", RUN];
        all.extend_from_slice(args);
        let out = ChildGuard::spawn(&prefix, &all).finish();
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
    }
    stop.store(true, Ordering::Relaxed);
    let received = plant.join().expect("plant");
    assert!(received.is_empty(), "the plant received {received:?}");
    assert_clean(&prefix);
}

#[test]
fn perturb_finds_the_only_fleet_and_reports_the_applied_pose() {
    let prefix = unique("pok");
    let stop = Arc::new(AtomicBool::new(false));
    let plant = {
        let (p, s) = (prefix.clone(), stop.clone());
        thread::spawn(move || serve(p, 4, 0x1234, s))
    };
    wait_for_fleet(&prefix);
    let out =
        ChildGuard::spawn(&prefix, &["perturb", "--agent", "4", "--to=-0.5,0.25,1.5"]).finish();
    stop.store(true, Ordering::Relaxed);
    let received = plant.join().expect("plant");
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
    assert_eq!(received.len(), 1, "{received:?}");
    assert_eq!(received[0].0, 3, "robot 4 is agent id 3 on the wire");
    assert!(
        stdout.contains("accepted: robot 4 repositioned at step")
            && stdout.contains(&format!("repositioned at step {} ", received[0].1)),
        "{stdout}"
    );
    assert!(
        stdout.contains("x = -0.5000 m, y = 0.2500 m, θ = 1.5000 rad"),
        "{stdout}"
    );
    assert_clean(&prefix);
}

#[test]
fn perturb_prints_the_plants_refusal_and_exits_3() {
    let prefix = unique("pno");
    let stop = Arc::new(AtomicBool::new(false));
    let plant = {
        let (p, s) = (prefix.clone(), stop.clone());
        thread::spawn(move || serve(p, 4, 0x1234, s))
    };
    wait_for_fleet(&prefix);
    let out = ChildGuard::spawn(&prefix, &["perturb", "--agent", "2", "--by", "0.5,0"]).finish();
    stop.store(true, Ordering::Relaxed);
    let received = plant.join().expect("plant");
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert_eq!(received.len(), 1, "{received:?}");
    assert!(
        stderr.contains("refused request")
            && stderr.contains("for robot 2 at step")
            && stderr.contains("over the bound"),
        "{stderr}"
    );
    assert_clean(&prefix);
}
