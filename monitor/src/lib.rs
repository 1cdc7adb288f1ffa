//! # formation-monitor
//!
//! The fleet's monitor, one process beside the plant and the agents:
//!
//! - [`record`]: the recorder. Writes the run directory the in-process run writes (run.csv
//!   byte-identical for a lockstep fleet, paths.png, errors.png, summary.txt) plus run.mcap
//!   ([`mcap_log`]).
//! - [`watch`]: a live terminal view of tracking and formation errors, commands, clamps,
//!   deadline misses and loop latency.
//! - [`serve`]: the live fleet in Foxglove, a Foxglove WebSocket server on run.mcap's channels
//!   ([`topics`]).
//! - [`perturb`]: repositions one robot at the plant's next step.
//! - [`replay`]: plays a recorded run back into the live services, in place of a plant.
//!
//! The binary only parses the command line ([`cli`]) and maps errors to exit codes
//! ([`error::MonitorError::exit_code`]).

pub mod cli;
pub mod convert;
pub mod error;
pub mod fleet;
pub mod json_msgs;
pub mod mcap_log;
pub mod membership;
pub mod perturb;
pub mod progress;
pub mod record;
pub mod replay;
pub mod ros2_msgs;
pub mod scene;
pub mod serve;
pub mod topics;
pub mod watch;

pub use error::MonitorError;
