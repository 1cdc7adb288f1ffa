//! A real-time fleet started by `launch.sh` for the tests that disturb one while it runs
//! (faults.rs, membership.rs): where it is (prefix, run, output folder), what step it is at,
//! which process plays which role, and its end, with the checks that nothing is left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use formation::ipc::{probe, FleetSpec};

use crate::{
    bin_dir, launch, processes_mentioning, remove_prefix_files, scenario, temp_dir, text,
    unique_prefix, Proc,
};

static SERIAL: Mutex<()> = Mutex::new(());

/// One real-time fleet at a time per test binary: on a loaded two-core machine, parallel
/// fleets would only measure each other. A test that panicked while holding the lock does not
/// block the rest.
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// A real-time fleet of one scenario, run by launch.sh.
pub struct Fleet {
    /// Its iceoryx2 prefix (unique to the test).
    pub prefix: String,
    /// Its run name, `{tag}-{pid}`.
    pub run: String,
    /// Where its recorder writes (run.csv, summary.txt, …).
    pub out: PathBuf,
    /// The scenario file.
    pub scenario: PathBuf,
    /// The folder of the binaries it runs.
    pub bin_dir: PathBuf,
    launch: Proc,
}

impl Fleet {
    /// Starts `scenario_name` ([`scenario`]) with this build's binaries under a fresh prefix;
    /// `extra` are further launch.sh options.
    pub fn start(tag: &str, scenario_name: &str, extra: &[&str]) -> Self {
        Self::start_from(tag, scenario_name, &bin_dir(), extra)
    }

    /// Like [`Self::start`], with the binaries in `bin_dir` (another build's, for a baseline).
    pub fn start_from(tag: &str, scenario_name: &str, bin_dir: &Path, extra: &[&str]) -> Self {
        let prefix = unique_prefix(tag);
        let run = format!("{tag}-{}", std::process::id());
        let out = temp_dir(tag).join("fleet");
        let scenario = scenario(scenario_name);
        let mut args = vec![scenario.to_str().expect("utf-8 path"), "--run", &run];
        args.extend_from_slice(extra);
        let mut cmd = launch(&prefix, &args);
        cmd.arg("--out").arg(&out).env("FORMATION_BIN_DIR", bin_dir);
        let launch = Proc::spawn(&format!("launch.sh ({tag})"), &mut cmd);
        Self {
            prefix,
            run,
            out,
            scenario,
            bin_dir: bin_dir.to_path_buf(),
            launch,
        }
    }

    /// Waits until the plant publishes poses, i.e. time has started; returns that step.
    pub fn wait_for_time(&self) -> u64 {
        let end = Instant::now() + Duration::from_secs(90);
        while Instant::now() < end {
            if let Ok(Some(info)) = probe(&self.prefix, &self.run, Duration::from_millis(500)) {
                return info.k;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("fleet {} never started time", self.run);
    }

    /// The step the plant is at now.
    pub fn step(&self) -> u64 {
        probe(&self.prefix, &self.run, Duration::from_secs(5))
            .expect("probe")
            .expect("the plant publishes poses")
            .k
    }

    /// The pid of the fleet's `binary` whose command line contains `needle`.
    pub fn pid(&self, binary: &str, needle: &str) -> u32 {
        processes_mentioning(&self.run)
            .iter()
            .filter_map(|line| {
                let (pid, cmd) = line.split_once(": ")?;
                let exe = cmd.split_whitespace().next()?;
                (exe.ends_with(binary) && cmd.contains(needle)).then(|| pid.parse().ok())?
            })
            .next()
            .unwrap_or_else(|| panic!("no {binary} {needle} in fleet {}", self.run))
    }

    /// Agent `id` started by hand (a restart, a twin), with `extra` options.
    pub fn agent(&self, id: usize, extra: &[&str]) -> Proc {
        let mut cmd = Command::new(self.bin_dir.join("formation-agent"));
        cmd.arg("--scenario")
            .arg(&self.scenario)
            .args(["--id", &id.to_string(), "--run", &self.run])
            .args(extra)
            .env("FORMATION_PREFIX", &self.prefix)
            .env("IOX2_LOG_LEVEL", "Error");
        Proc::spawn(&format!("agent {id} (by hand)"), &mut cmd)
    }

    /// Runs `formation-monitor ARGS --run RUN` on the fleet to its end.
    pub fn monitor(&self, args: &[&str]) -> Output {
        Command::new(self.bin_dir.join("formation-monitor"))
            .args(args)
            .args(["--run", &self.run])
            .env("FORMATION_PREFIX", &self.prefix)
            .env("IOX2_LOG_LEVEL", "Error")
            .output()
            .expect("formation-monitor runs")
    }

    /// The fleet's identity, as its processes derive it from the scenario.
    pub fn spec(&self) -> FleetSpec {
        let loaded = formation::app::load(&self.scenario).expect("scenario");
        FleetSpec {
            prefix: self.prefix.clone(),
            run: self.run.clone(),
            n: loaded.model.n() as u32,
            scenario_hash: loaded.scenario.hash(),
        }
    }

    /// Waits (at most `timeout`) for launch.sh to end, asserts that no process and no
    /// iceoryx2 file of the fleet is left; returns launch.sh's output, its text and the
    /// output folder.
    pub fn finish(self, timeout: Duration) -> (Output, String, PathBuf) {
        let out = self.launch.wait_output(timeout);
        let log = text(&out);
        let procs = processes_mentioning(&self.run);
        assert!(procs.is_empty(), "processes left behind: {procs:#?}");
        // A SIGKILLed process's resources stay until the next node of the prefix is created,
        // which removes them (iceoryx2's cleanup on node creation); a probe is such a node.
        let _ = probe(&self.prefix, &self.run, Duration::ZERO);
        let leaks = remove_prefix_files(&self.prefix);
        assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
        (out, log, self.out)
    }
}
