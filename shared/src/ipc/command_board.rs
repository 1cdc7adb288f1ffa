//! Each robot's command on an iceoryx2 blackboard of its own (`formation/{run}/commands.board/{id}`),
//! read by a plant on the same host instead of the `commands` sample.
//!
//! A sample costs a loan, a push into the plant's queue and the plant's receive and hand-back,
//! and iceoryx2 0.10's `receive()` walks every publisher's connection from the first, so the
//! plant's drain of n commands is O(n²). A board entry is one copy in and one copy out of a
//! seqlock cell (formation-bench, `iox2-board` with `--board-data commands`: 0.66 × the loop
//! CPU of the sample loop at n = 16 and 64; docs/benchmarks.md).
//!
//! - The plant creates the boards (or opens one that exists) and holds a reader of each.
//! - Agent i opens its board and takes its only writer (a blackboard has exactly one). It
//!   writes each command there before it arrives on the step gate, and publishes the
//!   `commands` sample only while someone besides the plant subscribes (a client, the
//!   bridge) or its board has no reader: the message contract stays whole for outside readers.
//! - The plant takes a board's command only if its step is the open one, it was not judged
//!   before, its contents pass the checks samples pass, and its writer belongs to a live node
//!   named `{run}/agent-{id}`. The writer's node is looked up before time starts
//!   ([`PlantBoards::prime`]) or when the board is first read. After any step the robot did
//!   not answer from its board the writers are listed again (a writer is replaced only after
//!   the old one is gone, and a gone writer misses a step), and a new writer port's node is
//!   looked up; between, one atomic read checks that the board still has one writer.
//! - Anything that fails (no board, a taken writer, another value type) leaves that robot on
//!   samples, as before the boards.
//! - A board whose writer left while its robot misses steps is created anew
//!   ([`PlantBoards::renew_if_left`]): iceoryx2 0.10 never frees the entry of a SIGKILLed
//!   writer (docs/iceoryx2-notes.md).

use super::directory::{self, Life};
use super::{iox_service_name, FleetSpec, Service};
use crate::msg::CommandMsg;
use iceoryx2::identifiers::UniqueWriterId;
use iceoryx2::node::Node;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::{CallbackProgression, PortFactory};
use iceoryx2::service::builder::blackboard::BlackboardCreateError;

type BoardFactory = iceoryx2::service::port_factory::blackboard::PortFactory<Service, u32>;

/// The one key of a command board.
const KEY: u32 = 0;

/// Readers a board admits: the plant and one spare (a diagnostic tool).
const MAX_READERS: usize = 2;

/// Nodes a board admits: the plant, the agent, a spare reader and a restarted agent whose dead
/// predecessor is not cleaned yet.
const MAX_NODES: usize = 4;

/// What the boards of run `run` are called together (their names' common stem; the plant
/// counts refused board values under it).
pub fn boards_name(run: &str) -> String {
    format!("formation/{run}/commands.board")
}

/// Name of agent `agent_id`'s command board in run `run`.
pub fn board_name(run: &str, agent_id: u32) -> String {
    format!("{}/{agent_id}", boards_name(run))
}

/// The value a board holds before its agent writes: no step, no robot.
fn nothing() -> CommandMsg {
    CommandMsg {
        k: u64::MAX,
        agent_id: u32::MAX,
        ..CommandMsg::default()
    }
}

/// Agent i's side: its board's writer.
pub(crate) struct AgentBoard {
    // Fields drop in declaration order: the entry before its writer, the writer before the
    // service.
    entry: EntryHandleMut<Service, u32, CommandMsg>,
    _writer: Writer<Service, u32>,
    service: BoardFactory,
}

impl AgentBoard {
    /// Opens agent `agent_id`'s board and takes its writer, or says at debug level why not
    /// (no local plant created it yet, another process holds the writer, another value type).
    pub(crate) fn open(node: &Node<Service>, spec: &FleetSpec, agent_id: u32) -> Option<Self> {
        let name = board_name(&spec.run, agent_id);
        let service = node
            .service_builder(&iox_service_name(&name).ok()?)
            .blackboard_opener::<u32>()
            .max_readers(MAX_READERS)
            .max_nodes(MAX_NODES)
            .open()
            .map_err(|e| tracing::debug!("command board {name:?} not opened: {e:?}"))
            .ok()?;
        let writer = service
            .writer_builder()
            .create()
            .map_err(|e| {
                tracing::warn!(
                    "command board {name:?}: no writer ({e:?}); this agent's commands go in samples"
                )
            })
            .ok()?;
        let entry = writer
            .entry::<CommandMsg>(&KEY)
            .map_err(|e| {
                tracing::warn!("command board {name:?}: no command entry ({e:?}); samples instead")
            })
            .ok()?;
        tracing::debug!("agent {agent_id}: commands on board {name:?}");
        Some(Self {
            entry,
            _writer: writer,
            service,
        })
    }

    /// Whether a reader (the plant's) holds the board: without one the commands must go in
    /// samples.
    pub(crate) fn is_read(&self) -> bool {
        self.service.dynamic_config().number_of_readers() > 0
    }

    pub(crate) fn write(&self, cmd: CommandMsg) {
        self.entry.update_with_copy(cmd);
    }
}

/// One board as the plant holds it.
struct PlantBoard {
    // The entry before its reader, the reader before the service.
    entry: EntryHandle<Service, u32, CommandMsg>,
    _reader: Reader<Service, u32>,
    service: BoardFactory,
    /// The writer last found to be the robot's controller (`None` while the board's writer is
    /// not).
    writer: Option<UniqueWriterId>,
    /// The last step whose command was taken.
    last_taken: Option<u64>,
    /// The last step whose value was judged (taken or refused), so a value is judged once.
    judged: Option<u64>,
    /// The last two commands taken, newest first: a `commands` sample equal to one is its copy
    /// for other readers. Two, because the agent sends step k's sample after writing k on the
    /// board and before writing k + 1, so a plant that took k from the board before the sample
    /// arrived meets the sample at the latest after taking k + 1.
    taken: [Option<CommandMsg>; 2],
}

/// The plant's side: a reader of every robot's board (`None` where none could be set up).
pub(crate) struct PlantBoards {
    boards: Vec<Option<PlantBoard>>,
    /// Commands taken from boards.
    taken: u64,
}

impl PlantBoards {
    /// Creates (or opens) the boards of robots 0..n; a board that cannot be set up is logged
    /// and that robot stays on samples.
    pub(crate) fn create(node: &Node<Service>, spec: &FleetSpec) -> Self {
        let boards = (0..spec.n)
            .map(|i| {
                let name = board_name(&spec.run, i);
                PlantBoard::create(node, &name)
                    .map_err(|e| {
                        tracing::warn!(
                            "command board {name:?}: {e}; robot {}'s commands go in samples",
                            i + 1
                        )
                    })
                    .ok()
            })
            .collect();
        Self { boards, taken: 0 }
    }

    /// Commands taken from boards so far.
    pub(crate) fn taken(&self) -> u64 {
        self.taken
    }

    /// Looks up the writer of every board that has one, before time starts, so that the first
    /// read of each finds it known (see [`Self::writer_check`]). A board whose writer is not its
    /// robot's controller is left unknown and judged at its first read.
    pub(crate) fn prime(&mut self, me: &Node<Service>, run: &str) {
        for (i, b) in self.boards.iter_mut().enumerate() {
            let Some(b) = b else { continue };
            if b.writer.is_none() && b.service.dynamic_config().number_of_writers() == 1 {
                if let Err(why) = b.controller(i, 0, me, run) {
                    tracing::debug!("robot {}'s board before step 0: {why}", i + 1);
                }
            }
        }
    }

    /// Robot `i`'s value for step `k` if its board holds that step and the value was not
    /// read before (a value is judged once). Its writer is [`Self::writer_check`]ed apart.
    pub(crate) fn read(&mut self, i: usize, k: u64) -> Option<CommandMsg> {
        let b = self.boards.get_mut(i)?.as_mut()?;
        let cmd = *b.entry.get();
        if cmd.k != k || b.judged == Some(k) {
            return None;
        }
        b.judged = Some(k);
        Some(cmd)
    }

    /// Whether robot `i`'s board holds a value for step `k` that was not judged yet (a refused
    /// value was judged).
    pub(crate) fn unread(&self, i: usize, k: u64) -> bool {
        self.boards
            .get(i)
            .and_then(Option::as_ref)
            .is_some_and(|b| b.judged != Some(k) && b.entry.get().k == k)
    }

    /// Whether robot `i`'s board was written for step `k` by the robot's controller, or who
    /// wrote it instead.
    pub(crate) fn writer_check(
        &mut self,
        i: usize,
        k: u64,
        me: &Node<Service>,
        run: &str,
    ) -> Result<(), String> {
        match self.boards.get_mut(i).and_then(Option::as_mut) {
            Some(b) => b.controller(i, k, me, run),
            None => Err("no board".to_owned()),
        }
    }

    /// Creates robot `i`'s board anew if a writer used it and none holds it now. iceoryx2 0.10
    /// releases an entry's write handle only when the handle is dropped: the entry of a
    /// writer that was SIGKILLed stays taken after its node is cleaned, so a restarted agent
    /// could take the writer but never write. With the plant its last holder, dropping the
    /// board removes it.
    pub(crate) fn renew_if_left(&mut self, i: usize, node: &Node<Service>, spec: &FleetSpec) {
        let Some(Some(b)) = self.boards.get(i) else {
            return;
        };
        if b.last_taken.is_none() || b.service.dynamic_config().number_of_writers() != 0 {
            return;
        }
        self.boards[i] = None;
        let name = board_name(&spec.run, i as u32);
        self.boards[i] = match PlantBoard::create(node, &name) {
            Ok(b) => {
                tracing::info!(
                    "robot {}'s command board {name:?} renewed: its writer left",
                    i + 1
                );
                Some(b)
            }
            Err(e) => {
                tracing::warn!(
                    "command board {name:?}: {e}; robot {}'s commands go in samples",
                    i + 1
                );
                None
            }
        };
    }

    /// Records that robot `i`'s command `cmd` was taken from its board.
    pub(crate) fn took(&mut self, i: usize, cmd: CommandMsg) {
        if let Some(b) = self.boards.get_mut(i).and_then(Option::as_mut) {
            b.last_taken = Some(cmd.k);
            b.taken = [Some(cmd), b.taken[0]];
            self.taken += 1;
        }
    }

    /// Whether `cmd`, a `commands` sample, is the copy of the command taken from robot `i`'s
    /// board (published because someone else reads the commands too).
    pub(crate) fn is_copy(&self, i: usize, cmd: &CommandMsg) -> bool {
        self.boards
            .get(i)
            .and_then(Option::as_ref)
            .is_some_and(|b| b.taken.contains(&Some(*cmd)))
    }
}

impl PlantBoard {
    fn create(node: &Node<Service>, name: &str) -> Result<Self, String> {
        let service_name = iox_service_name(name).map_err(|e| e.to_string())?;
        let created = node
            .service_builder(&service_name)
            .blackboard_creator::<u32>()
            .max_readers(MAX_READERS)
            .max_nodes(MAX_NODES)
            .add::<CommandMsg>(KEY, nothing())
            .create();
        let service = match created {
            Ok(s) => s,
            // Held open by a live agent of this run (a plant restarted under it): join it.
            // Its entry's type is checked below, its writer at every first read.
            Err(BlackboardCreateError::AlreadyExists) => node
                .service_builder(&service_name)
                .blackboard_opener::<u32>()
                .max_readers(MAX_READERS)
                .max_nodes(MAX_NODES)
                .open()
                .map_err(|e| format!("exists but cannot be opened ({e:?})"))?,
            Err(e) => return Err(format!("cannot be created ({e:?})")),
        };
        let reader = service
            .reader_builder()
            .create()
            .map_err(|e| format!("no reader ({e:?})"))?;
        let entry = reader
            .entry::<CommandMsg>(&KEY)
            .map_err(|e| format!("no command entry ({e:?})"))?;
        Ok(Self {
            entry,
            _reader: reader,
            service,
            writer: None,
            last_taken: None,
            judged: None,
            taken: [None; 2],
        })
    }

    /// Whether the board's writer is robot `i`'s controller for step `k` (see the module
    /// documentation), or why not.
    fn controller(
        &mut self,
        i: usize,
        k: u64,
        me: &Node<Service>,
        run: &str,
    ) -> Result<(), String> {
        let config = self.service.dynamic_config();
        let answered_last = self.last_taken.and_then(|l| l.checked_add(1)) == Some(k);
        // No writer now: the one that answered the last step wrote this step and left (an
        // agent's last command).
        if self.writer.is_some() && answered_last && config.number_of_writers() <= 1 {
            return Ok(());
        }
        let mut writers = Vec::with_capacity(1);
        config.list_writers(|w| {
            writers.push((w.writer_id, w.node_id));
            CallbackProgression::Continue
        });
        let [(writer, node)] = writers[..] else {
            self.writer = None;
            return Err(match writers.len() {
                0 => "a writer that has left the board".to_owned(),
                w => format!("{w} writers on the board"),
            });
        };
        // The port found to be the controller's before: its node was looked up then. The
        // look-up reads the node directory (about 340 allocations and the file reads with
        // them at n = 64), on the loop, after every step the robot missed.
        if self.writer == Some(writer) {
            return Ok(());
        }
        let name = directory::details_of::<Service>(me.config(), node.value()).map(|d| d.name);
        let alive = directory::life_of::<Service>(me.config(), node.value()) == Life::Alive;
        let role = format!("{run}/agent-{i}");
        if alive && name.as_deref() == Some(role.as_str()) {
            if self.writer != Some(writer) {
                tracing::info!(
                    "step {k}: robot {}'s commands come from its board, writer {writer} of node {node} {role:?}",
                    i + 1
                );
            }
            self.writer = Some(writer);
            return Ok(());
        }
        self.writer = None;
        let pid = node.pid::<Service>().ok().map(|p| p.value());
        Err(format!(
            "writer {writer} of node {node} {}{}{}",
            name.map_or("(not in the node directory)".to_owned(), |n| format!(
                "{n:?}"
            )),
            pid.map_or(String::new(), |p| format!(", pid {p}")),
            if alive { "" } else { ", not alive" }
        ))
    }
}
