//! Command line of `formation-monitor`, and the dispatch to the subcommands.

use crate::error::MonitorError;
use crate::perturb::{self, Request, Target};
use crate::record::{self, RecordOptions};
use crate::replay::{self, ReplayOptions, Speed};
use crate::serve::{self, ServeOptions};
use crate::watch::{self, WatchEnd, WatchOptions};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::time::Duration;

/// The fleet's monitor: records a run, shows a live fleet, repositions robots.
///
/// Talks to the fleet over iceoryx2 shared memory; fleets are told apart by the prefix and the
/// run name (`formation/{run}/…` services).
#[derive(Debug, Parser)]
#[command(name = "formation-monitor", version)]
pub struct Cli {
    /// iceoryx2 resource prefix of the fleet [env: FORMATION_PREFIX, default: formation_].
    #[arg(long, value_name = "PREFIX", global = true)]
    pub prefix: Option<String>,

    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Record a run: run.csv (byte-identical to the in-process run's for a lockstep fleet),
    /// run.mcap, paths.png, errors.png and summary.txt.
    ///
    /// Start it before the plant starts time (launch.sh does). Ends when the last step is
    /// recorded (exit 0), when the plant goes silent for --idle-timeout seconds (exit 1), or
    /// on Ctrl-C/SIGTERM (files finished, exit 0). Lost telemetry is counted: the files are
    /// still written, the summary says "incomplete", and the exit code is 1.
    Record(RecordArgs),
    /// Show a running fleet live: tracking error |e_i| per robot, max formation error, applied
    /// v/ω, clamps, deadline misses and loop latency (p50/max over the last second).
    ///
    /// Clears the screen on every refresh when stdout is a terminal, else prints one block per
    /// refresh. Ends when the fleet ends (its last step, or --idle-timeout of silence) or on
    /// Ctrl-C.
    Watch(WatchArgs),
    /// Stream a running fleet live to Foxglove: a Foxglove WebSocket server (subprotocol
    /// foxglove.sdk.v1, foxglove.websocket.v1 renamed) with run.mcap's channels (poses,
    /// references, scene, errors, commands, telemetry, plot, per-robot ROS 2 odometry).
    ///
    /// In Foxglove: "Open connection" → "Foxglove WebSocket" → ws://HOST:PORT, then import
    /// foxglove/formation-layout.json. A client that does not keep up loses its oldest messages
    /// (--backlog per client); the fleet and the other clients do not notice. Ends like watch.
    Serve(ServeArgs),
    /// Reposition one robot of a running fleet at its next step, and wait until the plant
    /// reports it done.
    ///
    /// Needs no scenario file: the fleet's size and scenario hash are read from its poses.
    /// Nothing is sent if a value is wrong (exit 2); exit 1 if no fleet answers.
    Perturb(PerturbArgs),
    /// Park one robot of a running fleet: it leaves the formation at the plant's next step
    /// (the other robots' law no longer sums it in (25), (26)) and stands still (v = ω = 0)
    /// until `join`. Waits until the plant's telemetry shows it.
    Leave(MemberArgs),
    /// Take a parked robot back into the formation at the plant's next step, and wait until
    /// the plant's telemetry shows it. A robot the plant stopped after missed deadlines joins
    /// by its controller answering again, not by this.
    Join(MemberArgs),
    /// Play a recorded run (DIR/run.csv, identity from DIR/run.mcap) back into the live
    /// services, in place of a plant, so that watch, record and clients work on it.
    ///
    /// Publishes poses and telemetry per step at --speed times real time (or "max"). The
    /// clamp/repositioned flags are not in run.csv and go out as 0.
    Replay(ReplayArgs),
}

/// Flags of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Run directory written by `record` (or an in-process run, with --scenario).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Scenario file: needed when DIR has no run.mcap; else checked against its hash.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Run name to publish under [default: the recorded run's name].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Simulated seconds per wall-clock second (1, 10, …), or "max" for no pacing.
    #[arg(long, value_name = "X|max", default_value = "1", value_parser = replay::parse_speed)]
    pub speed: Speed,
    /// Wait for this many telemetry subscribers (recorders, watchers, clients) before step 0.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub wait_for_subscribers: usize,
    /// Seconds to wait for them.
    #[arg(long, value_name = "S", default_value = "10", value_parser = seconds)]
    pub wait_timeout: Duration,
    /// Seconds to stay alive after the last step, so subscribers can read what is buffered.
    #[arg(long, value_name = "S", default_value = "0.5", value_parser = seconds)]
    pub linger: Duration,
}

/// Flags of `record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Scenario file the fleet runs (the same file the plant was given).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Fleet run name [default: the scenario's name].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The fleet runs in lockstep: write exactly the in-process run.csv columns. Without it,
    /// run.csv also gets missed_1..missed_n, loop_latency_us and cmd_latency_us_1..n.
    #[arg(long)]
    pub lockstep: bool,
    /// Seconds without telemetry, after the first frame, that mean the plant is gone.
    #[arg(long, value_name = "S", default_value = "5", value_parser = seconds)]
    pub idle_timeout: Duration,
    /// Draw a live progress line (step, time, worst errors, misses) on the terminal
    /// (/dev/tty); off without a terminal. launch.sh sets it when its stderr is a terminal.
    #[arg(long)]
    pub progress: bool,
}

/// Flags of `watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Scenario file the fleet runs: the references come from it (its hash must match).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Fleet run name [default: the only fleet running under the prefix].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Refreshes per second, in (0, 100].
    #[arg(long, value_name = "R", default_value_t = 4.0)]
    pub hz: f64,
    /// Seconds without telemetry, after the first frame, that mean the fleet has ended.
    #[arg(long, value_name = "S", default_value = "5", value_parser = seconds)]
    pub idle_timeout: Duration,
}

/// Flags of `serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Scenario file the fleet runs: the references come from it (its hash must match).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Fleet run name [default: the only fleet running under the prefix].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Address to listen on (0.0.0.0 for other machines).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1")]
    pub host: String,
    /// Port to listen on (0: any free port; the one taken is printed).
    #[arg(long, value_name = "PORT", default_value_t = 8765)]
    pub port: u16,
    /// Publish at most this many steps per second (decimation for slow viewers) [default:
    /// every step].
    #[arg(long, value_name = "R")]
    pub hz: Option<f64>,
    /// Messages queued per client before that client's oldest are dropped.
    #[arg(long, value_name = "N", default_value_t = 1024)]
    pub backlog: usize,
    /// Seconds without telemetry, after the first frame, that mean the fleet has ended.
    #[arg(long, value_name = "S", default_value = "5", value_parser = seconds)]
    pub idle_timeout: Duration,
}

/// Flags of `perturb`.
#[derive(Debug, Args)]
pub struct PerturbArgs {
    /// Fleet run name [default: the only fleet running under the prefix].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Robot to move: its id as in the scenario, 1..=n.
    #[arg(long, value_name = "I", allow_hyphen_values = true)]
    pub agent: String,
    /// Move by DX,DY [m] and optionally DTHETA [rad], e.g. --by 0.15,0 or --by=-0.1,0.05,0.3.
    #[arg(
        long,
        value_name = "DX,DY[,DTHETA]",
        allow_hyphen_values = true,
        conflicts_with = "to",
        required_unless_present = "to"
    )]
    pub by: Option<String>,
    /// Move to X,Y [m] with heading THETA [rad].
    #[arg(long, value_name = "X,Y,THETA", allow_hyphen_values = true)]
    pub to: Option<String>,
    /// Seconds to wait for the fleet to answer, and again for the plant's reply (accepted at
    /// step k: exit 0; refused, with the reason: exit 3; no reply: exit 1).
    #[arg(long, value_name = "S", default_value = "3", value_parser = seconds)]
    pub timeout: Duration,
}

/// Flags of `leave` and `join`.
#[derive(Debug, Args)]
pub struct MemberArgs {
    /// Fleet run name [default: the only fleet running under the prefix].
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// The robot: its id as in the scenario, 1..=n.
    #[arg(long, value_name = "I", allow_hyphen_values = true)]
    pub agent: String,
    /// Seconds to wait for the fleet to answer, and again for the plant to confirm.
    #[arg(long, value_name = "S", default_value = "3", value_parser = seconds)]
    pub timeout: Duration,
}

/// Runs `leave` or `join`.
fn member(
    a: MemberArgs,
    event: formation::membership::Event,
    prefix: String,
) -> Result<i32, MonitorError> {
    let done = crate::membership::run(
        &a.agent,
        event,
        &Target {
            prefix,
            run: a.run,
            timeout: a.timeout,
        },
    )?;
    formation::app::print_line(&done);
    Ok(0)
}

/// Parses a non-negative, finite number of seconds.
fn seconds(text: &str) -> Result<Duration, String> {
    let s: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    Duration::try_from_secs_f64(s).map_err(|_| format!("{text}: must be finite and ≥ 0"))
}

/// Runs the subcommand; returns the exit code of a run that completed, whatever its outcome.
pub fn run(cli: Cli) -> Result<i32, MonitorError> {
    let prefix = cli.prefix.unwrap_or_else(formation::ipc::prefix_from_env);
    // Runs when the subcommand's ports are gone: the last process of a prefix cleans it.
    let _release = formation::ipc::shutdown::PrefixRelease(prefix.clone());
    match cli.command {
        Command::Record(a) => {
            let report = record::record(&RecordOptions {
                scenario: a.scenario,
                run: a.run,
                out: a.out,
                lockstep: a.lockstep,
                idle_timeout: a.idle_timeout,
                prefix,
                progress: a.progress,
            })?;
            formation::app::print_text(&report);
            Ok(report.exit_code())
        }
        Command::Watch(a) => {
            let end = watch::watch(&WatchOptions {
                scenario: a.scenario,
                run: a.run,
                hz: a.hz,
                idle_timeout: a.idle_timeout,
                prefix,
            })?;
            match end {
                WatchEnd::Finished => formation::app::print_line("the fleet finished its run"),
                WatchEnd::Stopped => {
                    formation::app::print_line("the plant ended the run before its last step")
                }
                WatchEnd::Silent => {
                    formation::app::print_line("the fleet went silent: no telemetry any more")
                }
                WatchEnd::Interrupted => formation::app::print_line("interrupted"),
            }
            Ok(0)
        }
        Command::Serve(a) => {
            let report = serve::serve(&ServeOptions {
                scenario: a.scenario,
                run: a.run,
                host: a.host,
                port: a.port,
                hz: a.hz,
                backlog: a.backlog,
                idle_timeout: a.idle_timeout,
                prefix,
            })?;
            print!("{report}");
            Ok(0)
        }
        Command::Perturb(a) => {
            // Every value is checked before the fleet is contacted.
            let request = Request::parse(&a.agent, a.by.as_deref(), a.to.as_deref())?;
            let applied = perturb::run(
                request,
                &Target {
                    prefix,
                    run: a.run,
                    timeout: a.timeout,
                },
            )?;
            formation::app::print_line(&applied);
            Ok(0)
        }
        Command::Leave(a) => member(a, formation::membership::Event::Leave, prefix),
        Command::Join(a) => member(a, formation::membership::Event::Join, prefix),
        Command::Replay(a) => {
            let report = replay::replay(&ReplayOptions {
                dir: a.dir,
                run: a.run,
                scenario: a.scenario,
                speed: a.speed,
                wait_for: a.wait_for_subscribers,
                wait_timeout: a.wait_timeout,
                linger: a.linger,
                prefix,
            })?;
            formation::app::print_text(&report);
            // An interrupted replay was stopped on purpose, like an interrupted recording.
            Ok(0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn perturb_takes_negative_values_and_exactly_one_move() {
        let cli = Cli::try_parse_from([
            "formation-monitor",
            "perturb",
            "--agent",
            "2",
            "--by",
            "-0.1,0.2",
        ])
        .expect("parses");
        match cli.command {
            Command::Perturb(a) => assert_eq!(a.by.as_deref(), Some("-0.1,0.2")),
            other => panic!("{other:?}"),
        }
        let both = Cli::try_parse_from([
            "formation-monitor",
            "perturb",
            "--agent",
            "2",
            "--by",
            "0,0",
            "--to",
            "0,0,0",
        ]);
        assert!(both.is_err());
        let none = Cli::try_parse_from(["formation-monitor", "perturb", "--agent", "2"]);
        assert!(none.is_err());
    }

    #[test]
    fn timeouts_must_be_finite_seconds() {
        assert_eq!(seconds("2.5"), Ok(Duration::from_millis(2500)));
        assert!(seconds("-1").is_err());
        assert!(seconds("inf").is_err());
        assert!(seconds("soon").is_err());
    }
}
