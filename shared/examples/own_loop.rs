//! The paper's law (24) in a control loop of your own, with no transport and no plots:
//! `cargo run --release -p formation --no-default-features --example own_loop [SCENARIO]`.
//! The robots are a forward-Euler integrator standing in for yours: on hardware, read the poses
//! from odometry or a tracker and send (v, ω) to the wheels. Scenario membership changes are
//! not applied here (`formation::membership` is the fleet's policy for them).

use formation::kinematics::{clamp, Pose};
use formation::record::{errors, StepRow};
use formation::{control, scenario::Scenario, validate};
use std::process::ExitCode;

fn main() -> ExitCode {
    let default = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-ellipse.toml"
    );
    let path = std::env::args().nth(1).unwrap_or_else(|| default.into());
    let loaded = Scenario::load(&path).and_then(|s| Ok((s.trajectories()?, s)));
    let Ok((refs, s)) = loaded.map_err(|e| eprintln!("{e}")) else {
        return ExitCode::from(2); // bad input: the error names the file, line and field
    };
    println!("{}", validate::check(&s, &refs).verdict()); // Theorem 1's assumptions
    let sample = |k: u64| {
        refs.iter()
            .map(|r| r.sample(k as f64 * s.h))
            .collect::<Vec<_>>()
    };
    let mut poses = s.initial_poses(&refs);
    for k in 0..s.steps() {
        for d in s.disturbances_at(k) {
            poses[d.agent - 1] = d.apply(poses[d.agent - 1]); // the scenario's pushes
        }
        let cmds = control::commands(&poses, &sample(k), &s.gains, &s.limits); // (24)
        for (p, c) in poses.iter_mut().zip(cmds) {
            let (c, h) = (clamp(c, &s.limits).0, s.h); // the actuators' limits (23)
            let (x, y) = (p.x + h * c.v * p.theta.cos(), p.y + h * c.v * p.theta.sin());
            *p = Pose::new(x, y, p.theta + h * c.w); // your robot moves under (v, ω) for h
        }
    }
    let (k, refs) = (s.steps(), sample(s.steps()));
    let end = StepRow {
        k,
        t: k as f64 * s.h,
        poses,
        commands: vec![],
        refs,
    };
    let (e, d) = (
        errors::max_tracking_error(&end),
        errors::max_formation_error(&end),
    );
    println!(
        "t = {:.2} s: max |e_i| = {e:.4} m, max |δ_ij| = {d:.4} m",
        end.t
    );
    ExitCode::SUCCESS
}
