//! Reproduction of an iceoryx2 0.10 behaviour the fleet works around
//! (docs/iceoryx2-notes.md, "The entry of a SIGKILLed writer stays taken"): a blackboard
//! writer's entry handle takes the entry's producer flag in shared memory, and only the
//! handle's drop releases it. After the writer's process is SIGKILLed and its node cleaned, a
//! new writer can be created but cannot take the entry (`HandleAlreadyExists`) for as long as
//! the service lives; a service created anew (after its last holder dropped it) can be
//! written again. If an iceoryx2 upgrade frees the entry on cleanup, the first assertion
//! fails and `PlantBoards::renew_if_left` can go.

use iceoryx2::port::writer::EntryHandleMutError;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// Set in the child's environment: the iceoryx2 prefix to use.
const CHILD_ENV: &str = "FORMATION_BOARD_WRITER_CHILD";
const SERVICE: &str = "repro/board";

fn node(prefix: &str) -> Node<ipc::Service> {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).expect("prefix");
    NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .expect("node")
}

/// The child process, killed when the test ends however it ends (it would sleep for 60 s).
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, u32>;

fn create(node: &Node<ipc::Service>) -> Board {
    node.service_builder(&ServiceName::new(SERVICE).expect("name"))
        .blackboard_creator::<u32>()
        .add::<u64>(0, 0)
        .create()
        .expect("board created")
}

/// The child: takes the writer and the entry, writes 7, and waits to be killed.
#[test]
#[ignore = "the child process of a_sigkilled_writers_entry_stays_taken_until_the_board_is_renewed"]
fn board_writer_child() {
    let Ok(prefix) = std::env::var(CHILD_ENV) else {
        return;
    };
    let node = node(&prefix);
    let board = node
        .service_builder(&ServiceName::new(SERVICE).expect("name"))
        .blackboard_opener::<u32>()
        .open()
        .expect("the child opens the board");
    let writer = board.writer_builder().create().expect("the child's writer");
    let entry = writer.entry::<u64>(&0).expect("the child's entry");
    entry.update_with_copy(7);
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
fn a_sigkilled_writers_entry_stays_taken_until_the_board_is_renewed() {
    let prefix = format!("fmbw{}_", std::process::id());
    let parent = node(&prefix);
    let board = create(&parent);
    let reader = board.reader_builder().create().expect("reader");
    let value = reader.entry::<u64>(&0).expect("reader entry");
    let mut child = Child(
        std::process::Command::new(std::env::current_exe().expect("test binary"))
            .args([
                "--exact",
                "iceoryx2_board_writer::board_writer_child",
                "--ignored",
            ])
            .env(CHILD_ENV, &prefix)
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("child spawned"),
    );
    let end = Instant::now() + Duration::from_secs(30);
    while *value.get() != 7 {
        assert!(Instant::now() < end, "the child never wrote the board");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.0.kill().expect("SIGKILL");
    child.0.wait().expect("child reaped");
    // The child's node is dead; cleaning it removes its writer port from the board.
    let cleaned = formation::ipc::cleanup_dead_nodes(&parent);
    assert_eq!(cleaned.removed, 1, "the dead child's node is cleaned");
    assert_eq!(board.dynamic_config().number_of_writers(), 0);
    let writer = board
        .writer_builder()
        .create()
        .expect("a new writer after the cleanup");
    let entry = writer.entry::<u64>(&0);
    assert!(
        matches!(entry, Err(EntryHandleMutError::HandleAlreadyExists)),
        "iceoryx2 frees a SIGKILLed writer's entry now: {:?}",
        entry.as_ref().err()
    );
    // The workaround: the last holder drops the board, which removes it, and creates it anew.
    drop(writer);
    drop(value);
    drop(reader);
    drop(board);
    let board = create(&parent);
    let writer = board
        .writer_builder()
        .create()
        .expect("writer of the new board");
    let entry = writer
        .entry::<u64>(&0)
        .expect("the new board's entry is free");
    entry.update_with_copy(9);
    let reader = board.reader_builder().create().expect("reader");
    assert_eq!(*reader.entry::<u64>(&0).expect("entry").get(), 9);
    drop((entry, writer, reader, board, parent));
    // The child's node was cleaned above; every other node of the prefix is dropped.
    super::ipc_roundtrip::assert_clean(&prefix);
}
