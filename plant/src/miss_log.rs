//! The log line of a step whose commands missed their deadline, at most one a second.
//!
//! The end-of-run line only counts each robot's misses. When one step at n = 64 and 100 Hz
//! missed for 20 robots at once, nothing said which step it was, so it could not be matched
//! against a trace (docs/benchmarks.md, "Misses at n = 64, 100 Hz, on this guest"). One line
//! per missed step would flood a pipe when a controller dies: a write on the loop made a
//! real-time plant overrun its ticks at n = 64 (see `doctor.rs`). So the first missed step
//! is named at once, and the ones after it, within a second, are summed into the next line.

use std::time::{Duration, Instant};

/// At most one line per this long.
const EVERY: Duration = Duration::from_secs(1);

/// Steps with misses since the last line, not named one by one.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Unnamed {
    steps: u64,
    misses: u64,
    last_k: u64,
}

/// What has been logged of the run's missed steps.
#[derive(Debug, Default)]
pub struct MissLog {
    last_line: Option<Instant>,
    unnamed: Unnamed,
}

impl MissLog {
    /// Step `k` ended at `now` without the commands of `robots` (0-based, in the formation).
    /// Returns the line to log, if one is due.
    pub fn step(&mut self, k: u64, robots: &[usize], now: Instant) -> Option<String> {
        if robots.is_empty() {
            return None;
        }
        if self
            .last_line
            .is_some_and(|t| now.saturating_duration_since(t) < EVERY)
        {
            let u = &mut self.unnamed;
            u.steps += 1;
            u.misses += robots.len() as u64;
            u.last_k = k;
            return None;
        }
        self.last_line = Some(now);
        let names: Vec<String> = robots.iter().map(|i| (i + 1).to_string()).collect();
        let mut line = format!(
            "step {k}: no command from robot(s) {} by the deadline",
            names.join(", ")
        );
        if let Some(more) = self.take_unnamed() {
            line.push_str(&format!("; before it, {more}"));
        }
        Some(line)
    }

    /// After the last step: the line for the missed steps not named yet, if any.
    pub fn finish(&mut self) -> Option<String> {
        self.take_unnamed()
            .map(|more| format!("deadline misses not logged one by one: {more}"))
    }

    fn take_unnamed(&mut self) -> Option<String> {
        let u = std::mem::take(&mut self.unnamed);
        (u.steps > 0).then(|| {
            format!(
                "{} more step(s) with {} miss(es) since the last such line, the last of them \
                 step {}",
                u.steps, u.misses, u.last_k
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_miss_is_named_the_next_within_a_second_are_summed() {
        let t0 = Instant::now();
        let ms = |m: u64| t0 + Duration::from_millis(m);
        let mut log = MissLog::default();
        assert_eq!(log.step(1, &[], ms(0)), None);
        assert_eq!(
            log.step(7, &[3, 19], ms(10)).as_deref(),
            Some("step 7: no command from robot(s) 4, 20 by the deadline")
        );
        assert_eq!(log.step(8, &[3], ms(20)), None);
        assert_eq!(log.step(9, &[3, 5, 6], ms(1009)), None);
        let line = log
            .step(120, &[0], ms(1010))
            .expect("a second after the last line");
        assert_eq!(
            line,
            "step 120: no command from robot(s) 1 by the deadline; before it, 2 more step(s) \
             with 4 miss(es) since the last such line, the last of them step 9"
        );
        assert_eq!(log.finish(), None, "nothing left unnamed");
        assert_eq!(log.step(121, &[1], ms(1100)), None);
        assert_eq!(
            log.finish().as_deref(),
            Some(
                "deadline misses not logged one by one: 1 more step(s) with 1 miss(es) since \
                 the last such line, the last of them step 121"
            )
        );
        assert_eq!(log.finish(), None);
    }
}
