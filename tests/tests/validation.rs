//! The plant refuses, before any step, a scenario that breaks Theorem 1's assumptions.

use std::process::Command;

use formation_tests::{bin, scenario, temp_dir};

/// paper-ellipse with a constant k_χ too large for (27c) at the ellipse's fastest point.
fn breaking_27c(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(scenario("paper-ellipse.toml")).expect("shipped scenario");
    let broken = text.replace(r#"k_chi = "vmax_minus_vr""#, "k_chi = 0.08");
    assert_ne!(text, broken, "the scenario still sets k_chi as expected");
    let path = dir.join("breaks-27c.toml");
    std::fs::write(&path, broken).expect("write scenario");
    path
}

#[test]
fn a_scenario_that_breaks_27c_is_refused_with_exit_code_2_naming_it() {
    let dir = temp_dir("refuse27c");
    let path = breaking_27c(&dir);
    let out = Command::new(bin("formation-plant"))
        .arg("--scenario")
        .arg(&path)
        .arg("--in-process")
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .expect("formation-plant runs");
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "exit code; stderr:\n{log}");
    assert!(log.contains("(27c)"), "names the assumption:\n{log}");
    assert!(log.contains("agent 1"), "names the agent:\n{log}");
    assert!(
        log.contains("--allow-violations"),
        "says how to run it anyway:\n{log}"
    );
    assert!(!dir.join("run").join("run.csv").exists(), "nothing was run");
}

#[test]
fn allow_violations_runs_a_refused_scenario_anyway() {
    let dir = temp_dir("allow27c");
    let path = breaking_27c(&dir);
    let out = Command::new(bin("formation-plant"))
        .arg("--scenario")
        .arg(&path)
        .args(["--in-process", "--allow-violations", "--out"])
        .arg(dir.join("run"))
        .output()
        .expect("formation-plant runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.join("run").join("run.csv").exists());
}

#[test]
fn a_malformed_scenario_names_its_line_and_exits_2() {
    let dir = temp_dir("malformed");
    let path = dir.join("bad.toml");
    std::fs::write(
        &path,
        "h = 0.01\nduration = 10.0\n[limits]\nv_max = \"fast\"\n",
    )
    .expect("write");
    let out = Command::new(bin("formation-plant"))
        .arg("--scenario")
        .arg(&path)
        .arg("--in-process")
        .output()
        .expect("formation-plant runs");
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr:\n{log}");
    assert!(log.contains("bad.toml:4:"), "names the line:\n{log}");
    assert!(log.contains("v_max"), "names the field:\n{log}");
}
