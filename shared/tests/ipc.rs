//! The transport's tests (the `ipc` feature) in one test binary. Each file below was its own
//! binary, and each linked iceoryx2 and the fleet's ports on its own: 75 s of compile time
//! (cargo --timings, 2026-12-22) for what now compiles once. The files keep their names and
//! paths; run one with a filter, e.g. `cargo test --release -p formation --test ipc
//! service_limits`.

#[path = "iceoryx2_board_writer.rs"]
mod iceoryx2_board_writer;
#[path = "iceoryx2_event_race.rs"]
mod iceoryx2_event_race;
#[path = "ipc_roundtrip.rs"]
mod ipc_roundtrip;
#[path = "message_contract.rs"]
mod message_contract;
#[path = "service_limits.rs"]
mod service_limits;
#[path = "wake_gate.rs"]
mod wake_gate;

// Counts heap allocations, so that a test run in a process of its own (see
// `ipc_roundtrip::a_command_too_late_for_the_gate_allocates_nothing`) can tell how often a call
// allocated; other tests pay two atomic adds per allocation.
#[global_allocator]
static ALLOCATOR: &formation::stats::StatsAlloc<std::alloc::System> =
    &formation::stats::INSTRUMENTED_SYSTEM;
