//! `replay`: plays a recorded run back into the live services, in place of a plant, so that
//! `watch`, `record` and foreign clients (clients/python) work on a recording as on a fleet.
//!
//! The poses and telemetry samples are rebuilt from run.csv (the poses there are the plant's own
//! f64 values in shortest round-trip form, so they come back bit for bit); the fleet's identity
//! (run name, n, scenario hash, h) comes from run.mcap's `formation` metadata record, or from
//! `--scenario` for a run that has no run.mcap (an in-process run). What run.csv does not hold
//! is sent as zero: the clamp/repositioned flags, and the latencies and misses of a lockstep or
//! in-process run. Commands are not replayed: no agent runs, and nobody else needs them.

use crate::error::MonitorError;
use formation::app;
use formation::ipc::{FleetSpec, IpcError, PlantPorts};
use formation::membership::{flags_of, State};
use formation::msg::{PoseStateEntry, StepRobotEntry};
use formation::record::csv::rows_from_csv;
use formation::record::{read_csv, StepRow};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How fast simulated time runs against the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// Simulated seconds per wall-clock second (1 = real time).
    Factor(f64),
    /// No pacing: every step as soon as the previous one is out.
    Max,
}

/// Parses `--speed`: a positive finite factor (`1`, `10`, `0.5`) or `max`.
pub fn parse_speed(text: &str) -> Result<Speed, String> {
    let t = text.trim();
    if t.eq_ignore_ascii_case("max") {
        return Ok(Speed::Max);
    }
    match t.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(Speed::Factor(f)),
        _ => Err(format!("{text:?}: a positive factor (1, 10, …) or \"max\"")),
    }
}

/// What `replay` was asked to do.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Run directory with run.csv (and run.mcap).
    pub dir: PathBuf,
    /// Run name to publish under; `None`: the recorded run's name.
    pub run: Option<String>,
    /// Scenario file; needed when the directory has no run.mcap, checked against it otherwise.
    pub scenario: Option<PathBuf>,
    /// Pacing.
    pub speed: Speed,
    /// Telemetry subscribers to wait for before step 0.
    pub wait_for: usize,
    /// How long to wait for them.
    pub wait_timeout: Duration,
    /// How long to keep the publishers alive after the last step, so that subscribers can
    /// still take the samples they have not read yet (they map the publisher's memory).
    pub linger: Duration,
    /// iceoryx2 prefix.
    pub prefix: String,
}

/// Who the recorded fleet was.
#[derive(Debug, Clone, PartialEq)]
pub struct Identity {
    /// Run name.
    pub run: String,
    /// Number of robots.
    pub n: u32,
    /// Scenario hash.
    pub scenario_hash: u64,
    /// Time step [s].
    pub h: f64,
}

/// How the replay ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayEnd {
    /// Every step was published.
    Finished,
    /// SIGINT or SIGTERM.
    Interrupted,
}

/// What a replay did.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// The fleet it impersonated.
    pub identity: Identity,
    /// Steps published.
    pub published: u64,
    /// Steps in run.csv.
    pub steps: u64,
    /// Wall-clock time from step 0 to the last step.
    pub elapsed: Duration,
    /// How it ended.
    pub end: ReplayEnd,
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let end = match self.end {
            ReplayEnd::Finished => "replayed",
            ReplayEnd::Interrupted => "interrupted after",
        };
        writeln!(
            f,
            "{end} {} of {} steps of fleet {:?} in {:.2} s",
            self.published,
            self.steps,
            self.identity.run,
            self.elapsed.as_secs_f64()
        )
    }
}

fn bad(msg: String) -> MonitorError {
    MonitorError::BadInput(msg)
}

/// The `formation` metadata record that `record` writes into run.mcap.
pub fn mcap_metadata(path: &Path) -> Result<BTreeMap<String, String>, MonitorError> {
    let bytes = std::fs::read(path).map_err(|source| MonitorError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mcap_err = |source| MonitorError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let summary = mcap::Summary::read(&bytes)
        .map_err(mcap_err)?
        .ok_or_else(|| bad(format!("{}: no summary section", path.display())))?;
    let index = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == "formation")
        .ok_or_else(|| {
            bad(format!(
                "{}: no \"formation\" metadata record",
                path.display()
            ))
        })?;
    Ok(mcap::read::metadata(&bytes, index)
        .map_err(mcap_err)?
        .metadata)
}

fn identity_from_metadata(
    meta: &BTreeMap<String, String>,
    file: &Path,
) -> Result<Identity, MonitorError> {
    let get = |key: &str| {
        meta.get(key)
            .ok_or_else(|| bad(format!("{}: metadata has no {key:?}", file.display())))
    };
    let field = |key: &str, e: String| bad(format!("{}: metadata {key}: {e}", file.display()));
    let hash_text = get("scenario_hash")?;
    let scenario_hash = u64::from_str_radix(hash_text.trim_start_matches("0x"), 16)
        .map_err(|e| field("scenario_hash", e.to_string()))?;
    Ok(Identity {
        run: get("run")?.clone(),
        n: get("n")?.parse().map_err(|e| field("n", format!("{e}")))?,
        scenario_hash,
        h: get("h")?.parse().map_err(|e| field("h", format!("{e}")))?,
    })
}

/// The recorded fleet's identity: run.mcap's metadata and/or the scenario file, which must
/// agree when both are there.
pub fn identity(dir: &Path, scenario: Option<&Path>) -> Result<Identity, MonitorError> {
    let mcap = dir.join("run.mcap");
    let from_mcap = if mcap.exists() {
        Some(identity_from_metadata(&mcap_metadata(&mcap)?, &mcap)?)
    } else {
        None
    };
    let from_scenario = match scenario {
        Some(path) => {
            let s = app::load(path)?.scenario;
            Some(Identity {
                run: s.name.clone(),
                n: u32::try_from(s.n()).map_err(|_| bad(format!("{} robots", s.n())))?,
                scenario_hash: s.hash(),
                h: s.h,
            })
        }
        None => None,
    };
    match (from_mcap, from_scenario) {
        (Some(m), Some(s)) if m.scenario_hash != s.scenario_hash => Err(bad(format!(
            "{} was recorded from a scenario with hash {:#018x}; --scenario has hash {:#018x}",
            dir.display(),
            m.scenario_hash,
            s.scenario_hash
        ))),
        (Some(m), _) => Ok(m),
        (None, Some(s)) => Ok(s),
        (None, None) => Err(bad(format!(
            "{} has no run.mcap: name the scenario with --scenario",
            dir.display()
        ))),
    }
}

/// One step as it goes on the wire.
struct Step {
    k: u64,
    t: f64,
    poses: Vec<PoseStateEntry>,
    robots: Vec<StepRobotEntry>,
    loop_latency_ns: u64,
    epoch: u64,
}

/// Reads run.csv into wire samples; the timing columns of a real-time run are used when there.
fn steps_from_csv(path: &Path, n: u32) -> Result<Vec<Step>, MonitorError> {
    let (header, values) = read_csv(path)?;
    let rows: Vec<StepRow> =
        rows_from_csv(&header, &values).map_err(|e| bad(format!("{}: {e}", path.display())))?;
    if let Some(r) = rows.first().filter(|r| r.poses.len() != n as usize) {
        return Err(bad(format!(
            "{}: {} robots, but the recording says n = {n}",
            path.display(),
            r.poses.len()
        )));
    }
    let col = |name: String| header.iter().position(|h| *h == name);
    let missed: Vec<Option<usize>> = (1..=n).map(|i| col(format!("missed_{i}"))).collect();
    let cmd_lat: Vec<Option<usize>> = (1..=n)
        .map(|i| col(format!("cmd_latency_us_{i}")))
        .collect();
    let loop_lat = col("loop_latency_us".to_owned());
    let state_col: Vec<Option<usize>> = (1..=n).map(|i| col(format!("state_{i}"))).collect();
    // The epoch as the plant counted it: one more whenever the set in the formation changes.
    let mut epoch = 0;
    let mut announced: Option<Vec<bool>> = None;
    // µs in the file, ns on the wire; negative or NaN never came from a plant, so 0.
    let ns = |us: f64| (us.max(0.0) * 1e3).round() as u64;
    Ok(rows
        .into_iter()
        .zip(&values)
        .map(|(row, v)| {
            let states: Vec<State> = state_col
                .iter()
                .map(|c| {
                    c.and_then(|c| State::from_wire(v[c] as u32))
                        .unwrap_or_default()
                })
                .collect();
            let set: Vec<bool> = states.iter().map(|s| s.in_formation()).collect();
            if announced.as_ref().is_some_and(|a| *a != set) {
                epoch += 1;
            }
            announced = Some(set);
            let poses: Vec<PoseStateEntry> = row
                .poses
                .iter()
                .zip(&states)
                .map(|(p, &s)| PoseStateEntry::new(p.x, p.y, p.theta, s))
                .collect();
            let robots = poses
                .iter()
                .zip(&row.commands)
                .enumerate()
                .map(|(i, (p, c))| StepRobotEntry {
                    pose: p.pose,
                    v: c.v,
                    w: c.w,
                    cmd_latency_ns: cmd_lat[i].map_or(0, |c| ns(v[c])),
                    missed: missed[i].map_or(0, |c| u32::from(v[c] != 0.0)),
                    flags: flags_of(states[i]),
                })
                .collect();
            Step {
                k: row.k,
                t: row.t,
                poses,
                robots,
                loop_latency_ns: loop_lat.map_or(0, |c| ns(v[c])),
                epoch,
            }
        })
        .collect())
}

/// Replays `opts.dir` until its last step or a signal.
pub fn replay(opts: &ReplayOptions) -> Result<ReplayReport, MonitorError> {
    let mut id = identity(&opts.dir, opts.scenario.as_deref())?;
    if let Some(run) = &opts.run {
        id.run = run.clone();
    }
    let steps = steps_from_csv(&opts.dir.join("run.csv"), id.n)?;
    let spec = FleetSpec {
        prefix: opts.prefix.clone(),
        run: id.run.clone(),
        n: id.n,
        scenario_hash: id.scenario_hash,
    };
    let mut ports = PlantPorts::create(&spec)?;
    let report = |published, elapsed, end| ReplayReport {
        identity: id.clone(),
        published,
        steps: steps.len() as u64,
        elapsed,
        end,
    };
    let interrupted = |ports: &PlantPorts| ports.node().wait(Duration::ZERO).is_err();

    let end = Instant::now() + opts.wait_timeout;
    while ports.recorders_connected() < opts.wait_for {
        if Instant::now() >= end {
            return Err(MonitorError::NoFleet(format!(
                "only {} of {} telemetry subscribers attached within {:.1} s",
                ports.recorders_connected(),
                opts.wait_for,
                opts.wait_timeout.as_secs_f64()
            )));
        }
        if ports.node().wait(Duration::from_millis(10)).is_err() {
            return Ok(report(0, Duration::ZERO, ReplayEnd::Interrupted));
        }
    }
    tracing::info!(
        "replaying {} steps of {} as fleet {:?} (prefix {:?}, n = {}, hash {:#018x}, speed {:?})",
        steps.len(),
        opts.dir.display(),
        id.run,
        opts.prefix,
        id.n,
        id.scenario_hash,
        opts.speed
    );

    let t0 = steps.first().map_or(0.0, |s| s.t);
    let start = Instant::now();
    let mut published = 0;
    for s in &steps {
        if let Speed::Factor(f) = opts.speed {
            let due = start + Duration::from_secs_f64(((s.t - t0) / f).max(0.0));
            // Node::wait sleeps and returns early with an error on SIGINT/SIGTERM.
            if let Some(left) = due.checked_duration_since(Instant::now()) {
                if ports.node().wait(left).is_err() {
                    return Ok(report(published, start.elapsed(), ReplayEnd::Interrupted));
                }
            }
        } else if interrupted(&ports) {
            return Ok(report(published, start.elapsed(), ReplayEnd::Interrupted));
        }
        match ports
            .publish_poses(s.k, s.t, s.epoch, &s.poses)
            .and_then(|_| ports.publish_telemetry(s.k, s.t, s.loop_latency_ns, &s.robots))
        {
            Ok(()) => published += 1,
            Err(IpcError::Interrupted { .. }) => {
                return Ok(report(published, start.elapsed(), ReplayEnd::Interrupted))
            }
            Err(e) => return Err(e.into()),
        }
    }
    let elapsed = start.elapsed();
    if ports.node().wait(opts.linger).is_err() {
        return Ok(report(published, elapsed, ReplayEnd::Interrupted));
    }
    Ok(report(published, elapsed, ReplayEnd::Finished))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_is_a_positive_factor_or_max() {
        assert_eq!(parse_speed("1"), Ok(Speed::Factor(1.0)));
        assert_eq!(parse_speed("10"), Ok(Speed::Factor(10.0)));
        assert_eq!(parse_speed("MAX"), Ok(Speed::Max));
        for bad in ["0", "-1", "inf", "fast", ""] {
            assert!(parse_speed(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn identity_comes_from_the_recorders_metadata() {
        let meta = BTreeMap::from([
            ("run".to_owned(), "r1".to_owned()),
            ("n".to_owned(), "4".to_owned()),
            ("h".to_owned(), "0.01".to_owned()),
            ("scenario_hash".to_owned(), "0x00000000000000ff".to_owned()),
        ]);
        let id = identity_from_metadata(&meta, Path::new("run.mcap")).expect("identity");
        assert_eq!(
            id,
            Identity {
                run: "r1".into(),
                n: 4,
                scenario_hash: 255,
                h: 0.01
            }
        );
        let mut partial = meta.clone();
        partial.remove("n");
        let e = identity_from_metadata(&partial, Path::new("run.mcap")).expect_err("no n");
        assert!(e.to_string().contains("\"n\""), "{e}");
    }
}
