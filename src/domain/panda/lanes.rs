//! The arm's collision checks vectorised: the sphere model as structure-of-arrays `f32` lanes,
//! tested eight spheres at a time against each obstacle and against each other, and an edge's
//! configurations checked together. Plain loops over `[f32; LANES]` that the compiler turns
//! into SIMD on any target (no `std::simd`, no intrinsics).
//!
//! The scalar `f64` checks of [`CollisionChecker`](super::collision::CollisionChecker) are the
//! reference: the tests (`tests/panda.rs`) check that both give the same answer on random
//! configurations of shelf scenes, except within `f32` rounding of contact.
//!
//! How one configuration is checked ([`SphereLanes::is_valid`]):
//!
//! * a body whose bounding sphere clears an obstacle is skipped; otherwise its pose is composed
//!   with the obstacle's inverse pose (one `f32` affine per such (obstacle, body));
//! * otherwise its spheres, in the body's frame, are mapped into the obstacle's frame and
//!   tested in lanes: a sphere of radius `r` centred at `p` touches a box of half extents `h`
//!   when `|max(|p| - h, 0)|^2 < r^2` (no square root; a cylinder and a sphere take one);
//! * self-collision: the body pairs checked (non-adjacent, minus the skip list) whose bounding
//!   spheres meet, each sphere of one against the lanes of the other.
//!
//! Padding lanes hold a sphere of radius 0 a kilometre away, which touches nothing. Radii are
//! [`INFLATE`]d by 0.01 mm, so that `f32` rounding can only refuse, never pass, a contact.

use super::collision::body_pose;
use super::kinematics::{first_limit_violation, forward, Frames, DOF};
use super::scene::{Obstacle, Scene};
use super::spheres::{Sphere, BODIES};
use glam::{Affine3A, DAffine3, Vec3};

/// Spheres per lane group.
pub const LANES: usize = 8;

/// Where padding spheres sit (metres): far from everything.
const FAR: f32 = 1000.0;

/// Added to every sphere's radius (metres, 0.01 mm): more than `f32` rounding moves a sphere
/// (about 1e-6 m at the arm's reach), so the lanes never pass a configuration that the `f64`
/// reference finds in contact; they refuse one the reference passes only within this of
/// contact. (An absolute margin: it holds for scenes within a few metres of the base, as the
/// shelf is; obstacles tens of metres away would need a larger one.)
pub const INFLATE: f32 = 1e-5;

/// One obstacle prepared for lanes: its inverse pose (`f32`) and its shape.
#[derive(Clone, Debug)]
struct LaneObstacle {
    inv: Affine3A,
    shape: LaneShape,
}

#[derive(Clone, Copy, Debug)]
enum LaneShape {
    Box { half: [f32; 3] },
    Cylinder { radius: f32, half_height: f32 },
    Sphere { radius: f32 },
}

/// A body's spheres: `x`, `y`, `z`, `r` in its frame, padded to a multiple of [`LANES`].
#[derive(Clone, Debug, Default)]
struct BodyLanes {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    r: Vec<f32>,
    /// Spheres before padding.
    count: usize,
    /// Bounding sphere of the body's spheres, body frame.
    bound_center: Vec3,
    bound_radius: f32,
}

/// The arm's sphere model against one scene, in lanes.
#[derive(Clone, Debug)]
pub struct SphereLanes {
    bodies: Vec<BodyLanes>,
    obstacles: Vec<LaneObstacle>,
    /// Body pairs checked for self-collision.
    body_pairs: Vec<(usize, usize)>,
}

impl SphereLanes {
    /// Lanes of `spheres` (grouped by body) against `scene`, self-collision checked between the
    /// body pairs `body_pairs`.
    pub fn new(spheres: &[Sphere], scene: &Scene, body_pairs: &[(usize, usize)]) -> SphereLanes {
        let bodies = (0..BODIES)
            .map(|b| {
                let mine: Vec<&Sphere> = spheres.iter().filter(|s| s.link == b).collect();
                let padded = mine.len().div_ceil(LANES) * LANES;
                let mut l = BodyLanes {
                    count: mine.len(),
                    ..BodyLanes::default()
                };
                for i in 0..padded {
                    let (c, r) = match mine.get(i) {
                        Some(s) => (s.center.map(|v| v as f32), s.radius as f32 + INFLATE),
                        None => ([FAR; 3], 0.0),
                    };
                    l.x.push(c[0]);
                    l.y.push(c[1]);
                    l.z.push(c[2]);
                    l.r.push(r);
                }
                if !mine.is_empty() {
                    let n = mine.len() as f64;
                    let c = mine.iter().fold(glam::DVec3::ZERO, |a, s| {
                        a + glam::DVec3::from_array(s.center)
                    }) / n;
                    let r = mine
                        .iter()
                        .map(|s| (glam::DVec3::from_array(s.center) - c).length() + s.radius)
                        .fold(0.0, f64::max)
                        + INFLATE as f64;
                    l.bound_center = c.as_vec3();
                    // 0.02 mm more: the bound must hold through f32 rounding of the poses.
                    l.bound_radius = (r + 2e-5) as f32;
                }
                l
            })
            .collect();
        let obstacles = scene
            .obstacles
            .iter()
            .map(|o| LaneObstacle {
                inv: to_f32(&o.pose().inverse()),
                shape: match o {
                    Obstacle::Box { size, .. } => LaneShape::Box {
                        half: size.map(|v| (v * 0.5) as f32),
                    },
                    Obstacle::Cylinder { radius, height, .. } => LaneShape::Cylinder {
                        radius: *radius as f32,
                        half_height: (height * 0.5) as f32,
                    },
                    Obstacle::Sphere { radius, .. } => LaneShape::Sphere {
                        radius: *radius as f32,
                    },
                },
            })
            .collect();
        SphereLanes {
            bodies,
            obstacles,
            body_pairs: body_pairs.to_vec(),
        }
    }

    /// Whether `q` is inside the joint limits and collision-free.
    pub fn is_valid(&self, q: &[f64; DOF]) -> bool {
        first_limit_violation(q).is_none() && self.frames_valid(&forward(q))
    }

    /// Whether every configuration of `qs` is inside the limits and collision-free: the
    /// limits of all first, then each configuration's kinematics and checks in `qs`' order,
    /// stopping at the first collision.
    pub fn all_valid(&self, qs: &[[f64; DOF]]) -> bool {
        qs.iter().all(|q| first_limit_violation(q).is_none())
            && qs.iter().all(|q| self.frames_valid(&forward(q)))
    }

    /// The collision part of [`is_valid`](Self::is_valid) for given frames.
    fn frames_valid(&self, frames: &Frames) -> bool {
        // Each body's pose and bounding-sphere centre, in f32, once.
        let world: [Affine3A; BODIES] = std::array::from_fn(|b| to_f32(&body_pose(frames, b)));
        let bound: [Vec3; BODIES] =
            std::array::from_fn(|b| world[b].transform_point3(self.bodies[b].bound_center));
        // The base (body 0) is fixed on the table: not checked against the scene.
        for o in &self.obstacles {
            for (b, body) in self.bodies.iter().enumerate().skip(1) {
                if body.count == 0
                    || clears(o.shape, o.inv.transform_point3(bound[b]), body.bound_radius)
                {
                    continue;
                }
                if touches_obstacle(o.shape, &(o.inv * world[b]), body) {
                    return false;
                }
            }
        }
        for &(i, j) in &self.body_pairs {
            let (bi, bj) = (&self.bodies[i], &self.bodies[j]);
            let reach = bi.bound_radius + bj.bound_radius;
            if bi.count == 0
                || bj.count == 0
                || bound[i].distance_squared(bound[j]) >= reach * reach
            {
                continue;
            }
            // Body i's spheres in body j's frame, each against body j's lanes.
            let m = world[j].inverse() * world[i];
            for k in 0..bi.count {
                let p = m.transform_point3(Vec3::new(bi.x[k], bi.y[k], bi.z[k]));
                if sphere_touches_lanes(p, bi.r[k], bj) {
                    return false;
                }
            }
        }
        true
    }
}

fn to_f32(a: &DAffine3) -> Affine3A {
    Affine3A::from_mat3_translation(a.matrix3.as_mat3(), a.translation.as_vec3())
}

/// Whether a sphere `(c, r)` in the obstacle's frame clears it (the bounding-sphere test).
fn clears(shape: LaneShape, c: Vec3, r: f32) -> bool {
    outside_squared(shape, c.x, c.y, c.z) >= r * r
}

/// The squared distance from `(x, y, z)` (obstacle frame) to the shape, 0 inside. A sphere
/// there of radius `r` touches the shape exactly when this is below `r^2`.
#[inline(always)]
fn outside_squared(shape: LaneShape, x: f32, y: f32, z: f32) -> f32 {
    match shape {
        LaneShape::Box { half } => {
            let qx = (x.abs() - half[0]).max(0.0);
            let qy = (y.abs() - half[1]).max(0.0);
            let qz = (z.abs() - half[2]).max(0.0);
            qx * qx + qy * qy + qz * qz
        }
        LaneShape::Cylinder {
            radius,
            half_height,
        } => {
            let dr = ((x * x + y * y).sqrt() - radius).max(0.0);
            let dz = (z.abs() - half_height).max(0.0);
            dr * dr + dz * dz
        }
        LaneShape::Sphere { radius } => {
            let d = ((x * x + y * y + z * z).sqrt() - radius).max(0.0);
            d * d
        }
    }
}

/// Whether any sphere of `body` (its frame), mapped by `m` into an obstacle's frame, touches
/// the obstacle: [`LANES`] spheres per step.
#[inline]
#[allow(clippy::needless_range_loop)] // lane-indexed on purpose: the loop vectorises
fn touches_obstacle(shape: LaneShape, m: &Affine3A, body: &BodyLanes) -> bool {
    let [c0, c1, c2] = [m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis];
    let t = m.translation;
    for g in (0..body.x.len()).step_by(LANES) {
        let (x, y, z, r) = (
            &body.x[g..g + LANES],
            &body.y[g..g + LANES],
            &body.z[g..g + LANES],
            &body.r[g..g + LANES],
        );
        let mut hit = [false; LANES];
        for l in 0..LANES {
            let px = c0.x * x[l] + c1.x * y[l] + c2.x * z[l] + t.x;
            let py = c0.y * x[l] + c1.y * y[l] + c2.y * z[l] + t.y;
            let pz = c0.z * x[l] + c1.z * y[l] + c2.z * z[l] + t.z;
            hit[l] = outside_squared(shape, px, py, pz) < r[l] * r[l];
        }
        if hit.iter().any(|h| *h) {
            return true;
        }
    }
    false
}

/// Whether the sphere `(p, r)` (in `body`'s frame) touches any of `body`'s spheres.
#[inline]
#[allow(clippy::needless_range_loop)] // lane-indexed on purpose: the loop vectorises
fn sphere_touches_lanes(p: Vec3, r: f32, body: &BodyLanes) -> bool {
    for g in (0..body.x.len()).step_by(LANES) {
        let mut hit = [false; LANES];
        for l in 0..LANES {
            let (dx, dy, dz) = (
                body.x[g + l] - p.x,
                body.y[g + l] - p.y,
                body.z[g + l] - p.z,
            );
            let rr = body.r[g + l] + r;
            // A padding sphere (radius 0, far away) never touches.
            hit[l] = dx * dx + dy * dy + dz * dz < rr * rr;
        }
        if hit.iter().any(|h| *h) {
            return true;
        }
    }
    false
}
