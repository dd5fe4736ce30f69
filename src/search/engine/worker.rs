//! One worker of the engine: the loop of Algorithm 1 of the PACHS paper, as its steps.
//!
//! 1. [`Worker::take`]: lock; pop the best edge (or an expansion in flight to wait for); unlock.
//! 2. [`Worker::expand`] and [`Worker::await_expansion`]: generate an expansion's actions with no
//!    lock held; lock; push one evaluation edge per action.
//! 3. [`Worker::evaluate`]: evaluate an edge with no lock held; then [`Worker::finish_edge`]:
//!    lock; the goal test, or relax the successor and push its expansion edge.
//! 4. Termination is decided in step 1 ([`Worker::pick`]): a stop recorded, a limit reached, or
//!    OPEN empty with no worker busy.

use super::generator::EdgeGenerator;
use super::shared::{
    due_snapshot, edge_done, expansion_done, harvest, lock, recover_all, set_stop, slice,
    wait_a_slice, EngineParams, InFlight, Shared, Stop,
};
use crate::domain::{Domain, StateKey, Transition};
use crate::search::open::{Arrival, EdgeKind, NodeId};
use crate::search::{panic_message, Limits, SearchError, Stats, Status};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// What a worker does with no lock held.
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

/// What one look at OPEN decided ([`Worker::pick`]).
enum Pick<S> {
    /// Work to do once the lock is released.
    Work(Work<S>),
    /// The search stops (the reason is recorded in `Shared::stop`).
    Stop,
    /// Nothing to take now: wait a slice for another worker to push or finish.
    Wait,
    /// OPEN changed under the lock (a stale edge dropped, nodes recovered): look again.
    Again,
}

/// A valid edge's successor, computed with no lock held: the transition, the successor's cell,
/// whether it is a goal, its distance to the goal, and its heuristic.
type Evaluated<S> = (Transition<S>, StateKey, bool, f64, f64);

/// A worker's view of the search: what every worker shares, and its own statistics.
struct Worker<'a, D: Domain, G> {
    domain: &'a D,
    generator: &'a G,
    params: &'a EngineParams,
    limits: &'a Limits,
    shared: &'a Mutex<Shared<D::State>>,
    cv: &'a Condvar,
    local: Stats,
}

/// Runs one worker until the search stops; returns its statistics.
pub(super) fn worker<D: Domain, G: EdgeGenerator<D>>(
    domain: &D,
    generator: &G,
    params: &EngineParams,
    limits: &Limits,
    shared: &Mutex<Shared<D::State>>,
    cv: &Condvar,
) -> Stats {
    let mut w = Worker {
        domain,
        generator,
        params,
        limits,
        shared,
        cv,
        local: Stats::default(),
    };
    while let Some(work) = w.take() {
        match work {
            Work::Expand {
                node,
                state,
                g,
                round,
                recovery,
            } => w.expand(node, &state, g, round, recovery),
            Work::Await(f) => w.await_expansion(f),
            Work::Evaluate {
                node,
                state,
                g,
                action,
                h,
            } => w.evaluate(node, &state, g, action, h),
        }
    }
    w.local
}

impl<D: Domain, G: EdgeGenerator<D>> Worker<'_, D, G> {
    // ---- 1. lock; pop the best edge; unlock ------------------------------------------------

    /// The next work, taken under the lock (which is released on return); `None` when the
    /// search stops. Publishes a due progress snapshot first, with the lock released.
    fn take(&mut self) -> Option<Work<D::State>> {
        let limits = self.limits;
        let mut sh = lock(self.shared, &mut self.local.lock_wait_s);
        if let Some(p) = &limits.progress {
            if let Some(snap) = due_snapshot(&mut sh, limits) {
                drop(sh);
                p.publish(snap.into_vecs(self.domain));
                sh = lock(self.shared, &mut self.local.lock_wait_s);
            }
        }
        loop {
            match self.pick(&mut sh) {
                Pick::Work(work) => return Some(work),
                Pick::Stop => return None,
                Pick::Again => {}
                Pick::Wait => sh = wait_a_slice(sh, self.cv, limits, &mut self.local),
            }
        }
    }

    /// One look at OPEN with the lock held: stop, or harvest the expansions that answered and
    /// take the best edge.
    fn pick(&mut self, sh: &mut Shared<D::State>) -> Pick<D::State> {
        if sh.stop.is_some() {
            return Pick::Stop;
        }
        if let Some(st) = self.limits.external_stop() {
            set_stop(sh, Stop::Status(st), self.cv);
            return Pick::Stop;
        }
        if !sh.in_flight.is_empty() {
            harvest(sh, self.params, &mut self.local, self.cv);
            if sh.stop.is_some() {
                return Pick::Stop; // an answer that arrived was an error
            }
        }
        let Some(top) = sh.open.peek() else {
            return self.pick_when_empty(sh);
        };
        let node = top.node;
        match top.kind {
            EdgeKind::Expansion => self.pick_expansion(sh, node),
            EdgeKind::Evaluation { .. } => self.pick_evaluation(sh, node),
        }
    }

    /// OPEN is empty: wait for an expansion in flight, for a busy worker, or recover; else the
    /// reachable space is exhausted.
    fn pick_when_empty(&mut self, sh: &mut Shared<D::State>) -> Pick<D::State> {
        if let Some(f) = sh.in_flight.pop_front() {
            // Nothing to evaluate until an expansion answers: wait for the oldest.
            sh.busy += 1;
            return Pick::Work(Work::Await(f));
        }
        if sh.busy == 0 {
            // OPEN is empty and nobody can push: recover once per node, else the reachable
            // space is exhausted.
            if self.params.recover
                && self.generator.can_recover()
                && recover_all(sh, self.params, &mut self.local)
            {
                return Pick::Again;
            }
            set_stop(sh, Stop::Status(Status::NoSolution), self.cv);
            return Pick::Stop;
        }
        Pick::Wait
    }

    /// The best edge is `node`'s expansion edge: drop it when stale, else reserve an expansion
    /// and mark the node closed.
    fn pick_expansion(&mut self, sh: &mut Shared<D::State>, node: NodeId) -> Pick<D::State> {
        let params = self.params;
        let n = sh.graph.node(node);
        if n.closed && !n.widening.reopened {
            sh.open.pop(); // stale: the node was expanded through a better edge
            return Pick::Again;
        }
        if !self.limits.expansions_left(sh.expansions_reserved) {
            set_stop(sh, Stop::Status(Status::BudgetExhausted), self.cv);
            return Pick::Stop;
        }
        if params.in_flight > 0 && sh.outstanding >= params.in_flight {
            // The bound is reached: wait for the oldest before starting another (or, when
            // every one is being started or waited for by another worker, until one is done).
            if let Some(f) = sh.in_flight.pop_front() {
                sh.busy += 1;
                return Pick::Work(Work::Await(f));
            }
            return Pick::Wait;
        }
        if params.in_flight > 0 {
            sh.outstanding += 1;
            sh.in_flight_peak = sh.in_flight_peak.max(sh.outstanding);
        }
        sh.open.pop();
        sh.expansions_reserved += 1;
        sh.busy += 1;
        // CLOSED on expansion: no other worker expands this state again (unless progressive
        // widening reopens it for another round).
        let n = sh.graph.node_mut(node);
        n.closed = true;
        n.widening.reopened = false;
        let recovery = std::mem::take(&mut n.widening.recovery).then_some(n.h);
        Pick::Work(Work::Expand {
            node,
            state: n.state.clone(),
            g: n.g,
            round: n.widening.round,
            recovery,
        })
    }

    /// The best edge is an evaluation edge of `node`: reserve it within the edge budget.
    fn pick_evaluation(&mut self, sh: &mut Shared<D::State>, node: NodeId) -> Pick<D::State> {
        if !self.limits.edges_left(sh.edges_reserved) {
            set_stop(sh, Stop::Status(Status::BudgetExhausted), self.cv);
            return Pick::Stop;
        }
        let edge = sh.open.pop().expect("peeked edge is present");
        let EdgeKind::Evaluation { action, h } = edge.kind else {
            unreachable!()
        };
        sh.edges_reserved += 1;
        sh.busy += 1;
        let n = sh.graph.node(node);
        Pick::Work(Work::Evaluate {
            node,
            state: n.state.clone(),
            g: n.g,
            action,
            h,
        })
    }

    // ---- 2. expansion edge: generate actions with no lock held; push them ------------------

    /// Expands `node` (its `state` and `g`): a recovery expansion, an asynchronous start, or a
    /// blocking generation, each pushing the actions once they are there.
    fn expand(
        &mut self,
        node: NodeId,
        state: &D::State,
        g: f64,
        round: u32,
        recovery: Option<f64>,
    ) {
        self.local.expansions += 1;
        match recovery {
            Some(h) => self.expand_recovery(node, state, g, round, h),
            None if self.params.in_flight > 0 => self.begin_expansion(node, state, g, round),
            None => self.expand_blocking(node, state, g, round),
        }
    }

    /// Blocking: generates the actions now and pushes them.
    fn expand_blocking(&mut self, node: NodeId, state: &D::State, g: f64, round: u32) {
        let (domain, generator, local) = (self.domain, self.generator, &mut self.local);
        let result = catch_unwind(AssertUnwindSafe(|| {
            generator.generate(domain, state, node, round, local)
        }))
        .map_err(|p| panic_message(p.as_ref()));
        let mut sh = lock(self.shared, &mut self.local.lock_wait_s);
        sh.busy -= 1;
        expansion_done(
            &mut sh,
            node,
            g,
            result,
            self.params,
            &mut self.local,
            self.cv,
        );
    }

    /// A recovery expansion waits for its fresh actions (blocking, in either mode) and adds the
    /// fallback ones of a node of heuristic `h`.
    fn expand_recovery(&mut self, node: NodeId, state: &D::State, g: f64, round: u32, h: f64) {
        let (domain, generator, local) = (self.domain, self.generator, &mut self.local);
        let result = catch_unwind(AssertUnwindSafe(|| {
            generator
                .generate(domain, state, node, round, local)
                .map(|mut edges| {
                    edges.extend(generator.recovery_actions(domain, state, h));
                    edges
                })
        }))
        .map_err(|p| panic_message(p.as_ref()));
        let mut sh = lock(self.shared, &mut self.local.lock_wait_s);
        sh.busy -= 1;
        if self.params.in_flight > 0 {
            sh.outstanding -= 1;
        }
        expansion_done(
            &mut sh,
            node,
            g,
            result,
            self.params,
            &mut self.local,
            self.cv,
        );
    }

    /// Asynchronous: starts the expansion and parks it in flight unless it answered already.
    fn begin_expansion(&mut self, node: NodeId, state: &D::State, g: f64, round: u32) {
        let (domain, generator, local) = (self.domain, self.generator, &mut self.local);
        let started = catch_unwind(AssertUnwindSafe(|| {
            let mut p = generator.begin(domain, state, node, round, local);
            let now = p.poll(Some(Duration::ZERO), local);
            (p, now)
        }));
        let (params, cv) = (self.params, self.cv);
        let mut sh = lock(self.shared, &mut self.local.lock_wait_s);
        sh.busy -= 1;
        match started {
            Ok((_, Some(result))) => {
                sh.outstanding -= 1;
                expansion_done(&mut sh, node, g, Ok(result), params, &mut self.local, cv)
            }
            Ok((pending, None)) => {
                sh.in_flight.push_back(InFlight { node, g, pending });
                cv.notify_all();
            }
            Err(p) => {
                sh.outstanding -= 1;
                let msg = panic_message(p.as_ref());
                expansion_done(&mut sh, node, g, Err(msg), params, &mut self.local, cv)
            }
        }
    }

    /// Waits for the answer of an expansion in flight in slices, so that a time limit or a
    /// cancel raised meanwhile stops the search instead of waiting on a slow proposer.
    fn await_expansion(&mut self, mut f: InFlight) {
        let result = loop {
            let wait = slice(self.limits);
            let local = &mut self.local;
            let polled = catch_unwind(AssertUnwindSafe(|| f.pending.poll(Some(wait), local)))
                .map_err(|p| panic_message(p.as_ref()));
            match polled {
                Ok(Some(r)) => break Some(Ok(r)),
                Err(msg) => break Some(Err(msg)),
                Ok(None) => {
                    if self.limits.external_stop().is_some() {
                        break None;
                    }
                }
            }
        };
        let mut sh = lock(self.shared, &mut self.local.lock_wait_s);
        sh.busy -= 1;
        sh.outstanding -= 1;
        match result {
            Some(result) => expansion_done(
                &mut sh,
                f.node,
                f.g,
                result,
                self.params,
                &mut self.local,
                self.cv,
            ),
            None => {
                // Abandoned (the ticket is dropped): the loop's top records the stop.
                self.cv.notify_all();
            }
        }
    }

    // ---- 3. evaluation edge: evaluate with no lock held; relax the successor ---------------

    /// Evaluates the edge `(node, action)` of heuristic `h` from `state` (at `g`) with no lock
    /// held, then finishes it under the lock.
    fn evaluate(&mut self, node: NodeId, state: &D::State, g: f64, action: Vec<f32>, h: f64) {
        let (domain, generator, step_cost) = (self.domain, self.generator, self.params.step_cost);
        let t0 = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| {
            let t = domain.evaluate(state, &action);
            if t.valid && t.cost.is_finite() && t.cost >= 0.0 {
                let key = domain.state_key(&t.next);
                let goal = domain.is_goal(&t.next);
                let dist = domain.distance_to_goal(&t.next);
                let h_next = generator.successor_h(domain, &t.next, h, t.cost + step_cost);
                Some((t, key, goal, dist, h_next))
            } else {
                None
            }
        }));
        self.local.evaluation_time_s += t0.elapsed().as_secs_f64();
        self.local.edges_evaluated += 1;
        self.finish_edge(node, g, action, h, result);
    }

    // ---- 3 (continued). under the lock: goal test, insert the successor, bookkeeping ------

    /// Finishes an evaluated edge under the lock: an invalid edge or a duplicate successor is
    /// counted; a goal stops the search; a new or improved successor gets its expansion edge.
    fn finish_edge(
        &mut self,
        node: NodeId,
        g: f64,
        action: Vec<f32>,
        h: f64,
        result: std::thread::Result<Option<Evaluated<D::State>>>,
    ) {
        let (params, cv) = (self.params, self.cv);
        let local = &mut self.local;
        let mut sh = lock(self.shared, &mut local.lock_wait_s);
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
                edge_done(&mut sh, node, false, params, local, cv);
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
                // The goal test comes first: a goal state is never dropped as a duplicate, and
                // an edge reserved within the budget that reaches the goal wins over a budget,
                // time or cancel stop raised meanwhile.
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
                            edge_done(&mut sh, node, true, params, local, cv);
                            cv.notify_all();
                        }
                        None => {
                            local.duplicate_successors += 1;
                            edge_done(&mut sh, node, false, params, local, cv);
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
