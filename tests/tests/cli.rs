//! Bad input at the command line: broken scenario files, unknown agents, non-finite numbers,
//! impossible rates, and the completeness of every binary's --help. Nothing here starts a
//! fleet; every refusal must come before any iceoryx2 resource exists. The one process test,
//! a second bridge of one run, is refused at its node (as a second plant is).

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use formation_tests::*;

/// A valid two-robot file; the table below breaks it one edit at a time.
const BASE: &str = r#"h = 0.01
duration = 1.0

[limits]
v_max = 0.1
w_max = 1.7

[gains]
c_chi = 10.0
c_theta = 1.0
c_gamma = 2.0
k = 2.0
l = 1.0
k_theta = 0.4
k_chi = "vmax_minus_vr"

[[agents]]
id = 1
reference = { type = "circle", radius = 0.5, period = 60.0 }

[[agents]]
id = 2
reference = { type = "line", start = [0.0, 0.0], heading = 0.0, speed = 0.05 }
"#;

/// (case, replace this, by this, text the message must contain).
const BROKEN: &[(&str, &str, &str, &[&str])] = &[
    ("missing field", "w_max = 1.7\n", "", &["limits.w_max", ":4:"]),
    ("wrong type", "v_max = 0.1", "v_max = \"fast\"", &["limits.v_max", ":5:"]),
    (
        "unknown key",
        "k_theta = 0.4",
        "k_theta = 0.4\nk_tehta = 0.4",
        &["gains.k_tehta", ":15:"],
    ),
    (
        "negative period",
        "period = 60.0",
        "period = -3",
        &["agents[0].reference.period", ":19:"],
    ),
    (
        "zero agents",
        "[[agents]]\nid = 1\nreference = { type = \"circle\", radius = 0.5, period = 60.0 }\n\n[[agents]]\nid = 2\nreference = { type = \"line\", start = [0.0, 0.0], heading = 0.0, speed = 0.05 }\n",
        "",
        &["agents"],
    ),
    ("duplicate ids", "id = 2", "id = 1", &["agents[1].id", ":22:"]),
    (
        "a reference with v_r = 0",
        "speed = 0.05",
        "speed = 0.0",
        &["agents[1].reference.speed", ":23:"],
    ),
    (
        "gains that break (27c)",
        "k_chi = \"vmax_minus_vr\"",
        "k_chi = 0.08",
        &["k_chi", "Theorem 1"],
    ),
];

fn plant_describe(file: &Path) -> Output {
    Command::new(bin("formation-plant"))
        .arg("--scenario")
        .arg(file)
        .arg("--describe")
        .output()
        .expect("formation-plant runs")
}

#[test]
fn every_broken_scenario_file_exits_2_naming_its_field_and_line_in_every_binary() {
    let dir = temp_dir("broken");
    let mut wrong = Vec::new();
    for &(case, from, to, wants) in BROKEN {
        assert!(BASE.contains(from), "{case}: the edit applies");
        let stem: String = case
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let file = dir.join(format!("{stem}.toml"));
        std::fs::write(&file, BASE.replacen(from, to, 1)).expect("write");
        // Theorem 1's assumptions are the plant's to vet (and launch.sh's, through it): an
        // agent or recorder of such a file would only wait for a plant that refuses to run.
        let vetted_only_by_the_plant = case.contains("(27c)");
        let mut runs = vec![("formation-plant --describe", plant_describe(&file))];
        if !vetted_only_by_the_plant {
            runs.extend([
                (
                    "formation-agent",
                    Command::new(bin("formation-agent"))
                        .arg("--scenario")
                        .arg(&file)
                        .args(["--id", "1"])
                        .output()
                        .expect("formation-agent runs"),
                ),
                (
                    "formation-monitor record",
                    Command::new(bin("formation-monitor"))
                        .arg("record")
                        .arg("--scenario")
                        .arg(&file)
                        .arg("--out")
                        .arg(dir.join("out"))
                        .output()
                        .expect("formation-monitor runs"),
                ),
            ]);
        }
        for (who, out) in runs {
            let t = text(&out);
            if out.status.code() != Some(2) {
                wrong.push(format!(
                    "{case}: {who} exited {:?}:\n{t}",
                    out.status.code()
                ));
            } else if let Some(w) = wants.iter().find(|w| !t.contains(*w)) {
                wrong.push(format!("{case}: {who} does not name {w:?}:\n{t}"));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n\n"));
}

#[test]
fn launch_sh_refuses_a_broken_scenario_with_exit_2_before_starting_anything() {
    let dir = temp_dir("broken-launch");
    let file = dir.join("broken.toml");
    std::fs::write(&file, BASE.replacen("id = 2", "id = 1", 1)).expect("write");
    let prefix = unique_prefix("broken-launch");
    let out = launch(&prefix, &[file.to_str().expect("utf-8"), "--run", "never"])
        .output()
        .expect("launch.sh runs");
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("agents[1].id"), "{}", text(&out));
    assert!(iox2_files(&prefix).is_empty(), "nothing was created");
}

#[test]
fn every_command_refuses_unknown_agents_non_finite_numbers_and_impossible_rates() {
    let s = scenario("faults-20s.toml");
    let s = s.to_str().expect("utf-8");
    let cases: &[(&str, &[&str], &str)] = &[
        ("formation-agent", &["--scenario", s, "--id", "0"], "--id 0"),
        ("formation-agent", &["--scenario", s, "--id", "5"], "--id 5"),
        ("formation-agent", &["--scenario", s, "--id", "-1"], "-1"),
        (
            "formation-agent",
            &["--scenario", s, "--id", "1", "--plant-timeout", "nan"],
            "--plant-timeout",
        ),
        (
            "formation-agent",
            &["--scenario", s, "--id", "1", "--plant-timeout=-1"],
            "--plant-timeout",
        ),
        (
            "formation-agent",
            &["--scenario", s, "--id", "1", "--start-timeout", "inf"],
            "--start-timeout",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--rate-hz", "0"],
            "--rate-hz",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--rate-hz=-100"],
            "--rate-hz",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--rate-hz", "nan"],
            "--rate-hz",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--rate-hz", "inf"],
            "--rate-hz",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--rate-hz", "1e9"],
            "--rate-hz",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--connect-timeout", "nan"],
            "--connect-timeout",
        ),
        (
            "formation-plant",
            &["--scenario", s, "--stop-after-misses=-3"],
            "-3",
        ),
        (
            "formation-monitor",
            &["perturb", "--agent", "x", "--by", "0.1,0"],
            "x",
        ),
        (
            "formation-monitor",
            &["perturb", "--agent", "1", "--by", "nan,0"],
            "nan",
        ),
        (
            "formation-monitor",
            &["perturb", "--agent", "1", "--by", "inf,0"],
            "inf",
        ),
        (
            "formation-monitor",
            &["perturb", "--agent", "1", "--to", "0,0"],
            "THETA",
        ),
        (
            "formation-monitor",
            &["perturb", "--agent", "1", "--by", "0,0", "--timeout", "nan"],
            "nan",
        ),
        (
            "formation-monitor",
            &["watch", "--scenario", s, "--hz", "0"],
            "--hz",
        ),
        (
            "formation-monitor",
            &["watch", "--scenario", s, "--hz", "nan"],
            "--hz",
        ),
        (
            "formation-monitor",
            &[
                "record",
                "--scenario",
                s,
                "--out",
                "/tmp/x",
                "--idle-timeout=-1",
            ],
            "-1",
        ),
        ("formation-bridge", &["--scenario", s], "--listen"),
        (
            "formation-bridge",
            &["--scenario", s, "--connect", "udp/127.0.0.1:7447"],
            "udp/127.0.0.1:7447",
        ),
        (
            "formation-bridge",
            &["--scenario", s, "--listen", "tcp/127.0.0.1:port"],
            "--listen",
        ),
        (
            "formation-bridge",
            &[
                "--scenario",
                s,
                "--listen",
                "tcp/127.0.0.1:7447",
                "--export",
                "pose",
            ],
            "\"pose\"",
        ),
        (
            "formation-bridge",
            &[
                "--scenario",
                s,
                "--listen",
                "tcp/127.0.0.1:7447",
                "--import",
                "all,x",
            ],
            "\"all\"",
        ),
    ];
    let mut wrong = Vec::new();
    for &(binary, args, names) in cases {
        let out = Command::new(bin(binary))
            .args(args)
            .env("FORMATION_PREFIX", unique_prefix("cli"))
            .output()
            .expect("runs");
        let t = text(&out);
        if out.status.code() != Some(2) {
            wrong.push(format!(
                "{binary} {args:?}: exit {:?}\n{t}",
                out.status.code()
            ));
        } else if !t.to_lowercase().contains(&names.to_lowercase()) {
            wrong.push(format!(
                "{binary} {args:?}: message does not name {names:?}\n{t}"
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n\n"));
}

#[test]
fn help_of_every_binary_names_every_flag_and_subcommand() {
    let cases: &[(&str, &[&str], &[&str])] = &[
        (
            "formation-plant",
            &["--help"],
            &[
                "--scenario",
                "--in-process",
                "--out",
                "--describe",
                "--allow-violations",
                "--run",
                "--lockstep",
                "--rate-hz",
                "--stop-after-misses",
                "--connect-timeout",
                "--wait-recorder",
                "--stats-json",
                "--prefix",
                "--version",
            ],
        ),
        (
            "formation-agent",
            &["--help"],
            &[
                "--scenario",
                "--id",
                "--run",
                "--prefix",
                "--plant-timeout",
                "--start-timeout",
                "--stats-json",
                "--version",
            ],
        ),
        (
            "formation-monitor",
            &["--help"],
            &["record", "watch", "perturb", "--prefix", "--version"],
        ),
        (
            "formation-monitor",
            &["record", "--help"],
            &[
                "--scenario",
                "--run",
                "--out",
                "--lockstep",
                "--idle-timeout",
            ],
        ),
        (
            "formation-monitor",
            &["watch", "--help"],
            &["--scenario", "--run", "--hz", "--idle-timeout"],
        ),
        (
            "formation-bridge",
            &["--help"],
            &[
                "--scenario",
                "--run",
                "--prefix",
                "--listen",
                "--connect",
                "--export",
                "--import",
                "--stats-json",
                "--zenoh-config",
                "--version",
            ],
        ),
        (
            "formation-monitor",
            &["perturb", "--help"],
            &["--run", "--agent", "--by", "--to", "--timeout"],
        ),
    ];
    for &(binary, args, flags) in cases {
        let out = Command::new(bin(binary)).args(args).output().expect("runs");
        let t = text(&out);
        assert!(out.status.success(), "{binary} {args:?}: {t}");
        for f in flags {
            assert!(
                t.contains(f),
                "{binary} {args:?} does not mention {f}:\n{t}"
            );
        }
    }
    let out = Command::new(repo_root().join("launch.sh"))
        .arg("--help")
        .output()
        .expect("runs");
    let t = text(&out);
    assert!(out.status.success());
    for f in [
        "--lockstep",
        "--out",
        "--rate-hz",
        "--run",
        "--prefix",
        "--allow-violations",
        "--no-record",
        "--pin",
        "--rt-priority",
        "FORMATION_PREFIX",
    ] {
        assert!(t.contains(f), "launch.sh --help does not mention {f}:\n{t}");
    }
}

#[test]
fn a_second_bridge_of_one_run_on_one_host_is_refused_and_the_first_runs_on() {
    watchdog(Duration::from_secs(60));
    let prefix = unique_prefix("bridge_twice");
    let s = scenario("ellipse-10s.toml");
    let bridge = |port: u16| {
        let mut c = Command::new(bin("formation-bridge"));
        c.arg("--scenario")
            .arg(&s)
            .args(["--run", "twice", "--prefix", &prefix])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .env("IOX2_LOG_LEVEL", "Error");
        c
    };
    // Ports from the pid: two test processes on one machine do not collide.
    let port = 20_000 + (std::process::id() % 20_000) as u16;
    let first = Proc::spawn("first bridge", &mut bridge(port));
    // The first bridge's node exists once it logs that it is up.
    std::thread::sleep(Duration::from_secs(2));
    let second = bridge(port + 1).output().expect("second bridge runs");
    let t = text(&second);
    assert_eq!(second.status.code(), Some(1), "{t}");
    assert!(
        t.contains("the bridge of fleet 'twice' is already running"),
        "the refusal names the role and the run:\n{t}"
    );
    first.signal(15);
    let out = first.wait_output(Duration::from_secs(20));
    assert!(
        out.status.success(),
        "the first bridge ran on and left on SIGTERM: {}",
        text(&out)
    );
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
}

/// Ctrl-C typed into the terminal that runs `./launch.sh` (`pipe`: `./launch.sh … | tee`): the
/// terminal's SIGINT reaches every process of the foreground group, the prefixers and `tee`
/// included. `script` gives launch.sh a pseudo-terminal, and the test types ^C into it.
fn ctrl_c_through_a_terminal(tag: &str, pipe: bool) {
    watchdog(Duration::from_secs(120));
    let have_script = Command::new("sh")
        .args(["-c", "command -v script"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_script {
        skip(tag, "needs script(1) (util-linux) for a pseudo-terminal");
        return;
    }
    let prefix = unique_prefix(tag);
    let dir = temp_dir(tag);
    let out = dir.join("run");
    let run = format!("{tag}{}", std::process::id());
    let bin_dir = bin("formation-plant")
        .parent()
        .expect("binaries sit in a directory")
        .to_path_buf();
    let mut line = format!(
        "exec {} {} --run {run} --out {}",
        repo_root().join("launch.sh").display(),
        scenario("ellipse-10s.toml").display(),
        out.display()
    );
    if pipe {
        line = format!("{} | tee {}", &line[5..], dir.join("log").display());
    }
    // SIGINT at its default for script and all it starts, as for a terminal's foreground job:
    // a test run that inherited "ignore SIGINT" would pass that on to launch.sh (and tee),
    // which would then never see the ^C (reproduced: run under `nohup … &`, this test failed
    // every time; see `launch`).
    let mut cmd = default_sigint(Path::new("script"));
    cmd.args(["-qefc", &line, "/dev/null"])
        .env("FORMATION_PREFIX", &prefix)
        .env("FORMATION_BIN_DIR", &bin_dir)
        .env("IOX2_LOG_LEVEL", "Error")
        .stdin(std::process::Stdio::piped());
    let mut p = Proc::spawn("launch.sh in a terminal", &mut cmd);
    let mut stdin = p.take_stdin().expect("piped stdin");
    // Mid-run: the recorder has its first frames.
    let started = std::time::Instant::now();
    while !out.join("run.csv.partial").exists() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the fleet never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    use std::io::Write;
    stdin.write_all(b"\x03").expect("type ^C");
    stdin.flush().expect("flush ^C");
    let o = p.wait_output(Duration::from_secs(60));
    drop(stdin);
    let t = text(&o);
    for f in ["run.csv", "paths.png", "errors.png", "summary.txt"] {
        assert!(out.join(f).exists(), "{f} missing after ^C:\n{t}");
    }
    assert!(!t.contains("panicked"), "a process panicked:\n{t}");
    if !pipe {
        // The terminal still shows the fleet's last words.
        assert!(
            t.contains("[monitor] run recorded in"),
            "recorder's report:\n{t}"
        );
        assert!(t.contains("launch.sh: interrupted"), "{t}");
    }
    let summary = std::fs::read_to_string(out.join("summary.txt")).expect("summary.txt");
    assert!(!summary.is_empty());
    let procs = processes_mentioning(&run);
    assert!(procs.is_empty(), "processes left behind: {procs:#?}");
    let leaks = remove_prefix_files(&prefix);
    assert!(leaks.is_empty(), "iceoryx2 files left behind: {leaks:#?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_in_the_terminal_of_launch_sh_keeps_the_run_record() {
    ctrl_c_through_a_terminal("ctrl_c_tty", false);
}

#[test]
fn ctrl_c_in_the_terminal_of_launch_sh_piped_to_tee_keeps_the_run_record() {
    ctrl_c_through_a_terminal("ctrl_c_tee", true);
}

/// Runs a short unrecorded fleet of the 10 s ellipse through launch.sh with `extra` options and the
/// scheduling knobs' debug lines on; asserts it succeeded and left no iceoryx2 file; its log.
fn launch_sched_fleet(run: &str, extra: &[&str]) -> String {
    let prefix = unique_prefix(run);
    let dir = temp_dir(run);
    let s = scenario("ellipse-10s.toml");
    let s = s.to_str().expect("utf-8");
    let dir_arg = dir.to_str().expect("utf-8");
    let mut args = vec![s, "--no-record", "--run", run, "--out", dir_arg];
    args.extend_from_slice(extra);
    let out = launch(&prefix, &args)
        .env("FORMATION_LOG", "info,formation::sched=debug")
        .output()
        .expect("launch.sh runs");
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(iox2_files(&prefix).is_empty(), "iceoryx2 files left behind");
    let _ = std::fs::remove_dir_all(&dir);
    log
}

#[test]
fn launch_sh_pin_puts_the_plant_on_cpu_0_and_agent_i_on_cpu_i_mod_the_cpus() {
    watchdog(Duration::from_secs(120));
    let log = launch_sched_fleet("pin", &["--lockstep", "--pin"]);
    let cpus = std::thread::available_parallelism().map_or(1, usize::from);
    // launch.sh prefixes each line with its process's label.
    let pinned = |label: &str, cpu: usize| {
        log.lines().any(|l| {
            l.contains(&format!("[{label}] ")) && l.ends_with(&format!("pinned to CPU {cpu}"))
        })
    };
    assert!(pinned("plant", 0), "the plant on CPU 0:\n{log}");
    for i in 1..=4 {
        assert!(pinned(&format!("agent {i}"), i % cpus), "agent {i}:\n{log}");
    }
}

#[test]
fn launch_sh_rt_priority_reaches_the_plant_and_every_agent() {
    watchdog(Duration::from_secs(120));
    let log = launch_sched_fleet("rt_prio", &["--lockstep", "--rt-priority", "7"]);
    assert!(
        log.contains("the plant and the agents under SCHED_FIFO priority 7"),
        "launch.sh names the policy:\n{log}"
    );
    // Granted or refused (no CAP_SYS_NICE), each process says which: either line proves that
    // the priority reached it; the recorder's and the bridge's scheduling stay alone.
    let got = |label: &str| {
        log.lines().any(|l| {
            l.contains(&format!("[{label}] "))
                && (l.ends_with("SCHED_FIFO priority 7")
                    || l.contains("cannot use SCHED_FIFO priority 7"))
        })
    };
    assert!(got("plant"), "the plant:\n{log}");
    for i in 1..=4 {
        assert!(got(&format!("agent {i}")), "agent {i}:\n{log}");
    }
}

#[test]
fn launch_sh_keeps_the_normal_scheduler_unless_asked_and_0_is_the_normal_scheduler() {
    watchdog(Duration::from_secs(120));
    // 1 kHz: the 10 s scenario's 1 000 steps take 1 s of real time.
    let default = launch_sched_fleet("rt_default", &["--rate-hz", "1000"]);
    assert!(!default.contains("SCHED_FIFO"), "asked unasked:\n{default}");
    let normal = launch_sched_fleet("rt_zero", &["--rate-hz", "1000", "--rt-priority", "0"]);
    assert!(
        !normal.contains("SCHED_FIFO"),
        "0 is the normal scheduler:\n{normal}"
    );
}

#[test]
fn launch_sh_checks_every_option_before_building_or_starting_anything() {
    let prefix = unique_prefix("launch_opts");
    let dir = temp_dir("launch_opts");
    for (args, flag) in [
        (vec!["--rate-hz", "0"], "--rate-hz"),
        (vec!["--rate-hz", "abc"], "--rate-hz"),
        (vec!["--rate-hz", "-100"], "--rate-hz"),
        (vec!["--run", "bad name"], "--run"),
        (vec!["--plant-timeout", "soon"], "--plant-timeout"),
        (vec!["--rt-priority", "-1"], "--rt-priority"),
        (vec!["--rt-priority", "100"], "--rt-priority"),
        (vec!["--rt-priority", "high"], "--rt-priority"),
    ] {
        let out_dir = dir.join("never");
        let mut all = args.clone();
        let o = dir.join("never");
        all.extend(["--out", o.to_str().expect("utf-8")]);
        // No FORMATION_BIN_DIR: a check that came after the build would build (and take
        // minutes) before failing; this one must fail at once, with nothing started.
        let out = Command::new(repo_root().join("launch.sh"))
            .args(&all)
            .env("FORMATION_PREFIX", &prefix)
            .env_remove("FORMATION_BIN_DIR")
            .output()
            .expect("launch.sh runs");
        let t = text(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}:\n{t}");
        assert!(t.contains(flag), "{args:?} names {flag}:\n{t}");
        assert!(!t.contains("building"), "{args:?} built first:\n{t}");
        assert!(!out_dir.exists(), "{args:?} left a run folder");
    }
    assert!(remove_prefix_files(&prefix).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_flags_exit_2_naming_the_flag_before_any_fleet_is_asked() {
    let dir = temp_dir("bad_flags");
    // A scenario whose file name is no run name: "my scenario.toml".
    let odd = dir.join("my scenario.toml");
    let named = std::fs::read_to_string(scenario("ellipse-10s.toml")).expect("scenario");
    let unnamed: String = named
        .lines()
        .filter(|l| !l.starts_with("name ="))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(unnamed, named, "the scenario had a name key to remove");
    std::fs::write(&odd, unnamed).expect("write scenario");
    let odd = odd.to_str().expect("utf-8").to_owned();
    let s = scenario("ellipse-10s.toml");
    let s = s.to_str().expect("utf-8");
    let cases: [(&str, Vec<&str>, &str); 5] = [
        (
            "formation-plant",
            vec!["--scenario", s, "--rate-hz", "-100"],
            "--rate-hz -100",
        ),
        (
            "formation-plant",
            vec!["--scenario", s, "--rate-hz", "0"],
            "--rate-hz 0",
        ),
        ("formation-plant", vec!["--scenario", &odd], "--run NAME"),
        (
            "formation-agent",
            vec!["--scenario", &odd, "--id", "1"],
            "--run NAME",
        ),
        (
            "formation-monitor",
            vec![
                "perturb",
                "--run",
                "nosuchfleet",
                "--agent",
                "0",
                "--by",
                "0,0.1",
            ],
            "--agent 0",
        ),
    ];
    for (binary, args, needle) in cases {
        let out = Command::new(bin(binary))
            .args(&args)
            .env("FORMATION_PREFIX", unique_prefix("bad_flags"))
            .env("IOX2_LOG_LEVEL", "Error")
            .output()
            .expect("runs");
        let t = text(&out);
        assert_eq!(out.status.code(), Some(2), "{binary} {args:?}:\n{t}");
        assert!(t.contains(needle), "{binary} {args:?} names {needle}:\n{t}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
