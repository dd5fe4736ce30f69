//! The edge engine's stopping rules and progressive widening, on a one-dimensional line domain
//! whose traces can be followed by hand.
//!
//! * a successor that satisfies the goal but falls in an already closed cell is a solution, not
//!   a duplicate (the goal test comes first);
//! * an edge reserved within the budget that reaches the goal while another worker stops the
//!   search (budget, time) wins: the search reports it solved;
//! * progressive widening re-expands a state whose edges all landed in known cells;
//! * the per-edge step cost enters g but not the plan's reported costs;
//! * epsilon-greedy OPEN: random picks at their rate, every edge out once, peek agrees with pop,
//!   repeatable per seed; PACHS with it solves, replays and refuses epsilon outside [0, 1].

use pachs::domain::{
    ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition,
};
use pachs::policy::{Locked, PolicyError, Proposals, ProposeRequest, Proposer};
use pachs::search::epase::{Epase, EpaseConfig};
use pachs::search::pachs::{Pachs, PachsConfig};
use pachs::{Budget, SearchError, Status};
use std::collections::HashMap;
use std::time::Duration;

/// A point on `[0, 5]`; an action moves it by `a` (clamped to [-1, 1]) at cost `|a|`; the state
/// key is the cell `floor(x / cell)`; the goal is the interval `[lo, hi]`.
#[derive(Clone, Debug)]
struct Line {
    cell: f64,
    lo: f64,
    hi: f64,
    primitives: Vec<f32>,
    /// Edges into the goal sleep this long (to hold a worker mid-edge).
    slow_goal: Duration,
}

impl Line {
    fn reaches(&self, x: f64) -> bool {
        x >= self.lo - 1e-9 && x <= self.hi + 1e-9
    }
}

impl Domain for Line {
    type State = f64;
    fn name(&self) -> &str {
        "line"
    }
    fn start(&self) -> f64 {
        0.0
    }
    fn check_start(&self, _: &f64) -> Result<(), DomainError> {
        Ok(())
    }
    fn observation_dim(&self) -> usize {
        1
    }
    fn observe(&self, x: &f64, out: &mut Vec<f32>) {
        out.clear();
        out.push(*x as f32);
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn action_bounds(&self) -> ActionBounds {
        ActionBounds::unit(1)
    }
    fn evaluate(&self, x: &f64, a: &[f32]) -> Transition<f64> {
        let a = (a[0] as f64).clamp(-1.0, 1.0);
        let next = ((x + a) * 1e6).round() / 1e6;
        if !(0.0..=5.0).contains(&next) {
            return Transition {
                next: *x,
                cost: 0.0,
                valid: false,
            };
        }
        if self.reaches(next) && !self.slow_goal.is_zero() {
            std::thread::sleep(self.slow_goal);
        }
        Transition {
            next,
            cost: a.abs(),
            valid: true,
        }
    }
    fn is_goal(&self, x: &f64) -> bool {
        self.reaches(*x)
    }
    fn distance_to_goal(&self, x: &f64) -> f64 {
        (self.lo - x).max(x - self.hi).max(0.0)
    }
    fn state_key(&self, x: &f64) -> StateKey {
        StateKey(vec![(x / self.cell).floor() as i64])
    }
    fn state_to_vec(&self, x: &f64) -> Vec<f64> {
        vec![*x]
    }
    fn goal(&self) -> Goal {
        Goal {
            kind: "interval".into(),
            target: vec![self.lo, self.hi],
            tolerance: 0.0,
        }
    }
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        Some(self)
    }
}

impl MotionPrimitives for Line {
    fn primitives(&self) -> Vec<Vec<f32>> {
        self.primitives.iter().map(|p| vec![*p]).collect()
    }
    fn heuristic(&self, x: &f64) -> f64 {
        self.distance_to_goal(x)
    }
}

fn line(lo: f64, hi: f64, primitives: &[f32]) -> Line {
    Line {
        cell: 1.0,
        lo,
        hi,
        primitives: primitives.to_vec(),
        slow_goal: Duration::ZERO,
    }
}

#[test]
fn a_goal_in_a_closed_cell_is_a_solution_not_a_duplicate() {
    // Steps of +1 and +0.4 from 0: the +0.4 edge from 2 reaches 2.4, the goal, in cell 2, which
    // is closed (2 was just expanded). Dropping it as a duplicate left nothing but 3, 4, 5 and an
    // exhausted search.
    let d = line(2.3, 2.5, &[1.0, 0.4]);
    let rep = Epase::new(EpaseConfig { threads: 1, w: 1.0 })
        .unwrap()
        .plan(&d, &Budget::unlimited())
        .unwrap();
    assert_eq!(rep.outcome.status(), Status::Solved, "{:?}", rep.stats);
    let plan = rep.outcome.plan();
    assert!((plan.last() - 2.4).abs() < 1e-9, "ends at {}", plan.last());
    assert_eq!(plan.steps(), 3);
    pachs::search::verify_plan(&d, plan).unwrap();
}

#[test]
fn an_edge_in_flight_that_reaches_the_goal_wins_over_a_time_limit() {
    // One edge, into the goal, held for 300 ms; the other worker sees the 40-ms deadline pass
    // and stops the search meanwhile. The edge was started within the limit: its goal counts.
    crate::common::watchdog(Duration::from_secs(20), || {
        let d = Line {
            slow_goal: Duration::from_millis(300),
            ..line(0.9, 1.1, &[1.0])
        };
        let rep = Epase::new(EpaseConfig { threads: 2, w: 1.0 })
            .unwrap()
            .plan(
                &d,
                &Budget::unlimited().with_time_limit(Duration::from_millis(40)),
            )
            .unwrap();
        assert_eq!(rep.outcome.status(), Status::Solved);
        assert_eq!(rep.stats.edges_evaluated, 1);
    });
}

#[test]
fn an_edge_in_flight_that_reaches_the_goal_wins_over_the_edge_budget() {
    // Budget: one edge. Worker A takes the +1 edge (into the goal, slow); worker B finds the
    // budget spent when it tries the +0.2 edge and stops the search; A's goal still wins.
    crate::common::watchdog(Duration::from_secs(20), || {
        let d = Line {
            slow_goal: Duration::from_millis(300),
            ..line(0.9, 1.1, &[1.0, 0.2])
        };
        let rep = Epase::new(EpaseConfig { threads: 2, w: 1.0 })
            .unwrap()
            .plan(&d, &Budget::edges(1))
            .unwrap();
        assert_eq!(rep.outcome.status(), Status::Solved, "{:?}", rep.stats);
        assert_eq!(rep.stats.edges_evaluated, 1);
        assert!((rep.outcome.plan().last() - 1.0).abs() < 1e-9);
    });
}

/// Q of `n` actions at each of `b` observations: the distance to `goal` (whatever the action).
fn distance_q(goal: f64, o: &[f32], b: usize, n: usize) -> Vec<f32> {
    (0..b * n).map(|i| (goal as f32 - o[i / n]).abs()).collect()
}

/// Proposes "stay" (action 0, landing in the state's own, closed cell) the first time it sees
/// an observation and "+1" every later time: only a re-expansion makes progress.
struct StayFirst {
    seen: HashMap<u32, u32>,
    goal: f64,
}

impl Proposer for StayFirst {
    fn name(&self) -> &str {
        "stay-first"
    }
    fn observation_dim(&self) -> usize {
        1
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let mut actions = Vec::new();
        let mut q = Vec::new();
        for i in 0..req.batch {
            let x = req.observations[i];
            let n = self.seen.entry(x.to_bits()).or_insert(0);
            *n += 1;
            let a = if *n == 1 { 0.0 } else { 1.0 };
            for _ in 0..req.k {
                actions.push(a);
                q.push((self.goal as f32 - x).abs());
            }
        }
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 1,
            actions,
            q,
        })
    }
    fn q_values(
        &mut self,
        o: &[f32],
        b: usize,
        _: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        Ok(distance_q(self.goal, o, b, n))
    }
}

fn stay_first() -> Locked<StayFirst> {
    Locked::new(StayFirst {
        seen: HashMap::new(),
        goal: 3.0,
    })
}

#[test]
fn progressive_widening_reexpands_a_state_whose_edges_all_landed_in_known_cells() {
    let d = line(2.9, 3.1, &[]);
    let cfg = PachsConfig {
        threads: 1,
        k: 2,
        w: 1.0,
        // Widening alone (recovery would re-expand the start too).
        recover: false,
        ..PachsConfig::default()
    };
    // Without widening every expansion's edges are duplicates: nothing is left to search.
    let rep = Pachs::new(cfg.clone())
        .unwrap()
        .plan(&d, &stay_first(), &Budget::edges(1000))
        .unwrap();
    assert_eq!(rep.outcome.status(), Status::NoSolution);
    assert_eq!(rep.stats.reexpansions, 0);
    assert_eq!(rep.stats.duplicate_successors, 2);
    // One round of widening per state: 0, 1 and 2 are each expanded twice.
    let rep = Pachs::new(PachsConfig { widen: 1, ..cfg })
        .unwrap()
        .plan(&d, &stay_first(), &Budget::edges(1000))
        .unwrap();
    assert_eq!(rep.outcome.status(), Status::Solved);
    assert_eq!(rep.stats.reexpansions, 3);
    assert_eq!(rep.stats.expansions, 6);
    assert_eq!(rep.outcome.plan().steps(), 3);
}

#[test]
fn the_step_cost_enters_g_but_not_the_reported_plan_cost() {
    let d = line(2.9, 3.1, &[]);
    let cfg = PachsConfig {
        threads: 1,
        k: 2,
        w: 1.0,
        widen: 1,
        step_cost: 0.5,
        ..PachsConfig::default()
    };
    let rep = Pachs::new(cfg.clone())
        .unwrap()
        .plan(&d, &stay_first(), &Budget::edges(1000))
        .unwrap();
    assert!(rep.outcome.is_solved());
    assert!((rep.outcome.plan().cost() - 3.0).abs() < 1e-9);
    pachs::search::verify_plan(&d, rep.outcome.plan()).unwrap();
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        match Pachs::new(PachsConfig {
            step_cost: bad,
            ..cfg.clone()
        }) {
            Err(SearchError::InvalidParameter { name, .. }) => assert_eq!(name, "step_cost"),
            other => panic!("step_cost {bad}: {other:?}"),
        }
    }
}

#[test]
fn a_running_search_publishes_its_best_partial_plan() {
    use pachs::domain::toy::{ToyDomain, ToyProposer};
    use pachs::domain::Domain;
    use pachs::search::{Cancel, Progress};
    // No solution exists: the search runs until it is cancelled.
    let domain = ToyDomain::new(pachs::domain::toy::ToyConfig::endless(2_000)).unwrap();
    let proposer = Locked::new(ToyProposer::for_domain(&domain));
    let progress = Progress::new();
    let cancel = Cancel::new();
    let budget = Budget {
        time_limit: Some(std::time::Duration::from_secs(60)),
        cancel: Some(cancel.clone()),
        progress: Some(progress.clone()),
        ..Budget::default()
    };
    let planner = Pachs::new(PachsConfig {
        threads: 2,
        k: 8,
        w: 2.0,
        ..PachsConfig::default()
    })
    .unwrap();
    let seen = std::thread::scope(|s| {
        let run = s.spawn(|| planner.plan(&domain, &proposer, &budget));
        // Read while it runs (a watchdog, not a speed target): snapshots seen before the
        // search returned.
        let t0 = std::time::Instant::now();
        let mut seen = Vec::new();
        while !run.is_finished() && t0.elapsed() < std::time::Duration::from_secs(2) {
            if let Some(snap) = progress.latest() {
                if seen.last() != Some(&snap) {
                    seen.push(snap);
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        cancel.cancel();
        let r = run.join().unwrap().unwrap();
        // Cancelled, or (on a slow machine) the reachable cells ran out first.
        let st = r.outcome.status().as_str();
        assert!(st == "cancelled" || st == "no_solution", "{st}");
        seen
    });
    assert!(
        seen.iter().any(|s| !s.plan.actions.is_empty()),
        "no partial plan past the start was published while the search ran"
    );
    let start = domain.state_to_vec(&domain.start());
    for snap in &seen {
        let p = &snap.plan;
        assert_eq!(p.states[0], start);
        assert_eq!(p.states.len(), p.actions.len() + 1);
        assert_eq!(p.costs.len(), p.actions.len());
        // Every published edge replays through the domain.
        let mut s = domain.start();
        for (i, a) in p.actions.iter().enumerate() {
            let t = domain.evaluate(&s, a);
            assert!(t.valid);
            assert_eq!(domain.state_to_vec(&t.next), p.states[i + 1]);
            assert!((t.cost - p.costs[i]).abs() < 1e-9);
            s = t.next;
        }
        assert!((snap.distance_to_goal - domain.distance_to_goal(&s)).abs() < 1e-12);
    }
    // The best node only improves: the published distance to the goal never grows.
    assert!(seen
        .windows(2)
        .all(|w| w[1].distance_to_goal <= w[0].distance_to_goal));
}

// ---- asynchronous expansions ------------------------------------------------------------------

fn toy_dispatcher(
    delay: Duration,
) -> (
    pachs::domain::toy::ToyDomain,
    pachs::policy::dispatch::Dispatcher,
) {
    use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
    let domain = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let inner = ToyProposer::for_domain(&domain);
    let d = pachs::policy::dispatch::Dispatcher::spawn(
        pachs::policy::dispatch::DispatcherConfig::default(),
        move || Ok(pachs::policy::Latency { inner, delay }),
    )
    .unwrap();
    (domain, d)
}

#[test]
fn asynchronous_expansions_keep_several_requests_in_flight_and_their_plans_replay() {
    let (domain, d) = toy_dispatcher(Duration::from_millis(5));
    let cfg = |in_flight| PachsConfig {
        threads: 2,
        k: 8,
        in_flight,
        ..PachsConfig::default()
    };
    let asynchronous = Pachs::new(cfg(8))
        .unwrap()
        .plan(&domain, &d, &Budget::edges(20_000))
        .unwrap();
    assert!(asynchronous.outcome.is_solved());
    pachs::search::verify_plan(&domain, asynchronous.outcome.plan()).unwrap();
    let st = &asynchronous.stats;
    assert!(
        st.in_flight_peak >= 3,
        "at most {} in flight",
        st.in_flight_peak
    );
    assert!(
        st.in_flight_peak <= 8,
        "the bound holds: {}",
        st.in_flight_peak
    );
    let batching = st.batching.as_ref().expect("dispatched");
    // Two workers, and yet more than two expansions per network call.
    assert!(
        batching.mean_batch() > 2.0,
        "mean batch {}",
        batching.mean_batch()
    );
    // Blocking mode: never more than one expansion per worker, nothing parked. (A fresh
    // dispatcher: the first one may still be answering requests the finished search left.)
    let (domain, d) = toy_dispatcher(Duration::from_millis(5));
    let blocking = Pachs::new(cfg(0))
        .unwrap()
        .plan(&domain, &d, &Budget::edges(20_000))
        .unwrap();
    assert!(blocking.outcome.is_solved());
    assert_eq!(blocking.stats.in_flight_peak, 0);
    assert!(blocking.stats.batching.unwrap().mean_batch() <= 2.0);
}

#[test]
fn asynchronous_mode_with_a_handle_that_answers_at_once_is_the_blocking_search() {
    use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
    let domain = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let handle = Locked::new(ToyProposer::for_domain(&domain));
    let run = |in_flight| {
        Pachs::new(PachsConfig {
            threads: 1,
            in_flight,
            seed: 5,
            ..PachsConfig::default()
        })
        .unwrap()
        .plan(&domain, &handle, &Budget::edges(20_000))
        .unwrap()
    };
    let (a, b) = (run(4), run(0));
    // Every expansion answered when started: never more than the one being started.
    assert_eq!(a.stats.in_flight_peak, 1);
    assert_eq!(a.outcome.plan().actions, b.outcome.plan().actions);
    assert_eq!(a.stats.edges_evaluated, b.stats.edges_evaluated);
}

#[test]
fn a_proposer_failure_in_flight_stops_the_search_with_its_error() {
    use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
    let domain = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let toy = ToyProposer::for_domain(&domain);
    let d = pachs::policy::dispatch::Dispatcher::spawn(Default::default(), move || {
        Ok(pachs::policy::Latency {
            inner: crate::common::FailingProposer {
                inner: toy,
                calls: 0,
                fail_at: 4,
            },
            delay: Duration::from_millis(1),
        })
    })
    .unwrap();
    let r = Pachs::new(PachsConfig {
        threads: 2,
        in_flight: 4,
        ..PachsConfig::default()
    })
    .unwrap()
    .plan(&domain, &d, &Budget::edges(100_000));
    assert!(
        matches!(&r, Err(SearchError::Proposer(PolicyError::Backend(m))) if m.contains("device lost")),
        "{r:?}"
    );
    // An absurd bound is refused.
    assert!(matches!(
        Pachs::new(PachsConfig {
            in_flight: 5000,
            ..PachsConfig::default()
        }),
        Err(SearchError::InvalidParameter {
            name: "in_flight",
            ..
        })
    ));
}

#[test]
fn a_time_limit_holds_while_expansions_wait_on_a_slow_proposer() {
    // Every answer takes 300 ms; the search has 100 ms. Blocking or not, it stops on time.
    for in_flight in [0, 4] {
        let (domain, d) = toy_dispatcher(Duration::from_millis(300));
        let t0 = std::time::Instant::now();
        let r = Pachs::new(PachsConfig {
            threads: 2,
            in_flight,
            ..PachsConfig::default()
        })
        .unwrap()
        .plan(
            &domain,
            &d,
            &Budget::unlimited().with_time_limit(Duration::from_millis(100)),
        )
        .unwrap();
        let took = t0.elapsed();
        assert_eq!(
            r.outcome.status(),
            Status::TimedOut,
            "in flight {in_flight}"
        );
        // The first proposer call is already under way when the limit passes (it is not
        // interrupted in blocking mode): allow it to finish, nothing more. Asynchronous, the
        // search must not wait for an answer (300 ms) at all.
        let bound = if in_flight == 0 { 450 } else { 290 };
        assert!(
            took < Duration::from_millis(bound),
            "in flight {in_flight}: {took:?}"
        );
    }
}

/// Pops everything from `open`, checking that `peek` always shows what `pop` then removes and
/// that `len` counts down; returns the popped edges' `(f, seq)`.
fn drain(open: &mut pachs::search::open::OpenList) -> Vec<(f64, u64)> {
    let mut out = Vec::new();
    while let Some(seen) = open.peek().map(|e| e.seq) {
        let n = open.len();
        let e = open.pop().expect("peeked edge");
        assert_eq!(e.seq, seen, "peek and pop disagree");
        assert_eq!(open.len(), n - 1);
        out.push((e.f, e.seq));
    }
    assert!(open.is_empty() && open.pop().is_none());
    out
}

#[test]
fn epsilon_greedy_open_takes_random_edges_at_its_rate_and_loses_none() {
    use pachs::search::open::{EdgeKind, OpenList};
    let fill = |open: &mut OpenList| {
        // f descending with the insertion order, so best-first reverses it.
        for i in 0..400u64 {
            open.push((400 - i) as f64, 0, EdgeKind::Expansion);
        }
    };
    // epsilon 0 is the plain list: (f, seq) order.
    let (mut plain, mut zero) = (OpenList::new(), OpenList::with_exploration(0.0, 7));
    fill(&mut plain);
    fill(&mut zero);
    let order = drain(&mut plain);
    assert!(order.windows(2).all(|w| w[0].0 <= w[1].0));
    assert_eq!(drain(&mut zero), order);
    assert_eq!(zero.random_picks(), 0);
    // epsilon 0.25: every edge comes out exactly once, about a quarter of the choices at random.
    let mut open = OpenList::with_exploration(0.25, 7);
    fill(&mut open);
    let got = drain(&mut open);
    let mut seqs: Vec<u64> = got.iter().map(|x| x.1).collect();
    seqs.sort_unstable();
    assert_eq!(seqs, (0..400).collect::<Vec<_>>());
    let picks = open.random_picks();
    assert!((60..=140).contains(&picks), "{picks} random picks of 400");
    let out_of_order = got.windows(2).filter(|w| w[1].0 < w[0].0).count();
    assert!(out_of_order > 20, "{out_of_order}");
    // The same seed draws the same order; another seed another.
    let mut again = OpenList::with_exploration(0.25, 7);
    fill(&mut again);
    assert_eq!(drain(&mut again), got);
    let mut other = OpenList::with_exploration(0.25, 8);
    fill(&mut other);
    assert_ne!(drain(&mut other), got);
    // epsilon 1: every choice random; the entries it leaves behind are compacted away, OPEN's
    // peak is its real size, and peeking twice shows the same edge.
    let mut all = OpenList::with_exploration(1.0, 11);
    fill(&mut all);
    let first = all.peek().unwrap().seq;
    let again = all.peek().unwrap().seq;
    assert_eq!((again, all.len()), (first, 400));
    let got = drain(&mut all);
    let mut seqs: Vec<u64> = got.iter().map(|x| x.1).collect();
    seqs.sort_unstable();
    assert_eq!(seqs, (0..400).collect::<Vec<_>>());
    assert!(all.random_picks() > 300, "{}", all.random_picks());
    assert_eq!(all.peak(), 400);
    // The peak counts live edges, not the entries random picks leave in the heap: after 100
    // random pops and 50 pushes 350 are live (the heap's array holds about 450).
    let mut live = OpenList::with_exploration(1.0, 12);
    fill(&mut live);
    for _ in 0..100 {
        live.pop().unwrap();
    }
    for i in 0..50 {
        live.push(i as f64, 0, EdgeKind::Expansion);
    }
    assert_eq!((live.len(), live.peak()), (350, 400));
    // A push after a random choice does not replace the chosen edge.
    let mut open = OpenList::with_exploration(1.0, 3);
    fill(&mut open);
    let chosen = open.peek().unwrap().seq;
    open.push(-1.0, 0, EdgeKind::Expansion);
    assert_eq!(open.pop().unwrap().seq, chosen);
    assert_eq!(open.len(), 400);
}

#[test]
fn pachs_with_epsilon_solves_repeatably_and_refuses_epsilon_outside_0_1() {
    use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
    let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let p = Locked::new(ToyProposer::for_domain(&d));
    let cfg = PachsConfig {
        threads: 1,
        k: 8,
        w: 2.0,
        epsilon: 0.2,
        seed: 5,
        ..PachsConfig::default()
    };
    let run = |cfg: &PachsConfig| {
        Pachs::new(cfg.clone())
            .unwrap()
            .plan(&d, &p, &Budget::edges(200_000))
            .unwrap()
    };
    let (a, b) = (run(&cfg), run(&cfg));
    assert!(a.outcome.is_solved(), "{:?}", a.stats);
    pachs::search::verify_plan(&d, a.outcome.plan()).unwrap();
    assert!(a.stats.random_picks > 0, "{:?}", a.stats);
    assert_eq!(
        a.outcome.plan(),
        b.outcome.plan(),
        "one thread, one seed: one plan"
    );
    assert_eq!(a.stats.random_picks, b.stats.random_picks);
    let greedy = run(&PachsConfig {
        epsilon: 0.0,
        ..cfg.clone()
    });
    assert_eq!(greedy.stats.random_picks, 0);
    assert!(greedy.outcome.is_solved());
    for bad in [-0.1, 1.5, f64::NAN] {
        match Pachs::new(PachsConfig {
            epsilon: bad,
            ..cfg.clone()
        }) {
            Err(SearchError::InvalidParameter { name, .. }) => assert_eq!(name, "epsilon"),
            other => panic!("epsilon {bad}: {other:?}"),
        }
    }
}

/// Proposes `action` for every state, with Q = the distance to `goal`.
struct Always {
    action: f32,
    goal: f64,
}

impl Proposer for Always {
    fn name(&self) -> &str {
        "always"
    }
    fn observation_dim(&self) -> usize {
        1
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let n = req.batch * req.k;
        let q = distance_q(self.goal, req.observations, req.batch, req.k);
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 1,
            actions: vec![self.action; n],
            q,
        })
    }
    fn q_values(
        &mut self,
        o: &[f32],
        b: usize,
        _: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        Ok(distance_q(self.goal, o, b, n))
    }
}

fn always(action: f32) -> Locked<Always> {
    Locked::new(Always { action, goal: 3.0 })
}

/// A search that always answers: when every proposal lands in a known cell OPEN runs empty
/// after the first expansion; with recovery the start is expanded again with the domain's
/// motion primitives mixed in and the search goes on to the goal; without a valid new move
/// anywhere it still ends, with no solution, after one recovery round per state.
#[test]
fn recovery_mixes_in_the_motion_primitives_when_open_runs_empty() {
    let cfg = PachsConfig {
        threads: 1,
        k: 2,
        w: 1.0,
        ..PachsConfig::default()
    };
    let d = line(2.9, 3.1, &[1.0, -1.0]);
    let off = Pachs::new(PachsConfig {
        recover: false,
        ..cfg.clone()
    })
    .unwrap()
    .plan_with_primitives(&d, &always(0.0), &Budget::edges(1000))
    .unwrap();
    assert_eq!(off.outcome.status(), Status::NoSolution);
    assert_eq!(
        off.stats.edges_evaluated, 2,
        "only the start's two 'stay' edges"
    );
    let on = Pachs::new(cfg.clone())
        .unwrap()
        .plan_with_primitives(&d, &always(0.0), &Budget::edges(1000))
        .unwrap();
    assert_eq!(on.outcome.status(), Status::Solved, "{:?}", on.stats);
    assert!(on.stats.recovery_expansions >= 3, "{:?}", on.stats);
    assert!((on.outcome.plan().last() - 3.0).abs() < 1e-9);
    pachs::search::verify_plan(&d, on.outcome.plan()).unwrap();
    // Without primitives fresh samples are all there is; from a proposer that never changes its
    // mind nothing is new, and the search proves it: every state recovered once, then no
    // solution (`plan` has no primitives).
    let none = Pachs::new(cfg)
        .unwrap()
        .plan(&d, &always(0.0), &Budget::edges(1000))
        .unwrap();
    assert_eq!(none.outcome.status(), Status::NoSolution);
    assert_eq!(none.stats.recovery_expansions, 1);
    assert_eq!(none.stats.expansions, 2);
}

/// A warm start (the rest of a previous plan) enters the graph before the search: one that
/// reaches the goal is the plan at once, with no edge of the budget spent; one that stops short
/// is continued from its deepest state; an edge the domain refuses ends it; a malformed one is
/// refused.
#[test]
fn a_warm_start_is_continued_where_it_ends() {
    let d = line(2.9, 3.1, &[]);
    let pachs = Pachs::new(PachsConfig {
        threads: 1,
        k: 1,
        w: 2.0,
        recover: false,
        ..PachsConfig::default()
    })
    .unwrap();
    // Steps of +1 from 0, each with its true cost-to-go (3, 2, 1).
    let warm = |n: usize| {
        (0..n)
            .map(|i| (vec![1.0f32], 3.0 - i as f64))
            .collect::<Vec<_>>()
    };
    // Three steps reach 3.0: solved by the warm start alone.
    let r = pachs
        .plan_warm(&d, &always(0.0), &Budget::edges(1000), &warm(3))
        .unwrap();
    assert_eq!(r.outcome.status(), Status::Solved);
    assert_eq!((r.stats.edges_evaluated, r.stats.warm_start_edges), (0, 3));
    assert_eq!(r.outcome.plan().steps(), 3);
    pachs::search::verify_plan(&d, r.outcome.plan()).unwrap();
    // Two steps and a proposer that only stays: nothing but the warm start moves, so the
    // search fails; with a proposer of +1 it ends the plan from 2.0 in one more edge
    // (best-first: the deepest warm state has the lowest f).
    let stuck = pachs
        .plan_warm(&d, &always(0.0), &Budget::edges(1000), &warm(2))
        .unwrap();
    assert_eq!(stuck.outcome.status(), Status::NoSolution);
    assert!(
        (stuck.outcome.plan().last() - 2.0).abs() < 1e-9,
        "best partial: the warm end"
    );
    let r = pachs
        .plan_warm(&d, &always(1.0), &Budget::edges(1000), &warm(2))
        .unwrap();
    assert_eq!(r.outcome.status(), Status::Solved);
    assert_eq!(r.outcome.plan().steps(), 3);
    assert_eq!(r.stats.warm_start_edges, 2);
    assert_eq!(r.stats.edges_evaluated, 1, "{:?}", r.stats);
    // A refused first edge (below 0) ends the warm start there.
    let r = pachs
        .plan_warm(&d, &always(1.0), &Budget::edges(1000), &[(vec![-1.0], 1.0)])
        .unwrap();
    assert_eq!(r.outcome.status(), Status::Solved);
    assert_eq!(r.stats.warm_start_edges, 1);
    // Malformed: a wrong action length, a NaN value.
    for bad in [
        vec![(vec![1.0f32, 0.0], 1.0)],
        vec![(vec![1.0f32], f64::NAN)],
    ] {
        assert!(matches!(
            pachs.plan_warm(&d, &always(1.0), &Budget::edges(1000), &bad),
            Err(SearchError::InvalidParameter { name: "warm", .. })
        ));
    }
}
