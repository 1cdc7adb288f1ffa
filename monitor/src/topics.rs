//! The channels a run is published on, one list for run.mcap ([`crate::mcap_log`]) and the live
//! Foxglove server ([`crate::serve`]): the same topics, schemas and bytes in both.
//!
//! | topic              | schema (encoding)                            | per step                    |
//! |--------------------|----------------------------------------------|-----------------------------|
//! | `/poses` … `/plot` | see [`crate::json_msgs`] (jsonschema, json)  | poses, errors, commands, …  |
//! | `/scene`           | `foxglove.SceneUpdate` (protobuf)            | arrows, reference paths     |
//! | `/robot_<i>/odom`  | `nav_msgs/msg/Odometry` (ros2msg, cdr)       | robot i's pose and twist    |
//!
//! Every message's time is the simulated t_k in ns, not the wall clock.

use crate::json_msgs::{self, FRAME_ID, TOPICS};
use crate::ros2_msgs::{self, ODOMETRY, ODOMETRY_DEFINITION};
use crate::scene::{self, Scene};
use formation::ipc::StepRecordFrame;
use formation::record::StepRow;
use formation::sim::FleetModel;
use foxglove::schemas::SceneUpdate;
use foxglove::Encode;

pub use crate::json_msgs::sim_time_ns;

/// Why a step could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// A JSON message or schema.
    #[error("JSON encoding: {0}")]
    Json(#[from] serde_json::Error),
    /// A CDR message.
    #[error("CDR encoding: {0}")]
    Cdr(#[from] cdr_encoding::Error),
    /// A protobuf message.
    #[error("protobuf encoding: {0}")]
    Protobuf(<SceneUpdate as Encode>::Error),
}

/// One channel: its topic and how its messages are written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Topic name.
    pub name: String,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding: `jsonschema`, `protobuf` or `ros2msg`.
    pub schema_encoding: String,
    /// The schema itself.
    pub schema: Vec<u8>,
    /// Message encoding: `json`, `protobuf` or `cdr`.
    pub message_encoding: String,
}

/// One encoded message of a step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    /// Index of its channel in [`StepEncoder::topics`].
    pub topic: usize,
    /// Simulated time t_k [ns].
    pub ns: u64,
    /// The encoded message.
    pub data: Vec<u8>,
}

/// Encodes each step of a fleet for every channel.
#[derive(Debug, Clone)]
pub struct StepEncoder {
    n: usize,
    scene: Scene,
}

impl StepEncoder {
    /// The encoder of `model`'s fleet over steps 0..=`steps`; the reference paths are drawn
    /// from the model and sent once per simulated second.
    pub fn new(model: &FleetModel, steps: u64) -> Self {
        let per_second = if model.h > 0.0 {
            (1.0 / model.h).round() as u64
        } else {
            1
        };
        Self::with_paths(scene::reference_paths(model, steps), per_second)
    }

    /// An encoder with these reference paths (one per robot), sent every `path_every` steps.
    pub fn with_paths(paths: Vec<Vec<(f64, f64)>>, path_every: u64) -> Self {
        Self {
            n: paths.len(),
            scene: Scene::new(paths, path_every),
        }
    }

    /// The channels, in the order of [`Message::topic`].
    pub fn topics(&self) -> Result<Vec<Topic>, EncodeError> {
        let mut out = Vec::with_capacity(TOPICS.len() + 1 + self.n);
        for (name, schema) in TOPICS {
            out.push(Topic {
                name: name.to_owned(),
                schema_name: schema.to_owned(),
                schema_encoding: "jsonschema".to_owned(),
                schema: serde_json::to_vec(&json_msgs::schema_of(schema))?,
                message_encoding: "json".to_owned(),
            });
        }
        // The SDK always has the schemas of its own types; an empty one would still keep the
        // channel indices of [`Message::topic`] in place.
        let s = SceneUpdate::get_schema()
            .unwrap_or_else(|| foxglove::Schema::new("foxglove.SceneUpdate", "", Vec::new()));
        out.push(Topic {
            name: "/scene".to_owned(),
            schema_name: s.name,
            schema_encoding: s.encoding,
            schema: s.data.into_owned(),
            message_encoding: SceneUpdate::get_message_encoding(),
        });
        out.extend((1..=self.n).map(|i| Topic {
            name: ros2_msgs::odom_topic(i),
            schema_name: ODOMETRY.to_owned(),
            schema_encoding: "ros2msg".to_owned(),
            schema: ODOMETRY_DEFINITION.as_bytes().to_vec(),
            message_encoding: "cdr".to_owned(),
        }));
        Ok(out)
    }

    /// The messages of one step, one per channel: `row` as run.csv has it, `frame` as it came.
    pub fn encode(
        &self,
        row: &StepRow,
        frame: &StepRecordFrame,
    ) -> Result<Vec<Message>, EncodeError> {
        let ns = sim_time_ns(row.t);
        let mut data = json_msgs::encode(row, frame)?;
        let update = self.scene.update(row, ns, FRAME_ID);
        let mut buf = Vec::with_capacity(update.encoded_len().unwrap_or(1024));
        update.encode(&mut buf).map_err(EncodeError::Protobuf)?;
        data.push(buf);
        data.extend(ros2_msgs::odometry(row, ns, FRAME_ID)?);
        Ok(data
            .into_iter()
            .enumerate()
            .map(|(topic, data)| Message { topic, ns, data })
            .collect())
    }
}
