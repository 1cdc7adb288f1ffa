//! Child processes of one benchmark config: spawn, wait with a deadline, kill on every exit
//! path, and the CPU time they used.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// The children of one config. Dropping it kills and reaps whatever is still running, so an
/// error (or a panic) in the bench never leaves a fleet process behind.
#[derive(Default)]
pub struct Children {
    procs: Vec<(String, Child, PathBuf)>,
}

impl Children {
    /// Starts `cmd` with stdout and stderr in `log`; `label` names it in errors.
    pub fn spawn(&mut self, label: &str, mut cmd: Command, log: &Path) -> anyhow::Result<()> {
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
        self.procs.push((label.to_owned(), child, log.to_owned()));
        Ok(())
    }

    /// Waits until every child exited, failing if one fails or `timeout` passes (the rest are
    /// then killed by [`Drop`]). All children are reaped when this returns `Ok`, which is what
    /// makes their CPU time visible to `getrusage(RUSAGE_CHILDREN)`.
    pub fn wait_all(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let end = Instant::now() + timeout;
        let mut done = vec![false; self.procs.len()];
        while done.iter().any(|d| !d) {
            for (i, (label, child, log)) in self.procs.iter_mut().enumerate() {
                if done[i] {
                    continue;
                }
                if let Some(status) = child
                    .try_wait()
                    .with_context(|| format!("waiting for {label}"))?
                {
                    done[i] = true;
                    if !status.success() {
                        bail!("{label} exited with {status}; its log:\n{}", tail(log));
                    }
                }
            }
            if Instant::now() >= end {
                let stuck: Vec<&str> = self
                    .procs
                    .iter()
                    .zip(&done)
                    .filter(|(_, d)| !**d)
                    .map(|(p, _)| p.0.as_str())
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
        self.procs.clear();
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (label, child, _) in &mut self.procs {
            if matches!(child.try_wait(), Ok(None)) {
                tracing::warn!("killing {label} (pid {})", child.id());
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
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
