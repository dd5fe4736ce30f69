//! The Panda-Shelf domain: kinematics, collision model, scenes, instances, planning.

use glam::DVec3;
use pachs::domain::panda::collision::{CollisionChecker, Contact};
use pachs::domain::panda::kinematics::{
    clamp_to_limits, forward, ik_position, position_jacobian, tcp_position, within_limits, NEUTRAL,
    Q_MAX, Q_MIN,
};
use pachs::domain::panda::proposer::PandaHandProposer;
use pachs::domain::panda::scene::{Obstacle, Scene, SceneError};
use pachs::domain::panda::shelf::{test_set, ShelfConfig};
use pachs::domain::panda::{PandaConfig, PandaDomain};
use pachs::domain::{Domain, DomainError, MotionPrimitives};
use pachs::policy::Locked;
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use pachs::search::{verify_plan, Budget};
use rand::{Rng, SeedableRng};

#[test]
fn fk_at_zero_puts_the_flange_at_the_published_position() {
    let f = forward(&[0.0; 7]);
    let p = f.flange.translation;
    assert!((p - DVec3::new(0.088, 0.0, 0.926)).length() < 1e-9, "{p}");
    // The flange points down at q = 0; the TCP is 0.1034 m further down.
    let t = f.tcp.translation;
    assert!(
        (t - DVec3::new(0.088, 0.0, 0.926 - 0.1034)).length() < 1e-9,
        "{t}"
    );
    // Joint 1 frame at the shoulder height.
    assert!((f.links[1].translation - DVec3::new(0.0, 0.0, 0.333)).length() < 1e-12);
    // Turning joint 1 by 90 degrees swings the flange onto the y axis.
    let p = forward(&[std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        .flange
        .translation;
    assert!((p - DVec3::new(0.0, 0.088, 0.926)).length() < 1e-9, "{p}");
}

#[test]
fn the_jacobian_matches_finite_differences_and_ik_converges() {
    let q = clamp_to_limits(&NEUTRAL);
    let j = position_jacobian(&q);
    for i in 0..7 {
        let mut a = q;
        let mut b = q;
        a[i] -= 1e-6;
        b[i] += 1e-6;
        let fd = (tcp_position(&b) - tcp_position(&a)) / 2e-6;
        assert!((fd - j[i]).length() < 1e-6, "joint {i}: {fd} vs {}", j[i]);
    }
    let target = DVec3::new(0.5, 0.2, 0.4);
    let (sol, err) = ik_position(target, &q, 300);
    assert!(err < 1e-4, "{err}");
    assert!(within_limits(&sol));
}

#[test]
fn joint_limits_are_enforced() {
    let d = PandaDomain::new(
        Scene::default(),
        clamp_to_limits(&NEUTRAL),
        [0.4, 0.0, 0.4],
        PandaConfig::default(),
    )
    .unwrap();
    // Joint 4's upper limit is -0.0698: pushing past it is an invalid edge.
    let mut q = clamp_to_limits(&NEUTRAL);
    q[3] = Q_MAX[3] - 0.01;
    let mut a = vec![0.0f32; 7];
    a[3] = 1.0;
    assert!(!d.evaluate(&q, &a).valid);
    a[3] = -1.0;
    assert!(d.evaluate(&q, &a).valid);
    // A start outside the limits is refused.
    let mut bad = clamp_to_limits(&NEUTRAL);
    bad[5] = Q_MIN[5] - 0.1;
    assert!(matches!(
        PandaDomain::new(
            Scene::default(),
            bad,
            [0.4, 0.0, 0.4],
            PandaConfig::default()
        ),
        Err(DomainError::InvalidStart(_))
    ));
    let c = CollisionChecker::new(&Scene::default()).check(&bad);
    assert_eq!(c.contact, Some(Contact::JointLimit { joint: 5 }));
}

#[test]
fn configurations_inside_a_board_are_invalid_and_free_ones_valid() {
    let shelf = ShelfConfig::default();
    let checker = CollisionChecker::new(&shelf.scene());
    let neutral = clamp_to_limits(&NEUTRAL);
    let c = checker.check(&neutral);
    assert!(c.valid, "{c:?}");
    assert!(c.min_clearance > 0.0);
    // Drive the TCP into the middle board with IK (position only) and check the contact.
    let mid_board_z = shelf.scene().obstacles.iter().find_map(|o| match o {
        Obstacle::Box {
            xyz, name: Some(n), ..
        } if n == "shelf board 1" => Some(xyz[2]),
        _ => None,
    });
    let (q, err) = ik_position(DVec3::new(0.55, 0.0, mid_board_z.unwrap()), &neutral, 300);
    assert!(err < 1e-3);
    let c = checker.check(&q);
    assert!(!c.valid);
    assert!(c.min_clearance < 0.0);
    assert!(
        matches!(&c.contact, Some(Contact::Environment { obstacle_name, .. }) if obstacle_name.starts_with("shelf")),
        "{c:?}"
    );
}

#[test]
fn the_sphere_test_agrees_with_parry3d_on_random_cases() {
    use parry3d::math::{Pose, Rot3, Vec3};
    use parry3d::shape::{Ball, Cuboid, Cylinder, Shape};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut checked = 0;
    for case in 0..3000 {
        let xyz = [
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
        ];
        let rpy = [
            rng.random_range(-3.1..3.1),
            rng.random_range(-1.5..1.5),
            rng.random_range(-3.1..3.1),
        ];
        let obstacle = match case % 3 {
            0 => Obstacle::Box {
                size: [
                    rng.random_range(0.02..0.6),
                    rng.random_range(0.02..0.6),
                    rng.random_range(0.02..0.6),
                ],
                xyz,
                rpy,
                name: None,
            },
            1 => Obstacle::Cylinder {
                radius: rng.random_range(0.01..0.3),
                height: rng.random_range(0.02..0.8),
                xyz,
                rpy,
                name: None,
            },
            _ => Obstacle::Sphere {
                radius: rng.random_range(0.01..0.3),
                xyz,
                name: None,
            },
        };
        let center = DVec3::new(
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
        );
        let radius = rng.random_range(0.01..0.12);
        // Ours: through a one-obstacle scene and a sphere distance helper.
        let scene = Scene {
            obstacles: vec![obstacle.clone()],
        };
        let ours = pachs::domain::panda::collision::sphere_clearance(&scene, center, radius)[0];
        // parry3d: the same primitive (cylinders are along y in parry, z in URDF).
        let m = pachs::domain::panda::scene::rpy_to_mat(obstacle.rpy());
        let q = glam::DQuat::from_mat3(&m);
        let rot = Rot3::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32);
        let (shape, fix): (Box<dyn Shape>, Rot3) = match &obstacle {
            Obstacle::Box { size, .. } => (
                Box::new(Cuboid::new(
                    Vec3::new(size[0] as f32, size[1] as f32, size[2] as f32) * 0.5,
                )),
                Rot3::IDENTITY,
            ),
            Obstacle::Cylinder { radius, height, .. } => (
                Box::new(Cylinder::new(*height as f32 * 0.5, *radius as f32)),
                Rot3::from_rotation_x(std::f32::consts::FRAC_PI_2),
            ),
            Obstacle::Sphere { radius, .. } => {
                (Box::new(Ball::new(*radius as f32)), Rot3::IDENTITY)
            }
        };
        let pose_o = Pose::from_parts(
            Vec3::new(xyz[0] as f32, xyz[1] as f32, xyz[2] as f32),
            rot * fix,
        );
        let pose_s =
            Pose::from_translation(Vec3::new(center.x as f32, center.y as f32, center.z as f32));
        let d =
            parry3d::query::distance(&pose_o, shape.as_ref(), &pose_s, &Ball::new(radius as f32))
                .unwrap()
                .distance as f64;
        let inter = parry3d::query::intersection_test(
            &pose_o,
            shape.as_ref(),
            &pose_s,
            &Ball::new(radius as f32),
        )
        .unwrap()
        .intersecting;
        if d > 1e-4 {
            assert!(
                (ours - d).abs() < 1e-4,
                "case {case}: ours {ours}, parry {d}, {obstacle:?}"
            );
            checked += 1;
        }
        if ours.abs() > 1e-4 {
            assert_eq!(
                ours < 0.0,
                inter,
                "case {case}: ours {ours}, parry says intersecting {inter}"
            );
        }
    }
    assert!(checked > 1000);
}

#[test]
fn scenes_round_trip_and_malformed_ones_name_the_bad_field() {
    let scene = ShelfConfig::default().scene();
    let back = Scene::from_json(&scene.to_json()).unwrap();
    assert_eq!(back, scene);
    let cases = [
        (
            r#"{"obstacles": [{"type": "pyramid", "xyz": [0, 0, 0]}]}"#,
            "pyramid",
        ),
        (
            r#"{"obstacles": [{"type": "box", "size": [0.1, -0.2, 0.1], "xyz": [0, 0, 0]}]}"#,
            "size[1]",
        ),
        (
            r#"{"obstacles": [{"type": "sphere", "radius": 0.0, "xyz": [0, 0, 0]}]}"#,
            "radius",
        ),
        (
            r#"{"obstacles": [{"type": "cylinder", "radius": 0.1, "xyz": [0, 0, 0]}]}"#,
            "height",
        ),
        (
            r#"{"obstacles": [{"type": "box", "size": [0.1, 0.1, 0.1], "xyz": [0, 0, 0], "colour": "red"}]}"#,
            "colour",
        ),
        (
            r#"{"obstacles": [{"type": "box", "size": [0.1, 0.1, 0.1], "xyz": [0, NaN, 0]}]}"#,
            "malformed",
        ),
        (r#"{"obstacles": "#, "malformed"),
    ];
    for (text, needle) in cases {
        let e = Scene::from_json(text).unwrap_err();
        assert!(e.to_string().contains(needle), "{text}: {e}");
    }
    // NaN built in code names the field.
    let s = Scene {
        obstacles: vec![Obstacle::Sphere {
            radius: 0.1,
            xyz: [0.0, f64::NAN, 0.0],
            name: None,
        }],
    };
    assert!(matches!(s.validate(), Err(SceneError::BadField { field, .. }) if field == "xyz[1]"));
    // A domain refuses a bad scene, a start in collision and an unreachable goal.
    assert!(matches!(
        PandaDomain::new(
            s,
            clamp_to_limits(&NEUTRAL),
            [0.4, 0.0, 0.4],
            PandaConfig::default()
        ),
        Err(DomainError::InvalidConfig(_))
    ));
    let blocking = Scene {
        obstacles: vec![Obstacle::Sphere {
            radius: 0.2,
            xyz: tcp_position(&clamp_to_limits(&NEUTRAL)).to_array(),
            name: None,
        }],
    };
    assert!(matches!(
        PandaDomain::new(
            blocking,
            clamp_to_limits(&NEUTRAL),
            [0.4, 0.0, 0.4],
            PandaConfig::default()
        ),
        Err(DomainError::InvalidStart(_))
    ));
    assert!(matches!(
        PandaDomain::new(
            Scene::default(),
            clamp_to_limits(&NEUTRAL),
            [2.0, 0.0, 0.4],
            PandaConfig::default()
        ),
        Err(DomainError::InvalidGoal(_))
    ));
    assert!(matches!(
        PandaDomain::new(
            Scene::default(),
            clamp_to_limits(&NEUTRAL),
            [f64::NAN, 0.0, 0.4],
            PandaConfig::default()
        ),
        Err(DomainError::InvalidGoal(_))
    ));
}

#[test]
fn shelf_instances_are_reachable_deterministic_and_inside_a_cell() {
    let shelf = ShelfConfig::default();
    let set = test_set(&shelf, 20);
    assert_eq!(set, test_set(&shelf, 20));
    let checker = CollisionChecker::new(&shelf.scene());
    let cells = shelf.cells();
    for inst in &set {
        let c = cells[inst.cell];
        for i in 0..3 {
            assert!(inst.goal[i] > c.lo[i] && inst.goal[i] < c.hi[i]);
        }
        assert!(inst.goal[0] <= c.lo[0] + shelf.depth / 2.0, "front half");
        assert!(checker.is_valid(&inst.witness));
        assert!((tcp_position(&inst.witness) - DVec3::from_array(inst.goal)).length() < 0.01);
    }
    assert!(set.iter().any(|i| i.cell == 0) && set.iter().any(|i| i.cell == 1));
}

#[test]
fn epase_solves_shelf_instances_and_the_plans_replay_collision_free() {
    let shelf = ShelfConfig::default();
    let mut solved = 0;
    let set = test_set(&shelf, 6);
    for inst in &set {
        let d = PandaDomain::shelf(&shelf, inst).unwrap();
        let p = Locked::new(PandaHandProposer::new(PandaConfig::default()));
        let rep = run_algorithm(
            Algorithm::Epase,
            &AlgoParams {
                threads: 2,
                w: 5.0,
                ..AlgoParams::default()
            },
            &d,
            &p,
            &Budget::edges(60_000),
        )
        .unwrap();
        eprintln!(
            "instance {}: {:?}, {} edges, {} expansions, cost {:.3}",
            inst.id,
            rep.outcome.status(),
            rep.stats.edges_evaluated,
            rep.stats.expansions,
            rep.outcome.plan().cost()
        );
        if rep.outcome.is_solved() {
            solved += 1;
            let plan = rep.outcome.plan();
            verify_plan(&d, plan).unwrap();
            for w in plan.states.windows(2) {
                assert!(d.segment_valid(&w[0], &w[1]));
            }
            assert!(d.is_goal(plan.last()));
        }
    }
    assert!(solved >= 5, "solved {solved} of {}", set.len());
}

#[test]
fn pachs_with_the_hand_proposer_solves_shelf_instances() {
    let shelf = ShelfConfig::default();
    let mut solved = 0;
    let set = test_set(&shelf, 6);
    for inst in &set {
        let d = PandaDomain::shelf(&shelf, inst).unwrap();
        let p = Locked::new(PandaHandProposer::for_domain(&d));
        let rep = run_algorithm(
            Algorithm::Pachs,
            &AlgoParams {
                threads: 2,
                k: 8,
                w: 5.0,
                ..AlgoParams::default()
            },
            &d,
            &p,
            &Budget::edges(60_000),
        )
        .unwrap();
        let single = run_algorithm(
            Algorithm::SingleRollout,
            &AlgoParams::default(),
            &d,
            &p,
            &Budget::edges(60_000),
        )
        .unwrap();
        eprintln!(
            "instance {}: pachs {:?} {} edges {} exp; single rollout {:?}",
            inst.id,
            rep.outcome.status(),
            rep.stats.edges_evaluated,
            rep.stats.expansions,
            single.outcome.status()
        );
        if rep.outcome.is_solved() {
            solved += 1;
            verify_plan(&d, rep.outcome.plan()).unwrap();
        }
    }
    assert!(solved >= 5, "solved {solved} of {}", set.len());
}

#[test]
fn primitives_and_heuristic() {
    let shelf = ShelfConfig::default();
    let inst = &test_set(&shelf, 1)[0];
    let d = PandaDomain::shelf(&shelf, inst).unwrap();
    let prims = d.primitives();
    assert_eq!(prims.len(), 14);
    let q = d.start();
    for p in &prims {
        let t = d.evaluate(&q, p);
        if t.valid {
            assert!((t.cost - 0.05).abs() < 1e-6);
        }
    }
    // The heuristic is zero at the witness configuration and positive at the start.
    assert_eq!(d.heuristic(&inst.witness), 0.0);
    assert!(d.heuristic(&q) > 0.0);
    // It never undercuts the straight-line TCP distance.
    let straight = ((tcp_position(&q) - DVec3::from_array(inst.goal)).length() - 0.05)
        * d.config().cost_per_metre;
    assert!(d.heuristic(&q) >= straight - 1e-9);
}

#[test]
fn the_fast_validity_test_agrees_with_the_full_check() {
    let scene = ShelfConfig::default().scene();
    let checker = CollisionChecker::new(&scene);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut valid, mut invalid) = (0, 0);
    for _ in 0..5000 {
        let q: [f64; 7] = std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i]));
        let full = checker.check(&q);
        assert_eq!(
            checker.is_valid_reference(&q),
            full.valid,
            "{q:?}: {full:?}"
        );
        if full.valid {
            valid += 1;
            assert!(full.min_clearance >= 0.0 && full.min_self_clearance >= 0.0);
        } else {
            invalid += 1;
        }
    }
    assert!(
        valid > 100 && invalid > 100,
        "{valid} valid, {invalid} invalid"
    );
}

/// The vectorised `f32` check against the scalar `f64` reference on the shelf scenes of four
/// test instances: never valid where the reference finds a contact, and invalid where the
/// reference passes only within `INFLATE` (plus rounding) of contact. Random configurations
/// rarely come that near, so the boundary is also sought on purpose: bisecting segments from a
/// valid configuration to a colliding one down to 1e-9 rad, the lanes must refuse the
/// colliding end.
#[test]
fn the_vectorised_check_agrees_with_the_scalar_reference() {
    use pachs::domain::panda::lanes::INFLATE;
    let cfg = ShelfConfig::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut valid, mut invalid, mut near) = (0, 0, 0);
    let near_contact = |c: &pachs::domain::panda::collision::ConfigCheck| {
        c.min_clearance.min(c.min_self_clearance) < 2.0 * INFLATE as f64 + 1e-6
    };
    for inst in test_set(&cfg, 4) {
        let domain = PandaDomain::shelf(&cfg, &inst).unwrap();
        let checker = domain.checker();
        let mut last_valid = None;
        for _ in 0..4000 {
            let q: [f64; 7] = std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i]));
            let (fast, reference) = (checker.is_valid(&q), checker.is_valid_reference(&q));
            if fast {
                assert!(reference, "the lanes pass a contact: {q:?}");
                valid += 1;
                last_valid = Some(q);
            } else if reference {
                assert!(
                    near_contact(&checker.check(&q)),
                    "refused far from contact: {q:?}"
                );
            } else {
                invalid += 1;
                // The boundary between this and the last valid configuration.
                let Some(free) = last_valid else { continue };
                let (mut lo, mut hi) = (free, q);
                for _ in 0..40 {
                    let mid: [f64; 7] = std::array::from_fn(|i| 0.5 * (lo[i] + hi[i]));
                    if checker.is_valid_reference(&mid) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                assert!(!checker.is_valid(&hi), "the lanes pass a contact: {hi:?}");
                if !checker.is_valid(&lo) {
                    assert!(near_contact(&checker.check(&lo)), "{lo:?}");
                    near += 1;
                }
                assert_eq!(checker.all_valid(&[free, lo]), checker.is_valid(&lo));
                assert!(!checker.all_valid(&[free, hi]));
            }
        }
    }
    assert!(
        valid > 500 && invalid > 500,
        "{valid} valid, {invalid} invalid"
    );
    println!("{valid} valid, {invalid} invalid, {near} boundary points refused within INFLATE");
}

#[test]
fn an_edge_is_checked_at_every_interior_point_once_coarse_to_fine() {
    use pachs::domain::panda::bisection_order;
    assert!(bisection_order(1).is_empty());
    assert_eq!(bisection_order(4), vec![2, 1, 3]);
    for n in 1..70 {
        let mut o = bisection_order(n);
        o.sort_unstable();
        assert_eq!(o, (1..n).collect::<Vec<_>>(), "n = {n}");
    }
}

#[test]
fn reach_most_of_each_cells_front_half_is_reachable() {
    use pachs::domain::panda::shelf::reachable;
    let shelf = ShelfConfig::default();
    let checker = CollisionChecker::new(&shelf.scene());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for (ci, c) in shelf.cells().iter().enumerate() {
        let n = 150;
        let mut ok = 0;
        for _ in 0..n {
            // Points of the front half, 5 cm from the walls (a TCP cannot touch a board).
            let p = DVec3::new(
                rng.random_range(c.lo[0] + 0.02..c.lo[0] + shelf.depth / 2.0),
                rng.random_range(c.lo[1] + 0.05..c.hi[1] - 0.05),
                rng.random_range(c.lo[2] + 0.05..c.hi[2] - 0.05),
            );
            ok += reachable(&checker, p, 0.01, 8, &mut rng).is_some() as u32;
        }
        let frac = ok as f64 / n as f64;
        println!(
            "cell {ci}: {:.0}% of the front half reachable collision-free (IK, {n} samples)",
            100.0 * frac
        );
        assert!(frac > 0.5, "cell {ci}: only {frac}");
    }
}
