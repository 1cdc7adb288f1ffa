//! Who takes part in the fleet on this host, read from iceoryx2's own bookkeeping.
//!
//! Bridges announce their host's participants to each other as Zenoh liveliness tokens (see
//! [`crate::keys::presence_key`]). What counts is what the plant counts: an agent is there
//! once its node (`{run}/agent-I`) owns a command publisher, which agents create last; the
//! plant once its node owns the poses publisher; a monitor per telemetry subscriber.

use crate::keys::Role;
use crate::ports::{NodeId, Services, Svc};
use formation::ipc::Channel;
use iceoryx2::node::Node;
use iceoryx2::prelude::{CallbackProgression, PortFactory};
use iceoryx2::service::dynamic_config::publish_subscribe::SubscriberDetails;
use std::collections::BTreeSet;

/// The roles held by processes of run `run` on this host, the bridge's own ports excluded.
pub fn local_roles(node: &Node<Svc>, services: &Services, run: &str) -> BTreeSet<Role> {
    let own = *node.id();
    let names = formation::ipc::live_nodes::<Svc>(node.config()).unwrap_or_else(|e| {
        tracing::warn!("cannot list the iceoryx2 nodes of this host: {e}");
        Vec::new()
    });
    let role_of = |id: &NodeId| -> Option<&str> {
        names
            .iter()
            .find(|(n, _)| *n == id.value())
            .and_then(|(_, name)| name.strip_prefix(run)?.strip_prefix('/'))
    };

    let mut roles = BTreeSet::new();
    services.commands.dynamic_config().list_publishers(|d| {
        if d.node_id != own {
            let agent = role_of(&d.node_id)
                .and_then(|r| r.strip_prefix("agent-"))
                .and_then(|i| i.parse().ok());
            if let Some(i) = agent {
                roles.insert(Role::Agent(i));
            }
        }
        CallbackProgression::Continue
    });
    services.poses.dynamic_config().list_publishers(|d| {
        if d.node_id != own && role_of(&d.node_id) == Some("plant") {
            roles.insert(Role::Plant);
        }
        CallbackProgression::Continue
    });
    let mut monitors = 0;
    services.telemetry.dynamic_config().list_subscribers(|d| {
        if d.node_id != own {
            monitors += 1;
        }
        CallbackProgression::Continue
    });
    roles.extend((0..monitors).map(Role::Monitor));
    roles
}

/// Whether a process of this host other than the bridge subscribes to channel `c`.
pub fn has_local_consumer(node: &Node<Svc>, services: &Services, c: Channel) -> bool {
    let own = *node.id();
    let mut found = false;
    let mut visit = |d: &SubscriberDetails| {
        found |= d.node_id != own;
        if found {
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    };
    match c {
        Channel::Poses => services.poses.dynamic_config().list_subscribers(&mut visit),
        Channel::Commands => services
            .commands
            .dynamic_config()
            .list_subscribers(&mut visit),
        Channel::Perturb => services
            .perturb
            .dynamic_config()
            .list_subscribers(&mut visit),
        Channel::Telemetry => services
            .telemetry
            .dynamic_config()
            .list_subscribers(&mut visit),
        Channel::Progress | Channel::PerturbReply => {}
    }
    found
}
