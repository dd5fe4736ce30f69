//! The policy alone: a single rollout of the actor's mean action, and parallel sampled
//! rollouts with restarts.
//!
//! A rollout step asks the proposer for one action (the mean for [`SingleRollout`], a sample
//! for [`ParallelRollout`]), evaluates it, and stops the rollout on the goal, on an invalid edge,
//! on a non-finite proposal, or at the horizon. Each step counts as one expansion and one edge.

use super::{
    check_positive, mix_seed, panic_message, Budget, Limits, Outcome, Plan, SearchError,
    SearchReport, Stats, Status,
};
use crate::domain::Domain;
use crate::policy::{ProposeRequest, ProposerHandle};
use serde::{Deserialize, Serialize};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

/// How one rollout ended.
enum RolloutEnd {
    Goal,
    Failed,
    Stopped(Status),
}

/// Asks for one action from `state`; `None` when the proposal is not finite.
fn one_action<D: Domain>(
    domain: &D,
    proposer: &dyn ProposerHandle,
    state: &D::State,
    mean: bool,
    seed: u64,
    stats: &mut Stats,
) -> Result<Option<Vec<f32>>, SearchError> {
    let mut obs = Vec::with_capacity(domain.observation_dim());
    domain.observe(state, &mut obs);
    let seeds = [seed];
    let req = ProposeRequest {
        observations: &obs,
        batch: 1,
        k: 1,
        include_mean: mean,
        seeds: &seeds,
    };
    let t0 = Instant::now();
    let p = proposer.propose(&req);
    stats.proposer_time_s += t0.elapsed().as_secs_f64();
    stats.proposer_calls += 1;
    stats.expansions += 1;
    let p = p?;
    stats.edges_generated += 1;
    let a = p.action(0, 0);
    if !p.q(0, 0).is_finite() || !a.iter().all(|x| x.is_finite()) {
        stats.nan_proposals_dropped += 1;
        return Ok(None);
    }
    Ok(Some(a.to_vec()))
}

/// Truncates `plan` after its state closest to the goal.
fn best_prefix<D: Domain>(domain: &D, mut plan: Plan<D::State>) -> (f64, Plan<D::State>) {
    let (mut best_i, mut best_d) = (0, f64::INFINITY);
    for (i, s) in plan.states.iter().enumerate() {
        let d = domain.distance_to_goal(s);
        if d < best_d {
            best_d = d;
            best_i = i;
        }
    }
    plan.states.truncate(best_i + 1);
    plan.actions.truncate(best_i);
    plan.costs.truncate(best_i);
    (best_d, plan)
}

/// Runs one rollout from the start. `step_allowed` is asked before each edge (budget and stop
/// checks) and returns the status to stop with, if any.
fn rollout<D: Domain>(
    domain: &D,
    proposer: &dyn ProposerHandle,
    horizon: usize,
    mean: bool,
    seed: u64,
    stats: &mut Stats,
    mut step_allowed: impl FnMut() -> Option<Status>,
) -> Result<(RolloutEnd, Plan<D::State>), SearchError> {
    let mut plan = Plan::at(domain.start());
    stats.rollouts += 1;
    for step in 0..horizon {
        if let Some(st) = step_allowed() {
            return Ok((RolloutEnd::Stopped(st), plan));
        }
        let state = plan.last().clone();
        let Some(action) = one_action(
            domain,
            proposer,
            &state,
            mean,
            mix_seed(seed, step as u64),
            stats,
        )?
        else {
            return Ok((RolloutEnd::Failed, plan));
        };
        let t0 = Instant::now();
        let t =
            catch_unwind(AssertUnwindSafe(|| domain.evaluate(&state, &action))).map_err(|p| {
                SearchError::WorkerPanicked(format!(
                    "in edge evaluation: {}",
                    panic_message(p.as_ref())
                ))
            })?;
        stats.evaluation_time_s += t0.elapsed().as_secs_f64();
        stats.edges_evaluated += 1;
        if !t.valid || !t.cost.is_finite() || t.cost < 0.0 {
            stats.invalid_edges += 1;
            return Ok((RolloutEnd::Failed, plan));
        }
        plan.actions.push(action);
        plan.costs.push(t.cost);
        plan.states.push(t.next);
        if domain.is_goal(plan.last()) {
            return Ok((RolloutEnd::Goal, plan));
        }
    }
    Ok((RolloutEnd::Failed, plan))
}

/// Parameters of [`SingleRollout`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SingleRolloutConfig {
    /// Most steps (at least 1).
    pub horizon: usize,
}

impl Default for SingleRolloutConfig {
    fn default() -> Self {
        SingleRolloutConfig { horizon: 200 }
    }
}

/// The deployed-policy baseline: the actor's mean action, step by step.
#[derive(Clone, Debug)]
pub struct SingleRollout {
    config: SingleRolloutConfig,
}

impl SingleRollout {
    /// Validates `config`.
    pub fn new(config: SingleRolloutConfig) -> Result<Self, SearchError> {
        check_positive("horizon", config.horizon)?;
        Ok(SingleRollout { config })
    }

    /// Rolls the mean action out from the domain's start. Without a solution the outcome is
    /// [`Outcome::NoSolution`] (the rollout failed or hit the horizon) or a budget status,
    /// carrying the rollout's prefix that ends closest to the goal.
    pub fn plan<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        super::drive(domain, Some(proposer), || {
            self.plan_unbatched(domain, proposer, budget)
        })
    }

    fn plan_unbatched<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        let limits = Limits::new(budget);
        let mut stats = Stats {
            algorithm: "single-rollout".into(),
            threads: 1,
            ..Stats::default()
        };
        if domain.is_goal(&domain.start()) {
            return Ok(SearchReport::new(
                Outcome::Solved(Plan::at(domain.start())),
                stats,
            ));
        }
        let mut used = (0u64, 0u64);
        let (end, plan) = rollout(
            domain,
            proposer,
            self.config.horizon,
            true,
            0,
            &mut stats,
            || {
                if let Some(st) = limits.external_stop() {
                    return Some(st);
                }
                if !limits.edges_left(used.0) || !limits.expansions_left(used.1) {
                    return Some(Status::BudgetExhausted);
                }
                used.0 += 1;
                used.1 += 1;
                None
            },
        )?;
        stats.wall_time_s = limits.start.elapsed().as_secs_f64();
        let outcome = match end {
            RolloutEnd::Goal => Outcome::Solved(plan),
            RolloutEnd::Failed => Outcome::NoSolution(best_prefix(domain, plan).1),
            RolloutEnd::Stopped(st) => Outcome::new(st, best_prefix(domain, plan).1),
        };
        Ok(SearchReport::new(outcome, stats))
    }
}

/// Parameters of [`ParallelRollout`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ParallelRolloutConfig {
    /// Rollouts run at once (at least 1).
    pub threads: usize,
    /// Most steps per rollout (at least 1).
    pub horizon: usize,
    /// Most rollouts in all; `None` = until the budget ends (then the budget must be bounded).
    pub max_rollouts: Option<u64>,
    /// Seed of the sampling; rollout `i` uses a seed derived from it and `i`.
    pub seed: u64,
}

impl Default for ParallelRolloutConfig {
    fn default() -> Self {
        ParallelRolloutConfig {
            threads: 4,
            horizon: 200,
            max_rollouts: Some(64),
            seed: 0,
        }
    }
}

/// Sampled rollouts of the policy on `threads` threads, restarted from the start on failure or
/// at the horizon, until one reaches the goal or the budget ends.
#[derive(Clone, Debug)]
pub struct ParallelRollout {
    config: ParallelRolloutConfig,
}

struct RolloutShared<S> {
    next_rollout: u64,
    edges: u64,
    expansions: u64,
    stop: Option<Status>,
    solution: Option<Plan<S>>,
    best: Option<(f64, Plan<S>)>,
    error: Option<SearchError>,
}

impl ParallelRollout {
    /// Validates `config`.
    pub fn new(config: ParallelRolloutConfig) -> Result<Self, SearchError> {
        check_positive("threads", config.threads)?;
        check_positive("horizon", config.horizon)?;
        if config.max_rollouts == Some(0) {
            return Err(SearchError::InvalidParameter {
                name: "max_rollouts",
                reason: "must be at least 1 (or unset)".into(),
            });
        }
        Ok(ParallelRollout { config })
    }

    /// Runs rollouts from the domain's start.
    ///
    /// Errors: also [`SearchError::InvalidParameter`] when neither `max_rollouts` nor the budget
    /// bounds the run.
    pub fn plan<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        super::drive(domain, Some(proposer), || {
            self.plan_unbatched(domain, proposer, budget)
        })
    }

    fn plan_unbatched<D: Domain>(
        &self,
        domain: &D,
        proposer: &dyn ProposerHandle,
        budget: &Budget,
    ) -> Result<SearchReport<D::State>, SearchError> {
        if self.config.max_rollouts.is_none()
            && budget.max_edges.is_none()
            && budget.max_expansions.is_none()
            && budget.time_limit.is_none()
            && budget.cancel.is_none()
        {
            return Err(SearchError::InvalidParameter {
                name: "max_rollouts",
                reason: "unset with an unbounded budget: the search would never end".into(),
            });
        }
        let limits = Limits::new(budget);
        let mut stats = Stats {
            algorithm: "parallel-rollout".into(),
            threads: self.config.threads,
            ..Stats::default()
        };
        if domain.is_goal(&domain.start()) {
            return Ok(SearchReport::new(
                Outcome::Solved(Plan::at(domain.start())),
                stats,
            ));
        }
        let shared = Mutex::new(RolloutShared::new());
        let cfg = &self.config;
        let results: Vec<_> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..cfg.threads)
                .map(|_| s.spawn(|| rollout_worker(cfg, domain, proposer, &limits, &shared)))
                .collect();
            hs.into_iter().map(|h| h.join()).collect()
        });
        for r in results {
            match r {
                Ok(local) => stats.absorb(&local),
                Err(p) => return Err(SearchError::WorkerPanicked(panic_message(p.as_ref()))),
            }
        }
        stats.wall_time_s = limits.start.elapsed().as_secs_f64();
        let sh = shared.into_inner().unwrap_or_else(PoisonError::into_inner);
        let outcome = parallel_outcome(domain, sh)?;
        Ok(SearchReport::new(outcome, stats))
    }
}

impl<S> RolloutShared<S> {
    /// Before the first rollout: nothing claimed, reserved or found.
    fn new() -> Self {
        RolloutShared {
            next_rollout: 0,
            edges: 0,
            expansions: 0,
            stop: None,
            solution: None,
            best: None,
            error: None,
        }
    }
}

/// One worker of [`ParallelRollout`]: runs the rollouts it claims until the search stops or
/// every rollout is claimed; returns its statistics.
fn rollout_worker<D: Domain>(
    cfg: &ParallelRolloutConfig,
    domain: &D,
    proposer: &dyn ProposerHandle,
    limits: &Limits,
    shared: &Mutex<RolloutShared<D::State>>,
) -> Stats {
    let mut local = Stats::default();
    while let Some(index) = claim_rollout(cfg, shared) {
        let result = rollout(
            domain,
            proposer,
            cfg.horizon,
            false,
            mix_seed(cfg.seed, index),
            &mut local,
            || reserve_step(limits, shared),
        );
        if !record_rollout(domain, shared, result) {
            break;
        }
    }
    local
}

/// The index of the next rollout, claimed under the lock; `None` when the search has stopped or
/// `max_rollouts` are claimed.
fn claim_rollout<S>(cfg: &ParallelRolloutConfig, shared: &Mutex<RolloutShared<S>>) -> Option<u64> {
    let mut sh = shared.lock().unwrap_or_else(PoisonError::into_inner);
    if sh.stop.is_some() {
        return None;
    }
    if cfg.max_rollouts.is_some_and(|m| sh.next_rollout >= m) {
        return None;
    }
    sh.next_rollout += 1;
    Some(sh.next_rollout - 1)
}

/// Reserves one step (an edge and an expansion) of the shared budget before a rollout's edge;
/// returns the status to stop with when the search stopped or a limit is reached (recording it).
fn reserve_step<S>(limits: &Limits, shared: &Mutex<RolloutShared<S>>) -> Option<Status> {
    let mut sh = shared.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(st) = sh.stop {
        return Some(st);
    }
    let stop = limits.external_stop().or_else(|| {
        (!limits.edges_left(sh.edges) || !limits.expansions_left(sh.expansions))
            .then_some(Status::BudgetExhausted)
    });
    if let Some(st) = stop {
        sh.stop = Some(st);
        return Some(st);
    }
    sh.edges += 1;
    sh.expansions += 1;
    None
}

/// Records a finished rollout: an error or a goal stops the search (the first one found is
/// kept); a failed or stopped rollout's best prefix may become the best partial plan. Returns
/// whether the worker goes on.
fn record_rollout<D: Domain>(
    domain: &D,
    shared: &Mutex<RolloutShared<D::State>>,
    result: Result<(RolloutEnd, Plan<D::State>), SearchError>,
) -> bool {
    let mut sh = shared.lock().unwrap_or_else(PoisonError::into_inner);
    match result {
        Err(e) => {
            sh.error.get_or_insert(e);
            sh.stop.get_or_insert(Status::Cancelled);
            false
        }
        Ok((RolloutEnd::Goal, plan)) => {
            if sh.solution.is_none() {
                sh.solution = Some(plan);
                sh.stop.get_or_insert(Status::Solved);
            }
            false
        }
        Ok((_, plan)) => {
            let (d, prefix) = best_prefix(domain, plan);
            if sh.best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                sh.best = Some((d, prefix));
            }
            true
        }
    }
}

/// The outcome once every worker has been joined: the error a worker hit, the solution, or the
/// best partial plan (the start when there is none) with the status the search stopped with.
fn parallel_outcome<D: Domain>(
    domain: &D,
    sh: RolloutShared<D::State>,
) -> Result<Outcome<D::State>, SearchError> {
    if let Some(e) = sh.error {
        return Err(e);
    }
    Ok(if let Some(plan) = sh.solution {
        Outcome::Solved(plan)
    } else {
        let plan = sh
            .best
            .map(|(_, p)| p)
            .unwrap_or_else(|| Plan::at(domain.start()));
        Outcome::new(sh.stop.unwrap_or(Status::NoSolution), plan)
    })
}
