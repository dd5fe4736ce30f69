//! `pachs bench pusht`: microseconds per PushT edge evaluation (touching, in contact, away from
//! the block), and optionally PACHS, ePA*SE and the single rollout on the fixed test sets.

use super::shared::{best_of, print_json, tally_row, Tally};
use pachs::domain::pusht;
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::PushTDomain;
use pachs::domain::pusht::Variant;
use pachs::policy::Locked;
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use pachs::search::Budget;
use serde_json::json;

/// Flags of `pachs bench pusht`.
#[derive(clap::Args)]
pub struct PushtArgs {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Run PACHS, ePA*SE and the single rollout on the first N instances of every variant.
    #[arg(long, default_value_t = 0)]
    instances: u64,
    /// Edge budget per instance.
    #[arg(long, default_value_t = 50_000)]
    budget: u64,
}

/// A start state and the action pushed from it.
type Edge = (pusht::PushTState, [f32; 2]);

/// Runs `pachs bench pusht`.
pub(crate) fn bench_pusht(args: &PushtArgs) -> Result<(), String> {
    let (json, instances, budget) = (args.json, args.instances, args.budget);
    let domain = PushTDomain::new(pusht::instance(Variant::Fixed, 0)).map_err(|e| e.to_string())?;
    let (near, contact, far) = edge_sets(&domain);
    let (near_us, near_moved) = time_edges(&domain, &near);
    let (contact_us, contact_moved) = time_edges(&domain, &contact);
    let (far_us, _) = time_edges(&domain, &far);
    let algos = if instances > 0 {
        algorithm_rows(instances, budget)?
    } else {
        Vec::new()
    };
    let out = json!({
        "evaluate_us_touching": near_us,
        "evaluate_us_in_contact_every_substep": contact_us,
        "fraction_of_contact_pushes_that_moved_the_block": contact_moved,
        "evaluate_us_not_touching": far_us,
        "fraction_of_touching_pushes_that_moved_the_block": near_moved,
        "substeps": domain.config().physics.substeps,
        "budget_per_instance": budget,
        "algorithms": algos,
        "note": "in contact: the pusher starts 1 mm from the block and pushes into it; touching: the pusher starts 1-3 cm from the block and pushes at it (rapier2d runs); not touching: the move stays clear of the block (no physics); best of 3 passes over 2000 edges",
    });
    if json {
        print_json(&out);
    } else {
        println!("evaluate: {contact_us:.1} us pushing from contact, {near_us:.1} us reaching the block within the step (physics), {far_us:.2} us away from it");
        for a in &algos {
            println!(
                "{} {}: solved {}/{}, {:.2} edges/expansion, {:.0} edges per instance",
                a["variant"].as_str().unwrap_or(""),
                a["algorithm"].as_str().unwrap_or(""),
                a["solved"],
                a["instances"],
                a["edges_per_expansion"].as_f64().unwrap_or(0.0),
                a["mean_edges_evaluated"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}

/// The three sets of 2,000 timed edges on `domain`'s start block, drawn from one seeded
/// generator in this order: touching (the pusher 1-3 cm away, pushing at the block), in
/// contact (1 mm away, pushing into it), far (the move stays clear of it).
fn edge_sets(domain: &PushTDomain) -> (Vec<Edge>, Vec<Edge>, Vec<Edge>) {
    use pachs::domain::Domain;
    use rand::{Rng, SeedableRng};
    let b = domain.start().block;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    // States with the pusher touching distance of the block (the physics runs) ...
    let mut near = Vec::new();
    while near.len() < 2000 {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let p = [b.x + 0.13 * a.cos(), b.y + 0.13 * a.sin()];
        let act = [(-(a.cos()) as f32), (-(a.sin()) as f32)];
        if pachs::domain::pusht::geometry::t_signed_distance(&b, p) > 0.012 {
            near.push((
                pusht::PushTState {
                    pusher: p,
                    block: b,
                },
                act,
            ));
        }
    }
    // ... pushes in contact from the first substep (the pusher 1 mm from the block) ...
    let mut contact = Vec::new();
    while contact.len() < 2000 {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let (mut lo, mut hi) = (0.0, 0.3);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if pachs::domain::pusht::geometry::t_signed_distance(
                &b,
                [b.x + mid * a.cos(), b.y + mid * a.sin()],
            ) > 0.011
            {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let p = [b.x + hi * a.cos(), b.y + hi * a.sin()];
        contact.push((
            pusht::PushTState {
                pusher: p,
                block: b,
            },
            [(-(a.cos()) as f32), (-(a.sin()) as f32)],
        ));
    }
    // ... and far from it (the block cannot move; no physics).
    let far: Vec<_> = (0..2000)
        .map(|_| {
            (
                pusht::PushTState {
                    pusher: [0.1, 0.25],
                    block: b,
                },
                [
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..0.0),
                ],
            )
        })
        .collect();
    (near, contact, far)
}

/// Microseconds per edge evaluation over `set` (best of 3 passes) and the fraction of its
/// edges that moved the block.
fn time_edges(domain: &PushTDomain, set: &[Edge]) -> (f64, f64) {
    use pachs::domain::Domain;
    let (best, moved) = best_of(3, || {
        set.iter()
            .filter(|(s, a)| domain.evaluate(s, a).next.block != s.block)
            .count()
    });
    (
        1e6 * best / set.len() as f64,
        moved as f64 / set.len() as f64,
    )
}

/// PACHS, ePA*SE and the single rollout with the hand-made proposer on the first `instances`
/// of every variant's test set: one row per variant and algorithm.
fn algorithm_rows(instances: u64, budget: u64) -> Result<Vec<serde_json::Value>, String> {
    let mut algos = Vec::new();
    let bar = indicatif::ProgressBar::new(3 * 3 * instances);
    for variant in [Variant::Fixed, Variant::Random, Variant::Obstacles] {
        for algo in [Algorithm::Pachs, Algorithm::Epase, Algorithm::SingleRollout] {
            let mut tally = Tally::default();
            for cfg in pusht::test_set(variant, instances) {
                let d = PushTDomain::new(cfg).map_err(|e| e.to_string())?;
                let p = Locked::new(PushTHandProposer::new(d.config()));
                let params = AlgoParams {
                    threads: 2,
                    w: 5.0,
                    horizon: 400,
                    ..AlgoParams::default()
                };
                let r = pachs::search::run_algorithm(algo, &params, &d, &p, &Budget::edges(budget))
                    .map_err(|e| e.to_string())?;
                tally.add(&r);
                bar.inc(1);
            }
            algos.push(tally_row(
                json!({"variant": variant, "algorithm": algo.name()}),
                &tally,
            ));
        }
    }
    bar.finish_and_clear();
    Ok(algos)
}
