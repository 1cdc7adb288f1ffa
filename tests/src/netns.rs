//! "Two hosts on one machine": two network namespaces joined by a veth pair, for tests of a
//! fleet split across hosts (formation-bridge).
//!
//! Side A gets `10.77.X.1/24`, side B `10.77.X.2/24`; `lo` is up on both. Names carry the
//! test process's pid and a per-process counter, so tests running in parallel threads or in
//! other test binaries never share a namespace or an interface. Dropping the [`NetPair`]
//! deletes both namespaces (which destroys the veth pair), also when the test panics; the
//! [`watchdog`] of this module deletes them too before the harness's watchdog aborts the test
//! process (an abort runs no destructor).
//!
//! Needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN) and iproute2's `ip`. [`create`] says why it
//! cannot; [`create_or_skip`] turns that into a skipped test, unless FORMATION_REQUIRE_NETNS=1.

use std::ffi::OsStr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// One end of the pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The first namespace (address 10.77.X.1).
    A,
    /// The second namespace (address 10.77.X.2).
    B,
}

/// Two network namespaces joined by a veth pair; both removed on drop.
#[derive(Debug)]
pub struct NetPair {
    ns: [String; 2],
    ifname: [String; 2],
    addr: [String; 2],
}

/// Namespaces this process created and has not yet deleted, for [`watchdog`].
static LIVE: Mutex<Vec<String>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<String>> {
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs `ip ARGS`; Err carries the command and its stderr.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn delete_ns(name: &str) {
    let _ = Command::new("ip")
        .args(["netns", "del", name])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// Whether a network namespace called `name` exists (is listed by `ip netns list`).
pub fn exists(name: &str) -> bool {
    Command::new("ip")
        .args(["netns", "list"])
        .output()
        .map(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l.split_whitespace().next() == Some(name))
        })
        .unwrap_or(false)
}

/// Creates a fresh pair of namespaces joined by a veth pair, or says why it cannot.
pub fn create() -> Result<NetPair, String> {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let c = COUNTER.fetch_add(1, Ordering::Relaxed);
    let pid = std::process::id();
    // Interface names are at most 15 bytes: "fm" + pid (≤ 7 hex digits, pid_max ≤ 2^22) +
    // counter (2 hex digits) + side = at most 12.
    let tag = format!("fm{pid:x}{:02x}", c % 256);
    let ns = [format!("{tag}a"), format!("{tag}b")];
    let ifname = [format!("{tag}A"), format!("{tag}B")];
    // A subnet per pair. The addresses live only inside the pair's namespaces, so equal
    // subnets of two pairs would not even collide; distinct ones keep logs unambiguous.
    let x = 1 + (pid.wrapping_mul(31).wrapping_add(c)) % 254;
    let addr = [format!("10.77.{x}.1"), format!("10.77.{x}.2")];
    // A namespace or interface of this name that already exists belongs to a dead process
    // that had this pid (pid reuse after an abort): no live process but this one has it.
    for n in &ns {
        if exists(n) {
            delete_ns(n);
        }
    }
    let _ = Command::new("ip")
        .args(["link", "del", &ifname[0]])
        .stderr(Stdio::null())
        .status();
    let pair = NetPair { ns, ifname, addr };
    for n in &pair.ns {
        ip(&["netns", "add", n])?;
        live().push(n.clone());
    }
    // From here on, a failure drops `pair`, which deletes what was made.
    let [na, nb] = &pair.ns;
    let [ia, ib] = &pair.ifname;
    ip(&["link", "add", ia, "type", "veth", "peer", "name", ib])?;
    ip(&["link", "set", ia, "netns", na])?;
    ip(&["link", "set", ib, "netns", nb])?;
    for (i, side) in [Side::A, Side::B].into_iter().enumerate() {
        let (n, dev) = (&pair.ns[i], &pair.ifname[i]);
        let cidr = format!("{}/24", pair.addr(side));
        ip(&["-n", n, "addr", "add", &cidr, "dev", dev])?;
        ip(&["-n", n, "link", "set", dev, "up"])?;
        ip(&["-n", n, "link", "set", "lo", "up"])?;
    }
    Ok(pair)
}

/// [`create`], or `None` after printing "skipped: REASON" when the machine does not allow
/// it; with FORMATION_REQUIRE_NETNS=1 it panics instead, so that CI cannot skip silently.
pub fn create_or_skip(test: &str) -> Option<NetPair> {
    match create() {
        Ok(p) => Some(p),
        Err(reason) => {
            if std::env::var("FORMATION_REQUIRE_NETNS").is_ok_and(|v| v == "1") {
                panic!("{test}: network namespaces required (FORMATION_REQUIRE_NETNS=1): {reason}");
            }
            crate::skip(test, &reason);
            None
        }
    }
}

/// Deletes this process's namespaces shortly after the harness's watchdog
/// ([`crate::watchdog`]) has signalled the children, before it aborts: call it with the same
/// limit, right after it.
pub fn watchdog(limit: Duration) {
    std::thread::spawn(move || {
        // The harness signals its children at `limit` and aborts 2 s later.
        std::thread::sleep(limit + Duration::from_millis(700));
        let names = live().clone();
        for n in &names {
            delete_ns(n);
        }
    });
}

impl NetPair {
    fn idx(side: Side) -> usize {
        match side {
            Side::A => 0,
            Side::B => 1,
        }
    }

    /// The namespace's name.
    pub fn ns(&self, side: Side) -> &str {
        &self.ns[Self::idx(side)]
    }

    /// The veth end inside that namespace.
    pub fn ifname(&self, side: Side) -> &str {
        &self.ifname[Self::idx(side)]
    }

    /// The IPv4 address of that side, e.g. "10.77.12.1".
    pub fn addr(&self, side: Side) -> &str {
        &self.addr[Self::idx(side)]
    }

    /// Both namespaces' names (to check they are gone after the drop).
    pub fn names(&self) -> Vec<String> {
        self.ns.to_vec()
    }

    /// `ip netns exec NS program`: add arguments and environment as to any Command. `ip
    /// netns exec` execs the program, so the child's pid is the program's.
    pub fn command(&self, side: Side, program: impl AsRef<OsStr>) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", self.ns(side)]).arg(program);
        cmd
    }

    /// The same command (program, arguments, environment, directory) run inside `side`.
    pub fn wrap(&self, side: Side, inner: &Command) -> Command {
        let mut cmd = self.command(side, inner.get_program());
        cmd.args(inner.get_args());
        for (k, v) in inner.get_envs() {
            match v {
                Some(v) => cmd.env(k, v),
                None => cmd.env_remove(k),
            };
        }
        if let Some(d) = inner.get_current_dir() {
            cmd.current_dir(d);
        }
        cmd
    }

    /// Takes that side's veth end down: the link is cut for both sides.
    pub fn link_down(&self, side: Side) -> Result<(), String> {
        ip(&[
            "-n",
            self.ns(side),
            "link",
            "set",
            self.ifname(side),
            "down",
        ])
    }

    /// Brings that side's veth end up again.
    pub fn link_up(&self, side: Side) -> Result<(), String> {
        ip(&["-n", self.ns(side), "link", "set", self.ifname(side), "up"])
    }
}

impl Drop for NetPair {
    fn drop(&mut self) {
        for n in &self.ns {
            delete_ns(n);
        }
        live().retain(|n| !self.ns.contains(n));
    }
}
