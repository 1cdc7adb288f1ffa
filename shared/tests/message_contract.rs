//! docs/messages.md against the compiled wire types: the page is the contract foreign clients
//! (clients/python) are written from, so every number on it is checked here.

use core::mem::{align_of, offset_of, size_of};
use formation::ipc::{service_name, Channel, ServiceKind};
use formation::msg::{
    CommandMsg, PerturbMsg, PerturbReply, PerturbStatus, PoseEntry, PoseStateEntry, PosesHeader,
    ProgressMsg, StepRecordHeader, StepRobotEntry,
};
use iceoryx2::prelude::ZeroCopySend;
use std::collections::BTreeMap;

/// One field as the page states it.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    ty: String,
    offset: usize,
    size: usize,
}

/// One type as the page states it.
#[derive(Debug, Default)]
struct Doc {
    size: usize,
    align: usize,
    fields: Vec<Field>,
}

fn page() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/messages.md");
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {path}: {e}"))
}

fn cells(line: &str) -> Vec<String> {
    line.trim()
        .trim_matches('|')
        .split('|')
        .map(|c| c.trim().trim_matches('`').to_owned())
        .collect()
}

/// The `### \`type\`` sections: the "Size S B, alignment A." line and the field table.
fn parse_types(text: &str) -> BTreeMap<String, Doc> {
    let mut out = BTreeMap::new();
    let mut current: Option<String> = None;
    // Only a table whose header starts with `field` lists fields (a type may have others).
    let mut field_table = false;
    for line in text.lines() {
        if !line.starts_with('|') {
            field_table = false;
        }
        if let Some(h) = line.strip_prefix("### ") {
            let name = h.trim().trim_matches('`').to_owned();
            out.insert(name.clone(), Doc::default());
            current = Some(name);
            continue;
        }
        if line.starts_with("## ") {
            current = None;
        }
        let Some(doc) = current.as_ref().and_then(|c| out.get_mut(c)) else {
            continue;
        };
        if let Some(rest) = line.strip_prefix("Size ") {
            let nums: Vec<usize> = rest
                .split(|c: char| !c.is_ascii_digit())
                .filter_map(|s| s.parse().ok())
                .collect();
            assert!(nums.len() >= 2, "size line without two numbers: {line}");
            (doc.size, doc.align) = (nums[0], nums[1]);
        } else if line.starts_with('|') && !line.starts_with("|---") {
            let c = cells(line);
            if c[0] == "field" {
                field_table = true;
                continue;
            }
            if !field_table {
                continue;
            }
            let num = |s: &str| {
                s.parse::<usize>()
                    .unwrap_or_else(|_| panic!("not a number {s:?} in: {line}"))
            };
            doc.fields.push(Field {
                name: c[0].clone(),
                ty: c[1].clone(),
                offset: num(&c[2]),
                size: num(&c[3]),
            });
        }
    }
    out
}

/// The iceoryx2 type name the page must use for a field's Rust type.
fn wire_type<T>(_: &T) -> String {
    let rust = std::any::type_name::<T>();
    match rust {
        "formation::msg::PoseEntry" => "formation::PoseEntryV1".to_owned(),
        other => other.to_owned(),
    }
}

macro_rules! layout {
    ($t:ty; $($f:ident),+ $(,)?) => {{
        let v = <$t>::default();
        let fields = vec![$(Field {
            name: stringify!($f).to_owned(),
            ty: wire_type(&v.$f),
            offset: offset_of!($t, $f),
            size: size_of_val(&v.$f),
        }),+];
        // SAFETY: reading the name has no preconditions; the unsafety is the implementor's.
        #[allow(unsafe_code)]
        let name = unsafe { <$t as ZeroCopySend>::type_name() }.to_owned();
        (name, size_of::<$t>(), align_of::<$t>(), fields)
    }};
}

#[test]
fn the_page_states_every_wire_type_exactly() {
    let real = [
        layout!(PoseEntry; x, y, theta),
        layout!(PoseStateEntry; pose, state, _reserved),
        layout!(PosesHeader; k, scenario_hash, t, t_publish_ns, epoch, n, _reserved),
        layout!(CommandMsg; k, scenario_hash, v, w, t_wake_ns, t_publish_ns, agent_id, _reserved),
        layout!(PerturbMsg; scenario_hash, request_id, x, y, theta, t_publish_ns, agent_id, kind),
        layout!(PerturbReply; request_id, scenario_hash, k, t, pose, t_publish_ns, agent_id, status),
        layout!(StepRecordHeader; k, scenario_hash, t, t_publish_ns, loop_latency_ns, n, misses),
        layout!(StepRobotEntry; pose, v, w, cmd_latency_ns, missed, flags),
        layout!(ProgressMsg; k_next, scenario_hash, t_publish_ns),
    ];
    let docs = parse_types(&page());
    let documented: Vec<&String> = docs.keys().collect();
    let mut names: Vec<&String> = real.iter().map(|r| &r.0).collect();
    names.sort();
    assert_eq!(
        documented, names,
        "the page documents exactly the wire types"
    );
    for (name, size, align, fields) in &real {
        let doc = &docs[name];
        assert_eq!(
            (doc.size, doc.align),
            (*size, *align),
            "{name}: size, alignment"
        );
        assert_eq!(&doc.fields, fields, "{name}: fields in order");
        // Field sizes summing to the type's size is what "padding-free" means.
        let sum: usize = fields.iter().map(|f| f.size).sum();
        assert_eq!(sum, *size, "{name} has padding");
    }
}

#[test]
fn the_page_lists_every_service_with_its_types() {
    let text = page();
    let rows: Vec<Vec<String>> = text
        .lines()
        .filter(|l| l.starts_with("| `formation/"))
        .map(cells)
        .collect();
    let mut want = Vec::new();
    for ch in Channel::ALL {
        for kind in [ServiceKind::Data, ServiceKind::Event] {
            want.push(service_name("{run}", ch, kind));
        }
    }
    let got: Vec<String> = rows.iter().map(|r| r[0].clone()).collect();
    assert_eq!(got, want, "service table, in Channel::ALL order");
    let payload = |service: &str| {
        let r = rows.iter().find(|r| r[0] == service).expect("row");
        (r[1].clone(), r[2].clone(), r[3].clone())
    };
    let ps = "publish-subscribe".to_owned();
    assert_eq!(
        payload("formation/{run}/poses"),
        (
            ps.clone(),
            "[formation::PoseEntryV2]".into(),
            "formation::PosesHeaderV2".into()
        )
    );
    assert_eq!(
        payload("formation/{run}/commands"),
        (ps.clone(), "formation::CommandMsgV1".into(), "()".into())
    );
    assert_eq!(
        payload("formation/{run}/perturb"),
        (ps.clone(), "formation::PerturbMsgV2".into(), "()".into())
    );
    assert_eq!(
        payload("formation/{run}/perturb_reply"),
        (ps.clone(), "formation::PerturbReplyV1".into(), "()".into())
    );
    assert_eq!(
        payload("formation/{run}/telemetry"),
        (
            ps.clone(),
            "[formation::StepRobotEntryV1]".into(),
            "formation::StepRecordHeaderV1".into()
        )
    );
    assert_eq!(
        payload("formation/{run}/progress"),
        (ps, "formation::ProgressMsgV1".into(), "()".into())
    );
    for r in rows.iter().filter(|r| r[0].ends_with(".event")) {
        assert_eq!(r[1], "event", "{}", r[0]);
    }
}

#[test]
fn the_page_lists_every_perturb_reply_status() {
    let text = page();
    let rows: Vec<Vec<String>> = text
        .lines()
        .skip_while(|l| !l.starts_with("| status | label |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(cells)
        .collect();
    let got: Vec<(String, String)> = rows.iter().map(|r| (r[0].clone(), r[1].clone())).collect();
    let want: Vec<(String, String)> = PerturbStatus::ALL
        .iter()
        .map(|s| ((*s as u32).to_string(), s.label().to_owned()))
        .collect();
    assert_eq!(
        got, want,
        "status table: value and label of every PerturbStatus"
    );
}
