//! The reliability suite's tests: property tests over random problems (never a panic, every
//! error typed, every solved plan valid on replay), mutation tests of every input format
//! (weights, model cards, requests, scenes, training configs: random byte flips and
//! truncations of a valid file, never a panic), a stress run on one planner with a watchdog,
//! plan verification, and the GPU backend asked for where none exists.

use pachs::domain::pusht::physics::Obstacle2;
use pachs::domain::pusht::{self, geometry::Pose2, PushTState, Variant};
use pachs::domain::toy::{Disc, ToyConfig};
use pachs::planner::{PlanRequest, Planner, PlannerConfig, PlannerError};
use pachs::policy::weights::{self, Layout, ModelCard};
use pachs::search::Algorithm;
use pachs_cli::experiments::reliability;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::OnceLock;
use std::time::Duration;

/// A planner with hand-made proposers only (property tests need no model).
fn hand_planner() -> &'static Planner {
    static P: OnceLock<Planner> = OnceLock::new();
    P.get_or_init(|| {
        Planner::new(PlannerConfig {
            weights: BTreeMap::new(),
            max_concurrent: 8,
            max_time_limit: Duration::from_secs(20),
            ..PlannerConfig::default()
        })
        .unwrap()
    })
}

/// What a property run saw.
#[derive(Default)]
struct Seen {
    planned: usize,
    solved: usize,
    refused: usize,
}

/// Plans `req` and checks the contract: no panic; an error is a client error (bad request or
/// invalid problem), never a failed search; a solved plan replays.
fn check_contract(req: &PlanRequest, seen: &mut Seen) -> Result<(), TestCaseError> {
    let p = hand_planner();
    let r = catch_unwind(AssertUnwindSafe(|| p.plan(req, None)));
    let r = r.map_err(|_| TestCaseError::fail(format!("panicked on {req:?}")))?;
    match r {
        Ok(v) => {
            seen.planned += 1;
            if v["solved"] == true {
                seen.solved += 1;
                p.verify(req, &v)
                    .map_err(|e| TestCaseError::fail(format!("{e} on {req:?}")))?;
            }
        }
        Err(PlannerError::BadRequest(_) | PlannerError::Field(_) | PlannerError::Domain(_)) => {
            seen.refused += 1
        }
        Err(e) => {
            return Err(TestCaseError::fail(format!(
                "untyped failure {e} on {req:?}"
            )))
        }
    }
    Ok(())
}

/// Mostly valid settings, sometimes out of range (0 threads, K = 0, a negative w).
fn params() -> impl Strategy<Value = serde_json::Value> {
    (
        prop::sample::select(Algorithm::ALL.to_vec()),
        prop_oneof![9 => 1usize..4, 1 => Just(0usize)],
        prop_oneof![9 => 1usize..10, 1 => Just(0usize)],
        prop_oneof![9 => 0.0f64..8.0, 1 => -3.0f64..0.0],
        0u64..1000,
        prop_oneof![9 => 5usize..60, 1 => Just(0usize)],
    )
        .prop_map(|(a, threads, k, w, seed, horizon)| {
            serde_json::json!({
                "algorithm": a,
                "params": {"threads": threads, "k": k, "w": w, "seed": seed,
                           "horizon": horizon, "beam_width": k.max(1), "max_rollouts": 20},
            })
        })
}

/// A runner with a fixed seed: CI sees the same cases every time (a failure names its case).
fn runner(cases: u32) -> proptest::test_runner::TestRunner {
    let cfg = ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let rng = proptest::test_runner::TestRng::deterministic_rng(cfg.rng_algorithm);
    proptest::test_runner::TestRunner::new_with_rng(cfg, rng)
}

#[test]
fn random_toy_problems_keep_the_contract() {
    let disc = (
        0.0f64..10.0,
        0.0f64..10.0,
        prop_oneof![9 => 0.1f64..1.2, 1 => -0.2f64..0.1],
    );
    let strategy = (
        prop::collection::vec(disc, 0..10),
        (-0.5f64..10.5, -0.5f64..10.5),
        (-0.5f64..10.5, -0.5f64..10.5),
        prop_oneof![9 => (8.0f64..12.0, 8.0f64..12.0), 1 => (-1.0f64..8.0, -1.0f64..8.0)],
        prop_oneof![9 => 0.2f64..1.0, 1 => -0.1f64..0.2],
        params(),
        0u64..4000,
    );
    let seen = std::cell::RefCell::new(Seen::default());
    runner(64)
        .run(
            &strategy,
            |(discs, start, goal, size, goal_radius, p, edges)| {
                let cfg = ToyConfig {
                    width: size.0,
                    height: size.1,
                    obstacles: discs
                        .into_iter()
                        .map(|(x, y, r)| Disc { x, y, r })
                        .collect(),
                    start: [start.0, start.1],
                    goal: [goal.0, goal.1],
                    goal_radius,
                    ..ToyConfig::default()
                };
                let mut v = p;
                v["domain"] = "toy".into();
                v["toy"] = serde_json::to_value(&cfg).unwrap();
                v["budget"] = serde_json::json!({"max_edges": edges, "time_limit_s": 5.0});
                let req: PlanRequest = serde_json::from_value(v).unwrap();
                check_contract(&req, &mut seen.borrow_mut())
            },
        )
        .unwrap();
    let seen = seen.into_inner();
    // The generator reaches every branch: planned, solved and refused problems.
    assert!(
        seen.planned >= 16 && seen.solved >= 4 && seen.refused >= 4,
        "planned {} solved {} refused {}",
        seen.planned,
        seen.solved,
        seen.refused
    );
}

#[test]
fn random_pusht_problems_keep_the_contract() {
    let strategy = (
        0u64..100,
        prop::sample::select(vec![Variant::Fixed, Variant::Random, Variant::Obstacles]),
        (-0.5f64..0.3, -0.4f64..0.3),
        (-0.5f64..0.3, -0.4f64..0.3, -7.0f64..7.0),
        prop::collection::vec((-0.4f64..0.2, -0.3f64..0.2, -0.01f64..0.08), 0..3),
        params(),
        0u64..800,
        any::<bool>(),
    );
    let seen = std::cell::RefCell::new(Seen::default());
    runner(48)
        .run(
            &strategy,
            |(id, variant, pusher, block, boxes, p, edges, use_start)| {
                let mut cfg = pusht::instance(variant, id);
                cfg.obstacles
                    .extend(boxes.into_iter().map(|(x, y, h)| Obstacle2::Box {
                        center: [x, y],
                        half: [h, h],
                        yaw: 0.3,
                    }));
                let mut v = p;
                v["domain"] = "pusht".into();
                v["pusht"] = serde_json::to_value(&cfg).unwrap();
                if use_start {
                    let s = PushTState {
                        pusher: [pusher.0, pusher.1],
                        block: Pose2::new(block.0, block.1, block.2),
                    };
                    v["start"] = serde_json::json!([
                        s.pusher[0],
                        s.pusher[1],
                        s.block.x,
                        s.block.y,
                        s.block.yaw
                    ]);
                }
                v["budget"] = serde_json::json!({"max_edges": edges, "time_limit_s": 5.0});
                let req: PlanRequest = serde_json::from_value(v).unwrap();
                check_contract(&req, &mut seen.borrow_mut())
            },
        )
        .unwrap();
    let seen = seen.into_inner();
    assert!(
        seen.planned >= 12 && seen.refused >= 4,
        "planned {} solved {} refused {}",
        seen.planned,
        seen.solved,
        seen.refused
    );
}

#[test]
fn random_panda_scenes_and_goals_keep_the_contract() {
    // Boxes, spheres and cylinders anywhere around the arm (some with a non-positive size),
    // a goal inside or beyond the reach, sometimes a start of our own (sometimes outside the
    // joint limits).
    let obstacle = (
        0usize..3,
        (-0.8f64..0.8, -0.8f64..0.8, -0.1f64..1.2),
        prop_oneof![9 => 0.02f64..0.3, 1 => -0.05f64..0.02],
        -3.0f64..3.0,
    );
    let strategy = (
        prop::collection::vec(obstacle, 0..5),
        prop_oneof![
            8 => (0.25f64..0.65, -0.4f64..0.4, 0.1f64..0.8),
            2 => (-1.5f64..1.5, -1.5f64..1.5, -0.5f64..1.5)
        ],
        prop::option::weighted(0.3, prop::collection::vec(-3.0f64..3.0, 7)),
        params(),
        0u64..1500,
        any::<bool>(),
    );
    let seen = std::cell::RefCell::new(Seen::default());
    runner(32)
        .run(
            &strategy,
            |(obstacles, goal, start, p, edges, field)| {
                let obstacles: Vec<serde_json::Value> = obstacles
                    .into_iter()
                    .map(|(kind, xyz, size, yaw)| match kind {
                        0 => serde_json::json!({"type": "box", "size": [size, size * 0.5, size],
                                                "xyz": [xyz.0, xyz.1, xyz.2], "rpy": [0.0, 0.0, yaw]}),
                        1 => serde_json::json!({"type": "sphere", "radius": size,
                                                "xyz": [xyz.0, xyz.1, xyz.2]}),
                        _ => serde_json::json!({"type": "cylinder", "radius": size * 0.5,
                                                "height": size * 2.0, "xyz": [xyz.0, xyz.1, xyz.2],
                                                "rpy": [yaw, 0.0, 0.0]}),
                    })
                    .collect();
                let mut v = p;
                // One search thread (or the refused 0): the counts below do not depend on the
                // machine's speed.
                let threads = v["params"]["threads"].as_u64().unwrap().min(1);
                v["params"]["threads"] = threads.into();
                v["domain"] = "panda-shelf".into();
                v["scene"] = serde_json::json!({ "obstacles": obstacles });
                v["goal"] = serde_json::json!([goal.0, goal.1, goal.2]);
                v["hand_critic"] = if field { "field" } else { "euclidean" }.into();
                if let Some(q) = start {
                    v["start"] = serde_json::json!(q);
                }
                v["budget"] = serde_json::json!({"max_edges": edges, "time_limit_s": 5.0});
                let req: PlanRequest = serde_json::from_value(v).unwrap();
                check_contract(&req, &mut seen.borrow_mut())
            },
        )
        .unwrap();
    let seen = seen.into_inner();
    assert!(
        seen.planned >= 8 && seen.solved >= 2 && seen.refused >= 4,
        "planned {} solved {} refused {}",
        seen.planned,
        seen.solved,
        seen.refused
    );
}

/// Random byte flips (1 to 8 bytes, biased to the first `hot` bytes, where a format's
/// header lives), truncations, and for safetensors an oversize header length.
fn mutants(valid: &[u8], hot: usize, n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for i in 0..n {
        let mut b = valid.to_vec();
        match i % 3 {
            0 | 1 => {
                for _ in 0..rng.random_range(1..=8) {
                    let at = if rng.random_bool(0.7) {
                        rng.random_range(0..hot.min(b.len()))
                    } else {
                        rng.random_range(0..b.len())
                    };
                    b[at] ^= 1 << rng.random_range(0..8);
                }
            }
            _ => b.truncate(rng.random_range(0..b.len())),
        }
        out.push(b);
    }
    out
}

#[test]
fn mutated_weight_files_never_panic() {
    let valid = std::fs::read(crate::common::root("weights/pusht.safetensors")).unwrap();
    let card = ModelCard::load(&crate::common::root("weights/pusht.json")).unwrap();
    let dev = Default::default();
    let header = 8 + u64::from_le_bytes(valid[..8].try_into().unwrap()) as usize;
    let mut cases = mutants(&valid, header, 150, 1);
    // Oversize header lengths: the whole address space, past the file, just past the file.
    for n in [u64::MAX, 1 << 40, valid.len() as u64 - 7] {
        let mut b = valid.clone();
        b[..8].copy_from_slice(&n.to_le_bytes());
        cases.push(b);
    }
    let mut errors = 0;
    for (i, b) in cases.iter().enumerate() {
        let r = catch_unwind(AssertUnwindSafe(|| {
            weights::load_from_bytes(b, Layout::Pachs, Some(&card), &dev)
        }));
        match r {
            Err(_) => panic!("mutant {i} panicked the loader"),
            Ok(Err(e)) => {
                errors += 1;
                assert!(!e.to_string().is_empty());
            }
            Ok(Ok(_)) => {} // a flip inside tensor data is a different, valid model
        }
    }
    // Every truncation and every oversize header is an error.
    assert!(errors >= 50 + 3, "only {errors} errors");
}

#[test]
fn mutated_json_inputs_never_panic() {
    let card = std::fs::read(crate::common::root("weights/pusht.json")).unwrap();
    let request = br#"{"domain": "pusht", "instance": 3, "variant": "random", "algorithm": "pachs",
        "params": {"threads": 1, "k": 4}, "budget": {"max_edges": 300, "time_limit_s": 2}}"#
        .to_vec();
    let scene =
        serde_json::to_vec(&pachs::domain::panda::shelf::ShelfConfig::default().scene()).unwrap();
    let train = std::fs::read(crate::common::root("configs/pusht.json")).unwrap();
    let p = hand_planner();
    for (what, valid) in [
        ("card", &card),
        ("request", &request),
        ("scene", &scene),
        ("train", &train),
    ] {
        for (i, b) in mutants(valid, valid.len(), 120, 7).iter().enumerate() {
            let text = String::from_utf8_lossy(b);
            let r = catch_unwind(AssertUnwindSafe(|| match what {
                "card" => {
                    let _ = serde_json::from_str::<ModelCard>(&text).map(|c| c.check());
                }
                "request" => {
                    if let Ok(req) = serde_json::from_str::<PlanRequest>(&text) {
                        let _ = p.plan(&req, None);
                    }
                }
                "scene" => {
                    if let Ok(s) = pachs::domain::panda::scene::Scene::from_json(&text) {
                        let _ = pachs::domain::panda::collision::CollisionChecker::new(&s);
                    }
                }
                _ => {
                    let _ =
                        serde_json::from_str::<pachs::train::TrainConfig>(&text).map(|c| c.check());
                }
            }));
            assert!(r.is_ok(), "{what} mutant {i} panicked: {text}");
        }
    }
}

#[test]
fn many_threads_on_one_planner_agree_with_lone_runs_and_replay() {
    let planner = Planner::new(PlannerConfig {
        max_concurrent: 16,
        ..PlannerConfig::default()
    })
    .unwrap();
    let r = reliability::stress(&planner, 16, 4, Duration::from_secs(600), &|| {}).unwrap();
    assert!(!r.watchdog_fired);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.answered, 64);
    // Without a model a search is exactly repeatable under any load; with one, a tie may
    // flip with the batch a state was answered in (the stress bench reports how often).
    assert!(
        !r.differing_by_domain.contains_key("toy"),
        "{:?}",
        r.differing_by_domain
    );
    assert!(
        r.differing_from_lone <= 64 / 4,
        "{:?}",
        r.differing_by_domain
    );
    let solved = r.by_outcome.get("solved").copied().unwrap_or(0);
    assert!(solved > 0, "{:?}", r.by_outcome);
    assert_eq!(r.replayed, solved);
}

#[test]
fn with_batch_invariant_answers_every_request_repeats_its_lone_run_under_load() {
    let planner = Planner::new(PlannerConfig {
        max_concurrent: 16,
        batch_invariant: true,
        ..PlannerConfig::default()
    })
    .unwrap();
    let r = reliability::stress(&planner, 16, 6, Duration::from_secs(600), &|| {}).unwrap();
    assert!(!r.watchdog_fired && r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.answered, 96);
    // PushT and Panda requests use the shared model dispatchers, and batches did form.
    assert_eq!(r.differing_from_lone, 0, "{:?}", r.differing_by_domain);
    let batching = planner
        .dispatcher("pusht")
        .expect("the PushT model")
        .stats();
    assert!(batching.mean_batch() > 1.0, "{batching:?}");
    let solved = r.by_outcome.get("solved").copied().unwrap_or(0);
    assert_eq!(r.replayed, solved);
}

#[test]
fn batch_invariant_proposals_do_not_depend_on_the_rest_of_the_batch() {
    use pachs::policy::backend::BackendChoice;
    use pachs::policy::network::NetworkProposer;
    use pachs::policy::weights::Layout;
    use pachs::policy::{ProposeRequest, Proposer};
    let path = std::path::Path::new(crate::common::ROOT).join("weights/pusht.safetensors");
    let mut p = NetworkProposer::load(&path, Layout::Pachs, BackendChoice::Cpu)
        .unwrap()
        .with_batch_invariant(true);
    let (od, k) = (14, 16);
    let batch = 37;
    let obs: Vec<f32> = (0..batch * od)
        .map(|i| -0.1 + 0.03 * (i as f32 * 0.9).sin())
        .collect();
    let seeds: Vec<u64> = (0..batch as u64).collect();
    let all = p
        .propose(&ProposeRequest {
            observations: &obs,
            batch,
            k,
            include_mean: true,
            seeds: &seeds,
        })
        .unwrap();
    for i in [0usize, 17, 36] {
        let one = p
            .propose(&ProposeRequest {
                observations: &obs[i * od..(i + 1) * od],
                batch: 1,
                k,
                include_mean: true,
                seeds: &seeds[i..i + 1],
            })
            .unwrap();
        assert_eq!(one.q, all.q[i * k..(i + 1) * k].to_vec(), "observation {i}");
        assert_eq!(
            one.actions,
            all.actions[i * k * 2..(i + 1) * k * 2].to_vec()
        );
    }
}

#[test]
fn a_served_plan_that_was_tampered_with_fails_verification() {
    let p = hand_planner();
    let req: PlanRequest =
        serde_json::from_str(r#"{"domain": "toy", "budget": {"max_edges": 20000}}"#).unwrap();
    let v = p.plan(&req, None).unwrap();
    assert_eq!(v["status"], "solved");
    p.verify(&req, &v).unwrap();
    let mut bad = v.clone();
    bad["plan"]["actions"][0][0] = serde_json::json!(0.123);
    assert!(p.verify(&req, &bad).is_err());
    let mut bad = v.clone();
    bad["plan"]["states"][0] = serde_json::json!([2.0, 2.0]);
    assert!(p.verify(&req, &bad).is_err());
    let mut bad = v.clone();
    bad["plan"]["costs"] = serde_json::json!([]);
    assert!(p.verify(&req, &bad).is_err());
    // A first state a millimetre off the start, inside the start's lattice cell (0.2 on the
    // toy), is not the start: the replay would run from somewhere else.
    let mut bad = v;
    let x = bad["plan"]["states"][0][0].as_f64().unwrap();
    bad["plan"]["states"][0][0] = serde_json::json!(x + 1e-3);
    let e = p.verify(&req, &bad).unwrap_err();
    assert!(
        e.to_string()
            .contains("does not start at the request's start"),
        "{e}"
    );
}

#[test]
fn the_gpu_backend_where_none_exists_is_a_model_error() {
    // wgpu without the feature compiled in, or without an adapter, is a typed error at
    // construction, never a panic (with lavapipe present and the feature on, it works).
    let r = Planner::new(PlannerConfig {
        backend: pachs::policy::backend::BackendChoice::Wgpu,
        ..PlannerConfig::default()
    });
    match r {
        Ok(p) => assert!(
            cfg!(feature = "wgpu") && !p.model_domains().is_empty(),
            "{:?}",
            p.model_domains()
        ),
        Err(e) => assert!(matches!(e, PlannerError::Model(_)), "{e}"),
    }
}

#[test]
fn overshoot_requests_are_interrupted_by_their_limit() {
    // The bench's problems do hit their limit (the bench measures something real).
    let p = hand_planner();
    let r = reliability::overshoot(p, "toy", 3, 0.05, 2, &|| {}).unwrap();
    assert_eq!(r.timed_out, 3, "{r:?}");
    assert!(r.overshoot_p50_ms.is_finite());
    // An unknown domain is a typed error, not a panic.
    let e = reliability::overshoot(p, "mars", 1, 0.05, 1, &|| {}).unwrap_err();
    assert!(matches!(e, PlannerError::BadRequest(_)), "{e}");
    assert!(e.to_string().contains("unknown domain `mars`"), "{e}");
}
