//! A flight recorder of the step hand-off: the last [`TRACE_LEN`] transport events of one
//! process (what it published and to how many ports, what it received, how its waits ended),
//! kept in a fixed ring and written out when a step stalls, so a lost step can be read
//! afterwards instead of guessed at.
//!
//! Recording is a copy of 32 bytes into a preallocated ring: no allocation, no system call
//! (the timestamp is a vDSO clock read, or one the caller took anyway), so it stays on in
//! every run.

use crate::msg::monotonic_ns;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Events kept per process: a few steps of a 64-robot fleet, hundreds of a small one.
pub const TRACE_LEN: usize = 1024;

/// Environment variable naming a directory for stall dumps; without it they go to the log.
pub const TRACE_DIR_ENV: &str = "FORMATION_TRACE_DIR";

/// One transport event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TraceEvent {
    /// Poses of step `k` sent: iceoryx2 delivered them to `delivered` subscribers and the
    /// notify reached `notified` listeners.
    PosesSent {
        /// Step.
        k: u64,
        /// Subscribers that got the sample (`send()`'s count).
        delivered: u32,
        /// Listeners woken (`notify()`'s count).
        notified: u32,
    },
    /// Poses of step `k` taken and accepted.
    PosesAccepted {
        /// Step.
        k: u64,
    },
    /// A poses sample of step `k` taken and rejected (see the log for why).
    PosesRejected {
        /// Step.
        k: u64,
    },
    /// A command of step `k` sent by this agent (stamped with its `t_publish_ns`, taken just
    /// before the send).
    CommandSent {
        /// Step.
        k: u64,
        /// Subscribers that got it.
        delivered: u32,
        /// Listeners woken.
        notified: u32,
    },
    /// A command of `agent` (0-based) for step `k` accepted by the plant.
    CommandAccepted {
        /// Step.
        k: u64,
        /// 0-based agent id.
        agent: u32,
    },
    /// A command sample rejected by the plant (see the log for why).
    CommandRejected {
        /// Step the sample claimed.
        k: u64,
        /// 0-based agent id it claimed.
        agent: u32,
    },
    /// Telemetry of step `k` sent to `delivered` subscribers.
    TelemetrySent {
        /// Step.
        k: u64,
        /// Subscribers that got it.
        delivered: u32,
    },
    /// Telemetry of step `k` taken by a monitor.
    TelemetryAccepted {
        /// Step.
        k: u64,
    },
    /// A recorder's acknowledgement of every step up to `k` (sent or received).
    Progress {
        /// Last step acknowledged.
        k: u64,
    },
    /// A wait returned after being woken with `events` event ids.
    Woke {
        /// Events taken from the listener.
        events: u32,
    },
    /// A bounded wait ended without a wake-up.
    TimedOut,
    /// Data was found only after a bounded wait ran out: its wake-up was lost (or was still
    /// in flight when the wait ended).
    LateWakeup,
}

/// The ring of one process.
#[derive(Debug, Clone)]
pub struct StepTrace {
    ring: Vec<(u64, TraceEvent)>,
    next: usize,
    total: u64,
}

impl Default for StepTrace {
    fn default() -> Self {
        Self {
            ring: Vec::with_capacity(TRACE_LEN),
            next: 0,
            total: 0,
        }
    }
}

impl StepTrace {
    /// Records `event` now.
    pub fn record(&mut self, event: TraceEvent) {
        self.record_at(monotonic_ns(), event);
    }

    /// Records `event` at `t_ns` [ns, CLOCK_MONOTONIC]: a reading the caller took for the
    /// same moment anyway (a sample's receive or publish time), which spares a clock read on
    /// the step's path.
    pub fn record_at(&mut self, t_ns: u64, event: TraceEvent) {
        let entry = (t_ns, event);
        if self.ring.len() < TRACE_LEN {
            self.ring.push(entry);
        } else {
            self.ring[self.next] = entry;
        }
        self.next = (self.next + 1) % TRACE_LEN;
        self.total += 1;
    }

    /// The kept events, oldest first.
    pub fn events(&self) -> impl Iterator<Item = &(u64, TraceEvent)> {
        let (newer, older) = self.ring.split_at(self.next.min(self.ring.len()));
        older.iter().chain(newer)
    }

    /// Events recorded since the process started (kept or not).
    pub fn total(&self) -> u64 {
        self.total
    }

    /// The kept events as text, one per line: time relative to the newest event, then the
    /// event.
    pub fn render(&self, who: &str, why: &str) -> String {
        let last = self.ring.iter().map(|(t, _)| *t).max().unwrap_or(0);
        let mut s = format!(
            "step trace of {who} ({why}): last {} of {} events, times in µs before the newest\n",
            self.ring.len(),
            self.total
        );
        for (t, e) in self.events() {
            let _ = writeln!(s, "{:>12.1} {e:?}", last.saturating_sub(*t) as f64 / 1e3);
        }
        s
    }

    /// Writes the trace where a person will find it: a file in `$FORMATION_TRACE_DIR` if that
    /// is set (named after `who` and the process id), else the log at `warn`. Returns the file.
    pub fn dump(&self, who: &str, why: &str) -> Option<PathBuf> {
        let text = self.render(who, why);
        if let Some(dir) = std::env::var_os(TRACE_DIR_ENV) {
            let clean: String = who
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
                .collect();
            let path = PathBuf::from(dir).join(format!("{clean}-{}.trace", std::process::id()));
            match std::fs::write(&path, &text) {
                Ok(()) => {
                    tracing::warn!("{why}: step trace written to {}", path.display());
                    return Some(path);
                }
                Err(e) => tracing::warn!("cannot write the step trace to {}: {e}", path.display()),
            }
        }
        tracing::warn!("{text}");
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ring_keeps_the_newest_events_in_order() {
        let mut t = StepTrace::default();
        for k in 0..(TRACE_LEN as u64 + 10) {
            t.record(TraceEvent::PosesAccepted { k });
        }
        let ks: Vec<u64> = t
            .events()
            .map(|(_, e)| match e {
                TraceEvent::PosesAccepted { k } => *k,
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(ks.len(), TRACE_LEN);
        assert_eq!(ks[0], 10);
        assert_eq!(*ks.last().unwrap(), TRACE_LEN as u64 + 9);
        assert!(ks.windows(2).all(|w| w[1] == w[0] + 1));
        assert_eq!(t.total(), TRACE_LEN as u64 + 10);
        let text = t.render("agent 1", "test");
        assert!(text.contains("PosesAccepted { k: 1033 }"), "{text}");
    }
}
