//! The PushT domain: exact overlap, quasi-static physics, determinism, variants, bad input.

use pachs::domain::pusht::geometry::{overlap, t_polygons, t_signed_distance, Pose2, AREA};
use pachs::domain::pusht::physics::{simulate, Obstacle2, PhysicsParams};
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::{
    instance, test_set, PushTConfig, PushTDomain, PushTState, Variant, FIXED_GOAL,
};
use pachs::domain::{Domain, DomainError, MotionPrimitives};
use pachs::policy::Locked;
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use pachs::search::{verify_plan, Budget};
use rand::{Rng, SeedableRng};

const WALLS: [f64; 4] = [-0.5, -0.5, 0.5, 0.5];

#[test]
fn overlap_is_one_for_identical_poses_and_zero_far_apart() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for _ in 0..200 {
        let p = Pose2::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-10.0..10.0),
        );
        assert_eq!(overlap(&p, &p), 1.0, "{p:?}");
        let far = Pose2::new(p.x + 0.5, p.y, rng.random_range(0.0..6.3));
        assert_eq!(overlap(&far, &p), 0.0);
    }
    assert_eq!(overlap(&FIXED_GOAL, &FIXED_GOAL), 1.0);
}

#[test]
fn the_block_frame_is_maniskills() {
    // ManiSkill PushT-v1, `create_tee` (mani_skill/envs/tasks/tabletop/push_t.py): com_y =
    // 0.0375; the crossbar box (half 0.1 x 0.025) at (0, -com_y), the stem box (half 0.025 x
    // (3/4) 0.1) at (0, 4 * 0.025 - com_y). At yaw 0 the stem points to +y.
    let com_y = 0.0375;
    let crossbar = ([0.0, -com_y], [0.1, 0.025]);
    let stem = ([0.0, 4.0 * 0.025 - com_y], [0.025, 0.75 * 0.1]);
    for (ours, theirs) in pachs::domain::pusht::geometry::RECTS
        .iter()
        .zip([crossbar, stem])
    {
        for i in 0..2 {
            assert!(
                (ours.0[i] - theirs.0[i]).abs() < 1e-12,
                "{ours:?} vs {theirs:?}"
            );
            assert!(
                (ours.1[i] - theirs.1[i]).abs() < 1e-12,
                "{ours:?} vs {theirs:?}"
            );
        }
    }
    let at0 = Pose2::new(0.0, 0.0, 0.0);
    let tip = [0.0, 0.0625 + 0.075]; // the stem's tip, 0.1375 above the centre of mass
    let eps = 1e-4;
    assert!(t_signed_distance(&at0, [tip[0], tip[1] - eps]) < 0.0);
    assert!(t_signed_distance(&at0, [tip[0], tip[1] + eps]) > 0.0);
    // The crossbar's lower edge at y = -0.0625; nothing of the T below it (the old frame's stem).
    assert!(t_signed_distance(&at0, [0.0, -0.0625 + eps]) < 0.0);
    assert!(t_signed_distance(&at0, [0.0, -0.0625 - eps]) > 0.0);
    assert!(t_signed_distance(&at0, [0.0, -0.12]) > 0.05);
    // The crossbar's ends at x = +-0.1, y = -0.0375.
    assert!(t_signed_distance(&at0, [0.1 - eps, -0.0375]) < 0.0);
    assert!(t_signed_distance(&at0, [-0.1 + eps, -0.0375]) < 0.0);
    // The fixed goal, ManiSkill's (-0.156, -0.1) at yaw 5 pi / 3: the stem's tip in the world is
    // (-0.156 + 0.1375 sin(pi / 3), -0.1 + 0.1375 cos(pi / 3)) = (-0.036922, -0.03125).
    assert_eq!(
        (FIXED_GOAL.x, FIXED_GOAL.y, FIXED_GOAL.yaw),
        (-0.156, -0.1, 5.0 * std::f64::consts::PI / 3.0)
    );
    let w = FIXED_GOAL.apply(tip);
    assert!(
        (w[0] - (-0.036_921_5)).abs() < 1e-6 && (w[1] - (-0.03125)).abs() < 1e-9,
        "{w:?}"
    );
    let inside = FIXED_GOAL.apply([0.0, 0.1375 - eps]);
    let outside = FIXED_GOAL.apply([0.0, 0.1375 + eps]);
    assert!(t_signed_distance(&FIXED_GOAL, inside) < 0.0);
    assert!(t_signed_distance(&FIXED_GOAL, outside) > 0.0);
    // The crossbar's centre at the goal: com_y behind the centre of mass along the T's axis.
    let c = FIXED_GOAL.apply([0.0, -com_y]);
    let (s, co) = FIXED_GOAL.yaw.sin_cos();
    assert!((c[0] - (-0.156 + s * com_y)).abs() < 1e-12);
    assert!((c[1] - (-0.1 - co * com_y)).abs() < 1e-12);
    // A pose turned by half a turn (the old frame's reading of the same numbers) covers
    // little of the goal: the two conventions name different placements.
    let flipped = Pose2::new(
        FIXED_GOAL.x,
        FIXED_GOAL.y,
        FIXED_GOAL.yaw + std::f64::consts::PI,
    );
    assert!(overlap(&flipped, &FIXED_GOAL) < 0.5);
}

#[test]
fn overlap_is_exact_in_degenerate_cases() {
    let g = Pose2::new(0.0, 0.0, 0.0);
    // Shifted along x by exactly the crossbar's length: only edges touch.
    assert_eq!(overlap(&Pose2::new(0.2, 0.0, 0.0), &g), 0.0);
    // Shifted by half the stem's width: the crossbar keeps 0.15 x 0.05, the stem half of itself
    // (0.025 x 0.15) overlaps the stem, and nothing else overlaps.
    let o = overlap(&Pose2::new(0.025, 0.0, 0.0), &g);
    let expect = (0.175 * 0.05 + 0.025 * 0.15) / AREA;
    assert!((o - expect).abs() < 1e-12, "{o} vs {expect}");
    // Shifted up by the crossbar's width: the crossbar lands on the stem's foot (0.05 x 0.05)
    // and the stem keeps 0.10 of its length.
    let o = overlap(&Pose2::new(0.0, 0.05, 0.0), &g);
    let expect = (0.05 * 0.05 + 0.05 * 0.10) / AREA;
    assert!((o - expect).abs() < 1e-12, "{o} vs {expect}");
    // A full turn is the same pose.
    assert!((overlap(&Pose2::new(0.0, 0.0, std::f64::consts::TAU), &g) - 1.0).abs() < 1e-12);
}

#[test]
fn overlap_is_symmetric_and_matches_a_raster_estimate() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    for case in 0..25 {
        let a = Pose2::new(
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
            rng.random_range(0.0..6.3),
        );
        let b = Pose2::new(
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
            rng.random_range(0.0..6.3),
        );
        let (ab, ba) = (overlap(&a, &b), overlap(&b, &a));
        assert!(
            (ab - ba).abs() < 1e-12,
            "both Ts have the same area, so the ratio is symmetric"
        );
        // Independent estimate: a 1 mm raster over the goal T's bounding box.
        let (mut inside_b, mut both) = (0u64, 0u64);
        let h = 0.0005;
        let mut y = -0.25;
        while y < 0.25 {
            let mut x = -0.25;
            while x < 0.25 {
                if t_signed_distance(&b, [x, y]) < 0.0 {
                    inside_b += 1;
                    if t_signed_distance(&a, [x, y]) < 0.0 {
                        both += 1;
                    }
                }
                x += h;
            }
            y += h;
        }
        let raster = both as f64 / inside_b as f64;
        assert!(
            (ab - raster).abs() < 0.01,
            "case {case}: clipping {ab}, raster {raster}"
        );
    }
}

#[test]
fn the_block_does_not_move_unless_touched() {
    let p = PhysicsParams::default();
    let block = Pose2::new(0.0, 0.0, 0.3);
    // A move far from the block: no physics, block untouched, pusher moved exactly.
    let r = simulate(&p, WALLS, &[], block, [0.3, 0.3], [0.02, 0.0]);
    assert_eq!(r.block, block);
    assert!(!r.simulated);
    // A move near it but not touching (physics runs): the block stays put.
    let pusher = [0.0, -0.16];
    assert!(t_signed_distance(&block, pusher) > 0.02);
    let r = simulate(&p, WALLS, &[], block, [0.16, -0.1], [0.0, 0.004]);
    assert!(
        (r.block.x - block.x).abs() < 1e-6
            && (r.block.y - block.y).abs() < 1e-6
            && (r.block.yaw - block.yaw).abs() < 1e-6,
        "{r:?}"
    );
}

#[test]
fn a_straight_push_moves_the_block_forward() {
    let p = PhysicsParams::default();
    let mut block = Pose2::new(0.0, 0.0, 0.0);
    let mut pusher = [0.0, -0.085]; // under the crossbar, pushing up the T's axis
    for _ in 0..6 {
        let r = simulate(&p, WALLS, &[], block, pusher, [0.0, 0.02]);
        block = r.block;
        pusher = r.pusher;
    }
    assert!(block.y > 0.07, "pushed about 8 cm: {block:?}");
    assert!(
        block.x.abs() < 0.005 && block.yaw.abs() < 0.05,
        "a centred push does not turn it: {block:?}"
    );
    // An off-centre push under the crossbar's end turns it.
    let r = (0..4).fold((Pose2::new(0.0, 0.0, 0.0), [0.08, -0.095]), |(b, pu), _| {
        let r = simulate(&p, WALLS, &[], b, pu, [0.0, 0.02]);
        (r.block, r.pusher)
    });
    assert!(r.0.yaw > 0.2, "{:?}", r.0);
}

#[test]
fn transitions_are_identical_on_repeated_runs_and_across_threads() {
    let d = PushTDomain::new(instance(Variant::Obstacles, 4)).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    // States near the block so the physics runs.
    let s0 = d.start();
    let mut states = vec![s0];
    for _ in 0..40 {
        let b = s0.block;
        let ang: f64 = rng.random_range(0.0..6.3);
        let p = [b.x + 0.14 * ang.cos(), b.y + 0.14 * ang.sin()];
        states.push(PushTState {
            pusher: p,
            block: b,
        });
    }
    let actions: Vec<[f32; 2]> = (0..states.len())
        .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
        .collect();
    let reference: Vec<_> = states
        .iter()
        .zip(&actions)
        .map(|(s, a)| d.evaluate(s, a))
        .collect();
    assert!(
        reference
            .iter()
            .any(|t| t.valid && t.next.block != s0.block),
        "some action touches the block"
    );
    for _ in 0..2 {
        let again: Vec<_> = states
            .iter()
            .zip(&actions)
            .map(|(s, a)| d.evaluate(s, a))
            .collect();
        assert_eq!(again, reference);
    }
    std::thread::scope(|sc| {
        for _ in 0..4 {
            sc.spawn(|| {
                let got: Vec<_> = states
                    .iter()
                    .zip(&actions)
                    .map(|(s, a)| d.evaluate(s, a))
                    .collect();
                for (g, r) in got.iter().zip(&reference) {
                    assert_eq!(g.next.block.x.to_bits(), r.next.block.x.to_bits());
                    assert_eq!(g.next.block.yaw.to_bits(), r.next.block.yaw.to_bits());
                    assert_eq!(g, r);
                }
            });
        }
    });
}

#[test]
fn malformed_configs_and_bad_starts_are_clear_errors() {
    let base = PushTConfig::default();
    let bad = [
        PushTConfig {
            max_displacement: 0.0,
            ..base.clone()
        },
        PushTConfig {
            success_overlap: 1.5,
            ..base.clone()
        },
        PushTConfig {
            workspace: [0.0, 0.0, 0.1, 0.1],
            ..base.clone()
        },
        PushTConfig {
            obstacles: vec![Obstacle2::Disc {
                center: [0.1, 0.1],
                radius: -0.01,
            }],
            ..base.clone()
        },
        PushTConfig {
            physics: PhysicsParams {
                substeps: 0,
                ..PhysicsParams::default()
            },
            ..base.clone()
        },
    ];
    for cfg in bad {
        assert!(
            matches!(
                PushTDomain::new(cfg.clone()),
                Err(DomainError::InvalidConfig(_))
            ),
            "{cfg:?}"
        );
    }
    // An obstacle overlapping the start block.
    let b = base.start.block;
    let cfg = PushTConfig {
        obstacles: vec![Obstacle2::Disc {
            center: [b.x, b.y],
            radius: 0.02,
        }],
        ..base.clone()
    };
    let e = PushTDomain::new(cfg).unwrap_err();
    assert!(
        matches!(&e, DomainError::InvalidStart(m) if m.contains("obstacle 0")),
        "{e:?}"
    );
    // The pusher inside the block; the block through a wall; a goal outside the workspace.
    let cfg = PushTConfig {
        start: PushTState {
            pusher: [b.x, b.y],
            block: b,
        },
        ..base.clone()
    };
    assert!(
        matches!(PushTDomain::new(cfg), Err(DomainError::InvalidStart(m)) if m.contains("inside the block"))
    );
    let cfg = PushTConfig {
        start: PushTState {
            pusher: [0.0, 0.2],
            block: Pose2::new(0.15, 0.0, 0.0),
        },
        ..base.clone()
    };
    assert!(matches!(
        PushTDomain::new(cfg),
        Err(DomainError::InvalidStart(_))
    ));
    let cfg = PushTConfig {
        goal: Pose2::new(0.5, 0.0, 0.0),
        ..base.clone()
    };
    assert!(matches!(
        PushTDomain::new(cfg),
        Err(DomainError::InvalidGoal(_))
    ));
    // Malformed JSON and unknown fields.
    assert!(
        serde_json::from_str::<PushTConfig>(r#"{"obstacles": [{"type": "triangle"}]}"#).is_err()
    );
    assert!(serde_json::from_str::<PushTConfig>(r#"{"max_displacment": 0.02}"#).is_err());
}

#[test]
fn instances_are_seeded_valid_and_the_obstacles_sit_between_block_and_goal() {
    for v in [Variant::Fixed, Variant::Random, Variant::Obstacles] {
        let set = test_set(v, 30);
        assert_eq!(set, test_set(v, 30));
        for cfg in &set {
            let d = PushTDomain::new(cfg.clone()).unwrap();
            let s = d.start();
            assert!(t_signed_distance(&s.block, s.pusher) > 0.05);
            match v {
                Variant::Fixed => assert_eq!(cfg.goal, FIXED_GOAL),
                Variant::Random => {}
                Variant::Obstacles => {
                    assert!(!cfg.obstacles.is_empty() && cfg.obstacles.len() <= 3);
                    assert_eq!(cfg.goal, FIXED_GOAL);
                }
            }
            assert!(
                (cfg.start.block.x - FIXED_GOAL.x).abs() <= 0.1
                    && cfg.start.block.y - FIXED_GOAL.y >= -0.1
                    && cfg.start.block.y - FIXED_GOAL.y <= 0.2
            );
        }
        assert!(set.windows(2).all(|w| w[0] != w[1]));
    }
    let random_goals: Vec<_> = test_set(Variant::Random, 10)
        .iter()
        .map(|c| c.goal)
        .collect();
    assert!(random_goals.windows(2).all(|w| w[0] != w[1]));
}

#[test]
fn the_pusher_cannot_enter_obstacles_or_leave_the_workspace() {
    let base = PushTConfig::default();
    let cfg = PushTConfig {
        obstacles: vec![Obstacle2::Box {
            center: [0.1, 0.2],
            half: [0.01, 0.05],
            yaw: 0.0,
        }],
        start: PushTState {
            pusher: [0.07, 0.2],
            ..base.start
        },
        ..base.clone()
    };
    let d = PushTDomain::new(cfg).unwrap();
    assert!(!d.evaluate(&d.start(), &[1.0, 0.0]).valid, "into the box");
    assert!(d.evaluate(&d.start(), &[-1.0, 0.0]).valid);
    let edge = PushTState {
        pusher: [0.145, 0.0],
        ..base.start
    };
    let d = PushTDomain::new(PushTConfig {
        start: edge,
        ..base.clone()
    })
    .unwrap();
    assert!(!d.evaluate(&edge, &[1.0, 0.0]).valid, "through the wall");
    assert!(!d.evaluate(&edge, &[f32::NAN, 0.0]).valid);
}

#[test]
fn observation_layout_and_heuristic() {
    let d = PushTDomain::new(instance(Variant::Random, 1)).unwrap();
    let s = d.start();
    let mut o = Vec::new();
    d.observe(&s, &mut o);
    assert_eq!(o.len(), 14);
    assert_eq!([o[0], o[1]], [s.pusher[0] as f32, s.pusher[1] as f32]);
    assert!((o[4].powi(2) + o[5].powi(2) - 1.0).abs() < 1e-6);
    assert!((o[12].powi(2) + o[13].powi(2) - 1.0).abs() < 1e-6);
    assert!(d.heuristic(&s) > 0.0);
    let at_goal = PushTState {
        pusher: s.pusher,
        block: d.config().goal,
    };
    assert!(d.is_goal(&at_goal));
    assert_eq!(d.heuristic(&at_goal), 0.0);
    assert_eq!(d.distance_to_goal(&at_goal), 0.0);
    assert_eq!(d.primitives().len(), 8);
    // The key wraps yaw: a full turn lands in the same cell.
    let turned = PushTState {
        block: Pose2 {
            yaw: s.block.yaw + std::f64::consts::TAU,
            ..s.block
        },
        ..s
    };
    assert_eq!(d.state_key(&turned), d.state_key(&s));
    assert_eq!(t_polygons(&s.block).len(), 2);
}

#[test]
fn the_searches_solve_an_easy_push_and_the_plan_replays() {
    // The block 4 cm beside the fixed goal, rotated a little, the pusher behind it.
    let base = PushTConfig::default();
    let g = FIXED_GOAL;
    let block = Pose2::new(g.x + 0.04, g.y + 0.02, g.yaw + 0.1);
    let cfg = PushTConfig {
        start: PushTState {
            pusher: [g.x + 0.2, g.y + 0.1],
            block,
        },
        ..base
    };
    let d = PushTDomain::new(cfg.clone()).unwrap();
    assert!(!d.is_goal(&d.start()));
    let p = Locked::new(PushTHandProposer::new(&cfg));
    for algo in [Algorithm::Pachs, Algorithm::Epase] {
        let rep = run_algorithm(
            algo,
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
        assert!(
            rep.outcome.is_solved(),
            "{}: {:?} after {} edges",
            algo.name(),
            rep.outcome.status(),
            rep.stats.edges_evaluated
        );
        verify_plan(&d, rep.outcome.plan()).unwrap();
        assert!(d.overlap(rep.outcome.plan().last()) >= 0.9);
    }
}

/// ManiSkill PushT-v1's success raster, as `push_t.py` (mani-skill 3.0.1) computes it: the goal
/// T's boxes, scaled by 32 / 0.15 and offset by 32, truncate to column ranges 10..53 (crossbar)
/// and 26..37 (stem) and row ranges 18..29 and 29..61 before the flip: 11 x 43 + 32 x 11 = 825
/// pixels. The pixels' centres land one row up, so the T exactly on its goal covers 782 of them
/// (ManiSkill, measured live: 0.948), and 1.0 is reached a few millimetres towards the crossbar.
#[test]
fn the_maniskill_rule_is_maniskills_raster() {
    use pachs::domain::pusht::geometry::{maniskill_intersection, raster_mask, CENTROID};
    use pachs::domain::pusht::SuccessRule;
    let m = raster_mask();
    let on = |rows: std::ops::Range<usize>, cols: std::ops::Range<usize>| {
        rows.flat_map(|r| cols.clone().map(move |c| (r, c)))
            .collect::<std::collections::BTreeSet<_>>()
    };
    // After the flip (row 63 - y): crossbar rows 35..46, stem rows 3..35.
    let mut want = on(35..46, 10..53);
    want.extend(on(3..35, 26..37));
    let got: std::collections::BTreeSet<_> = (0..64)
        .flat_map(|r| (0..64).map(move |c| (r, c)))
        .filter(|&(r, c)| m[r][c])
        .collect();
    assert_eq!(got, want);
    assert_eq!(got.len(), 825);
    let g = FIXED_GOAL;
    assert_eq!(maniskill_intersection(&g, &g), 782.0 / 825.0);
    // One pixel (4.69 mm) towards the crossbar in the goal's frame (its -y): every pixel lands
    // on itself.
    let shift = |d: f64| {
        let p = g.apply([0.0, -d]);
        Pose2::new(p[0], p[1], g.yaw)
    };
    assert_eq!(maniskill_intersection(&shift(0.15 / 32.0), &g), 1.0);
    assert!(maniskill_intersection(&shift(-0.01), &g) < 0.9);
    // Far away: nothing.
    assert_eq!(maniskill_intersection(&Pose2::new(0.1, 0.2, 0.3), &g), 0.0);
    // Against the exact overlap on poses near the goal: the raster is within a few pixels'
    // worth, and the success decisions agree on most (ManiSkill, measured live: 93 of 100).
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let (mut agree, n) = (0, 400);
    for _ in 0..n {
        let p = Pose2::new(
            g.x + rng.random_range(-0.015..0.015),
            g.y + rng.random_range(-0.015..0.015),
            g.yaw + rng.random_range(-0.12..0.12),
        );
        let (r, e) = (maniskill_intersection(&p, &g), overlap(&p, &g));
        assert!((r - e).abs() < 0.08, "{p:?}: raster {r}, exact {e}");
        agree += usize::from((r >= 0.9) == (e >= 0.9));
    }
    assert!(agree >= n * 8 / 10 && agree < n, "{agree} of {n} agree");
    // The domain's goal test follows the problem's rule.
    let near = shift(-0.003);
    let exact = PushTDomain::new(PushTConfig::default()).unwrap();
    let raster = PushTDomain::new(PushTConfig {
        success: SuccessRule::Maniskill,
        ..PushTConfig::default()
    })
    .unwrap();
    let s = PushTState {
        pusher: [0.1, 0.25],
        block: near,
    };
    assert_eq!(exact.overlap(&s), overlap(&near, &g));
    assert_eq!(raster.overlap(&s), maniskill_intersection(&near, &g));
    assert_eq!(raster.is_goal(&s), raster.overlap(&s) >= 0.9);
    let cfg: PushTConfig = serde_json::from_str(r#"{"success": "maniskill"}"#).unwrap();
    assert_eq!(cfg.success, SuccessRule::Maniskill);
    assert!(serde_json::from_str::<PushTConfig>(r#"{"success": "pixels"}"#).is_err());
    // The T's centre of mass (its area centroid) is 5.36 mm along the stem from the pose
    // origin: the constant against the figure measured on ManiSkill's live T (0, +0.00536).
    assert!((CENTROID[1] - 0.005357).abs() < 1e-5, "{CENTROID:?}");
}

/// `physics.walls = false` (ManiSkill's open table): the block is not stopped by a wall; a
/// push that carries it past the workspace bound is an invalid edge instead.
#[test]
fn without_walls_a_push_past_the_bound_is_refused_not_stopped() {
    let ws = PushTConfig::default().workspace;
    // The T's crossbar end 1 mm from the right bound (x = ws[2]), the pusher behind its left end.
    let block = Pose2::new(ws[2] - 0.101, 0.0, 0.0);
    let start = PushTState {
        pusher: [block.x - 0.1 - 0.011, -0.0375],
        block,
    };
    let walled = PushTDomain::new(PushTConfig {
        start,
        ..PushTConfig::default()
    })
    .unwrap();
    let open = PushTDomain::new(PushTConfig {
        start,
        physics: PhysicsParams {
            walls: false,
            ..PhysicsParams::default()
        },
        ..PushTConfig::default()
    })
    .unwrap();
    let push = [1.0f32, 0.0];
    let reach = |b: &Pose2| {
        t_polygons(b)
            .iter()
            .flatten()
            .map(|c| c[0])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let sim = |d: &PushTDomain| {
        let c = d.config();
        simulate(&c.physics, ws, &[], block, start.pusher, [0.02, 0.0])
    };
    let (w, o) = (sim(&walled), sim(&open));
    // The kinematic pusher forces the block some millimetres into the wall (the validity rule
    // refuses such an edge), but the wall holds it back; without it the block goes on.
    assert!(
        reach(&w.block) <= ws[2] + 0.01,
        "the wall stops the block: {:?}",
        w.block
    );
    assert!(
        reach(&o.block) > ws[2] + 0.015,
        "nothing stops it: {:?}",
        o.block
    );
    assert!(reach(&o.block) > reach(&w.block) + 0.01);
    let e = open.evaluate(&start, &push);
    assert!(!e.valid, "past the bound is invalid: {:?}", e.next);
    // A misspelt physics field is refused, not ignored (`"wall": false` would plan with walls).
    assert!(serde_json::from_str::<PushTConfig>(r#"{"physics": {"wall": false}}"#).is_err());
    let p: PushTConfig = serde_json::from_str(r#"{"physics": {"walls": false}}"#).unwrap();
    assert!(!p.physics.walls);
    // Away from the bounds the two agree exactly.
    let mid = PushTState {
        pusher: [-0.3, -0.0375],
        block: Pose2::new(-0.15, 0.0, 0.0),
    };
    let (a, b) = (walled.evaluate(&mid, &push), open.evaluate(&mid, &push));
    assert!(a.valid && b.valid);
    assert_eq!(a.next, b.next);
}

/// Hindsight relabelling on PushT: an observation relabelled with the block pose of another state
/// equals the observation the domain writes with that pose as its goal, and the relabelled success
/// is the domain's own goal test.
#[test]
fn hindsight_goals_match_the_domain() {
    use pachs::train::tasks::{PushTTask, Task};
    let task = PushTTask::new(Variant::Fixed);
    let cfg = instance(Variant::Fixed, 3);
    let d = PushTDomain::new(cfg.clone()).unwrap();
    let s = d.start();
    let mut s2 = s;
    s2.block = Pose2::new(s.block.x + 0.03, s.block.y - 0.02, s.block.yaw + 0.7);
    let (mut o, mut o2) = (Vec::new(), Vec::new());
    d.observe(&s, &mut o);
    d.observe(&s2, &mut o2);
    let goal = task.achieved_goal(&o2).unwrap();
    assert_eq!(goal.len(), 4);
    let relabelled = task.with_goal(&o, &goal);
    let d2 = PushTDomain::new(PushTConfig {
        goal: s2.block,
        ..cfg.clone()
    })
    .unwrap();
    let mut expected = Vec::new();
    d2.observe(&s, &mut expected);
    for (i, (a, b)) in relabelled.iter().zip(&expected).enumerate() {
        assert!((a - b).abs() < 1e-5, "entry {i}: {a} vs {b}");
    }
    // The goal test agrees with the domain's on the relabelled goal.
    assert!(task.goal_reached(&goal, &goal));
    assert_eq!(
        task.goal_reached(&task.achieved_goal(&o).unwrap(), &goal),
        d2.is_goal(&s)
    );
    assert!(!d2.is_goal(&s));
    let mut near = s2;
    near.block.x += 0.002;
    let mut on = Vec::new();
    d.observe(&near, &mut on);
    assert!(d2.is_goal(&near));
    assert!(task.goal_reached(&task.achieved_goal(&on).unwrap(), &goal));
}

#[test]
fn the_state_lattice_is_one_centimetre_and_six_degrees_unless_configured() {
    let cfg = PushTConfig::default();
    assert_eq!(cfg.key_resolution, 0.01);
    assert!((cfg.yaw_resolution - std::f64::consts::TAU / 60.0).abs() < 1e-15);
    let d = PushTDomain::new(cfg.clone()).unwrap();
    let at = |bx: f64, yaw: f64| PushTState {
        pusher: [0.101, -0.2],
        block: Pose2::new(bx, 0.0, yaw),
    };
    // 6 mm apart in x, 4 degrees in yaw, inside one cell: one state.
    assert_eq!(d.state_key(&at(0.001, 0.01)), d.state_key(&at(0.007, 0.01)));
    assert_eq!(
        d.state_key(&at(0.001, 0.01)),
        d.state_key(&at(0.001, 0.01 + 4f64.to_radians()))
    );
    // Across a cell boundary: two.
    assert_ne!(d.state_key(&at(0.007, 0.01)), d.state_key(&at(0.011, 0.01)));
    // The earlier 5 mm / 3 degree lattice tells them apart.
    let fine = PushTDomain::new(PushTConfig {
        key_resolution: 0.005,
        yaw_resolution: std::f64::consts::TAU / 120.0,
        ..cfg
    })
    .unwrap();
    assert_ne!(
        fine.state_key(&at(0.001, 0.01)),
        fine.state_key(&at(0.007, 0.01))
    );
    assert_ne!(
        fine.state_key(&at(0.001, 0.01)),
        fine.state_key(&at(0.001, 0.01 + 4f64.to_radians()))
    );
}

/// The one validity rule's depths: the block up to the 3 mm tolerance beyond a wall, into a box
/// or a disc, and the pusher up to it into the block are valid; past it each is its own
/// violation, by the exact depth.
#[test]
fn the_validity_rule_measures_each_penetration_exactly() {
    use pachs::domain::pusht::Violation;
    let base = PushTConfig::default();
    let d = PushTDomain::new(base.clone()).unwrap();
    let ws = base.workspace;
    // At yaw 0 the crossbar's left edge is at x - 0.1: put it 2 mm, then 4 mm, past the wall.
    let at = |dx: f64| PushTState {
        pusher: [0.0, 0.25],
        block: Pose2::new(ws[0] + 0.1 - dx, 0.0, 0.0),
    };
    assert_eq!(d.violation(&at(0.002)), None);
    match d.violation(&at(0.004)) {
        Some(Violation::BlockInWall(x)) => assert!((x - 0.004).abs() < 1e-9, "{x}"),
        v => panic!("{v:?}"),
    }
    // A box whose right face is 2 mm, then 4 mm, inside the crossbar's left edge.
    let block = Pose2::new(-0.15, 0.0, 0.0);
    for (depth, ok) in [(0.002, true), (0.004, false)] {
        let o = Obstacle2::Box {
            center: [-0.25 - 0.01 + depth, -0.0375],
            half: [0.01, 0.01],
            yaw: 0.0,
        };
        let dd = PushTDomain::new(PushTConfig {
            obstacles: vec![o],
            start: PushTState {
                pusher: [0.0, 0.25],
                block: Pose2::new(-0.15, 0.1, 0.0),
            },
            ..base.clone()
        })
        .unwrap();
        let s = PushTState {
            pusher: [0.0, 0.25],
            block,
        };
        match (dd.violation(&s), ok) {
            (None, true) => {}
            (Some(Violation::BlockInObstacle(0, x)), false) => {
                assert!((x - depth).abs() < 1e-9, "{x}")
            }
            (v, _) => panic!("box {depth}: {v:?}"),
        }
        // A disc as deep.
        let disc = Obstacle2::Disc {
            center: [-0.25 - 0.01 + depth, -0.0375],
            radius: 0.01,
        };
        let dd = PushTDomain::new(PushTConfig {
            obstacles: vec![disc],
            ..dd.config().clone()
        })
        .unwrap();
        assert_eq!(dd.violation(&s).is_none(), ok, "disc {depth}");
    }
    // The pusher 2 mm, then 4 mm, into the block (radius 10 mm: its centre 8 and 6 mm away).
    let below = |gap: f64| PushTState {
        pusher: [-0.15, -0.0625 - gap],
        block,
    };
    assert_eq!(d.violation(&below(0.008)), None);
    assert!(matches!(
        d.violation(&below(0.006)),
        Some(Violation::PusherInBlock(_))
    ));
    assert!(d.check_start(&below(0.006)).is_err());
}

/// Every successor the model accepts satisfies the validity rule (so it can start a search):
/// random pushes from random contact states, near walls and obstacles.
#[test]
fn every_accepted_edge_ends_in_a_valid_start() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut accepted = 0;
    for id in 0..6 {
        let d = PushTDomain::new(instance(Variant::Obstacles, id)).unwrap();
        let mut s = d.start();
        for _ in 0..150 {
            let to = [s.block.x - s.pusher[0], s.block.y - s.pusher[1]];
            let n = (to[0] * to[0] + to[1] * to[1]).sqrt().max(1e-9);
            let a = if rng.random_bool(0.6) {
                [(to[0] / n) as f32, (to[1] / n) as f32]
            } else {
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
            };
            let t = d.evaluate(&s, &a);
            if t.valid {
                accepted += 1;
                d.check_start(&t.next).unwrap();
                s = t.next;
            }
        }
    }
    assert!(accepted > 300, "{accepted} edges accepted");
}
