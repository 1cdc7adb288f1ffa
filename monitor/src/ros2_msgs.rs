//! `/robot_<i>/odom`: each robot as a ROS 2 `nav_msgs/msg/Odometry`, CDR-encoded with its
//! `ros2msg` schema, so run.mcap is a recording `ros2 bag` and rosbags users read as they would
//! one of their own robots.
//!
//! The pose is the robot's pose at t_k in frame `world`, the twist the command the plant applied
//! on [t_k, t_{k+1}) in the robot's own frame (`robot_<i>/base_link`: v along x, ω about z).
//! Covariances are zero: the simulated pose is exact. The stamp is the simulated time.
//!
//! The definitions are those of ROS 2's common_interfaces (nav_msgs/msg/Odometry.msg,
//! geometry_msgs/msg/{PoseWithCovariance,Pose,Point,Quaternion,TwistWithCovariance,Twist,
//! Vector3}.msg, std_msgs/msg/Header.msg) and rcl_interfaces (builtin_interfaces/msg/Time.msg),
//! comments left out, written out in the concatenated form rosbag2 stores in a bag (the type's
//! own definition, then each dependency after a line of 80 `=` and `MSG: pkg/Name`).

use formation::record::StepRow;
use serde::ser::{Serialize, SerializeTuple, Serializer};

/// The schema name of the channels.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";

/// The full definition of `nav_msgs/msg/Odometry`, in the `ros2msg` schema encoding.
pub const ODOMETRY_DEFINITION: &str = "\
std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/PoseWithCovariance
geometry_msgs/Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
================================================================================
MSG: geometry_msgs/TwistWithCovariance
geometry_msgs/Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
";

/// CDR encapsulation header: plain CDR, little endian (representation id 0x0001), no options.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The topic of robot `id` (1-based).
pub fn odom_topic(id: usize) -> String {
    format!("/robot_{id}/odom")
}

#[derive(serde::Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(serde::Serialize)]
struct Header<'a> {
    stamp: Time,
    frame_id: &'a str,
}

#[derive(serde::Serialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(serde::Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

/// `float64[36]`: a fixed-size array, no length on the wire (serde's arrays stop at 32).
struct Covariance([f64; 36]);

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

#[derive(serde::Serialize)]
struct PoseWithCovariance {
    position: Xyz,
    orientation: Quaternion,
    covariance: Covariance,
}

#[derive(serde::Serialize)]
struct TwistWithCovariance {
    linear: Xyz,
    angular: Xyz,
    covariance: Covariance,
}

#[derive(serde::Serialize)]
struct Odometry<'a> {
    header: Header<'a>,
    child_frame_id: &'a str,
    pose: PoseWithCovariance,
    twist: TwistWithCovariance,
}

/// One `nav_msgs/msg/Odometry` per robot of `row`, CDR with its encapsulation header; `ns` is
/// the step's simulated time.
pub fn odometry(
    row: &StepRow,
    ns: u64,
    frame_id: &str,
) -> Result<Vec<Vec<u8>>, cdr_encoding::Error> {
    let stamp = || Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: (ns % 1_000_000_000) as u32,
    };
    row.poses
        .iter()
        .zip(&row.commands)
        .enumerate()
        .map(|(i, (p, c))| {
            let child = format!("robot_{}/base_link", i + 1);
            let (s, co) = (p.theta / 2.0).sin_cos();
            let msg = Odometry {
                header: Header {
                    stamp: stamp(),
                    frame_id,
                },
                child_frame_id: &child,
                pose: PoseWithCovariance {
                    position: Xyz {
                        x: p.x,
                        y: p.y,
                        z: 0.0,
                    },
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: s,
                        w: co,
                    },
                    covariance: Covariance([0.0; 36]),
                },
                twist: TwistWithCovariance {
                    linear: Xyz {
                        x: c.v,
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: Xyz {
                        x: 0.0,
                        y: 0.0,
                        z: c.w,
                    },
                    covariance: Covariance([0.0; 36]),
                },
            };
            // Alignment counts from the end of the encapsulation header, so the body is
            // serialized on its own and the header put in front.
            let body = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&msg)?;
            let mut out = Vec::with_capacity(CDR_LE.len() + body.len());
            out.extend_from_slice(&CDR_LE);
            out.extend_from_slice(&body);
            Ok(out)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::kinematics::{Command, Pose};
    use formation::reference::RefSample;

    #[test]
    fn odometry_has_the_layout_of_the_ros2_definition() {
        let row = StepRow {
            k: 150,
            t: 1.5,
            poses: vec![Pose::new(0.25, -0.5, 0.0)],
            commands: vec![Command::new(0.1, -0.2)],
            refs: vec![RefSample {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                w: 0.0,
            }],
        };
        let bytes = odometry(&row, 1_500_000_000, "world").expect("cdr");
        let b = &bytes[0];
        assert_eq!(&b[..4], &CDR_LE);
        let body = &b[4..];
        let u32_at = |o: usize| u32::from_le_bytes(body[o..o + 4].try_into().expect("4 bytes"));
        let f64_at = |o: usize| f64::from_le_bytes(body[o..o + 8].try_into().expect("8 bytes"));
        assert_eq!(u32_at(0), 1, "sec");
        assert_eq!(u32_at(4), 500_000_000, "nanosec");
        assert_eq!(u32_at(8), 6, "\"world\" and its NUL");
        assert_eq!(&body[12..18], b"world\0");
        // child_frame_id at 18, padded to 20.
        assert_eq!(u32_at(20), 18);
        assert_eq!(&body[24..42], b"robot_1/base_link\0");
        // Pose position aligned to 8: offset 48.
        assert_eq!(f64_at(48), 0.25);
        assert_eq!(f64_at(56), -0.5);
        assert_eq!(f64_at(96), 1.0, "w of the identity quaternion");
        // 36 covariances after the 7 pose values; then twist linear.x and angular.z.
        let twist = 48 + 7 * 8 + 36 * 8;
        assert_eq!(f64_at(twist), 0.1);
        assert_eq!(f64_at(twist + 40), -0.2);
        assert_eq!(body.len(), twist + 6 * 8 + 36 * 8);
    }
}
