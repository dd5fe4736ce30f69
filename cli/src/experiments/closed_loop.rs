//! Closed-loop episodes of any algorithm: the [`Replanner`] with [`run_algorithm`] as its
//! planner, in each domain's execution world.

use pachs::domain::execution::{ExecutionWorld, ModelWorld};
use pachs::domain::panda::execution::{PandaMismatch, PandaMismatchError, PandaTrackingWorld};
use pachs::domain::panda::PandaDomain;
use pachs::domain::pusht::execution::{PushTDynamicWorld, PushTMismatch, PushTMismatchError};
use pachs::domain::pusht::PushTDomain;
use pachs::domain::Domain;
use pachs::policy::ProposerHandle;
use pachs::replan::{EpisodeReport, ReplanConfig, ReplanError, Replanner};
use pachs::search::mix_seed;
use pachs::search::{run_algorithm_warm, AlgoParams, Algorithm};
use serde::{Deserialize, Serialize};

/// Which execution world a closed-loop episode runs in (`--world`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WorldChoice {
    /// The planning model itself (no mismatch): closed loop reproduces open loop.
    None,
    /// The default: PushT as ManiSkill's PushT-v1 ([`PushTMismatch::maniskill`]); Panda-Shelf's
    /// joint-noise world ([`PandaMismatch::default`]).
    Maniskill,
    /// A harder mismatch: [`PushTMismatch::harsh`]; Panda-Shelf with twice the joint noise.
    Harsh,
    /// The project's first PushT world ([`PushTMismatch::perturbed`], viscous table friction);
    /// Panda-Shelf's joint-noise world.
    Perturbed,
    /// PushT with a given mismatch.
    PushT(PushTMismatch),
    /// Panda-Shelf with a given mismatch.
    Panda(PandaMismatch),
}

impl std::str::FromStr for WorldChoice {
    type Err = pachs::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "none" => Ok(WorldChoice::None),
            "maniskill" => Ok(WorldChoice::Maniskill),
            "harsh" => Ok(WorldChoice::Harsh),
            "perturbed" => Ok(WorldChoice::Perturbed),
            _ => Err(pachs::util::UnknownName::new(
                "world",
                s,
                "none, maniskill, harsh, perturbed",
            )),
        }
    }
}

impl WorldChoice {
    /// The named worlds, mildest first.
    pub const PRESETS: [WorldChoice; 4] = [
        WorldChoice::None,
        WorldChoice::Maniskill,
        WorldChoice::Perturbed,
        WorldChoice::Harsh,
    ];

    /// The CLI / result-file name.
    pub fn name(&self) -> &'static str {
        match self {
            WorldChoice::None => "none",
            WorldChoice::Maniskill => "maniskill",
            WorldChoice::Harsh => "harsh",
            WorldChoice::Perturbed => "perturbed",
            WorldChoice::PushT(_) | WorldChoice::Panda(_) => "custom",
        }
    }
}

/// Why [`pusht_world`] or [`panda_world`] made no world.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WorldError {
    /// A Panda-Shelf mismatch ([`WorldChoice::Panda`]) given for PushT.
    #[error("a Panda mismatch given for PushT")]
    PandaMismatchForPushT,
    /// A PushT mismatch ([`WorldChoice::PushT`]) given for Panda-Shelf.
    #[error("a PushT mismatch given for Panda-Shelf")]
    PushTMismatchForPanda,
    /// The PushT mismatch was refused.
    #[error(transparent)]
    PushT(#[from] PushTMismatchError),
    /// The Panda-Shelf mismatch was refused.
    #[error(transparent)]
    Panda(#[from] PandaMismatchError),
}

/// The message, for a front end that reports errors as text (the CLI's `?`).
impl From<WorldError> for String {
    fn from(e: WorldError) -> String {
        e.to_string()
    }
}

/// The PushT world for `choice`, its noise seeded with `seed`.
pub fn pusht_world(
    choice: &WorldChoice,
    seed: u64,
) -> Result<Box<dyn ExecutionWorld<PushTDomain>>, WorldError> {
    let m = match choice {
        WorldChoice::None => return Ok(Box::new(ModelWorld::new())),
        WorldChoice::Maniskill => PushTMismatch::maniskill(),
        WorldChoice::Harsh => PushTMismatch::harsh(),
        WorldChoice::Perturbed => PushTMismatch::perturbed(),
        WorldChoice::PushT(m) => m.clone(),
        WorldChoice::Panda(_) => return Err(WorldError::PandaMismatchForPushT),
    };
    Ok(Box::new(PushTDynamicWorld::new(PushTMismatch {
        seed,
        ..m
    })?))
}

/// The Panda-Shelf world for `choice`, its noise seeded with `seed`.
pub fn panda_world(
    choice: &WorldChoice,
    seed: u64,
) -> Result<Box<dyn ExecutionWorld<PandaDomain>>, WorldError> {
    let m = match choice {
        WorldChoice::None => return Ok(Box::new(ModelWorld::new())),
        WorldChoice::Maniskill | WorldChoice::Perturbed => PandaMismatch::default(),
        WorldChoice::Harsh => PandaMismatch {
            joint_noise: 2.0 * PandaMismatch::default().joint_noise,
            ..PandaMismatch::default()
        },
        WorldChoice::Panda(m) => m.clone(),
        WorldChoice::PushT(_) => return Err(WorldError::PushTMismatchForPanda),
    };
    Ok(Box::new(PandaTrackingWorld::new(PandaMismatch {
        seed,
        ..m
    })?))
}

/// One closed-loop episode of `algo` on `domain` in `world`. The first plan searches with
/// `params.seed`, plan `i > 0` with `mix_seed(params.seed, i)`, so replanning samples afresh and
/// a run repeats.
pub fn episode<D: Domain>(
    domain: &D,
    world: &mut dyn ExecutionWorld<D>,
    algo: Algorithm,
    params: &AlgoParams,
    proposer: &dyn ProposerHandle,
    replan: &ReplanConfig,
) -> Result<EpisodeReport, ReplanError> {
    let replanner = Replanner::new(replan.clone())?;
    let mut i = 0u64;
    replanner.run_warm(domain, &mut WorldRef(world), |rooted, budget, warm| {
        // The first plan searches with the run's own seed (as open loop does).
        let p = AlgoParams {
            seed: if i == 0 {
                params.seed
            } else {
                mix_seed(params.seed, i)
            },
            ..params.clone()
        };
        i += 1;
        run_algorithm_warm(algo, &p, rooted, proposer, budget, warm)
    })
}

/// A `&mut dyn ExecutionWorld` as a sized world.
struct WorldRef<'a, D: Domain>(&'a mut dyn ExecutionWorld<D>);

impl<D: Domain> ExecutionWorld<D> for WorldRef<'_, D> {
    fn describe(&self) -> String {
        self.0.describe()
    }
    fn reset(&mut self, domain: &D, start: &D::State) -> D::State {
        self.0.reset(domain, start)
    }
    fn execute(
        &mut self,
        domain: &D,
        action: &[f32],
    ) -> Result<(D::State, f64), pachs::domain::execution::ExecutionError> {
        self.0.execute(domain, action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mismatch_of_the_other_domain_or_out_of_range_is_refused() {
        let panda = WorldChoice::Panda(PandaMismatch::default());
        let e = pusht_world(&panda, 0).err().expect("refused");
        assert!(matches!(e, WorldError::PandaMismatchForPushT));
        assert_eq!(e.to_string(), "a Panda mismatch given for PushT");
        let e = panda_world(&WorldChoice::PushT(PushTMismatch::default()), 0)
            .err()
            .expect("refused");
        assert!(matches!(e, WorldError::PushTMismatchForPanda));
        let noisy = WorldChoice::Panda(PandaMismatch {
            joint_noise: f64::NAN,
            ..PandaMismatch::default()
        });
        let e = panda_world(&noisy, 0).err().expect("refused");
        assert!(matches!(
            e,
            WorldError::Panda(PandaMismatchError::JointNoise(_))
        ));
        assert_eq!(e.to_string(), "joint_noise must be finite and non-negative");
        let e = "viscous".parse::<WorldChoice>().unwrap_err();
        assert_eq!(e.name, "viscous");
        assert_eq!(
            e.to_string(),
            "unknown world `viscous` (none, maniskill, harsh, perturbed)"
        );
    }
}
