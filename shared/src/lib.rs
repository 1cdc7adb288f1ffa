//! # formation
//!
//! Saturated control of time-varying formations and trajectory tracking for unicycle
//! multi-agent systems, after the paper in `shared/paper/` (equation numbers refer to it).
//!
//! The math modules ([`kinematics`], [`mod@reference`], [`control`]) are pure functions: no I/O,
//! no clocks. The in-process run and every fleet process call the same code.
//!
//! # Features
//!
//! The core builds with `default-features = false` and depends only on serde, toml, thiserror,
//! nalgebra and tracing: [`kinematics`], [`mod@reference`], [`jet`], [`control`], [`scenario`],
//! [`validate`], [`membership`], [`engine`] (the plant's step every mode drives), [`ticks`] (its
//! real-time schedule), [`sim`] (the in-process run) and [`record`] without its figures
//! (the row type [`record::StepRow`], the errors of [`record::errors`], the safety report of
//! [`record::safety`], run.csv in [`record::csv`], the [`record::Summary`]). On top of it:
//!
//! | feature (default: both) | modules | dependencies |
//! |---|---|---|
//! | `ipc` | `ipc`, `msg`, `stats`, `sched`, `app`, and `membership::{flags_of, state_of_flags}` | iceoryx2, iceoryx2-cal, iceoryx2-bb-concurrency, iceoryx2-bb-posix, rustix, libc, hdrhistogram, tracing-subscriber, stats_alloc |
//! | `record` | `record::plot`, `record::output` (the run directory with its figures) | plotters, dejavu |
//!
//! `cargo run --release -p formation --no-default-features --example own_loop` runs the law on
//! a loop of the caller's own (`shared/examples/own_loop.rs`).

#[cfg(feature = "ipc")]
pub mod app;
pub mod control;
pub mod engine;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod jet;
pub mod kinematics;
pub mod membership;
#[cfg(feature = "ipc")]
pub mod msg;
pub mod record;
pub mod reference;
pub mod scenario;
#[cfg(feature = "ipc")]
pub mod sched;
pub mod sim;
#[cfg(feature = "ipc")]
pub mod stats;
pub mod ticks;
pub mod validate;
