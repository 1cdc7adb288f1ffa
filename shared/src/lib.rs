//! # formation
//!
//! Saturated control of time-varying formations and trajectory tracking for unicycle
//! multi-agent systems, after the paper in `shared/paper/` (equation numbers refer to it).
//!
//! The math modules ([`kinematics`], [`mod@reference`], [`control`]) are pure functions: no I/O,
//! no clocks. The in-process run and every fleet process call the same code.

pub mod app;
pub mod control;
pub mod engine;
pub mod ipc;
pub mod jet;
pub mod kinematics;
pub mod membership;
pub mod msg;
pub mod record;
pub mod reference;
pub mod scenario;
pub mod sched;
pub mod sim;
pub mod stats;
pub mod validate;
