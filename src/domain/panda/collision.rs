//! Collision checking of the arm (its sphere model) against a scene and against itself.

use super::kinematics::{first_limit_violation, forward, Frames, DOF};
use super::lanes::SphereLanes;
use super::scene::{Prepared, Scene};
use super::spheres::{Sphere, ARM_SPHERES, ARM_SPHERE_COUNT, BODIES, BODY_NAMES};
use glam::DVec3;
use serde::Serialize;

/// Link pairs never checked for self-collision besides adjacent ones: the pairs whose
/// conservative spheres already overlap at the (collision-free) neutral configuration, found by
/// `collision::tests::report_self_overlaps`: link2-link4 (elbow, 44% of random configurations),
/// link5-link7 (100%), link6-hand (100%) and link5-hand (80%). Known limitation: the wrist
/// folding the hand onto link5 is therefore not detected as a self-collision.
pub const SELF_COLLISION_SKIP: &[(usize, usize)] = &[(2, 4), (5, 7), (5, 8), (6, 8)];

/// What made a configuration invalid.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Contact {
    /// A joint outside its limits (or not finite).
    JointLimit {
        /// Joint index (0-based).
        joint: usize,
    },
    /// A link touches an obstacle.
    Environment {
        /// URDF name of the link.
        link: String,
        /// Obstacle index in the scene.
        obstacle: usize,
        /// Obstacle name (or its type and index).
        obstacle_name: String,
    },
    /// Two links touch.
    SelfCollision {
        /// First link.
        link_a: String,
        /// Second link.
        link_b: String,
    },
}

/// The full answer for one configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfigCheck {
    /// Inside the limits and collision-free.
    pub valid: bool,
    /// The first contact found, if any.
    pub contact: Option<Contact>,
    /// Smallest signed distance between an arm sphere and an obstacle (negative: penetration);
    /// `+inf` in an empty scene.
    pub min_clearance: f64,
    /// Smallest signed distance between spheres of checked link pairs.
    pub min_self_clearance: f64,
}

/// The arm's sphere model against one scene. Cheap to share between threads (`Sync`).
///
/// The fixed base (`panda_link0`) stands on the table and is not checked against the scene;
/// every other body is, and non-adjacent link pairs (minus [`SELF_COLLISION_SKIP`]) are checked
/// against each other.
#[derive(Clone, Debug)]
pub struct CollisionChecker {
    obstacles: Vec<Prepared>,
    obstacle_names: Vec<String>,
    self_pairs: Vec<(u16, u16)>,
    spheres: Vec<Sphere>,
    first_moving: usize,
    /// Per body: range of its spheres, bounding sphere centre (link frame) and radius.
    bodies: Vec<(std::ops::Range<usize>, DVec3, f64)>,
    /// Body pairs checked for self-collision, each with its sphere pairs.
    body_pairs: Vec<(usize, usize)>,
    /// The same model in `f32` lanes: what [`is_valid`](Self::is_valid) runs.
    lanes: SphereLanes,
}

impl CollisionChecker {
    /// Prepares `scene` (already validated) for queries.
    pub fn new(scene: &Scene) -> Self {
        let obstacles = scene.obstacles.iter().map(Prepared::new).collect();
        let obstacle_names = scene
            .obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| {
                o.name()
                    .map(str::to_string)
                    .unwrap_or_else(|| format!("{} {i}", o.kind()))
            })
            .collect();
        let spheres: Vec<Sphere> = ARM_SPHERES.to_vec();
        let mut self_pairs = Vec::new();
        for (a, sa) in spheres.iter().enumerate() {
            for (b, sb) in spheres.iter().enumerate().skip(a + 1) {
                let (i, j) = (sa.link.min(sb.link), sa.link.max(sb.link));
                if j <= i + 1 || SELF_COLLISION_SKIP.contains(&(i, j)) {
                    continue;
                }
                self_pairs.push((a as u16, b as u16));
            }
        }
        // The base (link0) is fixed on the table: it is not checked against the scene.
        let first_moving = spheres.iter().position(|s| s.link > 0).unwrap_or(0);
        let bodies = (0..BODIES)
            .map(|b| {
                let start = spheres
                    .iter()
                    .position(|s| s.link == b)
                    .unwrap_or(spheres.len());
                let end = spheres
                    .iter()
                    .rposition(|s| s.link == b)
                    .map_or(start, |e| e + 1);
                let n = (end - start).max(1) as f64;
                let c = spheres[start..end]
                    .iter()
                    .fold(DVec3::ZERO, |acc, s| acc + DVec3::from_array(s.center))
                    / n;
                let r = spheres[start..end]
                    .iter()
                    .map(|s| (DVec3::from_array(s.center) - c).length() + s.radius)
                    .fold(0.0, f64::max);
                (start..end, c, r)
            })
            .collect();
        let mut body_pairs = Vec::new();
        for i in 0..BODIES {
            for j in i + 2..BODIES {
                if !SELF_COLLISION_SKIP.contains(&(i, j)) {
                    body_pairs.push((i, j));
                }
            }
        }
        let lanes = SphereLanes::new(&spheres, scene, &body_pairs);
        CollisionChecker {
            obstacles,
            obstacle_names,
            self_pairs,
            spheres,
            first_moving,
            bodies,
            body_pairs,
            lanes,
        }
    }

    /// The arm spheres in the base frame for `frames`: (centre, radius, link).
    pub fn world_spheres(&self, frames: &Frames) -> Vec<(DVec3, f64, usize)> {
        self.spheres
            .iter()
            .map(|s| {
                (
                    body_pose(frames, s.link).transform_point3(DVec3::from_array(s.center)),
                    s.radius,
                    s.link,
                )
            })
            .collect()
    }

    /// Number of sphere pairs checked for self-collision.
    pub fn self_pair_count(&self) -> usize {
        self.self_pairs.len()
    }

    /// Whether `q` is inside the limits and collision-free (stops at the first contact): the
    /// vectorised check ([`SphereLanes`]), which may refuse a configuration within 0.01 mm of
    /// contact that [`is_valid_reference`](Self::is_valid_reference) passes, never the other way.
    pub fn is_valid(&self, q: &[f64; DOF]) -> bool {
        self.lanes.is_valid(q)
    }

    /// Whether every configuration of `qs` is valid, checked in `qs`' order, stopping at the
    /// first contact.
    pub fn all_valid(&self, qs: &[[f64; DOF]]) -> bool {
        self.lanes.all_valid(qs)
    }

    /// [`is_valid`](Self::is_valid) in scalar `f64`, sphere by sphere: the reference the
    /// vectorised check is tested against.
    pub fn is_valid_reference(&self, q: &[f64; DOF]) -> bool {
        if first_limit_violation(q).is_some() {
            return false;
        }
        let frames = forward(q);
        // Body bounding spheres first: most (body, obstacle) and (body, body) pairs are far
        // apart and are rejected without touching their spheres.
        let mut centers = [DVec3::ZERO; ARM_SPHERE_COUNT];
        let mut bound = [DVec3::ZERO; BODIES];
        for (b, (range, c, _)) in self.bodies.iter().enumerate() {
            let pose = body_pose(&frames, b);
            bound[b] = pose.transform_point3(*c);
            for k in range.clone() {
                centers[k] = pose.transform_point3(DVec3::from_array(self.spheres[k].center));
            }
        }
        for o in &self.obstacles {
            for (b, (range, _, r)) in self.bodies.iter().enumerate().skip(1) {
                if o.signed_distance(bound[b]) >= *r {
                    continue;
                }
                for k in range.clone() {
                    if o.signed_distance(centers[k]) < self.spheres[k].radius {
                        return false;
                    }
                }
            }
        }
        for &(i, j) in &self.body_pairs {
            let (ri, rj) = (self.bodies[i].2, self.bodies[j].2);
            if (bound[i] - bound[j]).length_squared() >= (ri + rj) * (ri + rj) {
                continue;
            }
            for a in self.bodies[i].0.clone() {
                for b in self.bodies[j].0.clone() {
                    let r = self.spheres[a].radius + self.spheres[b].radius;
                    if (centers[a] - centers[b]).length_squared() < r * r {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// The full check: validity, the first contact, and clearances.
    pub fn check(&self, q: &[f64; DOF]) -> ConfigCheck {
        if let Some(joint) = first_limit_violation(q) {
            return ConfigCheck {
                valid: false,
                contact: Some(Contact::JointLimit { joint }),
                min_clearance: f64::NAN,
                min_self_clearance: f64::NAN,
            };
        }
        let frames = forward(q);
        let world = self.world_spheres(&frames);
        let mut contact = None;
        let mut min_clearance = f64::INFINITY;
        for (oi, o) in self.obstacles.iter().enumerate() {
            for &(c, r, link) in &world[self.first_moving..] {
                let d = o.signed_distance(c) - r;
                min_clearance = min_clearance.min(d);
                if d < 0.0 && contact.is_none() {
                    contact = Some(Contact::Environment {
                        link: BODY_NAMES[link].into(),
                        obstacle: oi,
                        obstacle_name: self.obstacle_names[oi].clone(),
                    });
                }
            }
        }
        let mut min_self = f64::INFINITY;
        for &(a, b) in &self.self_pairs {
            let (a, b) = (world[a as usize], world[b as usize]);
            let d = (a.0 - b.0).length() - a.1 - b.1;
            min_self = min_self.min(d);
            if d < 0.0 && contact.is_none() {
                contact = Some(Contact::SelfCollision {
                    link_a: BODY_NAMES[a.2].into(),
                    link_b: BODY_NAMES[b.2].into(),
                });
            }
        }
        ConfigCheck {
            valid: contact.is_none(),
            contact,
            min_clearance,
            min_self_clearance: min_self,
        }
    }
}

/// Signed clearance between the sphere `(center, radius)` and every obstacle of `scene`
/// (negative: penetration), in scene order. The primitive the arm checks are made of.
pub fn sphere_clearance(scene: &Scene, center: DVec3, radius: f64) -> Vec<f64> {
    scene
        .obstacles
        .iter()
        .map(|o| Prepared::new(o).signed_distance(center) - radius)
        .collect()
}

/// The pose of body `link` (0..=7 links, 8 hand).
pub fn body_pose(frames: &Frames, link: usize) -> glam::DAffine3 {
    if link < BODIES - 1 {
        frames.links[link]
    } else {
        frames.hand
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::panda::kinematics::{clamp_to_limits, NEUTRAL, Q_MAX, Q_MIN};
    use rand::{Rng, SeedableRng};

    /// Prints, for every non-adjacent link pair, how often its spheres overlap at random
    /// configurations (run with `--nocapture` to see it); asserts that the skip list holds only
    /// pairs that overlap at the neutral configuration or in most random configurations, and
    /// that the neutral configuration is valid in free space.
    #[test]
    fn report_self_overlaps() {
        let spheres = *ARM_SPHERES;
        let mut counts = [[0u32; BODIES]; BODIES];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let n = 2000;
        let overlaps = |q: &[f64; DOF]| {
            let f = forward(q);
            let w: Vec<_> = spheres
                .iter()
                .map(|s| {
                    (
                        body_pose(&f, s.link).transform_point3(DVec3::from_array(s.center)),
                        s.radius,
                        s.link,
                    )
                })
                .collect();
            let mut m = [[false; BODIES]; BODIES];
            for a in 0..w.len() {
                for b in a + 1..w.len() {
                    let (i, j) = (w[a].2.min(w[b].2), w[a].2.max(w[b].2));
                    if i != j && (w[a].0 - w[b].0).length() < w[a].1 + w[b].1 {
                        m[i][j] = true;
                    }
                }
            }
            m
        };
        for _ in 0..n {
            let q: [f64; DOF] = std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i]));
            let m = overlaps(&q);
            for i in 0..BODIES {
                for j in i + 2..BODIES {
                    counts[i][j] += m[i][j] as u32;
                }
            }
        }
        let neutral = overlaps(&clamp_to_limits(&NEUTRAL));
        for i in 0..BODIES {
            for j in i + 2..BODIES {
                let frac = counts[i][j] as f64 / n as f64;
                if frac > 0.0 || neutral[i][j] {
                    println!(
                        "links {i}-{j}: overlap in {:.1}% of random configurations, at neutral: {}",
                        100.0 * frac,
                        neutral[i][j]
                    );
                }
                if SELF_COLLISION_SKIP.contains(&(i, j)) {
                    assert!(
                        neutral[i][j] || frac > 0.5,
                        "pair {i}-{j} is skipped without reason"
                    );
                }
            }
        }
        let c = CollisionChecker::new(&Scene::default());
        assert!(
            c.is_valid(&clamp_to_limits(&NEUTRAL)),
            "{:?}",
            c.check(&clamp_to_limits(&NEUTRAL))
        );
    }
}
