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

use super::open::{Arrival, EdgeKind, NodeId, OpenList, SearchGraph};
use super::{panic_message, Budget, Limits, Outcome, SearchError, SearchReport, Stats, Status};
use crate::domain::Domain;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// The actions of an expansion, each with its heuristic value `h(s, a)`.
pub type Edges = Vec<(Vec<f32>, f64)>;

/// Where the actions of an expansion and their heuristic values come from.
pub trait EdgeGenerator<D: Domain>: Sync {
    /// The actions to try from `state` (node `node`; `round` is 0 for its first expansion and
    /// counts its progressive-widening re-expansions, so a sampling generator draws fresh
    /// actions each round), each with its heuristic value `h(s, a)` (finite, non-negative).
    /// Non-finite proposals must be dropped here and counted in `stats.nan_proposals_dropped`.
    fn generate(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Result<Vec<(Vec<f32>, f64)>, SearchError>;

    /// The heuristic of a successor `next`, reached by an edge of heuristic value `edge_h` and
    /// cost `cost` (the domain's cost plus the search's per-edge `step_cost`).
    fn successor_h(&self, domain: &D, next: &D::State, edge_h: f64, cost: f64) -> f64;

    /// Extra actions of a recovery expansion (OPEN ran empty before the budget, see
    /// [`EngineParams::recover`]) of `state`, whose expansion edge had heuristic `h`: each with
    /// its heuristic value. The default has none (the re-expansion then only draws fresh
    /// actions from [`EdgeGenerator::generate`]).
    fn recovery_actions(&self, _domain: &D, _state: &D::State, _h: f64) -> Edges {
        Vec::new()
    }

    /// Whether a recovery expansion can produce anything new (a generator whose actions are
    /// the same every round, and has no fallback actions, cannot: the search then stops when
    /// OPEN is empty, as before).
    fn can_recover(&self) -> bool {
        false
    }

    /// Starts generating the actions of an expansion and returns without waiting where they
    /// come later (asynchronous expansions, `EngineParams::in_flight > 0`). The default
    /// generates them now.
    fn begin(
        &self,
        domain: &D,
        state: &D::State,
        node: NodeId,
        round: u32,
        stats: &mut Stats,
    ) -> Box<dyn PendingActions> {
        Box::new(Ready(Some(
            self.generate(domain, state, node, round, stats),
        )))
    }
}

/// The actions of an expansion on their way ([`EdgeGenerator::begin`]).
pub trait PendingActions: Send {
    /// The actions (as [`EdgeGenerator::generate`] returns them) once they have arrived, handed
    /// out once; waits up to `wait` for them (`Some(ZERO)`: not at all, `None`: however long
    /// it takes). Called with the search's lock held when `wait` is zero: it must not block.
    fn poll(
        &mut self,
        wait: Option<Duration>,
        stats: &mut Stats,
    ) -> Option<Result<Edges, SearchError>>;
}

/// Actions generated at once.
struct Ready(Option<Result<Edges, SearchError>>);

impl PendingActions for Ready {
    fn poll(&mut self, _: Option<Duration>, _: &mut Stats) -> Option<Result<Edges, SearchError>> {
        self.0.take()
    }
}

/// Parameters of the engine.
#[derive(Clone, Debug)]
pub(crate) struct EngineParams {
    pub threads: usize,
    pub w: f64,
    pub algorithm: &'static str,
    /// Added to every edge's cost in `g` (not in the plan's costs): the per-step time cost a
    /// critic was trained with, so that `g` and `Q` count the same thing.
    pub step_cost: f64,
    /// Re-expansions allowed per node when all edges of its latest expansion were invalid or
    /// landed in known cells (progressive widening; 0: off).
    pub widen: u32,
    /// Asynchronous expansions: how many expansions may wait for their actions at once while
    /// the workers go on evaluating edges (0: blocking, a worker waits for its expansion).
    pub in_flight: usize,
    /// Epsilon-greedy exploration: the probability that a worker takes a uniformly random
    /// edge of OPEN instead of the best (0: pure best-first).
    pub epsilon: f64,
    /// Seed of the exploration draws.
    pub seed: u64,
    /// A search that always answers: when OPEN runs empty before the budget, every closed node
    /// not yet recovered is expanded once more, in best-first order of its first priority
    /// `g + w * h`, with fresh actions plus the generator's fallback actions
    /// ([`EdgeGenerator::recovery_actions`]); only when OPEN runs empty again with every node
    /// recovered does the search report no solution. Only for generators that
    /// [`EdgeGenerator::can_recover`].
    pub recover: bool,
}

enum Stop {
    Status(Status),
    Goal(NodeId),
    Error(SearchError),
}

struct Shared<S> {
    open: OpenList,
    graph: SearchGraph<S>,
    busy: usize,
    edges_reserved: u64,
    expansions_reserved: u64,
    stop: Option<Stop>,
    /// When the best partial plan was last published, and which node it ended at.
    published: Option<(Instant, NodeId)>,
    /// Expansions waiting for their actions (asynchronous mode), oldest first.
    in_flight: std::collections::VecDeque<InFlight>,
    /// Asynchronous expansions started and not yet done: parked in `in_flight`, being started,
    /// or being waited for. Bounded by `EngineParams::in_flight`.
    outstanding: usize,
    in_flight_peak: usize,
}

struct InFlight {
    node: NodeId,
    g: f64,
    pending: Box<dyn PendingActions>,
}

enum Work<S> {
    Expand {
        node: NodeId,
        state: S,
        g: f64,
        round: u32,
        /// A recovery expansion, with the node's heuristic.
        recovery: Option<f64>,
    },
    Evaluate {
        node: NodeId,
        state: S,
        g: f64,
        action: Vec<f32>,
        h: f64,
    },
    /// Wait (with no lock held) for the oldest expansion in flight.
    Await(InFlight),
}

fn lock<'a, T>(m: &'a Mutex<T>, wait: &mut f64) -> MutexGuard<'a, T> {
    let t0 = Instant::now();
    // No user code ever runs under this lock, so poisoning can only come from a bug in the
    // engine itself; the shared state is still consistent at every unlock point.
    let g = m.lock().unwrap_or_else(PoisonError::into_inner);
    *wait += t0.elapsed().as_secs_f64();
    g
}

/// How long a worker waits at once (for OPEN to fill, or for an answer): 20 ms, less when the
/// deadline is nearer, so that a time limit is noticed on time.
fn slice(limits: &Limits) -> Duration {
    let wait = Duration::from_millis(20);
    match limits.deadline {
        Some(d) => wait.min(d.saturating_duration_since(Instant::now())),
        None => wait,
    }
}

/// Waits on `cv` for at most a [`slice`]; the time counts as lock wait.
fn wait_a_slice<'a, S>(
    sh: MutexGuard<'a, Shared<S>>,
    cv: &Condvar,
    limits: &Limits,
    local: &mut Stats,
) -> MutexGuard<'a, Shared<S>> {
    let t0 = Instant::now();
    let sh = cv
        .wait_timeout(sh, slice(limits))
        .unwrap_or_else(PoisonError::into_inner)
        .0;
    local.lock_wait_s += t0.elapsed().as_secs_f64();
    sh
}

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
    let mut stop = None;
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
            stop = Some(Stop::Goal(graph.add_goal(arrival)));
            break;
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
    let shared = Mutex::new(Shared {
        open,
        graph,
        busy: 0,
        edges_reserved: 0,
        expansions_reserved: 0,
        stop,
        published: None,
        in_flight: Default::default(),
        outstanding: 0,
        in_flight_peak: 0,
    });
    let cv = Condvar::new();

    let worker_stats: Vec<Result<Stats, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..params.threads)
            .map(|_| scope.spawn(|| worker(domain, generator, params, &limits, &shared, &cv)))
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

/// Records why the search stops. The most serious reason wins, the first among equals: a worker
/// panic, then any other error (a proposer failure, which may be the panic's consequence on
/// another worker), then a goal, then a budget, time or cancel stop (an edge reserved within the
/// budget may still be under evaluation when the budget runs out: a goal it reaches wins). A worker that panics after another found the
/// goal (it may have been descheduled mid-edge for the whole search) still makes the search an
/// error, since the domain or proposer is broken.
fn set_stop<S>(sh: &mut Shared<S>, stop: Stop, cv: &Condvar) {
    fn rank(s: &Stop) -> u8 {
        match s {
            Stop::Error(SearchError::WorkerPanicked(_)) => 3,
            Stop::Error(_) => 2,
            Stop::Goal(_) => 1,
            Stop::Status(_) => 0,
        }
    }
    if sh.stop.as_ref().is_none_or(|cur| rank(&stop) > rank(cur)) {
        sh.stop = Some(stop);
    }
    cv.notify_all();
}

/// The best node's path, when it changed since the last snapshot and the last one is at least
/// [`Progress::INTERVAL`](super::Progress::INTERVAL) old (checked in that order, so the common
/// case costs a comparison). Taken under the lock; the snapshot is built after it is released.
fn due_snapshot<S: Clone>(
    sh: &mut Shared<S>,
    limits: &Limits,
) -> Option<super::Snapshot<super::Plan<S>>> {
    let best = sh.graph.best();
    let now = match sh.published {
        Some((_, id)) if id == best => return None,
        Some((t, _)) => {
            let now = Instant::now();
            if now.duration_since(t) < super::Progress::INTERVAL {
                return None;
            }
            now
        }
        None => Instant::now(),
    };
    sh.published = Some((now, best));
    Some(super::Snapshot {
        elapsed_s: limits.start.elapsed().as_secs_f64(),
        edges_reserved: sh.edges_reserved,
        expansions: sh.expansions_reserved,
        distance_to_goal: sh.graph.node(best).distance_to_goal,
        plan: sh.graph.path(best),
    })
}

fn worker<D: Domain, G: EdgeGenerator<D>>(
    domain: &D,
    generator: &G,
    params: &EngineParams,
    limits: &Limits,
    shared: &Mutex<Shared<D::State>>,
    cv: &Condvar,
) -> Stats {
    let mut local = Stats::default();
    loop {
        // ---- 1. lock; pop the best edge; unlock --------------------------------------------
        let mut sh = lock(shared, &mut local.lock_wait_s);
        if let Some(p) = &limits.progress {
            if let Some(snap) = due_snapshot(&mut sh, limits) {
                drop(sh);
                p.publish(snap.into_vecs(domain));
                sh = lock(shared, &mut local.lock_wait_s);
            }
        }
        let work = loop {
            if sh.stop.is_some() {
                break None;
            }
            if let Some(st) = limits.external_stop() {
                set_stop(&mut sh, Stop::Status(st), cv);
                break None;
            }
            if !sh.in_flight.is_empty() {
                harvest(&mut sh, params, &mut local, cv);
                if sh.stop.is_some() {
                    break None; // an answer that arrived was an error
                }
            }
            let Some(top) = sh.open.peek() else {
                if let Some(f) = sh.in_flight.pop_front() {
                    // Nothing to evaluate until an expansion answers: wait for the oldest.
                    sh.busy += 1;
                    break Some(Work::Await(f));
                }
                if sh.busy == 0 {
                    // OPEN is empty and nobody can push: recover once per node, else the
                    // reachable space is exhausted.
                    if params.recover
                        && generator.can_recover()
                        && recover_all(&mut sh, params, &mut local)
                    {
                        continue;
                    }
                    set_stop(&mut sh, Stop::Status(Status::NoSolution), cv);
                    break None;
                }
                sh = wait_a_slice(sh, cv, limits, &mut local);
                continue;
            };
            let node = top.node;
            match top.kind {
                EdgeKind::Expansion => {
                    let n = sh.graph.node(node);
                    if n.closed && !n.widening.reopened {
                        sh.open.pop(); // stale: the node was expanded through a better edge
                        continue;
                    }
                    if !limits.expansions_left(sh.expansions_reserved) {
                        set_stop(&mut sh, Stop::Status(Status::BudgetExhausted), cv);
                        break None;
                    }
                    if params.in_flight > 0 && sh.outstanding >= params.in_flight {
                        // The bound is reached: wait for the oldest before starting another
                        // (or, when every one is being started or waited for by another
                        // worker, until one is done).
                        if let Some(f) = sh.in_flight.pop_front() {
                            sh.busy += 1;
                            break Some(Work::Await(f));
                        }
                        sh = wait_a_slice(sh, cv, limits, &mut local);
                        continue;
                    }
                    if params.in_flight > 0 {
                        sh.outstanding += 1;
                        sh.in_flight_peak = sh.in_flight_peak.max(sh.outstanding);
                    }
                    sh.open.pop();
                    sh.expansions_reserved += 1;
                    sh.busy += 1;
                    // CLOSED on expansion: no other worker expands this state again (unless
                    // progressive widening reopens it for another round).
                    let n = sh.graph.node_mut(node);
                    n.closed = true;
                    n.widening.reopened = false;
                    let recovery = std::mem::take(&mut n.widening.recovery).then_some(n.h);
                    break Some(Work::Expand {
                        node,
                        state: n.state.clone(),
                        g: n.g,
                        round: n.widening.round,
                        recovery,
                    });
                }
                EdgeKind::Evaluation { .. } => {
                    if !limits.edges_left(sh.edges_reserved) {
                        set_stop(&mut sh, Stop::Status(Status::BudgetExhausted), cv);
                        break None;
                    }
                    let edge = sh.open.pop().expect("peeked edge is present");
                    let EdgeKind::Evaluation { action, h } = edge.kind else {
                        unreachable!()
                    };
                    sh.edges_reserved += 1;
                    sh.busy += 1;
                    let n = sh.graph.node(node);
                    break Some(Work::Evaluate {
                        node,
                        state: n.state.clone(),
                        g: n.g,
                        action,
                        h,
                    });
                }
            }
        };
        drop(sh);
        let Some(work) = work else { return local };

        match work {
            // ---- 2. expansion edge: generate actions with no lock held; push them ----------
            Work::Expand {
                node,
                state,
                g,
                round,
                recovery,
            } => {
                local.expansions += 1;
                if let Some(h) = recovery {
                    // A recovery expansion waits for its fresh actions (blocking, in either
                    // mode) and adds the fallback ones.
                    let result = catch_unwind(AssertUnwindSafe(|| {
                        generator
                            .generate(domain, &state, node, round, &mut local)
                            .map(|mut edges| {
                                edges.extend(generator.recovery_actions(domain, &state, h));
                                edges
                            })
                    }))
                    .map_err(|p| panic_message(p.as_ref()));
                    let mut sh = lock(shared, &mut local.lock_wait_s);
                    sh.busy -= 1;
                    if params.in_flight > 0 {
                        sh.outstanding -= 1;
                    }
                    expansion_done(&mut sh, node, g, result, params, &mut local, cv);
                    continue;
                }
                if params.in_flight > 0 {
                    // Asynchronous: start it, park it in flight unless it answered already.
                    let started = catch_unwind(AssertUnwindSafe(|| {
                        let mut p = generator.begin(domain, &state, node, round, &mut local);
                        let now = p.poll(Some(Duration::ZERO), &mut local);
                        (p, now)
                    }));
                    let mut sh = lock(shared, &mut local.lock_wait_s);
                    sh.busy -= 1;
                    match started {
                        Ok((_, Some(result))) => {
                            sh.outstanding -= 1;
                            expansion_done(&mut sh, node, g, Ok(result), params, &mut local, cv)
                        }
                        Ok((pending, None)) => {
                            sh.in_flight.push_back(InFlight { node, g, pending });
                            cv.notify_all();
                        }
                        Err(p) => {
                            sh.outstanding -= 1;
                            let msg = panic_message(p.as_ref());
                            expansion_done(&mut sh, node, g, Err(msg), params, &mut local, cv)
                        }
                    }
                    continue;
                }
                let result = catch_unwind(AssertUnwindSafe(|| {
                    generator.generate(domain, &state, node, round, &mut local)
                }))
                .map_err(|p| panic_message(p.as_ref()));
                let mut sh = lock(shared, &mut local.lock_wait_s);
                sh.busy -= 1;
                expansion_done(&mut sh, node, g, result, params, &mut local, cv);
            }
            Work::Await(mut f) => {
                // Wait for the answer in slices, so that a time limit or a cancel raised
                // meanwhile stops the search instead of waiting on a slow proposer.
                let result = loop {
                    let wait = slice(limits);
                    let polled =
                        catch_unwind(AssertUnwindSafe(|| f.pending.poll(Some(wait), &mut local)))
                            .map_err(|p| panic_message(p.as_ref()));
                    match polled {
                        Ok(Some(r)) => break Some(Ok(r)),
                        Err(msg) => break Some(Err(msg)),
                        Ok(None) => {
                            if limits.external_stop().is_some() {
                                break None;
                            }
                        }
                    }
                };
                let mut sh = lock(shared, &mut local.lock_wait_s);
                sh.busy -= 1;
                sh.outstanding -= 1;
                match result {
                    Some(result) => {
                        expansion_done(&mut sh, f.node, f.g, result, params, &mut local, cv)
                    }
                    None => {
                        // Abandoned (the ticket is dropped): the loop's top records the stop.
                        cv.notify_all();
                    }
                }
            }
            // ---- 3. evaluation edge: evaluate with no lock held; relax the successor -------
            Work::Evaluate {
                node,
                state,
                g,
                action,
                h,
            } => {
                let t0 = Instant::now();
                let result = catch_unwind(AssertUnwindSafe(|| {
                    let t = domain.evaluate(&state, &action);
                    if t.valid && t.cost.is_finite() && t.cost >= 0.0 {
                        let key = domain.state_key(&t.next);
                        let goal = domain.is_goal(&t.next);
                        let dist = domain.distance_to_goal(&t.next);
                        let h_next =
                            generator.successor_h(domain, &t.next, h, t.cost + params.step_cost);
                        Some((t, key, goal, dist, h_next))
                    } else {
                        None
                    }
                }));
                local.evaluation_time_s += t0.elapsed().as_secs_f64();
                local.edges_evaluated += 1;
                let mut sh = lock(shared, &mut local.lock_wait_s);
                sh.busy -= 1;
                match result {
                    Err(p) => set_stop(
                        &mut sh,
                        Stop::Error(SearchError::WorkerPanicked(format!(
                            "in edge evaluation: {}",
                            panic_message(p.as_ref())
                        ))),
                        cv,
                    ),
                    Ok(None) => {
                        local.invalid_edges += 1;
                        edge_done(&mut sh, node, false, params, &mut local, cv);
                    }
                    Ok(Some((t, key, goal, dist, h_next))) => {
                        let g_next = g + t.cost + params.step_cost;
                        let arrival = Arrival {
                            key,
                            state: t.next,
                            g: g_next,
                            parent: node,
                            action,
                            cost: t.cost,
                            distance_to_goal: dist,
                            edge_h: h,
                        };
                        // The goal test comes first: a goal state is never dropped as a
                        // duplicate, and an edge reserved within the budget that reaches the
                        // goal wins over a budget, time or cancel stop raised meanwhile.
                        let may_finish = matches!(sh.stop, None | Some(Stop::Status(_)));
                        if goal && may_finish {
                            let id = sh.graph.add_goal(arrival);
                            set_stop(&mut sh, Stop::Goal(id), cv);
                        } else if sh.stop.is_none() {
                            match sh.graph.relax(arrival) {
                                Some(id) => {
                                    let f = g_next + params.w * h_next;
                                    let f = if f.is_nan() { f64::INFINITY } else { f };
                                    sh.graph.node_mut(id).h = h_next;
                                    sh.open.push(f, id, EdgeKind::Expansion);
                                    edge_done(&mut sh, node, true, params, &mut local, cv);
                                    cv.notify_all();
                                }
                                None => {
                                    local.duplicate_successors += 1;
                                    edge_done(&mut sh, node, false, params, &mut local, cv);
                                }
                            }
                        }
                    }
                }
                if sh.busy == 0 {
                    cv.notify_all();
                }
            }
        }
    }
}

/// An expansion's actions have arrived (or their generation failed or panicked): push one
/// evaluation edge per action with `f = g + w * h`.
fn expansion_done<S: Clone>(
    sh: &mut Shared<S>,
    node: NodeId,
    g: f64,
    result: Result<Result<Edges, SearchError>, String>,
    params: &EngineParams,
    local: &mut Stats,
    cv: &Condvar,
) {
    match result {
        Ok(Ok(actions)) => {
            local.edges_generated += actions.len() as u64;
            let wd = &mut sh.graph.node_mut(node).widening;
            wd.pending = actions.len() as u32;
            wd.fresh = 0;
            if actions.is_empty() {
                maybe_widen(sh, node, params, local);
            }
            for (action, h) in actions {
                let f = g + params.w * h;
                sh.open.push(f, node, EdgeKind::Evaluation { action, h });
            }
            cv.notify_all();
        }
        Ok(Err(e)) => set_stop(sh, Stop::Error(e), cv),
        Err(msg) => set_stop(
            sh,
            Stop::Error(SearchError::WorkerPanicked(format!(
                "in action generation: {msg}"
            ))),
            cv,
        ),
    }
    if sh.busy == 0 {
        cv.notify_all();
    }
}

/// Moves every expansion in flight whose actions have arrived into OPEN (no waiting).
fn harvest<S: Clone>(sh: &mut Shared<S>, params: &EngineParams, local: &mut Stats, cv: &Condvar) {
    let mut i = 0;
    while i < sh.in_flight.len() {
        let polled = catch_unwind(AssertUnwindSafe(|| {
            sh.in_flight[i].pending.poll(Some(Duration::ZERO), local)
        }));
        match polled {
            Ok(None) => i += 1,
            Ok(Some(result)) => {
                let f = sh.in_flight.remove(i).expect("index in range");
                sh.outstanding -= 1;
                expansion_done(sh, f.node, f.g, Ok(result), params, local, cv);
            }
            Err(p) => {
                let f = sh.in_flight.remove(i).expect("index in range");
                sh.outstanding -= 1;
                let msg = panic_message(p.as_ref());
                expansion_done(sh, f.node, f.g, Err(msg), params, local, cv);
            }
        }
    }
}

/// Bookkeeping after one evaluation edge of `node`'s latest expansion: counts whether it created
/// or improved a successor, and widens when the round is over with nothing new.
fn edge_done<S: Clone>(
    sh: &mut Shared<S>,
    node: NodeId,
    fresh: bool,
    params: &EngineParams,
    local: &mut Stats,
    cv: &Condvar,
) {
    let wd = &mut sh.graph.node_mut(node).widening;
    wd.pending = wd.pending.saturating_sub(1);
    wd.fresh += u32::from(fresh);
    if wd.pending == 0 && wd.fresh == 0 && maybe_widen(sh, node, params, local) {
        cv.notify_all();
    }
}

/// OPEN ran empty before the budget: every closed node not yet recovered goes back into OPEN
/// with its first priority `g + w * h` for one recovery expansion (see
/// [`EngineParams::recover`]). Returns whether any did.
fn recover_all<S: Clone>(sh: &mut Shared<S>, params: &EngineParams, local: &mut Stats) -> bool {
    if sh.stop.is_some() {
        return false;
    }
    let mut any = false;
    for id in 0..sh.graph.len() {
        let n = sh.graph.node_mut(id);
        if !n.closed || n.widening.recovered {
            continue;
        }
        n.widening.recovered = true;
        n.widening.recovery = true;
        n.widening.reopened = true;
        n.widening.round += 1;
        let f = n.g + params.w * n.h;
        local.recovery_expansions += 1;
        sh.open.push(
            if f.is_nan() { f64::INFINITY } else { f },
            id,
            EdgeKind::Expansion,
        );
        any = true;
    }
    any
}

/// Progressive widening: when a node's latest expansion produced nothing new (every edge
/// invalid or landing in a known cell), and it has rounds left, its expansion edge goes back
/// into OPEN with the priority it first had, for a fresh set of actions. Returns whether it did.
fn maybe_widen<S: Clone>(
    sh: &mut Shared<S>,
    node: NodeId,
    params: &EngineParams,
    local: &mut Stats,
) -> bool {
    if sh.stop.is_some() {
        return false;
    }
    let n = sh.graph.node_mut(node);
    if n.widening.round >= params.widen || n.widening.reopened {
        return false;
    }
    n.widening.round += 1;
    n.widening.reopened = true;
    let f = n.g + params.w * n.h;
    local.reexpansions += 1;
    sh.open.push(
        if f.is_nan() { f64::INFINITY } else { f },
        node,
        EdgeKind::Expansion,
    );
    true
}
