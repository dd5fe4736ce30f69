//! Closed-loop execution: plan from the observed state under a budget, execute the first
//! `horizon` actions in an [`ExecutionWorld`], observe, replan (the paper's replanning
//! experiment: a 3 s budget and a 10-action horizon).
//!
//! The loop, per plan:
//! 1. re-root the domain at the observed state ([`Rooted`]) and run the planning function under
//!    [`ReplanConfig::plan_budget`] (plus what is left of the episode's wall-clock limit);
//! 2. take the plan (solved, or the best partial plan when the search stopped without one; a
//!    search that returns no action is retried with a fresh seed up to
//!    [`ReplanConfig::empty_retries`] times in a row, then the episode ends with
//!    [`EpisodeEnd::NoPlan`]);
//! 3. execute up to `horizon` of its actions, checking the goal (the planning domain's test, on
//!    the observed state) after each; stop on success, on the action or wall-clock limit, or when
//!    the world refuses an action;
//! 4. **reuse**: when the plan was solved and the observed state is the state the plan predicted
//!    (every coordinate within [`ReplanConfig::track_tolerance`]), the plan is kept and its next
//!    `horizon` actions executed without replanning. In a world without mismatch
//!    ([`crate::domain::execution::ModelWorld`]) a solved first plan is therefore executed to its end: the closed loop
//!    reproduces the open-loop result exactly (same actions, steps and cost).
//!
//! Nothing else of the last plan is reused (no warm start of OPEN or of g values).

use crate::domain::execution::{ExecutionError, ExecutionWorld, Rooted};
use crate::domain::{Domain, DomainError};
use crate::search::{Budget, Plan, SearchError, SearchReport};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// How the closed loop runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplanConfig {
    /// Wall-clock budget of each plan, seconds (the paper: 3).
    pub plan_time_s: f64,
    /// Edge budget of each plan (`None`: only the wall clock). With one thread and a seed, an
    /// edge budget makes every plan deterministic.
    pub plan_edges: Option<u64>,
    /// Actions executed from each plan before replanning (the paper: 10).
    pub horizon: usize,
    /// Most actions executed in the episode.
    pub max_actions: usize,
    /// Wall-clock limit of the whole episode, seconds (planning and execution).
    pub max_wall_s: f64,
    /// Largest per-coordinate difference (in [`Domain::state_to_vec`] units) between the
    /// observed and the predicted state for a solved plan to be kept (see the module docs).
    /// Negative: never keep a plan.
    pub track_tolerance: f64,
    /// Searches retried (each with a fresh seed) when one returns no action, before the
    /// episode ends with [`EpisodeEnd::NoPlan`].
    pub empty_retries: usize,
}

impl Default for ReplanConfig {
    fn default() -> Self {
        ReplanConfig {
            plan_time_s: 3.0,
            plan_edges: None,
            horizon: 10,
            max_actions: 300,
            max_wall_s: 600.0,
            track_tolerance: 1e-9,
            empty_retries: 2,
        }
    }
}

impl ReplanConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), ReplanError> {
        let bad = |m: &str| Err(ReplanError::InvalidConfig(m.into()));
        // A year is the longest a limit may be (Duration panics on absurd values).
        const MAX_S: f64 = 365.0 * 86_400.0;
        if !(self.plan_time_s.is_finite() && self.plan_time_s > 0.0 && self.plan_time_s <= MAX_S) {
            return bad("plan_time_s must be positive and at most a year");
        }
        if self.plan_edges == Some(0) {
            return bad("plan_edges must be positive");
        }
        if self.horizon == 0 {
            return bad("horizon must be positive");
        }
        if self.max_actions == 0 {
            return bad("max_actions must be positive");
        }
        if !(self.max_wall_s.is_finite() && self.max_wall_s > 0.0 && self.max_wall_s <= MAX_S) {
            return bad("max_wall_s must be positive and at most a year");
        }
        if self.track_tolerance.is_nan() {
            return bad("track_tolerance must not be NaN");
        }
        Ok(())
    }

    /// The budget of one plan, given the time left in the episode.
    pub fn plan_budget(&self, time_left: Duration) -> Budget {
        let t = Duration::from_secs_f64(self.plan_time_s).min(time_left);
        let b = Budget::default().with_time_limit(t);
        match self.plan_edges {
            Some(n) => b.with_edges(n),
            None => b,
        }
    }
}

/// Why a closed-loop episode could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplanError {
    /// A [`ReplanConfig`] field is out of range.
    #[error("invalid closed-loop configuration: {0}")]
    InvalidConfig(String),
    /// The episode's start cannot start a search.
    #[error(transparent)]
    Domain(#[from] DomainError),
    /// The first search failed (bad parameters, a proposer error).
    #[error(transparent)]
    Search(#[from] SearchError),
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "end", content = "detail", rename_all = "kebab-case")]
pub enum EpisodeEnd {
    /// The observed state satisfies the goal.
    Solved,
    /// [`ReplanConfig::max_actions`] actions were executed.
    ActionLimit,
    /// [`ReplanConfig::max_wall_s`] passed.
    TimeLimit,
    /// A search returned no action to take (not even a partial plan).
    NoPlan,
    /// The execution world refused an action (a collision there).
    ExecutionFailed(String),
    /// The observed state cannot start a search (e.g. pushed into an obstacle).
    InvalidState(String),
    /// A later search failed.
    SearchFailed(String),
}

impl EpisodeEnd {
    /// A short name (`solved`, `action-limit`, ...).
    pub fn as_str(&self) -> &'static str {
        match self {
            EpisodeEnd::Solved => "solved",
            EpisodeEnd::ActionLimit => "action-limit",
            EpisodeEnd::TimeLimit => "time-limit",
            EpisodeEnd::NoPlan => "no-plan",
            EpisodeEnd::ExecutionFailed(_) => "execution-failed",
            EpisodeEnd::InvalidState(_) => "invalid-state",
            EpisodeEnd::SearchFailed(_) => "search-failed",
        }
    }
}

/// One plan of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// Index of the first action executed from this plan.
    pub at_action: usize,
    /// The search's status (`solved`, `budget-exhausted`, ...).
    pub status: String,
    /// Planning wall time, seconds.
    pub planning_time_s: f64,
    /// Steps of the plan.
    pub steps: usize,
    /// Edges evaluated.
    pub edges_evaluated: u64,
    /// Expansions.
    pub expansions: u64,
    /// Actions executed from it.
    pub executed: usize,
}

/// What a closed-loop episode did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeReport {
    /// How it ended.
    #[serde(flatten)]
    pub end: EpisodeEnd,
    /// Whether the goal was reached in the execution world.
    pub success: bool,
    /// Actions executed.
    pub steps_executed: usize,
    /// Searches run.
    pub plans: usize,
    /// Each plan.
    pub plan_records: Vec<PlanRecord>,
    /// Model cost of the executed actions.
    pub executed_cost: f64,
    /// The planning domain's distance to goal at the final observed state.
    pub final_distance: f64,
    /// The final observed state ([`Domain::state_to_vec`]).
    pub final_state: Vec<f64>,
    /// The executed actions.
    pub actions: Vec<Vec<f32>>,
    /// The model cost of each executed action.
    pub costs: Vec<f64>,
    /// The observed states, start first.
    pub states: Vec<Vec<f64>>,
    /// Wall time of the episode, seconds.
    pub wall_time_s: f64,
}

impl EpisodeReport {
    /// Planning time of every plan, seconds.
    pub fn planning_times(&self) -> Vec<f64> {
        self.plan_records
            .iter()
            .map(|p| p.planning_time_s)
            .collect()
    }
}

/// Plans, executes and replans (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Replanner {
    cfg: ReplanConfig,
}

impl Replanner {
    /// A replanner; refused when the configuration is out of range.
    pub fn new(cfg: ReplanConfig) -> Result<Self, ReplanError> {
        cfg.validate()?;
        Ok(Replanner { cfg })
    }

    /// The configuration.
    pub fn config(&self) -> &ReplanConfig {
        &self.cfg
    }

    /// Runs one episode from `domain`'s start in `world`; `plan` is called with the domain
    /// re-rooted at each observed state and the budget of that plan (any search fits, e.g.
    /// [`crate::experiments::run_algorithm`]). A retry after a search that returned no action
    /// calls `plan` again from the same state: a closure that should then sample differently
    /// varies its seed per call (as [`crate::experiments::closed_loop::episode`] does). Errors only when the first search cannot run;
    /// everything that goes wrong later ends the episode with its reason.
    pub fn run<D, W, F>(
        &self,
        domain: &D,
        world: &mut W,
        mut plan: F,
    ) -> Result<EpisodeReport, ReplanError>
    where
        D: Domain,
        W: ExecutionWorld<D>,
        F: FnMut(&Rooted<'_, D>, &Budget) -> Result<SearchReport<D::State>, SearchError>,
    {
        let cfg = &self.cfg;
        let t0 = Instant::now();
        let limit = Duration::from_secs_f64(cfg.max_wall_s);
        domain.check_start(&domain.start())?;
        let mut state = world.reset(domain, &domain.start());
        let mut rep = EpisodeReport {
            end: EpisodeEnd::NoPlan,
            success: false,
            steps_executed: 0,
            plans: 0,
            plan_records: Vec::new(),
            executed_cost: 0.0,
            final_distance: 0.0,
            final_state: Vec::new(),
            actions: Vec::new(),
            costs: Vec::new(),
            states: vec![domain.state_to_vec(&state)],
            wall_time_s: 0.0,
        };
        // The plan being executed and the index of its next action.
        let mut current: Option<(Plan<D::State>, usize)> = None;
        // Consecutive searches that returned no action (each retried with a fresh seed).
        let mut empty = 0usize;
        let end = 'episode: loop {
            if domain.is_goal(&state) {
                break EpisodeEnd::Solved;
            }
            if rep.steps_executed >= cfg.max_actions {
                break EpisodeEnd::ActionLimit;
            }
            if t0.elapsed() >= limit {
                break EpisodeEnd::TimeLimit;
            }
            let keep = current.take().filter(|(p, next)| {
                *next < p.actions.len() && on_track(domain, &state, &p.states[*next], cfg)
            });
            let (p, mut next) = match keep {
                Some(kept) => kept,
                None => {
                    let rooted = match Rooted::new(domain, state.clone()) {
                        Ok(r) => r,
                        Err(e) => break EpisodeEnd::InvalidState(e.to_string()),
                    };
                    let budget = cfg.plan_budget(limit.saturating_sub(t0.elapsed()));
                    let report = match plan(&rooted, &budget) {
                        Ok(r) => r,
                        Err(e) if rep.plans == 0 => return Err(e.into()),
                        Err(e) => break EpisodeEnd::SearchFailed(e.to_string()),
                    };
                    rep.plans += 1;
                    let solved = report.outcome.is_solved();
                    let p = report.outcome.plan().clone();
                    rep.plan_records.push(PlanRecord {
                        at_action: rep.steps_executed,
                        status: report.outcome.status().as_str().into(),
                        planning_time_s: report.stats.wall_time_s,
                        steps: p.steps(),
                        edges_evaluated: report.stats.edges_evaluated,
                        expansions: report.stats.expansions,
                        executed: 0,
                    });
                    if p.actions.is_empty() {
                        empty += 1;
                        if empty > cfg.empty_retries {
                            break EpisodeEnd::NoPlan;
                        }
                        continue;
                    }
                    empty = 0;
                    // Only solved plans are kept beyond the horizon.
                    let p = if solved { p } else { truncate(p, cfg.horizon) };
                    (p, 0)
                }
            };
            let stop = (next + cfg.horizon).min(p.actions.len());
            while next < stop {
                let a = &p.actions[next];
                match world.execute(domain, a) {
                    Ok((s, c)) => {
                        rep.executed_cost += c;
                        rep.actions.push(a.clone());
                        rep.costs.push(c);
                        rep.states.push(domain.state_to_vec(&s));
                        rep.steps_executed += 1;
                        if let Some(last) = rep.plan_records.last_mut() {
                            last.executed += 1;
                        }
                        state = s;
                        next += 1;
                    }
                    Err(ExecutionError::Collision(m)) | Err(ExecutionError::InvalidAction(m)) => {
                        break 'episode EpisodeEnd::ExecutionFailed(m)
                    }
                }
                if domain.is_goal(&state) {
                    break 'episode EpisodeEnd::Solved;
                }
                if rep.steps_executed >= cfg.max_actions {
                    break 'episode EpisodeEnd::ActionLimit;
                }
                if t0.elapsed() >= limit {
                    break 'episode EpisodeEnd::TimeLimit;
                }
            }
            current = Some((p, next));
        };
        rep.success = end == EpisodeEnd::Solved;
        rep.end = end;
        rep.final_distance = domain.distance_to_goal(&state);
        rep.final_state = domain.state_to_vec(&state);
        rep.wall_time_s = t0.elapsed().as_secs_f64();
        Ok(rep)
    }
}

/// Whether the observed state is the predicted one (see [`ReplanConfig::track_tolerance`]).
fn on_track<D: Domain>(
    domain: &D,
    observed: &D::State,
    predicted: &D::State,
    cfg: &ReplanConfig,
) -> bool {
    let (a, b) = (
        domain.state_to_vec(observed),
        domain.state_to_vec(predicted),
    );
    a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| (x - y).abs() <= cfg.track_tolerance)
}

/// The first `n` actions of `p`.
fn truncate<S>(mut p: Plan<S>, n: usize) -> Plan<S> {
    if p.actions.len() > n {
        p.actions.truncate(n);
        p.costs.truncate(n);
        p.states.truncate(n + 1);
    }
    p
}
