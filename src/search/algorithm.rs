//! The algorithm registry: every algorithm by name ([`Algorithm`]), its configuration as one
//! tagged type ([`AlgorithmConfig`]), the flat parameter set a request or a command line gives
//! ([`AlgoParams`], the wire form of `POST /v1/plan`'s `params` and of `pachs plan`'s flags), and
//! one entry point that runs any of them ([`run`]).
//!
//! Every algorithm's `plan` goes through the same driver (`super::drive`): the proposer's and
//! the domain's dimensions checked, the start state checked, the dispatcher's batching
//! statistics recorded over the run, and a solved plan replayed through the domain
//! ([`super::verify_plan`]) before it is reported. Adding an algorithm is a module in
//! `search/`, a variant of [`Algorithm`] and of [`AlgorithmConfig`], and its arm in
//! [`AlgorithmConfig::from_params`] and [`run`].

use super::beam::{BeamConfig, BeamSearch};
use super::epase::{Epase, EpaseConfig};
use super::pachs::{Pachs, PachsConfig};
use super::rollout::{ParallelRollout, ParallelRolloutConfig, SingleRollout, SingleRolloutConfig};
use super::{Budget, SearchError, SearchReport};
use crate::domain::Domain;
use crate::policy::weights::SearchDefaults;
use crate::policy::ProposerHandle;
use serde::{Deserialize, Serialize};

/// The algorithms, by their CLI names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// PACHS (actor proposes, critic ranks, parallel edge search).
    Pachs,
    /// ePA*SE with motion primitives and the hand-made heuristic.
    Epase,
    /// The actor's mean action, step by step.
    SingleRollout,
    /// Sampled rollouts in parallel, with restarts.
    ParallelRollout,
    /// Beam search ranked by Q.
    Beam,
}

impl Algorithm {
    /// Every algorithm, in a fixed order.
    pub const ALL: [Algorithm; 5] = [
        Algorithm::Pachs,
        Algorithm::Epase,
        Algorithm::SingleRollout,
        Algorithm::ParallelRollout,
        Algorithm::Beam,
    ];

    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            Algorithm::Pachs => "pachs",
            Algorithm::Epase => "epase",
            Algorithm::SingleRollout => "single-rollout",
            Algorithm::ParallelRollout => "parallel-rollout",
            Algorithm::Beam => "beam",
        }
    }
}

impl std::fmt::Display for Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Algorithm {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Algorithm::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                crate::util::UnknownName::new(
                    "algorithm",
                    s,
                    "expected one of: pachs, epase, single-rollout, parallel-rollout, beam",
                )
            })
    }
}

/// The parameters of every algorithm in one flat set (what `pachs plan` takes as flags and a
/// plan request as `params`); [`AlgorithmConfig::from_params`] picks one algorithm's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AlgoParams {
    /// Worker threads.
    pub threads: usize,
    /// Actions per expansion (PACHS), samples per beam state (beam).
    pub k: usize,
    /// Heuristic weight (PACHS, ePA*SE).
    pub w: f64,
    /// Seed of every sampling.
    pub seed: u64,
    /// Whether the mean action is always among the K (PACHS, beam).
    pub include_mean: bool,
    /// Beam width.
    pub beam_width: usize,
    /// Horizon of rollouts and beam layers.
    pub horizon: usize,
    /// Most rollouts of the parallel-rollout baseline (`None`: until the budget ends, so every
    /// algorithm of a comparison runs to the same budget).
    pub max_rollouts: Option<u64>,
    /// Per-edge cost added to `g` (PACHS): the critic's training step cost.
    pub step_cost: f64,
    /// Progressive-widening rounds per state (PACHS).
    pub widen: u32,
    /// Asynchronous expansions in flight at once (PACHS; 0: blocking).
    pub in_flight: usize,
    /// Epsilon-greedy exploration (PACHS; 0: pure best-first).
    pub epsilon: f64,
    /// Recovery expansions when OPEN runs empty before the budget (PACHS; default on).
    pub recover: bool,
}

impl Default for AlgoParams {
    fn default() -> Self {
        let p = PachsConfig::default();
        AlgoParams {
            threads: p.threads,
            k: p.k,
            w: p.w,
            seed: p.seed,
            include_mean: p.include_mean,
            beam_width: BeamConfig::default().width,
            horizon: 200,
            max_rollouts: None,
            step_cost: p.step_cost,
            widen: p.widen,
            in_flight: p.in_flight,
            epsilon: p.epsilon,
            recover: p.recover,
        }
    }
}

impl AlgoParams {
    /// These parameters with a model card's search settings applied: its heuristic weight
    /// (kept as it is here when the card names none), its step cost and its widening rounds.
    /// Every search with a loaded model at its card's settings goes through it (`plan`,
    /// `serve`, `bench`, `experiments`, the suite, `demo` and `render`; `demos` takes the card's
    /// step cost and widening and its own `--w`); `std_scale` and the ensemble belong to the
    /// proposer, not here.
    pub fn with_card(self, card: &SearchDefaults) -> Self {
        AlgoParams {
            w: card.w.unwrap_or(self.w),
            step_cost: card.step_cost,
            widen: card.widen,
            ..self
        }
    }
}

/// One algorithm with its configuration (JSON: `{"algorithm": "pachs", "threads": 2, ...}`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "algorithm", rename_all = "kebab-case")]
pub enum AlgorithmConfig {
    /// [`Pachs`].
    Pachs(PachsConfig),
    /// [`Epase`].
    Epase(EpaseConfig),
    /// [`SingleRollout`].
    SingleRollout(SingleRolloutConfig),
    /// [`ParallelRollout`].
    ParallelRollout(ParallelRolloutConfig),
    /// [`BeamSearch`].
    Beam(BeamConfig),
}

impl AlgorithmConfig {
    /// `algo`'s configuration from the flat parameter set (the one place that maps the two).
    pub fn from_params(algo: Algorithm, p: &AlgoParams) -> Self {
        match algo {
            Algorithm::Pachs => AlgorithmConfig::Pachs(PachsConfig {
                threads: p.threads,
                k: p.k,
                w: p.w,
                seed: p.seed,
                include_mean: p.include_mean,
                step_cost: p.step_cost,
                widen: p.widen,
                in_flight: p.in_flight,
                epsilon: p.epsilon,
                recover: p.recover,
            }),
            Algorithm::Epase => AlgorithmConfig::Epase(EpaseConfig {
                threads: p.threads,
                w: p.w,
            }),
            Algorithm::SingleRollout => {
                AlgorithmConfig::SingleRollout(SingleRolloutConfig { horizon: p.horizon })
            }
            Algorithm::ParallelRollout => AlgorithmConfig::ParallelRollout(ParallelRolloutConfig {
                threads: p.threads,
                horizon: p.horizon,
                max_rollouts: p.max_rollouts,
                seed: p.seed,
            }),
            Algorithm::Beam => AlgorithmConfig::Beam(BeamConfig {
                width: p.beam_width,
                k: p.k,
                horizon: p.horizon,
                threads: p.threads,
                seed: p.seed,
                include_mean: p.include_mean,
                g_weight: 0.0,
            }),
        }
    }

    /// Which algorithm this configures.
    pub fn algorithm(&self) -> Algorithm {
        match self {
            AlgorithmConfig::Pachs(_) => Algorithm::Pachs,
            AlgorithmConfig::Epase(_) => Algorithm::Epase,
            AlgorithmConfig::SingleRollout(_) => Algorithm::SingleRollout,
            AlgorithmConfig::ParallelRollout(_) => Algorithm::ParallelRollout,
            AlgorithmConfig::Beam(_) => Algorithm::Beam,
        }
    }
}

/// Runs the configured algorithm on `domain` (ePA*SE ignores `proposer`). `warm` is PACHS's
/// warm start ([`Pachs::plan_warm`]: actions from the start with the cost-to-go each was
/// ranked by, e.g. the rest of a previous plan); the other algorithms ignore it.
pub fn run<D: Domain>(
    config: &AlgorithmConfig,
    domain: &D,
    proposer: &dyn ProposerHandle,
    budget: &Budget,
    warm: &[(Vec<f32>, f64)],
) -> Result<SearchReport<D::State>, SearchError> {
    match config {
        AlgorithmConfig::Pachs(c) => {
            Pachs::new(c.clone())?.plan_warm(domain, proposer, budget, warm)
        }
        AlgorithmConfig::Epase(c) => Epase::new(c.clone())?.plan(domain, budget),
        AlgorithmConfig::SingleRollout(c) => {
            SingleRollout::new(c.clone())?.plan(domain, proposer, budget)
        }
        AlgorithmConfig::ParallelRollout(c) => {
            ParallelRollout::new(c.clone())?.plan(domain, proposer, budget)
        }
        AlgorithmConfig::Beam(c) => BeamSearch::new(c.clone())?.plan(domain, proposer, budget),
    }
}

/// Runs `algo` with `params` on `domain` ([`run`] of [`AlgorithmConfig::from_params`]).
pub fn run_algorithm<D: Domain>(
    algo: Algorithm,
    params: &AlgoParams,
    domain: &D,
    proposer: &dyn ProposerHandle,
    budget: &Budget,
) -> Result<SearchReport<D::State>, SearchError> {
    run_algorithm_warm(algo, params, domain, proposer, budget, &[])
}

/// [`run_algorithm`] with PACHS's warm start (see [`run`]).
pub fn run_algorithm_warm<D: Domain>(
    algo: Algorithm,
    params: &AlgoParams,
    domain: &D,
    proposer: &dyn ProposerHandle,
    budget: &Budget,
    warm: &[(Vec<f32>, f64)],
) -> Result<SearchReport<D::State>, SearchError> {
    run(
        &AlgorithmConfig::from_params(algo, params),
        domain,
        proposer,
        budget,
        warm,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_an_unknown_one_is_refused() {
        for a in Algorithm::ALL {
            assert_eq!(a.name().parse::<Algorithm>().unwrap(), a);
            assert_eq!(
                AlgorithmConfig::from_params(a, &AlgoParams::default()).algorithm(),
                a
            );
        }
        let e = "astar".parse::<Algorithm>().unwrap_err();
        assert!(
            matches!(&e, crate::util::UnknownName { what: "algorithm", name, .. } if name == "astar")
        );
        assert!(e.to_string().contains("unknown algorithm `astar`"), "{e}");
    }

    #[test]
    fn the_flat_parameters_reach_each_algorithms_config() {
        let p = AlgoParams {
            threads: 3,
            k: 7,
            w: 1.5,
            seed: 9,
            beam_width: 5,
            horizon: 40,
            max_rollouts: Some(11),
            ..AlgoParams::default()
        };
        match AlgorithmConfig::from_params(Algorithm::Pachs, &p) {
            AlgorithmConfig::Pachs(c) => assert_eq!((c.threads, c.k, c.w, c.seed), (3, 7, 1.5, 9)),
            other => panic!("{other:?}"),
        }
        match AlgorithmConfig::from_params(Algorithm::Beam, &p) {
            AlgorithmConfig::Beam(c) => assert_eq!((c.width, c.k, c.horizon), (5, 7, 40)),
            other => panic!("{other:?}"),
        }
        match AlgorithmConfig::from_params(Algorithm::ParallelRollout, &p) {
            AlgorithmConfig::ParallelRollout(c) => {
                assert_eq!((c.threads, c.horizon, c.max_rollouts), (3, 40, Some(11)))
            }
            other => panic!("{other:?}"),
        }
        // The tagged JSON form names the algorithm.
        let j = serde_json::to_value(AlgorithmConfig::from_params(Algorithm::Epase, &p)).unwrap();
        assert_eq!(
            j,
            serde_json::json!({"algorithm": "epase", "threads": 3, "w": 1.5})
        );
    }

    #[test]
    fn a_card_sets_step_cost_and_widening_and_w_only_when_it_names_one() {
        let base = AlgoParams {
            threads: 3,
            k: 4,
            w: 7.0,
            ..AlgoParams::default()
        };
        let silent = SearchDefaults {
            step_cost: 0.25,
            widen: 2,
            ..SearchDefaults::default()
        };
        let p = base.clone().with_card(&silent);
        assert_eq!((p.w, p.step_cost, p.widen), (7.0, 0.25, 2));
        assert_eq!(
            (p.threads, p.k),
            (3, 4),
            "the caller's other fields are kept"
        );
        let named = SearchDefaults {
            w: Some(1.5),
            ..silent
        };
        assert_eq!(base.with_card(&named).w, 1.5);
    }
}
