//! Optional scheduling knobs of the fleet processes: CPU pinning, SCHED_FIFO and timer slack.
//!
//! All of them are opt-in (`--pin-cpu`, `--rt-priority`, `--timer-slack-ns`) and fail soft in
//! the binaries: a refused knob is logged and the process runs with the default scheduling, so
//! a benchmark flag can never stop a fleet from running.

use std::io;

/// Pins the calling thread (the process's only thread in the fleet binaries) to CPU `cpu`.
///
/// Without pinning, the scheduler may wake a process on an idle virtual CPU, and waking an idle
/// vCPU costs tens of microseconds in a VM; pinning trades that for fixed co-location.
pub fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("CPU {cpu} is beyond CPU_SETSIZE"),
        ));
    }
    // SAFETY: `set` is a zero-initialised cpu_set_t owned by this frame; CPU_SET writes one bit
    // inside it (cpu < CPU_SETSIZE checked above); sched_setaffinity only reads `size_of` bytes
    // of it. No Rust invariant depends on the scheduler's choice of CPU.
    #[allow(unsafe_code)]
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1..=99). Needs CAP_SYS_NICE.
///
/// A FIFO process preempts every normal one as soon as its wake-up fires, which removes the
/// run-queue wait from the wake hop when other work shares the CPUs.
pub fn set_fifo_priority(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param borrowed for the call; pid 0 = this thread.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Whether the calling thread runs under a real-time policy (SCHED_FIFO or SCHED_RR).
pub fn is_real_time() -> bool {
    // SAFETY: sched_getscheduler takes a pid by value (0 = this thread) and touches no memory.
    #[allow(unsafe_code)]
    let policy = unsafe { libc::sched_getscheduler(0) };
    policy == libc::SCHED_FIFO || policy == libc::SCHED_RR
}

/// Sets this thread's timer slack to `ns` nanoseconds (the kernel default is 50 µs).
///
/// Sleeps of a normal thread may end up to the slack late, which a real-time tick at 1 kHz
/// sees directly as a late publish.
pub fn set_timer_slack_ns(ns: u64) -> io::Result<()> {
    // SAFETY: PR_SET_TIMERSLACK takes one unsigned long by value and touches no memory of ours.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Applies the optional knobs, logging (not failing on) every refusal.
pub fn apply(pin_cpu: Option<usize>, rt_priority: Option<i32>, timer_slack_ns: Option<u64>) {
    if let Some(cpu) = pin_cpu {
        match pin_to_cpu(cpu) {
            Ok(()) => tracing::debug!("pinned to CPU {cpu}"),
            Err(e) => tracing::warn!("cannot pin to CPU {cpu} ({e}); running unpinned"),
        }
    }
    if let Some(p) = rt_priority {
        match set_fifo_priority(p) {
            Ok(()) => tracing::debug!("SCHED_FIFO priority {p}"),
            Err(e) => {
                tracing::warn!("cannot use SCHED_FIFO priority {p} ({e}); running SCHED_OTHER")
            }
        }
    }
    if let Some(ns) = timer_slack_ns {
        if let Err(e) = set_timer_slack_ns(ns) {
            tracing::warn!("cannot set the timer slack to {ns} ns ({e})");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timer_slack_and_pinning_work_on_cpu_0() {
        set_timer_slack_ns(1_000).expect("PR_SET_TIMERSLACK is always allowed");
        // Runs on a thread of its own so the test thread's affinity is left alone.
        std::thread::spawn(|| pin_to_cpu(0).expect("CPU 0 exists"))
            .join()
            .expect("pinning thread");
        assert!(pin_to_cpu(usize::MAX).is_err());
    }

    #[test]
    fn is_real_time_follows_the_threads_policy() {
        // A thread inherits its creator's policy: a test run started under chrt starts real time.
        let inherited = is_real_time();
        let normal = std::thread::spawn(is_real_time).join().expect("thread");
        assert_eq!(normal, inherited, "a new thread reads as its creator");
        // Needs CAP_SYS_NICE: where it is refused, only the normal case is checked.
        let fifo = std::thread::spawn(|| set_fifo_priority(1).ok().map(|()| is_real_time()))
            .join()
            .expect("thread");
        assert_ne!(
            fifo,
            Some(false),
            "a thread switched to SCHED_FIFO reads as real time"
        );
    }
}
