//! The hand-made proposer of PushT (no network): a scripted pushing policy plus noise.
//!
//! It reads only the observation (layout of [`super`]). The mean action: choose the push that
//! moves the block towards the goal (direction `u` from the block to the goal, or sideways
//! along the crossbar when only the yaw is off), the contact point behind the block opposite to
//! `u`, shifted sideways to turn the block towards the goal's yaw; move the pusher to that point
//! (around the block, not through it), then push along `u`. Samples add Gaussian noise to the
//! direction (`angle_noise`), and a fraction `uniform_fraction` is uniform in direction. `Q(s,
//! a)` = the step's cost + the domain heuristic's pose term + the pusher's distance from the
//! chosen contact point after the step, in steps: a crude, obstacle-blind stand-in for a critic.

use super::geometry::{support, t_signed_distance, wrap_angle, Pose2};
use super::{PushTConfig, OBSERVATION_DIM};
use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// See the module docs.
#[derive(Clone, Debug)]
pub struct PushTHandProposer {
    /// Pusher displacement of a unit action.
    pub max_displacement: f64,
    /// Pusher radius.
    pub pusher_radius: f64,
    /// Rotation weight of the pose distance.
    pub rotation_radius: f64,
    /// Standard deviation of the direction noise, radians.
    pub angle_noise: f64,
    /// Fraction of samples with a uniform direction.
    pub uniform_fraction: f64,
}

impl PushTHandProposer {
    /// A proposer matched to `cfg`.
    pub fn new(cfg: &PushTConfig) -> Self {
        PushTHandProposer {
            max_displacement: cfg.max_displacement,
            pusher_radius: cfg.physics.pusher_radius,
            rotation_radius: cfg.rotation_radius,
            angle_noise: 0.5,
            uniform_fraction: 0.25,
        }
    }

    fn parse(o: &[f32]) -> ([f64; 2], Pose2, Pose2) {
        let f = |i: usize| o[i] as f64;
        (
            [f(0), f(1)],
            Pose2::new(f(2), f(3), f(5).atan2(f(4))),
            Pose2::new(f(6), f(7), f(9).atan2(f(8))),
        )
    }

    /// The push: its direction `u`, its lateral offset from the block origin (along
    /// `perp(u)`), and the contact point (where the pusher touches the T when it moves along `u`
    /// on that line), or `None` when the line misses the T.
    pub fn plan_push(&self, block: &Pose2, goal: &Pose2) -> ([f64; 2], [f64; 2]) {
        let (dx, dy) = (goal.x - block.x, goal.y - block.y);
        let dist = (dx * dx + dy * dy).sqrt();
        let yaw_err = wrap_angle(goal.yaw - block.yaw);
        let (u, mut lateral) = if dist > 0.015 {
            // Push towards the goal, off-centre to turn: a push along u from a point offset by
            // `lateral` along perp(u) turns the block by -sign(lateral).
            ([dx / dist, dy / dist], (-0.06 * yaw_err).clamp(-0.05, 0.05))
        } else {
            // Close enough in position: push the crossbar's end sideways to turn in place.
            let ax = [block.yaw.cos(), block.yaw.sin()];
            let s = if yaw_err >= 0.0 { 1.0 } else { -1.0 };
            ([ax[1] * s, -ax[0] * s], 0.07)
        };
        let perp = [-u[1], u[0]];
        // March along the push line from behind the block until the pusher would touch the T;
        // shrink the offset until the line hits it.
        for _ in 0..6 {
            let mut along = -0.25;
            while along < 0.25 {
                let p = [
                    block.x + u[0] * along + perp[0] * lateral,
                    block.y + u[1] * along + perp[1] * lateral,
                ];
                if t_signed_distance(block, p) < self.pusher_radius + 0.003 {
                    let back = along - 0.002;
                    return (
                        [
                            block.x + u[0] * back + perp[0] * lateral,
                            block.y + u[1] * back + perp[1] * lateral,
                        ],
                        u,
                    );
                }
                along += 0.002;
            }
            lateral *= 0.5;
        }
        let back = support(block, [-u[0], -u[1]]) + self.pusher_radius + 0.004;
        ([block.x - u[0] * back, block.y - u[1] * back], u)
    }

    /// The greedy action (a unit-box action) for an observation.
    pub fn mean_action(&self, pusher: [f64; 2], block: &Pose2, goal: &Pose2) -> [f64; 2] {
        let (contact, u) = self.plan_push(block, goal);
        let perp = [-u[1], u[0]];
        let rel = |p: [f64; 2]| {
            [
                (p[0] - block.x) * u[0] + (p[1] - block.y) * u[1],
                (p[0] - block.x) * perp[0] + (p[1] - block.y) * perp[1],
            ]
        };
        let (pc, pp) = (rel(contact), rel(pusher));
        let m = self.max_displacement;
        // On the push line, behind the contact (or pushing already): push, correcting sideways.
        if (pp[1] - pc[1]).abs() < 0.006 && pp[0] <= pc[0] + 0.004 && pp[0] >= pc[0] - 0.012 {
            let side = ((pc[1] - pp[1]) / m).clamp(-0.3, 0.3);
            let v = [u[0] + perp[0] * side, u[1] + perp[1] * side];
            let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
            return [v[0] / n, v[1] / n];
        }
        let (cx, cy) = (contact[0] - pusher[0], contact[1] - pusher[1]);
        let gap = (cx * cx + cy * cy).sqrt().max(1e-9);
        // Head for the contact point; if the straight way passes through the block, go around
        // it (tangentially, on the contact point's side).
        let straight = [cx / gap, cy / gap];
        let step = m.min(gap);
        let clear = (1..=4).all(|k| {
            let t = step * k as f64 / 4.0;
            t_signed_distance(
                block,
                [pusher[0] + straight[0] * t, pusher[1] + straight[1] * t],
            ) > self.pusher_radius + 0.004
        });
        let dir = if clear {
            straight
        } else {
            let (rx, ry) = (pusher[0] - block.x, pusher[1] - block.y);
            let rn = (rx * rx + ry * ry).sqrt().max(1e-9);
            let s = if rx * cy - ry * cx >= 0.0 { 1.0 } else { -1.0 };
            let v = [-ry / rn * s + 0.6 * rx / rn, rx / rn * s + 0.6 * ry / rn];
            let vn = (v[0] * v[0] + v[1] * v[1]).sqrt();
            [v[0] / vn, v[1] / vn]
        };
        let scale = if clear { (gap / m).min(1.0) } else { 1.0 };
        [dir[0] * scale, dir[1] * scale]
    }

    fn q_of(&self, pusher: [f64; 2], block: &Pose2, goal: &Pose2, a: [f64; 2]) -> f64 {
        let m = self.max_displacement;
        let d = [a[0].clamp(-1.0, 1.0) * m, a[1].clamp(-1.0, 1.0) * m];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let next = [pusher[0] + d[0], pusher[1] + d[1]];
        let (contact, u) = self.plan_push(block, goal);
        let gap = ((contact[0] - next[0]).powi(2) + (contact[1] - next[1]).powi(2)).sqrt();
        // A push from the contact point along u is progress: credit what it moves the block.
        let at_contact =
            ((contact[0] - pusher[0]).powi(2) + (contact[1] - pusher[1]).powi(2)).sqrt() < 0.01;
        let progress = if at_contact {
            (d[0] * u[0] + d[1] * u[1]).max(0.0)
        } else {
            0.0
        };
        let pose = ((goal.x - block.x).powi(2) + (goal.y - block.y).powi(2)).sqrt()
            + self.rotation_radius * wrap_angle(goal.yaw - block.yaw).abs();
        1.0 + len / m + (2.0 * (pose - progress).max(0.0) + gap) / m
    }
}

impl Proposer for PushTHandProposer {
    fn name(&self) -> &str {
        "pusht-hand"
    }
    fn observation_dim(&self) -> usize {
        OBSERVATION_DIM
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let normal = Normal::new(0.0, self.angle_noise.max(0.0))
            .map_err(|e| PolicyError::Backend(format!("bad angle noise: {e}")))?;
        let mut actions = Vec::with_capacity(req.batch * req.k * 2);
        let mut qs = Vec::with_capacity(req.batch * req.k);
        for i in 0..req.batch {
            let (pusher, block, goal) =
                Self::parse(&req.observations[i * OBSERVATION_DIM..(i + 1) * OBSERVATION_DIM]);
            let mean = self.mean_action(pusher, &block, &goal);
            let heading = mean[1].atan2(mean[0]);
            let mag = (mean[0] * mean[0] + mean[1] * mean[1])
                .sqrt()
                .clamp(0.25, 1.0);
            let mut rng = ChaCha8Rng::seed_from_u64(req.seeds[i]);
            for j in 0..req.k {
                let a = if j == 0 && req.include_mean {
                    mean
                } else {
                    let t = if rng.random::<f64>() < self.uniform_fraction {
                        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)
                    } else {
                        heading + normal.sample(&mut rng)
                    };
                    let m = rng.random_range(0.5..=1.0) * mag;
                    [m * t.cos(), m * t.sin()]
                };
                actions.extend([a[0] as f32, a[1] as f32]);
                qs.push(self.q_of(pusher, &block, &goal, a) as f32);
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 2,
            actions,
            q: qs,
        })
    }
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        let mut out = Vec::with_capacity(batch * n);
        for i in 0..batch {
            let (pusher, block, goal) =
                Self::parse(&observations[i * OBSERVATION_DIM..(i + 1) * OBSERVATION_DIM]);
            for j in 0..n {
                let a = [
                    actions[(i * n + j) * 2] as f64,
                    actions[(i * n + j) * 2 + 1] as f64,
                ];
                out.push(self.q_of(pusher, &block, &goal, a) as f32);
            }
        }
        Ok(out)
    }
}
