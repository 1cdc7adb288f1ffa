//! The ROS 2 messages the fleet speaks, as serde types, and their CDR encoding (via the
//! cdr-encoding crate) with the 4-byte encapsulation header rmw_zenoh payloads start with.
//!
//! Field order and types follow the Jazzy interface definitions (geometry_msgs, nav_msgs,
//! std_msgs, builtin_interfaces); the ros2 test decodes every message with rosbags' own
//! definitions of these types.

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the UNIX epoch.
    pub fn from_unix_ns(ns: i64) -> Self {
        Self {
            sec: i32::try_from(ns.div_euclid(1_000_000_000)).unwrap_or(i32::MAX),
            nanosec: u32::try_from(ns.rem_euclid(1_000_000_000)).unwrap_or(0),
        }
    }

    /// Nanoseconds since the UNIX epoch.
    pub fn to_unix_ns(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame id.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s (a unicycle uses x).
    pub linear: Vector3,
    /// Angular velocity, rad/s (a unicycle uses z).
    pub angular: Vector3,
}

impl Twist {
    /// The twist of a unicycle command (v, ω).
    pub fn unicycle(v: f64, w: f64) -> Self {
        Self {
            linear: Vector3 {
                x: v,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: w,
            },
        }
    }
}

/// `geometry_msgs/msg/Point`.
pub type Point = Vector3;

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// The rotation by `yaw` about z.
    pub fn from_yaw(yaw: f64) -> Self {
        let (s, c) = (yaw / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }

    /// Yaw (rotation about z, in (−π, π]) of a possibly tilted, possibly unnormalised
    /// rotation: the z-y-x Euler angle, atan2(2(wz + xy), 1 − 2(y² + z²)) scaled so that a
    /// non-unit quaternion gives the same angle.
    pub fn yaw(&self) -> f64 {
        let Self { x, y, z, w } = *self;
        (2.0 * (w * z + x * y)).atan2(w * w + x * x - y * y - z * z)
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance of (x, y, z, rot x, rot y, rot z).
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Twist.
    pub twist: Twist,
    /// Row-major 6×6 covariance.
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `nav_msgs/msg/Odometry`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame (`odom`).
    pub header: Header,
    /// Frame of the twist (`base_link`).
    pub child_frame_id: String,
    /// Pose in `header.frame_id`.
    pub pose: PoseWithCovariance,
    /// Twist in `child_frame_id`.
    pub twist: TwistWithCovariance,
}

impl Odometry {
    /// A planar odometry message: pose (x, y, θ) and the unicycle's (v, ω), no covariance.
    pub fn planar(
        stamp: Time,
        frame: &str,
        child: &str,
        x: f64,
        y: f64,
        theta: f64,
        v: f64,
        w: f64,
    ) -> Self {
        Self {
            header: Header {
                stamp,
                frame_id: frame.to_owned(),
            },
            child_frame_id: child.to_owned(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point { x, y, z: 0.0 },
                    orientation: Quaternion::from_yaw(theta),
                },
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist::unicycle(v, w),
                covariance: [0.0; 36],
            },
        }
    }
}

/// `geometry_msgs/msg/Pose2D`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2D {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
}

/// The encapsulation header of little-endian plain CDR (representation identifier CDR_LE,
/// options 0), which rmw_zenoh payloads start with (as Fast CDR writes them).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a payload does not decode.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the encapsulation header or not CDR_LE / CDR_BE.
    #[error("payload of {len} bytes does not start with a CDR encapsulation header")]
    Header {
        /// Bytes received.
        len: usize,
    },
    /// The body does not decode as the type.
    #[error("CDR body: {0}")]
    Body(#[from] cdr_encoding::Error),
}

/// Header + little-endian CDR body of `msg`.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, cdr_encoding::Error> {
    let body = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(msg)?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes a payload with either byte order's encapsulation header (a big-endian robot is
/// legal CDR).
pub fn decode<T: for<'de> Deserialize<'de>>(payload: &[u8]) -> Result<T, CdrError> {
    let header = payload
        .get(..4)
        .ok_or(CdrError::Header { len: payload.len() })?;
    let body = &payload[4..];
    let (msg, _) = match header[..2] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)?,
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)?,
        _ => return Err(CdrError::Header { len: payload.len() }),
    };
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_survives_the_quaternion_for_every_quadrant() {
        for k in -16..=16 {
            let yaw = f64::from(k) * 0.2;
            let wrapped = (yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let got = Quaternion::from_yaw(yaw).yaw();
            assert!((got - wrapped).abs() < 1e-12, "{yaw}: {got} vs {wrapped}");
        }
        let q = Quaternion::from_yaw(0.7);
        let scaled = Quaternion {
            x: q.x * 3.0,
            y: q.y * 3.0,
            z: q.z * 3.0,
            w: q.w * 3.0,
        };
        assert!((scaled.yaw() - 0.7).abs() < 1e-12);
    }

    #[test]
    fn twist_is_4_plus_48_bytes_and_round_trips() {
        let t = Twist::unicycle(0.25, -1.5);
        let b = encode(&t).expect("encodes");
        assert_eq!(b.len(), 4 + 48);
        assert_eq!(&b[..4], &CDR_LE_HEADER);
        assert_eq!(&b[4..12], &0.25f64.to_le_bytes());
        assert_eq!(decode::<Twist>(&b).expect("decodes"), t);
        assert!(decode::<Twist>(&b[..3]).is_err());
    }

    #[test]
    fn odometry_round_trips_and_aligns_doubles_after_the_strings() {
        let o = Odometry::planar(
            Time { sec: 5, nanosec: 7 },
            "odom",
            "base_link",
            1.0,
            2.0,
            0.5,
            0.1,
            0.2,
        );
        let b = encode(&o).expect("encodes");
        assert_eq!(decode::<Odometry>(&b).expect("decodes"), o);
        // stamp 8, "odom" 4+5, pad to 4, "base_link" 4+10, pad to 8, pose 56, 288, twist 48, 288.
        assert_eq!(b.len() - 4, 8 + 9 + 3 + 14 + 6 + 56 + 288 + 48 + 288);
    }
}
