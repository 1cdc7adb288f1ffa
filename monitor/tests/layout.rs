//! foxglove/formation-layout.json names only channels and fields that `serve` and run.mcap have.

use formation_monitor::topics::StepEncoder;
use serde_json::Value;

fn layout() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../foxglove/formation-layout.json"
    );
    let text = std::fs::read_to_string(path).expect("the layout file");
    serde_json::from_str(&text).expect("the layout is JSON")
}

/// The channels a 4-robot fleet is published on.
fn channels() -> Vec<formation_monitor::topics::Topic> {
    StepEncoder::with_paths(vec![Vec::new(); 4], 1)
        .topics()
        .expect("topics")
}

/// The JSON schema of `topic`.
fn schema(topic: &str) -> Option<Value> {
    let t = channels().into_iter().find(|t| t.name == topic)?;
    assert_eq!(
        t.schema_encoding, "jsonschema",
        "{topic}: the layout reads JSON fields"
    );
    serde_json::from_slice(&t.schema).ok()
}

/// Follows a Foxglove message path such as `/errors.tracking[0].norm` through the schema;
/// returns the schema of what it names.
fn resolve(path: &str) -> Value {
    let (topic, rest) = path.split_once('.').unwrap_or((path, ""));
    let mut s = schema(topic).unwrap_or_else(|| panic!("{path}: no channel {topic}"));
    for part in rest.split('.').filter(|p| !p.is_empty()) {
        let (field, index) = match part.split_once('[') {
            Some((f, i)) => (f, Some(i.trim_end_matches(']'))),
            None => (part, None),
        };
        s = s["properties"][field].clone();
        assert!(!s.is_null(), "{path}: no field {field:?}");
        if let Some(i) = index {
            assert!(i.parse::<usize>().is_ok(), "{path}: index {i:?}");
            assert_eq!(s["type"], "array", "{path}: {field} is not an array");
            s = s["items"].clone();
        }
    }
    s
}

#[test]
fn every_plot_and_table_path_of_the_layout_is_a_field_of_a_channel() {
    let l = layout();
    let panels = l["configById"].as_object().expect("configById");
    let mut plotted = 0;
    for (id, cfg) in panels {
        if id.starts_with("Plot!") {
            for p in cfg["paths"].as_array().expect("plot paths") {
                let path = p["value"].as_str().expect("path value");
                assert_eq!(resolve(path)["type"], "number", "{path} is not a number");
                plotted += 1;
            }
        } else if id.starts_with("Table!") {
            let path = cfg["topicPath"].as_str().expect("table topicPath");
            assert_eq!(resolve(path)["type"], "array", "{path}: a table of robots");
        } else if id.starts_with("3D!") {
            let topics = cfg["topics"].as_object().expect("3D topics");
            for t in topics.keys() {
                assert!(
                    channels().iter().any(|c| &c.name == t),
                    "3D panel: no channel {t}"
                );
            }
            assert_eq!(cfg["topics"]["/scene"]["visible"], true);
        }
    }
    assert_eq!(
        plotted,
        4 + 6 + 1,
        "|e_i| of 4 robots, δ_ij of 6 pairs, max"
    );
    // Every panel in the tree is configured, and every configured panel is in the tree.
    fn leaves(node: &Value, out: &mut Vec<String>) {
        match node {
            Value::String(s) => out.push(s.clone()),
            Value::Object(o) => {
                for k in ["first", "second"] {
                    if let Some(n) = o.get(k) {
                        leaves(n, out);
                    }
                }
            }
            _ => {}
        }
    }
    let mut ids = Vec::new();
    leaves(&l["layout"], &mut ids);
    ids.sort();
    let mut configured: Vec<String> = panels.keys().cloned().collect();
    configured.sort();
    assert_eq!(ids, configured);
}
