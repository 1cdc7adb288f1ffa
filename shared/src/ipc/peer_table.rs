//! The reference positions q_r,j(t_k) of every robot, computed once per step by the plant and
//! read by the agents on the step gate (the gate's payload), instead of every agent evaluating
//! every trajectory.
//!
//! Each agent needs all n positions each step (e_j in (25), (26)), so a fleet of n agents
//! evaluated n² trajectories a step. At n = 64 that was 15–25 % of the fleet's lockstep CPU
//! (docs/benchmarks.md, "Peers' positions shared by the plant"). The plant writes row k + `AHEAD`
//! after publishing step k, so every row is ready long before its step; the values are the
//! plant's [`Trajectory::position`] of the same scenario, the very bits an agent would compute.
//!
//! A row is a seqlock with a single writer (the plant): its stamp is odd while the plant
//! writes it and `2k + 2` once it holds step k. A reader takes the row only if it sees the
//! same even stamp before and after copying it, the scenario hash matches its own and every
//! value is finite; otherwise it computes the positions itself. So a reader that lags more
//! than the ring behind, a plant that does not write rows (ROS 2 robots, a replay), a stale
//! segment or a remote plant only cost the agent the old computation, never a wrong value.
//!
//! [`Trajectory::position`]: crate::reference::Trajectory::position

use core::sync::atomic::{fence, Ordering};

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_concurrency::atomic::{AtomicU32, AtomicU64};

use super::MAX_FLEET;

/// Steps the plant writes ahead of the step it publishes.
pub const AHEAD: u64 = 16;

/// Rows in the ring: a row is rewritten `ROWS` steps after it was written, so a reader may lag
/// `ROWS − AHEAD` steps behind the plant and still find its row.
const ROWS: usize = 2 * AHEAD as usize;

const CAP: usize = MAX_FLEET as usize;

#[derive(Debug, ZeroCopySend)]
#[type_name("formation::PeerRowV1")]
#[repr(C)]
struct Row {
    stamp: AtomicU64,
    /// x and y of robot j as `f64::to_bits`.
    q: [[AtomicU64; 2]; CAP],
}

impl Default for Row {
    fn default() -> Self {
        Self {
            stamp: AtomicU64::new(0),
            q: core::array::from_fn(|_| [AtomicU64::new(0), AtomicU64::new(0)]),
        }
    }
}

/// The ring of rows in the step gate's segment.
#[derive(Debug, ZeroCopySend)]
#[type_name("formation::PeerTableV1")]
#[repr(C)]
pub struct PeerTable {
    scenario_hash: AtomicU64,
    n: AtomicU32,
    _pad: u32,
    rows: [Row; ROWS],
}

impl Default for PeerTable {
    fn default() -> Self {
        Self {
            scenario_hash: AtomicU64::new(0),
            n: AtomicU32::new(0),
            _pad: 0,
            rows: core::array::from_fn(|_| Row::default()),
        }
    }
}

fn stamp_of(k: u64) -> u64 {
    k.wrapping_mul(2).wrapping_add(2)
}

impl PeerTable {
    /// Empties every row and says whose they will be: called by the plant that owns the gate,
    /// before its first step, so rows of an earlier plant under the same name are never read.
    pub(crate) fn reset(&self, scenario_hash: u64, n: u32) {
        self.n.store(0, Ordering::Relaxed);
        for row in &self.rows {
            row.stamp.store(0, Ordering::Relaxed);
        }
        self.scenario_hash.store(scenario_hash, Ordering::Relaxed);
        self.n.store(n, Ordering::Release);
    }

    /// Writes row k: `q` yields q_r,j(t_k) of robot j = 0, 1, …, at most the table's n.
    pub(crate) fn write(&self, k: u64, q: impl IntoIterator<Item = [f64; 2]>) {
        let row = &self.rows[(k % ROWS as u64) as usize];
        let n = self.n.load(Ordering::Relaxed) as usize;
        row.stamp.store(stamp_of(k) | 1, Ordering::Relaxed);
        // Orders the odd stamp before the values: a reader that sees a new value also sees
        // the odd stamp (or a later one) when it checks again.
        fence(Ordering::Release);
        for (slot, [x, y]) in row.q[..n.min(CAP)].iter().zip(q) {
            slot[0].store(x.to_bits(), Ordering::Relaxed);
            slot[1].store(y.to_bits(), Ordering::Relaxed);
        }
        row.stamp.store(stamp_of(k), Ordering::Release);
    }

    /// Copies row k into `out` (one entry per robot) if it holds step k of the scenario
    /// `scenario_hash` for `out.len()` robots, unchanged while it was copied and finite.
    pub(crate) fn read(&self, k: u64, scenario_hash: u64, out: &mut [[f64; 2]]) -> bool {
        if self.n.load(Ordering::Acquire) as usize != out.len()
            || self.scenario_hash.load(Ordering::Relaxed) != scenario_hash
        {
            return false;
        }
        let row = &self.rows[(k % ROWS as u64) as usize];
        let before = row.stamp.load(Ordering::Acquire);
        if before != stamp_of(k) {
            return false;
        }
        let mut finite = true;
        for (o, slot) in out.iter_mut().zip(&row.q) {
            let q = [
                f64::from_bits(slot[0].load(Ordering::Relaxed)),
                f64::from_bits(slot[1].load(Ordering::Relaxed)),
            ];
            finite &= q[0].is_finite() && q[1].is_finite();
            *o = q;
        }
        // Orders the copies before the second stamp load: if the plant overwrote any value we
        // copied, this load sees its odd stamp or a later one.
        fence(Ordering::Acquire);
        finite && row.stamp.load(Ordering::Relaxed) == before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row_of(k: u64, n: usize) -> Vec<[f64; 2]> {
        (0..n).map(|j| [k as f64 + j as f64, -(k as f64)]).collect()
    }

    #[test]
    fn a_written_row_reads_back_for_its_step_and_scenario_only() {
        let t = PeerTable::default();
        t.reset(7, 3);
        let mut out = vec![[0.0; 2]; 3];
        assert!(!t.read(5, 7, &mut out), "nothing written yet");
        t.write(5, row_of(5, 3));
        assert!(t.read(5, 7, &mut out));
        assert_eq!(out, row_of(5, 3));
        assert!(!t.read(5, 8, &mut out), "another scenario");
        assert!(!t.read(5, 7, &mut [[0.0; 2]; 4]), "another fleet size");
        assert!(
            !t.read(5 + ROWS as u64, 7, &mut out),
            "same slot, later step"
        );
        t.write(5 + ROWS as u64, row_of(5 + ROWS as u64, 3));
        assert!(!t.read(5, 7, &mut out), "overwritten by a later step");
        t.reset(7, 3);
        assert!(
            !t.read(5 + ROWS as u64, 7, &mut out),
            "reset empties every row"
        );
    }

    #[test]
    fn a_non_finite_value_is_not_taken() {
        let t = PeerTable::default();
        t.reset(1, 2);
        t.write(0, [[0.0, 1.0], [f64::NAN, 0.0]]);
        assert!(!t.read(0, 1, &mut [[0.0; 2]; 2]));
    }

    /// One writer racing readers that copy the rows it is about to overwrite: a read that
    /// succeeds must hold exactly the row of its step, never a mix of two writes.
    #[test]
    fn readers_never_take_a_torn_row() {
        use std::sync::atomic::AtomicBool;
        let n = 64;
        let t = PeerTable::default();
        t.reset(3, n as u32);
        let latest = std::sync::atomic::AtomicU64::new(0);
        let stop = AtomicBool::new(false);
        let steps = 200_000u64;
        let (taken, refused) = std::thread::scope(|s| {
            let readers: Vec<_> = (0..2u64)
                .map(|r| {
                    let (t, latest, stop) = (&t, &latest, &stop);
                    s.spawn(move || {
                        let mut out = vec![[0.0; 2]; n];
                        let (mut ok, mut no, mut i) = (0u64, 0u64, r);
                        while !stop.load(Ordering::Relaxed) {
                            // The oldest rows still in the ring: the next writes replace them.
                            let back = ROWS as u64 - 1 - i % 3;
                            let k = latest.load(Ordering::Relaxed).saturating_sub(back);
                            if t.read(k, 3, &mut out) {
                                assert_eq!(out, row_of(k, n), "step {k}");
                                ok += 1;
                            } else {
                                no += 1;
                            }
                            i += 1;
                        }
                        (ok, no)
                    })
                })
                .collect();
            for k in 0..steps {
                t.write(k, row_of(k, n));
                latest.store(k, Ordering::Relaxed);
            }
            stop.store(true, Ordering::Relaxed);
            readers
                .into_iter()
                .map(|r| r.join().expect("reader"))
                .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
        });
        assert!(
            taken > 0,
            "no read succeeded ({refused} refused): the test tested nothing"
        );
    }
}
