//! The parallel edge-based best-first search shared by PACHS and ePA*SE.
//!
//! This is the worker loop of Algorithm 1 of the PACHS paper (and of ePA*SE, which it
//! generalises). What differs between the two algorithms is only where actions and their
//! heuristic values come from, which an [`EdgeGenerator`] supplies:
//!
//! * PACHS: the actor proposes `K` actions for a state and the critic scores each, so every
//!   evaluation edge has its own `h = Q(s, a)`; a successor inherits `h = Q - c`.
//! * ePA*SE: a fixed set of motion primitives, all with the state's hand-made `h(s)`; a
//!   successor gets `h(s')`.
//!
//! The loop, run by `threads` workers (the numbers are the steps of Algorithm 1 of the paper):
//!
//! 1. lock; pop the best edge; unlock.
//! 2. expansion edge `(s, dummy)`: mark `s` closed; with no lock held, generate its actions;
//!    lock; push one evaluation edge per action with `f = g(s) + w * h(s, a)`; unlock.
//! 3. evaluation edge `(s, a)`: with no lock held, `evaluate(s, a) -> (s', c)` and the goal
//!    test on `s'`; lock; if `s'` is not closed and `g(s) + c` improves `g(s')`, set g and
//!    parent and push `(s', dummy)` with `f = g(s') + w * h(s')`; unlock.
//! 4. stop on goal, on budget (edges, expansions), on time, on cancel, or when OPEN is empty and
//!    no worker is busy (nothing can ever be pushed again).
//!
//! Locks guard OPEN, CLOSED and g only, never an edge evaluation or a proposer call. A panic in
//! either is caught on its worker, stops the search, and is returned as
//! [`SearchError::WorkerPanicked`] once every worker has been joined.

mod generator;
mod shared;
mod worker;

pub use generator::{EdgeGenerator, Edges, PendingActions};
pub(crate) use shared::EngineParams;

use super::open::{Arrival, EdgeKind, OpenList, SearchGraph};
use super::{panic_message, Budget, Limits, Outcome, SearchError, SearchReport, Stats};
use crate::domain::Domain;
use shared::{Shared, Stop};
use std::sync::{Condvar, Mutex, PoisonError};

/// Runs the edge-based search. Preconditions (checked by the callers): `threads >= 1`, `w`
/// finite and non-negative, the start state valid.
///
/// `warm` (a warm start; empty: none) is a sequence of actions from the start, each with the
/// heuristic value it was ranked by, e.g. the rest of a previous plan: before the workers start,
/// it is evaluated edge by edge from the start, and every state it reaches enters the graph and
/// OPEN as if the search had found it (its expansion edge at `g + w * h`), up to the first edge
/// the domain refuses or that lands in a known cell. A warm-start state that reaches the goal
/// ends the search at once. Its edges are counted in `Stats::warm_start_edges`, not in the
/// budget.
pub(crate) fn run<D: Domain, G: EdgeGenerator<D>>(
    domain: &D,
    generator: &G,
    params: &EngineParams,
    budget: &Budget,
    warm: &[(Vec<f32>, f64)],
) -> Result<SearchReport<D::State>, SearchError> {
    let limits = Limits::new(budget);
    // The start was checked by the driver (`super::drive`), and a solved plan is replayed there.
    let start = domain.start();
    let mut stats = Stats {
        algorithm: params.algorithm.to_string(),
        threads: params.threads,
        ..Stats::default()
    };

    if domain.is_goal(&start) {
        stats.wall_time_s = limits.start.elapsed().as_secs_f64();
        return Ok(SearchReport::new(
            Outcome::Solved(super::Plan::at(start)),
            stats,
        ));
    }

    let mut graph = SearchGraph::new(
        start.clone(),
        domain.state_key(&start),
        domain.distance_to_goal(&start),
    );
    let mut open = OpenList::with_exploration(params.epsilon, params.seed);
    open.push(0.0, 0, EdgeKind::Expansion);
    let stop = warm_start(
        domain, generator, params, warm, &mut graph, &mut open, &mut stats,
    );
    let shared = Mutex::new(Shared::new(open, graph, stop));
    let cv = Condvar::new();

    let worker_stats: Vec<Result<Stats, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..params.threads)
            .map(|_| {
                scope.spawn(|| worker::worker(domain, generator, params, &limits, &shared, &cv))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().map_err(|p| panic_message(p.as_ref())))
            .collect()
    });

    let mut engine_panic = None;
    for ws in &worker_stats {
        match ws {
            Ok(s) => stats.absorb(s),
            Err(msg) => engine_panic = Some(msg.clone()),
        }
    }
    let shared = shared.into_inner().unwrap_or_else(PoisonError::into_inner);
    stats.peak_open = shared.open.peak();
    stats.random_picks = shared.open.random_picks();
    stats.in_flight_peak = shared.in_flight_peak;
    stats.wall_time_s = limits.start.elapsed().as_secs_f64();
    if let Some(msg) = engine_panic {
        return Err(SearchError::WorkerPanicked(msg));
    }
    report(shared, stats)
}

/// Evaluates the warm start `warm` edge by edge from the start (node 0), adding every state it
/// reaches to `graph` and its expansion edge to `open` (see [`run`]). Returns the goal stop when
/// a warm-start state reaches the goal.
fn warm_start<D: Domain, G: EdgeGenerator<D>>(
    domain: &D,
    generator: &G,
    params: &EngineParams,
    warm: &[(Vec<f32>, f64)],
    graph: &mut SearchGraph<D::State>,
    open: &mut OpenList,
    stats: &mut Stats,
) -> Option<Stop> {
    let (mut at, mut g) = (0, 0.0);
    for (action, h) in warm {
        let t = domain.evaluate(&graph.node(at).state, action);
        stats.warm_start_edges += 1;
        if !(t.valid && t.cost.is_finite() && t.cost >= 0.0) {
            break;
        }
        let cost = t.cost + params.step_cost;
        let h_next = generator.successor_h(domain, &t.next, *h, cost);
        let arrival = Arrival {
            key: domain.state_key(&t.next),
            distance_to_goal: domain.distance_to_goal(&t.next),
            g: g + cost,
            parent: at,
            action: action.clone(),
            cost: t.cost,
            edge_h: *h,
            state: t.next,
        };
        if domain.is_goal(&arrival.state) {
            return Some(Stop::Goal(graph.add_goal(arrival)));
        }
        match graph.relax(arrival) {
            Some(id) => {
                // The parent now has a child: like an expanded node it must not be improved
                // (its state would change under the child), yet it keeps its expansion edge
                // in OPEN for the proposer's actions (as a widening round does).
                let n = graph.node_mut(at);
                n.closed = true;
                n.widening.reopened = true;
                graph.node_mut(id).h = h_next;
                let f = g + cost + params.w * h_next;
                open.push(
                    if f.is_nan() { f64::INFINITY } else { f },
                    id,
                    EdgeKind::Expansion,
                );
                (at, g) = (id, g + cost);
            }
            None => break,
        }
    }
    None
}

/// The report once every worker has been joined: the goal's plan, or the best partial plan.
fn report<S: Clone>(shared: Shared<S>, stats: Stats) -> Result<SearchReport<S>, SearchError> {
    let end = match shared.stop {
        Some(Stop::Error(e)) => return Err(e),
        Some(Stop::Goal(id)) => id,
        // The best partial plan; when that is the start itself (every state found is farther
        // from the goal), the best one that moves, so that a search with any valid move
        // answers with one.
        _ => match (shared.graph.best(), shared.graph.best_moved()) {
            (0, Some(m)) => m,
            (b, _) => b,
        },
    };
    let (plan, plan_heuristic) = shared.graph.path_and_heuristic(end);
    let outcome = match shared.stop {
        Some(Stop::Goal(_)) => Outcome::Solved(plan),
        Some(Stop::Status(st)) => Outcome::new(st, plan),
        _ => Outcome::NoSolution(plan),
    };
    Ok(SearchReport {
        outcome,
        stats,
        plan_heuristic,
    })
}
