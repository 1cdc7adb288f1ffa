//! run.mcap: the run in the robotics log format Foxglove, the MCAP tools and ROS 2's rosbag2
//! read.
//!
//! One channel per topic of [`crate::topics`] (the live server's channels), `log_time` =
//! `publish_time` = simulated t_k in ns (not the wall clock, so a replay has the run's own time
//! axis), `sequence` = k:
//!
//! | topic             | schema                   | content per step                              |
//! |-------------------|--------------------------|-----------------------------------------------|
//! | `/poses`          | `foxglove.PosesInFrame`  | every robot's pose, frame `world`             |
//! | `/references`     | `foxglove.PosesInFrame`  | every robot's reference pose p_r,i(t_k)       |
//! | `/commands`       | `formation.Commands`     | applied v, ω per robot and the clamp flags    |
//! | `/telemetry`      | `formation.Telemetry`    | loop latency, deadline misses, plant flags    |
//! | `/errors`         | `formation.Errors`       | e_x, e_y, θ_e, \|e_i\| (11) and δ_ij (47)       |
//! | `/plot`           | `formation.Plot`         | per robot x, y, x_r, y_r as plain numbers     |
//! | `/scene`          | `foxglove.SceneUpdate`   | robots and references as arrows, paths lines  |
//! | `/robot_<i>/odom` | `nav_msgs/msg/Odometry`  | robot i's pose and applied twist (ROS 2, CDR) |
//!
//! Foxglove's 3D panel draws `/scene`, `/poses` and `/references` in frame `world`; seen from
//! the top that is the 2-D picture of the robots and their references. `/plot` is for the Plot
//! panel, which plots any numeric field: set its x axis to "path (accumulated)"
//! `/plot.robots[0].x` and the series to `/plot.robots[0].y` (and `.x_r`/`.y_r` for the
//! reference) to draw the paths of Fig. 1.

use crate::topics::{EncodeError, StepEncoder};
use formation::ipc::StepRecordFrame;
use formation::record::StepRow;
use mcap::records::{MessageHeader, Metadata};
use mcap::{McapResult, Writer};
use std::collections::BTreeMap;
use std::io::{Seek, Write};

pub use crate::json_msgs::{FRAME_ID, TOPICS};

/// Streams a run into an MCAP file, one call per step.
pub struct McapLog<W: Write + Seek> {
    writer: Writer<W>,
    channels: Vec<u16>,
    encoder: StepEncoder,
}

fn encode_err(e: EncodeError) -> mcap::McapError {
    mcap::McapError::Io(std::io::Error::other(e))
}

impl<W: Write + Seek> McapLog<W> {
    /// Starts the file: header, schemas, channels and the run's `metadata` (name `formation`).
    pub fn new(
        out: W,
        metadata: BTreeMap<String, String>,
        encoder: StepEncoder,
    ) -> McapResult<Self> {
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("formation-monitor ", env!("CARGO_PKG_VERSION")))
            .create(out)?;
        let mut channels = Vec::new();
        for t in encoder.topics().map_err(encode_err)? {
            let schema_id = writer.add_schema(&t.schema_name, &t.schema_encoding, &t.schema)?;
            channels.push(writer.add_channel(
                schema_id,
                &t.name,
                &t.message_encoding,
                &BTreeMap::new(),
            )?);
        }
        writer.write_metadata(&Metadata {
            name: "formation".to_owned(),
            metadata,
        })?;
        Ok(Self {
            writer,
            channels,
            encoder,
        })
    }

    /// Writes the messages of one step, one per channel: `row` as run.csv has it, `frame` as it
    /// came.
    pub fn write_step(&mut self, row: &StepRow, frame: &StepRecordFrame) -> McapResult<()> {
        let seq = u32::try_from(row.k).unwrap_or(u32::MAX);
        for m in self.encoder.encode(row, frame).map_err(encode_err)? {
            let header = MessageHeader {
                channel_id: self.channels[m.topic],
                sequence: seq,
                log_time: m.ns,
                publish_time: m.ns,
            };
            self.writer.write_to_known_channel(&header, &m.data)?;
        }
        Ok(())
    }

    /// Writes the summary section and the footer; returns the output.
    pub fn finish(mut self) -> McapResult<W> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::kinematics::{Command, Pose};
    use formation::msg::{PoseEntry, StepRecordHeader, StepRobotEntry, FLAG_CLAMPED_W};
    use formation::reference::RefSample;
    use serde_json::Value;
    use std::collections::HashMap;
    use std::io::Cursor;

    fn step(k: u64) -> (StepRow, StepRecordFrame) {
        let t = k as f64 * 0.01;
        let pose = |i: usize| Pose::new(i as f64 + t, 0.5, std::f64::consts::FRAC_PI_2);
        let row = StepRow {
            k,
            t,
            poses: (0..3).map(pose).collect(),
            commands: vec![Command::new(0.1, -0.2); 3],
            refs: (0..3)
                .map(|i| RefSample {
                    x: i as f64,
                    y: 0.5,
                    theta: 0.0,
                    v: 0.05,
                    w: 0.0,
                })
                .collect(),
        };
        let frame = StepRecordFrame {
            header: StepRecordHeader {
                k,
                n: 3,
                loop_latency_ns: 1500,
                ..Default::default()
            },
            robots: row
                .poses
                .iter()
                .map(|p| StepRobotEntry {
                    pose: PoseEntry {
                        x: p.x,
                        y: p.y,
                        theta: p.theta,
                    },
                    v: 0.1,
                    w: -0.2,
                    flags: FLAG_CLAMPED_W,
                    ..Default::default()
                })
                .collect(),
        };
        (row, frame)
    }

    #[test]
    fn mcap_round_trip_has_one_channel_per_topic_with_schemas_and_counts() {
        let encoder = StepEncoder::with_paths(vec![vec![(0.0, 0.5), (1.0, 0.5)]; 3], 5);
        let channels = encoder.topics().expect("topics");
        let mut log = McapLog::new(
            Cursor::new(Vec::new()),
            BTreeMap::from([("run".to_owned(), "t".to_owned())]),
            encoder,
        )
        .expect("start mcap");
        for k in 0..7 {
            let (row, frame) = step(k);
            log.write_step(&row, &frame).expect("write step");
        }
        let bytes = log.finish().expect("finish").into_inner();

        let summary = mcap::Summary::read(&bytes)
            .expect("read summary")
            .expect("a summary section");
        let mut topics: Vec<(String, String)> = summary
            .channels
            .values()
            .map(|c| {
                let schema = c.schema.as_ref().map_or("", |s| s.name.as_str());
                (c.topic.clone(), schema.to_owned())
            })
            .collect();
        topics.sort();
        let mut want: Vec<(String, String)> = TOPICS
            .iter()
            .map(|(t, s)| (t.to_string(), s.to_string()))
            .chain([("/scene".to_owned(), "foxglove.SceneUpdate".to_owned())])
            .chain((1..=3).map(|i| {
                (
                    format!("/robot_{i}/odom"),
                    "nav_msgs/msg/Odometry".to_owned(),
                )
            }))
            .collect();
        want.sort();
        assert_eq!(topics, want);
        let encodings = |name: &str| {
            summary
                .channels
                .values()
                .find(|c| c.topic == name)
                .map(|c| {
                    let s = c.schema.as_ref().map_or("", |s| s.encoding.as_str());
                    (s.to_owned(), c.message_encoding.clone())
                })
        };
        assert_eq!(
            encodings("/errors"),
            Some(("jsonschema".into(), "json".into()))
        );
        assert_eq!(
            encodings("/scene"),
            Some(("protobuf".into(), "protobuf".into()))
        );
        assert_eq!(
            encodings("/robot_2/odom"),
            Some(("ros2msg".into(), "cdr".into()))
        );

        let mut counts: HashMap<String, u64> = HashMap::new();
        let mut last_time = HashMap::new();
        for m in mcap::MessageStream::new(&bytes).expect("stream") {
            let m = m.expect("message");
            assert_eq!(m.log_time, m.publish_time);
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
            if m.channel.message_encoding != "json" {
                last_time.insert(m.channel.topic.clone(), (m.log_time, Value::Null));
                continue;
            }
            let v: Value = serde_json::from_slice(&m.data).expect("json message");
            if m.channel.topic == "/poses" {
                // θ = π/2 → q = (0, 0, sin π/4, cos π/4).
                let q = &v["poses"][0]["orientation"];
                assert!((q["z"].as_f64().unwrap_or(0.0) - 0.5f64.sqrt()).abs() < 1e-12);
                assert_eq!(v["frame_id"], FRAME_ID);
            }
            if m.channel.topic == "/errors" {
                assert_eq!(v["formation"].as_array().map(Vec::len), Some(3));
            }
            last_time.insert(
                m.channel.topic.clone(),
                (m.log_time, v["timestamp"].clone()),
            );
        }
        for t in &channels {
            let topic = t.name.as_str();
            assert_eq!(counts.get(topic), Some(&7), "{topic}");
            let (ns, ts) = &last_time[topic];
            assert_eq!(*ns, 60_000_000, "{topic}: t_6 = 0.06 s");
            if !ts.is_null() {
                assert_eq!(ts["sec"], 0);
                assert_eq!(ts["nsec"], 60_000_000);
            }
        }
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.message_count, 7 * channels.len() as u64);
        assert_eq!(stats.metadata_count, 1);
    }
}
