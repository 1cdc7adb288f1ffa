//! Harness for tests that start real processes: the binaries built once in the test's own
//! profile, a unique iceoryx2 prefix per test, children killed on drop, and a watchdog that
//! aborts a hung test instead of letting CI time out.

mod fleet;
pub mod netns;

pub use fleet::{serial, Fleet};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository root")
        .to_path_buf()
}

/// The target directory of the profile this test binary was built in (…/target/release).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Path of a workspace binary, built (once per test process) in this test's profile.
pub fn bin(name: &str) -> PathBuf {
    build_binaries();
    profile_dir().join(name)
}

/// Builds the fleet's binaries once per test process.
///
/// Cargo only builds the binaries of the package under test, and the fleet's binaries live in
/// their own packages, so the harness asks cargo for them itself.
fn build_binaries() {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let dir = profile_dir();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--workspace", "--bins", "--quiet"])
            .current_dir(repo_root());
        if dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("cargo build runs");
        assert!(status.success(), "building the fleet binaries failed");
    });
}

/// The folder of the workspace binaries, built as [`bin`] builds them.
pub fn bin_dir() -> PathBuf {
    bin("formation-plant")
        .parent()
        .expect("binaries sit in a directory")
        .to_path_buf()
}

/// A prefix for iceoryx2 resources no other test or fleet shares.
pub fn unique_prefix(test: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let clean: String = test
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .take(24)
        .collect();
    let prefix = format!("fmt{}_{nanos:x}_{clean}_", std::process::id());
    OWNED.with(|o| o.0.borrow_mut().push(prefix.clone()));
    prefixes().push(prefix.clone());
    prefix
}

/// Every prefix this test process handed out, for the watchdog's last cleanup.
static PREFIXES: Mutex<Vec<String>> = Mutex::new(Vec::new());

fn prefixes() -> std::sync::MutexGuard<'static, Vec<String>> {
    PREFIXES.lock().unwrap_or_else(|p| p.into_inner())
}

/// The prefixes of one test thread; removes their iceoryx2 files when the thread ends. A
/// test that passes has asserted and removed them already; one that fails (a panic before
/// its cleanup assertion) would otherwise leave them in /dev/shm and /tmp/iceoryx2. Thread
/// locals are dropped after the unwinding, so the test's [`Proc`]s are gone by then.
struct PrefixCleaner(std::cell::RefCell<Vec<String>>);

impl Drop for PrefixCleaner {
    fn drop(&mut self) {
        for p in self.0.borrow().iter() {
            purge_prefix(p);
        }
    }
}

thread_local! {
    static OWNED: PrefixCleaner = const { PrefixCleaner(std::cell::RefCell::new(Vec::new())) };
}

/// Removes every iceoryx2 file of `prefix`, leaked or not.
fn purge_prefix(prefix: &str) {
    for f in iox2_files(prefix) {
        let _ = if f.is_dir() {
            std::fs::remove_dir_all(&f)
        } else {
            std::fs::remove_file(&f)
        };
    }
}

/// Files in /dev/shm and the iceoryx2 temp folder whose names contain `prefix`.
pub fn iox2_files(prefix: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2", "/tmp"] {
        walk(Path::new(dir), prefix, &mut found, 3);
    }
    found
}

fn walk(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>, depth: u32) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.contains(prefix))
        {
            found.push(p.clone());
        }
        if depth > 0 && p.is_dir() && p.starts_with("/tmp/iceoryx2") {
            walk(&p, prefix, found, depth - 1);
        }
    }
}

/// Files (not folders) of `prefix` that grant any permission to group or others, as
/// "mode path": a fleet's files must be its user's alone.
pub fn not_owner_only(prefix: &str) -> Vec<String> {
    use std::os::unix::fs::PermissionsExt;
    iox2_files(prefix)
        .iter()
        .filter(|f| !f.is_dir())
        .filter_map(|f| {
            let mode = std::fs::metadata(f).ok()?.permissions().mode() & 0o777;
            (mode & 0o077 != 0).then(|| format!("{mode:o} {}", f.display()))
        })
        .collect()
}

/// Pids of live children, so the watchdog can end them before it aborts.
static LIVE: Mutex<Vec<u32>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<u32>> {
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

fn kill_pid(sig: &str, pid: u32) {
    let _ = Command::new("kill").arg(sig).arg(pid.to_string()).status();
}

/// A child process killed (SIGKILL) and reaped when dropped, so a failing test leaves nothing.
#[derive(Debug)]
pub struct Proc {
    /// What it is, for messages.
    pub name: String,
    child: Option<Child>,
}

impl Proc {
    /// Starts `cmd` with piped stdout/stderr.
    pub fn spawn(name: &str, cmd: &mut Command) -> Self {
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        live().push(child.id());
        Self {
            name: name.into(),
            child: Some(child),
        }
    }

    /// Its stdin, if `cmd` was given `Stdio::piped()` for it (once).
    pub fn take_stdin(&mut self) -> Option<std::process::ChildStdin> {
        self.child.as_mut().and_then(|c| c.stdin.take())
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map(Child::id).unwrap_or(0)
    }

    /// Sends a signal by number (e.g. 2 = SIGINT) through `kill(1)`.
    pub fn signal(&self, sig: i32) {
        kill_pid(&format!("-{sig}"), self.pid());
    }

    /// Waits for exit up to `timeout`; kills it and panics if it is still running then.
    pub fn wait_output(mut self, timeout: Duration) -> Output {
        let mut child = self.child.take().expect("not yet waited");
        live().retain(|&p| p != child.id());
        let start = Instant::now();
        loop {
            match child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if start.elapsed() < timeout => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = child.kill();
                    let out = child.wait_with_output().expect("reap");
                    panic!(
                        "{} did not finish within {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                        self.name,
                        String::from_utf8_lossy(&out.stdout),
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
            }
        }
        child.wait_with_output().expect("reap")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            live().retain(|&p| p != c.id());
            // SIGTERM first: a launch.sh child stops its own fleet on the way out.
            kill_pid("-15", c.id());
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(3) {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Aborts the whole test process if the calling test still runs after `limit`: a hung fleet must fail
/// the test, not stall CI. Live children get SIGTERM (launch.sh then stops its fleet), then
/// SIGKILL, before the abort, since an abort runs no destructor.
pub fn watchdog(limit: Duration) {
    thread_local! {
        // Dropped when the test's thread ends (libtest runs each test on its own thread).
        static ALIVE: std::cell::RefCell<Vec<std::sync::Arc<()>>> = const {
            std::cell::RefCell::new(Vec::new())
        };
    }
    // The build is not the test: on a loaded machine it alone took longer than a test's limit
    // (faults.rs aborted after a change to shared/ while three other cargo builds ran).
    build_binaries();
    let token = std::sync::Arc::new(());
    let test_alive = std::sync::Arc::downgrade(&token);
    ALIVE.with(|a| a.borrow_mut().push(token));
    std::thread::spawn(move || {
        std::thread::sleep(limit);
        // A test that has ended is not hanging: without this, the watchdog of a test that
        // passed long ago aborted the whole binary while later (serialized) tests still ran
        // (seen in membership.rs and faults.rs under load).
        if test_alive.upgrade().is_none() {
            return;
        }
        eprintln!("watchdog: test still running after {limit:?}; aborting");
        let pids = live().clone();
        pids.iter().for_each(|&p| kill_pid("-15", p));
        std::thread::sleep(Duration::from_secs(2));
        pids.iter().for_each(|&p| kill_pid("-9", p));
        // An abort runs no destructor, so the prefix cleaners would not run either.
        prefixes().iter().for_each(|p| purge_prefix(p));
        std::process::abort();
    });
}

/// Reports that `test` did not test what it is for, and why, where a reader of `cargo test`
/// sees it: libtest captures `eprintln!` of a passing test, but not a write to the stderr
/// handle itself, so the line shows up in cargo's output next to the test's "ok".
pub fn skip(test: &str, reason: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "\nSKIPPED {test}: {reason}");
}

/// A fresh temporary directory for one test's outputs.
pub fn temp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("formation-{}", unique_prefix(test)));
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// A command that runs `program` with SIGINT at its default disposition, as a shell starts
/// its foreground job: coreutils `env --default-signal=INT` (8.31 and later), which execs it,
/// so the child's pid is the program's.
pub fn default_sigint(program: &Path) -> Command {
    let mut cmd = Command::new("env");
    cmd.arg("--default-signal=INT").arg(program);
    cmd
}

/// Path of a scenario file: `scenarios/NAME` of the repository, or `tests/scenarios/NAME`.
pub fn scenario(name: &str) -> PathBuf {
    let shipped = repo_root().join("scenarios").join(name);
    if shipped.exists() {
        return shipped;
    }
    repo_root().join("tests").join("scenarios").join(name)
}

/// `launch.sh ARGS` with this test's prefix and prebuilt binaries (no cargo inside the test).
///
/// Started as a terminal's foreground job is: with SIGINT at its default, through
/// [`default_sigint`]. A test run that inherited "ignore SIGINT" (from a `cmd &` of a script,
/// or `nohup … &`) would otherwise pass it on, bash cannot trap a signal ignored at its start,
/// and launch.sh would never hear the SIGINT the tests send it.
pub fn launch(prefix: &str, args: &[&str]) -> Command {
    let mut cmd = default_sigint(&repo_root().join("launch.sh"));
    cmd.args(args)
        .env("FORMATION_PREFIX", prefix)
        .env("FORMATION_BIN_DIR", bin_dir())
        .env("IOX2_LOG_LEVEL", "Error");
    cmd
}

/// Starts `scenario` as a lockstep fleet: `launch.sh SCENARIO --lockstep --run RUN --out OUT`.
pub fn lockstep_fleet(prefix: &str, scenario: &Path, run: &str, out: &Path) -> Proc {
    let args = [
        scenario.to_str().expect("utf-8 path"),
        "--lockstep",
        "--run",
        run,
    ];
    Proc::spawn(
        "launch.sh --lockstep",
        launch(prefix, &args).arg("--out").arg(out),
    )
}

/// Runs `scenario` as a [`lockstep_fleet`] (three minutes at most), asserts it succeeded and
/// returns the fleet's run.csv bytes.
pub fn lockstep_fleet_csv(prefix: &str, scenario: &Path, run: &str, out: &Path) -> Vec<u8> {
    let res = lockstep_fleet(prefix, scenario, run, out).wait_output(Duration::from_secs(180));
    assert!(res.status.success(), "launch.sh failed:\n{}", text(&res));
    std::fs::read(out.join("run.csv")).expect("the fleet wrote run.csv")
}

/// Runs `formation-plant --in-process` on `scenario` into `out` and returns run.csv's bytes.
pub fn in_process_csv(scenario: &Path, out: &Path) -> Vec<u8> {
    let status = Command::new(bin("formation-plant"))
        .arg("--scenario")
        .arg(scenario)
        .arg("--in-process")
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("formation-plant runs");
    assert!(
        status.success(),
        "in-process run of {} failed",
        scenario.display()
    );
    std::fs::read(out.join("run.csv")).expect("in-process run.csv")
}

/// Processes whose command line mentions `needle` (e.g. a run name), other than this test.
pub fn processes_mentioning(needle: &str) -> Vec<String> {
    let me = std::process::id().to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .chars()
                .all(|c| c.is_ascii_digit())
        })
        .filter(|e| e.file_name().to_string_lossy() != me)
        .filter_map(|e| {
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            cmd.contains(needle)
                .then(|| format!("{}: {cmd}", e.file_name().to_string_lossy()))
        })
        .collect()
}

/// SIGKILLs every process whose command line mentions `needle` (a run name: launch.sh, the
/// recorder, the agents, the plant), this test excepted, and waits up to 10 s until they are
/// gone; returns whether they are.
pub fn sigkill_all_mentioning(needle: &str) -> bool {
    let me = std::process::id().to_string();
    for line in processes_mentioning(needle) {
        if let Some((pid, _)) = line.split_once(": ") {
            if pid != me {
                let _ = Command::new("kill").args(["-KILL", pid]).status();
            }
        }
    }
    let end = Instant::now() + Duration::from_secs(10);
    while !processes_mentioning(needle).is_empty() {
        if Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

/// Removes the one iceoryx2 file a prefix keeps after every node is gone (its node counter,
/// `…global_mgmt`), and returns every other file of the prefix: those are leaks.
pub fn remove_prefix_files(prefix: &str) -> Vec<PathBuf> {
    let mut leaks = Vec::new();
    for f in iox2_files(prefix) {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.ends_with("global_mgmt") {
            let _ = std::fs::remove_file(&f);
        } else {
            leaks.push(f);
        }
    }
    leaks
}

/// Reads a run.csv into its header and rows.
pub fn read_run(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    formation::record::read_csv(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Index of column `name` in a run.csv header.
pub fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in run.csv"))
}

/// stdout and stderr of a finished process, for assertions and messages.
pub fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Sends `sig` (e.g. "-KILL", "-STOP") to `pid` through `kill(1)`; panics if it fails.
pub fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill {sig} {pid}");
}

/// A run.csv read back: header, raw rows, and the rows as the library's [`StepRow`]s.
pub struct Record {
    /// Column names.
    pub header: Vec<String>,
    /// One row of numbers per step.
    pub raw: Vec<Vec<f64>>,
    /// The same rows, parsed.
    pub rows: Vec<formation::record::StepRow>,
}

/// Largest |e_i − e_j| over the robots in `which` (ids 1..=n) at one step.
pub fn formation_error_among(row: &formation::record::StepRow, which: &[usize]) -> f64 {
    let e = |i: usize| {
        let (p, r) = (row.poses[i - 1], &row.refs[i - 1]);
        (r.x - p.x, r.y - p.y)
    };
    let mut worst: f64 = 0.0;
    for &i in which {
        for &j in which {
            let (a, b) = (e(i), e(j));
            worst = worst.max((a.0 - b.0).hypot(a.1 - b.1));
        }
    }
    worst
}

/// Reads `out/run.csv`.
pub fn record(out: &Path) -> Record {
    let (header, raw) = read_run(&out.join("run.csv"));
    let rows = formation::record::csv::rows_from_csv(&header, &raw).expect("run.csv rows");
    Record { header, raw, rows }
}

impl Record {
    /// Column `name`, one value per step.
    pub fn col(&self, name: &str) -> Vec<f64> {
        let c = column(&self.header, name);
        self.raw.iter().map(|r| r[c]).collect()
    }

    /// Whether `robot` (1-based) missed its deadline, per step.
    pub fn missed(&self, robot: usize) -> Vec<bool> {
        self.col(&format!("missed_{robot}"))
            .iter()
            .map(|&m| m != 0.0)
            .collect()
    }

    /// First and last step of the first run of misses of `robot` at or after step `from`.
    pub fn outage(&self, robot: usize, from: usize) -> (usize, usize) {
        let m = self.missed(robot);
        let first = (from..m.len())
            .find(|&k| m[k])
            .unwrap_or_else(|| panic!("robot {robot} never missed after step {from}"));
        let last = (first..m.len())
            .take_while(|&k| m[k])
            .last()
            .unwrap_or(first);
        (first, last)
    }
}

/// Exit code of setup-venv.sh when pip cannot reach the index.
const EX_TEMPFAIL: i32 = 75;

/// The venv's python (clients/python/setup-venv.sh), set up once per test process; `None`:
/// skip, when pip cannot reach the package index and FORMATION_REQUIRE_PYTHON is not 1 (the
/// reason is printed).
pub fn python() -> Option<PathBuf> {
    static PY: OnceLock<Option<PathBuf>> = OnceLock::new();
    PY.get_or_init(|| {
        let script = repo_root().join("clients/python/setup-venv.sh");
        let out = Command::new(&script)
            .output()
            .unwrap_or_else(|e| panic!("running {}: {e}", script.display()));
        let required = std::env::var("FORMATION_REQUIRE_PYTHON").is_ok_and(|v| v == "1");
        match out.status.code() {
            Some(0) => Some(repo_root().join("target/py-venv/bin/python")),
            Some(EX_TEMPFAIL) if !required => {
                skip(
                    "the Python tests",
                    &format!(
                        "pip cannot reach the package index, no Python venv:\n{}",
                        text(&out)
                    ),
                );
                None
            }
            _ => panic!("setup-venv.sh failed:\n{}", text(&out)),
        }
    })
    .clone()
}

/// A Python test helper, clients/python/tests/NAME.
pub fn helper(name: &str) -> PathBuf {
    repo_root().join("clients/python/tests").join(name)
}

/// The count of rejections for `label` (a reason, e.g. `non-finite`) on services ending in
/// `service` (e.g. `/commands`) in an end-report line "… rejected samples: formation/R/commands:
/// 3 non-finite, 1 late; formation/R/perturb: 2 over the bound"; 0 if none.
pub fn rejected_count(line: &str, service: &str, label: &str) -> u64 {
    line.split_once("rejected samples: ")
        .map_or("", |(_, r)| r)
        .split("; ")
        .filter_map(|part| part.split_once(": "))
        .filter(|(svc, _)| svc.ends_with(service))
        .flat_map(|(_, reasons)| reasons.split(", "))
        .filter_map(|part| part.split_once(' '))
        .filter(|(_, what)| what.starts_with(label))
        .filter_map(|(n, _)| n.parse::<u64>().ok())
        .sum()
}

/// The header of a poses sample of step `k` for the fleet `spec` (its scenario hash and n,
/// zero times and epoch), as a test that injects poses with `formation::ipc::Injector` sends.
pub fn poses_header(spec: &formation::ipc::FleetSpec, k: u64) -> formation::msg::PosesHeader {
    formation::msg::PosesHeader {
        k,
        scenario_hash: spec.scenario_hash,
        t: 0.0,
        t_publish_ns: 0,
        epoch: 0,
        n: spec.n,
        _reserved: 0,
    }
}
