//! The toy domain and its hand-made proposer.

use pachs::domain::toy::{
    point_segment_distance, Disc, ToyConfig, ToyDomain, ToyProposer, ToyState,
};
use pachs::domain::{Domain, MotionPrimitives, StateKey, SyntheticWork};
use pachs::policy::{Locked, ProposeRequest, ProposerHandle};

#[test]
fn segments_that_graze_a_disc_are_invalid_and_clear_ones_valid() {
    let cfg = ToyConfig {
        obstacles: vec![Disc {
            x: 5.0,
            y: 5.0,
            r: 1.0,
        }],
        start: [3.0, 5.0],
        ..ToyConfig::default()
    };
    let d = ToyDomain::new(cfg).unwrap();
    // Both end points are outside the disc, the segment crosses it.
    assert!(!d.segment_free([3.8, 5.0], [6.2, 5.0]));
    // Passes just above it.
    assert!(d.segment_free([3.0, 6.01], [7.0, 6.01]));
    assert!(!d.segment_free([3.0, 5.99], [7.0, 5.99]));
    let s = ToyState { x: 3.6, y: 5.0 };
    let t = d.evaluate(&s, &[1.0, 0.0]);
    assert!(!t.valid, "ends at 4.1, inside the disc");
    let t = d.evaluate(&s, &[-1.0, 0.0]);
    assert!(t.valid);
    assert_eq!(t.next, ToyState { x: 3.1, y: 5.0 });
    assert!((t.cost - 0.5).abs() < 1e-12);
    assert!((point_segment_distance([0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]) - 1.0).abs() < 1e-12);
    assert!((point_segment_distance([3.0, 0.0], [-1.0, 0.0], [1.0, 0.0]) - 2.0).abs() < 1e-12);
}

#[test]
fn leaving_the_box_is_invalid_and_actions_are_clamped() {
    let d = ToyDomain::new(ToyConfig::default()).unwrap();
    let s = ToyState { x: 0.2, y: 5.0 };
    assert!(!d.evaluate(&s, &[-1.0, 0.0]).valid);
    let t = d.evaluate(&ToyState { x: 5.0, y: 5.0 }, &[7.0, -3.0]);
    assert!(t.valid);
    assert_eq!(
        t.next,
        ToyState { x: 5.5, y: 4.5 },
        "clamped to [-1, 1] before scaling"
    );
    assert!((t.cost - 0.5 * 2f64.sqrt()).abs() < 1e-12);
}

#[test]
fn evaluation_is_pure_across_threads_even_with_synthetic_work() {
    let cfg = ToyConfig {
        work: SyntheticWork { iterations: 5_000 },
        ..ToyConfig::cluttered(2, 14)
    };
    let d = ToyDomain::new(cfg).unwrap();
    let s = d.start();
    let actions: Vec<[f32; 2]> = (0..64)
        .map(|i| [((i as f32) * 0.37).sin(), ((i as f32) * 0.91).cos()])
        .collect();
    let reference: Vec<_> = actions.iter().map(|a| d.evaluate(&s, a)).collect();
    std::thread::scope(|sc| {
        for _ in 0..4 {
            sc.spawn(|| {
                let got: Vec<_> = actions.iter().map(|a| d.evaluate(&s, a)).collect();
                assert_eq!(got, reference);
            });
        }
    });
}

#[test]
fn state_keys_quantise_on_the_configured_lattice() {
    let d = ToyDomain::new(ToyConfig {
        key_resolution: 0.5,
        ..ToyConfig::default()
    })
    .unwrap();
    assert_eq!(
        d.state_key(&ToyState { x: 1.24, y: 0.74 }),
        StateKey(vec![2, 1])
    );
    assert_eq!(
        d.state_key(&ToyState { x: 1.0, y: 0.5 }),
        d.state_key(&ToyState { x: 1.49, y: 0.99 })
    );
    assert_ne!(
        d.state_key(&ToyState { x: 1.0, y: 0.5 }),
        d.state_key(&ToyState { x: 1.5, y: 0.5 })
    );
    assert_eq!(StateKey::quantize(&[-0.1], &[1.0]), StateKey(vec![-1]));
    assert_eq!(
        StateKey::quantize(&[f64::NAN], &[1.0]),
        StateKey(vec![i64::MIN])
    );
}

#[test]
fn observation_layout_is_the_documented_contract() {
    let d = ToyDomain::new(ToyConfig::default()).unwrap();
    let mut o = vec![99.0; 3];
    d.observe(&ToyState { x: 2.0, y: 3.0 }, &mut o);
    assert_eq!(o, vec![2.0, 3.0, 9.0, 9.0, 7.0, 6.0]);
    assert_eq!(o.len(), d.observation_dim());
}

#[test]
fn the_proposers_q_is_an_admissible_cost_to_go_in_open_space() {
    let d = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let p = Locked::new(ToyProposer::for_domain(&d));
    let mut o = Vec::new();
    let s = ToyState { x: 2.0, y: 3.0 };
    d.observe(&s, &mut o);
    let props = p
        .propose(&ProposeRequest {
            observations: &o,
            batch: 1,
            k: 16,
            include_mean: true,
            seeds: &[5],
        })
        .unwrap();
    let straight = d.distance_to_goal(&s);
    for j in 0..16 {
        let a = props.action(0, j);
        let t = d.evaluate(&s, a);
        assert!(t.valid);
        // Q(s, a) = c(a) + straight-line distance from the successor: exact in open space.
        let expect = t.cost + d.distance_to_goal(&t.next);
        assert!(
            (props.q(0, j) as f64 - expect).abs() < 1e-4,
            "Q {} vs {expect}",
            props.q(0, j)
        );
        assert!(
            props.q(0, j) as f64 >= straight - 1e-4,
            "no action beats the straight line"
        );
        assert!(a.iter().all(|x| (-1.0..=1.0).contains(x)));
    }
    // The mean action's Q is the straight-line cost-to-go itself.
    assert!((props.q(0, 0) as f64 - straight).abs() < 1e-4);
    // q_values agrees with propose.
    let q = p.q_values(&o, 1, &props.actions, 16).unwrap();
    for (j, qj) in q.iter().enumerate() {
        assert!((qj - props.q(0, j)).abs() < 1e-6);
    }
}

#[test]
fn primitives_have_equal_length_and_the_heuristic_is_zero_at_the_goal() {
    let d = ToyDomain::new(ToyConfig::open_field()).unwrap();
    let prims = d.primitives();
    assert_eq!(prims.len(), 8);
    let s = ToyState { x: 5.0, y: 5.0 };
    for a in &prims {
        let t = d.evaluate(&s, a);
        assert!((t.cost - 0.5).abs() < 1e-6);
    }
    let g = ToyState { x: 9.0, y: 9.1 };
    assert!(d.is_goal(&g));
    assert_eq!(d.heuristic(&g), 0.0);
    assert!(d.heuristic(&s) > 0.0);
}

#[test]
fn instance_generators_are_deterministic_and_the_path_check_tells_apart() {
    assert_eq!(ToyConfig::cluttered(3, 14), ToyConfig::cluttered(3, 14));
    assert_ne!(ToyConfig::cluttered(3, 14), ToyConfig::cluttered(4, 14));
    assert_eq!(ToyConfig::easy(1), ToyConfig::easy(1));
    assert!(ToyDomain::new(ToyConfig::wall_with_gap())
        .unwrap()
        .has_free_path(0.25));
    assert!(!ToyDomain::new(ToyConfig::enclosed_goal())
        .unwrap()
        .has_free_path(0.1));
    // A wall with no gap at all.
    let mut cfg = ToyConfig::wall_with_gap();
    let mut y = 7.5;
    while y <= 10.0 {
        cfg.obstacles.push(Disc { x: 5.0, y, r: 0.4 });
        y += 0.5;
    }
    assert!(!ToyDomain::new(cfg).unwrap().has_free_path(0.1));
}

#[test]
fn synthetic_work_is_calibrated_to_real_time() {
    let w = SyntheticWork::calibrate(std::time::Duration::from_millis(2));
    assert!(w.iterations > 1000);
    assert_ne!(w.run(1), w.run(2));
    assert_eq!(w.run(7), w.run(7));
}

#[test]
fn the_distance_field_critic_knows_about_obstacles() {
    use pachs::domain::toy::DistanceField;
    let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let f = DistanceField::new(&d, 0.1);
    let behind = ToyState { x: 4.0, y: 2.0 }; // in front of the wall, goal straight behind it
    let straight = d.distance_to_goal(&behind);
    let field = f.at([behind.x, behind.y]);
    // The way round the wall's top end (y ~ 7.9) is much longer than the straight line.
    let detour = ((5.0f64 - 4.0).powi(2) + (7.95f64 - 2.0).powi(2)).sqrt()
        + ((9.0f64 - 5.0).powi(2) + (7.95f64 - 2.0).powi(2)).sqrt()
        - 0.3;
    assert!(
        field > 2.0 * straight,
        "field {field} vs straight {straight}"
    );
    assert!(
        field <= detour * 1.01 && field >= detour / 1.09,
        "field {field} vs detour {detour}"
    );
    // Beyond the wall, in open view of the goal, it is the straight line (to the lattice's error).
    let open = [8.0, 3.0];
    let s = ToyState { x: 8.0, y: 3.0 };
    assert!((f.at(open) - d.distance_to_goal(&s)).abs() < 0.1);
    // Inside an obstacle: penalised far above any free point.
    assert!(f.at([5.0, 1.0]) > 30.0);
}

#[test]
fn a_critic_that_knows_the_obstacles_cuts_the_edges_pachs_evaluates() {
    use pachs::search::Budget;
    use pachs::search::{run_algorithm, AlgoParams, Algorithm};
    // Deterministic (one thread, fixed seeds): counts, not times.
    let (mut field_edges, mut blind_edges, mut epase_edges) = (0, 0, 0);
    for seed in 0..6 {
        let d = ToyDomain::new(ToyConfig::trap(seed)).unwrap();
        let prm = AlgoParams {
            threads: 1,
            ..AlgoParams::default()
        };
        let field = Locked::new(ToyProposer::with_distance_field(&d, 0.1));
        let blind = Locked::new(ToyProposer::for_domain(&d));
        let r = run_algorithm(Algorithm::Pachs, &prm, &d, &field, &Budget::edges(100_000)).unwrap();
        assert!(r.outcome.is_solved());
        field_edges += r.stats.edges_evaluated;
        let r = run_algorithm(Algorithm::Pachs, &prm, &d, &blind, &Budget::edges(100_000)).unwrap();
        assert!(r.outcome.is_solved());
        blind_edges += r.stats.edges_evaluated;
        let r = run_algorithm(Algorithm::Epase, &prm, &d, &blind, &Budget::edges(100_000)).unwrap();
        assert!(r.outcome.is_solved());
        epase_edges += r.stats.edges_evaluated;
    }
    assert!(
        field_edges * 3 < epase_edges,
        "field critic {field_edges} vs ePA*SE {epase_edges}"
    );
    assert!(
        field_edges * 3 < blind_edges,
        "field critic {field_edges} vs obstacle-blind critic {blind_edges}"
    );
}
