//! The algorithms. They share [`Budget`], [`Outcome`], [`Stats`] and [`Plan`].
//!
//! * [`pachs::Pachs`]: PACHS, Algorithm 1 of the paper (actor proposes, critic ranks, parallel
//!   best-first search over edges).
//! * [`epase::Epase`]: ePA*SE with motion primitives and a hand-made heuristic.
//! * [`rollout::SingleRollout`] and [`rollout::ParallelRollout`]: the policy alone.
//! * [`beam::BeamSearch`]: beam search ranked by Q.
//!
//! Every algorithm returns a [`SearchReport`]: an [`Outcome`] that says how it stopped (each
//! variant carries the best plan found, complete or partial) and the [`Stats`] of the run. A
//! plan is reported as [`Outcome::Solved`] only after [`verify_plan`] has replayed its edges
//! through the domain.
//!
//! [`algorithm`] is the registry: every algorithm by name, its configuration, and
//! [`algorithm::run`]. Every algorithm's `plan` runs through one driver that checks the
//! proposer's and the domain's dimensions and the start state, records the batching statistics
//! and replays a solved plan before it is reported.
//!
//! This module knows the [`Domain`] and [`ProposerHandle`](crate::policy::ProposerHandle) traits only: no network library, no
//! physics engine.

pub mod algorithm;
pub mod beam;
pub mod engine;
pub mod epase;
pub mod open;
pub mod pachs;
pub mod report;
pub mod rollout;

pub use algorithm::{
    run, run_algorithm, run_algorithm_warm, AlgoParams, Algorithm, AlgorithmConfig,
};
pub use report::{report_json, report_summary};

use crate::domain::{Domain, DomainError};
use crate::policy::PolicyError;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The best partial plan of a running search, for anytime access: hand a clone to the search
/// in [`Budget::progress`] and read [`Progress::latest`] from any thread. The edge-based
/// searches (PACHS, ePA*SE) publish the path to their best node (the one closest to the goal)
/// when it changes, at most every [`Progress::INTERVAL`]; the rollouts and beam search do not.
#[derive(Clone, Debug, Default)]
pub struct Progress(Arc<std::sync::Mutex<Option<Arc<Snapshot>>>>);

/// What a running search published: its best partial plan so far, in the domain's
/// [`Domain::state_to_vec`] layout (`P`; inside the engine, the plan itself).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Snapshot<P = PlanVecs> {
    /// Seconds since the search started.
    pub elapsed_s: f64,
    /// Edges reserved for evaluation so far.
    pub edges_reserved: u64,
    /// Expansions so far.
    pub expansions: u64,
    /// The domain's distance from the plan's last state to the goal.
    pub distance_to_goal: f64,
    /// The partial plan.
    pub plan: P,
}

/// A plan with its states as [`Domain::state_to_vec`] vectors (the layout reports use).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlanVecs {
    /// States, the start first.
    pub states: Vec<Vec<f64>>,
    /// Actions, one per edge.
    pub actions: Vec<Vec<f32>>,
    /// Edge costs.
    pub costs: Vec<f64>,
}

impl<S> Snapshot<Plan<S>> {
    pub(crate) fn into_vecs<D: Domain<State = S>>(self, domain: &D) -> Snapshot {
        Snapshot {
            elapsed_s: self.elapsed_s,
            edges_reserved: self.edges_reserved,
            expansions: self.expansions,
            distance_to_goal: self.distance_to_goal,
            plan: PlanVecs {
                states: self
                    .plan
                    .states
                    .iter()
                    .map(|s| domain.state_to_vec(s))
                    .collect(),
                actions: self.plan.actions,
                costs: self.plan.costs,
            },
        }
    }
}

impl Progress {
    /// Most often a search publishes.
    pub const INTERVAL: Duration = Duration::from_millis(20);

    /// An empty slot.
    pub fn new() -> Self {
        Progress::default()
    }

    /// The latest snapshot, if the search published one (a pointer copy: readers never hold
    /// the slot while a snapshot is copied).
    pub fn latest(&self) -> Option<Arc<Snapshot>> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    pub(crate) fn publish(&self, s: Snapshot) {
        let s = Arc::new(s);
        *self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(s);
    }
}

/// An external cancel token: clone it, hand a copy to the search, call [`Cancel::cancel`] from
/// anywhere. Searches poll it between edges.
#[derive(Clone, Debug, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// A fresh, un-cancelled token.
    pub fn new() -> Self {
        Cancel::default()
    }
    /// Requests cancellation; true when this call is the one that cancelled (it was not
    /// cancelled before).
    pub fn cancel(&self) -> bool {
        !self.0.swap(true, Ordering::SeqCst)
    }
    /// Whether cancellation was requested.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Limits on one search. `None` means unlimited. A limit of zero stops the search before it
/// does any work (with [`Outcome::BudgetExhausted`] or [`Outcome::TimedOut`]).
#[derive(Clone, Debug, Default)]
pub struct Budget {
    /// Most edges evaluated (calls to [`Domain::evaluate`]). Never exceeded.
    pub max_edges: Option<u64>,
    /// Most expansions (proposer calls for a state). Never exceeded.
    pub max_expansions: Option<u64>,
    /// Wall-time limit, measured from [`Budget::since`] (default: the start of the search
    /// call). Checked between edges: an edge in flight finishes, so the overshoot is at most
    /// one edge evaluation.
    pub time_limit: Option<Duration>,
    /// When the time limit started counting, if before the search call (a caller's setup
    /// spent part of it: the [`Planner`](crate::planner::Planner) sets the moment it took the
    /// request). A limit already spent stops the search before its first edge.
    pub since: Option<Instant>,
    /// External cancellation.
    pub cancel: Option<Cancel>,
    /// Where the search publishes its best partial plan while it runs ([`Progress`]).
    pub progress: Option<Progress>,
}

impl Budget {
    /// No limits at all.
    pub fn unlimited() -> Self {
        Budget::default()
    }
    /// At most `n` edge evaluations.
    pub fn edges(n: u64) -> Self {
        Budget {
            max_edges: Some(n),
            ..Budget::default()
        }
    }
    /// Sets the edge limit.
    pub fn with_edges(mut self, n: u64) -> Self {
        self.max_edges = Some(n);
        self
    }
    /// Sets the expansion limit.
    pub fn with_expansions(mut self, n: u64) -> Self {
        self.max_expansions = Some(n);
        self
    }
    /// Sets the wall-time limit.
    pub fn with_time_limit(mut self, t: Duration) -> Self {
        self.time_limit = Some(t);
        self
    }
    /// Sets the cancel token.
    pub fn with_cancel(mut self, c: Cancel) -> Self {
        self.cancel = Some(c);
        self
    }
}

/// How a search stopped, by name (for JSON and summaries).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// A plan reaching the goal was found and verified.
    Solved,
    /// The edge or expansion budget ran out.
    BudgetExhausted,
    /// The wall-time limit passed.
    TimedOut,
    /// The cancel token was set.
    Cancelled,
    /// The search space (or the rollout budget of a policy baseline) was exhausted without a
    /// solution.
    NoSolution,
}

impl Status {
    /// The snake-case name used in JSON.
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Solved => "solved",
            Status::BudgetExhausted => "budget_exhausted",
            Status::TimedOut => "timed_out",
            Status::Cancelled => "cancelled",
            Status::NoSolution => "no_solution",
        }
    }
}

/// A sequence of edges from the start. `states[0]` is the start; `actions[i]` leads from
/// `states[i]` to `states[i + 1]` at cost `costs[i]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan<S> {
    /// States visited, start first.
    pub states: Vec<S>,
    /// Actions taken (one fewer than states).
    pub actions: Vec<Vec<f32>>,
    /// Cost of each edge.
    pub costs: Vec<f64>,
}

impl<S> Plan<S> {
    /// The plan that stays at `start`.
    pub fn at(start: S) -> Self {
        Plan {
            states: vec![start],
            actions: Vec::new(),
            costs: Vec::new(),
        }
    }
    /// Total cost (sum of edge costs).
    pub fn cost(&self) -> f64 {
        self.costs.iter().fold(0.0, |a, c| a + c)
    }
    /// Number of edges.
    pub fn steps(&self) -> usize {
        self.actions.len()
    }
    /// The last state.
    pub fn last(&self) -> &S {
        self.states
            .last()
            .expect("a plan always holds its start state")
    }
}

/// How a search stopped, with the best plan it found: the solution for [`Outcome::Solved`],
/// otherwise the partial plan that ends closest to the goal (by [`Domain::distance_to_goal`]).
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome<S> {
    /// Found and verified a plan to the goal.
    Solved(Plan<S>),
    /// Ran out of edges or expansions.
    BudgetExhausted(Plan<S>),
    /// Ran out of wall time.
    TimedOut(Plan<S>),
    /// Was cancelled.
    Cancelled(Plan<S>),
    /// Exhausted its search space without a solution.
    NoSolution(Plan<S>),
}

impl<S> Outcome<S> {
    /// Builds the outcome of `status` carrying `plan`.
    pub fn new(status: Status, plan: Plan<S>) -> Self {
        match status {
            Status::Solved => Outcome::Solved(plan),
            Status::BudgetExhausted => Outcome::BudgetExhausted(plan),
            Status::TimedOut => Outcome::TimedOut(plan),
            Status::Cancelled => Outcome::Cancelled(plan),
            Status::NoSolution => Outcome::NoSolution(plan),
        }
    }
    /// The status without the plan.
    pub fn status(&self) -> Status {
        match self {
            Outcome::Solved(_) => Status::Solved,
            Outcome::BudgetExhausted(_) => Status::BudgetExhausted,
            Outcome::TimedOut(_) => Status::TimedOut,
            Outcome::Cancelled(_) => Status::Cancelled,
            Outcome::NoSolution(_) => Status::NoSolution,
        }
    }
    /// The plan carried (solution or best partial plan).
    pub fn plan(&self) -> &Plan<S> {
        match self {
            Outcome::Solved(p)
            | Outcome::BudgetExhausted(p)
            | Outcome::TimedOut(p)
            | Outcome::Cancelled(p)
            | Outcome::NoSolution(p) => p,
        }
    }
    /// Whether the search found a verified solution.
    pub fn is_solved(&self) -> bool {
        matches!(self, Outcome::Solved(_))
    }
}

/// What a search did. Times are summed over worker threads.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Algorithm name.
    pub algorithm: String,
    /// Worker threads used.
    pub threads: usize,
    /// States expanded (action generation calls, one per state).
    pub expansions: u64,
    /// Edges evaluated (calls to `Domain::evaluate`).
    pub edges_evaluated: u64,
    /// Edges generated (pushed to OPEN or otherwise proposed).
    pub edges_generated: u64,
    /// Evaluated edges that were invalid (collision, limits).
    pub invalid_edges: u64,
    /// Valid edges whose successor was already closed or not improved.
    pub duplicate_successors: u64,
    /// Proposals dropped because the proposer returned a non-finite action or Q.
    pub nan_proposals_dropped: u64,
    /// Proposer calls made.
    pub proposer_calls: u64,
    /// Largest OPEN size seen.
    pub peak_open: usize,
    /// Wall time of the whole search, seconds.
    pub wall_time_s: f64,
    /// Time spent waiting to acquire the OPEN lock, seconds (summed over threads).
    pub lock_wait_s: f64,
    /// Time spent in the proposer, seconds (summed over threads).
    pub proposer_time_s: f64,
    /// Time spent in edge evaluation, seconds (summed over threads).
    pub evaluation_time_s: f64,
    /// Rollouts started (rollout baselines only).
    pub rollouts: u64,
    /// Progressive-widening re-expansions (PACHS with `widen > 0`).
    #[serde(default)]
    pub reexpansions: u64,
    /// Recovery expansions: closed nodes expanded once more because OPEN ran empty before the
    /// budget (PACHS; see `PachsConfig::recover`).
    #[serde(default)]
    pub recovery_expansions: u64,
    /// Edges of a warm start evaluated before the search began (PACHS with a previous plan's
    /// rest; not in the budget).
    #[serde(default)]
    pub warm_start_edges: u64,
    /// What the batching dispatcher did for this search (batch-size histogram, queue latency),
    /// when the proposer is one (`ProposerHandle::batch_stats`); counted from the search's start
    /// to its end, so other clients of the same dispatcher in that time are included.
    #[serde(default)]
    pub batching: Option<crate::policy::BatchStats>,
    /// Most asynchronous expansions started and not yet done at once (0 when blocking).
    #[serde(default)]
    pub in_flight_peak: usize,
    /// Edges taken at random instead of the best (PACHS with `epsilon > 0`).
    #[serde(default)]
    pub random_picks: u64,
}

impl Stats {
    /// Edges evaluated per expansion (0 when nothing was expanded).
    pub fn edges_per_expansion(&self) -> f64 {
        if self.expansions == 0 {
            0.0
        } else {
            self.edges_evaluated as f64 / self.expansions as f64
        }
    }
    /// Edges evaluated per second of wall time.
    pub fn edges_per_second(&self) -> f64 {
        if self.wall_time_s > 0.0 {
            self.edges_evaluated as f64 / self.wall_time_s
        } else {
            0.0
        }
    }
    /// Adds the counters and times of `other` (a worker's local stats) into `self`.
    pub fn absorb(&mut self, other: &Stats) {
        self.expansions += other.expansions;
        self.edges_evaluated += other.edges_evaluated;
        self.edges_generated += other.edges_generated;
        self.invalid_edges += other.invalid_edges;
        self.duplicate_successors += other.duplicate_successors;
        self.nan_proposals_dropped += other.nan_proposals_dropped;
        self.proposer_calls += other.proposer_calls;
        self.peak_open = self.peak_open.max(other.peak_open);
        self.lock_wait_s += other.lock_wait_s;
        self.proposer_time_s += other.proposer_time_s;
        self.evaluation_time_s += other.evaluation_time_s;
        self.rollouts += other.rollouts;
        self.reexpansions += other.reexpansions;
        self.recovery_expansions += other.recovery_expansions;
        self.warm_start_edges += other.warm_start_edges;
        self.random_picks += other.random_picks;
    }
}

/// The result of a search call.
#[derive(Clone, Debug)]
pub struct SearchReport<S> {
    /// How it stopped, with its plan.
    pub outcome: Outcome<S>,
    /// What it did.
    pub stats: Stats,
    /// The heuristic `h` each edge of the plan was pushed onto OPEN with (priority
    /// `g + w * h`), one per action: for PACHS the proposer's cost-to-go `Q(s, a)` clamped at 0
    /// (an ensemble in `own` mode: the proposing member's critic; in `mean` mode: the members'
    /// mean), for ePA*SE the domain's heuristic of the state the edge leaves, clamped at 0. With
    /// `w = 0` the values were computed but did not order the search, and an epsilon-greedy
    /// pick may have taken an edge regardless of them. Empty where the algorithm has no open
    /// list (the rollouts, beam search).
    pub plan_heuristic: Vec<f64>,
}

impl<S> SearchReport<S> {
    /// A report without ranking values (the algorithms that have no open list).
    pub fn new(outcome: Outcome<S>, stats: Stats) -> Self {
        SearchReport {
            outcome,
            stats,
            plan_heuristic: Vec::new(),
        }
    }
}

/// Why a search could not run or had to abort. Stopping on a budget is not an error: it is an
/// [`Outcome`].
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SearchError {
    /// A parameter is out of its range (0 threads, K = 0, negative or NaN w, ...).
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The domain rejected the start state or its configuration.
    #[error(transparent)]
    Domain(#[from] DomainError),
    /// The proposer and the domain disagree on observation or action dimension.
    #[error("proposer/domain mismatch: {0}")]
    Mismatch(String),
    /// The proposer failed.
    #[error("proposer failed: {0}")]
    Proposer(#[from] PolicyError),
    /// A worker thread panicked (inside `Domain::evaluate` or the proposer); the search was
    /// stopped and every other worker joined.
    #[error("a search worker panicked: {0}")]
    WorkerPanicked(String),
    /// A plan failed its replay through the domain (a bug in a domain's purity or in the search).
    #[error("plan failed replay at step {step}: {reason}")]
    ReplayMismatch {
        /// The first edge that disagreed.
        step: usize,
        /// How it disagreed.
        reason: String,
    },
}

/// The steps every algorithm shares, done once here: the proposer's dimensions against the
/// domain's (when the algorithm has a proposer), the start state, the proposer's batching
/// statistics recorded over the run into the report's stats, and the replay of a solved plan
/// through the domain ([`verify_plan`]) before it is reported as solved.
pub(crate) fn drive<D: Domain>(
    domain: &D,
    proposer: Option<&dyn crate::policy::ProposerHandle>,
    search: impl FnOnce() -> Result<SearchReport<D::State>, SearchError>,
) -> Result<SearchReport<D::State>, SearchError> {
    if let Some(p) = proposer {
        check_dims(domain, p)?;
    }
    domain.check_start(&domain.start())?;
    let before = proposer.and_then(|p| p.batch_stats());
    let mut report = search()?;
    if let Outcome::Solved(plan) = &report.outcome {
        verify_plan(domain, plan)?;
    }
    if let (Some(b), Some(a)) = (before, proposer.and_then(|p| p.batch_stats())) {
        report.stats.batching = Some(a.since(&b));
    }
    Ok(report)
}

/// Replays `plan` through `domain.evaluate` from its first state and checks that every edge is
/// valid, lands in the recorded state's key cell, costs what was recorded (to 1e-9 relative),
/// and that the replayed final state satisfies the goal test. Returns the replayed cost.
pub fn verify_plan<D: Domain>(domain: &D, plan: &Plan<D::State>) -> Result<f64, SearchError> {
    if plan.states.len() != plan.actions.len() + 1 || plan.costs.len() != plan.actions.len() {
        return Err(SearchError::ReplayMismatch {
            step: 0,
            reason: "plan buffers have inconsistent lengths".into(),
        });
    }
    let mut state = plan.states[0].clone();
    let mut total = 0.0;
    for (i, action) in plan.actions.iter().enumerate() {
        let t = domain.evaluate(&state, action);
        if !t.valid {
            return Err(SearchError::ReplayMismatch {
                step: i,
                reason: "edge is invalid on replay".into(),
            });
        }
        if domain.state_key(&t.next) != domain.state_key(&plan.states[i + 1]) {
            return Err(SearchError::ReplayMismatch {
                step: i,
                reason: format!(
                    "replayed state {:?} differs from recorded {:?}",
                    domain.state_to_vec(&t.next),
                    domain.state_to_vec(&plan.states[i + 1])
                ),
            });
        }
        let tol = 1e-9 * t.cost.abs().max(1.0);
        if (t.cost - plan.costs[i]).abs() > tol {
            return Err(SearchError::ReplayMismatch {
                step: i,
                reason: format!(
                    "replayed cost {} differs from recorded {}",
                    t.cost, plan.costs[i]
                ),
            });
        }
        total += t.cost;
        state = t.next;
    }
    if !domain.is_goal(&state) {
        return Err(SearchError::ReplayMismatch {
            step: plan.actions.len(),
            reason: "replayed plan does not reach the goal".into(),
        });
    }
    Ok(total)
}

/// Deadline, budget and cancel checks shared by the algorithms.
#[derive(Clone, Debug)]
pub(crate) struct Limits {
    pub start: Instant,
    pub deadline: Option<Instant>,
    pub max_edges: Option<u64>,
    pub max_expansions: Option<u64>,
    pub cancel: Option<Cancel>,
    pub progress: Option<Progress>,
}

impl Limits {
    pub fn new(budget: &Budget) -> Self {
        let start = Instant::now();
        Limits {
            start,
            deadline: budget.time_limit.map(|t| budget.since.unwrap_or(start) + t),
            max_edges: budget.max_edges,
            max_expansions: budget.max_expansions,
            cancel: budget.cancel.clone(),
            progress: budget.progress.clone(),
        }
    }

    /// A stop forced by cancel or time, if any (cancel wins).
    pub fn external_stop(&self) -> Option<Status> {
        if self.cancel.as_ref().is_some_and(|c| c.is_cancelled()) {
            return Some(Status::Cancelled);
        }
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return Some(Status::TimedOut);
        }
        None
    }

    pub fn edges_left(&self, used: u64) -> bool {
        self.max_edges.is_none_or(|m| used < m)
    }

    pub fn expansions_left(&self, used: u64) -> bool {
        self.max_expansions.is_none_or(|m| used < m)
    }
}

/// Validates the search weight `w`.
pub(crate) fn check_weight(w: f64) -> Result<(), SearchError> {
    if !w.is_finite() || w < 0.0 {
        return Err(SearchError::InvalidParameter {
            name: "w",
            reason: format!("must be finite and non-negative, got {w}"),
        });
    }
    Ok(())
}

/// Validates a count parameter that must be at least 1.
pub(crate) fn check_positive(name: &'static str, v: usize) -> Result<(), SearchError> {
    if v == 0 {
        return Err(SearchError::InvalidParameter {
            name,
            reason: "must be at least 1".into(),
        });
    }
    Ok(())
}

/// Checks that proposer and domain agree on dimensions.
fn check_dims<D: Domain>(
    domain: &D,
    proposer: &dyn crate::policy::ProposerHandle,
) -> Result<(), SearchError> {
    if proposer.observation_dim() != domain.observation_dim() {
        return Err(SearchError::Mismatch(format!(
            "proposer `{}` expects observations of {} values, domain `{}` gives {}",
            proposer.name(),
            proposer.observation_dim(),
            domain.name(),
            domain.observation_dim()
        )));
    }
    if proposer.action_dim() != domain.action_dim() {
        return Err(SearchError::Mismatch(format!(
            "proposer `{}` produces {}-D actions, domain `{}` takes {}-D",
            proposer.name(),
            proposer.action_dim(),
            domain.name(),
            domain.action_dim()
        )));
    }
    Ok(())
}

pub(crate) use crate::util::panic_message;
pub use crate::util::{mix_seed, splitmix_finalise};
