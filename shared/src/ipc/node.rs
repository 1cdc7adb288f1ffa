//! The iceoryx2 node of each role: creating it (one live process per exclusive role), listing
//! the live and dead roles of a run, and removing what dead nodes left behind.

use super::directory::{self, Life};
use super::{
    boxed, config, describe_role, init_iceoryx2_logging, node_name, shutdown, FleetSpec, IpcError,
    Service,
};
use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::prelude::{NodeBuilder, NodeName};
use std::time::Duration;

/// Result of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadNodeCleanup {
    /// Dead nodes whose stale resources were removed.
    pub removed: u64,
    /// Dead nodes that could not be removed (permissions, or another cleaner timed out).
    pub failed: u64,
}

/// Removes the shared-memory and socket leftovers of crashed processes of this prefix.
///
/// Without it a crashed agent keeps occupying a publisher slot (and its node file) until
/// someone cleans up; a restarted fleet could then exceed `max_publishers`. Every fleet process
/// calls it when its node is created ([`create_node`]; iceoryx2's own cleanups are off, see
/// [`config`](super::config)), so the run begins from a clean slate.
/// Looks for dead nodes at a few system calls per node (see [`super::directory`]); only when
/// it finds one does it run iceoryx2's cleanup, which lists the whole directory.
pub fn cleanup_dead_nodes<S: iceoryx2::service::Service>(node: &Node<S>) -> DeadNodeCleanup {
    logged(remove_dead::<S>(node.config(), Duration::from_secs(1)))
}

fn logged(result: DeadNodeCleanup) -> DeadNodeCleanup {
    if result.removed > 0 || result.failed > 0 {
        tracing::info!(
            removed = result.removed,
            failed = result.failed,
            "cleaned up dead iceoryx2 nodes"
        );
    }
    result
}

/// Removes the leftovers of the dead nodes of the prefix of `cfg`, if it has any; `timeout`
/// bounds the wait for another process cleaning the same node.
fn remove_dead<S: iceoryx2::service::Service>(cfg: &Config, timeout: Duration) -> DeadNodeCleanup {
    let any_dead = directory::node_ids::<S>(cfg)
        .map(|ids| {
            ids.into_iter()
                .any(|id| directory::life_of::<S>(cfg, id) == Life::Dead)
        })
        .unwrap_or(false);
    if !any_dead {
        return DeadNodeCleanup::default();
    }
    remove_seen_dead::<S>(cfg, timeout)
}

/// [`remove_dead`] for a caller whose own scan just saw a dead node: iceoryx2's cleanup alone.
pub(super) fn remove_seen_dead<S: iceoryx2::service::Service>(
    cfg: &Config,
    timeout: Duration,
) -> DeadNodeCleanup {
    let mut out = DeadNodeCleanup::default();
    let listed = Node::<S>::list(cfg, |state| {
        if let iceoryx2::node::NodeState::Dead(view) = state {
            match view.blocking_remove_stale_resources(timeout) {
                Ok(()) => out.removed += 1,
                Err(_) => out.failed += 1,
            }
        }
        iceoryx2::prelude::CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::debug!("cannot list the iceoryx2 nodes to remove the dead ones: {e:?}");
    }
    out
}

/// Whether a role may be held by only one live process per run: every role but the monitor's
/// (any number of recorders and watchers may attach).
fn is_exclusive(role: &str) -> bool {
    role != "monitor"
}

/// Live nodes among `nodes` (a [`directory::scan`] with the live nodes' details) named `name`,
/// other than `except`.
fn live_nodes_named(
    nodes: &[(u128, Life, Option<directory::Details>)],
    name: &str,
    except: &iceoryx2::identifiers::UniqueNodeId,
) -> usize {
    nodes
        .iter()
        .filter(|(id, life, details)| {
            *life == Life::Alive
                && *id != except.value()
                && details.as_ref().is_some_and(|d| d.name == name)
        })
        .count()
}

/// Creates the node of `role` in the run of `spec`, named by [`node_name`].
///
/// Node creation also removes the leftovers of dead nodes of the prefix
/// ([`cleanup_dead_nodes`]), which is what lets a restarted agent take the publisher slot of
/// its SIGKILLed predecessor.
///
/// An exclusive role (see [`is_exclusive`]) is refused with [`IpcError::RoleTaken`] when
/// another live node of the same name exists. The check runs after our node exists, so of
/// two processes racing for one role at least one is refused; rarely both, which is safe.
pub fn create_node<S: iceoryx2::service::Service>(
    spec: &FleetSpec,
    role: &str,
) -> Result<Node<S>, IpcError> {
    create_node_cleaned(spec, role).map(|(node, _)| node)
}

/// [`create_node`], and what its dead-node cleanup removed (the plant reports it at start).
pub fn create_node_cleaned<S: iceoryx2::service::Service>(
    spec: &FleetSpec,
    role: &str,
) -> Result<(Node<S>, DeadNodeCleanup), IpcError> {
    init_iceoryx2_logging();
    spec.validate()?;
    let cfg = config(&spec.prefix)?;
    let name = node_name(&spec.run, role);
    let node_err = |source| IpcError::Node {
        node: name.clone(),
        source,
    };
    let iox_name = NodeName::new(&name).map_err(|e| node_err(boxed(e)))?;
    let node = NodeBuilder::new()
        .name(&iox_name)
        .config(&cfg)
        .create::<S>()
        .map_err(|e| node_err(boxed(e)))?;
    shutdown::arm();
    shutdown::secure_prefix(&spec.prefix);
    // One look at the directory serves both the cleanup and the role check.
    let exclusive = is_exclusive(role);
    let nodes = match directory::scan::<S>(&cfg, |life| exclusive && life == Life::Alive) {
        Ok(nodes) => nodes,
        Err(e) if exclusive => return Err(node_err(boxed(e))),
        Err(e) => {
            tracing::debug!("cannot list the iceoryx2 nodes to remove the dead ones: {e:?}");
            Vec::new()
        }
    };
    let cleaned = if nodes.iter().any(|(_, life, _)| *life == Life::Dead) {
        logged(remove_seen_dead::<S>(&cfg, Duration::from_secs(1)))
    } else {
        DeadNodeCleanup::default()
    };
    if exclusive && live_nodes_named(&nodes, &name, node.id()) > 0 {
        return Err(IpcError::RoleTaken {
            role: describe_role(role),
            run: spec.run.clone(),
            node: name,
            prefix: spec.prefix.clone(),
        });
    }
    Ok((node, cleaned))
}

/// The live nodes of the prefix of `cfg` as `(UniqueNodeId::value, name)`, each read on its
/// own at a few system calls (iceoryx2's `Node::list` parses every node's whole config: ≈ 150
/// µs per node, 10 ms for a host of 64 agents, which a bridge that looks every 100 ms cannot
/// spend on its export thread).
pub fn live_nodes<S: iceoryx2::service::Service>(
    cfg: &Config,
) -> Result<Vec<(u128, String)>, IpcError> {
    let nodes =
        directory::scan::<S>(cfg, |life| life == Life::Alive).map_err(|e| IpcError::Node {
            node: format!("the nodes under prefix {}", cfg.global.prefix),
            source: boxed(e),
        })?;
    Ok(nodes
        .into_iter()
        .filter(|(_, life, _)| *life == Life::Alive)
        .filter_map(|(id, _, details)| Some((id, details?.name)))
        .collect())
}

/// Names of the dead nodes of run `run` under the prefix of `node` (processes that died
/// without cleaning up: SIGKILL, a crash), e.g. `["agent-1"]`, as roles.
///
/// iceoryx2 tells a dead node from a live one by its owner lock, which the kernel releases
/// when the process dies, so a SIGKILLed agent shows up here at once; a stopped (SIGSTOP)
/// one is alive.
pub fn dead_roles(node: &Node<Service>, run: &str) -> Vec<String> {
    list(node.config(), run, false).dead
}

/// What one listing of the prefix's nodes found of run `run` (see [`survey`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Survey {
    /// Roles of the run's live nodes, sorted. A role neither live nor dead has no process on
    /// this host: a remote agent, one that never started, or one that left cleanly.
    pub live: Vec<String>,
    /// Roles of the run's dead nodes, sorted (as [`dead_roles`]).
    pub dead: Vec<String>,
    /// The dead nodes of the prefix whose leftovers were removed on the way.
    pub cleaned: DeadNodeCleanup,
}

/// The live and dead roles of run `run` and [`cleanup_dead_nodes`] in one listing, from the
/// prefix's configuration alone: a thread that owns no node can run it (listing reads every
/// node's details file, milliseconds for a fleet of 64, too slow for the plant's loop).
pub fn survey(cfg: &Config, run: &str) -> Survey {
    list(cfg, run, true)
}

/// One look at the prefix's nodes: the roles of run `run` by state, and if `clean`, the
/// dead nodes' leftovers removed.
fn list(cfg: &Config, run: &str, clean: bool) -> Survey {
    let prefix = format!("{run}/");
    let mut out = Survey::default();
    let nodes =
        match directory::scan::<Service>(cfg, |life| matches!(life, Life::Alive | Life::Dead)) {
            Ok(nodes) => nodes,
            Err(e) => {
                tracing::warn!("cannot list the iceoryx2 nodes of run '{run}': {e:?}");
                return out;
            }
        };
    let saw_dead = nodes.iter().any(|(_, life, _)| *life == Life::Dead);
    for (_, life, details) in nodes {
        let role = details.and_then(|d| d.name.strip_prefix(&prefix).map(str::to_owned));
        match life {
            Life::Alive => out.live.extend(role),
            Life::Dead => out.dead.extend(role),
            Life::Absent | Life::Unknown => {}
        }
    }
    if clean && saw_dead {
        out.cleaned = remove_seen_dead::<Service>(cfg, Duration::from_secs(1));
    }
    out.live.sort();
    out.dead.sort();
    out
}
