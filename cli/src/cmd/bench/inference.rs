//! `pachs bench inference`: actor + twin-critic forward throughput by batch size, per backend,
//! and the dispatcher's overhead against calling the networks directly.

use super::shared::{median, print_json};
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::Dispatcher;
use pachs::policy::dispatch::DispatcherConfig;
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::SacConfig;
use pachs::policy::sac::SacModel;
use pachs::policy::ProposerHandle;
use serde_json::json;

/// Flags of `pachs bench inference`.
#[derive(clap::Args)]
pub struct InferenceArgs {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Backends, comma-separated (cpu, wgpu, fused, auto), timed one after the other in this
    /// run on the same model and adapter, e.g. `fused,wgpu,cpu`.
    #[arg(long, default_value = "cpu")]
    backend: String,
    /// Observation length.
    #[arg(long, default_value_t = 20)]
    obs: usize,
    /// Action dimension.
    #[arg(long, default_value_t = 7)]
    act: usize,
    /// Hidden sizes (actor and critics).
    #[arg(long, value_delimiter = ',', default_value = "256,256,256")]
    hidden: Vec<usize>,
    /// Samples per state.
    #[arg(long, default_value_t = 16)]
    k: usize,
    /// Batch sizes (states).
    #[arg(long, value_delimiter = ',', default_value = "1,8,64,256,1024")]
    batches: Vec<usize>,
    /// LayerNorm in the critics' hidden layers (as in both shipped models).
    #[arg(long)]
    layer_norm: bool,
}

/// Runs `pachs bench inference`: every backend of `--backend` on one model, then the pairs/s
/// of each relative to the first.
pub(crate) fn bench_inference(a: &InferenceArgs) -> Result<(), String> {
    let choices: Vec<BackendChoice> = a
        .backend
        .split(',')
        .map(|b| b.trim().parse())
        .collect::<Result<_, pachs::policy::PolicyError>>()
        .map_err(|e| e.to_string())?;
    let cfg = SacConfig {
        obs_dim: a.obs,
        act_dim: a.act,
        actor_hidden: a.hidden.clone(),
        critic_hidden: a.hidden.clone(),
        critic_layer_norm: a.layer_norm,
        ..SacConfig::default()
    };
    // One model for every backend: its bytes are loaded onto each device.
    let bytes =
        pachs::policy::weights::to_bytes(&SacModel::init(&cfg, &burn::tensor::Device::flex()));
    let mut runs = Vec::new();
    for choice in choices {
        let p = inference_proposer(choice, &bytes)?;
        let run = time_proposer(p, &cfg, a.k, &a.batches)?;
        if !a.json {
            print_run(&run, a.k);
        }
        runs.push(run);
    }
    let ratios = backend_ratios(&runs, &a.batches);
    let out = json!({"config": cfg, "k": a.k, "runs": runs, "ratios": ratios});
    if a.json {
        print_json(&out);
    } else {
        for r in &ratios {
            println!("{r}");
        }
    }
    Ok(())
}

/// The text lines of one backend's run: each batch size, then the dispatcher's costs.
fn print_run(run: &serde_json::Value, k: usize) {
    let name = run["backend"].as_str().unwrap_or("?").to_string();
    for r in run["batches"].as_array().into_iter().flatten() {
        println!(
            "{name}: {} states x {} samples: {:.3} ms, {:.0} pairs/s",
            r["states"],
            k,
            r["ms_per_call"].as_f64().unwrap_or(0.0),
            r["pairs_per_s"].as_f64().unwrap_or(0.0)
        );
    }
    println!(
        "{name}: one request {:.1} us direct, {:.1} us through the dispatcher; 8 clients: {:.1} us per request, mean batch {:.2}",
        run["single_request_us_direct"].as_f64().unwrap_or(0.0),
        run["single_request_us_dispatched"].as_f64().unwrap_or(0.0),
        run["eight_clients_us_per_request"].as_f64().unwrap_or(0.0),
        run["eight_clients_mean_batch"].as_f64().unwrap_or(0.0)
    );
}

/// Pairs/s of each backend relative to the first, batch by batch.
fn backend_ratios(runs: &[serde_json::Value], batches: &[usize]) -> Vec<serde_json::Value> {
    runs.iter()
        .skip(1)
        .map(|r| {
            let per: Vec<serde_json::Value> = batches
                .iter()
                .enumerate()
                .map(|(i, b)| {
                    let first = runs[0]["batches"][i]["pairs_per_s"].as_f64().unwrap_or(0.0);
                    let this = r["batches"][i]["pairs_per_s"].as_f64().unwrap_or(f64::NAN);
                    json!({"states": b, "ratio": first / this})
                })
                .collect();
            json!({"first": runs[0]["backend"], "over": r["backend"], "pairs_per_s_ratio": per})
        })
        .collect()
}

/// A proposer for `choice` on the model in `bytes` (fused: the CPU proposer with the fused
/// kernel switched on).
fn inference_proposer(choice: BackendChoice, bytes: &[u8]) -> Result<NetworkProposer, String> {
    use pachs::policy::weights::{load_from_bytes, Layout};
    let on = |c: BackendChoice| -> Result<NetworkProposer, String> {
        let dev = pachs::policy::backend::select(c).map_err(|e| e.to_string())?;
        let (m, cfg) =
            load_from_bytes(bytes, Layout::Pachs, None, &dev.device).map_err(|e| e.to_string())?;
        Ok(NetworkProposer::new(m, cfg, None, dev))
    };
    match choice {
        #[cfg(feature = "wgpu")]
        BackendChoice::Fused => {
            let mut p = on(BackendChoice::Cpu)?;
            p.use_fused().map_err(|e| e.to_string())?;
            Ok(p)
        }
        #[cfg(not(feature = "wgpu"))]
        BackendChoice::Fused => {
            Err("this build has no fused kernel (build with `--features wgpu`)".into())
        }
        other => on(other),
    }
}

/// A lone request's round trip through the dispatcher to a proposer that does nothing (zeros):
/// the dispatcher's own cost (two channel hops, the batching decision, the copies), median of
/// 2,000 requests, microseconds.
fn dispatcher_round_trip_us(obs_dim: usize, act_dim: usize, k: usize) -> Result<f64, String> {
    use pachs::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
    struct Zeros(usize, usize);
    impl Proposer for Zeros {
        fn name(&self) -> &str {
            "zeros"
        }
        fn observation_dim(&self) -> usize {
            self.0
        }
        fn action_dim(&self) -> usize {
            self.1
        }
        fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
            Ok(Proposals {
                batch: req.batch,
                k: req.k,
                action_dim: self.1,
                actions: vec![0.0; req.batch * req.k * self.1],
                q: vec![0.0; req.batch * req.k],
            })
        }
        fn q_values(
            &mut self,
            _: &[f32],
            b: usize,
            _: &[f32],
            n: usize,
        ) -> Result<Vec<f32>, PolicyError> {
            Ok(vec![0.0; b * n])
        }
    }
    let d = Dispatcher::spawn(DispatcherConfig::default(), move || {
        Ok(Zeros(obs_dim, act_dim))
    })
    .map_err(|e| e.to_string())?;
    let obs = vec![0.1f32; obs_dim];
    let mut times = Vec::with_capacity(2000);
    for i in 0..2100u64 {
        let t0 = std::time::Instant::now();
        d.propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k,
            include_mean: true,
            seeds: &[i],
        })
        .map_err(|e| e.to_string())?;
        if i >= 100 {
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    Ok(median(&times))
}

/// Pairs/s by batch size, and the dispatcher's cost for one request and for 8 clients.
fn time_proposer(
    mut p: NetworkProposer,
    cfg: &SacConfig,
    k: usize,
    batches: &[usize],
) -> Result<serde_json::Value, String> {
    use pachs::policy::{ProposeRequest, Proposer};
    let obs_dim = cfg.obs_dim;
    let name = p.name().to_string();
    let mut rows = Vec::new();
    for &b in batches {
        let obs: Vec<f32> = (0..b * obs_dim).map(|i| (i as f32 * 0.013).sin()).collect();
        let seeds: Vec<u64> = (0..b as u64).collect();
        let req = ProposeRequest {
            observations: &obs,
            batch: b,
            k,
            include_mean: true,
            seeds: &seeds,
        };
        p.propose(&req).map_err(|e| e.to_string())?; // warm up (and compile, on wgpu)
                                                     // At least 3 calls and about a second per cell.
        let t0 = std::time::Instant::now();
        let mut reps = 0usize;
        while reps < 3 || (t0.elapsed().as_secs_f64() < 1.0 && reps < 2000) {
            p.propose(&req).map_err(|e| e.to_string())?;
            reps += 1;
        }
        let per = t0.elapsed().as_secs_f64() / reps as f64;
        rows.push(json!({"states": b, "k": k, "calls": reps, "ms_per_call": per * 1e3, "pairs_per_s": (b * k) as f64 / per}));
    }
    // Dispatcher overhead: single-state requests, direct vs through the dispatcher (1 client).
    let obs: Vec<f32> = (0..obs_dim).map(|i| i as f32 * 0.1).collect();
    let all_seeds: Vec<u64> = (0..8_000).collect();
    let one = |i: u64| ProposeRequest {
        observations: &obs,
        batch: 1,
        k,
        include_mean: true,
        seeds: &all_seeds[i as usize..i as usize + 1],
    };
    let n = 300;
    let t0 = std::time::Instant::now();
    for i in 0..n {
        p.propose(&one(i)).map_err(|e| e.to_string())?;
    }
    let direct = t0.elapsed().as_secs_f64() / n as f64;
    let d =
        Dispatcher::spawn(DispatcherConfig::default(), move || Ok(p)).map_err(|e| e.to_string())?;
    d.propose(&one(0)).map_err(|e| e.to_string())?;
    let t0 = std::time::Instant::now();
    for i in 0..n {
        d.propose(&one(i)).map_err(|e| e.to_string())?;
    }
    let via = t0.elapsed().as_secs_f64() / n as f64;
    // 8 clients at once: the dispatcher folds them into batches.
    d.reset_stats();
    let t0 = std::time::Instant::now();
    std::thread::scope(|s| {
        for w in 0..8u64 {
            let (d, one) = (&d, &one);
            s.spawn(move || {
                for i in 0..n / 8 {
                    let _ = d.propose(&one(w * 1000 + i));
                }
            });
        }
    });
    let eight = t0.elapsed().as_secs_f64() / (8 * (n / 8)) as f64;
    let st = d.stats();
    drop(d);
    let noop = dispatcher_round_trip_us(obs_dim, cfg.act_dim, k)?;
    Ok(json!({
        "noop_dispatcher_round_trip_us": noop,
        "backend": name, "batches": rows,
        "single_request_us_direct": direct * 1e6, "single_request_us_dispatched": via * 1e6,
        "dispatcher_overhead_us": (via - direct) * 1e6,
        "eight_clients_us_per_request": eight * 1e6, "eight_clients_mean_batch": st.mean_batch(),
    }))
}
