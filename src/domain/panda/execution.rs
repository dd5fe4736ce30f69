//! Panda-Shelf's execution world: joint tracking noise.
//!
//! A position-controlled arm does not land exactly on the commanded configuration. Here every
//! executed step lands on the commanded configuration plus Gaussian noise per joint (clamped to
//! the joint limits), and the motion actually executed (from the current configuration to the
//! one reached) is collision-checked in the execution world's scene, which is the planning
//! scene unless another is given (e.g. with an obstacle the planner was not told about).
//!
//! **The default mismatch** ([`PandaMismatch::default`]): 0.005 rad per joint (about 0.3
//! degrees; at the Panda's reach of 0.85 m, a few millimetres at the hand: the order of a
//! commercial arm's repeatability under load, and a tenth of the 0.05 rad maximum step).

use super::kinematics::{DOF, Q_MAX, Q_MIN};
use super::PandaDomain;
use crate::domain::execution::{ExecutionError, ExecutionWorld};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// How the executed configuration differs from the commanded one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PandaMismatch {
    /// Standard deviation of the tracking noise, radians per joint and step.
    pub joint_noise: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for PandaMismatch {
    fn default() -> Self {
        PandaMismatch {
            joint_noise: 0.005,
            seed: 0,
        }
    }
}

/// Why a [`PandaMismatch`] was refused ([`PandaTrackingWorld::new`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PandaMismatchError {
    /// A joint noise that is not finite and non-negative (the value given).
    #[error("joint_noise must be finite and non-negative")]
    JointNoise(f64),
    /// The noise's distribution could not be made.
    #[error(transparent)]
    Noise(#[from] rand_distr::NormalError),
}

/// Executes Panda-Shelf actions with joint tracking noise, collision-checked in `scene_domain`
/// (see the module docs).
pub struct PandaTrackingWorld {
    mismatch: PandaMismatch,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    q: [f64; DOF],
    scene: Option<PandaDomain>,
}

impl PandaTrackingWorld {
    /// A world with `mismatch`, checking collisions in the planning domain's own scene.
    pub fn new(mismatch: PandaMismatch) -> Result<Self, PandaMismatchError> {
        if !(mismatch.joint_noise.is_finite() && mismatch.joint_noise >= 0.0) {
            return Err(PandaMismatchError::JointNoise(mismatch.joint_noise));
        }
        Ok(PandaTrackingWorld {
            rng: ChaCha8Rng::seed_from_u64(mismatch.seed),
            noise: Normal::new(0.0, mismatch.joint_noise)?,
            mismatch,
            q: [0.0; DOF],
            scene: None,
        })
    }

    /// Checks collisions in `scene` (another scene than the planner's, e.g. with an unseen
    /// obstacle) instead of the planning domain's.
    pub fn with_scene(mut self, scene: PandaDomain) -> Self {
        self.scene = Some(scene);
        self
    }
}

impl ExecutionWorld<PandaDomain> for PandaTrackingWorld {
    fn describe(&self) -> String {
        format!(
            "joint tracking noise {} rad{}",
            self.mismatch.joint_noise,
            if self.scene.is_some() {
                ", own scene"
            } else {
                ""
            }
        )
    }

    fn reset(&mut self, _domain: &PandaDomain, start: &[f64; DOF]) -> [f64; DOF] {
        self.q = *start;
        *start
    }

    fn execute(
        &mut self,
        domain: &PandaDomain,
        action: &[f32],
    ) -> Result<([f64; DOF], f64), ExecutionError> {
        if action.len() != DOF || !action.iter().all(|v| v.is_finite()) {
            return Err(ExecutionError::InvalidAction(format!("{action:?}")));
        }
        let step = domain.config().max_step;
        let reached: [f64; DOF] = std::array::from_fn(|i| {
            let commanded = self.q[i] + (action[i] as f64).clamp(-1.0, 1.0) * step;
            (commanded + self.noise.sample(&mut self.rng)).clamp(Q_MIN[i], Q_MAX[i])
        });
        let scene = self.scene.as_ref().unwrap_or(domain);
        if !scene.segment_valid(&self.q, &reached) {
            return Err(ExecutionError::Collision(format!(
                "the executed motion to {reached:?} collides"
            )));
        }
        let cost = (0..DOF)
            .map(|i| (reached[i] - self.q[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        self.q = reached;
        Ok((reached, cost))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_negative_joint_noise_is_refused() {
        let e = PandaTrackingWorld::new(PandaMismatch {
            joint_noise: -0.1,
            ..PandaMismatch::default()
        })
        .err()
        .expect("refused");
        assert!(matches!(e, PandaMismatchError::JointNoise(n) if n == -0.1));
        assert_eq!(e.to_string(), "joint_noise must be finite and non-negative");
    }
}
