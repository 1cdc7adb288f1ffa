//! `record`: the fleet's recorder. Turns the plant's telemetry into the same run directory the
//! in-process run writes (run.csv, paths.png, errors.png, summary.txt) plus run.mcap.
//!
//! Two threads, so that writing never slows the receiving: the receive loop (this thread, which
//! owns the iceoryx2 ports) only copies each frame into an unbounded channel; the writer
//! thread converts frames to rows and streams run.csv and run.mcap as they come. A receive
//! loop that fell behind would lose frames to the telemetry buffer's overflow, never stall the
//! plant; lost frames show up as gaps in k, and the run is then reported incomplete.

use crate::convert::{self, Counters, Gaps};
use crate::error::{MonitorError, EXIT_FAILED};
use crate::mcap_log::McapLog;
use crate::topics::StepEncoder;
use formation::app;
use formation::ipc::shutdown::{self, STOP_GRACE};
use formation::ipc::{FleetSpec, IpcError, MonitorPorts, StepRecordFrame};
use formation::membership::{state_column_names, state_of_flags, TimeOut};
use formation::record::{plot, CsvWriter, SafetySpec, StepRow, Summary};
use formation::sim::FleetModel;
use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How often the receive loop looks at the clock and the signal flag when no frame comes.
const SLICE: Duration = Duration::from_millis(100);

/// How long frames of another scenario may arrive, with none of ours, before the recorder
/// concludes that the fleet runs another scenario file.
const FOREIGN_GRACE: Duration = Duration::from_secs(1);

/// What `record` was asked to do.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The scenario the fleet runs; t_k and the references are computed from it.
    pub scenario: PathBuf,
    /// Run name; `None`: the scenario's name.
    pub run: Option<String>,
    /// Output directory.
    pub out: PathBuf,
    /// Lockstep run: run.csv has exactly the in-process columns (no timing columns).
    pub lockstep: bool,
    /// Silence after the first frame that means the plant is gone.
    pub idle_timeout: Duration,
    /// iceoryx2 prefix.
    pub prefix: String,
    /// Draw a live progress line on the terminal (see [`crate::progress`]).
    pub progress: bool,
}

/// Why the recording ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Ending {
    /// The last step, k = N, was recorded.
    Complete,
    /// No telemetry for the idle timeout after the first frame.
    PlantGone(Duration),
    /// The plant ended the run before its last step (it was asked to stop) and said so: every
    /// step it ran is recorded.
    PlantEnded,
    /// SIGINT or SIGTERM, and no end of run from the plant within the grace time.
    Interrupted,
    /// The transport failed.
    Transport(String),
    /// The writer thread stopped (its error is reported instead).
    WriterStopped,
}

/// What a finished recording wrote and how it ended.
#[derive(Debug)]
pub struct RecordReport {
    /// Run name.
    pub run: String,
    /// Output directory.
    pub out: PathBuf,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// summary.txt's text (the run summary plus the recorder's notes).
    pub summary: String,
    /// Steps recorded.
    pub steps: usize,
    /// Steps 0..=N not recorded.
    pub missing: u64,
    /// Why it ended.
    pub ending: Ending,
}

impl RecordReport {
    /// 0 for a complete (or deliberately interrupted) recording, 1 otherwise.
    pub fn exit_code(&self) -> i32 {
        match self.ending {
            Ending::Interrupted => 0,
            Ending::Complete | Ending::PlantEnded if self.missing == 0 => 0,
            _ => EXIT_FAILED,
        }
    }
}

impl fmt::Display for RecordReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.summary)?;
        if self.files.is_empty() {
            return writeln!(f, "nothing recorded for fleet {:?}", self.run);
        }
        writeln!(f, "run recorded in {}", self.out.display())?;
        for p in &self.files {
            writeln!(f, "  {}", p.display())?;
        }
        Ok(())
    }
}

enum Msg {
    Frame(StepRecordFrame),
    End(Ending),
}

/// Records one run; returns when it ends (see [`Ending`]).
pub fn record(opts: &RecordOptions) -> Result<RecordReport, MonitorError> {
    let loaded = app::load(&opts.scenario)?;
    let scenario = &loaded.scenario;
    let run = opts.run.clone().unwrap_or_else(|| scenario.name.clone());
    let n = scenario.n();
    let spec = FleetSpec {
        prefix: opts.prefix.clone(),
        run: run.clone(),
        n: u32::try_from(n).map_err(|_| MonitorError::BadInput(format!("{n} robots")))?,
        scenario_hash: scenario.hash(),
    };
    let mut ports = MonitorPorts::create_recorder(&spec)?;
    let steps = scenario.steps();
    let meta = BTreeMap::from([
        ("run".to_owned(), run.clone()),
        ("scenario".to_owned(), scenario.name.clone()),
        ("scenario_file".to_owned(), scenario.origin().to_owned()),
        (
            "scenario_hash".to_owned(),
            format!("{:#018x}", spec.scenario_hash),
        ),
        ("n".to_owned(), n.to_string()),
        ("h".to_owned(), format!("{:?}", scenario.h)),
        ("steps".to_owned(), steps.to_string()),
        (
            "mode".to_owned(),
            if opts.lockstep {
                "lockstep"
            } else {
                "real-time"
            }
            .to_owned(),
        ),
    ]);
    std::fs::create_dir_all(&opts.out).map_err(|source| MonitorError::Io {
        path: opts.out.clone(),
        source,
    })?;
    tracing::info!(
        "recording fleet {run:?} (prefix {:?}, {n} robots, steps 0..={steps}) into {}",
        opts.prefix,
        opts.out.display()
    );

    let (tx, rx) = crossbeam::channel::unbounded::<Msg>();
    let writer = Writer {
        model: loaded.model,
        safety: scenario.safety.clone(),
        n,
        steps,
        out: opts.out.clone(),
        lockstep: opts.lockstep,
        scripted_membership: !scenario.membership.is_empty(),
        meta,
        run: run.clone(),
        progress: crate::progress::Progress::new(opts.progress, steps),
    };
    let handle = std::thread::Builder::new()
        .name("record-writer".to_owned())
        .spawn(move || writer.run(rx))
        .map_err(|source| MonitorError::Io {
            path: opts.out.clone(),
            source,
        })?;

    let ending = receive(&mut ports, &tx, steps, opts.idle_timeout);
    // Every frame is in the writer's queue: leaving now lets a plant waiting for its recorders
    // (see formation::ipc::shutdown) go while the plots are drawn.
    drop(ports);
    let foreign = match &ending {
        Err(theirs) => Some(*theirs),
        Ok(_) => None,
    };
    // A failed send means the writer already stopped; its own error is what gets reported.
    let _ = tx.send(Msg::End(ending.unwrap_or(Ending::WriterStopped)));
    drop(tx);
    let report = handle
        .join()
        .map_err(|_| MonitorError::Internal("the writer thread panicked".to_owned()))??;
    if let Some(theirs) = foreign {
        return Err(MonitorError::ForeignScenario {
            run,
            theirs,
            file: scenario.origin().to_owned(),
            ours: spec.scenario_hash,
        });
    }
    Ok(report)
}

/// The receive loop. `Err(hash)`: every frame so far came from a fleet running the scenario
/// with that hash.
fn receive(
    ports: &mut MonitorPorts,
    tx: &crossbeam::channel::Sender<Msg>,
    steps: u64,
    idle_timeout: Duration,
) -> Result<Ending, u64> {
    let mut got_one = false;
    let mut last_frame = Instant::now();
    let mut foreign_since: Option<Instant> = None;
    let mut k_next = 0;
    // When a termination request came: the recorder goes on until the plant ends the run and
    // has published its last record (the plant got the same signal, or launch.sh's), for
    // STOP_GRACE at most.
    let mut stopping: Option<Instant> = None;
    let asked = || {
        tracing::info!(
            "asked to stop; recording until the plant ends the run (at most {:.0} s)",
            STOP_GRACE.as_secs_f64()
        );
        Instant::now()
    };
    loop {
        match ports.wait(SLICE) {
            Ok(_) => {}
            Err(IpcError::Interrupted { .. }) => {
                stopping.get_or_insert_with(asked);
            }
            Err(e) => return Ok(Ending::Transport(e.to_string())),
        }
        let mut took = false;
        loop {
            match ports.try_recv_telemetry() {
                Ok(Some(frame)) => {
                    took = true;
                    let k = frame.header.k;
                    if tx.send(Msg::Frame(frame.clone())).is_err() {
                        return Ok(Ending::WriterStopped);
                    }
                    if !got_one {
                        tracing::info!("first telemetry frame: step {k}");
                    }
                    got_one = true;
                    last_frame = Instant::now();
                    if k >= steps {
                        return Ok(Ending::Complete);
                    }
                    // The frame is in the writer's unbounded queue: it can no longer be lost.
                    k_next = k + 1;
                    if let Err(e) = ports.ack_progress(k_next, false) {
                        return Ok(Ending::Transport(e.to_string()));
                    }
                }
                Ok(None) => break,
                Err(e) => return Ok(Ending::Transport(e.to_string())),
            }
        }
        // Woken (or timed out) with nothing new: a plant holding for this recorder, or one
        // that subscribed after the last acknowledgement (a late subscriber gets no old
        // sample), hears where it stands.
        if !took {
            if let Err(e) = ports.ack_progress(k_next, true) {
                return Ok(Ending::Transport(e.to_string()));
            }
        }
        // The plant published every record before it announced the end: all are taken.
        if ports.plant_ended() {
            return Ok(Ending::PlantEnded);
        }
        // The wait only sees a signal that lands during its syscall; one that arrived while
        // this loop was busy is only visible in iceoryx2's flag.
        if stopping.is_none() && shutdown::take_request() {
            stopping = Some(asked());
        }
        if stopping.is_some_and(|t| t.elapsed() >= STOP_GRACE) {
            return Ok(Ending::Interrupted);
        }
        let now = Instant::now();
        let stats = ports.stats();
        if !got_one && stats.count(formation::ipc::Reason::ForeignScenario) > 0 {
            let since = *foreign_since.get_or_insert(now);
            if now - since >= FOREIGN_GRACE {
                return Err(stats.last_foreign_hash.unwrap_or(0));
            }
        }
        if got_one && now - last_frame >= idle_timeout {
            return Ok(Ending::PlantGone(idle_timeout));
        }
    }
}

/// The writer thread's state before the first frame.
struct Writer {
    model: FleetModel,
    safety: SafetySpec,
    n: usize,
    steps: u64,
    out: PathBuf,
    lockstep: bool,
    /// Whether the scenario has `[[membership]]` changes: a lockstep run.csv then has the
    /// `state_i` columns, as the in-process one does.
    scripted_membership: bool,
    meta: BTreeMap<String, String>,
    run: String,
    progress: crate::progress::Progress,
}

/// The open outputs, created with the first frame so that a recorder that never saw its fleet
/// leaves no empty files.
struct Streams {
    csv: CsvWriter<BufWriter<File>>,
    csv_partial: PathBuf,
    mcap: McapLog<BufWriter<File>>,
    mcap_path: PathBuf,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> MonitorError + '_ {
    move |source| MonitorError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> MonitorError + '_ {
    move |source| MonitorError::Mcap {
        path: path.to_path_buf(),
        source,
    }
}

impl Writer {
    fn open(&self, extra_names: &[String]) -> Result<Streams, MonitorError> {
        let csv_partial = self.out.join("run.csv.partial");
        let file = File::create(&csv_partial).map_err(io_err(&csv_partial))?;
        let csv = CsvWriter::new(BufWriter::new(file), &self.safety, extra_names)
            .map_err(io_err(&csv_partial))?;
        let mcap_path = self.out.join("run.mcap");
        let file = File::create(&mcap_path).map_err(io_err(&mcap_path))?;
        let encoder = StepEncoder::new(&self.model, self.steps);
        let mcap = McapLog::new(BufWriter::new(file), self.meta.clone(), encoder)
            .map_err(mcap_err(&mcap_path))?;
        Ok(Streams {
            csv,
            csv_partial,
            mcap,
            mcap_path,
        })
    }

    fn run(mut self, rx: crossbeam::channel::Receiver<Msg>) -> Result<RecordReport, MonitorError> {
        let states = !self.lockstep || self.scripted_membership;
        let mut extra_names = if self.lockstep {
            Vec::new()
        } else {
            convert::extra_names(self.n)
        };
        if states {
            extra_names.extend(state_column_names(self.n));
        }
        let mut time_out = TimeOut::new(self.n);
        let mut streams: Option<Streams> = None;
        let mut rows: Vec<StepRow> = Vec::new();
        let mut counters = Counters::new(self.n);
        let mut gaps = Gaps::default();
        let mut latencies_us: Vec<f64> = Vec::new();
        // A closed channel without an End message means the receive side died; treat it so.
        let mut ending = Ending::WriterStopped;
        for msg in rx {
            let frame = match msg {
                Msg::Frame(f) => f,
                Msg::End(e) => {
                    ending = e;
                    break;
                }
            };
            let s = match &mut streams {
                Some(s) => s,
                None => streams.insert(self.open(&extra_names)?),
            };
            let k = frame.header.k;
            if rows.last().is_some_and(|r| k <= r.k) {
                continue; // MonitorPorts already drops these; never write k twice.
            }
            gaps.saw(k);
            if let Some(&(a, b)) = gaps.ranges.last().filter(|&&(_, b)| b + 1 == k) {
                tracing::warn!("telemetry lost: steps {a}..={b} missing before step {k}");
            }
            let row = convert::step_row(&self.model, &frame);
            let mut extras = if self.lockstep {
                Vec::new()
            } else {
                convert::extra_values(&frame)
            };
            let robot_states = frame.robots.iter().map(|r| state_of_flags(r.flags));
            if states {
                extras.extend(robot_states.clone().map(|s| f64::from(s as u32)));
            }
            time_out.add(robot_states);
            s.csv
                .write_row(&row, &extras)
                .map_err(io_err(&s.csv_partial))?;
            s.mcap
                .write_step(&row, &frame)
                .map_err(mcap_err(&s.mcap_path))?;
            counters.add(&frame, row.t);
            self.progress.step(&row, frame.header.misses);
            latencies_us.push(frame.header.loop_latency_ns as f64 / 1e3);
            rows.push(row);
        }
        let time_out = states.then(|| time_out.seconds(self.model.h));
        self.finish(
            streams,
            rows,
            counters,
            gaps,
            latencies_us,
            ending,
            time_out,
        )
    }

    fn finish(
        mut self,
        streams: Option<Streams>,
        rows: Vec<StepRow>,
        mut counters: Counters,
        mut gaps: Gaps,
        mut latencies_us: Vec<f64>,
        ending: Ending,
        time_out: Option<Vec<f64>>,
    ) -> Result<RecordReport, MonitorError> {
        self.progress.finish();
        let mut files = Vec::new();
        if let Some(s) = streams {
            let mut inner = s.csv.into_inner().map_err(io_err(&s.csv_partial))?;
            inner.flush().map_err(io_err(&s.csv_partial))?;
            drop(inner);
            let csv = self.out.join("run.csv");
            std::fs::rename(&s.csv_partial, &csv).map_err(io_err(&csv))?;
            files.push(csv);
            let mut out = s.mcap.finish().map_err(mcap_err(&s.mcap_path))?;
            out.flush().map_err(io_err(&s.mcap_path))?;
            files.push(s.mcap_path);
        }
        if !rows.is_empty() {
            // A run the plant ended early has no steps after its last: none is missing there.
            gaps.finish(match (&ending, rows.last().map(|r| r.k)) {
                (Ending::PlantEnded, Some(k)) => k,
                _ => self.steps,
            });
        }
        let missing = if rows.is_empty() && ending == Ending::PlantEnded {
            0
        } else if rows.is_empty() {
            self.steps + 1
        } else {
            gaps.missing()
        };
        let last_k = rows.last().map(|r| r.k);
        if !rows.is_empty() {
            let paths = self.out.join("paths.png");
            plot::plot_paths(&paths, &rows, &counters.disturbances)?;
            files.push(paths);
            let errors = self.out.join("errors.png");
            plot::plot_errors(&errors, &rows, &counters.disturbances)?;
            files.push(errors);
        }
        let mut summary = if rows.is_empty() {
            String::new()
        } else {
            let s = Summary::new(
                &rows,
                &counters.disturbances,
                counters.clamps_v.clone(),
                counters.clamps_w.clone(),
            )
            .with_safety(&rows, &self.safety);
            match time_out {
                Some(t) => s.with_time_out(t),
                None => s,
            }
            .to_string()
        };
        let mut notes = Vec::new();
        if !self.lockstep && !rows.is_empty() {
            let total: u64 = counters.misses.iter().sum();
            let per: Vec<String> = counters.misses.iter().map(u64::to_string).collect();
            notes.push(format!(
                "deadline misses: {total} (per robot: {})",
                per.join(", ")
            ));
            latencies_us.sort_by(f64::total_cmp);
            let p50 = latencies_us[latencies_us.len() / 2];
            let max = latencies_us[latencies_us.len() - 1];
            notes.push(format!("loop latency: p50 {p50:.0} µs, max {max:.0} µs"));
            counters.finish();
            if counters.outages.is_empty() {
                notes.push("outages: none".to_owned());
            }
            notes.extend(counters.outages.iter().map(ToString::to_string));
        }
        if missing > 0 && !rows.is_empty() {
            notes.push(format!(
                "incomplete: {missing} steps missing of {}: k = {}",
                self.steps + 1,
                gaps.describe(8)
            ));
        }
        let after = last_k.map_or("before the first step".to_owned(), |k| {
            format!("after step {k}")
        });
        match &ending {
            Ending::Complete => {}
            Ending::PlantGone(idle) => notes.push(format!(
                "the plant went silent {after}: no telemetry for {:.1} s; recorded what arrived",
                idle.as_secs_f64()
            )),
            Ending::PlantEnded => notes.push(format!(
                "stopped: the plant ended the run {after} (of 0..={}); every step it ran is \
                 recorded",
                self.steps
            )),
            Ending::Interrupted => notes.push(format!(
                "recording interrupted by a signal {after}; the plant did not end the run within \
                 {:.0} s",
                STOP_GRACE.as_secs_f64()
            )),
            Ending::Transport(e) => notes.push(format!("transport failed {after}: {e}")),
            Ending::WriterStopped => notes.push(format!("recording stopped {after}")),
        }
        for n in &notes {
            summary.push_str(n);
            summary.push('\n');
        }
        if missing > 0 && !rows.is_empty() {
            tracing::error!(
                "fleet {:?}: {missing} of {} steps missing (k = {})",
                self.run,
                self.steps + 1,
                gaps.describe(8)
            );
        }
        if !rows.is_empty() {
            let path = self.out.join("summary.txt");
            std::fs::write(&path, &summary).map_err(io_err(&path))?;
            files.push(path);
        }
        Ok(RecordReport {
            run: self.run,
            out: self.out,
            files,
            summary,
            steps: rows.len(),
            missing,
            ending,
        })
    }
}
