//! One fleet on two hosts joined by formation-bridge: "host A" and "host B" are two network
//! namespaces joined by a veth pair ([`formation_tests::netns`]), each with its own iceoryx2
//! prefix. Host A runs the plant, the recorder, agents 1 and 2 and a bridge listening on A's
//! address; host B runs agents 3 and 4 and a bridge connecting to A. Each side is started
//! with launch.sh (`--only`, `--bridge-listen`/`--bridge-connect`).
//!
//! Lockstep across the bridge, real time at 100 Hz (the bridge's latency measured, not
//! asserted), a 2 s link outage, and a bridge SIGKILLed and restarted by hand. The fleets run
//! one at a time ([`serial`]). Without network namespaces (not root, no `ip`) the tests print
//! "skipped: …" and pass, unless FORMATION_REQUIRE_NETNS=1.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use formation::ipc::probe;
use formation::record::errors::max_formation_error;
use formation_tests::netns::{self, NetPair, Side};
use formation_tests::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// One fleet at a time; a test that panicked while holding the lock does not block the rest.
fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Both watchdogs: the harness's (ends the children, aborts) and the one that deletes this
/// process's namespaces before the abort.
fn watchdogs(limit: Duration) {
    watchdog(limit);
    netns::watchdog(limit);
}

/// The port A's bridge listens on (inside A's namespace: no other test shares it).
const PORT: u16 = 7447;

/// Robots on each host.
const LOCAL: [usize; 2] = [1, 2];
const REMOTE: [usize; 2] = [3, 4];

struct Hosts {
    pair: NetPair,
    /// iceoryx2 prefixes of host A and host B.
    prefix: [String; 2],
    run: String,
    dir: PathBuf,
    scenario: PathBuf,
}

fn hosts(tag: &str, scenario_file: &str) -> Option<Hosts> {
    let pair = netns::create_or_skip(tag)?;
    Some(Hosts {
        pair,
        prefix: [
            unique_prefix(&format!("{tag}A")),
            unique_prefix(&format!("{tag}B")),
        ],
        run: format!("br{tag}-{}", std::process::id()),
        dir: temp_dir(tag),
        scenario: scenario(scenario_file),
    })
}

fn idx(side: Side) -> usize {
    match side {
        Side::A => 0,
        Side::B => 1,
    }
}

impl Hosts {
    fn prefix(&self, side: Side) -> &str {
        &self.prefix[idx(side)]
    }

    /// A's bridge endpoint, which B's bridge connects to.
    fn endpoint(&self) -> String {
        format!("tcp/{}:{PORT}", self.pair.addr(Side::A))
    }

    fn out(&self, side: Side) -> PathBuf {
        self.dir.join(match side {
            Side::A => "host-a",
            Side::B => "host-b",
        })
    }

    /// launch.sh for one host's part, inside that host's namespace.
    fn launch_side(&self, side: Side, extra: &[&str]) -> Proc {
        let ep = self.endpoint();
        let s = self.scenario.to_str().expect("utf-8 path");
        let mut args = vec![s, "--run", &self.run];
        match side {
            Side::A => args.extend(["--only", "plant,monitor,agents=1,2", "--bridge-listen", &ep]),
            Side::B => args.extend(["--only", "agents=3,4", "--bridge-connect", &ep]),
        }
        args.extend_from_slice(extra);
        let mut inner = launch(self.prefix(side), &args);
        inner.arg("--out").arg(self.out(side));
        Proc::spawn(
            &format!("launch.sh on host {side:?}"),
            &mut self.pair.wrap(side, &inner),
        )
    }

    /// Starts host A, then host B.
    fn start(&self, a: &[&str], b: &[&str]) -> (Proc, Proc) {
        let pa = self.launch_side(Side::A, a);
        let pb = self.launch_side(Side::B, b);
        (pa, pb)
    }

    /// Waits until the plant publishes poses, i.e. time has started; returns that step.
    fn wait_for_time(&self) -> u64 {
        let end = Instant::now() + Duration::from_secs(90);
        while Instant::now() < end {
            if let Ok(Some(info)) =
                probe(self.prefix(Side::A), &self.run, Duration::from_millis(500))
            {
                return info.k;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("fleet {} never started time", self.run);
    }

    /// The step the plant is at now.
    fn step(&self) -> u64 {
        probe(self.prefix(Side::A), &self.run, Duration::from_secs(5))
            .expect("probe")
            .expect("the plant publishes poses")
            .k
    }

    /// The pid of the formation-bridge of `side` (its command line names the side's prefix).
    fn bridge_pid(&self, side: Side) -> u32 {
        processes_mentioning(&self.run)
            .iter()
            .filter_map(|line| {
                let (pid, cmd) = line.split_once(": ")?;
                let exe = cmd.split_whitespace().next()?;
                (exe.ends_with("formation-bridge") && cmd.contains(self.prefix(side)))
                    .then(|| pid.parse().ok())?
            })
            .next()
            .unwrap_or_else(|| panic!("no formation-bridge of host {side:?} in {}", self.run))
    }

    /// A bridge started by hand inside B, with the arguments launch.sh gives B's bridge.
    fn bridge_by_hand(&self, stats: &Path) -> Proc {
        let mut cmd = self.pair.command(Side::B, bin("formation-bridge"));
        cmd.arg("--scenario")
            .arg(&self.scenario)
            .args(["--run", &self.run, "--prefix", self.prefix(Side::B)])
            .args(["--connect", &self.endpoint()])
            .arg("--stats-json")
            .arg(stats)
            .env("FORMATION_PREFIX", self.prefix(Side::B))
            .env("IOX2_LOG_LEVEL", "Error");
        Proc::spawn("formation-bridge on host B (by hand)", &mut cmd)
    }

    /// No process of the run, no iceoryx2 file of either prefix, no namespace left. With
    /// `killed`, a probe node first removes what a SIGKILLed process's node left (iceoryx2's
    /// dead-node cleanup on node creation), as in the fault tests.
    fn assert_clean(self, killed: bool) {
        let procs = processes_mentioning(&self.run);
        assert!(procs.is_empty(), "processes left behind: {procs:#?}");
        for side in [Side::A, Side::B] {
            if killed {
                let _ = probe(self.prefix(side), &self.run, Duration::ZERO);
            }
            let leaks = remove_prefix_files(self.prefix(side));
            assert!(
                leaks.is_empty(),
                "iceoryx2 files of host {side:?} left behind: {leaks:#?}"
            );
        }
        let names = self.pair.names();
        drop(self.pair);
        for n in &names {
            assert!(!netns::exists(n), "network namespace {n} left behind");
        }
    }
}

/// The line of `log` that contains `needle`, for messages.
fn line<'a>(log: &'a str, needle: &str) -> &'a str {
    log.lines()
        .find(|l| l.contains(needle))
        .unwrap_or("(no such line)")
}

/// Prints the lines of `log` from `label` (e.g. "[plant]") that contain one of `needles`.
fn show(host: &str, log: &str, label: &str, needles: &[&str], max: usize) {
    for l in log
        .lines()
        .filter(|l| l.contains(label) && needles.iter().any(|n| l.contains(n)))
        .take(max)
    {
        eprintln!("observed on host {host}: {}", l.trim());
    }
}

/// Parses a bridge's --stats-json file (bridge/src/stats.rs `BridgeReport`), checks its
/// shape and run name, and prints per channel the counts and the one-way latencies: transit
/// (sent by the remote bridge → published here) and hop (published by the origin process on
/// the other host → published here), both only timed when the bridges share a clock, as here.
fn bridge_stats(path: &Path, who: &str, run: &str) -> serde_json::Value {
    let raw = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{who}: bridge stats {}: {e}", path.display()));
    let v: serde_json::Value = serde_json::from_str(&raw)
        .unwrap_or_else(|e| panic!("{who}: {} is not JSON: {e}\n{raw}", path.display()));
    assert_eq!(v["run"].as_str(), Some(run), "{who}: run name in\n{raw}");
    for field in [
        "zid",
        "listen",
        "connect",
        "export",
        "import",
        "seconds",
        "peer_events",
    ] {
        assert!(!v[field].is_null(), "{who}: no {field} in\n{raw}");
    }
    eprintln!(
        "measured: {who} bridge: ran {:.1} s, peer events {}, remote agents seen {}",
        v["seconds"].as_f64().unwrap_or(f64::NAN),
        v["peer_events"],
        v["remote_agents_seen"]
    );
    for ch in ["poses", "commands", "perturb", "telemetry"] {
        let c = &v["channels"][ch];
        assert!(c.is_object(), "{who}: no channel {ch} in\n{raw}");
        let p = |h: &str, q: &str| c[h][q].as_f64().unwrap_or(f64::NAN);
        eprintln!(
            "measured: {who} {ch:>9}: exported {}, imported {}, skipped_own {}, malformed {}, \
             publish_failed {}, untimed {}; transit p50 {:.0} p99 {:.0} max {:.0} µs ({} timed); \
             hop p50 {:.0} p99 {:.0} µs; export dwell p50 {:.0} µs",
            c["exported"],
            c["imported"],
            c["skipped_own"],
            c["malformed"],
            c["publish_failed"],
            c["untimed"],
            p("transit_us", "p50"),
            p("transit_us", "p99"),
            p("transit_us", "max"),
            c["transit_us"]["count"],
            p("hop_us", "p50"),
            p("hop_us", "p99"),
            p("export_dwell_us", "p50"),
        );
    }
    v
}

/// A channel's counter in a bridge report.
fn count(v: &serde_json::Value, ch: &str, field: &str) -> u64 {
    v["channels"][ch][field]
        .as_u64()
        .unwrap_or_else(|| panic!("no count channels.{ch}.{field} in {v}"))
}

/// Both bridges' reports of one run: A exported the plant's poses and imported B's agents'
/// commands, B the other way round, and A's bridge stood in for agents 3 and 4.
fn both_bridges(h: &Hosts, b_stats: &Path) {
    let a = bridge_stats(&h.out(Side::A).join("bridge.json"), "host A", &h.run);
    let b = bridge_stats(b_stats, "host B", &h.run);
    assert!(count(&a, "poses", "exported") > 0, "A exports poses: {a}");
    assert!(count(&b, "poses", "imported") > 0, "B imports poses: {b}");
    assert!(
        count(&b, "commands", "exported") > 0,
        "B exports commands: {b}"
    );
    assert!(
        count(&a, "commands", "imported") > 0,
        "A imports commands: {a}"
    );
    let seen: Vec<u64> = a["remote_agents_seen"]
        .as_array()
        .map(|s| s.iter().filter_map(serde_json::Value::as_u64).collect())
        .unwrap_or_default();
    assert!(
        seen.contains(&3) && seen.contains(&4),
        "A's bridge stood in for agents 3 and 4: {seen:?}"
    );
}

/// What the bridge tests read from a run.csv beyond the shared [`Record`].
trait BridgeRecord {
    fn misses(&self, robot: usize, from: usize) -> usize;
    fn latencies(&self, robots: &[usize]) -> Vec<f64>;
    fn stands_still(&self, robot: usize, first: usize, last: usize);
}

impl BridgeRecord for Record {
    fn misses(&self, robot: usize, from: usize) -> usize {
        self.missed(robot)[from..].iter().filter(|&&m| m).count()
    }

    /// Command latencies (µs, plant clock: poses published → command received) of `robots`
    /// over the steps where they answered in time.
    fn latencies(&self, robots: &[usize]) -> Vec<f64> {
        let mut all = Vec::new();
        for &r in robots {
            let lat = self.col(&format!("cmd_latency_us_{r}"));
            let missed = self.missed(r);
            all.extend(
                lat.iter()
                    .zip(&missed)
                    .filter(|&(&l, &m)| !m && l > 0.0)
                    .map(|(&l, _)| l),
            );
        }
        all
    }

    /// Asserts that `robot` stands still from 12 steps after its first miss to the last.
    fn stands_still(&self, robot: usize, first: usize, last: usize) {
        let (x, y) = (
            column(&self.header, &format!("x_{robot}")),
            column(&self.header, &format!("y_{robot}")),
        );
        for k in (first + 12)..last {
            let (a, b) = (&self.raw[k], &self.raw[k + 1]);
            assert_eq!(
                (a[x], a[y]),
                (b[x], b[y]),
                "robot {robot} moved at step {k} while stopped"
            );
        }
    }
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn every_step_recorded_and_finite(rec: &Record, steps: usize) {
    assert_eq!(rec.raw.len(), steps + 1, "run.csv keeps every step");
    for (k, r) in rec.raw.iter().enumerate() {
        assert!(
            r.iter().all(|v| v.is_finite()),
            "step {k} has a non-finite value"
        );
    }
}

#[test]
fn the_netns_harness_joins_two_namespaces_and_cuts_the_link_on_demand() {
    watchdogs(Duration::from_secs(120));
    let Some(pair) = netns::create_or_skip("netns harness") else {
        return;
    };
    // A TCP connect to a closed port of the other side is answered "Connection refused" by
    // its kernel: the link carries packets both ways. Cut, nothing answers.
    let connect = |from: Side, to: Side| -> String {
        let target = format!("exec 3<>/dev/tcp/{}/9", pair.addr(to));
        let out = pair
            .command(from, "timeout")
            .args(["2", "bash", "-c", &target])
            .output()
            .expect("ip netns exec runs");
        format!("{}: {}", out.status, text(&out).trim())
    };
    let answered = |from: Side, to: Side| {
        // The first packets after a link comes up may wait for ARP: try a few times.
        (0..20).any(|_| {
            let t = connect(from, to);
            t.contains("Connection refused") || {
                std::thread::sleep(Duration::from_millis(250));
                false
            }
        })
    };
    assert_ne!(pair.ns(Side::A), pair.ns(Side::B));
    assert!(pair.ifname(Side::A).len() <= 15 && pair.ifname(Side::B).len() <= 15);
    assert!(answered(Side::A, Side::B), "A reaches B");
    assert!(answered(Side::B, Side::A), "B reaches A");
    // Inside a namespace, the other namespace's processes are not on this host's loopback.
    let own = pair
        .command(Side::A, "ip")
        .args(["-o", "-4", "addr", "show"])
        .output()
        .expect("ip runs");
    let own = String::from_utf8_lossy(&own.stdout).into_owned();
    assert!(
        own.contains(pair.addr(Side::A)) && !own.contains(pair.addr(Side::B)),
        "A has its own address only:\n{own}"
    );

    pair.link_down(Side::B).expect("link down");
    let cut = connect(Side::A, Side::B);
    assert!(
        !cut.contains("Connection refused"),
        "nothing answers with the link down: {cut}"
    );
    pair.link_up(Side::B).expect("link up");
    assert!(answered(Side::A, Side::B), "A reaches B again");
    eprintln!("link down, connect A → B: {cut} (timeout 2 s gives exit status 124)");

    let names = pair.names();
    drop(pair);
    for n in &names {
        assert!(!netns::exists(n), "namespace {n} removed");
    }
    // Two pairs at once get distinct names.
    if let (Ok(p), Ok(q)) = (netns::create(), netns::create()) {
        assert_ne!(p.ns(Side::A), q.ns(Side::A));
        assert_ne!(p.ifname(Side::B), q.ifname(Side::B));
    }
}

#[test]
fn launch_sh_refuses_bad_only_and_bridge_options_with_exit_2() {
    let prefix = unique_prefix("only-args");
    let s = scenario("ellipse-10s.toml");
    let s = s.to_str().expect("utf-8 path");
    let cases: &[(&[&str], &str)] = &[
        (&["--only", "plant"], "--only needs --run"),
        (&["--only", "agents=3,5", "--run", "x"], "no agent 5"),
        (&["--only", "agents=0", "--run", "x"], "no agent 0"),
        (
            &["--only", "plant,robots", "--run", "x"],
            "unknown part 'robots'",
        ),
        (
            &["--only", "agents=2,2", "--run", "x"],
            "agent 2 given twice",
        ),
        (
            &["--bridge-export", "poses"],
            "need --bridge-listen or --bridge-connect",
        ),
        (&["--bridge-listen", "10.0.0.1:7447"], "not tcp/ADDR:PORT"),
        (
            &[
                "--bridge-connect",
                "tcp/10.0.0.1:7447",
                "--bridge-import",
                "poses,pose",
            ],
            "unknown bridge channel 'pose'",
        ),
        (
            &["--plant-timeout", "soon"],
            "--plant-timeout needs seconds",
        ),
    ];
    for (extra, want) in cases {
        let mut args = vec![s];
        args.extend_from_slice(extra);
        let out = launch(&prefix, &args).output().expect("launch.sh runs");
        let t = text(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: exit 2:\n{t}");
        assert!(t.contains(want), "{extra:?}: says {want:?}:\n{t}");
    }
    assert!(
        iox2_files(&prefix).is_empty(),
        "a refusal starts nothing: {:#?}",
        iox2_files(&prefix)
    );
}

#[test]
fn lockstep_across_the_bridge_records_the_in_process_run_byte_for_byte() {
    let _one = serial();
    watchdogs(Duration::from_secs(300));
    let Some(h) = hosts("lock", "ellipse-10s.toml") else {
        return;
    };
    let expected = in_process_csv(&h.scenario, &h.dir.join("in-process"));
    let (a, b) = h.start(&["--lockstep"], &["--lockstep"]);
    let t0 = Instant::now();
    let ra = a.wait_output(Duration::from_secs(200));
    let wall = t0.elapsed();
    let rb = b.wait_output(Duration::from_secs(60));
    let (la, lb) = (text(&ra), text(&rb));
    assert!(ra.status.success(), "host A failed:\n{la}\nhost B:\n{lb}");
    assert!(rb.status.success(), "host B failed:\n{lb}\nhost A:\n{la}");
    let got = std::fs::read(h.out(Side::A).join("run.csv")).expect("host A recorded run.csv");
    assert_eq!(got.len(), expected.len(), "run.csv sizes differ");
    assert!(got == expected, "run.csv differs from the in-process run");
    eprintln!(
        "measured: lockstep across the bridge, 1001 steps, host A's launch.sh took {:.2} s; \
         {}",
        wall.as_secs_f64(),
        line(&la, "steps/s").trim()
    );
    both_bridges(&h, &h.out(Side::B).join("bridge.json"));
    // In lockstep every agent answers every one of the 1001 steps, and a lost sample would
    // stall the run, so the counts are exact: each sample crossed once, none came back to its
    // host (A imported no poses, which only B's re-export of A's own could be), and B, with
    // no plant, took no commands.
    let a = bridge_stats(&h.out(Side::A).join("bridge.json"), "host A", &h.run);
    let b = bridge_stats(&h.out(Side::B).join("bridge.json"), "host B", &h.run);
    let exact = [
        ("A", &a, "commands", "imported", 2002),
        ("A", &a, "poses", "imported", 0),
        ("B", &b, "poses", "imported", 1001),
        ("B", &b, "commands", "imported", 0),
        ("B", &b, "commands", "exported", 2002),
    ];
    for (host, v, ch, field, want) in exact {
        assert_eq!(count(v, ch, field), want, "host {host} {ch}.{field}: {v}");
    }
    h.assert_clean(false);
}

#[test]
fn real_time_across_the_bridge_at_100_hz_completes_and_the_bridge_latency_is_recorded() {
    let _one = serial();
    watchdogs(Duration::from_secs(300));
    let Some(h) = hosts("rt", "ellipse-10s.toml") else {
        return;
    };
    let (a, b) = h.start(&[], &[]);
    let ra = a.wait_output(Duration::from_secs(200));
    let rb = b.wait_output(Duration::from_secs(60));
    let (la, lb) = (text(&ra), text(&rb));
    assert!(ra.status.success(), "host A failed:\n{la}\nhost B:\n{lb}");
    assert!(rb.status.success(), "host B failed:\n{lb}\nhost A:\n{la}");
    assert!(
        la.contains("deadline misses:"),
        "the plant reports its deadline misses:\n{la}"
    );
    show("A", &la, "[plant]", &["deadline misses:"], 1);
    show("A", &la, "[monitor]", &["deadline misses:"], 1);

    let rec = record(&h.out(Side::A));
    every_step_recorded_and_finite(&rec, 1000);
    for r in 1..=4 {
        eprintln!(
            "measured: robot {r} ({}) missed {} of {} steps",
            if REMOTE.contains(&r) {
                "host B, across the bridge"
            } else {
                "host A"
            },
            rec.misses(r, 0),
            rec.raw.len()
        );
    }
    let (local, remote) = (rec.latencies(&LOCAL), rec.latencies(&REMOTE));
    assert!(
        !local.is_empty() && !remote.is_empty(),
        "run.csv has command latencies of both hosts' robots"
    );
    let (ml, mr) = (percentile(&local, 0.5), percentile(&remote, 0.5));
    eprintln!(
        "measured: command latency (poses published → command received, plant clock), median \
         robots 1,2 (host A) {ml:.0} µs, robots 3,4 (host B) {mr:.0} µs: the bridge adds \
         {:.0} µs for its two hops (poses A→B, command B→A), ≈ {:.0} µs per hop; p99 {:.0} \
         vs {:.0} µs",
        mr - ml,
        (mr - ml) / 2.0,
        percentile(&local, 0.99),
        percentile(&remote, 0.99)
    );
    both_bridges(&h, &h.out(Side::B).join("bridge.json"));
    h.assert_clean(false);
}

/// Steps of faults-20s.toml: 20 s at h = 0.01, k = 0..=2000.
const STEPS: usize = 2000;

#[test]
fn a_two_second_link_outage_holds_and_stops_the_remote_robots_and_the_fleet_recovers() {
    let _one = serial();
    watchdogs(Duration::from_secs(300));
    let Some(h) = hosts("outage", "faults-20s.toml") else {
        return;
    };
    let (a, b) = h.start(&[], &[]);
    h.wait_for_time();
    std::thread::sleep(Duration::from_secs(4));
    let k_down = h.step();
    h.pair.link_down(Side::B).expect("link down");
    std::thread::sleep(Duration::from_secs(2));
    h.pair.link_up(Side::B).expect("link up");
    let k_up = h.step();
    let ra = a.wait_output(Duration::from_secs(200));
    let rb = b.wait_output(Duration::from_secs(60));
    let (la, lb) = (text(&ra), text(&rb));
    eprintln!(
        "observed: host A's launch.sh {}, host B's {}",
        ra.status, rb.status
    );
    show(
        "A",
        &la,
        "[plant]",
        &["robot 3", "robot 4", "deadline misses:"],
        12,
    );
    show("A", &la, "[bridge]", &["WARN", "ERROR"], 8);
    show("B", &lb, "[bridge]", &["WARN", "ERROR"], 8);
    show("B", &lb, "[agent", &["WARN", "ERROR"], 8);
    assert!(ra.status.success(), "host A failed:\n{la}\nhost B:\n{lb}");
    assert!(rb.status.success(), "host B failed:\n{lb}\nhost A:\n{la}");
    assert!(
        la.contains(&format!("ran {} of {} steps", STEPS + 1, STEPS + 1)),
        "the plant ran to the end:\n{la}"
    );
    for r in REMOTE {
        assert!(
            la.contains(&format!(
                "robot {r} stopped after 10 consecutive deadline misses"
            )) && la.contains(&format!("robot {r}'s controller is back")),
            "the plant stops robot {r} and sees it back:\n{la}"
        );
    }

    let rec = record(&h.out(Side::A));
    every_step_recorded_and_finite(&rec, STEPS);
    let mut back = 0;
    for r in REMOTE {
        let (first, last) = rec.outage(r, k_down as usize);
        eprintln!(
            "measured: link down at step ~{k_down}, up at ~{k_up}: robot {r} missed steps \
             {first}..={last} (first miss +{}, commands again +{} after the link came up), \
             {} misses after that",
            first as i64 - k_down as i64,
            (last + 1) as i64 - k_up as i64,
            rec.misses(r, last + 1)
        );
        assert!(
            last > first + 12,
            "robot {r}'s outage is long enough to stop it"
        );
        rec.stands_still(r, first, last);
        assert!(
            last + 1 < STEPS,
            "robot {r} is commanded again before the end"
        );
        back = back.max(last + 1);
    }
    for r in LOCAL {
        let m = rec.misses(r, 0);
        eprintln!("measured: robot {r} (host A) missed {m} steps");
        assert!(m < STEPS / 20, "robot {r} missed {m} steps");
    }
    for r in REMOTE {
        let m = rec.misses(r, back);
        assert!(
            m < STEPS / 20,
            "robot {r} missed {m} steps after the outage"
        );
    }
    let peak = rec.rows[k_down as usize..back]
        .iter()
        .map(max_formation_error)
        .fold(0.0, f64::max);
    let end = max_formation_error(rec.rows.last().expect("rows"));
    eprintln!(
        "measured: formation error peak {peak:.4} m during the outage, {end:.4} m at the end"
    );
    assert!(
        end < peak / 4.0 && end < 0.02,
        "formation recovers: {end} m at the end vs {peak} m peak"
    );
    both_bridges(&h, &h.out(Side::B).join("bridge.json"));
    h.assert_clean(false);
}

#[test]
fn a_bridge_killed_and_restarted_by_hand_reconnects_without_restarting_anything_else() {
    let _one = serial();
    watchdogs(Duration::from_secs(300));
    let Some(h) = hosts("restart", "faults-20s.toml") else {
        return;
    };
    // B's agents wait 10 s for poses before they give up on the plant: room for the restart.
    let (a, b) = h.start(&[], &["--plant-timeout", "10"]);
    h.wait_for_time();
    std::thread::sleep(Duration::from_secs(3));
    let victim = h.bridge_pid(Side::B);
    let k_kill = h.step();
    signal(victim, "-KILL");
    std::thread::sleep(Duration::from_secs(2));
    let k_restart = h.step();
    // The same arguments as launch.sh's, its stats file included: the SIGKILLed bridge
    // wrote none.
    let stats = h.out(Side::B).join("bridge.json");
    let again = h.bridge_by_hand(&stats);
    let ra = a.wait_output(Duration::from_secs(200));
    let rb = b.wait_output(Duration::from_secs(60));
    again.signal(15);
    let rg = again.wait_output(Duration::from_secs(30));
    let (la, lb, lg) = (text(&ra), text(&rb), text(&rg));
    eprintln!(
        "observed: host A's launch.sh {}, host B's {}, the restarted bridge {}",
        ra.status, rb.status, rg.status
    );
    show(
        "A",
        &la,
        "[plant]",
        &["robot 3", "robot 4", "deadline misses:"],
        12,
    );
    show("A", &la, "[bridge]", &["WARN", "ERROR"], 8);
    show("B", &lb, "launch.sh", &["bridge"], 4);
    show("B", &lb, "[agent", &["WARN", "ERROR"], 8);
    show("B", &lg, "", &["WARN", "ERROR"], 8);
    assert!(ra.status.success(), "host A went on:\n{la}\nhost B:\n{lb}");
    assert!(
        !rb.status.success(),
        "host B's launch.sh reports the killed bridge in its status:\n{lb}"
    );
    assert!(
        lb.contains("bridge (pid")
            && lb.contains("killed by SIGKILL")
            && lb.contains("the fleet goes on"),
        "launch.sh names the killed bridge and goes on:\n{lb}"
    );
    assert!(
        lb.contains("To restart it:")
            && line(&lb, "To restart it:").contains("formation-bridge")
            && line(&lb, "To restart it:").contains(&format!("--connect {}", h.endpoint())),
        "launch.sh prints the command that restarts the bridge:\n{lb}"
    );
    assert!(
        !lb.contains("the plant is gone"),
        "B's agents did not give up on the plant:\n{lb}"
    );
    assert!(
        rg.status.success(),
        "the restarted bridge stops cleanly:\n{lg}"
    );
    assert!(
        la.contains(&format!("ran {} of {} steps", STEPS + 1, STEPS + 1)),
        "the plant ran to the end:\n{la}"
    );

    let rec = record(&h.out(Side::A));
    every_step_recorded_and_finite(&rec, STEPS);
    for r in REMOTE {
        let (first, last) = rec.outage(r, k_kill as usize);
        eprintln!(
            "measured: B's bridge SIGKILLed at step ~{k_kill}, restarted at ~{k_restart}: robot \
             {r} missed steps {first}..={last} (first miss +{}, commands again +{} after the \
             restart), {} misses after that",
            first as i64 - k_kill as i64,
            (last + 1) as i64 - k_restart as i64,
            rec.misses(r, last + 1)
        );
        rec.stands_still(r, first, last);
        assert!(
            last + 1 < STEPS,
            "robot {r} is commanded again before the end"
        );
        assert!(
            rec.misses(r, last + 1) < STEPS / 20,
            "robot {r} keeps missing after the restart"
        );
    }
    let end = max_formation_error(rec.rows.last().expect("rows"));
    eprintln!("measured: formation error {end:.4} m at the end");
    assert!(end < 0.02, "formation recovers: {end} m at the end");
    both_bridges(&h, &stats);
    h.assert_clean(true);
}
