//! The fleet's ordered stop: the plant ends time, says so, and only then do the agents and the
//! recorders leave; and what a prefix leaves behind once its last process is gone.
//!
//! On SIGINT or SIGTERM (a terminal's Ctrl-C reaches every process of the group, launch.sh
//! forwards SIGTERM to each) the plant finishes with the step it is in, notifies
//! [`END_OF_RUN_EVENT`] on `poses.event` and `telemetry.event`, prints its end report and then
//! waits (at most [`END_LINGER`]) for the recorders to take the last records and leave: a
//! subscriber reads a sample only while its publisher lives. An agent or a recorder that is
//! asked to stop itself keeps serving until that event comes, for [`STOP_GRACE`] at most, so
//! the plant never counts the agents of a stopping fleet as deadline misses. A second signal
//! makes any of them leave at once.
//!
//! Two properties of iceoryx2 0.10's signal handling make this module necessary (read in
//! `iceoryx2-bb-posix-0.10.0/src/signal.rs`): its SIGINT/SIGTERM handlers are installed only when
//! its signal flag is first used (the first `Node::wait`), so an agent, which never called it,
//! died of the default action of SIGTERM and left its node's files; and the flag is cleared
//! when read, and read only by `Node::wait`, so a signal that landed outside a blocking call
//! was seen only at the plant's next early tick, which a plant whose agents are gone never has.

use super::directory::{self, Life};
use super::{config, IpcError, Service};
use iceoryx2::prelude::EventId;
use iceoryx2_bb_posix::signal::SignalHandler;
use std::path::PathBuf;
use std::time::Duration;

/// Event id of the plant's "the run is over" notification, after its last telemetry sample;
/// 0 is a data wake-up, 1 a new notifier (see docs/messages.md).
pub const END_OF_RUN_EVENT: usize = 2;

/// How long an agent or recorder asked to stop keeps serving while it waits for the plant's
/// end of run; longer than any control period, so a plant that got the same signal is done
/// well before.
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// How long the plant, after announcing the end, waits for its telemetry subscribers to leave.
pub const END_LINGER: Duration = Duration::from_secs(3);

/// The end-of-run event id.
pub fn end_of_run() -> EventId {
    EventId::new(END_OF_RUN_EVENT)
}

/// Whether an event id seen by a listener is the plant's end of run.
pub fn is_end_of_run(id: EventId) -> bool {
    id.as_value() == END_OF_RUN_EVENT
}

/// Installs iceoryx2's SIGINT and SIGTERM handlers now (it would only at the first
/// `Node::wait`), so that every fleet process turns a termination request into an orderly
/// exit. Also replaces an inherited "ignore SIGINT" (children of a shell's `&`): a fleet
/// process started in a terminal stops on the terminal's Ctrl-C like the rest of its group.
pub fn arm() {
    // Nothing can be pending before the handlers exist: a signal would have killed us.
    let _ = SignalHandler::termination_requested();
}

/// Whether SIGINT or SIGTERM arrived since the last look (iceoryx2 keeps one flag and clears it
/// when read; `Node::wait` and the interrupted waits read the same flag).
pub fn take_request() -> bool {
    SignalHandler::termination_requested()
}

/// Files in `/dev/shm` that iceoryx2 keeps per prefix rather than per node: the 16-byte
/// global management segment (`<prefix><hash>_node.<version>.global_mgmt`), a counter each
/// new node increments for its id. Matched exactly, so that prefix `fm` never names `fmx`'s.
fn global_mgmt_files(prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| {
            let name = e.file_name();
            let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(prefix)) else {
                return false;
            };
            rest.len() > 40
                && rest.as_bytes()[..40].iter().all(u8::is_ascii_hexdigit)
                && rest[40..].starts_with("_node.")
                && rest.ends_with(".global_mgmt")
        })
        .map(|e| e.path())
        .collect()
}

/// Makes the prefix's global management segment owner-only (iceoryx2 creates it 0666, where
/// any local user could reset the node counter). Called after each node creation; a segment
/// of another owner is left alone, and that failure only logged.
pub fn secure_prefix(prefix: &str) {
    use std::os::unix::fs::PermissionsExt;
    for f in global_mgmt_files(prefix) {
        let owner_only = std::fs::Permissions::from_mode(0o600);
        if let Err(e) = std::fs::set_permissions(&f, owner_only) {
            tracing::debug!("cannot make {} owner-only: {e}", f.display());
        }
    }
}

/// At a process's exit: removes the leftovers of the prefix's dead nodes (what iceoryx2 did
/// itself at every node's destruction; it is off, see [`config`]), then, once no node of the
/// prefix exists (none alive, none dead), the prefix's global management segment and its unused
/// step gates, so that a clean run leaves nothing behind. Call after the last port and node of
/// this process are dropped. A process of the prefix starting at the same moment may find the
/// segment gone and create it again, with its counter back at 0: node ids also carry the
/// process id and creation time, so they stay unique.
///
/// Looks at each node's monitor only (a few system calls per node, see
/// [`super::directory`]): a fleet of 64 leaving at once no longer lists every node's details.
pub fn release_prefix(prefix: &str) -> Result<(), IpcError> {
    let cfg = config(prefix)?;
    let lives = |cfg| -> Option<Vec<Life>> {
        let ids = directory::node_ids::<Service>(cfg).ok()?;
        Some(
            ids.into_iter()
                .map(|id| directory::life_of::<Service>(cfg, id))
                .filter(|l| *l != Life::Absent)
                .collect(),
        )
    };
    let Some(mut nodes) = lives(&cfg) else {
        return Ok(());
    };
    if nodes.contains(&Life::Dead) {
        // Without waiting: another leaving process may be cleaning the same node.
        super::node::remove_seen_dead::<Service>(&cfg, Duration::ZERO);
        nodes = lives(&cfg).unwrap_or_else(|| vec![Life::Unknown]);
    }
    if !nodes.is_empty() {
        return Ok(());
    }
    match super::wake::remove_unused_segments(prefix) {
        Ok(0) => {}
        Ok(n) => tracing::debug!("removed {n} unused step gate segment(s) of prefix {prefix}"),
        Err(e) => tracing::debug!("cannot remove the step gates of prefix {prefix}: {e}"),
    }
    for f in global_mgmt_files(prefix) {
        match std::fs::remove_file(&f) {
            Ok(()) => tracing::debug!("removed {}", f.display()),
            // Another process of the prefix left at the same time and removed it first.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => tracing::debug!("cannot remove {}: {e}", f.display()),
        }
    }
    Ok(())
}

/// Calls [`release_prefix`] when dropped: declare it before the ports (locals drop in reverse
/// order), so it runs after they and their node are gone, however the function returns.
#[derive(Debug)]
pub struct PrefixRelease(pub String);

impl Drop for PrefixRelease {
    fn drop(&mut self) {
        if let Err(e) = release_prefix(&self.0) {
            tracing::debug!("{e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_end_of_run_id_is_neither_a_data_wake_up_nor_a_new_notifier() {
        assert!(is_end_of_run(end_of_run()));
        assert!(!is_end_of_run(EventId::new(0)));
        assert!(!is_end_of_run(EventId::new(
            super::super::ports::NOTIFIER_CREATED_EVENT
        )));
    }

    #[test]
    fn the_last_node_of_a_prefix_takes_the_global_segment_with_it_and_it_is_owner_only() {
        use std::os::unix::fs::PermissionsExt;
        let prefix = format!("fmshut{}_", std::process::id());
        let spec = super::super::FleetSpec {
            prefix: prefix.clone(),
            run: "shut".into(),
            n: 1,
            scenario_hash: 1,
        };
        let node = super::super::create_node::<Service>(&spec, "monitor").expect("node");
        let files = global_mgmt_files(&prefix);
        assert_eq!(files.len(), 1, "{files:?}");
        let mode = std::fs::metadata(&files[0])
            .expect("stat")
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "{mode:o}");
        // Not while a node lives.
        release_prefix(&prefix).expect("release");
        assert_eq!(global_mgmt_files(&prefix).len(), 1);
        drop(node);
        release_prefix(&prefix).expect("release");
        assert!(global_mgmt_files(&prefix).is_empty());
    }
}
