//! `formation-ros2`: the fleet on ROS 2, over Zenoh in rmw_zenoh's wire format.
//!
//! Two directions (see docs/ros2.md): [`robots`] lets real ROS 2 robots replace the plant
//! (unchanged `formation-agent` processes drive them), [`expose`] shows the simulated plant's
//! robots to ROS 2 tools and lets a ROS 2 node control some of them. [`rmw`] is the wire
//! format (keys, attachment, liveliness tokens), [`msgs`] the messages and their CDR.

pub mod cli;
pub mod expose;
pub mod msgs;
pub mod node;
pub mod report;
pub mod rmw;
pub mod robots;
