//! `watch`: a live terminal view of a running fleet, refreshed a few times a second.
//!
//! It needs the scenario for the references, and the scenario's hash is checked against the
//! fleet's on every frame, so the errors shown are always against the references the fleet
//! really tracks.

use crate::convert::{self, Counters};
use crate::error::MonitorError;
use formation::app;
use formation::ipc::{IpcError, MonitorPorts, StepRecordFrame};
use formation::msg::{FLAG_REPOSITIONED, FLAG_STOPPED};
use formation::record::errors::{max_formation_error, tracking_errors};
use formation::sim::FleetModel;
use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Window of the latency and miss statistics.
const WINDOW: Duration = Duration::from_secs(1);

/// What `watch` was asked to do.
#[derive(Debug, Clone)]
pub struct WatchOptions {
    /// The scenario the fleet runs.
    pub scenario: PathBuf,
    /// Run name; `None`: the only fleet running under the prefix.
    pub run: Option<String>,
    /// Refreshes per second.
    pub hz: f64,
    /// Silence after the first frame that means the fleet has ended.
    pub idle_timeout: Duration,
    /// iceoryx2 prefix.
    pub prefix: String,
}

/// Checks `--hz`: a finite rate in (0, 100].
pub fn check_hz(hz: f64) -> Result<f64, MonitorError> {
    if hz.is_finite() && hz > 0.0 && hz <= 100.0 {
        Ok(hz)
    } else {
        Err(MonitorError::BadInput(format!(
            "--hz {hz}: refresh rate must be in (0, 100] per second"
        )))
    }
}

/// What the view has absorbed so far.
#[derive(Debug)]
pub struct View {
    run: String,
    prefix: String,
    steps: u64,
    last: Option<StepRecordFrame>,
    counters: Counters,
    frames: u64,
    recent: VecDeque<(Instant, u64, u32)>,
}

impl View {
    /// An empty view of fleet `run` with `n` robots and steps 0..=`steps`.
    pub fn new(run: &str, prefix: &str, n: usize, steps: u64) -> Self {
        Self {
            run: run.to_owned(),
            prefix: prefix.to_owned(),
            steps,
            last: None,
            counters: Counters::new(n),
            frames: 0,
            recent: VecDeque::new(),
        }
    }

    /// Takes one frame received at `now`.
    pub fn absorb(&mut self, frame: &StepRecordFrame, t: f64, now: Instant) {
        self.counters.add(frame, t);
        self.frames += 1;
        self.recent
            .push_back((now, frame.header.loop_latency_ns, frame.header.misses));
        while self
            .recent
            .front()
            .is_some_and(|&(at, _, _)| now.duration_since(at) > WINDOW)
        {
            self.recent.pop_front();
        }
        self.last = Some(frame.clone());
    }

    /// Whether the last step has been seen.
    pub fn finished(&self) -> bool {
        self.last.as_ref().is_some_and(|f| f.header.k >= self.steps)
    }

    /// Whether any frame has been seen.
    pub fn started(&self) -> bool {
        self.last.is_some()
    }

    /// The text of one refresh.
    pub fn render(&self, model: &FleetModel) -> String {
        let mut s = String::new();
        let Some(frame) = &self.last else {
            let _ = writeln!(
                s,
                "fleet {:?} (prefix {:?}): waiting for telemetry…",
                self.run, self.prefix
            );
            return s;
        };
        let k = frame.header.k;
        let row = convert::step_row(model, frame);
        let _ = writeln!(
            s,
            "fleet {:?} (prefix {:?})  step {k}/{}  t = {:.2} s  frames {}",
            self.run, self.prefix, self.steps, row.t, self.frames
        );
        let mut lat: Vec<u64> = self.recent.iter().map(|&(_, l, _)| l).collect();
        lat.sort_unstable();
        let misses: u64 = self.recent.iter().map(|&(_, _, m)| u64::from(m)).sum();
        if let (Some(&max), false) = (lat.last(), lat.is_empty()) {
            let p50 = lat[lat.len() / 2];
            let _ = writeln!(
                s,
                "loop latency, last {} s: p50 {:.0} µs, max {:.0} µs over {} steps; deadline misses {misses}",
                WINDOW.as_secs(),
                p50 as f64 / 1e3,
                max as f64 / 1e3,
                lat.len()
            );
        }
        let errors = tracking_errors(&row);
        let max_e = errors.iter().map(|e| e.norm()).fold(0.0, f64::max);
        let _ = writeln!(
            s,
            "max |δ_ij| = {:.3} mm   max |e_i| = {:.3} mm",
            max_formation_error(&row) * 1e3,
            max_e * 1e3
        );
        let _ = writeln!(
            s,
            "{:>5} {:>11} {:>9} {:>10} {:>9} {:>9} {:>7}  state",
            "robot", "|e_i| [mm]", "v [m/s]", "ω [rad/s]", "v clamps", "ω clamps", "misses"
        );
        for (i, (r, e)) in frame.robots.iter().zip(&errors).enumerate() {
            let state = if r.flags & FLAG_STOPPED != 0 {
                "STOPPED"
            } else if r.missed != 0 {
                "missed"
            } else if r.flags & FLAG_REPOSITIONED != 0 {
                "moved"
            } else {
                "ok"
            };
            let count = |c: &[u64]| c.get(i).copied().unwrap_or(0);
            let _ = writeln!(
                s,
                "{:>5} {:>11.3} {:>9.4} {:>10.4} {:>9} {:>9} {:>7}  {state}",
                i + 1,
                e.norm() * 1e3,
                r.v,
                r.w,
                count(&self.counters.clamps_v),
                count(&self.counters.clamps_w),
                count(&self.counters.misses),
            );
        }
        s
    }
}

/// How the watch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchEnd {
    /// The fleet reached its last step.
    Finished,
    /// The plant ended the run before its last step (it was asked to stop).
    Stopped,
    /// No telemetry for the idle timeout after the first frame.
    Silent,
    /// Ctrl-C or SIGTERM.
    Interrupted,
}

/// Shows the fleet until it ends or a signal arrives.
pub fn watch(opts: &WatchOptions) -> Result<WatchEnd, MonitorError> {
    let hz = check_hz(opts.hz)?;
    let loaded = app::load(&opts.scenario)?;
    let scenario = &loaded.scenario;
    let spec = crate::fleet::spec_for(&opts.prefix, opts.run.as_deref(), scenario)?;
    let (run, n) = (spec.run.clone(), scenario.n());
    let mut ports = MonitorPorts::create_telemetry(&spec)?;
    let mut view = View::new(&run, &opts.prefix, n, scenario.steps());
    let tty = std::io::stdout().is_terminal();
    let period = Duration::from_secs_f64(1.0 / hz);
    let mut next = Instant::now();
    let mut last_frame = Instant::now();
    let mut warned_foreign = false;
    let end = loop {
        let now = Instant::now();
        if now >= next {
            show(&view.render(&loaded.model), tty);
            next = now + period;
        }
        let slice = next
            .saturating_duration_since(now)
            .min(Duration::from_millis(100));
        match ports.wait(slice) {
            Ok(_) => {}
            Err(IpcError::Interrupted { .. }) => break WatchEnd::Interrupted,
            Err(e) => return Err(e.into()),
        }
        while let Some(frame) = ports.try_recv_telemetry()? {
            let t = loaded.model.t(frame.header.k);
            let frame = frame.clone();
            view.absorb(&frame, t, Instant::now());
            last_frame = Instant::now();
        }
        if ports.node().wait(Duration::ZERO).is_err() {
            break WatchEnd::Interrupted;
        }
        let stats = ports.stats();
        if !view.started()
            && stats.count(formation::ipc::Reason::ForeignScenario) > 0
            && !warned_foreign
        {
            warned_foreign = true;
            tracing::error!(
                "fleet {run:?} runs another scenario file (hash {:#018x}); {} has hash {:#018x}",
                stats.last_foreign_hash.unwrap_or(0),
                scenario.origin(),
                spec.scenario_hash
            );
        }
        if view.finished() {
            break WatchEnd::Finished;
        }
        if ports.plant_ended() {
            break WatchEnd::Stopped;
        }
        if view.started() && last_frame.elapsed() >= opts.idle_timeout {
            break WatchEnd::Silent;
        }
    };
    show(&view.render(&loaded.model), tty);
    Ok(end)
}

fn show(text: &str, tty: bool) {
    let mut out = std::io::stdout().lock();
    // A closed pipe (`watch | head`) is not worth failing over: the next refresh tries again.
    let _ = if tty {
        write!(out, "\x1b[2J\x1b[H{text}")
    } else {
        writeln!(out, "{text}")
    };
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::msg::{PoseEntry, StepRecordHeader, StepRobotEntry, FLAG_CLAMPED_W};
    use formation::scenario::Scenario;

    fn model() -> FleetModel {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper-ellipse.toml"
        ))
        .expect("shipped scenario");
        let s = Scenario::parse(&text, "paper-ellipse.toml").expect("scenario");
        FleetModel::from_scenario(&s).expect("model").0
    }

    #[test]
    fn the_view_shows_errors_commands_clamps_misses_and_latency() {
        let m = model();
        let mut v = View::new("r", "p_", 4, 6000);
        assert!(v.render(&m).contains("waiting for telemetry"));
        let start = Instant::now();
        for k in 0..3u64 {
            let refs = m.references(k);
            let robots = refs
                .iter()
                .enumerate()
                .map(|(i, r)| StepRobotEntry {
                    // Robot 2 sits 3 mm off its reference, the others on it.
                    pose: PoseEntry {
                        x: r.x + if i == 1 { 0.003 } else { 0.0 },
                        y: r.y,
                        theta: r.theta,
                    },
                    v: 0.05,
                    w: 0.1,
                    missed: u32::from(i == 3 && k == 2),
                    flags: if i == 0 { FLAG_CLAMPED_W } else { 0 },
                    ..Default::default()
                })
                .collect();
            let f = StepRecordFrame {
                header: StepRecordHeader {
                    k,
                    n: 4,
                    loop_latency_ns: 1_000_000 * (k + 1),
                    misses: u32::from(k == 2),
                    ..Default::default()
                },
                robots,
            };
            v.absorb(&f, m.t(k), start);
        }
        let text = v.render(&m);
        assert!(text.contains("step 2/6000"), "{text}");
        assert!(
            text.contains("p50 2000 µs, max 3000 µs over 3 steps; deadline misses 1"),
            "{text}"
        );
        assert!(text.contains("max |e_i| = 3.000 mm"), "{text}");
        let robot = |i: usize| text.lines().nth(3 + i).unwrap_or("").to_owned();
        // Robot 1: ω clamped in all three steps, v never.
        assert!(
            robot(1).contains("        0         3"),
            "clamps: {}",
            robot(1)
        );
        assert!(
            robot(2).trim_start().starts_with("2       3.000"),
            "{}",
            robot(2)
        );
        assert!(robot(4).ends_with("missed"), "{}", robot(4));
        assert!(!v.finished());
    }

    #[test]
    fn refresh_rate_is_checked() {
        assert_eq!(check_hz(4.0).ok(), Some(4.0));
        for bad in [0.0, -1.0, f64::NAN, 1000.0] {
            let e = check_hz(bad).expect_err("refused");
            assert_eq!(e.exit_code(), 2);
            assert!(e.to_string().starts_with("--hz"));
        }
    }
}
