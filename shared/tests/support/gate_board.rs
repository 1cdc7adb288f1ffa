//! The payload of the step-gate tests: the thread test (shared/tests/wake_gate.rs) and the
//! process test (tests/tests/wake_gate.rs) include this file by path, so both exchange the
//! same step data through the gate's segment.

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_concurrency::atomic::AtomicU64;

/// The step's data in the gate's payload: the plant's value per step, each of up to `MAX`
/// agents' answer.
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
pub struct Board<const MAX: usize> {
    pub value: AtomicU64,
    pub answers: [AtomicU64; MAX],
}

impl<const MAX: usize> Default for Board<MAX> {
    fn default() -> Self {
        Self {
            value: AtomicU64::new(0),
            answers: core::array::from_fn(|_| AtomicU64::new(u64::MAX)),
        }
    }
}

/// Agent `id`'s answer to step `k`.
pub fn answer(k: u64, id: u32) -> u64 {
    k * 1000 + u64::from(id)
}
