//! Bad input gets a typed error, never a panic, and leaves nothing corrupted.

use crate::common::{toy, watchdog, NanProposer, PanickingProposer, ShortProposer, Wrapped};
use pachs::domain::toy::{Disc, ToyConfig, ToyDomain, ToyProposer, ToyState};
use pachs::domain::{Domain, DomainError};
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::{Locked, PolicyError, ProposeRequest, ProposerHandle};
use pachs::search::beam::{BeamConfig, BeamSearch};
use pachs::search::epase::{Epase, EpaseConfig};
use pachs::search::pachs::{Pachs, PachsConfig};
use pachs::search::rollout::{
    ParallelRollout, ParallelRolloutConfig, SingleRollout, SingleRolloutConfig,
};
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use pachs::search::{Budget, SearchError, Status};
use std::time::Duration;

fn param_name(e: SearchError) -> &'static str {
    match e {
        SearchError::InvalidParameter { name, .. } => name,
        other => panic!("expected InvalidParameter, got {other:?}"),
    }
}

#[test]
fn invalid_parameters_are_typed_errors() {
    let p = PachsConfig::default;
    assert_eq!(
        param_name(Pachs::new(PachsConfig { threads: 0, ..p() }).unwrap_err()),
        "threads"
    );
    assert_eq!(
        param_name(Pachs::new(PachsConfig { k: 0, ..p() }).unwrap_err()),
        "k"
    );
    assert_eq!(
        param_name(Pachs::new(PachsConfig { w: -1.0, ..p() }).unwrap_err()),
        "w"
    );
    assert_eq!(
        param_name(Pachs::new(PachsConfig { w: f64::NAN, ..p() }).unwrap_err()),
        "w"
    );
    assert_eq!(
        param_name(
            Pachs::new(PachsConfig {
                w: f64::INFINITY,
                ..p()
            })
            .unwrap_err()
        ),
        "w"
    );
    assert_eq!(
        param_name(Epase::new(EpaseConfig { threads: 0, w: 1.0 }).unwrap_err()),
        "threads"
    );
    assert_eq!(
        param_name(
            Epase::new(EpaseConfig {
                threads: 1,
                w: f64::NAN
            })
            .unwrap_err()
        ),
        "w"
    );
    assert_eq!(
        param_name(SingleRollout::new(SingleRolloutConfig { horizon: 0 }).unwrap_err()),
        "horizon"
    );
    assert_eq!(
        param_name(
            ParallelRollout::new(ParallelRolloutConfig {
                threads: 0,
                ..Default::default()
            })
            .unwrap_err()
        ),
        "threads"
    );
    assert_eq!(
        param_name(
            ParallelRollout::new(ParallelRolloutConfig {
                max_rollouts: Some(0),
                ..Default::default()
            })
            .unwrap_err()
        ),
        "max_rollouts"
    );
    assert_eq!(
        param_name(
            BeamSearch::new(BeamConfig {
                width: 0,
                ..Default::default()
            })
            .unwrap_err()
        ),
        "width"
    );
    assert_eq!(
        param_name(
            BeamSearch::new(BeamConfig {
                k: 0,
                ..Default::default()
            })
            .unwrap_err()
        ),
        "k"
    );
    // w = 0 is legal (uniform-cost search).
    assert!(Pachs::new(PachsConfig { w: 0.0, ..p() }).is_ok());
    // Through the one entry point too.
    let (d, pr) = toy(ToyConfig::open_field());
    for algo in Algorithm::ALL {
        let e = run_algorithm(
            algo,
            &AlgoParams {
                threads: 0,
                beam_width: 0,
                horizon: 0,
                ..AlgoParams::default()
            },
            &d,
            &pr,
            &Budget::edges(10),
        );
        assert!(
            matches!(e, Err(SearchError::InvalidParameter { .. })),
            "{}: {e:?}",
            algo.name()
        );
    }
}

#[test]
fn an_unbounded_parallel_rollout_is_refused() {
    let (d, p) = toy(ToyConfig::open_field());
    let pr = ParallelRollout::new(ParallelRolloutConfig {
        max_rollouts: None,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(
        param_name(pr.plan(&d, &p, &Budget::unlimited()).unwrap_err()),
        "max_rollouts"
    );
    assert!(pr.plan(&d, &p, &Budget::edges(1000)).is_ok());
}

#[test]
fn a_start_in_collision_or_outside_the_box_is_rejected() {
    let cfg = ToyConfig {
        obstacles: vec![Disc {
            x: 1.0,
            y: 1.0,
            r: 0.5,
        }],
        ..ToyConfig::open_field()
    };
    assert!(matches!(
        ToyDomain::new(cfg),
        Err(DomainError::InvalidStart(_))
    ));
    let cfg = ToyConfig {
        start: [-1.0, 2.0],
        ..ToyConfig::open_field()
    };
    assert!(matches!(
        ToyDomain::new(cfg),
        Err(DomainError::InvalidStart(_))
    ));
    let cfg = ToyConfig {
        start: [f64::NAN, 2.0],
        ..ToyConfig::open_field()
    };
    assert!(matches!(
        ToyDomain::new(cfg),
        Err(DomainError::InvalidStart(_))
    ));

    // A domain whose start is invalid reaches every algorithm's own check.
    let mut w = Wrapped::new(ToyDomain::new(ToyConfig::wall_with_gap()).unwrap());
    w.start = Some(ToyState { x: 5.0, y: 1.0 }); // inside the wall
    let p = Locked::new(ToyProposer::for_domain(&w.inner));
    for algo in Algorithm::ALL {
        let e =
            run_algorithm(algo, &AlgoParams::default(), &w, &p, &Budget::edges(100)).unwrap_err();
        assert!(
            matches!(e, SearchError::Domain(DomainError::InvalidStart(_))),
            "{}: {e:?}",
            algo.name()
        );
    }
}

#[test]
fn malformed_domain_configs_and_impossible_goals_are_rejected() {
    let bad = [
        ToyConfig {
            width: 0.0,
            ..ToyConfig::default()
        },
        ToyConfig {
            height: f64::NAN,
            ..ToyConfig::default()
        },
        ToyConfig {
            max_step: -0.5,
            ..ToyConfig::default()
        },
        ToyConfig {
            key_resolution: 0.0,
            ..ToyConfig::default()
        },
        ToyConfig {
            goal_radius: 0.0,
            ..ToyConfig::default()
        },
        ToyConfig {
            obstacles: vec![Disc {
                x: 3.0,
                y: 3.0,
                r: -1.0,
            }],
            ..ToyConfig::default()
        },
    ];
    for cfg in bad {
        assert!(
            matches!(
                ToyDomain::new(cfg.clone()),
                Err(DomainError::InvalidConfig(_))
            ),
            "{cfg:?}"
        );
    }
    let outside = ToyConfig {
        goal: [11.0, 5.0],
        ..ToyConfig::default()
    };
    assert!(matches!(
        ToyDomain::new(outside),
        Err(DomainError::InvalidGoal(_))
    ));
    let inside_obstacle = ToyConfig {
        obstacles: vec![Disc {
            x: 9.0,
            y: 9.0,
            r: 0.5,
        }],
        ..ToyConfig::default()
    };
    assert!(matches!(
        ToyDomain::new(inside_obstacle),
        Err(DomainError::InvalidGoal(_))
    ));
    // Malformed JSON is a serde error, not a panic.
    assert!(serde_json::from_str::<ToyConfig>(r#"{"width": "wide"}"#).is_err());
    // Partial JSON fills in defaults.
    let partial: ToyConfig = serde_json::from_str(r#"{"goal": [5.0, 5.0]}"#).unwrap();
    assert_eq!(partial.goal, [5.0, 5.0]);
    assert_eq!(partial.width, 10.0);
}

#[test]
fn nan_proposals_are_dropped_and_counted_not_pushed() {
    let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let p = Locked::new(NanProposer {
        inner: ToyProposer::for_domain(&d),
        every: 5,
        all: false,
    });
    for threads in [1, 4] {
        let rep = Pachs::new(PachsConfig {
            threads,
            k: 10,
            ..PachsConfig::default()
        })
        .unwrap()
        .plan(&d, &p, &Budget::edges(200_000))
        .unwrap();
        assert!(
            rep.outcome.is_solved(),
            "the finite proposals still solve it"
        );
        assert!(rep.stats.nan_proposals_dropped > 0);
        // Exactly 3 of every 5 proposals are corrupted (NaN Q, NaN action, infinite Q).
        assert_eq!(rep.stats.nan_proposals_dropped, rep.stats.expansions * 6);
        assert_eq!(rep.stats.edges_generated, rep.stats.expansions * 4);
        for a in &rep.outcome.plan().actions {
            assert!(a.iter().all(|x| x.is_finite()));
        }
    }
    // A proposer that only returns NaN: nothing enters OPEN, the search ends cleanly.
    let all_nan = Locked::new(NanProposer {
        inner: ToyProposer::for_domain(&d),
        every: 1,
        all: true,
    });
    for algo in [
        Algorithm::Pachs,
        Algorithm::SingleRollout,
        Algorithm::ParallelRollout,
        Algorithm::Beam,
    ] {
        // (Parallel rollouts restart until the budget ends by default: bounded here, so that
        // running out of rollouts, not of budget, ends it.)
        // (PACHS without recovery: with it, the domain's primitives take over, below.)
        let params = AlgoParams {
            max_rollouts: Some(64),
            recover: false,
            ..AlgoParams::default()
        };
        let rep = run_algorithm(algo, &params, &d, &all_nan, &Budget::edges(1000)).unwrap();
        assert_eq!(rep.outcome.status(), Status::NoSolution, "{}", algo.name());
        assert_eq!(rep.stats.edges_evaluated, 0, "{}", algo.name());
        assert!(rep.stats.nan_proposals_dropped > 0, "{}", algo.name());
    }
    // PACHS with recovery (the default): OPEN runs empty, the start is expanded again with the
    // motion primitives, and the search goes on with finite actions only.
    let rep = run_algorithm(
        Algorithm::Pachs,
        &AlgoParams::default(),
        &d,
        &all_nan,
        &Budget::edges(1000),
    )
    .unwrap();
    assert!(rep.stats.recovery_expansions > 0);
    assert!(rep.stats.edges_evaluated > 0);
    assert!(rep
        .outcome
        .plan()
        .actions
        .iter()
        .all(|a| a.iter().all(|x| x.is_finite())));
}

#[test]
fn a_proposer_that_disagrees_with_the_domain_is_refused() {
    let d = ToyDomain::new(ToyConfig::open_field()).unwrap();
    // Wrong answer shape: the handle catches it, the search returns the error.
    let short = Locked::new(ShortProposer);
    let e = Pachs::new(PachsConfig::default())
        .unwrap()
        .plan(&d, &short, &Budget::edges(100))
        .unwrap_err();
    assert!(
        matches!(e, SearchError::Proposer(PolicyError::Shape(_))),
        "{e:?}"
    );
    // Wrong request shape.
    let p = Locked::new(ToyProposer::for_domain(&d));
    let e = p
        .propose(&ProposeRequest {
            observations: &[0.0; 5],
            batch: 1,
            k: 2,
            include_mean: true,
            seeds: &[0],
        })
        .unwrap_err();
    assert!(matches!(e, PolicyError::Shape(_)));
    let e = p
        .propose(&ProposeRequest {
            observations: &[0.0; 6],
            batch: 1,
            k: 0,
            include_mean: true,
            seeds: &[0],
        })
        .unwrap_err();
    assert!(matches!(e, PolicyError::Shape(_)));
    let e = p
        .propose(&ProposeRequest {
            observations: &[0.0; 6],
            batch: 1,
            k: 2,
            include_mean: true,
            seeds: &[],
        })
        .unwrap_err();
    assert!(matches!(e, PolicyError::Shape(_)));
    assert!(matches!(
        p.q_values(&[0.0; 6], 1, &[0.0; 3], 2),
        Err(PolicyError::Shape(_))
    ));
    // Dimension mismatch between proposer and domain.
    struct ThreeD;
    impl pachs::policy::Proposer for ThreeD {
        fn name(&self) -> &str {
            "3d"
        }
        fn observation_dim(&self) -> usize {
            6
        }
        fn action_dim(&self) -> usize {
            3
        }
        fn propose(
            &mut self,
            _: &ProposeRequest<'_>,
        ) -> Result<pachs::policy::Proposals, PolicyError> {
            unreachable!("never called: the search checks dimensions first")
        }
        fn q_values(
            &mut self,
            _: &[f32],
            _: usize,
            _: &[f32],
            _: usize,
        ) -> Result<Vec<f32>, PolicyError> {
            unreachable!()
        }
    }
    let three = Locked::new(ThreeD);
    for algo in [
        Algorithm::Pachs,
        Algorithm::SingleRollout,
        Algorithm::ParallelRollout,
        Algorithm::Beam,
    ] {
        let e = run_algorithm(
            algo,
            &AlgoParams::default(),
            &d,
            &three,
            &Budget::edges(100),
        )
        .unwrap_err();
        assert!(
            matches!(e, SearchError::Mismatch(_)),
            "{}: {e:?}",
            algo.name()
        );
    }
}

#[test]
fn a_panic_in_evaluate_ends_the_search_with_an_error_and_poisons_nothing() {
    for threads in [1, 2, 8] {
        for algo in Algorithm::ALL {
            watchdog(Duration::from_secs(30), move || {
                let mut w = Wrapped::new(ToyDomain::new(ToyConfig::wall_with_gap()).unwrap());
                w.panic_at = Some(5);
                let p = Locked::new(ToyProposer::for_domain(&w.inner));
                let prm = AlgoParams {
                    threads,
                    ..AlgoParams::default()
                };
                let e = run_algorithm(algo, &prm, &w, &p, &Budget::edges(100_000)).unwrap_err();
                assert!(
                    matches!(&e, SearchError::WorkerPanicked(m) if m.contains("physics exploded")),
                    "{}: {e:?}",
                    algo.name()
                );
                // The same proposer and domain keep working afterwards: no poisoned lock.
                let rep = run_algorithm(algo, &prm, &w, &p, &Budget::edges(100_000)).unwrap();
                assert!(rep.stats.edges_evaluated > 0);
            });
        }
    }
}

#[test]
fn a_panic_in_the_proposer_ends_the_search_with_an_error() {
    // Blocking and asynchronous expansions; the proposer answers at once, so the panic happens
    // while an expansion is begun (the next test: while it is awaited).
    for (threads, in_flight) in [(1, 0), (4, 0), (1, 4), (4, 4)] {
        watchdog(Duration::from_secs(30), move || {
            let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
            let p = Locked::new(PanickingProposer {
                inner: ToyProposer::for_domain(&d),
                calls: 0,
                panic_at: 3,
            });
            let e = Pachs::new(PachsConfig {
                threads,
                in_flight,
                ..PachsConfig::default()
            })
            .unwrap()
            .plan(&d, &p, &Budget::edges(100_000))
            .unwrap_err();
            assert!(
                matches!(&e, SearchError::WorkerPanicked(m) if m.contains("proposer exploded")),
                "{e:?}"
            );
            // A proposer that panicked is not trusted again: a clear error, not a hang.
            let e = Pachs::new(PachsConfig {
                threads,
                in_flight,
                ..PachsConfig::default()
            })
            .unwrap()
            .plan(&d, &p, &Budget::edges(100))
            .unwrap_err();
            assert!(
                matches!(e, SearchError::Proposer(PolicyError::Unavailable(_))),
                "{e:?}"
            );
        });
    }
}

#[test]
fn a_panic_behind_the_dispatcher_ends_blocking_and_asynchronous_searches_with_an_error() {
    // The proposer runs in the dispatcher's thread: the workers hold waiting tickets when it
    // panics, and the engine's in-flight polling must turn the answer into an error (no hang).
    for (threads, in_flight) in [(1, 4), (4, 4), (4, 0)] {
        watchdog(Duration::from_secs(30), move || {
            let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
            let inner = ToyProposer::for_domain(&d);
            let disp = Dispatcher::spawn(DispatcherConfig::default(), move || {
                Ok(PanickingProposer {
                    inner,
                    calls: 0,
                    panic_at: 3,
                })
            })
            .unwrap();
            let search = Pachs::new(PachsConfig {
                threads,
                in_flight,
                ..PachsConfig::default()
            })
            .unwrap();
            let e = search.plan(&d, &disp, &Budget::edges(100_000)).unwrap_err();
            assert!(
                matches!(&e, SearchError::Proposer(PolicyError::Unavailable(m)) if m.contains("panicked")),
                "threads {threads}, in flight {in_flight}: {e:?}"
            );
            // The dispatcher refuses what comes after, typed, at once.
            let e = search.plan(&d, &disp, &Budget::edges(100)).unwrap_err();
            assert!(
                matches!(&e, SearchError::Proposer(PolicyError::Unavailable(_))),
                "{e:?}"
            );
        });
    }
}

#[test]
fn non_finite_actions_are_invalid_transitions() {
    let d = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let s = d.start();
    for a in [
        vec![f32::NAN, 0.0],
        vec![0.0, f32::INFINITY],
        vec![0.5],
        vec![0.1, 0.1, 0.1],
    ] {
        assert!(!d.evaluate(&s, &a).valid, "{a:?}");
    }
}
