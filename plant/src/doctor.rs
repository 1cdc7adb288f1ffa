//! Why a robot's controller went silent, found off the plant's loop: dead (a crash or SIGKILL,
//! whose leftovers are removed at once so that a restarted agent finds its publisher slot
//! free), alive but silent, or on no process of this host.
//!
//! Listing the nodes reads every node's details file, milliseconds in a fleet of 64. Done on
//! the loop, twice per stopped robot, it made a real-time plant at n = 64 overrun its ticks, so
//! more robots missed, were stopped and were listed again (36 steps/s instead of 100,
//! docs/benchmarks.md).

use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;

use anyhow::Context;
use formation::ipc::{survey, Survey};

/// A robot stopped in step `k`.
struct Stopped {
    k: u64,
    robot: usize,
}

/// The thread that looks at the stopped robots' controllers.
pub struct Doctor {
    tx: Option<Sender<Stopped>>,
    thread: Option<JoinHandle<()>>,
}

impl Doctor {
    /// Starts the thread for the fleet `run` under the iceoryx2 prefix `prefix`.
    pub fn start(prefix: &str, run: &str) -> anyhow::Result<Self> {
        let cfg =
            formation::ipc::config(prefix).context("the controller doctor's configuration")?;
        let (tx, rx) = mpsc::channel();
        let name = run.to_owned();
        let look = move || survey(&cfg, &name);
        let run = run.to_owned();
        let thread = std::thread::Builder::new()
            .name("controller-doctor".into())
            .spawn(move || serve(look, &run, &rx))
            .context("starting the controller doctor thread")?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    /// Asks why robot `robot` (0-based), stopped in step `k`, went silent; never blocks.
    pub fn report(&self, k: u64, robot: usize) {
        if let Some(tx) = &self.tx {
            // Fails only if the thread is gone, and then there is nobody to tell.
            let _ = tx.send(Stopped { k, robot });
        }
    }
}

impl Doctor {
    /// Waits for the thread to say what it found (before the end report).
    pub fn finish(&mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::warn!("the controller doctor thread panicked");
            }
        }
    }
}

impl Drop for Doctor {
    fn drop(&mut self) {
        self.finish();
    }
}

fn serve(look: impl Fn() -> Survey, run: &str, rx: &Receiver<Stopped>) {
    while let Ok(first) = rx.recv() {
        // Robots stopped together are looked at in one listing.
        let batch: Vec<Stopped> = std::iter::once(first).chain(rx.try_iter()).collect();
        let found = look();
        if found.cleaned.removed > 0 || found.cleaned.failed > 0 {
            tracing::info!(
                removed = found.cleaned.removed,
                failed = found.cleaned.failed,
                "cleaned up dead iceoryx2 nodes"
            );
        }
        for Stopped { k, robot: i } in batch {
            let role = format!("agent-{i}");
            if found.dead.contains(&role) {
                tracing::warn!(
                    "step {k}: robot {}'s controller process is dead (iceoryx2 reports node \
                     {run}/{role} dead; {} dead node(s) cleaned up); restart it with \
                     formation-agent --id {} --run {run}",
                    i + 1,
                    found.cleaned.removed,
                    i + 1
                );
            } else if found.live.contains(&role) {
                tracing::warn!(
                    "step {k}: robot {}'s controller process is alive but silent (hung, stopped \
                     or overloaded)",
                    i + 1
                );
            } else {
                tracing::warn!(
                    "step {k}: robot {}'s controller runs on no process of this host: it is \
                     remote (behind formation-bridge: the link, the remote bridge or the agent \
                     is down) or has left",
                    i + 1
                );
            }
        }
    }
}
