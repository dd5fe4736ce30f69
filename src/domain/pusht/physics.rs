//! Quasi-static planar pushing on rapier2d.
//!
//! One action is simulated in a fresh rapier world built from the state's numbers: the block
//! (a dynamic body made of the T's two rectangles, its mass properties from their areas) at its
//! pose, the pusher (a kinematic disc) at its position, the workspace walls and the obstacles
//! (fixed). The pusher's target moves along the commanded displacement in `substeps` equal
//! steps; after every substep the block's velocities are zeroed, which makes pushing
//! quasi-static (the block moves only while it is pushed, as table friction would have it, and
//! as the pymunk PushT effectively does with its heavy damping).
//!
//! Because the world is rebuilt from the numbers every time (no contact warm-starting carried
//! over), a transition is a pure function of `(state, action)`: bit-identical on every thread
//! and every run of the same binary. When the pusher's whole path stays farther than
//! `contact_margin` from the block, the block cannot move, and the transition is computed
//! without the physics (the same result, about 100 times cheaper).

use super::geometry::{t_signed_distance, Pose2, RECTS};
use rapier2d::prelude::*;

/// A fixed obstacle in the plane.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle2 {
    /// An oriented box: centre, half extents, yaw.
    Box {
        /// Centre.
        center: [f64; 2],
        /// Half extents.
        half: [f64; 2],
        /// Yaw, radians.
        #[serde(default)]
        yaw: f64,
    },
    /// A disc.
    Disc {
        /// Centre.
        center: [f64; 2],
        /// Radius.
        radius: f64,
    },
}

impl Obstacle2 {
    /// Signed distance from point `p` to the obstacle (negative inside).
    pub fn signed_distance(&self, p: [f64; 2]) -> f64 {
        match *self {
            Obstacle2::Disc { center, radius } => {
                ((p[0] - center[0]).powi(2) + (p[1] - center[1]).powi(2)).sqrt() - radius
            }
            Obstacle2::Box { center, half, yaw } => {
                let l = Pose2::new(center[0], center[1], yaw).inverse_apply(p);
                let q = [l[0].abs() - half[0], l[1].abs() - half[1]];
                (q[0].max(0.0).powi(2) + q[1].max(0.0).powi(2)).sqrt() + q[0].max(q[1]).min(0.0)
            }
        }
    }
}

/// Parameters of the simulation.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsParams {
    /// Physics substeps per action.
    pub substeps: usize,
    /// Duration of one substep, seconds.
    pub dt: f64,
    /// Pusher radius, metres.
    pub pusher_radius: f64,
    /// Friction coefficient between pusher and block.
    pub friction: f64,
    /// Extra distance within which the physics is run (below it the block cannot be touched).
    pub contact_margin: f64,
    /// Whether the workspace bounds are walls the block collides with (`true`, the default:
    /// our walled workspace) or only the limits of valid states (`false`: ManiSkill's open
    /// table, where a push that would carry the block past a bound is an invalid edge by the
    /// domain's validity rule instead of a push against a wall).
    pub walls: bool,
}

impl Default for PhysicsParams {
    fn default() -> Self {
        PhysicsParams {
            substeps: 10,
            dt: 0.01,
            pusher_radius: 0.01,
            friction: 0.5,
            contact_margin: 0.005,
            walls: true,
        }
    }
}

/// The outcome of one simulated action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimResult {
    /// Block pose after the action.
    pub block: Pose2,
    /// Pusher position after the action.
    pub pusher: [f64; 2],
    /// Deepest penetration (metres, >= 0) between the block and the pusher, a wall or an
    /// obstacle at the end of the action.
    pub max_penetration: f64,
    /// Whether the physics ran (the pusher came near the block).
    pub simulated: bool,
}

/// Distance from point `p` to the segment `a`-`b`.
fn point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + t * abx, a[1] + t * aby]
}

/// Smallest distance from the T at `block` to the segment `a`-`b` (conservative: sampled at
/// 2 mm along the segment plus the closest point to the block origin).
pub fn segment_to_t(block: &Pose2, a: [f64; 2], b: [f64; 2]) -> f64 {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let n = ((len / 0.002).ceil() as usize).max(1);
    let mut d = t_signed_distance(block, point_segment([block.x, block.y], a, b));
    for i in 0..=n {
        let t = i as f64 / n as f64;
        d = d.min(t_signed_distance(
            block,
            [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])],
        ));
    }
    d
}

/// Simulates moving the pusher from `pusher` by `disp` against the block at `block`.
/// `walls` is the workspace `[xmin, ymin, xmax, ymax]`.
pub fn simulate(
    p: &PhysicsParams,
    walls: [f64; 4],
    obstacles: &[Obstacle2],
    block: Pose2,
    pusher: [f64; 2],
    disp: [f64; 2],
) -> SimResult {
    let target = [pusher[0] + disp[0], pusher[1] + disp[1]];
    if segment_to_t(&block, pusher, target) > p.pusher_radius + p.contact_margin {
        return SimResult {
            block,
            pusher: target,
            max_penetration: 0.0,
            simulated: false,
        };
    }
    let (mut world, body, tip) = build_world(
        p,
        walls,
        obstacles,
        block,
        pusher,
        &BlockBody {
            friction: p.friction,
            density: 1.0,
            linear_damping: 0.0,
            angular_damping: 0.0,
        },
    );
    for k in 1..=p.substeps {
        let f = k as f64 / p.substeps as f64;
        world.bodies[tip].set_next_kinematic_translation(Vector::new(
            (pusher[0] + f * disp[0]) as f32,
            (pusher[1] + f * disp[1]) as f32,
        ));
        world.step();
        let b = &mut world.bodies[body];
        b.set_linvel(Vector::new(0.0, 0.0), false);
        b.set_angvel(0.0, false);
    }
    world.detect_collisions(&(), &());
    let mut max_penetration = 0.0f64;
    for pair in world.contact_pairs() {
        for m in pair.manifolds() {
            for pt in &m.points {
                max_penetration = max_penetration.max(-(pt.dist as f64));
            }
        }
    }
    let b = &world.bodies[body];
    let tr = b.translation();
    let out = Pose2::new(tr.x as f64, tr.y as f64, b.rotation().angle() as f64);
    let tp = world.bodies[tip].translation();
    SimResult {
        block: out,
        pusher: [tp.x as f64, tp.y as f64],
        max_penetration,
        simulated: true,
    }
}

/// The block's material in a physics world (the planning model: friction `p.friction`,
/// density 1, no damping).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct BlockBody {
    pub friction: f64,
    pub density: f64,
    pub linear_damping: f64,
    pub angular_damping: f64,
}

/// A rapier2d world with the T block (dynamic), the pusher (kinematic disc), the walls around
/// `walls` and the obstacles; returns the world and the block's and pusher's handles.
pub(crate) fn build_world(
    p: &PhysicsParams,
    walls: [f64; 4],
    obstacles: &[Obstacle2],
    block: Pose2,
    pusher: [f64; 2],
    blk: &BlockBody,
) -> (PhysicsWorld, RigidBodyHandle, RigidBodyHandle) {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0);
    world.integration_parameters.dt = p.dt as f32;
    // The block: dynamic, two cuboids (density 1: mass properties from the areas).
    let body = world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(block.x as f32, block.y as f32))
            .rotation(block.yaw as f32)
            .linear_damping(blk.linear_damping as f32)
            .angular_damping(blk.angular_damping as f32)
            .can_sleep(false),
    );
    for (c, h) in RECTS {
        world.insert_collider(
            ColliderBuilder::cuboid(h[0] as f32, h[1] as f32)
                .translation(Vector::new(c[0] as f32, c[1] as f32))
                .density(blk.density as f32)
                .friction(blk.friction as f32),
            Some(body),
        );
    }
    // The pusher: kinematic disc.
    let tip = world.insert_body(
        RigidBodyBuilder::kinematic_position_based()
            .translation(Vector::new(pusher[0] as f32, pusher[1] as f32)),
    );
    world.insert_collider(
        ColliderBuilder::ball(p.pusher_radius as f32).friction(blk.friction as f32),
        Some(tip),
    );
    // Walls (thick boxes just outside the workspace; none on an open table) and obstacles.
    let [x0, y0, x1, y1] = walls;
    let t = 0.1;
    let sides = if p.walls { 4 } else { 0 }; // an open table: none
    for (cx, cy, hx, hy) in [
        ((x0 + x1) / 2.0, y0 - t, (x1 - x0) / 2.0 + 2.0 * t, t),
        ((x0 + x1) / 2.0, y1 + t, (x1 - x0) / 2.0 + 2.0 * t, t),
        (x0 - t, (y0 + y1) / 2.0, t, (y1 - y0) / 2.0 + 2.0 * t),
        (x1 + t, (y0 + y1) / 2.0, t, (y1 - y0) / 2.0 + 2.0 * t),
    ]
    .into_iter()
    .take(sides)
    {
        world.insert_collider(
            ColliderBuilder::cuboid(hx as f32, hy as f32)
                .translation(Vector::new(cx as f32, cy as f32)),
            None,
        );
    }
    for o in obstacles {
        let c = match *o {
            Obstacle2::Box { center, half, yaw } => {
                ColliderBuilder::cuboid(half[0] as f32, half[1] as f32)
                    .translation(Vector::new(center[0] as f32, center[1] as f32))
                    .rotation(yaw as f32)
            }
            Obstacle2::Disc { center, radius } => ColliderBuilder::ball(radius as f32)
                .translation(Vector::new(center[0] as f32, center[1] as f32)),
        };
        world.insert_collider(c, None);
    }
    (world, body, tip)
}
