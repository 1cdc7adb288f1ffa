//! `formation-bridge`: one fleet over several hosts.
//!
//! Each host runs its part of the fleet (the plant, some agents, a monitor) on its own
//! iceoryx2 shared memory, and one bridge. Bridges forward the fleet's samples to each other
//! through Zenoh, unchanged, and stand in locally for the participants of the other hosts, so
//! plant, agents and monitors run exactly as on one machine. See docs/bridge.md.

pub mod bridge;
pub mod cli;
pub mod import;
pub mod keys;
pub mod opaque;
pub mod ports;
pub mod presence;
pub mod stats;
