//! The limit of blocking wake-ups on this machine: the 1 → n → 1 loop with its data and its
//! wake-ups in one shared-memory segment, the step gate of `formation::ipc::wake` with the
//! poses and the command slots as its payload. The driver writes the poses, releases the step
//! (one `FUTEX_WAKE` for all echoes); each echo copies the poses, writes its command slot and
//! arrives, and the last one wakes the driver (one `FUTEX_WAKE`). Nothing else: no iceoryx2
//! sample, no socket, no law.

use std::sync::atomic::Ordering::Relaxed;
use std::time::Instant;

use anyhow::{bail, Context};
use formation::ipc::{AgentGate, PlantGate, Wait, GATE_MAX_AGENTS};
use formation::msg::{monotonic_ns, CommandMsg, PoseEntry};
use formation::stats::LoopWindow;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_concurrency::atomic::AtomicU64;

use crate::baseline::{DriverArgs, EchoArgs, Ticker};

/// Run name of the gate under the config's prefix.
const RUN: &str = "bench";

const MAX: usize = GATE_MAX_AGENTS as usize;

/// One echo's answer: k, v, w, t_wake_ns, t_publish_ns (f64s as bits).
type Slot = [AtomicU64; 5];

/// The data of a step, in the gate's segment.
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
pub struct Exchange {
    /// x, y, theta of each robot, as f64 bits.
    poses: [[AtomicU64; 3]; MAX],
    /// One answer per echo.
    cmds: [Slot; MAX],
}

impl Default for Exchange {
    fn default() -> Self {
        let zero = |_| AtomicU64::new(0);
        Self {
            poses: core::array::from_fn(|_| core::array::from_fn(zero)),
            cmds: core::array::from_fn(|_| core::array::from_fn(zero)),
        }
    }
}

/// The "plant" side.
pub fn driver(a: &DriverArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    if n == 0 || n > MAX {
        bail!("--n {n}: the futex loop takes 1..={MAX}");
    }
    let mut gate = PlantGate::<Exchange>::create(&a.prefix, RUN, n as u32)
        .context("creating the step gate")?
        .with_spin(a.gate.spin());
    gate.set_yield_poll(a.gate.driver_yield_poll());
    let poses = crate::baseline::poses(n);
    let mut stats = crate::baseline::DriverStats::new(n, a);
    let mut ticker = Ticker::new(a.rate_hz);
    let mut cmds = Vec::with_capacity(n);
    for k in 0..a.warmup + a.steps {
        stats.begin(k);
        let deadline = ticker.wait(&mut stats);
        gate.arm(k, 0..n as u32).context("arming the fan-in")?;
        let t_pub = monotonic_ns();
        let x = gate.payload();
        for (slot, p) in x.poses.iter().zip(&poses) {
            for (w, v) in slot.iter().zip([p.x, p.y, p.theta]) {
                w.store(v.to_bits(), Relaxed);
            }
        }
        gate.release(k).context("releasing the step")?;
        // Step 0 waits for every echo to start, which takes seconds at n = 64 under load.
        let limit = if k == 0 { a.timeout() * 6 } else { a.timeout() };
        let start = Instant::now();
        loop {
            stats.wakeups += 1;
            match gate
                .wait_arrivals(k, limit)
                .context("waiting for the echoes")?
            {
                Wait::Ready | Wait::Late(_) => break,
                Wait::Interrupted if start.elapsed() < limit => {}
                Wait::Interrupted | Wait::TimedOut => bail!(
                    "step {k}: echoes {:?} did not answer within {:.0} s",
                    gate.missing(k),
                    limit.as_secs_f64()
                ),
            }
        }
        let rx = monotonic_ns();
        cmds.clear();
        for (id, c) in x.cmds.iter().take(n).enumerate() {
            let got = c[0].load(Relaxed);
            if got != k {
                bail!("step {k}: echo {id} arrived with the command of step {got}");
            }
            cmds.push((
                CommandMsg {
                    k,
                    scenario_hash: 0,
                    v: f64::from_bits(c[1].load(Relaxed)),
                    w: f64::from_bits(c[2].load(Relaxed)),
                    t_wake_ns: c[3].load(Relaxed),
                    t_publish_ns: c[4].load(Relaxed),
                    agent_id: id as u32,
                    _reserved: 0,
                },
                rx,
            ));
        }
        if k >= a.warmup {
            stats.record(t_pub, rx, deadline, &cmds);
        }
    }
    stats.write(a)
}

/// One "agent": copies each step's poses and answers in its command slot.
pub fn echo(a: &EchoArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n.min(MAX);
    let mut gate = AgentGate::<Exchange>::open(&a.prefix, RUN, a.id as u32)
        .context("opening the step gate")?
        .with_spin(a.gate.spin());
    gate.set_yield_poll(a.gate.echo_yield_poll());
    let x = gate.payload();
    let slot = x.cmds.get(a.id).context("--id beyond the gate")?;
    let mut copy: Vec<PoseEntry> = Vec::with_capacity(n);
    let mut last = None;
    let mut window = LoopWindow::default();
    loop {
        let token = gate.token();
        if let Some(k) = gate.published().filter(|&k| Some(k) != last) {
            let t_wake = monotonic_ns();
            window.step();
            // A consumer reads the poses; copying them out is the least it does.
            copy.clear();
            copy.extend(x.poses.iter().take(n).map(|p| PoseEntry {
                x: f64::from_bits(p[0].load(Relaxed)),
                y: f64::from_bits(p[1].load(Relaxed)),
                theta: f64::from_bits(p[2].load(Relaxed)),
            }));
            let v = copy.first().map_or(0.0, |p| p.x);
            for (w, val) in slot.iter().zip([k, v.to_bits(), 0, t_wake, monotonic_ns()]) {
                w.store(val, Relaxed);
            }
            gate.arrive(k).context("arriving")?;
            last = Some(k);
            if k + 1 >= a.total_steps {
                return a.write_stats(&mut window);
            }
            continue;
        }
        match gate
            .wait(token, a.timeout())
            .context("waiting for a step")?
        {
            Wait::Ready | Wait::Late(_) | Wait::Interrupted => {}
            Wait::TimedOut => bail!(
                "no step from the driver for {:.0} s (last {last:?})",
                a.timeout().as_secs_f64()
            ),
        }
    }
}
