//! `pachs bench train`: SAC updates per second (the shipped runs' shapes: Panda observation
//! and action sizes, two hidden layers) by batch size.

use super::shared::print_json;
use pachs::models::machine_description;
use pachs::policy::backend::BackendChoice;
use pachs::policy::sac::SacConfig;
use serde_json::json;

/// Flags of `pachs bench train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Timed updates per configuration.
    #[arg(long, default_value_t = 200)]
    updates: usize,
    /// Batch sizes.
    #[arg(long, value_delimiter = ',', default_value = "64,256")]
    batches: Vec<usize>,
    /// Hidden width (two layers).
    #[arg(long, default_value_t = 256)]
    hidden: usize,
    /// Backend: cpu (flex), ndarray (with `--features ndarray`), wgpu.
    #[arg(long, default_value = "cpu")]
    backend: String,
}

/// Runs `pachs bench train`: 10 warm-up updates, then `--updates` timed ones per batch size.
pub(crate) fn bench_train(args: &TrainArgs) -> Result<(), String> {
    let (json_out, updates, batches, hidden, backend) = (
        args.json,
        args.updates,
        &args.batches[..],
        args.hidden,
        args.backend.as_str(),
    );
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    let dev = pachs::policy::backend::select(backend).map_err(|e| e.to_string())?;
    use pachs::train::learner::{Learner, SacHyper};
    use pachs::train::{random_transitions, tasks::PandaShelfTask, TrainConfig};
    if updates == 0 || batches.contains(&0) || hidden == 0 {
        return Err("--updates, --batches and --hidden must be positive".into());
    }
    let cfg = TrainConfig::for_task("panda-shelf").map_err(|e| e.to_string())?;
    let data = random_transitions(&PandaShelfTask::default(), &cfg, 4096, 1);
    let mut rows = Vec::new();
    for &b in batches {
        let sac = SacConfig {
            obs_dim: 16,
            act_dim: 7,
            actor_hidden: vec![hidden; 2],
            critic_hidden: vec![hidden; 2],
            ..SacConfig::default()
        };
        let hp = SacHyper {
            batch_size: b,
            ..SacHyper::default()
        };
        let mut learner = Learner::new(sac, hp, &dev.device, 1);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(2);
        let batches: Vec<_> = (0..updates + 10)
            .map(|_| data.sample(b, &mut rng))
            .collect();
        for batch in &batches[..10] {
            learner.update(batch);
        }
        let t = std::time::Instant::now();
        for batch in &batches[10..] {
            learner.update(batch);
        }
        let secs = t.elapsed().as_secs_f64();
        rows.push(json!({
            "batch": b,
            "hidden": [hidden, hidden],
            "updates": updates,
            "updates_per_s": updates as f64 / secs,
            "ms_per_update": 1e3 * secs / updates as f64,
        }));
    }
    let report = json!({
        "backend": dev.name,
        "machine": machine_description(),
        "what": "one SAC update = TD target (actor + 2 target critics), twin-critic step, actor step through the critics, temperature step, Polyak update",
        "rows": rows,
    });
    if json_out {
        print_json(&report);
    } else {
        for r in report["rows"].as_array().expect("rows") {
            println!(
                "batch {}: {:.1} updates/s ({:.2} ms per update)",
                r["batch"],
                r["updates_per_s"].as_f64().unwrap_or(0.0),
                r["ms_per_update"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}
