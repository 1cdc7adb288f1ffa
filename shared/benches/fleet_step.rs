//! One in-process fleet step (references + law (24) for every agent + clamp + exact

// criterion_group! generates undocumented items; a bench is not public API.
#![allow(missing_docs)]
//! integration), fast O(n) form against the literal pairwise O(n²) form.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use formation::control::{pairwise, Gains};
use formation::kinematics::{Limits, Pose};
use formation::reference::{Direction, ReferenceSpec};
use formation::sim::{AgentController, FleetModel, PlantState};
use std::hint::black_box;

fn model(n: usize) -> FleetModel {
    let trajectories = (0..n)
        .map(|i| {
            ReferenceSpec::Ellipse {
                center: [0.0, 0.0],
                a: 0.6,
                b: 0.3,
                period: 60.0,
                phase: 0.35 * i as f64 * 4.0 / n as f64,
                direction: Direction::Ccw,
                rotation: 0.0,
            }
            .build()
            .expect("valid ellipse")
        })
        .collect();
    FleetModel {
        trajectories,
        gains: Gains::paper(),
        limits: Limits {
            v_max: 0.1,
            w_max: 1.7,
        },
        h: 0.01,
    }
}

fn start(m: &FleetModel) -> PlantState {
    // Off the references, so every term of (24) is exercised.
    PlantState::new(
        m.references(0)
            .iter()
            .enumerate()
            .map(|(i, r)| Pose::new(r.x + 0.01 * (i % 7) as f64, r.y - 0.02, r.theta + 0.1))
            .collect(),
    )
}

fn bench_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("fleet_step");
    for n in [4usize, 16, 64, 256, 1024] {
        let m = model(n);
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("fast", n), &n, |b, _| {
            let mut plant = start(&m);
            let mut refs = Vec::with_capacity(n);
            let mut k = 0;
            b.iter(|| {
                m.references_into(k, &mut refs);
                let raw = m.commands(&plant.poses, &refs);
                let applied = plant.clamp(&raw, &m.limits);
                plant.integrate(black_box(&applied), m.h);
                k += 1;
            })
        });
        if n <= 256 {
            g.bench_with_input(BenchmarkId::new("pairwise", n), &n, |b, _| {
                let mut plant = start(&m);
                let mut refs = Vec::with_capacity(n);
                let mut k = 0;
                b.iter(|| {
                    m.references_into(k, &mut refs);
                    let raw = pairwise::commands(&plant.poses, &refs, &m.gains, &m.limits);
                    let applied = plant.clamp(&raw, &m.limits);
                    plant.integrate(black_box(&applied), m.h);
                    k += 1;
                })
            });
        }
    }
    g.finish();
}

fn bench_paper_ellipse(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-ellipse.toml"
    );
    let scenario = formation::scenario::Scenario::load(path).expect("paper-ellipse loads");
    let (m, plant) = FleetModel::from_scenario(&scenario).expect("model");
    c.bench_function("paper_ellipse_60s_in_process", |b| {
        b.iter(|| {
            let mut rows = 0u64;
            let end = formation::sim::run_in_process(
                &m,
                plant.clone(),
                &scenario.disturbances,
                scenario.steps(),
                |r| {
                    rows += 1;
                    black_box(r);
                },
            );
            black_box((rows, end))
        })
    });
}

/// One agent's command (24) from the whole fleet's poses with its peers' positions given,
/// warm: what a `formation-agent` computes each step, without its ports.
fn bench_agent(c: &mut Criterion) {
    let mut g = c.benchmark_group("agent_command");
    for n in [4usize, 16, 64, 256] {
        let m = model(n);
        let plant = start(&m);
        let i = n / 2;
        let mut agent = AgentController::new(i, n);
        // The plant's rows, read from the gate in the fleet: not the agent's cost.
        let k = 100;
        let peers: Vec<[f64; 2]> = (0..n).map(|j| m.reference_position(j, k)).collect();
        g.bench_with_input(BenchmarkId::new("given", n), &n, |b, _| {
            b.iter(|| {
                let fleet = black_box(&plant.poses).iter().map(|p| (*p, true));
                black_box(agent.command_given(&m, black_box(k), fleet, black_box(&peers)))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_step, bench_agent, bench_paper_ellipse);
criterion_main!(benches);
