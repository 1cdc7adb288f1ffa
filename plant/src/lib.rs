//! The plant process: time, the exact integrator, actuator clamps and disturbances.

pub mod cli;
pub mod doctor;
pub mod driver;
pub mod fleet;
pub mod in_process;
pub mod miss_log;
