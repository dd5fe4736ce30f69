//! Closed-loop execution: the Replanner, the execution worlds, and the `none` world reproducing
//! open loop exactly.

use pachs::domain::execution::{ExecutionError, ExecutionWorld, ModelWorld, Rooted};
use pachs::domain::panda::execution::{PandaMismatch, PandaTrackingWorld};
use pachs::domain::pusht::execution::{PushTDynamicWorld, PushTMismatch};
use pachs::domain::pusht::geometry::Pose2;
use pachs::domain::pusht::{instance, PushTConfig, PushTDomain, PushTState, Variant};
use pachs::domain::toy::{ToyConfig, ToyDomain};
use pachs::domain::Domain;
use pachs::models;
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::Locked;
use pachs::replan::{EpisodeEnd, ReplanConfig, ReplanError, Replanner};
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use pachs::search::{verify_plan, Budget};
use pachs::train::tasks::{PandaShelfTask, PushTTask, Task};
use pachs_cli::experiments::closed_loop::{self, WorldChoice};

fn network(domain: &str) -> Dispatcher {
    let path = models::shipped_for(domain).expect("shipped weights");
    let card = models::card_search(Some(&path));
    models::network_dispatcher(
        &path,
        card.std_scale,
        BackendChoice::Cpu,
        DispatcherConfig::default(),
    )
    .expect("dispatcher")
}

fn params(seed: u64, horizon: usize) -> AlgoParams {
    AlgoParams {
        threads: 1,
        seed,
        horizon,
        ..AlgoParams::default()
    }
}

fn deterministic(edges: u64) -> ReplanConfig {
    ReplanConfig {
        plan_time_s: 600.0,
        plan_edges: Some(edges),
        horizon: 10,
        max_actions: 400,
        max_wall_s: 3600.0,
        ..ReplanConfig::default()
    }
}

/// With the planning model as the execution world, a solved first plan is executed to its end:
/// the same actions, steps and cost as the open-loop plan (PushT and Panda-Shelf, shipped models,
/// one thread, an edge budget).
#[test]
fn the_none_world_reproduces_open_loop_exactly() {
    let pusht = network("pusht");
    let panda = network("panda-shelf");
    let mut solved = 0;
    for d in PushTTask::new(Variant::Fixed).test_set(3) {
        let p = params(7, 200);
        let open = run_algorithm(Algorithm::Pachs, &p, &d, &pusht, &Budget::edges(20_000)).unwrap();
        let mut w = closed_loop::pusht_world(&WorldChoice::None, 0).unwrap();
        let e = closed_loop::episode(
            &d,
            w.as_mut(),
            Algorithm::Pachs,
            &p,
            &pusht,
            &deterministic(20_000),
        )
        .unwrap();
        if open.outcome.is_solved() {
            solved += 1;
            assert!(e.success, "{:?}", e.end);
            assert_eq!(e.plans, 1);
            assert_eq!(e.actions, open.outcome.plan().actions);
            assert_eq!(e.steps_executed, open.outcome.plan().steps());
            assert!((e.executed_cost - open.outcome.plan().cost()).abs() < 1e-9);
        } else {
            // Not solved open loop: the closed loop goes on from the partial plan's end.
            assert!(e.plans >= 1);
        }
    }
    for d in PandaShelfTask::default().test_set(3) {
        let p = params(3, 100);
        let open = run_algorithm(Algorithm::Pachs, &p, &d, &panda, &Budget::edges(20_000)).unwrap();
        let mut w = closed_loop::panda_world(&WorldChoice::None, 0).unwrap();
        let e = closed_loop::episode(
            &d,
            w.as_mut(),
            Algorithm::Pachs,
            &p,
            &panda,
            &deterministic(20_000),
        )
        .unwrap();
        if open.outcome.is_solved() {
            solved += 1;
            assert!(e.success);
            assert_eq!(e.plans, 1);
            assert_eq!(e.actions, open.outcome.plan().actions);
        }
    }
    assert!(
        solved >= 3,
        "too few solved instances to compare ({solved})"
    );
}

/// A closed-loop run repeats exactly with one thread, edge budgets and a seed, in the perturbed
/// world too; and every action it executed is inside the action bounds.
#[test]
fn a_perturbed_closed_loop_repeats_and_respects_its_limits() {
    let pusht = network("pusht");
    let d = PushTTask::new(Variant::Fixed).test_set(2).pop().unwrap();
    let cfg = ReplanConfig {
        max_actions: 35,
        ..deterministic(2_000)
    };
    let run = || {
        let mut w = closed_loop::pusht_world(&WorldChoice::Perturbed, 5).unwrap();
        closed_loop::episode(
            &d,
            w.as_mut(),
            Algorithm::Pachs,
            &params(1, 200),
            &pusht,
            &cfg,
        )
        .unwrap()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.states, b.states);
    assert_eq!(a.end, b.end);
    assert!(a.steps_executed <= 35);
    assert_eq!(a.states.len(), a.steps_executed + 1);
    assert!(
        a.plans >= 1
            && a.plan_records.iter().map(|p| p.executed).sum::<usize>() == a.steps_executed
    );
    // Replanning happens every `horizon` actions at most (nothing is kept off track).
    assert!(a.plan_records.iter().all(|p| p.executed <= 10));
    if !a.success {
        assert!(matches!(
            a.end,
            EpisodeEnd::ActionLimit
                | EpisodeEnd::NoPlan
                | EpisodeEnd::InvalidState(_)
                | EpisodeEnd::ExecutionFailed(_)
        ));
    }
}

/// The dynamic PushT world: momentum is kept (the block coasts after a push, unlike the model),
/// the noise is seeded, and with heavy damping, no noise and no perturbation one push lands
/// within a millimetre of the quasi-static model.
#[test]
fn the_dynamic_pusht_world_keeps_momentum_and_is_seeded() {
    let cfg = PushTConfig {
        start: PushTState {
            pusher: [-0.156, -0.075],
            block: Pose2::new(-0.156, 0.0, 0.0),
        },
        ..PushTConfig::default()
    };
    let d = PushTDomain::new(cfg.clone()).unwrap();
    let s0 = d.start();
    // The pusher is below the crossbar (at y = -0.0375 - 0.025 in the block frame); push up.
    let push = [0.0f32, 1.0];
    let model = d.evaluate(&s0, &push);
    assert!(model.valid);
    assert!(
        model.next.block.y > s0.block.y + 1e-3,
        "the model moves the block"
    );
    let still = PushTMismatch {
        friction_scale: 1.0,
        density_scale: 1.0,
        table_friction: 0.0,
        linear_damping: 1e4,
        angular_damping: 1e4,
        pusher_radius: None,
        pusher_noise: 0.0,
        pusher_lag_s: 0.0,
        seed: 0,
    };
    let mut w = PushTDynamicWorld::new(still).unwrap();
    w.reset(&d, &s0);
    let (s1, c) = w.execute(&d, &push).unwrap();
    assert!((s1.block.x - model.next.block.x).abs() < 1e-3);
    assert!((s1.block.y - model.next.block.y).abs() < 1e-3);
    assert!((c - model.cost).abs() < 1e-12);
    // The perturbed world (viscous table friction): after the push the block still moves;
    // pulling the pusher away, the block coasts on while the model's block would stay.
    let mut w = PushTDynamicWorld::new(PushTMismatch::perturbed()).unwrap();
    w.reset(&d, &s0);
    let (s1, _) = w.execute(&d, &push).unwrap();
    let (v, _) = w.block_velocity().unwrap();
    assert!(v[1] > 1e-3, "the block keeps its velocity, got {v:?}");
    let (s2, _) = w.execute(&d, &[1.0, 0.0]).unwrap();
    assert!(
        s2.block.y > s1.block.y + 1e-4,
        "the block coasts: {} -> {}",
        s1.block.y,
        s2.block.y
    );
    let model_away = d.evaluate(&s1, &[1.0, 0.0]);
    assert!(
        (model_away.next.block.y - s1.block.y).abs() < 1e-9,
        "the model's block stays"
    );
    // Seeded noise: same seed, same states; another seed, other states.
    let run = |seed: u64| {
        let mut w = PushTDynamicWorld::new(PushTMismatch {
            seed,
            ..PushTMismatch::default()
        })
        .unwrap();
        w.reset(&d, &s0);
        (0..5)
            .map(|_| w.execute(&d, &push).unwrap().0)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
    // Out-of-range mismatches are refused.
    for bad in [
        PushTMismatch {
            friction_scale: 0.0,
            ..PushTMismatch::default()
        },
        PushTMismatch {
            pusher_noise: f64::NAN,
            ..PushTMismatch::default()
        },
        PushTMismatch {
            linear_damping: -1.0,
            ..PushTMismatch::default()
        },
    ] {
        assert!(PushTDynamicWorld::new(bad).is_err());
    }
    let mut w = PushTDynamicWorld::new(PushTMismatch::default()).unwrap();
    w.reset(&d, &s0);
    assert!(matches!(
        w.execute(&d, &[f32::NAN, 0.0]),
        Err(ExecutionError::InvalidAction(_))
    ));
    assert!(matches!(
        w.execute(&d, &[0.0]),
        Err(ExecutionError::InvalidAction(_))
    ));
}

/// Every observed state of every named dynamic world satisfies the domain's one validity rule
/// (so it can start a search): random pushes, mostly towards the block, drive it into walls and
/// obstacles, and the block never ends deeper in either than the tolerance.
#[test]
fn observed_pusht_states_can_start_a_search() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut capped = 0;
    for (preset, m) in [
        ("maniskill", PushTMismatch::maniskill()),
        ("harsh", PushTMismatch::harsh()),
        ("perturbed", PushTMismatch::perturbed()),
    ] {
        for id in 0..4 {
            // Obstacle instances, and fixed-goal ones with the block near a wall.
            let d = PushTDomain::new(instance(Variant::Obstacles, id)).unwrap();
            let mut w = PushTDynamicWorld::new(PushTMismatch {
                seed: id,
                ..m.clone()
            })
            .unwrap();
            let mut s = w.reset(&d, &d.start());
            for step in 0..80 {
                // Towards the block's centre most of the time, so that it is pushed, and in
                // one direction for a while, so that it reaches a wall or an obstacle.
                let to = [s.block.x - s.pusher[0], s.block.y - s.pusher[1]];
                let n = (to[0] * to[0] + to[1] * to[1]).sqrt().max(1e-9);
                let a = if step >= 40 {
                    [-1.0, 0.3]
                } else if rng.random_bool(0.7) {
                    [(to[0] / n) as f32, (to[1] / n) as f32]
                } else {
                    [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
                };
                s = w.execute(&d, &a).unwrap().0;
                assert_eq!(
                    d.violation(&s),
                    None,
                    "{preset}, obstacle instance {id}, step {step}: {s:?}"
                );
                d.check_start(&s).unwrap();
            }
            capped += w.capped_substeps().0;
        }
    }
    assert!(
        capped > 0,
        "no push ever reached the force cap: the test pushes too gently"
    );
}

/// A full push from a block at rest, three actions, then five idle actions; the distance the
/// block travels while idle, metres (no noise, so a preset's table friction alone decides).
fn coast(m: PushTMismatch) -> (f64, f64) {
    let d = PushTDomain::new(PushTConfig {
        start: PushTState {
            // 7 mm below the crossbar's lower edge (y = -0.0625 in the block frame).
            pusher: [-0.156, -0.0795],
            block: Pose2::new(-0.156, 0.0, 0.0),
        },
        ..PushTConfig::default()
    })
    .unwrap();
    let mut w = PushTDynamicWorld::new(PushTMismatch {
        pusher_noise: 0.0,
        ..m
    })
    .unwrap();
    let s0 = w.reset(&d, &d.start());
    let mut s = s0;
    for _ in 0..3 {
        s = w.execute(&d, &[0.0, 1.0]).unwrap().0;
    }
    let pushed = s.block.y - s0.block.y;
    let released = s;
    for _ in 0..5 {
        s = w.execute(&d, &[0.0, 0.0]).unwrap().0;
    }
    let coast =
        ((s.block.x - released.block.x).powi(2) + (s.block.y - released.block.y).powi(2)).sqrt();
    (pushed, coast)
}

/// The named worlds' coasts are what the module docs say: under 1 mm in `maniskill` (ManiSkill's
/// Coulomb table friction, 16.1 m/s^2: the live simulator's 0-0.6 mm), about 6 mm in `harsh`
/// (3 m/s^2), about 40 mm in `perturbed` (viscous damping 5 s^-1); and the block was pushed
/// (about 5 cm: three 2 cm steps, less the lag and the contact gap).
#[test]
fn each_named_world_coasts_as_its_docs_say() {
    let (pushed, c) = coast(PushTMismatch::maniskill());
    assert!(pushed > 0.04, "maniskill: pushed only {pushed} m");
    assert!(
        c <= 0.001,
        "maniskill coasts {c} m (at most 2 mm asked, under 1 mm documented)"
    );
    let (pushed, c) = coast(PushTMismatch::harsh());
    assert!(pushed > 0.04, "harsh: pushed only {pushed} m");
    assert!(
        (0.003..=0.010).contains(&c),
        "harsh coasts {c} m (about 6 mm documented)"
    );
    let (pushed, c) = coast(PushTMismatch::perturbed());
    assert!(pushed > 0.04, "perturbed: pushed only {pushed} m");
    assert!(
        (0.025..=0.060).contains(&c),
        "perturbed coasts {c} m (about 40 mm documented)"
    );
}

/// `maniskill`'s constants are the live simulator's: the T weighs 0.70 kg (ManiSkill's
/// `T_mass = 0.8` is never applied; density 1000 times the volume is), its friction against the
/// stick is PhysX's average of 3 and 0.3, the stick's radius 8 mm.
#[test]
fn the_maniskill_world_has_the_live_simulators_constants() {
    let m = PushTMismatch::maniskill();
    assert_eq!(
        m,
        PushTMismatch::default(),
        "maniskill is the default world"
    );
    assert!((0.5 * m.friction_scale - (3.0 + 0.3) / 2.0).abs() < 1e-12);
    assert_eq!(m.pusher_radius, Some(0.008));
    let d = PushTDomain::new(PushTConfig::default()).unwrap();
    let mut w = PushTDynamicWorld::new(m).unwrap();
    w.reset(&d, &d.start());
    let mass = w.block_mass().unwrap();
    assert!((mass - 0.70).abs() < 0.005, "the T weighs {mass} kg");
    // The presets by name, and the world-choice names the CLI takes.
    for name in ["maniskill", "harsh", "perturbed"] {
        assert!(PushTMismatch::preset(name).is_some());
        assert_eq!(name.parse::<WorldChoice>().unwrap().name(), name);
    }
    assert!("viscous".parse::<WorldChoice>().is_err());
}

/// The force cap no longer stalls a pusher already in contact: from 2.5 mm inside the contact
/// distance (within the 3 mm tolerance), a full push into a free block moves it most of the
/// commanded 2 cm (the cap used to test the target against the block's pose before the substep,
/// and held the pusher whenever it started more than 1 mm deep).
#[test]
fn the_force_cap_does_not_stall_a_pusher_in_contact() {
    let d = PushTDomain::new(PushTConfig {
        start: PushTState {
            // 7.5 mm below the crossbar (pusher radius 10 mm, tolerance 3 mm).
            pusher: [-0.156, -0.07],
            block: Pose2::new(-0.156, 0.0, 0.0),
        },
        ..PushTConfig::default()
    })
    .unwrap();
    let mut w = PushTDynamicWorld::new(PushTMismatch {
        pusher_noise: 0.0,
        pusher_lag_s: 0.0,
        pusher_radius: None,
        ..PushTMismatch::maniskill()
    })
    .unwrap();
    let s0 = w.reset(&d, &d.start());
    let (s1, _) = w.execute(&d, &[0.0, 1.0]).unwrap();
    let moved = s1.block.y - s0.block.y;
    assert!(moved > 0.015, "the block moved {moved} m of 0.02");
    assert!(
        s1.pusher[1] - s0.pusher[1] > 0.015,
        "the pusher stalled: {s1:?}"
    );
}

/// Panda tracking noise: zero noise is the model; noise moves the executed configuration by a
/// bounded amount; a collision in the execution scene ends the action.
#[test]
fn panda_tracking_noise_and_collisions() {
    let d = PandaShelfTask::default().test_set(1).pop().unwrap();
    let q0 = d.start();
    let a = [0.5f32, -0.3, 0.2, 0.4, 0.0, 0.3, -0.2];
    let model = d.evaluate(&q0, &a);
    assert!(model.valid);
    let mut w = PandaTrackingWorld::new(PandaMismatch {
        joint_noise: 0.0,
        seed: 0,
    })
    .unwrap();
    w.reset(&d, &q0);
    let (q1, c) = w.execute(&d, &a).unwrap();
    assert_eq!(q1, model.next);
    assert!((c - model.cost).abs() < 1e-12);
    let mut w = PandaTrackingWorld::new(PandaMismatch::default()).unwrap();
    w.reset(&d, &q0);
    let (q1, _) = w.execute(&d, &a).unwrap();
    let diff: Vec<f64> = (0..7).map(|i| (q1[i] - model.next[i]).abs()).collect();
    assert!(diff.iter().any(|&x| x > 1e-6), "noise applied");
    assert!(diff.iter().all(|&x| x < 0.05), "bounded: {diff:?}");
    assert!(PandaTrackingWorld::new(PandaMismatch {
        joint_noise: -1.0,
        seed: 0
    })
    .is_err());
    // Drive the arm until the model or the execution world refuses: the world reports a
    // collision as an error (never a state inside an obstacle).
    let mut w = PandaTrackingWorld::new(PandaMismatch::default()).unwrap();
    let mut q = w.reset(&d, &q0);
    let down = [0.0f32, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let mut refused = false;
    for _ in 0..200 {
        match w.execute(&d, &down) {
            Ok((next, _)) => {
                assert!(d.segment_valid(&q, &next));
                q = next;
            }
            Err(ExecutionError::Collision(_)) => {
                refused = true;
                break;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(refused, "driving into the shelf is refused");
}

/// The replanner's bad input: each field out of range is a typed error, and a start that
/// cannot start a search is refused before anything runs.
#[test]
fn replanner_bad_input() {
    for bad in [
        ReplanConfig {
            horizon: 0,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            max_actions: 0,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            plan_time_s: 0.0,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            plan_time_s: f64::NAN,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            plan_edges: Some(0),
            ..ReplanConfig::default()
        },
        ReplanConfig {
            max_wall_s: f64::INFINITY,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            max_wall_s: 1e20,
            ..ReplanConfig::default()
        },
        ReplanConfig {
            plan_time_s: 1e20,
            ..ReplanConfig::default()
        },
    ] {
        assert!(matches!(
            Replanner::new(bad),
            Err(ReplanError::InvalidConfig(_))
        ));
    }
    let toy = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let bad_start = toy.state_to_vec(&toy.start());
    assert_eq!(bad_start.len(), 2);
    let rooted = Rooted::new(
        &toy,
        pachs::domain::toy::ToyState {
            x: f64::NAN,
            y: 0.0,
        },
    );
    assert!(rooted.is_err(), "a non-finite state cannot be a start");
}

/// The toy domain in closed loop: the episode ends at the goal, the executed actions replay in
/// the model, an action limit and NoPlan are reported as such.
#[test]
fn toy_closed_loop_ends_as_it_says() {
    let toy = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let hand = Locked::new(pachs::domain::toy::ToyProposer::for_domain(&toy));
    let cfg = ReplanConfig {
        horizon: 3,
        ..deterministic(5_000)
    };
    let r = Replanner::new(cfg.clone()).unwrap();
    let mut w = ModelWorld::new();
    let e = r
        .run(&toy, &mut w, |d, b| {
            run_algorithm(Algorithm::Pachs, &params(0, 200), d, &hand, b)
        })
        .unwrap();
    assert!(
        e.success && e.end == EpisodeEnd::Solved,
        "{:?} {:?}",
        e.end,
        e.plan_records
    );
    let plan = pachs::search::Plan {
        states: e
            .states
            .iter()
            .map(|v| pachs::domain::toy::ToyState { x: v[0], y: v[1] })
            .collect(),
        actions: e.actions.clone(),
        costs: e.costs.clone(),
    };
    let replayed = verify_plan(&toy, &plan).expect("the executed actions replay in the model");
    assert!((replayed - e.executed_cost).abs() < 1e-9);
    // An action limit below the plan's length.
    let r = Replanner::new(ReplanConfig {
        max_actions: 2,
        ..cfg.clone()
    })
    .unwrap();
    let e = r
        .run(&toy, &mut ModelWorld::new(), |d, b| {
            run_algorithm(Algorithm::SingleRollout, &params(0, 200), d, &hand, b)
        })
        .unwrap();
    assert_eq!(e.end, EpisodeEnd::ActionLimit);
    assert_eq!(e.steps_executed, 2);
    // Stuck behind a wall (the best partial plan ends where it starts) or a planner that
    // never moves: NoPlan.
    let wall = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let e = r
        .run(&wall, &mut ModelWorld::new(), |d, b| {
            run_algorithm(Algorithm::Pachs, &params(0, 200), d, &hand, b)
        })
        .unwrap();
    assert!(!e.success);
    assert!(
        matches!(e.end, EpisodeEnd::NoPlan | EpisodeEnd::ActionLimit),
        "{:?}",
        e.end
    );
    let e = r
        .run(&toy, &mut ModelWorld::new(), |d, _| {
            run_algorithm(
                Algorithm::Pachs,
                &params(0, 200),
                d,
                &hand,
                &Budget::edges(0),
            )
        })
        .unwrap();
    assert_eq!(e.end, EpisodeEnd::NoPlan);
    assert_eq!(e.steps_executed, 0);
    assert_eq!(e.plans, cfg.empty_retries + 1, "retried, then NoPlan");
}

/// One validity rule for starts, edges and execution: every state of at least 100 solved
/// open-loop PushT plans (PACHS, shipped model, the three variants, one thread, 10k edges) is a
/// valid start, and replaying each plan's actions from its start reproduces its states.
#[test]
fn every_state_of_solved_pusht_plans_is_a_valid_start() {
    let pusht = network("pusht");
    let card = models::card_search(models::shipped_for("pusht").as_deref());
    let mut solved = [0usize; 3];
    let mut states = 0usize;
    for id in 0..60u64 {
        for (k, v) in [Variant::Fixed, Variant::Random, Variant::Obstacles]
            .into_iter()
            .enumerate()
        {
            if solved.iter().sum::<usize>() >= 100 && solved[k] >= 20 {
                continue;
            }
            let d = PushTDomain::new(instance(v, id)).unwrap();
            let p = AlgoParams {
                w: pachs::policy::weights::MODEL_W,
                ..params(id, 200)
            }
            .with_card(&card);
            let r =
                run_algorithm(Algorithm::Pachs, &p, &d, &pusht, &Budget::edges(10_000)).unwrap();
            if !r.outcome.is_solved() {
                continue;
            }
            solved[k] += 1;
            let plan = r.outcome.plan();
            verify_plan(&d, plan).unwrap();
            for (i, s) in plan.states.iter().enumerate() {
                states += 1;
                if let Err(e) = d.check_start(s) {
                    panic!("{v:?} instance {id}: plan state {i} is not a valid start: {e}");
                }
            }
        }
        if solved.iter().sum::<usize>() >= 100 && solved.iter().all(|&n| n >= 20) {
            break;
        }
    }
    assert!(
        solved.iter().sum::<usize>() >= 100 && solved.iter().all(|&n| n >= 20),
        "too few solved plans (fixed / random / obstacles): {solved:?}"
    );
    assert!(states > 1000, "{states} states checked");
}

/// A toy world that drifts: each executed action lands `dx` to the right of the model's
/// prediction.
struct Drift {
    state: Option<pachs::domain::toy::ToyState>,
    dx: f64,
}

impl ExecutionWorld<ToyDomain> for Drift {
    fn describe(&self) -> String {
        "drift".into()
    }
    fn reset(
        &mut self,
        _: &ToyDomain,
        start: &pachs::domain::toy::ToyState,
    ) -> pachs::domain::toy::ToyState {
        self.state = Some(*start);
        *start
    }
    fn execute(
        &mut self,
        d: &ToyDomain,
        a: &[f32],
    ) -> Result<(pachs::domain::toy::ToyState, f64), ExecutionError> {
        let t = d.evaluate(self.state.as_ref().unwrap(), a);
        if !t.valid {
            return Err(ExecutionError::Collision("model".into()));
        }
        let s = pachs::domain::toy::ToyState {
            x: t.next.x + self.dx,
            y: t.next.y,
        };
        self.state = Some(s);
        Ok((s, t.cost))
    }
}

/// Plans that commit: in a world that drifts a little from the model, tracking (re-simulating
/// the plan's rest after every action, and following it while it still reaches the goal) keeps
/// the first plan through the drift with fewer searches than replanning every horizon, and both
/// reach the goal; with no slack, a plan whose rest misses the goal is searched again at once.
#[test]
fn tracking_commits_to_a_plan_through_small_drift() {
    let toy = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let hand = Locked::new(pachs::domain::toy::ToyProposer::for_domain(&toy));
    let run = |commit: pachs::replan::Commit, dx: f64| {
        let r = Replanner::new(ReplanConfig {
            horizon: 3,
            commit,
            ..deterministic(5_000)
        })
        .unwrap();
        r.run(&toy, &mut Drift { state: None, dx }, |d, b| {
            run_algorithm(Algorithm::Pachs, &params(0, 200), d, &hand, b)
        })
        .unwrap()
    };
    let track = run(pachs::replan::Commit::Track, 0.002);
    let replan = run(pachs::replan::Commit::Replan, 0.002);
    assert!(
        track.success && replan.success,
        "{:?} {:?}",
        track.end,
        replan.end
    );
    assert!(track.repairs > 0, "the plan was re-simulated and kept");
    assert!(
        track.plans < replan.plans,
        "tracking searched {} times, replanning {}",
        track.plans,
        replan.plans
    );
    assert_eq!(replan.repairs, 0);
    // Replanning: every plan after the first is searched from a drifted state (horizon 3).
    assert!(replan.plan_records.iter().all(|p| p.executed <= 3));
    let d = replan.plan_decrease_per_action().unwrap();
    assert!(d.is_finite());
}

/// A search that always answers, on recorded drifted states (`tests/fixtures/
/// pusht_drifted_states.json`: observed in closed loop, where PACHS without recovery ran OPEN
/// empty after a few edges): with recovery (the default) the same search re-expands with fresh
/// samples and the motion primitives and solves.
#[test]
fn recovery_answers_from_recorded_drifted_pusht_states() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/pusht_drifted_states.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let pusht = network("pusht");
    let card = models::card_search(models::shipped_for("pusht").as_deref());
    let id = fixture["instance"].as_u64().unwrap();
    for v in fixture["states"].as_array().unwrap() {
        let s: Vec<f64> = serde_json::from_value(v.clone()).unwrap();
        let d = PushTDomain::new(PushTConfig {
            start: PushTState {
                pusher: [s[0], s[1]],
                block: Pose2::new(s[2], s[3], s[4]),
            },
            ..instance(Variant::Fixed, id)
        })
        .unwrap();
        let run = |recover: bool| {
            let p = AlgoParams {
                w: pachs::policy::weights::MODEL_W,
                recover,
                ..params(0, 200)
            }
            .with_card(&card);
            run_algorithm(Algorithm::Pachs, &p, &d, &pusht, &Budget::edges(20_000)).unwrap()
        };
        let off = run(false);
        assert_eq!(
            off.outcome.status(),
            pachs::Status::NoSolution,
            "without recovery the search gives up from {s:?}"
        );
        assert!(off.stats.edges_evaluated < 20_000);
        let on = run(true);
        assert!(
            on.outcome.is_solved(),
            "{:?} from {s:?}: {:?}",
            on.outcome.status(),
            on.stats
        );
        assert!(on.stats.recovery_expansions > 0);
        verify_plan(&d, on.outcome.plan()).unwrap();
    }
}
