//! The room each service leaves beyond the fleet (plant, n agents, one recorder), measured by
//! opening ports until iceoryx2 refuses one, against the table of docs/messages.md.

use formation::ipc::{
    config, service_name, AgentPorts, Channel, FleetSpec, IpcError, MonitorPorts, PlantPorts,
    ServiceKind,
};
use formation::msg::{
    CommandMsg, PerturbMsg, PerturbReply, PoseStateEntry, PosesHeader, ProgressMsg,
    StepRecordHeader, StepRobotEntry,
};
use iceoryx2::prelude::{NodeBuilder, NodeName, ServiceName};
use std::time::{SystemTime, UNIX_EPOCH};

type Node = iceoryx2::node::Node<formation::ipc::Service>;

/// The page's "room on" table: service → (publishers, subscribers).
fn documented() -> Vec<(String, usize, usize)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/messages.md");
    let text = std::fs::read_to_string(path).expect("docs/messages.md");
    text.lines()
        .map(str::trim)
        .skip_while(|l| !l.starts_with("| room on |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let c: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            let num = |s: &str| s.parse().unwrap_or_else(|_| panic!("not a number in {l}"));
            (c[0].to_owned(), num(c[1]), num(c[2]))
        })
        .collect()
}

/// Creates ports with `make` until it fails (at most 64); returns how many it made.
fn until_refused<P, E>(mut make: impl FnMut() -> Result<P, E>) -> usize {
    let mut held = Vec::new();
    while held.len() < 64 {
        match make() {
            Ok(p) => held.push(p),
            Err(_) => break,
        }
    }
    held.len()
}

macro_rules! room {
    ($node:expr, $name:expr, $payload:ty, $header:ty, slice) => {{
        let svc = $node
            .service_builder(&ServiceName::new(&$name).expect("name"))
            .publish_subscribe::<[$payload]>()
            .user_header::<$header>()
            .open()
            .expect("open");
        let pubs = until_refused(|| svc.publisher_builder().initial_max_slice_len(1).create());
        let subs = until_refused(|| svc.subscriber_builder().create());
        (pubs, subs)
    }};
    ($node:expr, $name:expr, $payload:ty) => {{
        let svc = $node
            .service_builder(&ServiceName::new(&$name).expect("name"))
            .publish_subscribe::<$payload>()
            .open()
            .expect("open");
        let pubs = until_refused(|| svc.publisher_builder().create());
        let subs = until_refused(|| svc.subscriber_builder().create());
        (pubs, subs)
    }};
}

#[test]
fn each_service_leaves_the_documented_room_beyond_the_fleet() {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let prefix = format!("fmtest_{}_{nanos}_limits_", std::process::id());
    for n in [1u32, 4] {
        let spec = FleetSpec {
            prefix: prefix.clone(),
            run: format!("limits{n}"),
            n,
            scenario_hash: 1,
        };
        let plant = PlantPorts::create(&spec).expect("plant");
        let agents: Vec<AgentPorts> = (0..n)
            .map(|i| AgentPorts::create(&spec, i).expect("agent"))
            .collect();
        let mut recorder = MonitorPorts::create_recorder(&spec).expect("recorder");
        // A recorder reads telemetry alone: it takes no subscriber on poses or commands, where
        // each would cost the plant or every agent one more delivery per step.
        let not_subscribed = |r: Result<(), IpcError>, channel| match r {
            Err(IpcError::NotSubscribed { service }) => {
                assert_eq!(service, service_name(&spec.run, channel, ServiceKind::Data));
            }
            other => panic!("{channel:?} read by a recorder: {other:?}"),
        };
        not_subscribed(recorder.try_recv_poses().map(|_| ()), Channel::Poses);
        not_subscribed(recorder.try_recv_command().map(|_| ()), Channel::Commands);
        let cfg = config(&prefix).expect("prefix");
        let node: Node = NodeBuilder::new()
            .name(&NodeName::new("limits/client").expect("node name"))
            .config(&cfg)
            .create()
            .expect("client node");
        let name = |c| service_name(&spec.run, c, ServiceKind::Data);
        let measured = vec![
            (
                "poses".to_owned(),
                room!(
                    node,
                    name(Channel::Poses),
                    PoseStateEntry,
                    PosesHeader,
                    slice
                ),
            ),
            (
                "commands".to_owned(),
                room!(node, name(Channel::Commands), CommandMsg),
            ),
            (
                "perturb".to_owned(),
                room!(node, name(Channel::Perturb), PerturbMsg),
            ),
            (
                "perturb_reply".to_owned(),
                room!(node, name(Channel::PerturbReply), PerturbReply),
            ),
            (
                "telemetry".to_owned(),
                room!(
                    node,
                    name(Channel::Telemetry),
                    StepRobotEntry,
                    StepRecordHeader,
                    slice
                ),
            ),
            (
                "progress".to_owned(),
                room!(node, name(Channel::Progress), ProgressMsg),
            ),
        ];
        let measured: Vec<(String, usize, usize)> =
            measured.into_iter().map(|(s, (p, q))| (s, p, q)).collect();
        eprintln!("measured: n = {n}, room (service, publishers, subscribers): {measured:?}");
        assert_eq!(measured, documented(), "n = {n}: the page's room table");

        // Nodes: the plant, the n agents and our client node have opened poses (the recorder
        // has not); count how many more open it (iceoryx2 admits one more than the configured
        // n + 5).
        let extra_nodes = until_refused(|| -> Result<(Node, _), ()> {
            let node: Node = NodeBuilder::new().config(&cfg).create().map_err(|_| ())?;
            let svc = node
                .service_builder(&ServiceName::new(&name(Channel::Poses)).expect("name"))
                .publish_subscribe::<[PoseStateEntry]>()
                .user_header::<PosesHeader>()
                .open()
                .map_err(|_| ())?;
            Ok((node, svc))
        });
        // +1: the client node above is a client too. 5, not 4: the recorder's node does not
        // open poses.
        eprintln!("measured: n = {n}, {} more nodes on poses", extra_nodes + 1);
        assert_eq!(extra_nodes + 1, 5, "n = {n}: the page's '5 on poses'");
        drop((recorder, agents, plant));
    }
    let cfg = config(&prefix).expect("prefix");
    // SAFETY: the prefix is unique to this test and every node of it has been dropped.
    #[allow(unsafe_code)]
    let removed =
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<formation::ipc::Service>(&cfg) };
    assert!(removed.is_ok(), "removing the global segment: {removed:?}");
}
