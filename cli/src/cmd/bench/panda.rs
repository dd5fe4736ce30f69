//! `pachs bench panda`: microseconds per configuration check and per edge check of the Panda
//! (FK + all spheres against the shelf), and optionally the algorithms on its test set.

use super::shared::{best_of, print_json, tally_row, Tally};
use pachs::domain::panda::collision::CollisionChecker;
use pachs::domain::panda::kinematics::forward;
use pachs::domain::panda::proposer::PandaHandProposer;
use pachs::domain::panda::shelf;
use pachs::domain::panda::shelf::ShelfConfig;
use pachs::domain::panda::PandaDomain;
use pachs::policy::Locked;
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use pachs::search::Budget;
use serde_json::json;

/// Flags of `pachs bench panda`.
#[derive(clap::Args)]
pub struct PandaArgs {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Configurations to time.
    #[arg(long, default_value_t = 20_000)]
    n: usize,
    /// Also run PACHS (field critic), PACHS (obstacle-blind critic), ePA*SE and the single
    /// rollout on the first N instances of the fixed test set (100k-edge budget each).
    #[arg(long, default_value_t = 0)]
    instances: u64,
}

/// Runs `pachs bench panda`.
pub(crate) fn bench_panda(args: &PandaArgs) -> Result<(), String> {
    let (json, n, instances) = (args.json, args.n, args.instances);
    use rand::{Rng, SeedableRng};
    let shelf_cfg = ShelfConfig::default();
    let inst = shelf::instance(&shelf_cfg, &CollisionChecker::new(&shelf_cfg.scene()), 0);
    let domain = PandaDomain::shelf(&shelf_cfg, &inst).map_err(|e| e.to_string())?;
    let checker = domain.checker();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    use pachs::domain::panda::kinematics::{Q_MAX, Q_MIN};
    let qs: Vec<[f64; 7]> = (0..n.max(1))
        .map(|_| std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i])))
        .collect();
    let acts: Vec<Vec<f32>> = (0..n.max(1))
        .map(|_| (0..7).map(|_| rng.random_range(-1.0f32..1.0)).collect())
        .collect();
    let (t_cfg, valid) = best_of(5, || qs.iter().filter(|q| checker.is_valid(q)).count());
    let (t_cfg_ref, valid_ref) = best_of(5, || {
        qs.iter().filter(|q| checker.is_valid_reference(q)).count()
    });
    let (t_fk, _) = best_of(5, || {
        qs.iter()
            .map(|q| forward(q).tcp.translation.x as usize)
            .sum::<usize>()
    });
    // Edges from valid configurations only (a realistic search never starts an edge in collision).
    let valid_qs: Vec<&[f64; 7]> = qs.iter().filter(|q| checker.is_valid(q)).collect();
    let (t_edge, valid_edges) = best_of(5, || {
        valid_qs
            .iter()
            .zip(&acts)
            .filter(|(q, a)| pachs::domain::Domain::evaluate(&domain, q, a).valid)
            .count()
    });
    // The same edges, every configuration through the scalar reference, in the old order (the
    // far end, then the interior from the start).
    let cfg = domain.config().clone();
    let (t_edge_ref, valid_edges_ref) = best_of(5, || {
        valid_qs
            .iter()
            .zip(&acts)
            .filter(|(q, a)| {
                let b: [f64; 7] =
                    std::array::from_fn(|i| q[i] + (a[i] as f64).clamp(-1.0, 1.0) * cfg.max_step);
                let max = (0..7).map(|i| (b[i] - q[i]).abs()).fold(0.0, f64::max);
                let n = ((max / cfg.check_resolution).ceil() as usize).max(1);
                checker.is_valid_reference(&b)
                    && (1..n).all(|k| {
                        let t = k as f64 / n as f64;
                        let c: [f64; 7] = std::array::from_fn(|i| q[i] + t * (b[i] - q[i]));
                        checker.is_valid_reference(&c)
                    })
            })
            .count()
    });
    let m = valid_qs.len().max(1) as f64;
    let algos = if instances > 0 {
        algorithm_rows(&shelf_cfg, instances)?
    } else {
        Vec::new()
    };
    let out = json!({
        "algorithms": algos,
        "configurations": qs.len(),
        "valid_fraction": valid as f64 / qs.len() as f64,
        "fk_us": 1e6 * t_fk / qs.len() as f64,
        "config_check_us": 1e6 * t_cfg / qs.len() as f64,
        "config_check_reference_us": 1e6 * t_cfg_ref / qs.len() as f64,
        "valid_fraction_reference": valid_ref as f64 / qs.len() as f64,
        "edge_check_us": 1e6 * t_edge / m,
        "edge_check_reference_us": 1e6 * t_edge_ref / m,
        "edge_valid_fraction": valid_edges as f64 / m,
        "edge_valid_fraction_reference": valid_edges_ref as f64 / m,
        "spheres": pachs::domain::panda::spheres::ARM_SPHERES.len(),
        "obstacles": domain.scene().obstacles.len(),
        "self_pairs": checker.self_pair_count(),
        "note": "random configurations within the limits against the shelf scene; best of 5 passes; edges are 0.05 rad max-norm steps checked every 0.01 rad; config_check_us and edge_check_us are the vectorised f32 checks the domain runs, the *_reference_us the scalar f64 checks they are tested against (the reference edge in the old order: far end, then from the start)",
    });
    if json {
        print_json(&out);
    } else {
        println!(
            "FK {:.2} us, configuration check {:.2} us (scalar reference {:.2} us), edge check {:.2} us (reference {:.2} us), {} spheres",
            out["fk_us"].as_f64().unwrap_or(0.0),
            out["config_check_us"].as_f64().unwrap_or(0.0),
            out["config_check_reference_us"].as_f64().unwrap_or(0.0),
            out["edge_check_us"].as_f64().unwrap_or(0.0),
            out["edge_check_reference_us"].as_f64().unwrap_or(0.0),
            out["spheres"]
        );
        for a in &algos {
            println!("{}: solved {}/{}, {:.2} edges/expansion, {:.0} edges per instance, {:.3} s per instance", a["algorithm"].as_str().unwrap_or(""), a["solved"], a["instances"], a["edges_per_expansion"].as_f64().unwrap_or(0.0), a["mean_edges_evaluated"].as_f64().unwrap_or(0.0), a["mean_planning_time_s"].as_f64().unwrap_or(0.0));
        }
    }
    Ok(())
}

/// PACHS with the field critic and with the obstacle-blind one, ePA*SE and the single rollout
/// with the hand-made proposer on the first `instances` of the shelf's test set (100k edges
/// each): one row per algorithm.
fn algorithm_rows(
    shelf_cfg: &ShelfConfig,
    instances: u64,
) -> Result<Vec<serde_json::Value>, String> {
    let mut algos = Vec::new();
    let set = shelf::test_set(shelf_cfg, instances);
    let bar = indicatif::ProgressBar::new(4 * instances);
    for (label, algo, field) in [
        ("pachs-field-critic", Algorithm::Pachs, true),
        ("pachs-euclidean-critic", Algorithm::Pachs, false),
        ("epase", Algorithm::Epase, false),
        ("single-rollout", Algorithm::SingleRollout, true),
    ] {
        let mut tally = Tally::default();
        for inst in &set {
            let d = PandaDomain::shelf(shelf_cfg, inst).map_err(|e| e.to_string())?;
            let p = Locked::new(if field {
                PandaHandProposer::for_domain(&d)
            } else {
                PandaHandProposer::new(d.config().clone())
            });
            let params = AlgoParams {
                threads: 2,
                w: 5.0,
                ..AlgoParams::default()
            };
            let r = pachs::search::run_algorithm(algo, &params, &d, &p, &Budget::edges(100_000))
                .map_err(|e| e.to_string())?;
            tally.add(&r);
            bar.inc(1);
        }
        algos.push(tally_row(json!({"algorithm": label}), &tally));
    }
    bar.finish_and_clear();
    Ok(algos)
}
