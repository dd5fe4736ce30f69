//! Suites that run the algorithms side by side: one entry point per algorithm name, JSON
//! reports, and the benchmarks behind `pachs bench`.

pub mod closed_loop;
pub mod models;
pub mod reliability;
pub mod report;
pub mod suite;
pub mod svg;
pub mod threads;

use crate::domain::MotionPrimitives;
use crate::policy::weights::SearchDefaults;
use crate::policy::ProposerHandle;
use crate::search::beam::{BeamConfig, BeamSearch};
use crate::search::epase::{Epase, EpaseConfig};
use crate::search::pachs::{Pachs, PachsConfig};
use crate::search::rollout::{
    ParallelRollout, ParallelRolloutConfig, SingleRollout, SingleRolloutConfig,
};
use crate::search::{Budget, SearchError, SearchReport};
use serde::{Deserialize, Serialize};
use serde_json::json;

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

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Algorithm::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| format!("unknown algorithm `{s}` (expected one of: pachs, epase, single-rollout, parallel-rollout, beam)"))
    }
}

/// The rollout horizon of a domain's searches unless a request sets one: 200 steps on PushT,
/// 100 on the toy and on Panda-Shelf (one place for the planner, `experiments` and the suite).
pub fn default_horizon(domain: &str) -> usize {
    if domain == "pusht" {
        200
    } else {
        100
    }
}

/// The parameters of every algorithm in one place (what `pachs plan` takes as flags).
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
            beam_width: 8,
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

/// The heuristic weight a trained model's searches use when neither its card
/// ([`SearchDefaults::w`]) nor the caller names one.
pub const MODEL_W: f64 = 5.0;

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

/// Runs `algo` on `domain`.
pub fn run_algorithm<D: MotionPrimitives>(
    algo: Algorithm,
    params: &AlgoParams,
    domain: &D,
    proposer: &dyn ProposerHandle,
    budget: &Budget,
) -> Result<SearchReport<D::State>, SearchError> {
    run_algorithm_warm(algo, params, domain, proposer, budget, &[])
}

/// [`run_algorithm`] with a warm start for PACHS ([`Pachs::plan_warm`]: actions from the start
/// with the cost-to-go each was ranked by, e.g. the rest of a previous plan); the other
/// algorithms ignore it.
pub fn run_algorithm_warm<D: MotionPrimitives>(
    algo: Algorithm,
    params: &AlgoParams,
    domain: &D,
    proposer: &dyn ProposerHandle,
    budget: &Budget,
    warm: &[(Vec<f32>, f64)],
) -> Result<SearchReport<D::State>, SearchError> {
    let p = params;
    match algo {
        Algorithm::Pachs => Pachs::new(PachsConfig {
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
        })?
        .plan_warm(domain, proposer, budget, warm),
        Algorithm::Epase => Epase::new(EpaseConfig {
            threads: p.threads,
            w: p.w,
        })?
        .plan(domain, budget),
        Algorithm::SingleRollout => SingleRollout::new(SingleRolloutConfig { horizon: p.horizon })?
            .plan(domain, proposer, budget),
        Algorithm::ParallelRollout => ParallelRollout::new(ParallelRolloutConfig {
            threads: p.threads,
            horizon: p.horizon,
            max_rollouts: p.max_rollouts,
            seed: p.seed,
        })?
        .plan(domain, proposer, budget),
        Algorithm::Beam => BeamSearch::new(BeamConfig {
            width: p.beam_width,
            k: p.k,
            horizon: p.horizon,
            threads: p.threads,
            seed: p.seed,
            include_mean: p.include_mean,
            g_weight: 0.0,
        })?
        .plan(domain, proposer, budget),
    }
}

/// The JSON object `pachs plan --json` prints for one search.
pub fn report_json<D: crate::domain::Domain>(
    domain: &D,
    report: &SearchReport<D::State>,
) -> serde_json::Value {
    let plan = report.outcome.plan();
    let s = &report.stats;
    json!({
        "domain": domain.name(),
        "algorithm": s.algorithm,
        "status": report.outcome.status().as_str(),
        "solved": report.outcome.is_solved(),
        "cost": plan.cost(),
        "steps": plan.steps(),
        "final_distance_to_goal": domain.distance_to_goal(plan.last()),
        "planning_time_s": s.wall_time_s,
        "expansions": s.expansions,
        "edges_evaluated": s.edges_evaluated,
        "edges_per_expansion": s.edges_per_expansion(),
        "threads": s.threads,
        "start": domain.state_to_vec(&domain.start()),
        "goal": domain.goal(),
        "plan": {
            "states": plan.states.iter().map(|x| domain.state_to_vec(x)).collect::<Vec<_>>(),
            "actions": plan.actions,
            "costs": plan.costs,
            "heuristic": report.plan_heuristic,
        },
        "stats": s,
    })
}

/// A short human summary of one search.
pub fn report_summary<D: crate::domain::Domain>(
    domain: &D,
    report: &SearchReport<D::State>,
) -> String {
    let plan = report.outcome.plan();
    let s = &report.stats;
    format!(
        "{} on {}: {} — cost {:.3} in {} steps (distance to goal {:.3}); {} expansions, {} edges evaluated ({:.2}/expansion), {} threads, {:.3} s",
        s.algorithm,
        domain.name(),
        report.outcome.status().as_str(),
        plan.cost(),
        plan.steps(),
        domain.distance_to_goal(plan.last()),
        s.expansions,
        s.edges_evaluated,
        s.edges_per_expansion(),
        s.threads,
        s.wall_time_s
    )
}

#[cfg(test)]
mod tests {
    use super::*;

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
