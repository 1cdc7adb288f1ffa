//! The step gate's wake-ups with the data on iceoryx2 blackboards instead of pub-sub samples:
//! how much of the gap between the "iox2-gate" row and the futex limit is the samples' queues
//! (loan, send, receive, release) rather than iceoryx2's shared memory itself.
//!
//! The driver writes the poses into one blackboard (key i: robot i, key n: the header with
//! the step k), each echo writes its command into a blackboard of its own (a blackboard has
//! one writer). The step gate orders the two sides: the driver writes step k's poses before
//! it releases k and reads the commands after the last echo arrived, so every read sees one
//! step's values, and a value's own step number shows that it is that step's.
//!
//! `--board poses` or `--board commands` moves only that half on blackboards and the other in
//! the `iox2-gate` loop's samples: which of the two paths costs what. `--poses-block` puts the
//! header and every robot in one entry (key n + 1): one read per echo instead of n + 1.

use anyhow::{anyhow, bail, Context};
use formation::ipc::{AgentGate, PlantGate, Wait};
use formation::msg::{monotonic_ns, CommandMsg, PoseStateEntry, PosesHeader};
use formation::stats::LoopWindow;
use iceoryx2::port::reader::EntryHandle;
use iceoryx2::port::writer::EntryHandleMut;
use iceoryx2::prelude::*;
use iceoryx2::service::ipc;

use crate::baseline::{BoardData, DriverArgs, EchoArgs, Ticker};

type S = ipc::Service;
type Board = iceoryx2::service::port_factory::blackboard::PortFactory<S, u64>;

/// Run name of the step gate under the config's prefix (not the iox loop's: both may run).
const GATE_RUN: &str = "bench-board";

/// Robots one [`PosesBlock`] holds: the fleet's largest size.
const BLOCK_MAX: usize = formation::ipc::MAX_FLEET as usize;

/// A step's poses in one blackboard entry: the header, then robots 0..header.n.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("formation_bench::PosesBlock")]
#[repr(C)]
struct PosesBlock {
    header: PosesHeader,
    poses: [PoseStateEntry; BLOCK_MAX],
}

impl PosesBlock {
    /// No step yet (`header.n` is 0).
    fn empty() -> Self {
        Self {
            header: PosesHeader::default(),
            poses: [PoseStateEntry::default(); BLOCK_MAX],
        }
    }
}

fn service_name(s: &str) -> anyhow::Result<ServiceName> {
    ServiceName::new(s).map_err(|e| anyhow!("service name {s}: {e:?}"))
}

fn poses_name() -> &'static str {
    "bench/board/poses"
}

fn command_name(id: usize) -> String {
    format!("bench/board/command/{id}")
}

/// The "plant" side: creates every board, so that the echoes only open them.
pub fn driver(a: &DriverArgs, data: BoardData) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let block = a.gate.poses_in_one_entry();
    if block && n > BLOCK_MAX {
        bail!("--poses-block holds at most {BLOCK_MAX} robots, not {n}");
    }
    // The sample services of the half that stays in samples (both are opened: unused ones
    // cost nothing per step).
    let sv = crate::iox::open(&a.prefix, n, "board-driver")?;
    let node = &sv.node;
    let mut creator = node
        .service_builder(&service_name(poses_name())?)
        .blackboard_creator::<u64>()
        .max_readers(n)
        .max_nodes(n + 1);
    for i in 0..n as u64 {
        creator = creator.add_with_default::<PoseStateEntry>(i);
    }
    let poses_board: Board = creator
        .add_with_default::<PosesHeader>(n as u64)
        .add::<PosesBlock>(n as u64 + 1, PosesBlock::empty())
        .create()
        .context("creating the poses blackboard")?;
    let writer = poses_board
        .writer_builder()
        .create()
        .context("poses writer")?;
    let pose_entries: Vec<EntryHandleMut<S, u64, PoseStateEntry>> = (0..n as u64)
        .map(|i| writer.entry::<PoseStateEntry>(&i))
        .collect::<Result<_, _>>()
        .context("poses entries")?;
    let header = writer
        .entry::<PosesHeader>(&(n as u64))
        .context("poses header entry")?;
    let block_entry = writer
        .entry::<PosesBlock>(&(n as u64 + 1))
        .context("poses block entry")?;
    let (publisher, sub) = sv.driver_ports(n)?;
    let mut command_boards = Vec::with_capacity(n);
    let mut commands: Vec<EntryHandle<S, u64, CommandMsg>> = Vec::with_capacity(n);
    for i in 0..n {
        let board: Board = node
            .service_builder(&service_name(&command_name(i))?)
            .blackboard_creator::<u64>()
            .max_readers(1)
            .max_nodes(2)
            .add::<CommandMsg>(
                0,
                CommandMsg {
                    k: u64::MAX,
                    ..CommandMsg::default()
                },
            )
            .create()
            .with_context(|| format!("creating command blackboard {i}"))?;
        let reader = board
            .reader_builder()
            .create()
            .with_context(|| format!("command reader {i}"))?;
        commands.push(
            reader
                .entry::<CommandMsg>(&0)
                .with_context(|| format!("command entry {i}"))?,
        );
        command_boards.push((board, reader));
    }
    let mut gate = PlantGate::<()>::create(&a.prefix, GATE_RUN, n as u32)
        .context("creating the step gate")?
        .with_spin(a.gate.spin());
    gate.set_yield_poll(a.gate.driver_yield_poll());
    // Each echo opens its poses port first and its command port last: once all command ports
    // exist, every echo reads the poses.
    let end = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let connected = || {
        if data.commands() {
            command_boards
                .iter()
                .all(|(b, _)| b.dynamic_config().number_of_writers() == 1)
        } else {
            sv.cmds.dynamic_config().number_of_publishers() >= n
        }
    };
    while !connected() {
        if std::time::Instant::now() >= end {
            bail!("the {n} echoes did not open their ports within 60 s");
        }
        node.wait(std::time::Duration::from_millis(2))
            .map_err(|e| anyhow!("interrupted: {e:?}"))?;
    }

    let poses = crate::iox::pose_states(n);
    let mut stats = crate::baseline::DriverStats::new(n, a);
    let mut ticker = Ticker::new(a.rate_hz);
    let mut cmd_rx = Vec::with_capacity(n);
    let mut seen = vec![false; n];
    let mut out_block = PosesBlock::empty();
    for k in 0..a.warmup + a.steps {
        stats.begin(k);
        let tick = ticker.wait(&mut stats);
        gate.arm(k, 0..n as u32).context("arming the fan-in")?;
        let t_pub = if data.poses() {
            let t_pub = monotonic_ns();
            let head = crate::iox::poses_header(k, n, t_pub);
            if block {
                out_block.header = head;
                out_block.poses[..n].copy_from_slice(&poses);
                block_entry.update_with_copy(out_block);
            } else {
                for (e, p) in pose_entries.iter().zip(&poses) {
                    e.update_with_copy(*p);
                }
                header.update_with_copy(head);
            }
            t_pub
        } else {
            crate::iox::send_poses(&publisher, k, &poses)?
        };
        crate::iox::release_and_wait(&gate, k, a.timeout(), &mut stats.wakeups)?;
        cmd_rx.clear();
        let mut last = t_pub;
        // Every echo wrote its command before it arrived.
        if data.commands() {
            for (i, e) in commands.iter().enumerate() {
                let c = *e.get();
                if c.k != k {
                    bail!(
                        "step {k}: echo {i} arrived, but its board holds step {}",
                        c.k
                    );
                }
                let rx = monotonic_ns();
                last = last.max(rx);
                cmd_rx.push((c, rx));
            }
        } else {
            seen.iter_mut().for_each(|s| *s = false);
            let got = crate::iox::take_commands(&sub, k, &mut seen, &mut cmd_rx, &mut last)?;
            if got < n {
                bail!("step {k}: all {n} echoes arrived, but only {got} commands came");
            }
        }
        if k >= a.warmup {
            stats.record(t_pub, last, tick, &cmd_rx);
        }
    }
    stats.write(a)
}

/// Where an echo's command goes.
// One value per process, never moved in a loop: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum CommandOut {
    /// Its own board; the writer port is held for as long as the entry is used.
    Board {
        _writer: iceoryx2::port::writer::Writer<S, u64>,
        entry: EntryHandleMut<S, u64, CommandMsg>,
    },
    /// The commands service, as in the iox2-gate loop.
    Sample(iceoryx2::port::publisher::Publisher<S, CommandMsg, ()>),
}

/// One "agent": answers each step's poses with one command, no law.
pub fn echo(a: &EchoArgs, data: BoardData) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let sv = crate::iox::open(&a.prefix, n, &format!("board-echo-{}", a.id))?;
    let node = &sv.node;
    let mut gate = AgentGate::<()>::open(&a.prefix, GATE_RUN, a.id as u32)
        .context("opening the step gate")?
        .with_spin(a.gate.spin());
    gate.set_yield_poll(a.gate.echo_yield_poll());
    // The driver creates the boards; it may not have yet.
    let end = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let open = |name: &str, readers: usize, nodes: usize| -> anyhow::Result<Board> {
        loop {
            match node
                .service_builder(&service_name(name)?)
                .blackboard_opener::<u64>()
                .max_readers(readers)
                .max_nodes(nodes)
                .open()
            {
                Ok(b) => return Ok(b),
                Err(e) if std::time::Instant::now() >= end => {
                    bail!("opening blackboard {name}: {e:?}")
                }
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
            }
        }
    };
    // The poses side first, the command side last (the driver waits for the command ports).
    let poses_board = open(poses_name(), n, n + 1)?;
    let reader = poses_board
        .reader_builder()
        .create()
        .context("poses reader")?;
    let pose_entries: Vec<EntryHandle<S, u64, PoseStateEntry>> = (0..n as u64)
        .map(|i| reader.entry::<PoseStateEntry>(&i))
        .collect::<Result<_, _>>()
        .context("poses entries")?;
    let header = reader
        .entry::<PosesHeader>(&(n as u64))
        .context("poses header entry")?;
    let block = a.gate.poses_in_one_entry();
    let block_entry = reader
        .entry::<PosesBlock>(&(n as u64 + 1))
        .context("poses block entry")?;
    let sub = if data.poses() {
        None
    } else {
        Some(sv.echo_subscriber()?)
    };
    let command_board = open(&command_name(a.id), 1, 2)?;
    let out = if data.commands() {
        let writer = command_board
            .writer_builder()
            .create()
            .context("command writer")?;
        let entry = writer.entry::<CommandMsg>(&0).context("command entry")?;
        CommandOut::Board {
            _writer: writer,
            entry,
        }
    } else {
        CommandOut::Sample(sv.echo_publisher()?)
    };
    let mut copy: Vec<PoseStateEntry> = Vec::with_capacity(n);
    let mut last_k = None;
    let total = a.total_steps;
    let mut window = LoopWindow::default();
    loop {
        let (k, t_wake) = loop {
            // The token before the check: a release after it ends the wait at once.
            let token = gate.token();
            // A header of this fleet's size and a step this echo has not answered yet.
            let newer = |h: &PosesHeader| h.n as usize == n && last_k.is_none_or(|l| h.k > l);
            if let Some(sub) = &sub {
                if let Some(v) = crate::iox::newest_poses(sub, last_k, &mut copy)? {
                    break v;
                }
            } else if block {
                let b = *block_entry.get();
                let h = b.header;
                if newer(&h) {
                    copy.clear();
                    copy.extend_from_slice(&b.poses[..n]);
                    break (h.k, monotonic_ns());
                }
            } else {
                let h = *header.get();
                if newer(&h) {
                    copy.clear();
                    copy.extend(pose_entries.iter().map(|e| *e.get()));
                    break (h.k, monotonic_ns());
                }
            }
            if gate
                .wait(token, a.timeout())
                .context("waiting for a step")?
                == Wait::TimedOut
            {
                bail!(
                    "no step in the poses for {:.0} s",
                    a.timeout().as_secs_f64()
                );
            }
        };
        window.step();
        last_k = Some(k);
        let cmd = crate::iox::echo_command(k, a.id, &copy, t_wake);
        match &out {
            CommandOut::Board { entry, .. } => entry.update_with_copy(cmd),
            CommandOut::Sample(p) => {
                p.send_copy(cmd).context("sending a command")?;
            }
        }
        gate.arrive(k).context("arriving")?;
        if k + 1 >= total {
            return a.write_stats(&mut window);
        }
    }
}
