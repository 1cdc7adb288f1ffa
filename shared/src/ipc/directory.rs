//! Cheap reads of iceoryx2's node directory: which nodes a prefix has, whether one is alive,
//! and one node's name and process, each without listing the others.
//!
//! `Node::list` of iceoryx2 0.10 (node/mod.rs) reads and deserialises every node's whole
//! details file (its full `Config` as TOML, ~2 kB) and formats that `Config` with `Debug`
//! twice per node for error messages it builds whether or not they are needed: about
//! 150 µs per node on the 2-vCPU test machine. A fleet of 64 whose every process listed the
//! directory a few times at start and at exit (the role check, iceoryx2's own dead-node
//! cleanups at node creation, service open and node destruction, the plant lookup, the exit)
//! spent seconds on it. Here the same facts cost a few system calls per node: the liveness is
//! the node's monitor (a file lock the kernel releases when the process dies, read through
//! iceoryx2-cal exactly as `Node::list` reads it), and the name is one of the first keys of the
//! details file, parsed without its `Config` table.

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, SemanticString};
use iceoryx2::service::Service as IoxService;
use iceoryx2_cal::monitoring::{Monitoring, MonitoringBuilder, MonitoringMonitor, State};
use iceoryx2_cal::named_concept::{
    NamedConceptBuilder, NamedConceptConfiguration, NamedConceptListError, NamedConceptMgmt,
};
use iceoryx2_cal::static_storage::{StaticStorage, StaticStorageBuilder, StaticStorageView};
use std::time::Duration;

/// What a node's monitor says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Life {
    /// Its process holds the monitor's lock.
    Alive,
    /// Its process died without removing the node (SIGKILL, a crash): leftovers to clean.
    Dead,
    /// No such node (it left, or it is still being created).
    Absent,
    /// The monitor cannot be read (permissions, a damaged node): neither alive nor dead.
    Unknown,
}

/// What the fleet reads of a node's details file: its name (`{run}/{role}` for the fleet's
/// own nodes). The process id is in the node id itself (`UniqueNodeId::pid`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Details {
    pub name: String,
}

fn monitoring_config<S: IoxService>(
    cfg: &Config,
) -> <S::Monitoring as NamedConceptMgmt>::Configuration {
    // As iceoryx2's `node_monitoring_config` (service/config_scheme.rs).
    <<S::Monitoring as NamedConceptMgmt>::Configuration>::default()
        .prefix(&cfg.global.prefix)
        .suffix(&cfg.global.node.monitor_suffix)
        .path_hint(&cfg.global.node_dir())
}

fn file_name(id: u128) -> Option<FileName> {
    FileName::new(id.to_string().as_bytes()).ok()
}

/// The ids (`UniqueNodeId::value`) of every node of the prefix of `cfg`, in directory order.
pub(crate) fn node_ids<S: IoxService>(cfg: &Config) -> Result<Vec<u128>, NamedConceptListError> {
    let names = <S::Monitoring as NamedConceptMgmt>::list_cfg(&monitoring_config::<S>(cfg))?;
    Ok(names
        .iter()
        .filter_map(|n| std::str::from_utf8(n.as_bytes()).ok()?.parse().ok())
        .collect())
}

/// Whether node `id` of the prefix of `cfg` is alive, dead or gone.
pub(crate) fn life_of<S: IoxService>(cfg: &Config, id: u128) -> Life {
    let Some(name) = file_name(id) else {
        return Life::Unknown;
    };
    let monitor = <S::Monitoring as Monitoring>::Builder::new(&name)
        .config(&monitoring_config::<S>(cfg))
        .monitor();
    match monitor.map(|m| m.state()) {
        Ok(Ok(State::Alive)) => Life::Alive,
        Ok(Ok(State::Dead)) => Life::Dead,
        Ok(Ok(State::DoesNotExist)) => Life::Absent,
        _ => Life::Unknown,
    }
}

/// The name of node `id` of the prefix of `cfg`; `None` if it has no readable
/// details file (gone, still being created, or not iceoryx2 0.10's format).
pub(crate) fn details_of<S: IoxService>(cfg: &Config, id: u128) -> Option<Details> {
    // As iceoryx2's `node_details_config` and `get_node_details` (node/mod.rs).
    let mut dir = cfg.global.node_dir();
    dir.add_path_entry(&file_name(id)?.into()).ok()?;
    let storage_cfg = <<S::StaticStorage as NamedConceptMgmt>::Configuration>::default()
        .prefix(&cfg.global.prefix)
        .suffix(&cfg.global.node.static_config_suffix)
        .path_hint(&dir);
    let storage = <S::StaticStorage as StaticStorage>::Builder::new(&FileName::new(b"node").ok()?)
        .config(&storage_cfg)
        .has_ownership(false)
        .open(Duration::ZERO)
        .ok()?;
    let view = storage.view();
    let mut content = vec![0u8; usize::try_from(view.len()).ok()?];
    view.read(&mut content).ok()?;
    parse_details(&content)
}

/// The `name` key of a details file: among the top-level keys before its first table
/// (`[config.global]`), which holds the whole `Config` and is not parsed.
fn parse_details(content: &[u8]) -> Option<Details> {
    #[derive(serde::Deserialize)]
    struct Head {
        name: String,
    }
    let text = std::str::from_utf8(content).ok()?;
    let head = match text.find("\n[") {
        Some(end) => &text[..end],
        None => text,
    };
    let head: Head = toml::from_str(head).ok()?;
    Some(Details { name: head.name })
}

/// Every node of the prefix of `cfg` with its state, and for the ones `wants` the details
/// of, their details. Costs a few system calls per node (see the module documentation).
pub(crate) fn scan<S: IoxService>(
    cfg: &Config,
    wants: impl Fn(Life) -> bool,
) -> Result<Vec<(u128, Life, Option<Details>)>, NamedConceptListError> {
    Ok(node_ids::<S>(cfg)?
        .into_iter()
        .map(|id| {
            let life = life_of::<S>(cfg, id);
            let details = wants(life).then(|| details_of::<S>(cfg, id)).flatten();
            (id, life, details)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::Service;

    #[test]
    fn the_details_head_is_read_without_the_config() {
        let file =
            b"executable = \"formation-agent\"\nprocess = 15813\nname = \"look/agent-3\"\n\n\
                     [config.global]\nroot-path = \"/tmp/iceoryx2/\"\nname = \"not this\"\n";
        assert_eq!(
            parse_details(file),
            Some(Details {
                name: "look/agent-3".into()
            })
        );
        assert_eq!(
            parse_details(b"executable = \"x\"\n[config]\nname = \"x\"\n"),
            None
        );
    }

    #[test]
    fn a_node_reads_as_node_list_reads_it() {
        use iceoryx2::node::{NodeState, NodeView};
        let prefix = format!("fmdir{}_", std::process::id());
        let cfg = crate::ipc::config(&prefix).expect("config");
        let name = iceoryx2::prelude::NodeName::new("dirtest/agent-0").expect("name");
        let node = iceoryx2::prelude::NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .create::<Service>()
            .expect("node");
        let id = node.id().value();
        let mut listed = Vec::new();
        iceoryx2::node::Node::<Service>::list(&cfg, |state| {
            if let NodeState::Alive(view) = &state {
                let d = view.details().as_ref().expect("details");
                listed.push((
                    view.id().value(),
                    d.name().as_str().to_owned(),
                    d.process_id().value(),
                ));
            }
            iceoryx2::prelude::CallbackProgression::Continue
        })
        .expect("list");
        assert_eq!(
            listed,
            vec![(id, "dirtest/agent-0".to_owned(), std::process::id() as i32)]
        );
        assert_eq!(node_ids::<Service>(&cfg).expect("ids"), vec![id]);
        assert_eq!(life_of::<Service>(&cfg, id), Life::Alive);
        assert_eq!(
            details_of::<Service>(&cfg, id),
            Some(Details {
                name: "dirtest/agent-0".into()
            })
        );
        drop(node);
        assert_eq!(life_of::<Service>(&cfg, id), Life::Absent);
        assert_eq!(details_of::<Service>(&cfg, id), None);
        assert!(node_ids::<Service>(&cfg).expect("ids").is_empty());
        crate::ipc::shutdown::release_prefix(&prefix).expect("release");
    }
}
