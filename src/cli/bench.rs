//! `pachs bench`: benchmarks that print JSON.

use super::plan::network_dispatcher;
use crate::domain::panda::collision::CollisionChecker;
use crate::domain::panda::kinematics::forward;
use crate::domain::panda::proposer::PandaHandProposer;
use crate::domain::panda::shelf;
use crate::domain::panda::shelf::ShelfConfig;
use crate::domain::panda::PandaDomain;
use crate::domain::pusht;
use crate::domain::pusht::proposer::PushTHandProposer;
use crate::domain::pusht::PushTDomain;
use crate::domain::pusht::Variant;
use crate::domain::DomainKind;
use crate::domain::MotionPrimitives;
use crate::experiments::threads;
use crate::models::card_search;
use crate::models::check_model_for;
use crate::models::machine_description;
use crate::models::shipped_weights;
use crate::policy::backend::BackendChoice;
use crate::policy::dispatch::Dispatcher;
use crate::policy::dispatch::DispatcherConfig;
use crate::policy::network::NetworkProposer;
use crate::policy::sac::SacConfig;
use crate::policy::sac::SacModel;
use crate::policy::Locked;
use crate::policy::ProposerHandle;
use crate::search::AlgoParams;
use crate::search::Algorithm;
use crate::search::Budget;
use clap::Subcommand;
use serde_json::json;

#[derive(Subcommand)]
/// `pachs bench` subcommands.
pub enum BenchCommand {
    /// Load test of `pachs serve`: a server on loopback, N requests from M client threads
    /// over HTTP; latency percentiles, status counts, the shared dispatchers' batches.
    #[cfg(feature = "serve")]
    Serve(crate::cli::reliability::LoadArgs),
    /// Wall-clock limits: how far past its limit each search returns, per domain.
    Overshoot(crate::cli::reliability::OvershootArgs),
    /// Many threads on one planner with a watchdog: no deadlock, every solved plan replays,
    /// every answer compared with a lone run of its request.
    Stress(crate::cli::reliability::StressArgs),
    /// A trained model on a domain's test instances: its single rollout, parallel rollouts,
    /// beam search, PACHS with its critic, PACHS with the critic off (w = 0), and ePA*SE for
    /// reference, every one to the same edge budget.
    Trained {
        /// Domain: panda-shelf or pusht.
        #[arg(long)]
        domain: String,
        /// Weights (default: the shipped model of the domain).
        #[arg(long)]
        weights: Option<std::path::PathBuf>,
        /// PushT variant.
        #[arg(long, default_value = "fixed")]
        variant: String,
        /// Test instances.
        #[arg(long, default_value_t = 100)]
        instances: usize,
        /// Edge budget per search (every algorithm).
        #[arg(long, default_value_t = 100_000)]
        budget: u64,
        /// Heuristic weight of PACHS (default: the card's `search.w`, else 5).
        #[arg(long, allow_hyphen_values = true)]
        w: Option<f64>,
        /// Actions per PACHS expansion and samples per beam state (ePA*SE expands the domain's
        /// motion primitives).
        #[arg(long, default_value_t = crate::search::AlgoParams::default().k)]
        k: usize,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Multiplier of the actor's sampling standard deviation (default: the card's, else 1).
        #[arg(long, allow_hyphen_values = true)]
        std_scale: Option<f32>,
        /// PACHS step cost added to g (default: the card's, else 0).
        #[arg(long, allow_hyphen_values = true)]
        step_cost: Option<f64>,
        /// PACHS progressive-widening rounds (default: the card's, else 0).
        #[arg(long)]
        widen: Option<u32>,
        /// PACHS epsilon-greedy exploration: the probability in [0, 1] of taking a random edge
        /// of OPEN instead of the best.
        #[arg(long, default_value_t = 0.0)]
        epsilon: f64,
        /// PushT: the duplicate-detection lattice's cell in metres (pusher and block position;
        /// default: the domain's, 0.01).
        #[arg(long)]
        key_resolution: Option<f64>,
        /// PushT: the lattice's cell in block yaw, radians (default: the domain's, 2 pi / 60).
        #[arg(long)]
        yaw_resolution: Option<f64>,
        /// Comma-separated subset of: single-rollout, parallel-rollout, beam, pachs,
        /// pachs-critic-off, epase (default: all).
        #[arg(long)]
        algos: Option<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// SAC updates per second on the CPU backend (the shipped runs' shapes: Panda observation
    /// and action sizes, 256-256 networks, batch 256).
    Train {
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
    },
    /// Actor + twin-critic forward throughput ((state, action) pairs per second) by batch size,
    /// and the dispatcher's overhead against calling the networks directly.
    Inference {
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
    },
    /// Microseconds per PushT edge evaluation (one action, 10 physics substeps), and optionally
    /// success of the algorithms on the fixed test sets.
    Pusht {
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Run PACHS, ePA*SE and the single rollout on the first N instances of every variant.
        #[arg(long, default_value_t = 0)]
        instances: u64,
        /// Edge budget per instance.
        #[arg(long, default_value_t = 50_000)]
        budget: u64,
    },
    /// Microseconds per configuration check and per edge check of the Panda (FK + all spheres
    /// against the shelf), on random configurations.
    Panda {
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
    },
    /// Asynchronous vs blocking expansions: PACHS's edges/s, mean dispatcher batch, planning
    /// time and success by threads, in-flight bound and an added proposer latency (a stand-in
    /// for a GPU round trip), on the shipped models' test sets or the toy domain.
    Async(AsyncBench),
    /// Edges evaluated per second at 1, 2, 4 threads (1 ms of CPU work per edge), and edges
    /// per expansion of PACHS vs ePA*SE.
    Threads {
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Thread counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        threads: Vec<usize>,
        /// CPU work per edge, milliseconds.
        #[arg(long, default_value_t = 1.0)]
        work_ms: f64,
        /// Edge budget per throughput run.
        #[arg(long, default_value_t = 400)]
        edges: u64,
        /// Runs per thread count (best kept).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Toy instances for the edges-per-expansion comparison.
        #[arg(long, default_value_t = 20)]
        instances: u64,
    },
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn bench_inference(
    json_out: bool,
    backends: &str,
    obs_dim: usize,
    act_dim: usize,
    hidden: Vec<usize>,
    k: usize,
    batches: Vec<usize>,
    layer_norm: bool,
) -> Result<(), String> {
    let choices: Vec<BackendChoice> = backends
        .split(',')
        .map(|b| b.trim().parse())
        .collect::<Result<_, crate::policy::PolicyError>>()
        .map_err(|e| e.to_string())?;
    let cfg = SacConfig {
        obs_dim,
        act_dim,
        actor_hidden: hidden.clone(),
        critic_hidden: hidden,
        critic_layer_norm: layer_norm,
        ..SacConfig::default()
    };
    // One model for every backend: its bytes are loaded onto each device.
    let bytes =
        crate::policy::weights::to_bytes(&SacModel::init(&cfg, &burn::tensor::Device::flex()));
    let mut runs = Vec::new();
    for choice in choices {
        let p = inference_proposer(choice, &bytes)?;
        let run = time_proposer(p, &cfg, k, &batches)?;
        if !json_out {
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
        runs.push(run);
    }
    // Pairs/s of each backend relative to the first, batch by batch.
    let ratios: Vec<serde_json::Value> = runs
        .iter()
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
        .collect();
    let out = json!({"config": cfg, "k": k, "runs": runs, "ratios": ratios});
    if json_out {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        for r in &ratios {
            println!("{r}");
        }
    }
    Ok(())
}

fn inference_proposer(choice: BackendChoice, bytes: &[u8]) -> Result<NetworkProposer, String> {
    use crate::policy::weights::{load_from_bytes, Layout};
    let on = |c: BackendChoice| -> Result<NetworkProposer, String> {
        let dev = crate::policy::backend::select(c).map_err(|e| e.to_string())?;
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
    use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer};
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
    use crate::policy::{ProposeRequest, Proposer};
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

/// What a bench accumulates over a set of searches with one algorithm.
#[derive(Default)]
pub(crate) struct Tally {
    instances: u64,
    solved: u64,
    /// Indices (in the order searched) of the solved instances.
    solved_instances: Vec<u64>,
    edges: u64,
    expansions: u64,
    cost_solved: f64,
    time_s: f64,
    /// Planning time of every search, seconds.
    times: Vec<f64>,
    /// Edges taken at random instead of the best (PACHS with epsilon-greedy OPEN).
    random_picks: u64,
}

impl Tally {
    fn add<S>(&mut self, r: &crate::SearchReport<S>) {
        if r.outcome.is_solved() {
            self.solved_instances.push(self.instances);
        }
        self.instances += 1;
        self.solved += r.outcome.is_solved() as u64;
        self.edges += r.stats.edges_evaluated;
        self.expansions += r.stats.expansions;
        self.time_s += r.stats.wall_time_s;
        self.times.push(r.stats.wall_time_s);
        self.random_picks += r.stats.random_picks;
        if r.outcome.is_solved() {
            self.cost_solved += r.outcome.plan().cost();
        }
    }

    /// `solved`, `instances`, `edges_per_expansion`, `mean_edges_evaluated`,
    /// `mean_planning_time_s`, `mean_cost_solved` (null when nothing was solved),
    /// `solved_instances`, `random_picks` (summed over the searches).
    fn json(&self) -> serde_json::Value {
        let n = self.instances.max(1) as f64;
        json!({
            "solved": self.solved,
            "solved_instances": self.solved_instances,
            "instances": self.instances,
            "edges_per_expansion": self.edges as f64 / self.expansions.max(1) as f64,
            "mean_edges_evaluated": self.edges as f64 / n,
            "mean_planning_time_s": self.time_s / n,
            "median_planning_time_s": median(&self.times),
            "mean_cost_solved": (self.solved > 0).then(|| self.cost_solved / self.solved as f64),
            "random_picks": self.random_picks,
        })
    }
}

/// The median of `v` (0 when empty).
pub(crate) fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// `tally.json()` with extra fields in front.
pub(crate) fn tally_row(extra: serde_json::Value, tally: &Tally) -> serde_json::Value {
    let mut row = extra;
    if let (Some(r), serde_json::Value::Object(t)) = (row.as_object_mut(), tally.json()) {
        r.extend(t);
    }
    row
}

pub(crate) fn bench_pusht(json: bool, instances: u64, budget: u64) -> Result<(), String> {
    use crate::domain::Domain;
    use rand::{Rng, SeedableRng};
    let domain = PushTDomain::new(pusht::instance(Variant::Fixed, 0)).map_err(|e| e.to_string())?;
    let b = domain.start().block;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    // States with the pusher touching distance of the block (the physics runs) ...
    let mut near = Vec::new();
    while near.len() < 2000 {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let p = [b.x + 0.13 * a.cos(), b.y + 0.13 * a.sin()];
        let act = [(-(a.cos()) as f32), (-(a.sin()) as f32)];
        if crate::domain::pusht::geometry::t_signed_distance(&b, p) > 0.012 {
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
            if crate::domain::pusht::geometry::t_signed_distance(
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
    let time = |set: &[(pusht::PushTState, [f32; 2])]| {
        let mut best = f64::INFINITY;
        let mut moved = 0;
        for _ in 0..3 {
            let t0 = std::time::Instant::now();
            moved = set
                .iter()
                .filter(|(s, a)| domain.evaluate(s, a).next.block != s.block)
                .count();
            best = best.min(t0.elapsed().as_secs_f64());
        }
        (
            1e6 * best / set.len() as f64,
            moved as f64 / set.len() as f64,
        )
    };
    let (near_us, near_moved) = time(&near);
    let (contact_us, contact_moved) = time(&contact);
    let (far_us, _) = time(&far);
    let mut algos = Vec::new();
    if instances > 0 {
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
                    let r =
                        crate::search::run_algorithm(algo, &params, &d, &p, &Budget::edges(budget))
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
    }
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
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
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

pub(crate) fn bench_panda(json: bool, n: usize, instances: u64) -> Result<(), String> {
    use rand::{Rng, SeedableRng};
    let shelf_cfg = ShelfConfig::default();
    let inst = shelf::instance(&shelf_cfg, &CollisionChecker::new(&shelf_cfg.scene()), 0);
    let domain = PandaDomain::shelf(&shelf_cfg, &inst).map_err(|e| e.to_string())?;
    let checker = domain.checker();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    use crate::domain::panda::kinematics::{Q_MAX, Q_MIN};
    let qs: Vec<[f64; 7]> = (0..n.max(1))
        .map(|_| std::array::from_fn(|i| rng.random_range(Q_MIN[i]..Q_MAX[i])))
        .collect();
    let acts: Vec<Vec<f32>> = (0..n.max(1))
        .map(|_| (0..7).map(|_| rng.random_range(-1.0f32..1.0)).collect())
        .collect();
    let time = |f: &mut dyn FnMut() -> usize| {
        let mut best = f64::INFINITY;
        let mut count = 0;
        for _ in 0..5 {
            let t0 = std::time::Instant::now();
            count = f();
            best = best.min(t0.elapsed().as_secs_f64());
        }
        (best, count)
    };
    let (t_cfg, valid) = time(&mut || qs.iter().filter(|q| checker.is_valid(q)).count());
    let (t_fk, _) = time(&mut || {
        qs.iter()
            .map(|q| forward(q).tcp.translation.x as usize)
            .sum::<usize>()
    });
    // Edges from valid configurations only (a realistic search never starts an edge in collision).
    let valid_qs: Vec<&[f64; 7]> = qs.iter().filter(|q| checker.is_valid(q)).collect();
    let (t_edge, valid_edges) = time(&mut || {
        valid_qs
            .iter()
            .zip(&acts)
            .filter(|(q, a)| crate::domain::Domain::evaluate(&domain, q, a).valid)
            .count()
    });
    let m = valid_qs.len().max(1) as f64;
    let mut algos = Vec::new();
    if instances > 0 {
        let set = shelf::test_set(&shelf_cfg, instances);
        let bar = indicatif::ProgressBar::new(4 * instances);
        for (label, algo, field) in [
            ("pachs-field-critic", Algorithm::Pachs, true),
            ("pachs-euclidean-critic", Algorithm::Pachs, false),
            ("epase", Algorithm::Epase, false),
            ("single-rollout", Algorithm::SingleRollout, true),
        ] {
            let mut tally = Tally::default();
            for inst in &set {
                let d = PandaDomain::shelf(&shelf_cfg, inst).map_err(|e| e.to_string())?;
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
                let r =
                    crate::search::run_algorithm(algo, &params, &d, &p, &Budget::edges(100_000))
                        .map_err(|e| e.to_string())?;
                tally.add(&r);
                bar.inc(1);
            }
            algos.push(tally_row(json!({"algorithm": label}), &tally));
        }
        bar.finish_and_clear();
    }
    let out = json!({
        "algorithms": algos,
        "configurations": qs.len(),
        "valid_fraction": valid as f64 / qs.len() as f64,
        "fk_us": 1e6 * t_fk / qs.len() as f64,
        "config_check_us": 1e6 * t_cfg / qs.len() as f64,
        "edge_check_us": 1e6 * t_edge / m,
        "edge_valid_fraction": valid_edges as f64 / m,
        "spheres": crate::domain::panda::spheres::ARM_SPHERES.len(),
        "obstacles": domain.scene().obstacles.len(),
        "self_pairs": checker.self_pair_count(),
        "note": "random configurations within the limits against the shelf scene; best of 5 passes; edges are 0.05 rad max-norm steps checked every 0.01 rad",
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        println!(
            "FK {:.2} us, configuration check {:.2} us, edge check {:.2} us",
            out["fk_us"].as_f64().unwrap_or(0.0),
            out["config_check_us"].as_f64().unwrap_or(0.0),
            out["edge_check_us"].as_f64().unwrap_or(0.0)
        );
        for a in &algos {
            println!("{}: solved {}/{}, {:.2} edges/expansion, {:.0} edges per instance, {:.3} s per instance", a["algorithm"].as_str().unwrap_or(""), a["solved"], a["instances"], a["edges_per_expansion"].as_f64().unwrap_or(0.0), a["mean_edges_evaluated"].as_f64().unwrap_or(0.0), a["mean_planning_time_s"].as_f64().unwrap_or(0.0));
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
/// `pachs bench trained` options.
pub(crate) struct TrainedBench {
    domain: String,
    weights: Option<std::path::PathBuf>,
    variant: String,
    instances: usize,
    budget: u64,
    w: Option<f64>,
    k: usize,
    threads: usize,
    std_scale: Option<f32>,
    step_cost: Option<f64>,
    widen: Option<u32>,
    epsilon: f64,
    key_resolution: Option<f64>,
    yaw_resolution: Option<f64>,
    algos: Option<String>,
    json: bool,
}

/// The rows of `bench trained`: label, algorithm, whether the critic is on.
pub(crate) const TRAINED_RUNS: [(&str, Algorithm, bool); 6] = [
    ("single-rollout", Algorithm::SingleRollout, true),
    ("parallel-rollout", Algorithm::ParallelRollout, true),
    ("beam", Algorithm::Beam, true),
    ("pachs", Algorithm::Pachs, true),
    ("pachs-critic-off", Algorithm::Pachs, false),
    ("epase", Algorithm::Epase, true),
];

/// Flags of `pachs bench async`.
#[derive(clap::Args)]
pub struct AsyncBench {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// toy, pusht (fixed goal) or panda-shelf.
    #[arg(long, default_value = "toy")]
    domain: String,
    /// Test instances per configuration.
    #[arg(long, default_value_t = 10)]
    instances: usize,
    /// Edge budget per search.
    #[arg(long, default_value_t = 20_000)]
    budget: u64,
    /// Worker threads, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "2,8,32")]
    threads: Vec<usize>,
    /// In-flight bounds, comma-separated (0: blocking).
    #[arg(long, value_delimiter = ',', default_value = "0,4,16")]
    in_flight: Vec<usize>,
    /// Latency added to every proposer call, microseconds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,200")]
    latency_us: Vec<u64>,
    /// Toy domain: synthetic work per edge (iterations; about 1 ns each).
    #[arg(long, default_value_t = 20_000)]
    work: u64,
}

fn bench_async(b: &AsyncBench) -> Result<(), String> {
    use crate::policy::dispatch::{Dispatcher, DispatcherConfig};
    use crate::policy::Latency;
    use crate::train::tasks::{self, Task};
    if b.instances == 0 || b.budget == 0 || b.threads.contains(&0) {
        return Err("--instances, --budget and --threads must be positive".into());
    }
    let mut rows = Vec::new();
    let bar = indicatif::ProgressBar::new(
        (b.latency_us.len() * b.threads.len() * b.in_flight.len() * b.instances) as u64,
    );
    // The shipped model of a model domain, checked and its card read once.
    let kind: DomainKind = b.domain.parse()?;
    let model = match kind.shipped_model() {
        Some(stem) => {
            let name = kind.name();
            let path = crate::models::shipped_for(name)
                .ok_or(format!("weights/{stem}.safetensors not found"))?;
            crate::models::check_model_for(&path, name)?;
            let card = card_search(Some(&path));
            let backend = BackendChoice::from_env().map_err(|e| e.to_string())?;
            Some((path, card, backend))
        }
        None => None,
    };
    for &lat in &b.latency_us {
        let delay = std::time::Duration::from_micros(lat);
        // One dispatcher (one model load) per latency, shared by that latency's cells: the
        // searches run one after another and each reports its own batching.
        let model_disp = model
            .as_ref()
            .map(|(path, card, backend)| {
                let (path, std_scale, backend) = (path.clone(), card.std_scale, *backend);
                Dispatcher::spawn(DispatcherConfig::default(), move || {
                    let inner = crate::models::network_proposer(
                        &path,
                        crate::policy::weights::Layout::Pachs,
                        std_scale,
                        backend,
                        false,
                    )?;
                    Ok(Latency { inner, delay })
                })
                .map_err(|e| e.to_string())
            })
            .transpose()?;
        for &threads in &b.threads {
            for &in_flight in &b.in_flight {
                let mut params = AlgoParams {
                    threads,
                    in_flight,
                    ..AlgoParams::default()
                };
                let mut t = Tally::default();
                let mut batch = crate::policy::BatchStats::default();
                let mut peak = 0usize;
                let budget = crate::Budget::edges(b.budget);
                let mut record = |r: &crate::search::Stats| {
                    peak = peak.max(r.in_flight_peak);
                    if let Some(bs) = &r.batching {
                        batch.submissions += bs.submissions;
                        batch.requests += bs.requests;
                    }
                    bar.inc(1);
                };
                match kind {
                    DomainKind::Toy => {
                        for d in tasks::ToyTask.test_set(b.instances) {
                            let mut cfg = d.config().clone();
                            cfg.work = crate::domain::SyntheticWork { iterations: b.work };
                            let d = crate::domain::toy::ToyDomain::new(cfg)
                                .map_err(|e| e.to_string())?;
                            let inner = crate::domain::toy::ToyProposer::for_domain(&d);
                            let disp = Dispatcher::spawn(DispatcherConfig::default(), move || {
                                Ok(Latency { inner, delay })
                            })
                            .map_err(|e| e.to_string())?;
                            let r = crate::search::run_algorithm(
                                Algorithm::Pachs,
                                &params,
                                &d,
                                &disp,
                                &budget,
                            )
                            .map_err(|e| e.to_string())?;
                            record(&r.stats);
                            t.add(&r);
                        }
                    }
                    DomainKind::Pusht | DomainKind::PandaShelf => {
                        let (Some((_, card, _)), Some(disp)) = (&model, &model_disp) else {
                            unreachable!("a model domain has its model");
                        };
                        params = AlgoParams {
                            w: crate::policy::weights::MODEL_W,
                            ..params
                        }
                        .with_card(card);
                        if kind == DomainKind::Pusht {
                            let set = tasks::PushTTask::new(Variant::Fixed).test_set(b.instances);
                            pachs_on_set(&set, &params, disp, &budget, &mut t, &mut record)?;
                        } else {
                            let set = tasks::PandaShelfTask::default().test_set(b.instances);
                            pachs_on_set(&set, &params, disp, &budget, &mut t, &mut record)?;
                        }
                    }
                }
                let mut row = t.json();
                row["threads"] = json!(threads);
                row["in_flight"] = json!(in_flight);
                row["latency_us"] = json!(lat);
                row["edges_per_s"] = json!(t.edges as f64 / t.time_s.max(1e-12));
                row["mean_batch"] = json!(batch.mean_batch());
                row["in_flight_peak"] = json!(peak);
                rows.push(row);
            }
        }
    }
    bar.finish_and_clear();
    // Edges/s with the added latency relative to none, configuration by configuration.
    let mut ratios = Vec::new();
    for r in rows.iter().filter(|r| r["latency_us"].as_u64() != Some(0)) {
        if let Some(base) = rows.iter().find(|z| {
            z["latency_us"].as_u64() == Some(0)
                && z["threads"] == r["threads"]
                && z["in_flight"] == r["in_flight"]
        }) {
            ratios.push(json!({
                "threads": r["threads"], "in_flight": r["in_flight"], "latency_us": r["latency_us"],
                "edges_per_s_vs_no_latency": r["edges_per_s"].as_f64().unwrap_or(0.0)
                    / base["edges_per_s"].as_f64().unwrap_or(f64::NAN),
            }));
        }
    }
    let weights = model.as_ref().map(|(path, ..)| path.display().to_string());
    let out = json!({"domain": b.domain, "weights": weights, "instances": b.instances, "edge_budget": b.budget, "rows": rows, "ratios": ratios});
    if b.json {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        for r in &rows {
            println!(
                "latency {:>4} us, {:>2} threads, in flight {:>2}: solved {}/{}, {:.0} edges/s, mean batch {:.2}, mean edges {:.0}",
                r["latency_us"], r["threads"], r["in_flight"], r["solved"], r["instances"],
                r["edges_per_s"].as_f64().unwrap_or(0.0), r["mean_batch"].as_f64().unwrap_or(0.0),
                r["mean_edges_evaluated"].as_f64().unwrap_or(0.0)
            );
        }
        for r in &ratios {
            println!("{r}");
        }
    }
    Ok(())
}

/// PACHS on every instance of `set`, each report added to `tally` and its stats shown to
/// `each`.
fn pachs_on_set<D: MotionPrimitives>(
    set: &[D],
    params: &AlgoParams,
    handle: &dyn crate::policy::ProposerHandle,
    budget: &crate::Budget,
    tally: &mut Tally,
    each: &mut dyn FnMut(&crate::search::Stats),
) -> Result<(), String> {
    for d in set {
        let r = crate::search::run_algorithm(Algorithm::Pachs, params, d, handle, budget)
            .map_err(|e| e.to_string())?;
        each(&r.stats);
        tally.add(&r);
    }
    Ok(())
}

pub(crate) fn bench_trained(b: &TrainedBench) -> Result<(), String> {
    use crate::train::tasks::{self, Task};
    if b.instances == 0 || b.budget == 0 || b.threads == 0 || b.k == 0 {
        return Err("--instances, --budget, --k and --threads must be positive".into());
    }
    let kind: DomainKind = b.domain.parse()?;
    let (Some(name), horizon) = (kind.shipped_model(), kind.default_horizon()) else {
        return Err(format!(
            "`{kind}` has no trained model: bench trained takes panda-shelf or pusht"
        ));
    };
    let path = match &b.weights {
        Some(p) => p.clone(),
        None => shipped_weights(name).ok_or(format!("weights/{name}.safetensors not found"))?,
    };
    let runs: Vec<(&str, Algorithm, bool)> = match &b.algos {
        None => TRAINED_RUNS.to_vec(),
        Some(list) => list
            .split(',')
            .map(|a| {
                TRAINED_RUNS
                    .iter()
                    .find(|r| r.0 == a.trim())
                    .copied()
                    .ok_or(format!("unknown algorithm `{a}` in --algos"))
            })
            .collect::<Result<_, _>>()?,
    };
    check_model_for(&path, &b.domain)?;
    let card = card_search(Some(&path));
    let std_scale = b.std_scale.unwrap_or(card.std_scale);
    let card_params = AlgoParams {
        threads: b.threads,
        k: b.k,
        w: crate::policy::weights::MODEL_W,
        horizon,
        epsilon: b.epsilon,
        ..AlgoParams::default()
    }
    .with_card(&card);
    let params = AlgoParams {
        w: b.w.unwrap_or(card_params.w),
        step_cost: b.step_cost.unwrap_or(card_params.step_cost),
        widen: b.widen.unwrap_or(card_params.widen),
        ..card_params
    };
    let dispatcher = network_dispatcher(&path, std_scale)?;
    let members: Vec<String> = crate::models::ensemble_members(&path)?
        .iter()
        .map(|m| m.display().to_string())
        .collect();
    let lattice = b.key_resolution.is_some() || b.yaw_resolution.is_some();
    if lattice && kind != DomainKind::Pusht {
        return Err("--key-resolution and --yaw-resolution apply to pusht only".into());
    }
    let mut lattice_cells = None;
    let rows = match kind {
        DomainKind::PandaShelf => {
            let set = tasks::PandaShelfTask::default().test_set(b.instances);
            trained_rows(&set, &dispatcher, b.budget, &params, &runs)?
        }
        DomainKind::Toy => unreachable!("the toy has no trained model (refused above)"),
        DomainKind::Pusht => {
            let v: Variant = b.variant.parse()?;
            let mut set = tasks::PushTTask::new(v).test_set(b.instances);
            if lattice {
                // The same instances on another lattice (the domain checks the values).
                set = set
                    .into_iter()
                    .map(|d| {
                        let mut c = d.config().clone();
                        c.key_resolution = b.key_resolution.unwrap_or(c.key_resolution);
                        c.yaw_resolution = b.yaw_resolution.unwrap_or(c.yaw_resolution);
                        crate::domain::pusht::PushTDomain::new(c).map_err(|e| e.to_string())
                    })
                    .collect::<Result<_, _>>()?;
            }
            lattice_cells = set
                .first()
                .map(|d| (d.config().key_resolution, d.config().yaw_resolution));
            trained_rows(&set, &dispatcher, b.budget, &params, &runs)?
        }
    };
    let report = json!({
        "domain": b.domain,
        "variant": b.variant,
        "weights": path.display().to_string(),
        // An ensemble's name lists its members; `ensemble` their files.
        "proposer": crate::policy::ProposerHandle::name(&dispatcher),
        "ensemble": members,
        "ensemble_q": (!members.is_empty()).then_some(card.ensemble_q),
        "instances": b.instances,
        "edge_budget": b.budget,
        "w": params.w,
        "k": params.k,
        "threads": b.threads,
        "std_scale": std_scale,
        "step_cost": params.step_cost,
        "widen": params.widen,
        "epsilon": params.epsilon,
        // PushT's duplicate-detection lattice (metres, radians).
        "key_resolution": lattice_cells.map(|k: (f64, f64)| k.0),
        "yaw_resolution": lattice_cells.map(|k: (f64, f64)| k.1),
        "machine": machine_description(),
        "algorithms": rows,
        "dispatch_mean_batch": dispatcher.stats().mean_batch(),
    });
    if b.json {
        println!("{}", serde_json::to_string_pretty(&report).expect("report"));
    } else {
        for r in report["algorithms"].as_array().expect("rows") {
            println!(
                "{:<22} solved {:>3}/{}  edges/expansion {:>5.2}  mean edges {:>8.0}  median time {:.3} s",
                r["algorithm"].as_str().unwrap_or(""),
                r["solved"],
                b.instances,
                r["edges_per_expansion"].as_f64().unwrap_or(0.0),
                r["mean_edges_evaluated"].as_f64().unwrap_or(0.0),
                r["median_planning_time_s"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}

pub(crate) fn trained_rows<D: MotionPrimitives>(
    set: &[D],
    network: &Dispatcher,
    budget: u64,
    base: &AlgoParams,
    runs: &[(&str, Algorithm, bool)],
) -> Result<Vec<serde_json::Value>, String> {
    let bar = indicatif::ProgressBar::new((runs.len() * set.len()) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} bench trained {msg} [{bar:30}] {pos}/{len} (eta {eta})",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    let mut rows = Vec::new();
    for &(label, algo, critic) in runs {
        bar.set_message(label.to_string());
        let params = AlgoParams {
            w: if critic { base.w } else { 0.0 },
            ..base.clone()
        };
        let mut tally = Tally::default();
        let (mut critic, mut realised) = (Vec::new(), Vec::new());
        let (mut ranked, mut ranked_realised) = (Vec::new(), Vec::new());
        for d in set {
            let r = crate::search::run_algorithm(algo, &params, d, network, &Budget::edges(budget))
                .map_err(|e| e.to_string())?;
            if r.outcome.is_solved() {
                let plan = r.outcome.plan();
                let (q, rest) = match crate::train::eval::critic_along(d, plan, network) {
                    Some((q, rest)) => (Some(q), rest),
                    None => (None, crate::train::eval::cost_to_go(plan)),
                };
                if let Some(q) = q {
                    critic.extend(q);
                    realised.extend_from_slice(&rest);
                }
                // The open-list searches' ranking values (none from rollouts and beam search),
                // where they ordered the search (not the critic-off row's w = 0).
                if params.w > 0.0 && !r.plan_heuristic.is_empty() {
                    debug_assert_eq!(r.plan_heuristic.len(), rest.len());
                    ranked.extend_from_slice(&r.plan_heuristic);
                    ranked_realised.extend(rest);
                }
            }
            tally.add(&r);
            bar.inc(1);
        }
        rows.push(tally_row(
            json!({
                "algorithm": label,
                "w": params.w,
                // The critic against the realised cost-to-go on the states of this algorithm's
                // solutions (the action each takes).
                "critic_spearman": crate::train::eval::spearman(&critic, &realised),
                "critic_spearman_states": critic.len(),
                // The same against the value the search ranked each solution edge by
                // (`plan_heuristic`: with an ensemble in `own` mode each edge's proposing
                // member's critic, clamped at 0; `critic_spearman` scores every step with the
                // first member's critic under `own`, the mean under `mean`). Null at w = 0.
                "ranked_spearman": crate::train::eval::spearman(&ranked, &ranked_realised),
                "ranked_spearman_states": ranked.len(),
            }),
            &tally,
        ));
    }
    bar.finish_and_clear();
    Ok(rows)
}

pub(crate) fn bench_train(
    json_out: bool,
    updates: usize,
    batches: &[usize],
    hidden: usize,
    backend: &str,
) -> Result<(), String> {
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: crate::policy::PolicyError| e.to_string())?;
    let dev = crate::policy::backend::select(backend).map_err(|e| e.to_string())?;
    use crate::train::learner::{Learner, SacHyper};
    use crate::train::{random_transitions, tasks::PandaShelfTask, TrainConfig};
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
        println!("{}", serde_json::to_string_pretty(&report).expect("report"));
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

/// Runs `pachs bench`.
pub fn run(which: BenchCommand) -> Result<(), String> {
    match which {
        #[cfg(feature = "serve")]
        BenchCommand::Serve(a) => crate::cli::reliability::bench_serve(&a),
        BenchCommand::Overshoot(a) => crate::cli::reliability::bench_overshoot(&a),
        BenchCommand::Stress(a) => crate::cli::reliability::bench_stress(&a),
        BenchCommand::Trained {
            domain,
            weights,
            variant,
            instances,
            budget,
            w,
            k,
            threads,
            std_scale,
            step_cost,
            widen,
            epsilon,
            key_resolution,
            yaw_resolution,
            algos,
            json,
        } => bench_trained(&TrainedBench {
            domain,
            weights,
            variant,
            instances,
            budget,
            w,
            k,
            threads,
            std_scale,
            step_cost,
            widen,
            epsilon,
            key_resolution,
            yaw_resolution,
            algos,
            json,
        }),
        BenchCommand::Train {
            json,
            updates,
            batches,
            hidden,
            backend,
        } => bench_train(json, updates, &batches, hidden, &backend),
        BenchCommand::Inference {
            json,
            backend,
            obs,
            act,
            hidden,
            k,
            batches,
            layer_norm,
        } => bench_inference(json, &backend, obs, act, hidden, k, batches, layer_norm),
        BenchCommand::Pusht {
            json,
            instances,
            budget,
        } => bench_pusht(json, instances, budget),
        BenchCommand::Panda { json, n, instances } => bench_panda(json, n, instances),
        BenchCommand::Async(a) => bench_async(&a),
        BenchCommand::Threads {
            json,
            threads,
            work_ms,
            edges,
            repeats,
            instances,
        } => {
            let cfg = threads::ThreadsBenchConfig {
                threads,
                work_ms,
                edges,
                repeats,
                instances,
            };
            let steps =
                (cfg.threads.len() * cfg.repeats.max(1) + 2 * (Algorithm::ALL.len() + 1)) as u64;
            let bar = indicatif::ProgressBar::new(steps);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
                    .expect("valid template"),
            );
            let report = threads::run(&cfg, |msg| {
                bar.inc(1);
                bar.set_message(msg.to_string());
            });
            bar.finish_and_clear();
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).expect("report serialises")
                );
            } else {
                for p in &report.pachs {
                    println!(
                        "{} threads: {:.0} edges/s, parallel efficiency {:.3}",
                        p.threads, p.edges_per_s, p.parallel_efficiency
                    );
                }
                for c in &report.comparison {
                    println!(
                        "{} on {}: solved {}/{}, {:.2} edges/expansion, {:.0} edges/instance",
                        c.algorithm,
                        c.instance_set,
                        c.solved,
                        c.instances,
                        c.edges_per_expansion,
                        c.mean_edges_evaluated
                    );
                }
            }
            Ok(())
        }
    }
}
