//! Algorithm properties on the toy domain: solves what is solvable, never fakes a plan,
//! replays, is deterministic with one thread, never deadlocks with many, honours budgets.

use crate::common::{toy, watchdog, Wrapped};
use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::domain::{Domain, MotionPrimitives, SyntheticWork};
use pachs::policy::Locked;
use pachs::search::pachs::{Pachs, PachsConfig};
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use pachs::search::{verify_plan, Budget, Cancel, SearchReport, Status};
use std::time::{Duration, Instant};

fn params(threads: usize, seed: u64) -> AlgoParams {
    AlgoParams {
        threads,
        seed,
        ..AlgoParams::default()
    }
}

/// Checks a report's plan against the domain: a solved plan replays to the goal with the
/// reported cost and the recorded states; an unsolved one does not claim the goal.
fn check_report(domain: &ToyDomain, rep: &SearchReport<pachs::domain::toy::ToyState>) {
    let plan = rep.outcome.plan();
    assert_eq!(plan.states.len(), plan.actions.len() + 1);
    assert_eq!(plan.states[0], domain.start());
    // The open-list searches give the value each plan edge was ranked by; the others none.
    match rep.stats.algorithm.as_str() {
        "pachs" | "epase" => {
            assert_eq!(rep.plan_heuristic.len(), plan.actions.len());
            assert!(rep
                .plan_heuristic
                .iter()
                .all(|h| h.is_finite() && *h >= 0.0));
        }
        _ => assert!(rep.plan_heuristic.is_empty()),
    }
    if rep.stats.algorithm == "epase" {
        // ePA*SE pushes every primitive of a state with that state's heuristic.
        for (i, h) in rep.plan_heuristic.iter().enumerate() {
            assert_eq!(*h, domain.heuristic(&plan.states[i]).max(0.0), "edge {i}");
        }
    }
    if rep.outcome.is_solved() {
        let replayed = verify_plan(domain, plan).expect("a solved plan replays");
        assert!(
            (replayed - plan.cost()).abs() < 1e-9,
            "replayed cost {replayed} vs reported {}",
            plan.cost()
        );
        // Replay by hand as well: every state is exactly what evaluate produces.
        let mut s = domain.start();
        for (i, a) in plan.actions.iter().enumerate() {
            let t = domain.evaluate(&s, a);
            assert!(t.valid, "edge {i} invalid on replay");
            assert_eq!(t.next, plan.states[i + 1], "edge {i} lands elsewhere");
            assert_eq!(t.cost, plan.costs[i]);
            s = t.next;
        }
        assert!(domain.is_goal(&s));
    } else {
        assert!(
            verify_plan(domain, plan).is_err(),
            "an unsolved outcome must not carry a plan to the goal"
        );
    }
}

#[test]
fn every_algorithm_solves_instances_with_a_straight_free_path() {
    for seed in 0..8 {
        let (d, p) = toy(ToyConfig::easy(seed));
        for algo in Algorithm::ALL {
            let rep =
                run_algorithm(algo, &params(2, seed), &d, &p, &Budget::edges(50_000)).unwrap();
            assert_eq!(
                rep.outcome.status(),
                Status::Solved,
                "{} failed on easy:{seed}",
                algo.name()
            );
            check_report(&d, &rep);
        }
    }
}

#[test]
fn searches_solve_cluttered_instances_with_a_known_free_path() {
    let mut instances: Vec<(String, ToyConfig)> = (0..10)
        .map(|s| (format!("cluttered:{s}"), ToyConfig::cluttered(s, 14)))
        .collect();
    instances.push(("wall".into(), ToyConfig::wall_with_gap()));
    instances.push(("u-trap".into(), ToyConfig::u_trap()));
    for (name, cfg) in instances {
        let (d, p) = toy(cfg);
        assert!(d.has_free_path(0.25), "{name} must have a free path");
        for algo in [Algorithm::Pachs, Algorithm::Epase] {
            for threads in [1, 3] {
                let rep = run_algorithm(algo, &params(threads, 1), &d, &p, &Budget::edges(100_000))
                    .unwrap();
                assert_eq!(
                    rep.outcome.status(),
                    Status::Solved,
                    "{} ({threads} threads) failed on {name}",
                    algo.name()
                );
                check_report(&d, &rep);
            }
        }
    }
}

#[test]
fn the_greedy_policy_alone_fails_where_search_succeeds() {
    // The point of the paper: the same proposer, used as a one-step predictor, gets stuck.
    for cfg in [ToyConfig::wall_with_gap(), ToyConfig::u_trap()] {
        let (d, p) = toy(cfg);
        let single = run_algorithm(
            Algorithm::SingleRollout,
            &params(1, 0),
            &d,
            &p,
            &Budget::edges(10_000),
        )
        .unwrap();
        assert_eq!(single.outcome.status(), Status::NoSolution);
        check_report(&d, &single);
        let pachs = run_algorithm(
            Algorithm::Pachs,
            &params(2, 0),
            &d,
            &p,
            &Budget::edges(100_000),
        )
        .unwrap();
        assert!(pachs.outcome.is_solved());
    }
}

#[test]
fn no_algorithm_fakes_a_plan_when_no_path_exists() {
    let (d, p) = toy(ToyConfig::enclosed_goal());
    assert!(!d.has_free_path(0.1));
    for algo in Algorithm::ALL {
        let rep = run_algorithm(algo, &params(2, 3), &d, &p, &Budget::edges(30_000)).unwrap();
        let st = rep.outcome.status();
        assert!(
            matches!(st, Status::NoSolution | Status::BudgetExhausted),
            "{} returned {st:?}",
            algo.name()
        );
        check_report(&d, &rep);
        // The best partial plan ends closer to the goal than the start.
        let plan = rep.outcome.plan();
        assert!(d.distance_to_goal(plan.last()) <= d.distance_to_goal(&d.start()));
        assert!(!d.is_goal(plan.last()));
    }
    // Given enough budget, the edge searches prove there is no path: OPEN runs dry.
    for algo in [Algorithm::Pachs, Algorithm::Epase] {
        let rep = run_algorithm(algo, &params(2, 3), &d, &p, &Budget::edges(1_000_000)).unwrap();
        assert_eq!(rep.outcome.status(), Status::NoSolution, "{}", algo.name());
    }
}

#[test]
fn pachs_with_one_thread_and_a_seed_is_deterministic() {
    for cfg in [ToyConfig::wall_with_gap(), ToyConfig::cluttered(4, 14)] {
        let (d, p) = toy(cfg);
        let planner = Pachs::new(PachsConfig {
            threads: 1,
            seed: 42,
            ..PachsConfig::default()
        })
        .unwrap();
        let first = planner.plan(&d, &p, &Budget::edges(100_000)).unwrap();
        assert!(first.outcome.is_solved());
        for _ in 0..3 {
            let again = planner.plan(&d, &p, &Budget::edges(100_000)).unwrap();
            assert_eq!(
                again.outcome, first.outcome,
                "same seed, one thread: identical plan"
            );
            assert_eq!(again.stats.edges_evaluated, first.stats.edges_evaluated);
            assert_eq!(again.stats.expansions, first.stats.expansions);
        }
    }
}

#[test]
fn pachs_and_epase_with_many_threads_return_valid_plans_and_never_deadlock() {
    for threads in [2, 4, 8, 16] {
        for algo in [
            Algorithm::Pachs,
            Algorithm::Epase,
            Algorithm::ParallelRollout,
            Algorithm::Beam,
        ] {
            let rep = watchdog(Duration::from_secs(60), move || {
                let mut cfg = ToyConfig::wall_with_gap();
                cfg.work = SyntheticWork { iterations: 2_000 }; // some real work so threads overlap
                let (d, p) = toy(cfg);
                let rep = run_algorithm(
                    algo,
                    &params(threads, threads as u64),
                    &d,
                    &p,
                    &Budget::edges(200_000),
                )
                .unwrap();
                if algo == Algorithm::Pachs || algo == Algorithm::Epase {
                    assert!(
                        rep.outcome.is_solved(),
                        "{} with {threads} threads",
                        algo.name()
                    );
                }
                check_report(&d, &rep);
                rep
            });
            assert_eq!(rep.stats.threads, threads);
        }
        // An instance without a path: termination needs every worker idle and OPEN empty.
        watchdog(Duration::from_secs(60), move || {
            let (d, p) = toy(ToyConfig::enclosed_goal());
            for algo in [Algorithm::Pachs, Algorithm::Epase] {
                let rep =
                    run_algorithm(algo, &params(threads, 0), &d, &p, &Budget::unlimited()).unwrap();
                assert_eq!(rep.outcome.status(), Status::NoSolution);
            }
        });
    }
}

#[test]
fn zero_budgets_and_a_cancelled_token_return_at_once() {
    let (d, p) = toy(ToyConfig::wall_with_gap());
    for algo in Algorithm::ALL {
        let rep = run_algorithm(algo, &params(4, 0), &d, &p, &Budget::edges(0)).unwrap();
        assert_eq!(
            rep.outcome.status(),
            Status::BudgetExhausted,
            "{}",
            algo.name()
        );
        assert_eq!(rep.stats.edges_evaluated, 0, "{}", algo.name());
        assert_eq!(rep.outcome.plan().states, vec![d.start()]);

        let rep = run_algorithm(
            algo,
            &params(4, 0),
            &d,
            &p,
            &Budget::unlimited().with_expansions(0),
        )
        .unwrap();
        assert_eq!(
            rep.outcome.status(),
            Status::BudgetExhausted,
            "{}",
            algo.name()
        );
        assert_eq!(rep.stats.expansions, 0, "{}", algo.name());

        let cancel = Cancel::new();
        cancel.cancel();
        let rep = run_algorithm(
            algo,
            &params(4, 0),
            &d,
            &p,
            &Budget::edges(1_000).with_cancel(cancel),
        )
        .unwrap();
        assert_eq!(rep.outcome.status(), Status::Cancelled, "{}", algo.name());
        assert_eq!(rep.stats.edges_evaluated, 0);

        let rep = run_algorithm(
            algo,
            &params(4, 0),
            &d,
            &p,
            &Budget::edges(1_000).with_time_limit(Duration::ZERO),
        )
        .unwrap();
        assert_eq!(rep.outcome.status(), Status::TimedOut, "{}", algo.name());
        assert_eq!(rep.stats.edges_evaluated, 0);
    }
}

#[test]
fn the_edge_budget_is_never_exceeded() {
    let (d, p) = toy(ToyConfig::enclosed_goal());
    for algo in Algorithm::ALL {
        for budget in [1u64, 7, 100, 333] {
            let mut prm = params(8, 0);
            prm.max_rollouts = None;
            let rep = run_algorithm(algo, &prm, &d, &p, &Budget::edges(budget)).unwrap();
            assert!(
                rep.stats.edges_evaluated <= budget,
                "{}: {} > {budget}",
                algo.name(),
                rep.stats.edges_evaluated
            );
            if matches!(
                algo,
                Algorithm::Pachs | Algorithm::Epase | Algorithm::ParallelRollout
            ) {
                assert_eq!(rep.outcome.status(), Status::BudgetExhausted);
                assert_eq!(
                    rep.stats.edges_evaluated,
                    budget,
                    "{} spends its budget on an unsolvable instance",
                    algo.name()
                );
            }
        }
    }
}

#[test]
fn the_wall_time_limit_is_honoured() {
    // Each edge costs about 1 ms of real work; the instance has no path, so only the limit
    // stops the search. The overshoot allowed is generous: this checks the limit is obeyed at
    // all, not how precisely on a loaded machine.
    let mut cfg = ToyConfig::enclosed_goal();
    cfg.work = SyntheticWork::calibrate(Duration::from_millis(1));
    let (d, p) = toy(cfg);
    for algo in Algorithm::ALL {
        let mut prm = params(2, 0);
        prm.max_rollouts = None;
        let limit = Duration::from_millis(150);
        let t0 = Instant::now();
        let rep = run_algorithm(
            algo,
            &prm,
            &d,
            &p,
            &Budget::unlimited().with_time_limit(limit),
        )
        .unwrap();
        let took = t0.elapsed();
        assert!(
            took < limit + Duration::from_secs(2),
            "{} took {took:?}",
            algo.name()
        );
        if algo == Algorithm::SingleRollout {
            // One greedy rollout hits the ring after a few steps: it ends on its own.
            assert_eq!(rep.outcome.status(), Status::NoSolution);
            continue;
        }
        assert_eq!(rep.outcome.status(), Status::TimedOut, "{}", algo.name());
        assert!(took >= limit, "{} stopped before the limit", algo.name());
    }
}

#[test]
fn cancelling_from_another_thread_stops_a_running_search() {
    let mut cfg = ToyConfig::enclosed_goal();
    cfg.work = SyntheticWork::calibrate(Duration::from_millis(1));
    let (d, p) = toy(cfg);
    let cancel = Cancel::new();
    let c2 = cancel.clone();
    let canceller = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        c2.cancel();
    });
    let planner = Pachs::new(PachsConfig {
        threads: 4,
        ..PachsConfig::default()
    })
    .unwrap();
    let rep = planner
        .plan(&d, &p, &Budget::unlimited().with_cancel(cancel))
        .unwrap();
    canceller.join().unwrap();
    assert_eq!(rep.outcome.status(), Status::Cancelled);
    assert!(rep.stats.edges_evaluated > 0);
}

#[test]
fn include_mean_puts_the_greedy_action_first() {
    let (d, _) = toy(ToyConfig::open_field());
    let p = Locked::new(ToyProposer::for_domain(&d));
    use pachs::policy::{ProposeRequest, ProposerHandle};
    let mut obs = Vec::new();
    d.observe(&d.start(), &mut obs);
    let with = p
        .propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k: 4,
            include_mean: true,
            seeds: &[9],
        })
        .unwrap();
    let dir = [
        obs[4] / (obs[4].hypot(obs[5])),
        obs[5] / (obs[4].hypot(obs[5])),
    ];
    assert!(
        (with.action(0, 0)[0] - dir[0]).abs() < 1e-6
            && (with.action(0, 0)[1] - dir[1]).abs() < 1e-6
    );
    // The mean has the lowest Q of the batch in open space.
    assert!((1..4).all(|j| with.q(0, 0) <= with.q(0, j)));
    let without = p
        .propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k: 4,
            include_mean: false,
            seeds: &[9],
        })
        .unwrap();
    assert_ne!(without.action(0, 0), with.action(0, 0));
    // Same seed, same proposals.
    let again = p
        .propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k: 4,
            include_mean: false,
            seeds: &[9],
        })
        .unwrap();
    assert_eq!(again, without);
}

/// PACHS with one thread on the toy's wall-with-gap instance, solved.
fn solved_around_the_wall(
    d: &ToyDomain,
    p: &dyn pachs::policy::ProposerHandle,
    seed: u64,
) -> SearchReport<pachs::domain::toy::ToyState> {
    let rep = run_algorithm(
        Algorithm::Pachs,
        &params(1, seed),
        d,
        p,
        &Budget::edges(50_000),
    )
    .unwrap();
    assert!(rep.outcome.is_solved());
    rep
}

#[test]
fn pachs_reports_the_critic_value_each_plan_edge_was_ranked_by() {
    // One thread, one proposer: the value along the plan is the proposer's own Q(s, a) for the
    // action the plan takes at each state (not a neighbour's, not the successor's).
    let (d, p) = toy(ToyConfig::wall_with_gap());
    let rep = solved_around_the_wall(&d, &p, 3);
    let plan = rep.outcome.plan();
    assert!(plan.actions.len() > 3, "a plan with several edges to check");
    let mut obs = Vec::new();
    let mut all = Vec::new();
    for s in &plan.states[..plan.actions.len()] {
        d.observe(s, &mut obs);
        all.extend_from_slice(&obs);
    }
    let acts: Vec<f32> = plan.actions.iter().flatten().copied().collect();
    let q =
        pachs::policy::ProposerHandle::q_values(&p, &all, plan.actions.len(), &acts, 1).unwrap();
    assert_eq!(rep.plan_heuristic.len(), q.len());
    for (i, (h, q)) in rep.plan_heuristic.iter().zip(&q).enumerate() {
        assert!(
            (h - *q as f64).abs() < 1e-4 * (1.0 + h.abs()),
            "edge {i}: ranked by {h}, Q {q}"
        );
    }
    // The values differ along the plan (a constant would pass the check above trivially).
    let first = rep.plan_heuristic[0];
    assert!(rep.plan_heuristic.iter().any(|h| (h - first).abs() > 1e-3));
}

#[test]
fn an_own_mode_ensemble_ranks_each_plan_edge_by_its_proposers_critic() {
    use pachs::policy::ensemble::{Ensemble, EnsembleQ};
    use pachs::policy::Proposer;
    // Two members with different critics: the obstacle-blind straight-line cost-to-go and a
    // distance field around the wall. Each plan edge's value is one of the two members' Q for
    // that action, and on a plan around the wall the two disagree somewhere.
    let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let (mut blind, mut field) = (
        ToyProposer::for_domain(&d),
        ToyProposer::with_distance_field(&d, 0.05),
    );
    let e = Ensemble::new(
        vec![
            Box::new(ToyProposer::for_domain(&d)),
            Box::new(ToyProposer::with_distance_field(&d, 0.05)),
        ],
        EnsembleQ::Own,
    )
    .unwrap();
    let rep = solved_around_the_wall(&d, &Locked::new(e), 5);
    let plan = rep.outcome.plan();
    assert_eq!(rep.plan_heuristic.len(), plan.actions.len());
    let mut obs = Vec::new();
    let (mut from_blind, mut from_field) = (0, 0);
    for (i, h) in rep.plan_heuristic.iter().enumerate() {
        d.observe(&plan.states[i], &mut obs);
        let qb = blind.q_values(&obs, 1, &plan.actions[i], 1).unwrap()[0] as f64;
        let qf = field.q_values(&obs, 1, &plan.actions[i], 1).unwrap()[0] as f64;
        let close = |q: f64| (h - q.max(0.0)).abs() < 1e-4 * (1.0 + h.abs());
        assert!(
            close(qb) || close(qf),
            "edge {i}: {h} is neither {qb} nor {qf}"
        );
        if (qb - qf).abs() > 1e-3 {
            from_blind += usize::from(close(qb));
            from_field += usize::from(close(qf));
        }
    }
    assert!(
        from_blind + from_field > 0,
        "the members never disagreed along the plan: the check above proved nothing"
    );
}

/// Only ePA*SE asks a domain for motion primitives: on a domain without them it is refused,
/// naming the domain, and every other algorithm plans (PACHS recovers with the proposer's
/// actions alone).
#[test]
fn a_domain_without_motion_primitives_plans_with_all_but_epase() {
    let (inner, proposer) = toy(ToyConfig::wall_with_gap());
    let mut domain = Wrapped::new(inner);
    domain.without_primitives = true;
    assert!(domain.motion_primitives().is_none());
    for algo in Algorithm::ALL {
        let r = run_algorithm(
            algo,
            &params(2, 1),
            &domain,
            &proposer,
            &Budget::edges(20_000),
        );
        if algo == Algorithm::Epase {
            let e = r.expect_err("ePA*SE needs primitives").to_string();
            assert!(
                e.contains("motion primitives") && e.contains("wrapped-toy"),
                "{e}"
            );
        } else {
            let r = r.unwrap_or_else(|e| panic!("{}: {e}", algo.name()));
            if r.outcome.is_solved() {
                let plan = r.outcome.plan();
                assert!((verify_plan(&domain, plan).unwrap() - plan.cost()).abs() < 1e-9);
            }
        }
    }
    // PACHS solves it without them.
    let r = run_algorithm(
        Algorithm::Pachs,
        &params(2, 1),
        &domain,
        &proposer,
        &Budget::edges(20_000),
    )
    .unwrap();
    assert!(r.outcome.is_solved(), "{:?}", r.outcome.status());
    // With them, ePA*SE plans as before.
    domain.without_primitives = false;
    let r = run_algorithm(
        Algorithm::Epase,
        &params(2, 1),
        &domain,
        &proposer,
        &Budget::edges(20_000),
    )
    .unwrap();
    assert!(r.outcome.is_solved());
}
