//! PushT's execution worlds: rapier2d with the dynamics kept between actions.
//!
//! The planning model ([`super::physics::simulate`]) is quasi-static: it rebuilds the world
//! for every action and zeroes the block's velocity after every substep. An execution world is
//! one persistent rapier2d world per episode in which the block keeps its velocity from one
//! substep and one action to the next and is slowed by table friction, with the block's
//! friction and mass, the stick's radius and the pusher's tracking different from the model's.
//! This is the paper's "sim-to-sim" setting: the plan is made in one model of the world and
//! executed in another.
//!
//! ## Named worlds ([`PushTMismatch`]'s presets)
//!
//! | preset | table friction | pusher-T friction | T mass | stick | pusher | coast after 3 full pushes |
//! |---|---|---|---|---|---|---|
//! | [`maniskill`](PushTMismatch::maniskill) (default) | Coulomb, 16.1 m/s^2 | 1.65 | 0.70 kg | 8 mm | 1 mm noise, 10 ms lag | under 1 mm |
//! | [`harsh`](PushTMismatch::harsh) | Coulomb, 3 m/s^2 | 0.75 (x1.5) | x2 | 10 mm | 2 mm noise, 10 ms lag | 3-10 mm |
//! | [`perturbed`](PushTMismatch::perturbed) (until 2026-12) | viscous damping 5 s^-1 | 0.6 (x1.2) | x2 | 10 mm | 1 mm noise | 25-60 mm |
//!
//! (`none`, the planning model itself, is [`crate::domain::execution::ModelWorld`].) The
//! coasts are bounded by `cli/tests/closed_loop.rs` (a block pushed three actions at full speed,
//! then left alone).
//!
//! Sources of `maniskill`'s constants: ManiSkill PushT-v1 (`mani_skill/envs/tasks/tabletop/
//! push_t.py`) gives the T friction 3 and the table and stick 0.3; PhysX combines them by
//! averaging to 1.65, and a T given a velocity on the live simulator (mani-skill 3.0.1, PhysX
//! CPU) decelerates at 16.1 m/s^2 (1.65 g). The T's live mass is 0.70 kg (density 1000 times its
//! volume; `T_mass = 0.8` is never applied), the stick's collision radius 8 mm. The pusher's
//! tracking is ours, not measured: a PD-driven arm follows its target with a first-order lag
//! (10 ms time constant, so it trails a full-speed push by about 2 mm and realises about 90% of
//! each commanded 2 cm step, the rest lost, as a `pd_ee_delta_pos` target relative to the
//! current position loses it), plus 1 mm of Gaussian noise per action and axis.
//!
//! ## Table friction
//!
//! Coulomb friction on a planar body with uniform pressure: before every physics substep the
//! block's speed drops by `table_friction * dt` (to 0 at most) and its spin by `table_friction *
//! <r> / <r^2> * dt`, where `<r>` and `<r^2>` are the mean distance and squared distance of the T's
//! area from its centre of mass (the ratio of the friction torque of a pure rotation to the
//! inertia). A speed below `table_friction * dt` (0.16 m/s in `maniskill`) is removed in one
//! substep, as in the live simulator.
//!
//! ## The pusher (a force-capped, compliant, guarded point)
//!
//! * Guarded: its noisy commanded path stops at the last point clear of walls and obstacles.
//! * Force-capped: a substep that would leave the pusher deeper in the block than the domain's
//!   `penetration_tolerance`, or the block deeper in a wall or an obstacle than it (the domain's
//!   one validity rule, [`PushTDomain::violation`]), is undone and retried with half the move,
//!   then a quarter, and else undone for good: the pusher holds and the block stops where the
//!   substep found it (the check is on the state *after* the substep, so a block that gives way
//!   does not stall the pusher; and since every substep ends in a valid state or in the valid
//!   state before it, every state the world reports is valid).
//! * Compliant: a pusher that ends a substep deeper in the block than the tolerance (the block
//!   turning into it, or pinned) yields along the block's surface normal where it is free to;
//!   where it is not, the substep is undone as above.
//!
//! So every state an execution world reports satisfies the domain's validity rule and can
//! start a search.

use super::geometry::{t_signed_distance, wrap_angle, Pose2, RECTS};
use super::physics::{build_world, BlockBody};
use super::{PushTDomain, PushTState, Violation};
use crate::domain::execution::{ExecutionError, ExecutionWorld};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier2d::prelude::*;
use serde::{Deserialize, Serialize};

/// The planning model's T mass at density 1 (its area, kg), to express a mass as a density
/// scale.
const MODEL_MASS: f64 = super::geometry::AREA;

/// How an execution world differs from the planning model. `Default` is the `maniskill`
/// preset; the other presets are [`PushTMismatch::harsh`] and [`PushTMismatch::perturbed`].
/// A JSON mismatch (`--world-config`) names the knobs it changes; the others are `maniskill`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushTMismatch {
    /// Pusher-block friction, as a multiple of the model's (`physics.friction`, 0.5).
    pub friction_scale: f64,
    /// Block density (so mass and inertia), as a multiple of the model's (density 1 over the
    /// T's area: 0.0175 kg).
    pub density_scale: f64,
    /// Coulomb table friction: the block's deceleration while it slides, m/s^2 (`mu * g`;
    /// 0: none). See the module docs.
    pub table_friction: f64,
    /// Viscous linear damping of the block, 1/s (the `perturbed` preset's table friction).
    pub linear_damping: f64,
    /// Viscous angular damping of the block, 1/s.
    pub angular_damping: f64,
    /// The stick's collision radius, metres (`None`: the model's `physics.pusher_radius`).
    pub pusher_radius: Option<f64>,
    /// Standard deviation of the noise on each commanded pusher displacement, metres per axis.
    pub pusher_noise: f64,
    /// Time constant of the pusher's first-order tracking lag, seconds (0: exact tracking).
    pub pusher_lag_s: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for PushTMismatch {
    fn default() -> Self {
        PushTMismatch::maniskill()
    }
}

impl PushTMismatch {
    /// ManiSkill PushT-v1 as measured on the live simulator (see the module docs for each
    /// constant's source).
    pub fn maniskill() -> Self {
        PushTMismatch {
            friction_scale: 1.65 / 0.5,
            density_scale: 0.70 / MODEL_MASS,
            table_friction: 16.1,
            linear_damping: 0.0,
            angular_damping: 0.0,
            pusher_radius: Some(0.008),
            pusher_noise: 0.001,
            pusher_lag_s: 0.01,
            seed: 0,
        }
    }

    /// A harder mismatch: 2 mm pusher noise, friction x1.5, mass x2, Coulomb table friction of
    /// only 3 m/s^2 (a block released at full push speed coasts about 6 mm).
    pub fn harsh() -> Self {
        PushTMismatch {
            friction_scale: 1.5,
            density_scale: 2.0,
            table_friction: 3.0,
            linear_damping: 0.0,
            angular_damping: 0.0,
            pusher_radius: None,
            pusher_noise: 0.002,
            pusher_lag_s: 0.01,
            seed: 0,
        }
    }

    /// The project's first execution world (the default until 2026-12): friction x1.2, mass x2,
    /// viscous damping 5 s^-1 as table friction (a block released at full push speed coasts
    /// about 40 mm), 1 mm pusher noise, exact tracking.
    pub fn perturbed() -> Self {
        PushTMismatch {
            friction_scale: 1.2,
            density_scale: 2.0,
            table_friction: 0.0,
            linear_damping: 5.0,
            angular_damping: 5.0,
            pusher_radius: None,
            pusher_noise: 0.001,
            pusher_lag_s: 0.0,
            seed: 0,
        }
    }

    /// The preset called `name` (`maniskill`, `harsh`, `perturbed`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "maniskill" => Some(Self::maniskill()),
            "harsh" => Some(Self::harsh()),
            "perturbed" => Some(Self::perturbed()),
            _ => None,
        }
    }

    /// Checks every field (finite, positive scales and radius, non-negative friction, damping,
    /// noise and lag).
    pub fn validate(&self) -> Result<(), PushTMismatchError> {
        let pos = [self.friction_scale, self.density_scale];
        let nonneg = [
            self.table_friction,
            self.linear_damping,
            self.angular_damping,
            self.pusher_noise,
            self.pusher_lag_s,
        ];
        if !pos.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(PushTMismatchError::Scale);
        }
        if !nonneg.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(PushTMismatchError::Negative);
        }
        if let Some(r) = self.pusher_radius {
            if !(r.is_finite() && r > 0.0 && r <= 0.05) {
                return Err(PushTMismatchError::PusherRadius(r));
            }
        }
        Ok(())
    }
}

/// Why a [`PushTMismatch`] was refused ([`PushTMismatch::validate`], [`PushTDynamicWorld::new`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PushTMismatchError {
    /// A friction or density scale that is not finite and positive.
    #[error("friction_scale and density_scale must be finite and positive")]
    Scale,
    /// A table friction, damping, pusher noise or lag that is not finite and non-negative.
    #[error(
        "table_friction, damping, pusher_noise and pusher_lag_s must be finite and non-negative"
    )]
    Negative,
    /// A pusher radius outside (0, 0.05] m (the value given).
    #[error("pusher_radius must be in (0, 0.05] m, got {0}")]
    PusherRadius(f64),
    /// The pusher noise's distribution could not be made.
    #[error(transparent)]
    Noise(#[from] rand_distr::NormalError),
}

/// Mean distance and mean squared distance of the T's area from its centre of mass (the area
/// centroid), metres and square metres: the spin deceleration of Coulomb table friction is
/// `table_friction * mean / mean_sq`.
fn t_area_moments() -> (f64, f64) {
    // The centroid, then a 1 mm midpoint grid over both rectangles.
    let area: f64 = RECTS.iter().map(|(_, h)| 4.0 * h[0] * h[1]).sum();
    let cy: f64 = RECTS
        .iter()
        .map(|(c, h)| 4.0 * h[0] * h[1] * c[1])
        .sum::<f64>()
        / area;
    let cx: f64 = RECTS
        .iter()
        .map(|(c, h)| 4.0 * h[0] * h[1] * c[0])
        .sum::<f64>()
        / area;
    let step = 0.001;
    let (mut n, mut r1, mut r2) = (0.0, 0.0, 0.0);
    for (c, h) in RECTS {
        let (nx, ny) = (
            (2.0 * h[0] / step).round() as usize,
            (2.0 * h[1] / step).round() as usize,
        );
        for i in 0..nx {
            for j in 0..ny {
                let x = c[0] - h[0] + (i as f64 + 0.5) * step - cx;
                let y = c[1] - h[1] + (j as f64 + 0.5) * step - cy;
                let d2 = x * x + y * y;
                n += 1.0;
                r1 += d2.sqrt();
                r2 += d2;
            }
        }
    }
    (r1 / n, r2 / n)
}

/// A persistent rapier2d world executing PushT actions with dynamics (see the module docs).
pub struct PushTDynamicWorld {
    mismatch: PushTMismatch,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    /// Spin deceleration per unit of `table_friction` (1/m).
    spin_per_decel: f64,
    world: Option<(PhysicsWorld, RigidBodyHandle, RigidBodyHandle)>,
    pusher: [f64; 2],
    /// Substeps undone by the force cap (or the walls) so far, and substeps run.
    capped: (u64, u64),
}

/// What a substep may be undone to.
#[derive(Clone, Copy)]
struct Snapshot {
    block: Pose,
    linvel: Vector,
    angvel: f32,
}

impl PushTDynamicWorld {
    /// A world with `mismatch` (refused when a field is out of range).
    pub fn new(mismatch: PushTMismatch) -> Result<Self, PushTMismatchError> {
        mismatch.validate()?;
        let (r1, r2) = t_area_moments();
        Ok(PushTDynamicWorld {
            rng: ChaCha8Rng::seed_from_u64(mismatch.seed),
            noise: Normal::new(0.0, mismatch.pusher_noise.max(0.0))?,
            mismatch,
            spin_per_decel: r1 / r2,
            world: None,
            pusher: [0.0; 2],
            capped: (0, 0),
        })
    }

    /// The mismatch this world runs.
    pub fn mismatch(&self) -> &PushTMismatch {
        &self.mismatch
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

    /// The block's mass in this world, kg.
    pub fn block_mass(&self) -> Option<f64> {
        self.world
            .as_ref()
            .map(|(w, body, _)| w.bodies[*body].mass() as f64)
    }

    /// Substeps whose pusher move the force cap (or a wall) shortened or held, and substeps
    /// run, since the world was made.
    pub fn capped_substeps(&self) -> (u64, u64) {
        self.capped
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

fn block_pose(b: &RigidBody) -> Pose2 {
    Pose2::new(
        b.translation().x as f64,
        b.translation().y as f64,
        b.rotation().angle() as f64,
    )
}

/// The pusher at `p`, moved out of the block at `pose` along the block's surface normal to
/// signed distance `to`; `None` when that point is not free (a wall or an obstacle behind).
fn back_off(domain: &PushTDomain, pose: &Pose2, p: [f64; 2], to: f64) -> Option<[f64; 2]> {
    let sd = t_signed_distance(pose, p);
    let h = 1e-5;
    let g = [
        t_signed_distance(pose, [p[0] + h, p[1]]) - t_signed_distance(pose, [p[0] - h, p[1]]),
        t_signed_distance(pose, [p[0], p[1] + h]) - t_signed_distance(pose, [p[0], p[1] - h]),
    ];
    let gn = (g[0] * g[0] + g[1] * g[1]).sqrt().max(1e-12);
    let push = to - sd;
    let out = [p[0] + g[0] / gn * push, p[1] + g[1] / gn * push];
    domain.pusher_free(out).then_some(out)
}

/// Coulomb table friction on the block for one substep (see the module docs).
fn table_friction(b: &mut RigidBody, decel: f64, spin_decel: f64, dt: f64) {
    if decel <= 0.0 {
        return;
    }
    let v = b.linvel();
    let speed = (v.x as f64).hypot(v.y as f64);
    let keep = if speed > 0.0 {
        ((speed - decel * dt).max(0.0) / speed) as f32
    } else {
        0.0
    };
    b.set_linvel(Vector::new(v.x * keep, v.y * keep), true);
    let w = b.angvel() as f64;
    let w2 = w.signum() * (w.abs() - spin_decel * dt).max(0.0);
    b.set_angvel(w2 as f32, true);
}

/// The displacement `d` from `from`, cut where a guarded move stops: the noisy path stops at
/// its last free point (a wall or an obstacle stops the pusher; the planner's commanded path
/// was free in the model).
fn guarded_move(domain: &PushTDomain, from: [f64; 2], d: [f64; 2]) -> [f64; 2] {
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
    [reach * d[0], reach * d[1]]
}

/// The constants of one action's substeps: the step, the table friction's linear and spin
/// decelerations, the pusher radius and the penetration tolerance.
#[derive(Clone, Copy)]
struct SubstepParams {
    dt: f64,
    decel: f64,
    spin: f64,
    r: f64,
    tol: f64,
}

/// One force-capped substep of the pusher from `at` towards `want` (see the module docs):
/// the move, else half of it, else a quarter, else hold; counts the substep and, when cut,
/// the cut in `capped`. Returns where the pusher ended.
fn capped_substep(
    domain: &PushTDomain,
    sim: &mut (PhysicsWorld, RigidBodyHandle, RigidBodyHandle),
    at: [f64; 2],
    mut want: [f64; 2],
    sp: &SubstepParams,
    capped: &mut (u64, u64),
) -> [f64; 2] {
    let SubstepParams {
        dt,
        decel,
        spin,
        r,
        tol,
    } = *sp;
    let (world, body, tip) = sim;
    let (body, tip) = (*body, *tip);
    let b = &world.bodies[body];
    let snap = Snapshot {
        block: *b.position(),
        linvel: b.linvel(),
        angvel: b.angvel(),
    };
    capped.1 += 1;
    // Force cap, checked after the substep: try the move, then half of it, then a
    // quarter, else hold.
    let mut tries = 0;
    loop {
        let b = &mut world.bodies[body];
        table_friction(b, decel, spin, dt);
        world.bodies[tip]
            .set_next_kinematic_translation(Vector::new(want[0] as f32, want[1] as f32));
        world.step();
        let pose = block_pose(&world.bodies[body]);
        let mut bad = matches!(
            domain.violation(&PushTState {
                pusher: want,
                block: pose,
            }),
            Some(Violation::BlockInWall(_) | Violation::BlockInObstacle(..))
        );
        if !bad && t_signed_distance(&pose, want) < r - tol {
            // The pusher ended deeper in the block than the cap allows (the block
            // turned into it, or did not give way): it yields along the surface
            // normal where it is free to, else the substep is undone.
            match back_off(domain, &pose, want, r - tol / 2.0) {
                Some(out) => {
                    want = out;
                    world.bodies[tip]
                        .set_translation(Vector::new(want[0] as f32, want[1] as f32), true);
                }
                None => bad = true,
            }
        }
        if !bad {
            break;
        }
        // Undo the substep.
        let b = &mut world.bodies[body];
        b.set_position(snap.block, true);
        b.set_linvel(snap.linvel, true);
        b.set_angvel(snap.angvel, true);
        world.bodies[tip].set_translation(Vector::new(at[0] as f32, at[1] as f32), true);
        tries += 1;
        if tries == 1 {
            capped.0 += 1;
        }
        if tries == 3 {
            // Hold: the pusher stays, the block stops where it was (the state before
            // the substep, which was valid: so every state the world reports is).
            let b = &mut world.bodies[body];
            b.set_linvel(Vector::new(0.0, 0.0), true);
            b.set_angvel(0.0, true);
            want = at;
            break;
        }
        want = [
            at[0] + 0.5 * (want[0] - at[0]),
            at[1] + 0.5 * (want[1] - at[1]),
        ];
    }
    want
}

impl ExecutionWorld<PushTDomain> for PushTDynamicWorld {
    fn describe(&self) -> String {
        let m = &self.mismatch;
        format!(
            "rapier2d dynamic (pusher-T friction x{:.3}, mass x{:.3}, table friction {} m/s^2, damping {}/{} 1/s, stick radius {}, pusher noise {} m, lag {} s)",
            m.friction_scale,
            m.density_scale,
            m.table_friction,
            m.linear_damping,
            m.angular_damping,
            m.pusher_radius
                .map_or_else(|| "the model's".to_string(), |r| format!("{r} m")),
            m.pusher_noise,
            m.pusher_lag_s
        )
    }

    fn reset(&mut self, domain: &PushTDomain, start: &PushTState) -> PushTState {
        let cfg = domain.config();
        let m = &self.mismatch;
        let p = super::physics::PhysicsParams {
            pusher_radius: m.pusher_radius.unwrap_or(cfg.physics.pusher_radius),
            ..cfg.physics.clone()
        };
        self.world = Some(build_world(
            &p,
            cfg.workspace,
            &cfg.obstacles,
            start.block,
            start.pusher,
            &BlockBody {
                friction: cfg.physics.friction * m.friction_scale,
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
        if self.world.is_none() {
            return Err(ExecutionError::InvalidAction("execute before reset".into()));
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
        let d = guarded_move(domain, from, d);
        let substeps = cfg.physics.substeps;
        let dt = cfg.physics.dt;
        let (r, tol) = (cfg.physics.pusher_radius, cfg.penetration_tolerance);
        let mis = &self.mismatch;
        let alpha = if mis.pusher_lag_s > 0.0 {
            dt / (mis.pusher_lag_s + dt)
        } else {
            1.0
        };
        let (decel, spin) = (mis.table_friction, mis.table_friction * self.spin_per_decel);
        let sp = SubstepParams {
            dt,
            decel,
            spin,
            r,
            tol,
        };
        let sim = self.world.as_mut().expect("checked above");
        let mut at = from;
        for k in 1..=substeps {
            let f = k as f64 / substeps as f64;
            let target = [from[0] + f * d[0], from[1] + f * d[1]];
            // The lagged pusher moves a share `alpha` of the way to the target (along the
            // guarded segment, so it stays free).
            let want = [
                at[0] + alpha * (target[0] - at[0]),
                at[1] + alpha * (target[1] - at[1]),
            ];
            at = capped_substep(domain, sim, at, want, &sp, &mut self.capped);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mismatch_out_of_range_is_refused_by_field() {
        let wide = PushTMismatch {
            pusher_radius: Some(0.1),
            ..PushTMismatch::default()
        };
        let e = PushTDynamicWorld::new(wide).err().expect("refused");
        assert!(matches!(e, PushTMismatchError::PusherRadius(r) if r == 0.1));
        assert_eq!(
            e.to_string(),
            "pusher_radius must be in (0, 0.05] m, got 0.1"
        );
        let frozen = PushTMismatch {
            friction_scale: 0.0,
            ..PushTMismatch::default()
        };
        assert!(matches!(frozen.validate(), Err(PushTMismatchError::Scale)));
        let lagging = PushTMismatch {
            pusher_lag_s: -1.0,
            ..PushTMismatch::default()
        };
        assert!(matches!(
            lagging.validate(),
            Err(PushTMismatchError::Negative)
        ));
    }
}
