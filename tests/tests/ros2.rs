//! ROS 2 over Zenoh without a ROS 2 install: `formation-ros2` against Python stand-ins that
//! speak rmw_zenoh's wire format (clients/python/tests/ros2_robot.py, ros2_tool.py) with the
//! eclipse-zenoh bindings and rosbags' message definitions and CDR. Zenoh runs over loopback
//! only (127.0.0.1, multicast scouting off).
//!
//! The venv comes from clients/python/setup-venv.sh (see python_client.rs for when these skip).

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use formation_ros2::msgs::{self, Odometry, Pose2D, Time, Twist};
use formation_ros2::rmw;
use formation_tests::*;
use serde_json::Value;

fn helper(name: &str) -> PathBuf {
    repo_root().join("clients/python/tests").join(name)
}

/// A loopback port nobody listens on right now.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn json(path: &Path) -> Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// The liveliness tokens a stand-in found with `@ros2_lv/<domain>/**`.
fn tokens_seen(report: &Value) -> Vec<&str> {
    report["tokens_seen"]
        .as_array()
        .expect("tokens_seen")
        .iter()
        .filter_map(Value::as_str)
        .collect()
}

fn assert_clean(prefix: &str, run: &str) {
    let procs = processes_mentioning(run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

fn python_out(py: &Path, code: &str) -> String {
    let out = Command::new(py)
        .args(["-c", code])
        .output()
        .expect("python runs");
    assert!(out.status.success(), "python failed:\n{}", text(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

/// The `.zenoh` shared-memory segments in /dev/shm.
fn zenoh_segments() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".zenoh"))
                .collect()
        })
        .unwrap_or_default()
}

/// The stand-ins' sessions leave nothing in /dev/shm however they end: the eclipse-zenoh
/// wheel's shared-memory transport makes a segment only a clean close removes, and the tests
/// stop the helpers with SIGTERM (a CI run had left one). The session here ends the way a
/// signal ends it, without a close.
#[test]
fn a_stand_in_session_makes_no_shared_memory_segment() {
    let Some(py) = python() else { return };
    let before = zenoh_segments();
    let code = format!(
        "import os, sys\nsys.path.insert(0, {dir:?})\nimport ros2_robot\n\
         s = ros2_robot.open_session([])\nprint('open', flush=True)\nos._exit(0)\n",
        dir = helper("").display().to_string()
    );
    let out = python_out(&py, &code);
    assert!(out.contains("open"), "the session did not open: {out}");
    let left: Vec<String> = zenoh_segments().difference(&before).cloned().collect();
    assert!(
        left.is_empty(),
        "a stand-in's zenoh session left {left:?} in /dev/shm"
    );
}

#[test]
fn type_hashes_are_rosbags_rihs01_of_the_jazzy_definitions() {
    let Some(py) = python() else { return };
    let types = [rmw::TWIST, rmw::ODOMETRY, rmw::POSE2D, rmw::STRING];
    let names: Vec<String> = types.iter().map(|t| format!("{:?}", t.ros_name)).collect();
    let out = python_out(
        &py,
        &format!(
            "from rosbags.typesys import Stores, get_typestore\n\
             for st in (Stores.ROS2_JAZZY, Stores.ROS2_KILTED):\n\
             \x20   ts = get_typestore(st)\n\
             \x20   print(' '.join(ts.hash_rihs01(t) for t in [{}]))",
            names.join(", ")
        ),
    );
    let want: Vec<&str> = types.iter().map(|t| t.hash).collect();
    for line in out.lines() {
        assert_eq!(line.split(' ').collect::<Vec<_>>(), want, "rosbags: {line}");
    }
    assert_eq!(out.lines().count(), 2);
}

#[test]
fn messages_are_byte_identical_to_rosbags_cdr_both_ways() {
    let Some(py) = python() else { return };
    // rosbags serializes; Rust must decode the same values and encode the same bytes.
    let out = python_out(
        &py,
        "import math, numpy as np\n\
         from rosbags.typesys import Stores, get_typestore\n\
         ts = get_typestore(Stores.ROS2_JAZZY); T = ts.types\n\
         V = T['geometry_msgs/msg/Vector3']\n\
         tw = T['geometry_msgs/msg/Twist'](linear=V(x=0.25, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=-1.5))\n\
         q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(1.2), w=math.cos(1.2))\n\
         od = T['nav_msgs/msg/Odometry'](header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=5, nanosec=7), frame_id='odom'), child_frame_id='base_link',\n\
         \x20 pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=T['geometry_msgs/msg/Pose'](position=T['geometry_msgs/msg/Point'](x=1.0, y=2.0, z=0.0), orientation=q), covariance=np.zeros(36)),\n\
         \x20 twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=T['geometry_msgs/msg/Twist'](linear=V(x=0.1, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.2)), covariance=np.zeros(36)))\n\
         p2 = T['geometry_msgs/msg/Pose2D'](x=-1.0, y=0.5, theta=3.0)\n\
         for m, t in ((tw, 'geometry_msgs/msg/Twist'), (od, 'nav_msgs/msg/Odometry'), (p2, 'geometry_msgs/msg/Pose2D')):\n\
         \x20   print(bytes(ts.serialize_cdr(m, t)).hex())",
    );
    let lines: Vec<Vec<u8>> = out.lines().map(unhex).collect();
    assert_eq!(lines.len(), 3);

    let twist = Twist::unicycle(0.25, -1.5);
    assert_eq!(
        msgs::decode::<Twist>(&lines[0]).expect("Twist decodes"),
        twist
    );
    assert_eq!(
        msgs::encode(&twist).expect("encodes"),
        lines[0],
        "Twist bytes"
    );

    let odom: Odometry = msgs::decode(&lines[1]).expect("Odometry decodes");
    assert_eq!(odom.header.stamp, Time { sec: 5, nanosec: 7 });
    assert_eq!(
        (odom.header.frame_id.as_str(), odom.child_frame_id.as_str()),
        ("odom", "base_link")
    );
    assert_eq!(odom.pose.pose.position.x, 1.0);
    assert!((odom.pose.pose.orientation.yaw() - 2.4).abs() < 1e-12);
    assert_eq!(odom.twist.twist.angular.z, 0.2);
    let mut ours = Odometry::planar(
        Time { sec: 5, nanosec: 7 },
        "odom",
        "base_link",
        1.0,
        2.0,
        0.0,
        0.1,
        0.2,
    );
    ours.pose.pose.orientation = odom.pose.pose.orientation;
    assert_eq!(
        msgs::encode(&ours).expect("encodes"),
        lines[1],
        "Odometry bytes"
    );

    let p2 = Pose2D {
        x: -1.0,
        y: 0.5,
        theta: 3.0,
    };
    assert_eq!(
        msgs::decode::<Pose2D>(&lines[2]).expect("Pose2D decodes"),
        p2
    );
    assert_eq!(
        msgs::encode(&p2).expect("encodes"),
        lines[2],
        "Pose2D bytes"
    );
}

/// Robot i's stand-in at its scenario start pose.
fn stand_in(py: &Path, ep: &str, i: usize, pose: formation::kinematics::Pose, out: &Path) -> Proc {
    Proc::spawn(
        &format!("stand-in robot {}", i + 1),
        Command::new(py)
            .arg(helper("ros2_robot.py"))
            .args(["--connect", ep, "--namespace", &format!("robot{}", i + 1)])
            .args(["--x", &pose.x.to_string(), "--y", &pose.y.to_string()])
            .args(["--theta", &pose.theta.to_string()])
            .arg("--out")
            .arg(out),
    )
}

#[test]
fn the_fleets_agents_drive_four_stand_in_ros2_robots_through_the_paper_ellipse() {
    watchdog(Duration::from_secs(300));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("ros2_robots");
    let dir = temp_dir("ros2_robots");
    let s = scenario("paper-ellipse.toml");
    let loaded = formation::app::load(&s).expect("paper-ellipse loads");
    let run = format!("ros2-robots-{}", std::process::id());
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let out = dir.join("fleet");
    let stats = dir.join("ros2.json");

    let plant = Proc::spawn(
        "formation-ros2 robots",
        Command::new(bin("formation-ros2"))
            .args(["robots", "--scenario", s.to_str().expect("utf-8 path")])
            .args(["--run", &run, "--prefix", &prefix, "--listen", &ep])
            .arg("--wait-recorder")
            .arg("--stats-json")
            .arg(&stats)
            .env("IOX2_LOG_LEVEL", "Error"),
    );
    // The robots start off their references (the scenario starts them on them), so the agents
    // have something to converge from: 8 cm beside and 0.3 rad across it.
    let robots: Vec<Proc> = (0..4)
        .map(|i| {
            let mut p = loaded.plant.poses[i];
            p.x += 0.08;
            p.y -= 0.04;
            p.theta += 0.3;
            stand_in(&py, &ep, i, p, &dir.join(format!("robot{}.json", i + 1)))
        })
        .collect();
    let fleet = Proc::spawn(
        "launch.sh (agents and recorder)",
        launch(
            &prefix,
            &[
                s.to_str().expect("utf-8 path"),
                "--run",
                &run,
                "--only",
                "monitor,agents=1,2,3,4",
            ],
        )
        .arg("--out")
        .arg(&out),
    );

    let plant_out = plant.wait_output(Duration::from_secs(200));
    let plant_log = text(&plant_out);
    assert!(
        plant_out.status.success(),
        "formation-ros2 failed:\n{plant_log}"
    );
    let fleet_out = fleet.wait_output(Duration::from_secs(60));
    assert!(
        fleet_out.status.success(),
        "launch.sh failed:\n{}",
        text(&fleet_out)
    );
    for r in robots {
        let name = r.name.clone();
        let o = r.wait_output(Duration::from_secs(30));
        assert!(o.status.success(), "{name} failed:\n{}", text(&o));
    }
    eprintln!("{plant_log}");

    // The record: the recorder computed the errors from the robots' poses (telemetry).
    let rec = record(&out);
    let steps = loaded.scenario.steps() as usize + 1;
    assert_eq!(rec.raw.len(), steps, "one row per step");
    let last = rec.raw.len() - 1;
    let tracking_at = |k: usize| -> Vec<f64> {
        (1..=4)
            .map(|i| rec.col(&format!("e_x_{i}"))[k].hypot(rec.col(&format!("e_y_{i}"))[k]))
            .collect()
    };
    let (start, tracking) = (tracking_at(0), tracking_at(last));
    for (i, e) in start.iter().enumerate() {
        assert!(
            *e > 0.05,
            "robot {} starts only {:.1} mm off: nothing to converge from",
            i + 1,
            e * 1e3
        );
    }
    let mut formation_err: f64 = 0.0;
    for i in 1..=4 {
        for j in i + 1..=4 {
            formation_err = formation_err.max(rec.col(&format!("delta_{i}_{j}"))[last].abs());
        }
    }
    let misses: f64 = (1..=4)
        .map(|i| rec.col(&format!("missed_{i}")).iter().sum::<f64>())
        .sum();
    let um = |v: &[f64]| v.iter().map(|e| (e * 1e6).round()).collect::<Vec<_>>();
    eprintln!(
        "tracking error per robot [µm]: start {:?}, end {:?}; final max|delta_ij| {:.1} µm; deadline misses {misses}",
        um(&start),
        um(&tracking),
        formation_err * 1e6
    );
    // Tolerance. No scheduled disturbance is applied (software cannot move a real robot); the
    // law converges from the ~9 cm start offset within ~15 s (the paper's 15 cm push settles
    // in 11 s in process), so what is left at t = 60 s comes from timing: the agents see a pose
    // up to one odometry period (10 ms) plus transit old, and a command reaches the robot a few
    // ms after its tick and is held on the robot's own clock, not for exactly h. With the
    // feedforward of (24) such an offset τ shows as at most about v_r·τ in the recorded error;
    // v_r ≤ 0.063 m/s on this ellipse, and 2 mm allows τ = 30 ms (three periods of scheduling
    // delay on the loaded 2-core machine) while a robot that had not converged is 50-90 mm off.
    for (i, e) in tracking.iter().enumerate() {
        assert!(
            *e < 0.002,
            "robot {} ends {:.2} mm off its reference",
            i + 1,
            e * 1e3
        );
    }
    assert!(
        formation_err < 0.002,
        "formation error {:.2} mm at the end",
        formation_err * 1e3
    );

    // Every cmd_vel decoded by rosbags and re-encoded to the same bytes, with the attachment.
    let report = json(&stats);
    for i in 1..=4 {
        let r = json(&dir.join(format!("robot{i}.json")));
        let got = |k: &str| {
            r[k].as_u64()
                .unwrap_or_else(|| panic!("robot{i}.json: no {k}"))
        };
        assert!(got("cmd_vel_received") >= steps as u64, "robot {i}: {r}");
        for k in [
            "decode_errors",
            "reserialize_mismatches",
            "bad_attachments",
            "sequence_not_increasing",
        ] {
            assert_eq!(got(k), 0, "robot {i}: {k}");
        }
        assert_eq!(
            r["zero_last"],
            Value::Bool(true),
            "robot {i} was stopped at the end"
        );
        // formation-ros2's tokens, as `ros2 topic list` / `ros2 node list` would read them.
        let tokens = tokens_seen(&r);
        let node = format!("/NN/%/%robot{i}/formation_plant");
        let publisher = format!(
            "/MP/%/%robot{i}/formation_plant/%robot{i}%cmd_vel/geometry_msgs::msg::dds_::Twist_/{}/::,10:,:,:,,",
            rmw::TWIST.hash
        );
        let subscription = format!(
            "/MS/%/%robot{i}/formation_plant/%robot{i}%odom/nav_msgs::msg::dds_::Odometry_/{}/::,10:,:,:,,",
            rmw::ODOMETRY.hash
        );
        for want in [&node, &publisher, &subscription] {
            assert!(
                tokens
                    .iter()
                    .any(|t| t.starts_with("@ros2_lv/0/") && t.ends_with(want.as_str())),
                "robot {i}: no token ending {want} among {tokens:#?}"
            );
        }
        let robot = &report["robots"][i - 1];
        assert_eq!(robot["namespace"], Value::String(format!("/robot{i}")));
        assert!(
            robot["poses_received"].as_u64().unwrap_or(0) > 1000,
            "{robot}"
        );
        assert_eq!(robot["malformed"].as_u64(), Some(0), "{robot}");
        assert_eq!(robot["untimed"].as_u64(), Some(0), "{robot}");
        eprintln!(
            "robot {i}: cmd_vel transit (Twist put -> stand-in) p50 {} µs; pose transit p50 {:.0} µs, pose age p50 {:.0} µs",
            r["transit_ns"]["p50"].as_f64().unwrap_or(f64::NAN) / 1e3,
            robot["pose_transit_us"]["p50"].as_f64().unwrap_or(f64::NAN),
            robot["pose_age_us"]["p50"].as_f64().unwrap_or(f64::NAN),
        );
    }
    assert_clean(&prefix, &run);
}

#[test]
fn ros2_tools_see_the_simulated_fleet_and_drive_one_of_its_robots() {
    watchdog(Duration::from_secs(240));
    let Some(py) = python() else { return };
    let prefix = unique_prefix("ros2_expose");
    let dir = temp_dir("ros2_expose");
    let s = scenario("ellipse-10s.toml");
    let steps = formation::app::load(&s)
        .expect("ellipse-10s loads")
        .scenario
        .steps()
        + 1;
    let run = format!("ros2-expose-{}", std::process::id());
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let out = dir.join("fleet");
    let (v4, w4) = (0.05, 0.2);

    let expose = Proc::spawn(
        "formation-ros2 expose",
        Command::new(bin("formation-ros2"))
            .args(["expose", "--scenario", s.to_str().expect("utf-8 path")])
            .args([
                "--run",
                &run,
                "--prefix",
                &prefix,
                "--listen",
                &ep,
                "--control",
                "4",
            ])
            .arg("--stats-json")
            .arg(dir.join("expose.json"))
            .env("IOX2_LOG_LEVEL", "Error"),
    );
    let tool = Proc::spawn(
        "stand-in ROS 2 tool",
        Command::new(&py)
            .arg(helper("ros2_tool.py"))
            .args([
                "--connect",
                &ep,
                "--namespaces",
                "robot1,robot2,robot3,robot4",
            ])
            .args([
                "--control",
                "robot4",
                "--v",
                &v4.to_string(),
                "--w",
                &w4.to_string(),
            ])
            .args(["--until-odom", &steps.to_string()])
            .arg("--ready")
            .arg(dir.join("tool.ready"))
            .arg("--out")
            .arg(dir.join("tool.json")),
    );
    // The fleet starts once the tool listens, so it sees every step's odometry.
    let t0 = std::time::Instant::now();
    while !dir.join("tool.ready").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the tool never got ready"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let fleet = Proc::spawn(
        "launch.sh (plant, recorder, agents 1-3)",
        launch(
            &prefix,
            &[
                s.to_str().expect("utf-8 path"),
                "--run",
                &run,
                "--only",
                "plant,monitor,agents=1,2,3",
            ],
        )
        .arg("--out")
        .arg(&out),
    );
    let fleet_out = fleet.wait_output(Duration::from_secs(120));
    assert!(
        fleet_out.status.success(),
        "launch.sh failed:\n{}",
        text(&fleet_out)
    );
    let expose_out = expose.wait_output(Duration::from_secs(30));
    assert!(
        expose_out.status.success(),
        "formation-ros2 expose failed:\n{}",
        text(&expose_out)
    );
    let tool_out = tool.wait_output(Duration::from_secs(30));
    assert!(
        tool_out.status.success(),
        "the tool failed:\n{}",
        text(&tool_out)
    );
    eprintln!("{}", text(&expose_out));

    let seen = json(&dir.join("tool.json"));
    for i in 1..=4 {
        let r = &seen["robots"][format!("robot{i}")];
        let got = |k: &str| {
            r[k].as_u64()
                .unwrap_or_else(|| panic!("robot{i}: no {k} in {r}"))
        };
        // Not always every step: Zenoh declares the tool's subscriptions asynchronously, so
        // the first steps may go out before they reach formation-ros2, and KEEP_LAST
        // publishers drop rather than block when Zenoh's queue is full, as rmw_zenoh's do.
        eprintln!(
            "robot {i}: {} odometry messages of {steps} steps",
            got("odom")
        );
        assert!(
            got("odom") * 100 >= steps * 95,
            "robot {i}: {} odometry messages of {steps} steps",
            got("odom")
        );
        for k in ["decode_errors", "reserialize_mismatches", "bad_attachments"] {
            assert_eq!(got(k), 0, "robot {i}: {k}");
        }
        assert_eq!(
            r["frame_id"],
            serde_json::json!(["world", format!("robot{i}/base_link")])
        );
    }
    // The tool's constant cmd_vel is what the plant applied to robot 4, step after step.
    let rec = record(&out);
    let (v, w, missed) = (rec.col("v_4"), rec.col("w_4"), rec.col("missed_4"));
    let driven = (0..v.len())
        .filter(|&k| missed[k] == 0.0 && v[k] == v4 && w[k] == w4)
        .count();
    let answered = missed.iter().filter(|&&m| m == 0.0).count();
    eprintln!(
        "robot 4: {answered} of {} steps answered from ROS 2, {driven} with the tool's twist",
        v.len()
    );
    assert_eq!(
        driven, answered,
        "every answered step applies the tool's Twist"
    );
    assert!(
        answered * 10 >= v.len() * 9,
        "robot 4 answered {answered} of {} steps",
        v.len()
    );
    // The last odometry the tool saw of robot 4 carries the applied twist.
    let last = &seen["robots"]["robot4"]["last"];
    assert_eq!(last[2].as_f64(), Some(v4), "{last}");
    let tokens = tokens_seen(&seen);
    let odom_pub = format!(
        "/MP/%/%robot2/formation_sim/%robot2%odom/nav_msgs::msg::dds_::Odometry_/{}/::,10:,:,:,,",
        rmw::ODOMETRY.hash
    );
    assert!(tokens.iter().any(|t| t.ends_with(&odom_pub)), "{tokens:#?}");
    let cmd_sub = format!(
        "/MS/%/%robot4/formation_sim/%robot4%cmd_vel/geometry_msgs::msg::dds_::Twist_/{}/::,10:,:,:,,",
        rmw::TWIST.hash
    );
    assert!(tokens.iter().any(|t| t.ends_with(&cmd_sub)), "{tokens:#?}");
    assert_clean(&prefix, &run);
}
