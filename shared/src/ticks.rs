//! The real-time schedule of a plant: step k is due at k·period after time started, and a
//! schedule that fell more than one period behind is moved on instead of being caught up.
//!
//! Why move it on: a host that stalls (a guest descheduled by its hypervisor, an overloaded
//! machine) wakes the plant many ticks late. Caught up tick by tick, every missed tick's
//! deadline is already past when its poses go out, so each robot "misses" every one of them
//! and, after `--stop-after-misses` of them in a row, the plant stops the whole fleet for a
//! stall that no controller caused. Moved on, the late step starts now and gets a whole
//! period; the slip is counted and reported as the plant's, not the controllers'. The
//! simulated time of a step stays k·h: only its wall-clock moment moves.
//!
//! Pure: the caller passes the time elapsed since the start, read from its own clock.

use std::time::Duration;

/// When one step is due and by when its commands must be in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// When the step starts, since time started.
    pub at: Duration,
    /// When its commands are due: one period after `at`.
    pub deadline: Duration,
    /// How far the schedule was moved on at this step (it was more than one period late).
    pub slipped: Option<Duration>,
}

/// Ticks at a fixed period, moved on after each stall longer than one period.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Schedule {
    period: Duration,
    /// Added to k·period: the sum of every slip so far.
    offset: Duration,
    slips: u64,
}

impl Schedule {
    /// Ticks every `period`, step 0 at the start.
    pub fn new(period: Duration) -> Self {
        Self {
            period,
            offset: Duration::ZERO,
            slips: 0,
        }
    }

    /// The tick of step `k` for a caller who reads `now` (since the start) before it sleeps
    /// until [`Tick::at`]. Steps are asked for in increasing order.
    pub fn tick(&mut self, k: u64, now: Duration) -> Tick {
        let at = self.offset + self.period.mul_f64(k as f64);
        if now > at + self.period {
            let by = now - at;
            self.offset += by;
            self.slips += 1;
            return Tick {
                at: now,
                deadline: now + self.period,
                slipped: Some(by),
            };
        }
        Tick {
            at,
            deadline: at + self.period,
            slipped: None,
        }
    }

    /// How often the schedule was moved on.
    pub fn slips(&self) -> u64 {
        self.slips
    }

    /// How far it was moved on in all.
    pub fn slipped(&self) -> Duration {
        self.offset
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn on_time_and_slightly_late_steps_keep_the_schedule() {
        let mut s = Schedule::new(MS);
        let t = s.tick(0, Duration::ZERO);
        assert_eq!((t.at, t.deadline, t.slipped), (Duration::ZERO, MS, None));
        // Late by less than a period: the deadline stays where the schedule puts it.
        let t = s.tick(3, 3 * MS + MS / 2);
        assert_eq!((t.at, t.deadline, t.slipped), (3 * MS, 4 * MS, None));
        let t = s.tick(4, 5 * MS);
        assert_eq!(t.slipped, None, "exactly one period late is not a slip");
        assert_eq!(s.slips(), 0);
    }

    #[test]
    fn a_stall_moves_the_schedule_on_once_and_gives_the_step_a_whole_period() {
        let mut s = Schedule::new(MS);
        for k in 0..10 {
            s.tick(k, k as u32 * MS);
        }
        // The host stalls 9.5 ms: step 10 is asked for at 19.5 ms.
        let now = Duration::from_micros(19_500);
        let t = s.tick(10, now);
        assert_eq!(t.at, now);
        assert_eq!(t.deadline, now + MS);
        assert_eq!(t.slipped, Some(Duration::from_micros(9_500)));
        // The steps after it follow the moved schedule: no burst of overdue ticks.
        let t = s.tick(11, now + Duration::from_micros(100));
        assert_eq!((t.at, t.slipped), (now + MS, None));
        assert_eq!((s.slips(), s.slipped()), (1, Duration::from_micros(9_500)));
    }

    #[test]
    fn an_overloaded_plant_slips_every_step_and_still_gives_each_a_period() {
        let mut s = Schedule::new(MS);
        let mut now = Duration::ZERO;
        for k in 0..5 {
            let t = s.tick(k, now);
            if k > 0 {
                assert_eq!((t.at, t.slipped), (now, Some(2 * MS)), "step {k}");
            }
            assert_eq!(t.deadline - t.at, MS);
            now = t.at + 3 * MS; // each step takes three periods
        }
        assert_eq!(s.slips(), 4);
    }
}
