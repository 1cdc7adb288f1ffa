//! The plant process: time, the exact integrator, actuator clamps and disturbances.

pub mod cli;
pub mod fleet;
pub mod in_process;
pub mod members;
