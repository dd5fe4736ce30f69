//! The long-lived Planner: concurrent requests share one dispatcher per model, one-thread runs
//! repeat a lone run, every solved plan replays, bad requests are typed errors.

use pachs::domain::pusht::{instance, PushTDomain, PushTState, Variant};
use pachs::domain::Domain;
use pachs::planner::{PlanRequest, Planner, PlannerConfig, PlannerError};
use pachs::search::{verify_plan, Cancel, Plan};
use std::sync::Arc;

fn request(json: &str) -> PlanRequest {
    serde_json::from_str(json).expect("request parses")
}

/// A planner with no models: every request uses the domain's hand-made proposer.
fn hand_planner() -> Planner {
    Planner::new(PlannerConfig {
        weights: Default::default(),
        ..PlannerConfig::default()
    })
    .unwrap()
}

fn replay_pusht(v: &serde_json::Value, id: u64) {
    let d = PushTDomain::new(instance(Variant::Fixed, id)).unwrap();
    let states: Vec<PushTState> = v["plan"]["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let s: Vec<f64> = serde_json::from_value(s.clone()).unwrap();
            PushTState {
                pusher: [s[0], s[1]],
                block: pachs::domain::pusht::geometry::Pose2::new(s[2], s[3], s[4]),
            }
        })
        .collect();
    let plan = Plan {
        states,
        actions: serde_json::from_value(v["plan"]["actions"].clone()).unwrap(),
        costs: serde_json::from_value(v["plan"]["costs"].clone()).unwrap(),
    };
    verify_plan(&d, &plan).expect("a solved plan replays");
}

#[test]
fn concurrent_requests_share_the_dispatcher_and_replay() {
    let planner = Arc::new(Planner::new(PlannerConfig::default()).unwrap());
    assert!(planner.model_domains().contains(&"pusht".to_string()));
    let lone = planner
        .plan(
            &request(
                r#"{"domain": "pusht", "instance": 1, "params": {"threads": 1, "seed": 4},
                         "budget": {"max_edges": 5000}}"#,
            ),
            None,
        )
        .unwrap();
    let before = planner.dispatcher("pusht").unwrap().stats();
    let handles: Vec<_> = (0..8)
        .map(|t| {
            let p = planner.clone();
            std::thread::spawn(move || {
                (0..3)
                    .map(|k| {
                        let id = (t * 3 + k) % 5;
                        let r = request(&format!(
                            r#"{{"domain": "pusht", "instance": {id}, "params": {{"threads": 1, "seed": 4}},
                                 "budget": {{"max_edges": 5000}}}}"#
                        ));
                        (id, p.plan(&r, None).unwrap())
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let mut solved = 0;
    for h in handles {
        for (id, v) in h.join().unwrap() {
            if v["solved"].as_bool().unwrap() {
                solved += 1;
                replay_pusht(&v, id as u64);
            }
            // One thread and a seed: the same answer as a lone run, whatever ran beside it.
            if id == 1 {
                assert_eq!(v["plan"]["actions"], lone["plan"]["actions"]);
                assert_eq!(v["edges_evaluated"], lone["edges_evaluated"]);
            }
        }
    }
    assert!(solved > 0);
    let used = planner.dispatcher("pusht").unwrap().stats().since(&before);
    assert!(
        used.mean_batch() > 1.0,
        "concurrent searches fill each other's batches: {}",
        used.mean_batch()
    );
    assert_eq!(planner.in_flight(), 0);
}

#[test]
fn bad_requests_are_typed_errors() {
    let planner = Planner::new(PlannerConfig {
        max_time_limit: std::time::Duration::from_secs(5),
        ..PlannerConfig::default()
    })
    .unwrap();
    assert!(serde_json::from_str::<PlanRequest>(r#"{"domain": "toy", "budgett": {}}"#).is_err());
    assert!(
        serde_json::from_str::<PlanRequest>(r#"{"domain": "toy", "algorithm": "astar"}"#).is_err()
    );
    // The problem is typed by its domain: a field of another domain's problem, an unknown
    // domain or a bad variant is refused when the request is read, naming it.
    for (json, needle) in [
        (r#"{"domain": "mars"}"#, "unknown domain `mars`"),
        (r#"{"instance": 3}"#, "missing field `domain`"),
        (
            r#"{"domain": "toy", "goal": [0.5, 0.0, 0.5]}"#,
            "`goal` applies to panda-shelf requests, not toy",
        ),
        (
            r#"{"domain": "toy", "scene": {"obstacles": []}}"#,
            "`scene` applies to panda-shelf requests, not toy",
        ),
        (
            r#"{"domain": "panda-shelf", "instance_seed": 3}"#,
            "`instance_seed` applies to pusht requests, not panda-shelf",
        ),
        (
            r#"{"domain": "pusht", "hand_critic": "field"}"#,
            "`hand_critic` applies to toy and panda-shelf requests, not pusht",
        ),
        (
            r#"{"domain": "toy", "instance": 3}"#,
            "`instance` applies to panda-shelf and pusht requests, not toy",
        ),
        (
            r#"{"domain": "pusht", "variant": "sideways"}"#,
            "unknown variant `sideways`",
        ),
        (r#"{"domain": "toy", "wings": 2}"#, "unknown field `wings`"),
    ] {
        let e = serde_json::from_str::<PlanRequest>(json).unwrap_err();
        assert!(
            e.to_string().contains(needle),
            "{json}: `{e}` lacks `{needle}`"
        );
    }
    let cases = [
        (r#"{"domain": "toy", "params": {"kk": 3}}"#, "unknown field"),
        (
            r#"{"domain": "toy", "params": {"threads": "two"}}"#,
            "params",
        ),
        (r#"{"domain": "toy", "params": 3}"#, "object"),
        (
            r#"{"domain": "toy", "budget": {"time_limit_s": 60}}"#,
            "exceeds",
        ),
        (
            r#"{"domain": "toy", "budget": {"time_limit_s": -1}}"#,
            "time_limit_s",
        ),
        (r#"{"domain": "toy", "start": [1, 2, 3]}"#, "2 values"),
        (
            r#"{"domain": "pusht", "instance": 2, "instance_seed": 3}"#,
            "not both",
        ),
        (
            r#"{"domain": "pusht", "instance_seed": 18446744073709551615}"#,
            "instance_seed must be below",
        ),
        (r#"{"domain": "panda-shelf", "start": [0, 0]}"#, "7 joint"),
        (r#"{"domain": "toy", "proposer": "model"}"#, "no model"),
    ];
    for (json, needle) in cases {
        let e = planner.plan(&request(json), None).unwrap_err();
        // Fields that clash are a `Field` error, everything else a `BadRequest`.
        let clash = needle.contains("applies") || needle.contains("not both");
        assert!(
            if clash {
                matches!(e, PlannerError::Field(_))
            } else {
                matches!(e, PlannerError::BadRequest(_))
            },
            "{json}: {e:?}"
        );
        assert!(
            e.to_string().contains(needle),
            "{json}: `{e}` lacks `{needle}`"
        );
    }
    // A request with its own PushT config names its problem: the fields that would pick
    // another are refused, not ignored.
    let cfg = serde_json::to_value(instance(Variant::Fixed, 0)).unwrap();
    for (field, value) in [
        ("instance", serde_json::json!(1)),
        ("instance_seed", serde_json::json!(2)),
        ("variant", serde_json::json!("random")),
    ] {
        let mut r = serde_json::json!({"domain": "pusht", "pusht": cfg.clone()});
        r[field] = value;
        let req: PlanRequest = serde_json::from_value(r).unwrap();
        let e = planner.plan(&req, None).unwrap_err();
        // Refused as a field error naming the config and the field beside it, before any
        // domain is built (`check_fields` finds it on the request alone).
        match &e {
            PlannerError::Field(f) => {
                assert!(
                    f.fields().contains(&"pusht") && f.fields().contains(&field),
                    "{f:?}"
                );
                assert_eq!(req.check_fields().as_ref(), Err(f));
            }
            other => panic!("{field}: {other}"),
        }
        assert!(
            e.to_string().contains("names the whole problem"),
            "{field}: {e}"
        );
    }
    // A start in collision (the pusher inside an obstacle-free block) is a domain error.
    let e = planner
        .plan(
            &request(r#"{"domain": "pusht", "start": [-0.156, 0.0, -0.156, 0.0, 0.0]}"#),
            None,
        )
        .unwrap_err();
    assert!(matches!(e, PlannerError::Domain(_)), "{e}");
    // A start outside the joint limits.
    let e = planner
        .plan(
            &request(r#"{"domain": "panda-shelf", "start": [9, 0, 0, -1, 0, 1, 0]}"#),
            None,
        )
        .unwrap_err();
    assert!(matches!(e, PlannerError::Domain(_)), "{e}");
    // Cancelled before it starts: returns at once, cancelled.
    let c = Cancel::new();
    c.cancel();
    let v = planner
        .plan(
            &request(r#"{"domain": "pusht", "budget": {"time_limit_s": 5}}"#),
            Some(c),
        )
        .unwrap();
    assert_eq!(v["status"], "cancelled");
    assert!(Planner::new(PlannerConfig {
        max_concurrent: 0,
        ..PlannerConfig::default()
    })
    .is_err());
}

#[test]
fn a_full_planner_refuses_with_busy() {
    let planner = Arc::new(
        Planner::new(PlannerConfig {
            max_concurrent: 1,
            ..PlannerConfig::default()
        })
        .unwrap(),
    );
    let cancel = Cancel::new();
    let p = planner.clone();
    let c = cancel.clone();
    // Rollouts restart until the budget ends on a goal that cannot be reached: the request
    // runs until it is cancelled.
    let enclosed = serde_json::to_string(&pachs::domain::toy::ToyConfig::enclosed_goal()).unwrap();
    let long = std::thread::spawn(move || {
        p.plan(
            &request(&format!(
                r#"{{"domain": "toy", "toy": {enclosed}, "algorithm": "parallel-rollout",
                     "budget": {{"time_limit_s": 30}}, "params": {{"threads": 1}}}}"#
            )),
            Some(c),
        )
    });
    let t0 = std::time::Instant::now();
    while planner.in_flight() == 0 {
        assert!(
            t0.elapsed().as_secs() < 60,
            "the long request never started"
        );
        std::thread::yield_now();
    }
    let e = planner
        .plan(
            &request(r#"{"domain": "toy", "budget": {"max_edges": 10}}"#),
            None,
        )
        .unwrap_err();
    assert!(matches!(e, PlannerError::Busy(1)), "{e}");
    cancel.cancel();
    let v = long.join().unwrap().unwrap();
    assert_eq!(v["status"], "cancelled");
    assert!(v["planning_time_s"].as_f64().unwrap() < 20.0);
    assert_eq!(planner.in_flight(), 0);
    // Free again.
    planner
        .plan(
            &request(r#"{"domain": "toy", "budget": {"max_edges": 10}}"#),
            None,
        )
        .unwrap();
    let d = PushTDomain::new(instance(Variant::Fixed, 0)).unwrap();
    assert!(d.check_start(&d.start()).is_ok());
}

/// The request fields `pachs plan` needs beyond a test instance: a Panda scene and goal, a fresh
/// PushT instance, the hand-made proposer's critic, and per-model options of the planner.
#[test]
fn scene_goal_fresh_instances_critics_and_model_options() {
    use pachs::domain::panda::scene::Scene;
    use pachs::planner::{panda_problem, ModelOptions, FRESH_PUSHT};
    let planner = hand_planner();
    // Panda: an empty scene and a goal of our own; the plan ends at that goal and replays.
    let goal = [0.45, 0.2, 0.45];
    let req = request(
        r#"{"domain": "panda-shelf", "scene": {"obstacles": []}, "goal": [0.45, 0.2, 0.45],
            "params": {"threads": 1}, "budget": {"max_edges": 20000}}"#,
    );
    let v = planner.plan(&req, None).unwrap();
    assert_eq!(v["solved"], true, "{v}");
    assert_eq!(
        v["goal"]["target"],
        serde_json::json!(goal),
        "{}",
        v["goal"]
    );
    planner.verify(&req, &v).unwrap();
    // The same plan is not a plan of the shelf instance 0 (other goal): verify says so.
    let shelf = request(r#"{"domain": "panda-shelf"}"#);
    assert!(planner.verify(&shelf, &v).is_err());
    // The scene and goal build the same problem as the library's `panda_problem`.
    let d = panda_problem(
        0,
        Some(Scene::from_json(r#"{"obstacles": []}"#).unwrap()),
        Some(goal),
    )
    .unwrap();
    assert_eq!(v["start"], serde_json::json!(d.state_to_vec(&d.start())));
    // A goal out of reach is the domain's error; a scene box with a negative size is too.
    let e = planner
        .plan(
            &request(r#"{"domain": "panda-shelf", "goal": [3.0, 0.0, 0.5]}"#),
            None,
        )
        .unwrap_err();
    assert!(
        matches!(e, PlannerError::Domain(_)) && e.to_string().contains("reach"),
        "{e}"
    );
    let e = planner
        .plan(
            &request(
                r#"{"domain": "panda-shelf", "scene": {"obstacles": [
                    {"type": "box", "size": [-1, 0.1, 0.1], "xyz": [0.5, 0.5, 0.5]}]}}"#,
            ),
            None,
        )
        .unwrap_err();
    assert!(matches!(e, PlannerError::Domain(_)), "{e}");
    // Instances past the test set are drawn the same way (any index).
    let v = planner
        .plan(
            &request(
                r#"{"domain": "panda-shelf", "instance": 150, "budget": {"max_edges": 20000}}"#,
            ),
            None,
        )
        .unwrap();
    let d150 = panda_problem(150, None, None).unwrap();
    assert_eq!(v["goal"], serde_json::json!(d150.goal()));
    // PushT: a fresh instance is instance FRESH_PUSHT + seed of its variant, not a test id.
    let v = planner
        .plan(
            &request(r#"{"domain": "pusht", "variant": "random", "instance_seed": 7, "budget": {"max_edges": 10}}"#),
            None,
        )
        .unwrap();
    let fresh = PushTDomain::new(instance(Variant::Random, FRESH_PUSHT + 7)).unwrap();
    let test7 = PushTDomain::new(instance(Variant::Random, 7)).unwrap();
    assert_eq!(
        v["start"],
        serde_json::json!(fresh.state_to_vec(&fresh.start()))
    );
    assert_ne!(
        v["start"],
        serde_json::json!(test7.state_to_vec(&test7.start()))
    );
    // Toy: the field critic is the hand-made proposer with the distance field; on the U-trap it
    // needs far fewer expansions than the obstacle-blind default.
    let trap = serde_json::to_string(&pachs::domain::toy::ToyConfig::u_trap()).unwrap();
    let run = |critic: &str| {
        let v = planner
            .plan(
                &request(&format!(
                    r#"{{"domain": "toy", "toy": {trap}, {critic} "params": {{"threads": 1}},
                         "budget": {{"max_edges": 200000}}}}"#
                )),
                None,
            )
            .unwrap();
        assert_eq!(v["solved"], true);
        v["expansions"].as_u64().unwrap()
    };
    let (blind, field) = (run(""), run(r#""hand_critic": "field","#));
    assert!(
        field < blind,
        "field {field} vs euclidean {blind} expansions"
    );
    // Model options: the proposal spread of the loaded model is the planner's, not the card's.
    let with_scale = |s: f32| {
        let mut cfg = PlannerConfig::default();
        cfg.weights.retain(|d, _| d == "pusht");
        cfg.model_options.insert(
            "pusht".into(),
            ModelOptions {
                std_scale: Some(s),
                ..ModelOptions::default()
            },
        );
        let p = Planner::new(cfg).unwrap();
        p.plan(
            &request(
                r#"{"domain": "pusht", "instance": 3, "params": {"threads": 1, "seed": 2},
                        "budget": {"max_edges": 300}}"#,
            ),
            None,
        )
        .unwrap()["plan"]["actions"]
            .clone()
    };
    assert_eq!(with_scale(1.0), with_scale(1.0));
    assert_ne!(with_scale(1.0), with_scale(6.0));
    // A refused option is a model error at build time.
    let mut cfg = PlannerConfig::default();
    cfg.model_options.insert(
        "pusht".into(),
        ModelOptions {
            std_scale: Some(-1.0),
            ..ModelOptions::default()
        },
    );
    assert!(matches!(Planner::new(cfg), Err(PlannerError::Model(_))));
}

/// `check_fields` finds the fields that do not go together on the request alone, and names
/// them so a front end can say them in its own words.
#[test]
fn check_fields_names_the_fields_that_clash() {
    use pachs::planner::FieldError;
    let req = |json: &str| -> PlanRequest { serde_json::from_str(json).unwrap() };
    let cfg = serde_json::to_string(&instance(Variant::Fixed, 0)).unwrap();
    // A field of another domain cannot be held by a typed problem: the registry names it.
    assert_eq!(
        pachs::problem::check_owner(pachs::domain::DomainKind::Toy, "variant"),
        Err(FieldError::OtherDomain {
            field: "variant",
            domains: vec![pachs::domain::DomainKind::Pusht],
            domain: pachs::domain::DomainKind::Toy,
        })
    );
    assert_eq!(
        pachs::problem::check_owner(pachs::domain::DomainKind::Pusht, "variant"),
        Ok(())
    );
    let cases: Vec<(String, FieldError)> = vec![
        (
            r#"{"domain": "pusht", "instance": 1, "instance_seed": 2}"#.into(),
            FieldError::Exclusive("instance", "instance_seed"),
        ),
        (
            format!(r#"{{"domain": "pusht", "pusht": {cfg}, "instance_seed": 2}}"#),
            FieldError::ProblemGiven {
                config: "pusht",
                beside: &["instance", "instance_seed", "variant"],
            },
        ),
    ];
    for (json, want) in cases {
        assert_eq!(req(&json).check_fields(), Err(want), "{json}");
    }
    // Requests whose fields go together pass (the domain's own checks come later).
    for json in [
        r#"{"domain": "pusht", "instance_seed": 2, "variant": "random"}"#.to_string(),
        r#"{"domain": "panda-shelf", "instance": 3, "goal": [0.5, 0.0, 0.5]}"#.to_string(),
        format!(r#"{{"domain": "pusht", "pusht": {cfg}}}"#),
    ] {
        assert_eq!(req(&json).check_fields(), Ok(()), "{json}");
    }
    // In other words: every field through the namer, the list joined.
    let e = FieldError::ProblemGiven {
        config: "pusht",
        beside: &["instance", "instance_seed", "variant"],
    };
    assert_eq!(
        e.describe(|f| f.to_uppercase()),
        "PUSHT names the whole problem: give it without INSTANCE, INSTANCE_SEED or VARIANT"
    );
    assert_eq!(
        e.to_string(),
        "`pusht` names the whole problem: give it without `instance`, `instance_seed` or `variant`"
    );
    assert_eq!(
        e.fields(),
        vec!["pusht", "instance", "instance_seed", "variant"]
    );
}

/// A request's wall-clock limit covers its setup: a Panda test instance's first use builds it
/// (a reachability search and a voxel heuristic, milliseconds), and a limit shorter than that
/// leaves the search nothing (timed out before its first edge). Once built (or after
/// `prepare`) the same limit is the search's.
#[test]
fn the_time_limit_covers_the_problem_setup() {
    let planner = hand_planner();
    let req = |id: u64, limit_s: f64| {
        request(&format!(
            r#"{{"domain": "panda-shelf", "instance": {id}, "proposer": "hand",
                 "params": {{"threads": 1}}, "budget": {{"time_limit_s": {limit_s}}}}}"#
        ))
    };
    // First use, 1 ms: the build spends it all.
    let v = planner.plan(&req(11, 0.001), None).unwrap();
    assert_eq!(v["status"], "timed_out", "{v}");
    assert_eq!(v["edges_evaluated"], 0, "{v}");
    // The instance is built now: 200 ms are the search's (edges evaluated, or solved).
    let v = planner.plan(&req(11, 0.2), None).unwrap();
    assert!(v["edges_evaluated"].as_u64().unwrap() > 0, "{v}");
    // `prepare` builds every other test instance (11 is kept), once: a first request on
    // another one gets its time too, even a limit shorter than a build (about 30 ms).
    assert_eq!(planner.prepare("panda-shelf").unwrap(), 99);
    assert_eq!(planner.prepare("panda-shelf").unwrap(), 0);
    assert_eq!(planner.prepare("pusht").unwrap(), 0);
    let v = planner.plan(&req(12, 0.005), None).unwrap();
    assert!(v["edges_evaluated"].as_u64().unwrap() > 0, "{v}");
    assert!(matches!(
        planner.prepare("mars"),
        Err(PlannerError::BadRequest(_))
    ));
}

/// `success: "maniskill"` on a PushT request makes the goal test ManiSkill's raster: a block 3
/// mm off its goal towards the stem covers 0.966 of the goal exactly (solved at the start) but
/// 0.896 by the raster, so the same request with the raster rule has to push. The field is
/// refused on another domain.
#[test]
fn a_pusht_request_takes_maniskills_success_rule() {
    use pachs::domain::pusht::geometry::{maniskill_intersection, overlap, Pose2};
    use pachs::domain::pusht::FIXED_GOAL;
    let p = hand_planner();
    let g = FIXED_GOAL;
    let b = Pose2::new(g.x - g.yaw.sin() * 0.003, g.y + g.yaw.cos() * 0.003, g.yaw);
    assert!(overlap(&b, &g) > 0.95 && maniskill_intersection(&b, &g) < 0.9);
    let body = |rule: &str| {
        format!(
            r#"{{"domain": "pusht", "instance": 0, "success": "{rule}",
                "start": [0.1, 0.25, {}, {}, {}], "budget": {{"max_edges": 3000}},
                "params": {{"threads": 1}}}}"#,
            b.x, b.y, b.yaw
        )
    };
    let exact = p.plan(&request(&body("exact")), None).unwrap();
    assert_eq!(
        (exact["solved"].clone(), exact["steps"].clone()),
        (true.into(), 0.into())
    );
    let raster = p.plan(&request(&body("maniskill")), None).unwrap();
    assert!(
        raster["steps"].as_u64().unwrap() > 0,
        "{}",
        raster["status"]
    );
    let last: Vec<f64> = serde_json::from_value(
        raster["plan"]["states"]
            .as_array()
            .unwrap()
            .last()
            .unwrap()
            .clone(),
    )
    .unwrap();
    let end = Pose2::new(last[2], last[3], last[4]);
    assert_eq!(
        raster["solved"] == true,
        maniskill_intersection(&end, &g) >= 0.9,
        "{end:?}"
    );
    // The rule belongs to PushT problems: a toy request with one is refused when it is read.
    let e = serde_json::from_str::<PlanRequest>(r#"{"domain": "toy", "success": "maniskill"}"#)
        .unwrap_err();
    assert!(
        e.to_string()
            .contains("`success` applies to pusht requests, not toy"),
        "{e}"
    );
    assert!(
        serde_json::from_str::<PlanRequest>(r#"{"domain": "pusht", "success": "pixels"}"#).is_err()
    );
}

/// A request's JSON is one flat object (the problem's `"domain"` tag and its fields beside
/// the request's own), as clients of the service send it; it reads back to the same request.
#[test]
fn a_request_round_trips_through_its_flat_json() {
    use pachs::problem::{PandaProblem, Problem, PushTProblem};
    let mut req = PlanRequest::new(PushTProblem::fresh(Variant::Random, 7));
    req.params = Some(serde_json::json!({"threads": 1}));
    req.budget.max_edges = Some(100);
    let v = serde_json::to_value(&req).unwrap();
    assert_eq!(v["domain"], "pusht", "{v}");
    assert_eq!(v["instance_seed"], 7, "{v}");
    assert_eq!(v["variant"], "random", "{v}");
    assert_eq!(v["budget"]["max_edges"], 100, "{v}");
    assert!(v.get("problem").is_none(), "{v}");
    let back: PlanRequest = serde_json::from_value(v).unwrap();
    assert_eq!(back, req);
    let panda = PlanRequest::new(PandaProblem::test(4));
    let v = serde_json::to_value(&panda).unwrap();
    assert_eq!(v["domain"], "panda-shelf", "{v}");
    assert_eq!(
        serde_json::from_value::<PlanRequest>(v).unwrap().problem,
        Problem::PandaShelf(PandaProblem::test(4))
    );
}
