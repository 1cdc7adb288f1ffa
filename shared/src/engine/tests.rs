use super::*;
use crate::scenario::Scenario;
use crate::sim::run_in_process_members;
use crate::sim::AgentController;

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../{name}", env!("CARGO_MANIFEST_DIR"));
    Scenario::load(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Answers the way n agent processes do: each with its own [`AgentController`] (its own
/// reference in full, its peers' positions only), over the announced set.
struct Agents<'m> {
    model: &'m FleetModel,
    agents: Vec<AgentController>,
    full: Vec<RefSample>,
    rows: Vec<StepRow>,
    silent: Option<(usize, u64)>,
    stop_before: Option<u64>,
    settled: Vec<Vec<Robot>>,
}

impl<'m> Agents<'m> {
    fn new(model: &'m FleetModel) -> Self {
        let n = model.n();
        Self {
            model,
            agents: (0..n).map(|i| AgentController::new(i, n)).collect(),
            full: Vec::new(),
            rows: Vec::new(),
            silent: None,
            stop_before: None,
            settled: Vec::new(),
        }
    }
}

impl Driver for Agents<'_> {
    type Error = std::convert::Infallible;

    fn before(&mut self, k: u64) -> Result<Flow, Self::Error> {
        Ok(if self.stop_before == Some(k) {
            Flow::Stop
        } else {
            Flow::Go
        })
    }

    fn exchange(
        &mut self,
        step: &StepView<'_>,
        answers: &mut [Option<Command>],
    ) -> Result<Flow, Self::Error> {
        for (i, a) in answers.iter_mut().enumerate() {
            if self
                .silent
                .is_some_and(|(j, from)| j == i && step.k >= from)
            {
                *a = None;
                continue;
            }
            let fleet = step.poses.iter().copied().zip(step.active.iter().copied());
            *a = Some(self.agents[i].command(self.model, step.k, fleet));
        }
        Ok(Flow::Go)
    }

    fn record(&mut self, step: &Settled<'_>) -> Result<(), Self::Error> {
        self.model.references_into(step.k, &mut self.full);
        self.rows.push(step.row(&self.full));
        self.settled.push(step.robots.to_vec());
        Ok(())
    }
}

fn engine<'a>(
    model: &'a FleetModel,
    s: &'a Scenario,
    plant: PlantState,
    stop_after: u32,
) -> StepEngine<'a> {
    StepEngine::new(
        model,
        plant,
        &s.disturbances,
        &s.membership,
        Membership::new(model.n(), stop_after),
    )
}

#[test]
fn agents_answering_apart_reproduce_the_in_process_run_bit_for_bit() {
    // The paper's pushes at 20 s and 41 s; robot 2 parked from 5 s to 12 s.
    for name in [
        "scenarios/paper-ellipse.toml",
        "tests/scenarios/membership-20s.toml",
    ] {
        let s = scenario(name);
        let (model, plant) = FleetModel::from_scenario(&s).expect("model");
        let mut expected = Vec::new();
        let end = run_in_process_members(
            &model,
            plant.clone(),
            &s.disturbances,
            &s.membership,
            s.steps(),
            |row, _, _| expected.push(row),
        );
        let mut e = engine(&model, &s, plant, u32::MAX);
        let mut agents = Agents::new(&model);
        let ended = run(&mut e, &mut agents, s.steps()).expect("infallible");
        assert_eq!(
            ended,
            Ended {
                steps: s.steps() + 1,
                interrupted: false
            }
        );
        assert_eq!(agents.rows.len(), expected.len(), "{name}");
        for (a, b) in agents.rows.iter().zip(&expected) {
            assert_eq!(a, b, "{name}: step {}", a.k);
        }
        assert_eq!(e.into_plant(), end, "{name}");
    }
    // Both kinds of event happened in those runs.
    let paper = scenario("scenarios/paper-ellipse.toml");
    assert!(!paper.disturbances.is_empty());
    assert!(!scenario("tests/scenarios/membership-20s.toml")
        .membership
        .is_empty());
}

#[test]
fn a_silent_controller_is_held_then_stopped_and_its_robot_stands_still() {
    let s = scenario("tests/scenarios/ellipse-10s.toml");
    let (model, plant) = FleetModel::from_scenario(&s).expect("model");
    let mut e = engine(&model, &s, plant, 2);
    let mut agents = Agents::new(&model);
    agents.silent = Some((0, 5));
    run(&mut e, &mut agents, 40).expect("infallible");
    let robot = |k: usize| agents.settled[k][0];
    let last = robot(4).applied;
    assert_ne!(last, Command::default());
    for k in [5, 6] {
        assert_eq!(robot(k).applied, last, "zero-order hold at step {k}");
        assert_eq!(
            robot(k).state,
            if k == 5 { State::Active } else { State::Held }
        );
    }
    assert_eq!(robot(7).change, Change::Stopped);
    assert!(robot(7).halted);
    assert_eq!(robot(7).applied, Command::default());
    assert_eq!(robot(8).state, State::Stopped);
    let parked = agents.rows[8].poses[0];
    assert!(agents.rows[8..].iter().all(|r| r.poses[0] == parked));
    assert_eq!(e.members().misses(0), 36);
    // The others go on: the set in the formation is {2, 3, 4} from step 8.
    assert!(agents.rows[40].poses[1] != agents.rows[8].poses[1]);
}

#[test]
fn a_request_beyond_the_bound_is_refused_and_moves_nothing() {
    let s = scenario("tests/scenarios/ellipse-10s.toml");
    let (model, plant) = FleetModel::from_scenario(&s).expect("model");
    let mut e = engine(&model, &s, plant, 2);
    e.disturb(0);
    let before = e.poses()[1];
    let far = Reposition::By {
        dx: 0.5,
        dy: 0.0,
        dtheta: 0.0,
    };
    let Err(Refusal::OverTheBound { dist, .. }) = e.request_reposition(1, &far, (0.3, 1.0)) else {
        panic!("a 0.5 m move passed a 0.3 m bound");
    };
    assert!((dist - 0.5).abs() < 1e-12);
    let nan = Reposition::By {
        dx: f64::NAN,
        dy: 0.0,
        dtheta: 0.0,
    };
    assert_eq!(
        e.request_reposition(1, &nan, (0.3, 1.0)),
        Err(Refusal::NonFinite)
    );
    assert_eq!(e.poses()[1], before);
    let near = Reposition::By {
        dx: 0.1,
        dy: 0.0,
        dtheta: 0.0,
    };
    assert_eq!(e.request_reposition(1, &near, (0.3, 1.0)), Ok(()));
    assert!((e.poses()[1].x - before.x - 0.1).abs() < 1e-12);
    e.open();
    e.settle(&vec![Some(Command::default()); model.n()]);
    let step = e.settled();
    assert!(step.robots[1].repositioned && !step.robots[0].repositioned);
}

#[test]
fn a_stop_before_a_step_records_nothing_of_it_and_the_last_step_is_not_integrated() {
    let s = scenario("tests/scenarios/ellipse-10s.toml");
    let (model, plant) = FleetModel::from_scenario(&s).expect("model");
    let mut agents = Agents::new(&model);
    agents.stop_before = Some(3);
    let mut e = engine(&model, &s, plant.clone(), 2);
    let ended = run(&mut e, &mut agents, 10).expect("infallible");
    assert_eq!(
        ended,
        Ended {
            steps: 3,
            interrupted: true
        }
    );
    assert_eq!(agents.rows.len(), 3);

    let mut agents = Agents::new(&model);
    let mut e = engine(&model, &s, plant, 2);
    run(&mut e, &mut agents, 10).expect("infallible");
    assert_eq!(agents.rows.len(), 11);
    assert_eq!(e.poses(), &agents.rows[10].poses[..]);
}
