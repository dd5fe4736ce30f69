//! PACHS: Parallel Actor-Critic Heuristic Search (Algorithm 1 of the paper).
//!
//! The actor proposes `K` actions for a state, the critic's `Q(s, a)` (a cost-to-go, lower is
//! better) ranks them, and a parallel best-first search over edges decides which state-action
//! pair to simulate next:
//!
//! * expansion edge `(s, dummy)`: priority `g(s) + w * h(s)`, where `h(s) = max(0, Q - c)` is
//!   the Q-value of the edge that reached `s` minus that edge's cost (the start's single
//!   expansion edge has priority 0);
//! * evaluation edge `(s, a)`: priority `g(s) + w * Q(s, a)`.
//!
//! The worker loop itself lives in [`super::engine`]; this module supplies what is PACHS about
//! it: where actions come from (the proposer, through a [`ProposerHandle`]), how a successor's
//! heuristic is carried over, and the parameters.
//!
//! Non-finite proposals (NaN or infinite actions or Q) are dropped and counted in
//! [`Stats::nan_proposals_dropped`]; they never reach OPEN. Negative Q values are clamped to 0
//! (a cost-to-go is never negative).

use super::engine::{self, EdgeGenerator, Edges, EngineParams, PendingActions};
use super::open::NodeId;
use super::{check_positive, check_weight, mix_seed, Budget, SearchError, SearchReport, Stats};
use crate::domain::Domain;
use crate::policy::{Proposals, ProposeRequest, ProposerHandle, Ticket};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Parameters of PACHS. Every field maps one to one onto a CLI flag of `pachs plan`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PachsConfig {
    /// Worker threads evaluating edges (at least 1).
    pub threads: usize,
    /// Actions proposed per expansion (at least 1).
    pub k: usize,
    /// Heuristic weight `w` (finite, non-negative; `w > 1` trades optimality for speed).
    pub w: f64,
    /// Seed of the proposer's sampling. With one thread, the same seed gives the same plan.
    pub seed: u64,
    /// Whether the actor's mean (greedy) action is always among the `K`.
    pub include_mean: bool,
    /// A cost added to every edge in `g` (finite, non-negative): the per-step time cost the
    /// critic was trained with (the model card's `search.step_cost`), so that `g` and `w * Q`
    /// add the same quantity. The plan's reported costs stay the domain's.
    pub step_cost: f64,
    /// Progressive widening: how many times a state may be expanded again, with fresh samples,
    /// when every edge of its latest expansion was invalid or landed in an already known cell.
    pub widen: u32,
    /// Asynchronous expansions: up to this many expansions wait for the proposer at once while
    /// the workers go on evaluating edges (0, the default: a worker waits for its expansion's
    /// answer). With a batching dispatcher this lets one search fill batches larger than its
    /// thread count. Edges then enter OPEN when their answer arrives, so which edges are popped
    /// (and the plan) can differ from the blocking mode's, and runs are not repeatable even with
    /// one thread.
    pub in_flight: usize,
    /// Epsilon-greedy exploration, in [0, 1]: the probability that a worker takes a uniformly
    /// random edge of OPEN (expansion or evaluation) instead of the best one (0, the default:
    /// the paper's pure best-first order). The draws come from `seed`, so a one-thread search
    /// stays repeatable. How often it happened: [`Stats::random_picks`].
    pub epsilon: f64,
    /// A search that always answers (default on): when OPEN runs empty before the budget, every
    /// expanded state is expanded once more, best first by its first priority, with `K` fresh
    /// samples plus the domain's motion primitives where the domain has them
    /// ([`Pachs::plan_with_primitives`]), each primitive ranked by the state's own carried
    /// heuristic `h(s)` (so the order stays best-first); the search reports no solution only
    /// when OPEN runs empty again after every state had its recovery expansion. Counted in
    /// [`Stats::recovery_expansions`].
    pub recover: bool,
}

/// Which stream of `seed` the exploration draws come from (apart from the proposer's).
const EXPLORATION_STREAM: u64 = 0xE5_710B;

impl Default for PachsConfig {
    fn default() -> Self {
        PachsConfig {
            threads: 4,
            k: 8,
            w: 2.0,
            seed: 0,
            include_mean: true,
            step_cost: 0.0,
            widen: 0,
            in_flight: 0,
            epsilon: 0.0,
            recover: true,
        }
    }
}

impl PachsConfig {
    /// Checks every parameter; the typed error names the first bad one.
    pub fn validate(&self) -> Result<(), SearchError> {
        check_positive("threads", self.threads)?;
        check_positive("k", self.k)?;
        if !(self.step_cost.is_finite() && self.step_cost >= 0.0) {
            return Err(SearchError::InvalidParameter {
                name: "step_cost",
                reason: format!("must be finite and non-negative, got {}", self.step_cost),
            });
        }
        if self.in_flight > 1024 {
            return Err(SearchError::InvalidParameter {
                name: "in_flight",
                reason: format!("at most 1024, got {}", self.in_flight),
            });
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(SearchError::InvalidParameter {
                name: "epsilon",
                reason: format!("must be in [0, 1], got {}", self.epsilon),
            });
        }
        check_weight(self.w)
    }
}

/// The PACHS planner. Cheap to build; holds only its parameters.
#[derive(Clone, Debug)]
pub struct Pachs {
    config: PachsConfig,
}

impl Pachs {
    /// Validates `config` and builds the planner.
    pub fn new(config: PachsConfig) -> Result<Self, SearchError> {
        config.validate()?;
        Ok(Pachs { config })
    }

    /// The parameters.
    pub fn config(&self) -> &PachsConfig {
        &self.config
    }

    /// Plans on `domain` from its start state with actions and cost-to-go from `proposer`.
    ///
    /// Errors: a proposer whose dimensions do not match the domain, an invalid start state, a
    /// proposer failure, a panic in a worker. Running out of budget is an [`super::Outcome`],
    /// not an error.
    pub fn plan<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        super::drive(domain, Some(proposer), || {
            self.plan_unbatched(domain, proposer, budget, Vec::new(), &[])
        })
    }

    /// [`Pachs::plan`], with the domain's motion primitives ([`Domain::motion_primitives`],
    /// where it has them) as the fallback actions of a recovery expansion (see
    /// [`PachsConfig::recover`]).
    pub fn plan_with_primitives<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        self.plan_warm(domain, proposer, budget, &[])
    }

    /// [`Pachs::plan_with_primitives`] with a warm start: `warm` is a sequence of actions
    /// from the start, each with the cost-to-go it was ranked by (e.g. the rest of the previous
    /// plan and its [`SearchReport::plan_heuristic`], as the closed loop passes it). Its states
    /// enter the graph and OPEN before the search begins (up to its first refused edge), so the
    /// search continues the old plan where that still pays and departs from it where it does not;
    /// one that reaches the goal is the plan at once.
    pub fn plan_warm<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
        warm: &[(Vec<f32>, f64)],
    ) -> Result<SearchReport<D::State>, SearchError> {
        let primitives = domain
            .motion_primitives()
            .map(|m| m.primitives())
            .unwrap_or_default();
        super::drive(domain, Some(proposer), || {
            self.plan_unbatched(domain, proposer, budget, primitives, warm)
        })
    }

    fn plan_unbatched<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
        primitives: Vec<Vec<f32>>,
        warm: &[(Vec<f32>, f64)],
    ) -> Result<SearchReport<D::State>, SearchError> {
        if let Some((a, h)) = warm
            .iter()
            .find(|(a, h)| a.len() != domain.action_dim() || !h.is_finite() || *h < 0.0)
        {
            return Err(SearchError::InvalidParameter {
                name: "warm",
                reason: format!(
                    "a warm-start action must have {} values and a finite, non-negative value, got {a:?} with {h}",
                    domain.action_dim()
                ),
            });
        }
        if let Some(p) = primitives.iter().find(|p| p.len() != domain.action_dim()) {
            return Err(SearchError::InvalidParameter {
                name: "primitives",
                reason: format!(
                    "a motion primitive has {} values, the domain's actions {}",
                    p.len(),
                    domain.action_dim()
                ),
            });
        }
        let generator = PachsGenerator {
            proposer,
            k: self.config.k,
            include_mean: self.config.include_mean,
            seed: self.config.seed,
            primitives,
        };
        let params = EngineParams {
            threads: self.config.threads,
            w: self.config.w,
            algorithm: "pachs",
            step_cost: self.config.step_cost,
            widen: self.config.widen,
            in_flight: self.config.in_flight,
            epsilon: self.config.epsilon,
            seed: mix_seed(self.config.seed, EXPLORATION_STREAM),
            recover: self.config.recover,
        };
        engine::run(domain, &generator, &params, budget, warm)
    }
}

struct PachsGenerator<'a> {
    proposer: &'a dyn ProposerHandle,
    k: usize,
    include_mean: bool,
    seed: u64,
    /// The fallback actions of a recovery expansion (the domain's motion primitives, or none).
    primitives: Vec<Vec<f32>>,
}

impl PachsGenerator<'_> {
    /// The observation and the sampling seed of an expansion: the seed depends on the node (its
    /// creation order) and the widening round, not on the thread that expands it.
    fn request<D: Domain>(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
    ) -> (Vec<f32>, u64) {
        let mut obs = Vec::with_capacity(domain.observation_dim());
        domain.observe(state, &mut obs);
        let mut seed = mix_seed(self.seed, node as u64);
        if round > 0 {
            seed = mix_seed(seed, round as u64);
        }
        (obs, seed)
    }
}

/// The proposals as evaluation edges: non-finite ones dropped (and counted), `h = max(Q, 0)`.
fn to_edges(proposals: &Proposals, k: usize, stats: &mut Stats) -> Vec<(Vec<f32>, f64)> {
    let mut out = Vec::with_capacity(k);
    for j in 0..k {
        let a = proposals.action(0, j);
        let q = proposals.q(0, j);
        if !q.is_finite() || !a.iter().all(|x| x.is_finite()) {
            stats.nan_proposals_dropped += 1;
            continue;
        }
        out.push((a.to_vec(), (q as f64).max(0.0)));
    }
    out
}

/// An expansion's proposals on their way from a batching proposer.
struct PendingProposals {
    ticket: Ticket,
    k: usize,
}

impl PendingActions for PendingProposals {
    fn poll(
        &mut self,
        wait: Option<std::time::Duration>,
        stats: &mut Stats,
    ) -> Option<Result<Edges, SearchError>> {
        let t0 = Instant::now();
        let answer = self.ticket.take_within(wait);
        stats.proposer_time_s += t0.elapsed().as_secs_f64();
        let answer = answer?;
        Some(
            answer
                .map(|p| to_edges(&p, self.k, stats))
                .map_err(SearchError::from),
        )
    }
}

impl<D: Domain> EdgeGenerator<D> for PachsGenerator<'_> {
    fn generate(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Result<Vec<(Vec<f32>, f64)>, SearchError> {
        // Algorithm 1: "ask the proposer (actor + critic) for K actions and their Q-values",
        // and wait for the answer.
        self.begin(domain, state, node, round, stats)
            .poll(None, stats)
            .expect("a poll without a time bound answers")
    }

    fn begin(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Box<dyn PendingActions> {
        let (obs, seed) = self.request(domain, state, node, round);
        let seeds = [seed];
        let req = ProposeRequest {
            observations: &obs,
            batch: 1,
            k: self.k,
            include_mean: self.include_mean,
            seeds: &seeds,
        };
        let t0 = Instant::now();
        let ticket = self.proposer.submit(&req);
        stats.proposer_time_s += t0.elapsed().as_secs_f64();
        stats.proposer_calls += 1;
        Box::new(PendingProposals { ticket, k: self.k })
    }

    fn recovery_actions(&self, _domain: &D, _state: &D::State, h: f64) -> Edges {
        self.primitives.iter().map(|p| (p.clone(), h)).collect()
    }

    fn can_recover(&self) -> bool {
        // Fresh samples are new each round, primitives or not.
        true
    }

    fn successor_h(&self, _domain: &D, _next: &D::State, edge_h: f64, cost: f64) -> f64 {
        // The Q - c carry-over: the edge's cost-to-go minus what the edge itself cost.
        (edge_h - cost).max(0.0)
    }
}
