//! The hand-made proposer of the Panda domain (no network), in the style of the toy one.
//!
//! It reads only the observation (layout of [`super`]): the mean action is the damped
//! least-squares joint step that moves the TCP straight at a target (scaled so its largest joint
//! moves a full step); samples add Gaussian noise (`noise` per joint, in action units), and a
//! fraction `uniform_fraction` is uniform in `[-1, 1]^7`.
//!
//! Without a workspace field ([`PandaHandProposer::new`]) the target is the goal and
//! `Q(s, a) = |a * max_step| + cost_per_metre * max(0, |goal - tcp(q + a * max_step)| -
//! goal_tolerance)`: obstacle-blind. With the domain's voxel BFS field
//! ([`PandaHandProposer::for_domain`]) the target is a few voxels down the field's descent and
//! the straight-line distance in Q is replaced by the field's distance: a hand-made stand-in for
//! a trained critic that knows the shelf (it still knows nothing of the arm's links).

use super::kinematics::{position_jacobian, tcp_position, DOF};
use super::{PandaConfig, OBSERVATION_DIM};
use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// See the module docs.
#[derive(Clone, Debug)]
pub struct PandaHandProposer {
    /// The domain's parameters (step, tolerance, cost per metre).
    pub config: PandaConfig,
    /// Standard deviation of the per-joint noise, action units.
    pub noise: f64,
    /// Fraction of uniformly random samples.
    pub uniform_fraction: f64,
    /// The workspace distance field, if any (obstacle-aware mode).
    pub field: Option<std::sync::Arc<super::heuristic::VoxelHeuristic>>,
}

impl PandaHandProposer {
    /// A proposer matched to `config` with noise 0.5 and a quarter of the samples uniform.
    pub fn new(config: PandaConfig) -> Self {
        PandaHandProposer {
            config,
            noise: 0.5,
            uniform_fraction: 0.25,
            field: None,
        }
    }

    /// The obstacle-aware proposer of `domain` (its parameters and its voxel field).
    pub fn for_domain(domain: &super::PandaDomain) -> Self {
        PandaHandProposer {
            field: Some(domain.voxel_heuristic()),
            ..PandaHandProposer::new(domain.config().clone())
        }
    }

    fn distance(&self, p: DVec3, goal: DVec3) -> f64 {
        match &self.field {
            Some(f) => f.distance(p),
            None => (goal - p).length(),
        }
    }

    fn split(o: &[f32]) -> ([f64; DOF], DVec3) {
        let q = std::array::from_fn(|i| o[i] as f64);
        (q, DVec3::new(o[10] as f64, o[11] as f64, o[12] as f64))
    }

    /// The greedy action: DLS step towards the goal, largest joint at a full step.
    pub fn mean_action(&self, q: &[f64; DOF], goal: DVec3) -> [f64; DOF] {
        let tcp = tcp_position(q);
        let target = match &self.field {
            Some(f) => f.descent_target(tcp, 3),
            None => goal,
        };
        let e = target - tcp;
        let j = position_jacobian(q);
        let mut jjt = DMat3::from_diagonal(DVec3::splat(1e-3));
        for c in &j {
            jjt += DMat3::from_cols(*c * c.x, *c * c.y, *c * c.z);
        }
        let y = jjt.inverse() * e;
        let dq: [f64; DOF] = std::array::from_fn(|i| j[i].dot(y));
        let max = dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // Do not overshoot: a step of at most the joint motion DLS asks for.
        let scale = if max > 0.0 {
            (max / self.config.max_step).min(1.0) / max
        } else {
            0.0
        };
        std::array::from_fn(|i| dq[i] * scale)
    }

    fn q_of(&self, q: &[f64; DOF], goal: DVec3, a: &[f64; DOF]) -> f64 {
        let next: [f64; DOF] =
            std::array::from_fn(|i| q[i] + a[i].clamp(-1.0, 1.0) * self.config.max_step);
        let step = (0..DOF)
            .map(|i| (next[i] - q[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        step + self.config.cost_per_metre
            * (self.distance(tcp_position(&next), goal) - self.config.goal_tolerance).max(0.0)
    }
}

impl Proposer for PandaHandProposer {
    fn name(&self) -> &str {
        "panda-hand"
    }
    fn observation_dim(&self) -> usize {
        OBSERVATION_DIM
    }
    fn action_dim(&self) -> usize {
        DOF
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let normal = Normal::new(0.0, self.noise.max(0.0))
            .map_err(|e| PolicyError::Backend(format!("bad noise: {e}")))?;
        let mut actions = Vec::with_capacity(req.batch * req.k * DOF);
        let mut qs = Vec::with_capacity(req.batch * req.k);
        for b in 0..req.batch {
            let (q, goal) =
                Self::split(&req.observations[b * OBSERVATION_DIM..(b + 1) * OBSERVATION_DIM]);
            let mean = self.mean_action(&q, goal);
            let mut rng = ChaCha8Rng::seed_from_u64(req.seeds[b]);
            for j in 0..req.k {
                let a: [f64; DOF] = if j == 0 && req.include_mean {
                    mean
                } else if rng.random::<f64>() < self.uniform_fraction {
                    std::array::from_fn(|_| rng.random_range(-1.0..=1.0))
                } else {
                    std::array::from_fn(|i| (mean[i] + normal.sample(&mut rng)).clamp(-1.0, 1.0))
                };
                actions.extend(a.iter().map(|v| *v as f32));
                qs.push(self.q_of(&q, goal, &a) as f32);
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: DOF,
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
        for b in 0..batch {
            let (q, goal) =
                Self::split(&observations[b * OBSERVATION_DIM..(b + 1) * OBSERVATION_DIM]);
            for j in 0..n {
                let a: [f64; DOF] = std::array::from_fn(|i| actions[(b * n + j) * DOF + i] as f64);
                out.push(self.q_of(&q, goal, &a) as f32);
            }
        }
        Ok(out)
    }
}
