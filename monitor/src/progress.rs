//! The recorder's live progress line (`record --progress`): step and time, the worst formation
//! and tracking error of the newest step, and the deadline misses so far, redrawn in place a
//! few times a second.
//!
//! It is drawn on the controlling terminal (`/dev/tty`), not on stderr: under launch.sh the
//! recorder's stderr is a pipe to the line prefixer, which would turn every redraw into a new
//! line. Without a terminal (CI, a redirect, `setsid`) opening it fails and the line stays off.

use formation::record::errors::{max_formation_error, tracking_errors};
use formation::record::StepRow;
use std::fs::File;
use std::io::Write;
use std::time::{Duration, Instant};

/// Redraws per second at most: a live view without costing the writer thread anything.
const REDRAW: Duration = Duration::from_millis(250);

/// The progress line, or nothing when disabled or without a terminal.
#[derive(Debug)]
pub struct Progress {
    tty: Option<File>,
    steps: u64,
    misses: u64,
    last: Option<Instant>,
}

impl Progress {
    /// A progress line for a run of steps 0..=`steps`, if `enabled` and a terminal is there.
    pub fn new(enabled: bool, steps: u64) -> Self {
        let tty = enabled
            .then(|| File::options().write(true).open("/dev/tty").ok())
            .flatten();
        Self {
            tty,
            steps,
            misses: 0,
            last: None,
        }
    }

    /// Counts the step's `misses` and redraws if the last redraw is old enough.
    pub fn step(&mut self, row: &StepRow, misses: u32) {
        self.misses += u64::from(misses);
        let Some(tty) = self.tty.as_mut() else {
            return;
        };
        if self.last.is_some_and(|t| t.elapsed() < REDRAW) && row.k < self.steps {
            return;
        }
        self.last = Some(Instant::now());
        let track = tracking_errors(row)
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        let line = line(
            row,
            self.steps,
            max_formation_error(row),
            track,
            self.misses,
        );
        // A terminal that went away is no reason to stop recording: drop the line.
        if write!(tty, "\r\x1b[K{line}")
            .and_then(|()| tty.flush())
            .is_err()
        {
            self.tty = None;
        }
    }

    /// Clears the line, so the recorder's report starts on a clean one.
    pub fn finish(&mut self) {
        if let Some(tty) = self.tty.as_mut() {
            let _ = write!(tty, "\r\x1b[K").and_then(|()| tty.flush());
        }
        self.tty = None;
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// `[progress] step 2000/6000  t = 20.00 s  max|δ| 0.4 mm  max|e| 1.2 mm  misses 0`.
fn line(row: &StepRow, steps: u64, delta: f64, track: f64, misses: u64) -> String {
    format!(
        "[progress] step {}/{steps}  t = {:.2} s  max|δ_ij| {:.1} mm  max|e_i| {:.1} mm  misses {misses}",
        row.k,
        row.t,
        delta * 1e3,
        track * 1e3
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::kinematics::{Command, Pose};
    use formation::reference::RefSample;

    #[test]
    fn the_line_states_step_time_errors_in_mm_and_misses() {
        let r = |x: f64| RefSample {
            x,
            ..RefSample::default()
        };
        let row = StepRow {
            k: 2000,
            t: 20.0,
            poses: vec![Pose::new(0.0, 0.003, 0.0), Pose::new(1.0, 0.0, 0.0)],
            commands: vec![Command { v: 0.0, w: 0.0 }; 2],
            refs: vec![r(0.0), r(1.0)],
        };
        let track = tracking_errors(&row)
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        let text = line(&row, 6000, max_formation_error(&row), track, 3);
        assert_eq!(
            text,
            "[progress] step 2000/6000  t = 20.00 s  max|δ_ij| 0.0 mm  max|e_i| 3.0 mm  misses 3"
        );
    }

    #[test]
    fn without_a_request_nothing_is_opened() {
        assert!(Progress::new(false, 10).tty.is_none());
    }
}
