//! The safety report of every run: two robots driven into each other collide, and the report
//! says when and which; in process and in a lockstep fleet, with the same run.csv columns.

use std::time::Duration;

use formation_tests::*;

/// The first row whose `name` column is non-zero: its time.
fn first_nonzero(out: &std::path::Path, name: &str) -> f64 {
    let (h, rows) = read_run(&out.join("run.csv"));
    let (t, c) = (column(&h, "t"), column(&h, name));
    rows.iter()
        .find(|r| r[c] != 0.0)
        .map(|r| r[t])
        .unwrap_or_else(|| panic!("no row with {name} > 0"))
}

fn assert_reports_the_collision(out: &std::path::Path) {
    let summary = std::fs::read_to_string(out.join("summary.txt")).expect("summary.txt");
    // The references are 74 mm apart (the sum of two E-puck radii) at t = 19.265 s.
    assert!(
        summary.contains("collision: robots 1 and 2 at 19.27 s"),
        "the summary names the pair and the time:\n{summary}"
    );
    assert!(
        summary.contains("arena exit: robot 1 at 41.27 s"),
        "the summary names the arena exit:\n{summary}"
    );
    assert!((first_nonzero(out, "collisions") - 19.27).abs() < 1e-9);
    assert!((first_nonzero(out, "outside") - 41.27).abs() < 1e-9);
}

#[test]
fn two_robots_driven_into_each_other_are_reported_in_process_and_in_the_fleet() {
    watchdog(Duration::from_secs(240));
    let dir = temp_dir("head-on");
    let s = scenario("head-on.toml");
    let expected = in_process_csv(&s, &dir.join("in-process"));
    assert_reports_the_collision(&dir.join("in-process"));

    let prefix = unique_prefix("head-on");
    let run = format!("head-on-{}", std::process::id());
    let out = dir.join("fleet");
    let got = lockstep_fleet_csv(&prefix, &s, &run, &out);
    assert!(got == expected, "run.csv differs from the in-process run");
    assert_reports_the_collision(&out);
    let _ = std::fs::remove_dir_all(&dir);
}
