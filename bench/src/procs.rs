//! Child processes of one benchmark config: spawn, wait with a deadline, kill on every exit
//! path, and the CPU time they used: over their whole lives, and over their loop windows.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use formation::stats::{AgentStats, LoopCpu};

/// Set once a SIGINT or SIGTERM reached the bench; sticky, unlike iceoryx2's flag, which is
/// cleared when read.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Turns SIGINT and SIGTERM into an ordered stop of the bench (its children killed and reaped,
/// their iceoryx2 files and the bench's temporary folder removed) instead of the default
/// action, which killed the bench alone and left its config's files in /dev/shm. Not for the
/// roles: their parent kills them.
pub fn watch_signals() {
    formation::ipc::shutdown::arm();
}

/// Whether a SIGINT or SIGTERM reached the bench since [`watch_signals`].
pub fn interrupted() -> bool {
    if formation::ipc::shutdown::take_request() {
        INTERRUPTED.store(true, Ordering::Relaxed);
    }
    INTERRUPTED.load(Ordering::Relaxed)
}

/// One child: its label, the process, its log, and whether it is a service (runs until
/// stopped, see [`Children::spawn_service`]).
struct Proc {
    label: String,
    child: Child,
    log: PathBuf,
    service: bool,
}

/// The children of one config. Dropping it kills and reaps whatever is still running, so an
/// error (or a panic) in the bench never leaves a fleet process behind.
#[derive(Default)]
pub struct Children {
    procs: Vec<Proc>,
}

impl Children {
    /// Starts `cmd` with stdout and stderr in `log`; `label` names it in errors.
    pub fn spawn(&mut self, label: &str, cmd: Command, log: &Path) -> anyhow::Result<()> {
        self.start(label, cmd, log, false)
    }

    /// Like [`Children::spawn`] for a process that runs until it is told to stop (a
    /// formation-bridge): [`Children::wait_all`] does not wait for it but fails if it exits,
    /// and [`Children::stop_services`] ends it with SIGTERM.
    pub fn spawn_service(&mut self, label: &str, cmd: Command, log: &Path) -> anyhow::Result<()> {
        self.start(label, cmd, log, true)
    }

    fn start(
        &mut self,
        label: &str,
        mut cmd: Command,
        log: &Path,
        service: bool,
    ) -> anyhow::Result<()> {
        let out = File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out
            .try_clone()
            .with_context(|| format!("duplicating {}", log.display()))?;
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting {label} ({cmd:?})"))?;
        self.procs.push(Proc {
            label: label.to_owned(),
            child,
            log: log.to_owned(),
            service,
        });
        Ok(())
    }

    /// Waits until every child but the services exited, failing if one fails, a service
    /// exits, or `timeout` passes (the rest are then killed by [`Drop`]). The children waited
    /// for are reaped when this returns `Ok`, which is what makes their CPU time visible to
    /// `getrusage(RUSAGE_CHILDREN)`; the services are left running.
    pub fn wait_all(&mut self, timeout: Duration) -> anyhow::Result<()> {
        self.wait(timeout, false)
    }

    /// Stops the services: SIGTERM to each (a formation-bridge writes its `--stats-json` on
    /// it), then waits for them as [`Children::wait_all`] waits, failing if one exits with an
    /// error or `timeout` passes (then [`Drop`] kills it). Reaps them on `Ok`.
    pub fn stop_services(&mut self, timeout: Duration) -> anyhow::Result<()> {
        for p in self.procs.iter_mut().filter(|p| p.service) {
            if matches!(p.child.try_wait(), Ok(None)) {
                sigterm(p.child.id()).with_context(|| format!("stopping {}", p.label))?;
            }
        }
        self.wait(timeout, true)
    }

    /// Waits for the services (`services`) or for the other children.
    fn wait(&mut self, timeout: Duration, services: bool) -> anyhow::Result<()> {
        let end = Instant::now() + timeout;
        let mut done: Vec<bool> = self.procs.iter().map(|p| p.service != services).collect();
        while done.iter().any(|d| !d) {
            // Before the children's statuses: a terminal's Ctrl-C reaches them too, and their
            // exit is then the interruption's, not a failure of theirs.
            if interrupted() {
                self.terminate(Duration::from_secs(3));
                bail!("interrupted by SIGINT or SIGTERM");
            }
            for (i, p) in self.procs.iter_mut().enumerate() {
                let label = &p.label;
                let exited = |what: &str, status| {
                    anyhow::anyhow!("{label} {what} with {status}; its log:\n{}", tail(&p.log))
                };
                // A service while the others run: not waited for, but it must not exit (a
                // bridge outlives the fleet it carries).
                let guarded = p.service && !services;
                if done[i] && !guarded {
                    continue;
                }
                if let Some(status) = p
                    .child
                    .try_wait()
                    .with_context(|| format!("waiting for {label}"))?
                {
                    if guarded {
                        return Err(exited("exited while the fleet ran", status));
                    }
                    done[i] = true;
                    if !status.success() {
                        return Err(exited("exited", status));
                    }
                }
            }
            if Instant::now() >= end {
                let stuck: Vec<&str> = self
                    .procs
                    .iter()
                    .zip(&done)
                    .filter(|(_, d)| !**d)
                    .map(|(p, _)| p.label.as_str())
                    .collect();
                bail!(
                    "timed out after {:.0} s waiting for {}",
                    timeout.as_secs_f64(),
                    stuck.join(", ")
                );
            }
            // The bench's own poll is not in RUSAGE_CHILDREN and wakes 20 times a second only.
            std::thread::sleep(Duration::from_millis(50));
        }
        self.procs.retain(|p| p.service != services);
        Ok(())
    }

    /// SIGTERM to every child still running (the fleet's processes then stop in order and
    /// remove their own files), and up to `grace` for them to exit; [`Drop`] kills the rest.
    fn terminate(&mut self, grace: Duration) {
        for p in &mut self.procs {
            if matches!(p.child.try_wait(), Ok(None)) {
                if let Err(e) = sigterm(p.child.id()) {
                    tracing::debug!("stopping {}: {e:#}", p.label);
                }
            }
        }
        let end = Instant::now() + grace;
        while Instant::now() < end
            && self
                .procs
                .iter_mut()
                .any(|p| matches!(p.child.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        // Kill and reap everything before logging: a log line to a closed stderr (the bench
        // piped into `head`) panics in tracing-subscriber and would orphan the rest.
        let mut killed = Vec::new();
        for p in &mut self.procs {
            if matches!(p.child.try_wait(), Ok(None)) {
                killed.push((p.label.clone(), p.child.id()));
                let _ = p.child.kill();
            }
        }
        for p in &mut self.procs {
            let _ = p.child.wait();
        }
        for (label, pid) in killed {
            tracing::warn!("killed {label} (pid {pid})");
        }
    }
}

/// Sends SIGTERM to `pid`.
fn sigterm(pid: u32) -> anyhow::Result<()> {
    let pid = libc::pid_t::try_from(pid).context("pid out of range")?;
    // SAFETY: kill(2) takes two integers and touches no memory of ours; `pid` is an unreaped
    // child of this process, so it cannot have been recycled for another process.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::kill(pid, libc::SIGTERM) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error()).context("kill(SIGTERM)");
    }
    Ok(())
}

fn tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(20)..].join("\n")
}

/// User + system CPU time of every reaped child (and their reaped descendants), µs.
pub fn children_cpu_us() -> f64 {
    // SAFETY: `ru` is a zeroed rusage owned by this frame; getrusage only writes into it.
    #[allow(unsafe_code)]
    let ru = unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru);
        ru
    };
    let tv = |t: libc::timeval| t.tv_sec as f64 * 1e6 + t.tv_usec as f64;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Every agent's or echo's `--stats-json`, read once from the files `peers`; an empty loop
/// window fails. An echo writes only its [`LoopCpu`], which reads as an [`AgentStats`] with
/// the rest at its defaults.
pub fn peer_stats(peers: &[PathBuf]) -> anyhow::Result<Vec<AgentStats>> {
    peers
        .iter()
        .map(|p| {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let s: AgentStats =
                serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            if s.window.steps == 0 {
                bail!("{}: no step in the loop window", p.display());
            }
            Ok(s)
        })
        .collect()
}

/// The agents' wake-up anomalies of one fleet config, from their [`peer_stats`], as a log
/// line; None when every agent was woken on time and took every step.
pub fn agents_wake_summary(agents: &[AgentStats]) -> Option<String> {
    let mut late = Vec::new();
    let mut superseded = Vec::new();
    for s in agents {
        if s.late_wakeups > 0 {
            late.push(format!("{} ({})", s.window.id, s.late_wakeups));
        }
        if s.superseded > 0 {
            superseded.push(format!("{} ({})", s.window.id, s.superseded));
        }
    }
    if late.is_empty() && superseded.is_empty() {
        return None;
    }
    let list = |v: &[String]| {
        if v.is_empty() {
            "none".to_owned()
        } else {
            v.join(", ")
        }
    };
    Some(format!(
        "agents with late wake-ups (poses found only when a bounded sleep ran out): {}; with \
         superseded poses (a newer step came before they read one): {}",
        list(&late),
        list(&superseded)
    ))
}

/// The loop CPU of a config, µs: `own` (the plant's or driver's [`LoopStats::loop_cpu_us`])
/// plus every agent's or echo's [`LoopCpu::loop_cpu_us`]; None if `own` is.
///
/// [`LoopStats::loop_cpu_us`]: formation::stats::LoopStats::loop_cpu_us
pub fn loop_cpu_us(own: Option<f64>, peers: &[LoopCpu]) -> Option<f64> {
    own.map(|own| own + peers.iter().map(|w| w.loop_cpu_us).sum::<f64>())
}

/// Heap allocations per step in the loop windows: the plant's (`own` over `steps`) and the
/// mean of every agent's over its own steps; None where a process did not count them.
pub fn allocations_per_step(
    own: Option<u64>,
    steps: u64,
    peers: &[LoopCpu],
) -> (Option<f64>, Option<f64>) {
    split_per_step(own.map(|a| a as f64), steps, peers, |w| {
        w.loop_allocations.map(|a| a as f64)
    })
}

/// Loop CPU µs per step: the plant's (`own` over `steps`) and the mean of every agent's over
/// its own steps: which side of the loop the config's CPU goes to.
pub fn loop_cpu_per_step(
    own: Option<f64>,
    steps: u64,
    peers: &[LoopCpu],
) -> (Option<f64>, Option<f64>) {
    split_per_step(own, steps, peers, |w| Some(w.loop_cpu_us))
}

/// `own` over `steps`, and the mean over `peers` of `of(peer)` over the peer's own steps;
/// None where `own` is, or where any peer's is (a mean over some would read smaller).
fn split_per_step(
    own: Option<f64>,
    steps: u64,
    peers: &[LoopCpu],
    of: impl Fn(&LoopCpu) -> Option<f64>,
) -> (Option<f64>, Option<f64>) {
    let plant = own.map(|a| a / steps.max(1) as f64);
    let per_agent: Option<Vec<f64>> = peers
        .iter()
        .map(|w| of(w).map(|a| a / w.steps.max(1) as f64))
        .collect();
    let agents = per_agent
        .filter(|v| !v.is_empty())
        .map(|v| v.iter().sum::<f64>() / v.len() as f64);
    (plant, agents)
}

/// Whether `bin --help` names `flag`: binaries built before a flag existed (an older
/// `--bin-dir`) are still benchmarked, without it.
pub fn help_mentions(bin: &Path, flag: &str) -> bool {
    Command::new(bin)
        .arg("--help")
        .stdin(Stdio::null())
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains(flag))
}

/// After a failed config whose processes were killed: creating a node on `prefix` makes
/// iceoryx2 reclaim the ports, services and node records the SIGKILLed processes left behind
/// (its dead-node cleanup on node creation), which [`remove_iceoryx2_leftovers`] cannot name.
pub fn reclaim_dead_nodes(prefix: &str) {
    if let Err(e) = formation::ipc::probe(prefix, "bench-cleanup", Duration::ZERO) {
        tracing::debug!("reclaiming the dead nodes of {prefix}: {e}");
    }
}

/// Removes what iceoryx2 leaves of a prefix once all its processes are gone: the per-prefix
/// global management segment in /dev/shm (see docs/iceoryx2-notes.md, "Cleanup").
pub fn remove_iceoryx2_leftovers(prefix: &str) {
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
    ] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) && e.path().is_file() {
                if let Err(err) = std::fs::remove_file(e.path()) {
                    tracing::debug!("cannot remove {}: {err}", e.path().display());
                }
            }
        }
    }
}
