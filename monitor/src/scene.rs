//! `/scene`: the fleet as Foxglove's 3D panel draws it, a `foxglove.SceneUpdate` (protobuf, the
//! Foxglove SDK's own type and schema) per step.
//!
//! Each robot is an arrow at its pose (`robot_i`), its reference pose a thinner, paler arrow
//! (`reference_i`), and its reference path over the whole run a line strip (`path_i`). The
//! paths never change, so they are sent only every `path_every` steps (once per simulated
//! second): entities without a lifetime stay until replaced, and a viewer that connects late
//! has them within a second, while the arrows go out every step.

use formation::record::StepRow;
use formation::sim::FleetModel;
use foxglove::schemas::{
    line_primitive, ArrowPrimitive, Color, LinePrimitive, Point3, Pose, Quaternion, SceneEntity,
    SceneUpdate, Timestamp, Vector3,
};

/// Most points of one reference path line.
const PATH_POINTS: u64 = 400;

/// Robot colours, cycled (Tableau 10: distinct on Foxglove's dark and light backgrounds).
const PALETTE: [(f64, f64, f64); 10] = [
    (0.122, 0.467, 0.706),
    (1.000, 0.498, 0.055),
    (0.173, 0.627, 0.173),
    (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294),
    (0.890, 0.467, 0.761),
    (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133),
    (0.090, 0.745, 0.812),
];

/// Every robot's reference path (x, y) over steps 0..=`steps`, at most [`PATH_POINTS`] points
/// each, the last step included.
pub fn reference_paths(model: &FleetModel, steps: u64) -> Vec<Vec<(f64, f64)>> {
    let stride = steps.div_ceil(PATH_POINTS).max(1);
    let mut ks: Vec<u64> = (0..=steps).step_by(stride as usize).collect();
    if ks.last() != Some(&steps) {
        ks.push(steps);
    }
    let mut paths = vec![Vec::with_capacity(ks.len()); model.n()];
    for k in ks {
        for (path, r) in paths.iter_mut().zip(model.references(k)) {
            path.push((r.x, r.y));
        }
    }
    paths
}

/// Builds the scene of each step.
#[derive(Debug, Clone)]
pub struct Scene {
    paths: Vec<Vec<Point3>>,
    path_every: u64,
}

fn color(i: usize, alpha: f64) -> Color {
    let (r, g, b) = PALETTE[i % PALETTE.len()];
    Color { r, g, b, a: alpha }
}

/// A pose in the plane: heading θ about z, q = (0, 0, sin θ/2, cos θ/2).
fn planar(x: f64, y: f64, theta: f64) -> Pose {
    let (s, c) = (theta / 2.0).sin_cos();
    Pose {
        position: Some(Vector3 { x, y, z: 0.0 }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }),
    }
}

/// An arrow about the size of an E-puck (7 cm across), times `scale`.
fn arrow(pose: Pose, scale: f64, color: Color) -> ArrowPrimitive {
    ArrowPrimitive {
        pose: Some(pose),
        shaft_length: 0.05 * scale,
        shaft_diameter: 0.012 * scale,
        head_length: 0.025 * scale,
        head_diameter: 0.03 * scale,
        color: Some(color),
    }
}

fn entity(id: String, ts: Timestamp, frame_id: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(ts),
        frame_id: frame_id.to_owned(),
        id,
        ..SceneEntity::default()
    }
}

impl Scene {
    /// The scene of a fleet with these reference paths; the paths go out at every step k with
    /// k % `path_every` = 0.
    pub fn new(paths: Vec<Vec<(f64, f64)>>, path_every: u64) -> Self {
        Self {
            paths: paths
                .into_iter()
                .map(|p| {
                    p.into_iter()
                        .map(|(x, y)| Point3 { x, y, z: 0.0 })
                        .collect()
                })
                .collect(),
            path_every: path_every.max(1),
        }
    }

    /// The scene update of one step; `ns` is its simulated time.
    pub fn update(&self, row: &StepRow, ns: u64, frame_id: &str) -> SceneUpdate {
        let ts = Timestamp::new(
            u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            (ns % 1_000_000_000) as u32,
        );
        let mut entities = Vec::with_capacity(3 * row.poses.len());
        for (i, (p, r)) in row.poses.iter().zip(&row.refs).enumerate() {
            let mut robot = entity(format!("robot_{}", i + 1), ts, frame_id);
            robot
                .arrows
                .push(arrow(planar(p.x, p.y, p.theta), 1.0, color(i, 1.0)));
            entities.push(robot);
            // The reference: a thinner, paler arrow, so the robot on top of it stays visible.
            let mut reference = entity(format!("reference_{}", i + 1), ts, frame_id);
            reference
                .arrows
                .push(arrow(planar(r.x, r.y, r.theta), 0.6, color(i, 0.4)));
            entities.push(reference);
        }
        if row.k.is_multiple_of(self.path_every) {
            for (i, points) in self.paths.iter().enumerate() {
                let mut path = entity(format!("path_{}", i + 1), ts, frame_id);
                path.lines.push(LinePrimitive {
                    r#type: line_primitive::Type::LineStrip as i32,
                    pose: Some(planar(0.0, 0.0, 0.0)),
                    thickness: 2.0,
                    scale_invariant: true,
                    points: points.clone(),
                    color: Some(color(i, 0.6)),
                    ..LinePrimitive::default()
                });
                entities.push(path);
            }
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::kinematics::{Command, Pose as P};
    use formation::reference::RefSample;

    fn row(k: u64) -> StepRow {
        StepRow {
            k,
            t: k as f64 * 0.01,
            poses: vec![P::new(0.5, 0.0, std::f64::consts::PI); 2],
            commands: vec![Command::new(0.0, 0.0); 2],
            refs: vec![
                RefSample {
                    x: 0.6,
                    y: 0.0,
                    theta: 0.0,
                    v: 0.0,
                    w: 0.0
                };
                2
            ],
        }
    }

    #[test]
    fn robots_are_arrows_every_step_and_paths_lines_every_path_every_steps() {
        let scene = Scene::new(vec![vec![(0.0, 0.0), (1.0, 0.0)]; 2], 100);
        let u = scene.update(&row(100), 1_000_000_000, "world");
        let ids: Vec<&str> = u.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "robot_1",
                "reference_1",
                "robot_2",
                "reference_2",
                "path_1",
                "path_2"
            ]
        );
        // θ = π → q = (0, 0, 1, cos π/2 ≈ 0).
        let q = u.entities[0].arrows[0]
            .pose
            .and_then(|p| p.orientation)
            .expect("orientation");
        assert!((q.z - 1.0).abs() < 1e-12 && q.w.abs() < 1e-12, "{q:?}");
        assert_eq!(u.entities[4].lines[0].points.len(), 2);
        assert_eq!(u.entities[0].timestamp, Some(Timestamp::new(1, 0)));
        let between = scene.update(&row(101), 1_010_000_000, "world");
        assert_eq!(between.entities.len(), 4, "no paths between");
    }
}
