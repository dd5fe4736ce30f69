//! PushT's execution world: rapier2d with the dynamics kept between actions.
//!
//! The planning model ([`super::physics::simulate`]) is quasi-static: it rebuilds the world
//! for every action and zeroes the block's velocity after every substep. The execution world
//! is one persistent rapier2d world per episode in which the block keeps its velocity from one
//! substep and one action to the next (it slides after a push and is slowed by table friction,
//! modelled as linear and angular damping), with the block's friction and mass perturbed and
//! Gaussian noise on every commanded pusher displacement. This is the paper's "sim-to-sim"
//! setting: the plan is made in one model of the world and executed in another.
//!
//! **The default mismatch** ([`PushTMismatch::default`]): friction x1.2, mass (density) x2,
//! damping 5 s^-1 (linear) and 5 s^-1 (angular), pusher noise 1 mm (standard deviation per
//! axis and action). Why these: the quasi-static model is exact only for a block that stops the
//! moment it is released; ManiSkill's PushT-v1 simulates momentum (PhysX, a block on a table
//! with friction), where a released block coasts. A damping of 5 s^-1 halves the velocity in
//! 0.14 s (about one and a half control steps at 10 Hz), so a block released at 0.2 m/s coasts
//! about 4 mm: the order of what an overlap of 0.9 tolerates, which makes open-loop execution
//! drift without making the task a different one. The 1 mm pusher noise is a tracking error of
//! the order of a position-controlled arm's. Friction and mass are perturbed so that the contact
//! forces differ from the planner's, as between any two simulators.
//!
//! The pusher is a guarded, force-limited, compliant point: its noisy path stops at the last
//! point clear of walls and obstacles; within an action it does not advance into the block
//! beyond the domain's `penetration_tolerance`; and when the block turns into it, it backs off
//! along the surface normal. So every observed state can start a search.

use super::geometry::{t_signed_distance, wrap_angle, Pose2};
use super::physics::{build_world, BlockBody};
use super::{PushTDomain, PushTState};
use crate::domain::execution::{ExecutionError, ExecutionWorld};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier2d::prelude::*;
use serde::{Deserialize, Serialize};

/// How the execution world differs from the planning model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushTMismatch {
    /// Block (and pusher) friction, as a multiple of the model's.
    pub friction_scale: f64,
    /// Block density (so mass and inertia), as a multiple of the model's.
    pub density_scale: f64,
    /// Linear damping of the block, 1/s (table friction).
    pub linear_damping: f64,
    /// Angular damping of the block, 1/s.
    pub angular_damping: f64,
    /// Standard deviation of the noise on each commanded pusher displacement, metres per axis.
    pub pusher_noise: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for PushTMismatch {
    fn default() -> Self {
        PushTMismatch {
            friction_scale: 1.2,
            density_scale: 2.0,
            linear_damping: 5.0,
            angular_damping: 5.0,
            pusher_noise: 0.001,
            seed: 0,
        }
    }
}

impl PushTMismatch {
    /// Checks every field (finite, positive scales, non-negative damping and noise).
    pub fn validate(&self) -> Result<(), String> {
        let pos = [self.friction_scale, self.density_scale];
        let nonneg = [self.linear_damping, self.angular_damping, self.pusher_noise];
        if !pos.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("friction_scale and density_scale must be finite and positive".into());
        }
        if !nonneg.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err("damping and pusher_noise must be finite and non-negative".into());
        }
        Ok(())
    }
}

/// A persistent rapier2d world executing PushT actions with dynamics (see the module docs).
pub struct PushTDynamicWorld {
    mismatch: PushTMismatch,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    world: Option<(PhysicsWorld, RigidBodyHandle, RigidBodyHandle)>,
    pusher: [f64; 2],
}

impl PushTDynamicWorld {
    /// A world with `mismatch` (refused when a field is out of range).
    pub fn new(mismatch: PushTMismatch) -> Result<Self, String> {
        mismatch.validate()?;
        Ok(PushTDynamicWorld {
            rng: ChaCha8Rng::seed_from_u64(mismatch.seed),
            noise: Normal::new(0.0, mismatch.pusher_noise.max(0.0)).map_err(|e| e.to_string())?,
            mismatch,
            world: None,
            pusher: [0.0; 2],
        })
    }

    /// The block's linear and angular velocity now (m/s, rad/s).
    pub fn block_velocity(&self) -> Option<([f64; 2], f64)> {
        self.world.as_ref().map(|(w, body, _)| {
            let b = &w.bodies[*body];
            (
                [b.linvel().x as f64, b.linvel().y as f64],
                b.angvel() as f64,
            )
        })
    }

    fn observe(&self) -> PushTState {
        let (w, body, tip) = self.world.as_ref().expect("reset first");
        let b = &w.bodies[*body];
        let tr = b.translation();
        let tp = w.bodies[*tip].translation();
        PushTState {
            pusher: [tp.x as f64, tp.y as f64],
            block: Pose2::new(
                tr.x as f64,
                tr.y as f64,
                wrap_angle(b.rotation().angle() as f64),
            ),
        }
    }
}

impl ExecutionWorld<PushTDomain> for PushTDynamicWorld {
    fn describe(&self) -> String {
        let m = &self.mismatch;
        format!(
            "rapier2d dynamic (friction x{}, mass x{}, damping {}/{} 1/s, pusher noise {} m)",
            m.friction_scale, m.density_scale, m.linear_damping, m.angular_damping, m.pusher_noise
        )
    }

    fn reset(&mut self, domain: &PushTDomain, start: &PushTState) -> PushTState {
        let cfg = domain.config();
        let p = &cfg.physics;
        let m = &self.mismatch;
        self.world = Some(build_world(
            p,
            cfg.workspace,
            &cfg.obstacles,
            start.block,
            start.pusher,
            &BlockBody {
                friction: p.friction * m.friction_scale,
                density: m.density_scale,
                linear_damping: m.linear_damping,
                angular_damping: m.angular_damping,
            },
        ));
        self.pusher = start.pusher;
        self.observe()
    }

    fn execute(
        &mut self,
        domain: &PushTDomain,
        action: &[f32],
    ) -> Result<(PushTState, f64), ExecutionError> {
        if action.len() != 2 || !action.iter().all(|v| v.is_finite()) {
            return Err(ExecutionError::InvalidAction(format!("{action:?}")));
        }
        let cfg = domain.config();
        let m = cfg.max_displacement;
        let cmd = [
            (action[0] as f64).clamp(-1.0, 1.0) * m,
            (action[1] as f64).clamp(-1.0, 1.0) * m,
        ];
        // The model's cost of the commanded motion (what the planner was charged).
        let cost = 1.0 + (cmd[0] * cmd[0] + cmd[1] * cmd[1]).sqrt() / m;
        let d = [
            cmd[0] + self.noise.sample(&mut self.rng),
            cmd[1] + self.noise.sample(&mut self.rng),
        ];
        let from = self.pusher;
        // A guarded move: the noisy path stops at its last free point (a wall or an obstacle
        // stops the pusher; the planner's commanded path was free in the model).
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let n = ((len / 0.002).ceil() as usize).max(1);
        let mut reach = 0.0;
        for k in 1..=n {
            let t = k as f64 / n as f64;
            if !domain.pusher_free([from[0] + t * d[0], from[1] + t * d[1]]) {
                break;
            }
            reach = t;
        }
        let d = [reach * d[0], reach * d[1]];
        let substeps = cfg.physics.substeps;
        let (r, tol) = (cfg.physics.pusher_radius, cfg.penetration_tolerance);
        let (world, body, tip) = self.world.as_mut().expect("reset first");
        let mut at = from;
        for k in 1..=substeps {
            let f = k as f64 / substeps as f64;
            let target = [from[0] + f * d[0], from[1] + f * d[1]];
            // Force-limited: the pusher does not drive into the block beyond the contact
            // tolerance (a block pinned against a wall, or turning into the pusher).
            let b = &world.bodies[*body];
            let pose = Pose2::new(
                b.translation().x as f64,
                b.translation().y as f64,
                b.rotation().angle() as f64,
            );
            if t_signed_distance(&pose, target) >= r - tol {
                at = target;
            }
            world.bodies[*tip]
                .set_next_kinematic_translation(Vector::new(at[0] as f32, at[1] as f32));
            world.step();
        }
        // Compliance: a pusher left inside the block beyond the tolerance backs off along the
        // block's surface normal (what the contact force of a compliant arm would do).
        let b = &world.bodies[*body];
        let pose = Pose2::new(
            b.translation().x as f64,
            b.translation().y as f64,
            b.rotation().angle() as f64,
        );
        let sd = t_signed_distance(&pose, at);
        if sd < r - tol {
            let h = 1e-5;
            let g = [
                t_signed_distance(&pose, [at[0] + h, at[1]])
                    - t_signed_distance(&pose, [at[0] - h, at[1]]),
                t_signed_distance(&pose, [at[0], at[1] + h])
                    - t_signed_distance(&pose, [at[0], at[1] - h]),
            ];
            let gn = (g[0] * g[0] + g[1] * g[1]).sqrt().max(1e-12);
            let push = r - tol / 2.0 - sd;
            let out = [at[0] + g[0] / gn * push, at[1] + g[1] / gn * push];
            if domain.pusher_free(out) {
                at = out;
                world.bodies[*tip].set_translation(Vector::new(at[0] as f32, at[1] as f32), true);
            }
        }
        self.pusher = at;
        let s = self.observe();
        if ![s.block.x, s.block.y, s.block.yaw]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(ExecutionError::Collision(
                "the block's pose is not finite".into(),
            ));
        }
        Ok((s, cost))
    }
}
