//! The steps of one closed-loop episode ([`super::Replanner::run_warm`]): check the episode's
//! limits, reuse (or repair) the plan being executed, search afresh, execute a horizon, and
//! the report at the end; with the helpers that re-simulate and compare plans.

use super::{Commit, EpisodeEnd, EpisodeReport, PlanRecord, ReplanConfig, ReplanError};
use crate::domain::execution::{ExecutionError, ExecutionWorld, Rooted};
use crate::domain::Domain;
use crate::search::{Budget, Plan, SearchError, SearchReport};
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// The plan being executed, the values its actions were ranked by (possibly none), and the
/// index of its next action.
pub(super) type Current<S> = (Plan<S>, Vec<f64>, usize);

/// A warm start: actions, each with the value it was ranked by.
type Warm = Vec<(Vec<f32>, f64)>;

/// What a search step ([`Episode::search`]) gives.
pub(super) enum Searched<S> {
    /// A plan to execute from its first action.
    Plan(Current<S>),
    /// The search returned no action: look again (a retry with a fresh seed).
    Retry,
    /// The episode ends.
    End(EpisodeEnd),
}

/// One episode under way: what the closed loop's steps share.
pub(super) struct Episode<'a, D: Domain> {
    cfg: &'a ReplanConfig,
    domain: &'a D,
    /// When the episode started, and its wall-clock limit.
    t0: Instant,
    limit: Duration,
    /// The observed state.
    state: D::State,
    rep: EpisodeReport,
}

impl<'a, D: Domain> Episode<'a, D> {
    /// An episode at its observed start `state` (nothing executed or planned yet).
    pub(super) fn new(
        cfg: &'a ReplanConfig,
        domain: &'a D,
        t0: Instant,
        limit: Duration,
        state: D::State,
    ) -> Self {
        let rep = EpisodeReport {
            end: EpisodeEnd::NoPlan,
            success: false,
            steps_executed: 0,
            plans: 0,
            repairs: 0,
            plan_records: Vec::new(),
            executed_cost: 0.0,
            final_distance: 0.0,
            final_state: Vec::new(),
            actions: Vec::new(),
            costs: Vec::new(),
            states: vec![domain.state_to_vec(&state)],
            wall_time_s: 0.0,
        };
        Episode {
            cfg,
            domain,
            t0,
            limit,
            state,
            rep,
        }
    }

    /// Whether the episode is over at the observed state: the goal reached, the action limit
    /// or the wall-clock limit (checked in that order).
    pub(super) fn over(&self) -> Option<EpisodeEnd> {
        if self.domain.is_goal(&self.state) {
            return Some(EpisodeEnd::Solved);
        }
        if self.rep.steps_executed >= self.cfg.max_actions {
            return Some(EpisodeEnd::ActionLimit);
        }
        if self.t0.elapsed() >= self.limit {
            return Some(EpisodeEnd::TimeLimit);
        }
        None
    }

    /// The plan to go on with from the observed state without a search: `current` when the
    /// state is on its prediction, else its repaired rest ([`ReplanConfig::commit`]); `None`
    /// when a search must run, with the rest of the plan it replaces as its warm start (when
    /// [`ReplanConfig::warm_start`]; else empty).
    pub(super) fn reuse(
        &mut self,
        current: Option<Current<D::State>>,
    ) -> (Option<Current<D::State>>, Warm) {
        let (cfg, domain, rep) = (self.cfg, self.domain, &mut self.rep);
        let state = &self.state;
        // The rest of the solved plan being replaced, as a warm start of the next search.
        let mut warm: Warm = Vec::new();
        let keep = match current {
            Some((p, h, next)) if next < p.actions.len() => {
                if on_track(domain, state, &p.states[next], cfg) {
                    Some((p, h, next))
                } else if cfg.commit != Commit::Replan && domain.is_goal(p.last()) {
                    let t = Instant::now();
                    let fixed = repair(domain, state, &p.actions[next..], cfg.track_slack);
                    if let Some((q, evaluated)) = fixed {
                        rep.repairs += 1;
                        rep.plan_records.push(PlanRecord {
                            at_action: rep.steps_executed,
                            status: "repaired".into(),
                            planning_time_s: t.elapsed().as_secs_f64(),
                            steps: q.steps(),
                            edges_evaluated: evaluated,
                            expansions: 0,
                            executed: 0,
                        });
                        let hq = rest(&h, next);
                        Some((q, hq, 0))
                    } else {
                        if cfg.warm_start {
                            warm = warm_start(&p, &h, next);
                        }
                        None
                    }
                } else {
                    // Replan (or a plan that did not reach the goal): a fresh search.
                    None
                }
            }
            _ => None,
        };
        (keep, warm)
    }

    /// Searches from the observed state with `plan` under the plan budget (warm-started with
    /// `warm`) and records the plan; `empty` counts the searches in a row that returned no
    /// action. Errors only when the episode's first search fails.
    pub(super) fn search<F>(
        &mut self,
        plan: &mut F,
        warm: &[(Vec<f32>, f64)],
        empty: &mut usize,
    ) -> Result<Searched<D::State>, ReplanError>
    where
        F: FnMut(
            &Rooted<'_, D>,
            &Budget,
            &[(Vec<f32>, f64)],
        ) -> Result<SearchReport<D::State>, SearchError>,
    {
        let (cfg, rep) = (self.cfg, &mut self.rep);
        let rooted = match Rooted::new(self.domain, self.state.clone()) {
            Ok(r) => r,
            Err(e) => return Ok(Searched::End(EpisodeEnd::InvalidState(e.to_string()))),
        };
        let budget = cfg.plan_budget(self.limit.saturating_sub(self.t0.elapsed()));
        let report = match plan(&rooted, &budget, warm) {
            Ok(r) => r,
            Err(e) if rep.plans == 0 => return Err(e.into()),
            Err(e) => return Ok(Searched::End(EpisodeEnd::SearchFailed(e.to_string()))),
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
            *empty += 1;
            if *empty > cfg.empty_retries {
                return Ok(Searched::End(EpisodeEnd::NoPlan));
            }
            return Ok(Searched::Retry);
        }
        *empty = 0;
        // The values the plan's actions were ranked by, when the search reports them for every
        // action (PACHS, ePA*SE).
        let h = if report.plan_heuristic.len() == p.actions.len() {
            report.plan_heuristic.clone()
        } else {
            Vec::new()
        };
        // Only solved plans are kept beyond the horizon.
        let p = if solved { p } else { truncate(p, cfg.horizon) };
        Ok(Searched::Plan((p, h, 0)))
    }

    /// Executes the plan in `world` from its action `next` up to the horizon (tracking a solved
    /// plan: to its end, repairing its rest whenever the world drifts off it). Breaks with the
    /// episode's end, or continues with the plan and the index of its next action.
    pub(super) fn execute<W: ExecutionWorld<D>>(
        &mut self,
        world: &mut W,
        (p, h, mut next): Current<D::State>,
    ) -> ControlFlow<EpisodeEnd, Current<D::State>> {
        let (cfg, domain) = (self.cfg, self.domain);
        let (mut p, mut h) = (p, h);
        let solved_plan = domain.is_goal(p.last());
        // Tracking a solved plan: no horizon, the rest is checked after every action.
        let tracking = cfg.commit == Commit::Track && solved_plan;
        let mut stop = if tracking {
            p.actions.len()
        } else {
            (next + cfg.horizon).min(p.actions.len())
        };
        while next < stop {
            let a = &p.actions[next];
            match world.execute(domain, a) {
                Ok((s, c)) => {
                    let rep = &mut self.rep;
                    rep.executed_cost += c;
                    rep.actions.push(a.clone());
                    rep.costs.push(c);
                    rep.states.push(domain.state_to_vec(&s));
                    rep.steps_executed += 1;
                    if let Some(last) = rep.plan_records.last_mut() {
                        last.executed += 1;
                    }
                    self.state = s;
                    next += 1;
                }
                Err(ExecutionError::Collision(m)) | Err(ExecutionError::InvalidAction(m)) => {
                    return ControlFlow::Break(EpisodeEnd::ExecutionFailed(m))
                }
            }
            if let Some(end) = self.over() {
                return ControlFlow::Break(end);
            }
            if tracking
                && next < p.actions.len()
                && !on_track(domain, &self.state, &p.states[next], cfg)
            {
                match repair(domain, &self.state, &p.actions[next..], cfg.track_slack) {
                    Some((q, _)) => {
                        self.rep.repairs += 1;
                        h = rest(&h, next);
                        p = q;
                        next = 0;
                        stop = p.actions.len();
                    }
                    // The rest no longer reaches the goal: search now.
                    None => break,
                }
            }
        }
        // (Broken off while tracking: the top of the loop finds the plan off track, and
        // searches from here, warm-started with its rest.)
        ControlFlow::Continue((p, h, next))
    }

    /// The episode's report, once it has ended with `end`.
    pub(super) fn finish(self, end: EpisodeEnd) -> EpisodeReport {
        let mut rep = self.rep;
        rep.success = end == EpisodeEnd::Solved;
        rep.end = end;
        rep.final_distance = self.domain.distance_to_goal(&self.state);
        rep.final_state = self.domain.state_to_vec(&self.state);
        rep.wall_time_s = self.t0.elapsed().as_secs_f64();
        rep
    }
}

/// The ranking values from action `next` on (none when there are none).
fn rest(h: &[f64], next: usize) -> Vec<f64> {
    h.get(next..).map(<[f64]>::to_vec).unwrap_or_default()
}

/// The rest of plan `p` from action `next`, each action with the value it was ranked by, as a
/// search's warm start (empty when the values are missing).
fn warm_start<S>(p: &Plan<S>, h: &[f64], next: usize) -> Vec<(Vec<f32>, f64)> {
    if h.len() != p.actions.len() {
        return Vec::new();
    }
    p.actions[next..]
        .iter()
        .cloned()
        .zip(h[next..].iter().map(|v| v.max(0.0)))
        .collect()
}

/// `actions` re-simulated from `state` in the planning model, up to the first edge the model
/// refuses or the first state that reaches the goal; and whether it reached the goal.
fn resimulate<D: Domain>(
    domain: &D,
    state: &D::State,
    actions: &[Vec<f32>],
) -> (Plan<D::State>, bool) {
    let mut p = Plan::at(state.clone());
    if domain.is_goal(state) {
        return (p, true);
    }
    for a in actions {
        let t = domain.evaluate(p.last(), a);
        if !t.valid {
            return (p, false);
        }
        let goal = domain.is_goal(&t.next);
        p.states.push(t.next);
        p.actions.push(a.clone());
        p.costs.push(t.cost);
        if goal {
            return (p, true);
        }
    }
    (p, false)
}

/// The rest of a plan re-simulated from `state` when it still reaches the goal, or ends within
/// `slack` of it with every edge accepted (see [`resimulate`] and
/// [`ReplanConfig::track_slack`]), with the edges evaluated.
fn repair<D: Domain>(
    domain: &D,
    state: &D::State,
    actions: &[Vec<f32>],
    slack: f64,
) -> Option<(Plan<D::State>, u64)> {
    let (p, goal) = resimulate(domain, state, actions);
    let n = p.steps();
    let near = n == actions.len() && domain.distance_to_goal(p.last()) <= slack;
    (goal || near).then_some((p, n as u64))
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
