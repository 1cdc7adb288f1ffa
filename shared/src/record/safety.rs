//! Safety of a run: collisions between robots, the closest approach, and arena exits.
//!
//! The paper's law has no collision avoidance: nothing in (24)–(26) keeps two robots apart,
//! so a run is checked afterwards, as Robotarium checks every script. Robots are discs of a
//! given radius; two collide while their centres are closer than the sum of their radii; a
//! robot is outside the arena while its disc is not entirely inside the rectangle.

use std::fmt;

use super::errors::{distance, pairs};
use super::StepRow;
use crate::kinematics::Pose;

/// The E-puck's radius (70 mm diameter plus its wheels, 74 mm across), m.
pub const EPUCK_RADIUS: f64 = 0.037;

/// An axis-aligned rectangle the robots must stay in, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arena {
    /// Left wall.
    pub x_min: f64,
    /// Right wall.
    pub x_max: f64,
    /// Bottom wall.
    pub y_min: f64,
    /// Top wall.
    pub y_max: f64,
}

impl Arena {
    /// True when a disc of radius `r` at `p` lies entirely inside.
    pub fn contains(&self, p: &Pose, r: f64) -> bool {
        p.x - r >= self.x_min
            && p.x + r <= self.x_max
            && p.y - r >= self.y_min
            && p.y + r <= self.y_max
    }
}

/// What is checked: each robot's radius and, optionally, the arena.
#[derive(Clone, Debug, PartialEq)]
pub struct SafetySpec {
    /// Radius of robot i (id i + 1), m.
    pub radii: Vec<f64>,
    /// The arena, if the scenario gives one.
    pub arena: Option<Arena>,
}

impl SafetySpec {
    /// `n` E-puck-sized robots and no arena.
    pub fn epucks(n: usize) -> Self {
        Self {
            radii: vec![EPUCK_RADIUS; n],
            arena: None,
        }
    }

    /// Number of robots.
    pub fn n(&self) -> usize {
        self.radii.len()
    }
}

/// The per-step safety values written to run.csv (see [`super::csv`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepSafety {
    /// Smallest centre distance over all pairs, m; +∞ for fewer than two robots.
    pub d_min: f64,
    /// Pairs closer than the sum of their radii.
    pub collisions: u32,
    /// Robots whose disc is not inside the arena (0 without an arena).
    pub outside: u32,
}

/// [`StepSafety`] of one set of poses.
pub fn step_safety(poses: &[Pose], spec: &SafetySpec) -> StepSafety {
    let mut s = StepSafety {
        d_min: f64::INFINITY,
        collisions: 0,
        outside: 0,
    };
    for (i, j) in pairs(poses.len()) {
        let d = distance(poses[i].x, poses[i].y, poses[j].x, poses[j].y);
        s.d_min = s.d_min.min(d);
        if d < radius(spec, i) + radius(spec, j) {
            s.collisions += 1;
        }
    }
    if let Some(a) = &spec.arena {
        s.outside = poses
            .iter()
            .enumerate()
            .filter(|(i, p)| !a.contains(p, radius(spec, *i)))
            .count() as u32;
    }
    s
}

fn radius(spec: &SafetySpec, i: usize) -> f64 {
    spec.radii.get(i).copied().unwrap_or(EPUCK_RADIUS)
}

/// One contact of a pair: the steps from the first in contact to the last of that contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// The robots, 1-based ids, first < second.
    pub pair: (usize, usize),
    /// First time in contact, s.
    pub t_start: f64,
    /// Last time in contact, s.
    pub t_end: f64,
    /// Smallest centre distance during the contact, m.
    pub min_distance: f64,
    /// The sum of the two radii, m.
    pub limit: f64,
}

/// One stay of a robot outside the arena.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exit {
    /// The robot, 1-based id.
    pub agent: usize,
    /// First time outside, s.
    pub t_start: f64,
    /// Last time outside, s.
    pub t_end: f64,
}

/// The closest two robots came.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Centre distance, m.
    pub distance: f64,
    /// When (first time it was reached), s.
    pub t: f64,
    /// The robots, 1-based ids.
    pub pair: (usize, usize),
}

/// The safety of a whole run.
#[derive(Clone, Debug, PartialEq)]
pub struct SafetyReport {
    /// The radii and arena checked against.
    pub spec: SafetySpec,
    /// The closest approach; `None` with fewer than two robots.
    pub closest: Option<Closest>,
    /// Every contact, in order of its start (then pair).
    pub collisions: Vec<Contact>,
    /// Every arena exit, in order of its start (then robot).
    pub exits: Vec<Exit>,
}

impl SafetyReport {
    /// Checks every row (in time order) against `spec`.
    pub fn new(rows: &[StepRow], spec: &SafetySpec) -> Self {
        let mut closest: Option<Closest> = None;
        let mut open: Vec<Option<Contact>> = vec![None; pairs(spec.n()).count()];
        let mut collisions = Vec::new();
        let mut outside: Vec<Option<Exit>> = vec![None; spec.n()];
        let mut exits = Vec::new();
        for row in rows {
            let p = &row.poses;
            for (c, (i, j)) in pairs(p.len().min(spec.n())).enumerate() {
                let d = distance(p[i].x, p[i].y, p[j].x, p[j].y);
                if closest.is_none_or(|c| d < c.distance) {
                    closest = Some(Closest {
                        distance: d,
                        t: row.t,
                        pair: (i + 1, j + 1),
                    });
                }
                let limit = radius(spec, i) + radius(spec, j);
                match (&mut open[c], d < limit) {
                    (Some(o), true) => {
                        o.t_end = row.t;
                        o.min_distance = o.min_distance.min(d);
                    }
                    (slot @ None, true) => {
                        *slot = Some(Contact {
                            pair: (i + 1, j + 1),
                            t_start: row.t,
                            t_end: row.t,
                            min_distance: d,
                            limit,
                        })
                    }
                    (slot, false) => collisions.extend(slot.take()),
                }
            }
            if let Some(a) = &spec.arena {
                for (i, q) in p.iter().enumerate().take(spec.n()) {
                    match (&mut outside[i], a.contains(q, radius(spec, i))) {
                        (Some(e), false) => e.t_end = row.t,
                        (slot @ None, false) => {
                            *slot = Some(Exit {
                                agent: i + 1,
                                t_start: row.t,
                                t_end: row.t,
                            })
                        }
                        (slot, true) => exits.extend(slot.take()),
                    }
                }
            }
        }
        collisions.extend(open.into_iter().flatten());
        exits.extend(outside.into_iter().flatten());
        collisions.sort_by(|a, b| a.t_start.total_cmp(&b.t_start).then(a.pair.cmp(&b.pair)));
        exits.sort_by(|a, b| a.t_start.total_cmp(&b.t_start).then(a.agent.cmp(&b.agent)));
        Self {
            spec: spec.clone(),
            closest,
            collisions,
            exits,
        }
    }
}

/// Lists at most this many contacts and exits in the text; the rest are counted.
const LISTED: usize = 10;

impl fmt::Display for SafetyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let radii = &self.spec.radii;
        let same = radii.windows(2).all(|w| w[0] == w[1]);
        let r = match radii.first() {
            Some(r) if same => format!("robot radius {:.1} mm", r * 1e3),
            _ => format!(
                "robot radii {} mm",
                radii
                    .iter()
                    .map(|r| format!("{:.1}", r * 1e3))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        writeln!(f, "safety ({r}; the law has no collision avoidance):")?;
        match &self.closest {
            Some(c) => writeln!(
                f,
                "  closest approach: {:.1} mm between robots {} and {} at {:.2} s",
                c.distance * 1e3,
                c.pair.0,
                c.pair.1,
                c.t
            )?,
            None => writeln!(f, "  closest approach: - (one robot)")?,
        }
        if self.collisions.is_empty() {
            writeln!(f, "  collisions: none")?;
        } else {
            writeln!(f, "  collisions: {}", self.collisions.len())?;
        }
        for c in self.collisions.iter().take(LISTED) {
            writeln!(
                f,
                "  collision: robots {} and {} at {:.2} s (until {:.2} s), {:.1} mm apart < {:.1} mm",
                c.pair.0,
                c.pair.1,
                c.t_start,
                c.t_end,
                c.min_distance * 1e3,
                c.limit * 1e3
            )?;
        }
        if self.collisions.len() > LISTED {
            writeln!(f, "  … {} more collisions", self.collisions.len() - LISTED)?;
        }
        match &self.spec.arena {
            None => writeln!(f, "  arena: none given")?,
            Some(a) => {
                writeln!(
                    f,
                    "  arena x ∈ [{}, {}] m, y ∈ [{}, {}] m: {}",
                    a.x_min,
                    a.x_max,
                    a.y_min,
                    a.y_max,
                    if self.exits.is_empty() {
                        "no exit".to_owned()
                    } else {
                        format!("{} exit(s)", self.exits.len())
                    }
                )?;
                for e in self.exits.iter().take(LISTED) {
                    writeln!(
                        f,
                        "  arena exit: robot {} at {:.2} s (until {:.2} s)",
                        e.agent, e.t_start, e.t_end
                    )?;
                }
                if self.exits.len() > LISTED {
                    writeln!(f, "  … {} more exits", self.exits.len() - LISTED)?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Command;
    use crate::reference::RefSample;

    fn row(k: u64, xs: &[f64]) -> StepRow {
        StepRow {
            k,
            t: k as f64 * 0.1,
            poses: xs.iter().map(|&x| Pose::new(x, 0.0, 0.0)).collect(),
            commands: vec![Command::default(); xs.len()],
            refs: vec![RefSample::default(); xs.len()],
        }
    }

    #[test]
    fn contacts_are_intervals_per_pair_with_their_closest_distance() {
        // Robots 1 and 2 approach, touch for steps 2..=3, part; robot 3 far away.
        let xs = [0.2, 0.1, 0.06, 0.05, 0.2];
        let rows: Vec<_> = xs
            .iter()
            .enumerate()
            .map(|(k, &x)| row(k as u64, &[0.0, x, 5.0]))
            .collect();
        let r = SafetyReport::new(&rows, &SafetySpec::epucks(3));
        assert_eq!(r.collisions.len(), 1);
        let c = r.collisions[0];
        assert_eq!(c.pair, (1, 2));
        assert!((c.t_start - 0.2).abs() < 1e-12 && (c.t_end - 0.3).abs() < 1e-12);
        assert!((c.min_distance - 0.05).abs() < 1e-12);
        assert!((c.limit - 0.074).abs() < 1e-12);
        let closest = r.closest.expect("pairs exist");
        assert_eq!(closest.pair, (1, 2));
        assert!((closest.t - 0.3).abs() < 1e-12);
        let text = r.to_string();
        assert!(
            text.contains(
                "collision: robots 1 and 2 at 0.20 s (until 0.30 s), 50.0 mm apart < 74.0 mm"
            ),
            "{text}"
        );
        let s = step_safety(&rows[2].poses, &SafetySpec::epucks(3));
        assert_eq!((s.collisions, s.outside), (1, 0));
        assert!((s.d_min - 0.06).abs() < 1e-12);
    }

    #[test]
    fn arena_exits_count_the_disc_not_the_centre() {
        let spec = SafetySpec {
            radii: vec![0.05],
            arena: Some(Arena {
                x_min: -1.0,
                x_max: 1.0,
                y_min: -1.0,
                y_max: 1.0,
            }),
        };
        let rows: Vec<_> = [0.9, 0.96, 1.2, 0.5, 0.97]
            .iter()
            .enumerate()
            .map(|(k, &x)| row(k as u64, &[x]))
            .collect();
        let r = SafetyReport::new(&rows, &spec);
        assert_eq!(r.closest, None);
        assert_eq!(
            r.exits,
            vec![
                Exit {
                    agent: 1,
                    t_start: 0.1,
                    t_end: 0.2
                },
                Exit {
                    agent: 1,
                    t_start: 0.4,
                    t_end: 0.4
                }
            ]
        );
        assert_eq!(step_safety(&rows[2].poses, &spec).outside, 1);
        assert!(step_safety(&rows[2].poses, &spec).d_min.is_infinite());
    }
}
