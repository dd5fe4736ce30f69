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
//! 5. **commitment** ([`ReplanConfig::commit`]): when the observed state is off the plan's
//!    prediction, the rest of a solved plan is re-simulated from the observed state in the
//!    planning model ([`Domain::evaluate`], edge by edge, up to the first edge the model
//!    refuses); when the re-simulated rest still reaches the goal, it is the plan from here (no
//!    search), so the robot keeps following the plan it committed to while that plan still
//!    works. [`Commit::Track`] (the default) checks after every action and follows the plan past
//!    the horizon, searching as soon as its rest fails; [`Commit::Repair`] checks at each
//!    horizon's end (a kept plan is recorded with status `repaired`); [`Commit::Replan`]
//!    searches afresh every horizon (the paper's protocol).
//!
//! No search state (OPEN, g values) carries over between searches.

mod episode;

use crate::domain::execution::{ExecutionWorld, Rooted};
use crate::domain::{Domain, DomainError};
use crate::search::{Budget, SearchError, SearchReport};
use episode::{Episode, Searched};
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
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
    /// What happens to a solved plan when the observed state is off its prediction (see the
    /// module docs).
    pub commit: Commit,
    /// How near the goal ([`Domain::distance_to_goal`] units; PushT: metres of pose distance,
    /// the yaw error counted at 0.1 m/rad) the re-simulated rest of a committed plan may end
    /// and still be followed: its last actions are then replanned when the robot gets there,
    /// instead of the whole plan when the world first drifts (0: the rest must reach the goal).
    pub track_slack: f64,
    /// Warm-start each search with the rest of the committed plan it replaces (see
    /// [`Replanner::run_warm`]; off by default: on the PushT fixed goal in the `maniskill`
    /// world it solved 4 of 8 episodes where tracking alone solved 19 of 20).
    pub warm_start: bool,
}

/// How a replanner treats a solved plan once the world has drifted from its prediction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Commit {
    /// Search afresh from every off-track state.
    Replan,
    /// At each horizon's end, re-simulate the rest of the plan from the observed state; keep
    /// it while it still reaches the goal in the planning model, else search.
    Repair,
    /// Track the plan: after every action re-simulate its rest from the observed state, and
    /// follow it (past the horizon) while it still reaches the goal in the planning model;
    /// search as soon as it does not. The horizon still bounds the actions taken from a plan
    /// that did not reach the goal.
    #[default]
    Track,
}

impl std::str::FromStr for Commit {
    type Err = crate::util::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "replan" => Ok(Commit::Replan),
            "repair" => Ok(Commit::Repair),
            "track" => Ok(Commit::Track),
            _ => Err(crate::util::UnknownName::new(
                "commit policy",
                s,
                "replan, repair, track",
            )),
        }
    }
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
            commit: Commit::default(),
            track_slack: 0.0,
            warm_start: false,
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
        if !(self.track_slack.is_finite() && self.track_slack >= 0.0) {
            return bad("track_slack must be finite and non-negative");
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
    /// The search's status (`solved`, `budget-exhausted`, ...), or `repaired` for a plan
    /// re-simulated from the observed state (no search; [`Commit::Repair`]).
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
    /// Plans kept by re-simulating their rest from an off-track state ([`Commit::Repair`]).
    #[serde(default)]
    pub repairs: usize,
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
    /// Planning time of every search, seconds (repairs are not searches).
    pub fn planning_times(&self) -> Vec<f64> {
        self.plan_records
            .iter()
            .filter(|p| p.status != "repaired")
            .map(|p| p.planning_time_s)
            .collect()
    }

    /// How well plans commit: the mean, over consecutive plans (searched or repaired) where
    /// the first had actions executed, of (its steps - the next one's steps) / actions executed
    /// from it. 1.0: each new plan is the old one's rest (the plan is followed); 0: plans do not
    /// shrink as the robot acts. `None` with fewer than two plans.
    pub fn plan_decrease_per_action(&self) -> Option<f64> {
        let r = &self.plan_records;
        let v: Vec<f64> = r
            .windows(2)
            .filter(|w| w[0].executed > 0)
            .map(|w| (w[0].steps as f64 - w[1].steps as f64) / w[0].executed as f64)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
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
    /// [`crate::search::run_algorithm`]). A retry after a search that returned no action
    /// calls `plan` again from the same state: a closure that should then sample differently
    /// varies its seed per call (as the experiment runner's closed-loop episodes do). Errors only when the first search cannot run;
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
        self.run_warm(domain, world, |r, b, _| plan(r, b))
    }

    /// [`Replanner::run`], with the plan function also given a warm start: the rest of the
    /// solved plan being replaced (its actions from the observed state, each with the
    /// cost-to-go the search ranked it by, [`SearchReport::plan_heuristic`]; empty when there is
    /// none, or when the search did not report ranking values), for a search that can start
    /// from it ([`crate::search::run_algorithm_warm`]).
    pub fn run_warm<D, W, F>(
        &self,
        domain: &D,
        world: &mut W,
        mut plan: F,
    ) -> Result<EpisodeReport, ReplanError>
    where
        D: Domain,
        W: ExecutionWorld<D>,
        F: FnMut(
            &Rooted<'_, D>,
            &Budget,
            &[(Vec<f32>, f64)],
        ) -> Result<SearchReport<D::State>, SearchError>,
    {
        let cfg = &self.cfg;
        let t0 = Instant::now();
        let limit = Duration::from_secs_f64(cfg.max_wall_s);
        domain.check_start(&domain.start())?;
        let state = world.reset(domain, &domain.start());
        let mut ep = Episode::new(cfg, domain, t0, limit, state);
        // The plan being executed, the values its actions were ranked by (possibly none), and
        // the index of its next action.
        let mut current = None;
        // Consecutive searches that returned no action (each retried with a fresh seed).
        let mut empty = 0usize;
        let end = loop {
            if let Some(end) = ep.over() {
                break end;
            }
            let (keep, warm) = ep.reuse(current.take());
            let kept = match keep {
                Some(kept) => kept,
                None => match ep.search(&mut plan, &warm, &mut empty)? {
                    Searched::Plan(fresh) => fresh,
                    Searched::Retry => continue,
                    Searched::End(end) => break end,
                },
            };
            match ep.execute(world, kept) {
                ControlFlow::Continue(rest) => current = Some(rest),
                ControlFlow::Break(end) => break end,
            }
        };
        Ok(ep.finish(end))
    }
}
