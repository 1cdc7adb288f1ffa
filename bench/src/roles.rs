//! The hidden roles the bench re-executes itself in (`formation-bench role ...`), so that the
//! baselines run as separate processes like the fleet. What the loops share lives in
//! [`crate::baseline`]; this module only names the roles and dispatches to them.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use formation::engine::{self, Driver, Flow, Settled, StepEngine, StepView};
use formation::kinematics::{Command, Pose};
use formation::msg::monotonic_ns;
use formation::sim::Controllers;
use formation::stats::{LatencyHistogram, LoopStats, LoopWindow};

use crate::baseline::{write_stats, DriverArgs, EchoArgs};

/// A hidden role.
#[derive(Debug, Subcommand)]
pub enum Role {
    /// Bare iceoryx2 round trip (events or, with --gate, the step gate), the "plant" side.
    IoxDriver(DriverArgs),
    /// Bare iceoryx2 round trip, one "agent".
    IoxEcho(EchoArgs),
    /// The futex limit: data and wake-ups in one shared-memory step gate, the "plant" side.
    FutexDriver(DriverArgs),
    /// The futex limit, one "agent".
    FutexEcho(EchoArgs),
    /// Unix-domain-socket loop, the "plant" side.
    UdsDriver(DriverArgs),
    /// Unix-domain-socket loop, one "agent".
    UdsEcho(EchoArgs),
    /// The fleet step in one process, no IPC.
    InProcess(InProcessArgs),
}

/// The in-process fleet step.
#[derive(Debug, Args)]
pub struct InProcessArgs {
    /// Scenario file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Where to write the LoopStats JSON.
    #[arg(long)]
    pub stats_json: PathBuf,
}

/// Runs a role.
pub fn run(role: &Role) -> anyhow::Result<()> {
    match role {
        Role::IoxDriver(a) => crate::iox::driver(a),
        Role::IoxEcho(a) => crate::iox::echo(a),
        Role::FutexDriver(a) => crate::futex::driver(a),
        Role::FutexEcho(a) => crate::futex::echo(a),
        Role::UdsDriver(a) => crate::uds::driver(a),
        Role::UdsEcho(a) => crate::uds::echo(a),
        Role::InProcess(a) => in_process(a),
    }
}

/// The fleet step without processes: the in-process run's step engine, each step's "loop
/// latency" being the time to compute all n commands from the poses.
fn in_process(a: &InProcessArgs) -> anyhow::Result<()> {
    let loaded = formation::app::load(&a.scenario)?;
    let model = &loaded.model;
    let n = model.n();
    let steps = loaded.scenario.steps();
    let s = &loaded.scenario;
    let members = formation::membership::Membership::new(n, u32::MAX);
    let mut engine = StepEngine::new(model, loaded.plant, &s.disturbances, &s.membership, members);
    let mut timed = Timed {
        model,
        controllers: Controllers::default(),
        hist: LatencyHistogram::new(),
    };
    let start = Instant::now();
    let mut window = LoopWindow::started();
    let Ok(_) = engine::run(&mut engine, &mut timed, steps);
    window.stop();
    let elapsed = start.elapsed().as_secs_f64();
    let hist = timed.hist;
    // Keeps the optimiser from discarding the run: the final poses are observable.
    let mut checksum = 0.0;
    for p in &engine.plant().poses {
        let Pose { x, y, theta } = *p;
        checksum += x + y + theta;
    }
    tracing::debug!("final pose checksum {checksum}");
    let report = LoopStats {
        n,
        steps: steps + 1,
        mode: "lockstep".into(),
        rate_hz: None,
        elapsed_s: elapsed,
        steps_per_s: (steps + 1) as f64 / elapsed.max(1e-9),
        loop_latency_us: hist.percentiles(),
        misses: vec![0; n],
        loop_cpu_us: Some(window.cpu_us()),
        loop_allocations: window.allocations(),
        board_commands: None,
        unread_arrivals: None,
        ..LoopStats::default()
    };
    write_stats(&a.stats_json, &report)
}

/// The in-process bench's [`Driver`]: the commands (24) of the whole fleet, timed.
struct Timed<'m> {
    model: &'m formation::sim::FleetModel,
    controllers: Controllers,
    hist: LatencyHistogram,
}

impl Driver for Timed<'_> {
    type Error = std::convert::Infallible;

    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> Result<Flow, Self::Error> {
        self.controllers.references(self.model, step.k);
        let t0 = monotonic_ns();
        self.controllers.answer(self.model, step, answers);
        self.hist.record(monotonic_ns() - t0);
        Ok(Flow::Go)
    }

    fn record(&mut self, _step: &Settled<'_>) -> Result<(), Self::Error> {
        Ok(())
    }
}
