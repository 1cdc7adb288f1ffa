//! The paper's experiment (Section V) run in-process from the shipped scenario file.

use formation::record::errors::{max_formation_error, max_tracking_error};
use formation::record::{AppliedDisturbance, StepRow, Summary};
use formation::scenario::Scenario;
use formation::sim::{run_in_process, FleetModel, PeerPositions, PlantState};

fn scenario() -> Scenario {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-ellipse.toml"
    );
    Scenario::load(path).expect("the shipped scenario loads")
}

fn run(s: &Scenario) -> (Vec<StepRow>, PlantState) {
    let (model, plant): (FleetModel, PlantState) = FleetModel::from_scenario(s).expect("model");
    let mut rows = Vec::new();
    let end = run_in_process(&model, plant, &s.disturbances, s.steps(), |r| rows.push(r));
    (rows, end)
}

fn summary(s: &Scenario, rows: &[StepRow], end: &PlantState) -> Summary {
    let d: Vec<AppliedDisturbance> = s
        .disturbances
        .iter()
        .map(|d| AppliedDisturbance {
            t: d.t,
            agent: d.agent,
        })
        .collect();
    Summary::new(rows, &d, end.clamps_v.clone(), end.clamps_w.clone())
}

#[test]
fn no_actuator_clamp_is_active_in_the_papers_experiment() {
    let s = scenario();
    let (rows, end) = run(&s);
    assert_eq!(rows.len() as u64, s.steps() + 1);
    assert_eq!(
        end.total_clamps(),
        0,
        "v clamps {:?}, ω clamps {:?}",
        end.clamps_v,
        end.clamps_w
    );
}

#[test]
fn robots_track_their_references_until_the_first_disturbance() {
    let s = scenario();
    let (rows, _) = run(&s);
    let before: f64 = rows
        .iter()
        .filter(|r| r.t < 20.0)
        .map(max_tracking_error)
        .fold(0.0, f64::max);
    // Sample and hold alone leaves tens of micrometres on a curving reference.
    assert!(before < 2e-4, "tracking error before 20 s: {before} m");
    // The disturbances really move the robots: 0.15 m jumps at 20 s and 41 s.
    assert!(max_tracking_error(&rows[2000]) > 0.149);
    assert!(max_tracking_error(&rows[4100]) > 0.149);
}

#[test]
fn formation_errors_settle_before_tracking_errors_after_each_disturbance() {
    let s = scenario();
    let (rows, end) = run(&s);
    let sm = summary(&s, &rows, &end);
    assert_eq!(sm.settling.len(), 2);
    for st in &sm.settling {
        let f = st.formation.expect("the formation settles below 5 mm");
        // Tracking settling later, or not at all before the next disturbance, both satisfy it.
        if let Some(t) = st.tracking {
            assert!(f < t, "formation settled after {f} s, tracking after {t} s");
        }
    }
    assert!(max_formation_error(rows.last().expect("rows")) < 5e-3);
}

#[test]
fn a_larger_coupling_restores_the_formation_faster() {
    let mut settle = Vec::new();
    for l in [0.5, 2.0, 8.0] {
        let mut s = scenario();
        s.gains.l = l;
        let (rows, end) = run(&s);
        let sm = summary(&s, &rows, &end);
        let t: Vec<f64> = sm
            .settling
            .iter()
            .map(|st| st.formation.expect("formation settles"))
            .collect();
        settle.push((l, t));
    }
    for w in settle.windows(2) {
        let (l0, a) = &w[0];
        let (l1, b) = &w[1];
        for (d, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                y < x,
                "disturbance {}: l = {l1} settled in {y} s, l = {l0} in {x} s",
                d + 1
            );
        }
    }
}

#[test]
fn reference_positions_equal_the_full_samples_bit_for_bit() {
    // Agents take their peers' q_r from `position` (through `PeerPositions`, a block of steps
    // at a time); the lockstep fleet equals the in-process run only if those bits are the
    // ones `sample` gives.
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios");
    let mut checked = 0;
    for entry in std::fs::read_dir(dir).expect("scenarios/") {
        let path = entry.expect("entry").path();
        let s = Scenario::load(&path).expect("shipped scenario loads");
        let (model, _) = FleetModel::from_scenario(&s).expect("model");
        // Agents of different staggers, as the fleet's; every 7th step, so some look-ups fall
        // in the block of the last and some need a new one.
        let mut agents: Vec<PeerPositions> = (0..model.n()).map(PeerPositions::new).collect();
        for k in (0..=s.steps()).step_by(7) {
            let full = model.references(k);
            for (i, peers) in agents.iter_mut().enumerate() {
                let mine = peers.at(&model, k);
                assert_eq!(mine.len(), full.len());
                for (j, (a, b)) in full.iter().zip(mine).enumerate() {
                    assert_eq!(
                        (a.x.to_bits(), a.y.to_bits()),
                        (b[0].to_bits(), b[1].to_bits()),
                        "{}: agent {}, reference {} at step {k}",
                        path.display(),
                        i + 1,
                        j + 1
                    );
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 1000);
}
