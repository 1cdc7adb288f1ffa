//! The JSON channels of a run: what run.mcap has carried from the start, and the live server
//! streams the same bytes.
//!
//! | topic         | schema                  | content per step                              |
//! |---------------|-------------------------|-----------------------------------------------|
//! | `/poses`      | `foxglove.PosesInFrame` | every robot's pose, frame `world`             |
//! | `/references` | `foxglove.PosesInFrame` | every robot's reference pose p_r,i(t_k)       |
//! | `/commands`   | `formation.Commands`    | applied v, ω per robot and the clamp flags    |
//! | `/telemetry`  | `formation.Telemetry`   | loop latency, deadline misses, plant flags    |
//! | `/errors`     | `formation.Errors`      | e_x, e_y, θ_e, \|e_i\| (11) and δ_ij (47)       |
//! | `/plot`       | `formation.Plot`        | per robot x, y, x_r, y_r as plain numbers     |
//!
//! Messages are plain JSON objects with arrays of per-robot objects, so Foxglove's Plot panel
//! plots a path such as `/errors.tracking[0].norm` or `/telemetry.loop_latency_us` directly.

use formation::ipc::StepRecordFrame;
use formation::msg::{FLAG_CLAMPED_V, FLAG_CLAMPED_W, FLAG_REPOSITIONED, FLAG_STOPPED};
use formation::record::errors::{
    formation_errors, max_formation_error, max_tracking_error, pairs, tracking_errors,
};
use formation::record::StepRow;
use serde::Serialize;
use serde_json::{json, Value};

/// Topics and their schema names, in channel order.
pub const TOPICS: [(&str, &str); 6] = [
    ("/poses", "foxglove.PosesInFrame"),
    ("/references", "foxglove.PosesInFrame"),
    ("/commands", "formation.Commands"),
    ("/telemetry", "formation.Telemetry"),
    ("/errors", "formation.Errors"),
    ("/plot", "formation.Plot"),
];

/// The fixed frame every pose is expressed in.
pub const FRAME_ID: &str = "world";

/// The messages of one step, one per topic of [`TOPICS`] in its order: `row` as run.csv has
/// it, `frame` as it came.
pub fn encode(row: &StepRow, frame: &StepRecordFrame) -> serde_json::Result<Vec<Vec<u8>>> {
    let ns = sim_time_ns(row.t);
    let timestamp = Time::from_ns(ns);
    let flag = |i: usize, f: u32| frame.robots.get(i).is_some_and(|r| r.flags & f != 0);

    let mut out = Vec::with_capacity(TOPICS.len());
    let poses = PosesInFrame {
        timestamp,
        frame_id: FRAME_ID,
        poses: row
            .poses
            .iter()
            .map(|p| FoxPose::planar(p.x, p.y, p.theta))
            .collect(),
    };
    out.push(serde_json::to_vec(&poses)?);
    let refs = PosesInFrame {
        timestamp,
        frame_id: FRAME_ID,
        poses: row
            .refs
            .iter()
            .map(|r| FoxPose::planar(r.x, r.y, r.theta))
            .collect(),
    };
    out.push(serde_json::to_vec(&refs)?);
    let commands = Commands {
        timestamp,
        k: row.k,
        t: row.t,
        robots: row
            .commands
            .iter()
            .enumerate()
            .map(|(i, c)| RobotCommand {
                id: i + 1,
                v: c.v,
                w: c.w,
                clamped_v: flag(i, FLAG_CLAMPED_V),
                clamped_w: flag(i, FLAG_CLAMPED_W),
            })
            .collect(),
    };
    out.push(serde_json::to_vec(&commands)?);
    let telemetry = Telemetry {
        timestamp,
        k: row.k,
        t: row.t,
        loop_latency_us: frame.header.loop_latency_ns as f64 / 1e3,
        misses: frame.header.misses,
        robots: frame
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| RobotTelemetry {
                id: i + 1,
                missed: r.missed != 0,
                cmd_latency_us: r.cmd_latency_ns as f64 / 1e3,
                repositioned: r.flags & FLAG_REPOSITIONED != 0,
                stopped: r.flags & FLAG_STOPPED != 0,
            })
            .collect(),
    };
    out.push(serde_json::to_vec(&telemetry)?);
    let errors = Errors {
        timestamp,
        k: row.k,
        t: row.t,
        max_tracking: max_tracking_error(row),
        max_formation: max_formation_error(row),
        tracking: tracking_errors(row)
            .iter()
            .enumerate()
            .map(|(i, e)| Tracking {
                id: i + 1,
                e_x: e.e_x,
                e_y: e.e_y,
                theta_e: e.theta_e,
                norm: e.norm(),
            })
            .collect(),
        formation: pairs(row.poses.len())
            .zip(formation_errors(row))
            .map(|((i, j), delta)| Formation {
                i: i + 1,
                j: j + 1,
                delta,
            })
            .collect(),
    };
    out.push(serde_json::to_vec(&errors)?);
    let plot = Plot {
        timestamp,
        t: row.t,
        max_formation: max_formation_error(row),
        robots: row
            .poses
            .iter()
            .zip(&row.refs)
            .enumerate()
            .map(|(i, (p, r))| PlotRobot {
                id: i + 1,
                x: p.x,
                y: p.y,
                x_r: r.x,
                y_r: r.y,
            })
            .collect(),
    };
    out.push(serde_json::to_vec(&plot)?);
    Ok(out)
}

/// t [s] → ns; t_k ≥ 0 always, and 2⁶⁴ ns are 584 years.
pub fn sim_time_ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// Foxglove's `time`: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

impl Time {
    fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct FoxPose {
    position: Vector3,
    orientation: Quaternion,
}

impl FoxPose {
    /// A pose in the plane: heading θ is a rotation about z, q = (0, 0, sin θ/2, cos θ/2).
    fn planar(x: f64, y: f64, theta: f64) -> Self {
        let (s, c) = (theta / 2.0).sin_cos();
        Self {
            position: Vector3 { x, y, z: 0.0 },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: s,
                w: c,
            },
        }
    }
}

#[derive(Serialize)]
struct PosesInFrame {
    timestamp: Time,
    frame_id: &'static str,
    poses: Vec<FoxPose>,
}

#[derive(Serialize)]
struct RobotCommand {
    id: usize,
    v: f64,
    w: f64,
    clamped_v: bool,
    clamped_w: bool,
}

#[derive(Serialize)]
struct Commands {
    timestamp: Time,
    k: u64,
    t: f64,
    robots: Vec<RobotCommand>,
}

#[derive(Serialize)]
struct RobotTelemetry {
    id: usize,
    missed: bool,
    cmd_latency_us: f64,
    repositioned: bool,
    stopped: bool,
}

#[derive(Serialize)]
struct Telemetry {
    timestamp: Time,
    k: u64,
    t: f64,
    loop_latency_us: f64,
    misses: u32,
    robots: Vec<RobotTelemetry>,
}

#[derive(Serialize)]
struct Tracking {
    id: usize,
    e_x: f64,
    e_y: f64,
    theta_e: f64,
    norm: f64,
}

#[derive(Serialize)]
struct Formation {
    i: usize,
    j: usize,
    delta: f64,
}

#[derive(Serialize)]
struct Errors {
    timestamp: Time,
    k: u64,
    t: f64,
    max_tracking: f64,
    max_formation: f64,
    tracking: Vec<Tracking>,
    formation: Vec<Formation>,
}

#[derive(Serialize)]
struct PlotRobot {
    id: usize,
    x: f64,
    y: f64,
    x_r: f64,
    y_r: f64,
}

#[derive(Serialize)]
struct Plot {
    timestamp: Time,
    t: f64,
    max_formation: f64,
    robots: Vec<PlotRobot>,
}

fn time_schema(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        }
    })
}

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn integer(description: &str) -> Value {
    json!({ "type": "integer", "description": description })
}

fn boolean(description: &str) -> Value {
    json!({ "type": "boolean", "description": description })
}

fn object(title: &str, description: &str, properties: Value) -> Value {
    let required: Vec<String> = properties
        .as_object()
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required
    })
}

fn array_of(description: &str, items: Value) -> Value {
    json!({ "type": "array", "description": description, "items": items })
}

/// The JSON schema of each schema name in [`TOPICS`]. `foxglove.PosesInFrame` follows
/// Foxglove's published definition (timestamp, frame_id, poses of position + quaternion), which
/// is what makes the 3D panel draw it.
pub fn schema_of(name: &str) -> Value {
    let step = |props: Value| {
        let mut p = json!({
            "timestamp": time_schema("Simulated time t_k"),
            "k": integer("Step index"),
            "t": number("Simulated time t_k [s]")
        });
        if let (Some(p), Some(extra)) = (p.as_object_mut(), props.as_object()) {
            p.extend(extra.clone());
        }
        p
    };
    match name {
        "foxglove.PosesInFrame" => {
            let vector = object(
                "foxglove.Vector3",
                "Position [m]",
                json!({ "x": number("x"), "y": number("y"), "z": number("z") }),
            );
            let quaternion = object(
                "foxglove.Quaternion",
                "Orientation",
                json!({ "x": number("x"), "y": number("y"), "z": number("z"), "w": number("w") }),
            );
            let pose = object(
                "foxglove.Pose",
                "Position and orientation in 3D space",
                json!({ "position": vector, "orientation": quaternion }),
            );
            object(
                "foxglove.PosesInFrame",
                "Timestamped poses in one frame of reference",
                json!({
                    "timestamp": time_schema("Timestamp of the poses"),
                    "frame_id": { "type": "string", "description": "Frame of reference" },
                    "poses": array_of("Poses, robot i at index i-1", pose)
                }),
            )
        }
        "formation.Commands" => object(
            "formation.Commands",
            "Commands the plant applied on [t_k, t_k+1), after its clamp (23)",
            step(json!({
                "robots": array_of("Per robot, robot i at index i-1", object(
                    "formation.RobotCommand",
                    "One robot's applied command",
                    json!({
                        "id": integer("Robot id, 1-based"),
                        "v": number("Linear speed [m/s]"),
                        "w": number("Angular speed [rad/s]"),
                        "clamped_v": boolean("The clamp changed v"),
                        "clamped_w": boolean("The clamp changed w")
                    }),
                ))
            })),
        ),
        "formation.Telemetry" => object(
            "formation.Telemetry",
            "The plant's timing of step k",
            step(json!({
                "loop_latency_us": number("Poses published to commands collected [us]"),
                "misses": integer("Robots that missed the deadline"),
                "robots": array_of("Per robot, robot i at index i-1", object(
                    "formation.RobotTelemetry",
                    "One robot in step k",
                    json!({
                        "id": integer("Robot id, 1-based"),
                        "missed": boolean("No command before the deadline"),
                        "cmd_latency_us": number("Poses published to this command received [us]"),
                        "repositioned": boolean("Repositioned at t_k (disturbance or perturb)"),
                        "stopped": boolean("Stopped after too many consecutive misses")
                    }),
                ))
            })),
        ),
        "formation.Errors" => object(
            "formation.Errors",
            "Tracking errors (11a,b) and formation errors (47) at t_k",
            step(json!({
                "max_tracking": number("max_i |e_i| [m]"),
                "max_formation": number("max_ij |delta_ij| [m]"),
                "tracking": array_of("Per robot, robot i at index i-1", object(
                    "formation.TrackingError",
                    "World-frame tracking error of one robot (11a,b)",
                    json!({
                        "id": integer("Robot id, 1-based"),
                        "e_x": number("x_r - x [m]"),
                        "e_y": number("y_r - y [m]"),
                        "theta_e": number("theta_r - theta [rad], not wrapped"),
                        "norm": number("|e_i| [m]")
                    }),
                )),
                "formation": array_of("Pairs i < j in run.csv order", object(
                    "formation.FormationError",
                    "delta_ij = Delta_r,ij - Delta_ij (47)",
                    json!({
                        "i": integer("First robot, 1-based"),
                        "j": integer("Second robot, 1-based"),
                        "delta": number("delta_ij [m]")
                    }),
                ))
            })),
        ),
        "formation.Plot" => object(
            "formation.Plot",
            "Positions and references as plain numbers, for an x-y Plot panel",
            json!({
                "timestamp": time_schema("Simulated time t_k"),
                "t": number("Simulated time t_k [s]"),
                "max_formation": number("max_ij |delta_ij| [m]"),
                "robots": array_of("Per robot, robot i at index i-1", object(
                    "formation.PlotRobot",
                    "One robot's position and reference position",
                    json!({
                        "id": integer("Robot id, 1-based"),
                        "x": number("x [m]"),
                        "y": number("y [m]"),
                        "x_r": number("Reference x_r [m]"),
                        "y_r": number("Reference y_r [m]")
                    }),
                ))
            }),
        ),
        other => json!({ "title": other }),
    }
}
