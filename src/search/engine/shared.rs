//! The state the workers share under one lock (OPEN, the search graph, the budget counters,
//! the stop reason, the expansions in flight) and the bookkeeping done with that lock held.

use super::generator::{Edges, PendingActions};
use crate::search::open::{EdgeKind, NodeId, OpenList, SearchGraph};
use crate::search::{panic_message, Limits, Plan, Progress, SearchError, Snapshot, Stats, Status};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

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
    /// ([`EdgeGenerator::recovery_actions`](super::EdgeGenerator::recovery_actions)); only
    /// when OPEN runs empty again with every node recovered does the search report no
    /// solution. Only for generators that
    /// [`EdgeGenerator::can_recover`](super::EdgeGenerator::can_recover).
    pub recover: bool,
}

/// Why the search stops.
pub(super) enum Stop {
    Status(Status),
    Goal(NodeId),
    Error(SearchError),
}

/// What the workers share under the lock: OPEN, CLOSED and g (in the graph), and the counters.
pub(super) struct Shared<S> {
    pub(super) open: OpenList,
    pub(super) graph: SearchGraph<S>,
    pub(super) busy: usize,
    pub(super) edges_reserved: u64,
    pub(super) expansions_reserved: u64,
    pub(super) stop: Option<Stop>,
    /// When the best partial plan was last published, and which node it ended at.
    pub(super) published: Option<(Instant, NodeId)>,
    /// Expansions waiting for their actions (asynchronous mode), oldest first.
    pub(super) in_flight: std::collections::VecDeque<InFlight>,
    /// Asynchronous expansions started and not yet done: parked in `in_flight`, being started,
    /// or being waited for. Bounded by `EngineParams::in_flight`.
    pub(super) outstanding: usize,
    pub(super) in_flight_peak: usize,
}

/// An expansion waiting for its actions: the node and its `g` when it was taken.
pub(super) struct InFlight {
    pub(super) node: NodeId,
    pub(super) g: f64,
    pub(super) pending: Box<dyn PendingActions>,
}

impl<S> Shared<S> {
    /// The state before the workers start: OPEN and the graph as the start (and any warm start)
    /// left them, with `stop` set when the warm start reached the goal.
    pub(super) fn new(open: OpenList, graph: SearchGraph<S>, stop: Option<Stop>) -> Self {
        Shared {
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
        }
    }
}

/// Locks `m`; the time spent waiting for it is added to `wait`.
pub(super) fn lock<'a, T>(m: &'a Mutex<T>, wait: &mut f64) -> MutexGuard<'a, T> {
    let t0 = Instant::now();
    // No user code ever runs under this lock, so poisoning can only come from a bug in the
    // engine itself; the shared state is still consistent at every unlock point.
    let g = m.lock().unwrap_or_else(PoisonError::into_inner);
    *wait += t0.elapsed().as_secs_f64();
    g
}

/// How long a worker waits at once (for OPEN to fill, or for an answer): 20 ms, less when the
/// deadline is nearer, so that a time limit is noticed on time.
pub(super) fn slice(limits: &Limits) -> Duration {
    let wait = Duration::from_millis(20);
    match limits.deadline {
        Some(d) => wait.min(d.saturating_duration_since(Instant::now())),
        None => wait,
    }
}

/// Waits on `cv` for at most a [`slice`]; the time counts as lock wait.
pub(super) fn wait_a_slice<'a, S>(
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

/// Records why the search stops. The most serious reason wins, the first among equals: a worker
/// panic, then any other error (a proposer failure, which may be the panic's consequence on
/// another worker), then a goal, then a budget, time or cancel stop (an edge reserved within the
/// budget may still be under evaluation when the budget runs out: a goal it reaches wins). A
/// worker that panics after another found the goal (it may have been descheduled mid-edge for
/// the whole search) still makes the search an error, since the domain or proposer is broken.
pub(super) fn set_stop<S>(sh: &mut Shared<S>, stop: Stop, cv: &Condvar) {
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
/// [`Progress::INTERVAL`] old (checked in that order, so the common
/// case costs a comparison). Taken under the lock; the snapshot is built after it is released.
pub(super) fn due_snapshot<S: Clone>(
    sh: &mut Shared<S>,
    limits: &Limits,
) -> Option<Snapshot<Plan<S>>> {
    let best = sh.graph.best();
    let now = match sh.published {
        Some((_, id)) if id == best => return None,
        Some((t, _)) => {
            let now = Instant::now();
            if now.duration_since(t) < Progress::INTERVAL {
                return None;
            }
            now
        }
        None => Instant::now(),
    };
    sh.published = Some((now, best));
    Some(Snapshot {
        elapsed_s: limits.start.elapsed().as_secs_f64(),
        edges_reserved: sh.edges_reserved,
        expansions: sh.expansions_reserved,
        distance_to_goal: sh.graph.node(best).distance_to_goal,
        plan: sh.graph.path(best),
    })
}

/// An expansion's actions have arrived (or their generation failed or panicked): push one
/// evaluation edge per action with `f = g + w * h`.
pub(super) fn expansion_done<S: Clone>(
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
pub(super) fn harvest<S: Clone>(
    sh: &mut Shared<S>,
    params: &EngineParams,
    local: &mut Stats,
    cv: &Condvar,
) {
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
pub(super) fn edge_done<S: Clone>(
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
pub(super) fn recover_all<S: Clone>(
    sh: &mut Shared<S>,
    params: &EngineParams,
    local: &mut Stats,
) -> bool {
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
