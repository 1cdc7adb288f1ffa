//! Bounded waits: the longest sleep of the plant and of an agent before they re-check their
//! buffers, a wait's [`Deadline`], and which signals end a wait.

use super::{boxed, io_err, IpcError, Service};
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::EventActivation;
use std::time::{Duration, Instant};

/// Longest sleep of the plant's command wait right after a wake-up. iceoryx2 0.10 can lose a
/// wake-up when several notifiers share a listener (docs/iceoryx2-notes.md), and the plant's
/// listener has n of them, so it re-checks its buffer after every sleep; a healthy step wakes
/// on the notify long before.
pub const PLANT_WAIT_SLICE: Duration = Duration::from_millis(1);

/// Longest sleep of the plant's command wait: each sleep without a wake-up doubles the next,
/// from [`PLANT_WAIT_SLICE`] up to this.
pub const PLANT_WAIT_SLICE_MAX: Duration = Duration::from_millis(64);

/// Longest sleep of an agent's poses wait. An agent's listener has one notifier (the plant),
/// which cannot race with itself in lockstep; in real time a late agent can still lose a
/// wake-up to the plant's next tick, so it re-checks at least this often. Longer than any
/// control period, so a healthy agent never wakes without poses.
pub const AGENT_WAIT_SLICE: Duration = Duration::from_millis(20);

/// The end of a bounded wait, `timeout` after the reading it was taken from, which serves the
/// wait's first look at the clock: on every step's path a wait reads the clock once fewer.
#[derive(Clone, Copy, Debug)]
pub struct Deadline {
    at: Instant,
    unused: Option<Instant>,
}

impl Deadline {
    /// `timeout` from now.
    pub fn after(timeout: Duration) -> Self {
        let now = Instant::now();
        Self {
            at: now + timeout,
            unused: Some(now),
        }
    }

    /// When the wait ends.
    pub fn at(&self) -> Instant {
        self.at
    }

    /// Time left (zero once passed); the first call takes the reading the deadline came from.
    pub fn left(&mut self) -> Duration {
        let now = self.unused.take().unwrap_or_else(Instant::now);
        self.at.saturating_duration_since(now)
    }
}

/// Keeps a wait's interruption only if it was a termination request (SIGINT/SIGTERM).
///
/// Any handled signal interrupts the wait's syscall, SIGCONT after a SIGSTOP included, and
/// iceoryx2 reports every interruption alike; a resumed agent must carry on, not leave.
/// `Node::wait(0)` fails exactly when iceoryx2's handler saw a termination request.
pub(super) fn not_a_termination(
    res: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
    node: &Node<Service>,
) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    match res {
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal)
            if node.wait(Duration::ZERO).is_ok() =>
        {
            Ok(0)
        }
        other => other,
    }
}

/// Maps a listener wait failure; a signal is its own variant so callers can shut down cleanly.
pub(super) fn wait_err(service: &str, e: iceoryx2::port::listener::ListenerWaitError) -> IpcError {
    match e {
        iceoryx2::port::listener::ListenerWaitError::InterruptSignal => IpcError::Interrupted {
            service: service.to_owned(),
        },
        other => io_err("wait", service)(boxed(other)),
    }
}

/// `listener.timed_wait(callback, timeout)` with a timeout of at least 1 µs: every listener
/// wait of the fleet goes through here. iceoryx2 0.10's socket-based event sets SO_RCVTIMEO
/// from a timeval in whole microseconds, and a timeval of 0 means "no timeout", so a wait
/// under 1 µs blocks until the next notify — forever when no one sends (seen: a real-time
/// plant started without robot 2 hung in `recvfrom` when the last slice before a deadline was
/// a few hundred ns).
pub(super) fn timed_wait<F: FnMut(EventActivation)>(
    listener: &Listener<Service>,
    callback: F,
    timeout: Duration,
) -> Result<u64, ListenerWaitError> {
    listener.timed_wait(callback, timeout.max(Duration::from_micros(1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deadline_first_leaves_its_whole_timeout_then_counts_down_to_zero() {
        let timeout = Duration::from_millis(50);
        let mut d = Deadline::after(timeout);
        // The first look takes the reading the deadline came from: nothing has passed.
        assert_eq!(d.left(), timeout);
        std::thread::sleep(Duration::from_millis(1));
        let later = d.left();
        assert!(later < timeout, "{later:?} left after a sleep");
        std::thread::sleep(timeout);
        assert_eq!(d.left(), Duration::ZERO);
        assert!(d.at() <= Instant::now());
        assert_eq!(Deadline::after(Duration::ZERO).left(), Duration::ZERO);
    }
}
