//! The `pachs` command line: demo, plan, bench.

/// mimalloc keeps freed memory for reuse; glibc's malloc hands large blocks (the networks'
/// activations, megabytes at a few hundred states) back to the OS, and the next forward then
/// page-faults them in again: under glibc, a 16384x256x256 matmul on flex took twice as long
/// (`cargo run --release --example matmul_probe`). A library cannot pick the allocator, so
/// embedders should do the same (README, "CPU speed").
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Args, Parser, Subcommand};
use pachs::dispatch::{Dispatcher, DispatcherConfig};
use pachs::domain::panda::kinematics::{clamp_to_limits, forward, pose_parts, NEUTRAL};
use pachs::domain::panda::proposer::PandaHandProposer;
use pachs::domain::panda::scene::Scene;
use pachs::domain::panda::shelf::{self, ShelfConfig};
use pachs::domain::panda::{collision::CollisionChecker, PandaDomain};
use pachs::domain::pusht::geometry::{overlap, Pose2};
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::{self, PushTConfig, PushTDomain, Variant};
use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::domain::{MotionPrimitives, SyntheticWork};
use pachs::experiments::{self, threads, AlgoParams, Algorithm};
use pachs::policy::backend::BackendChoice;
use pachs::policy::network::NetworkProposer;
use pachs::policy::sac::{SacConfig, SacModel};
use pachs::policy::weights::Layout;
use pachs::policy::Locked;
use pachs::policy::ProposerHandle;
use pachs::search::{Budget, Cancel};
use serde_json::json;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "pachs",
    version,
    about = "Parallel Actor-Critic Heuristic Search: make trained robot policies plan"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Plan one instance of every domain with the best proposer available and say what happened.
    Demo,
    /// Plan one instance with one algorithm.
    Plan(PlanArgs),
    /// The Panda arm: forward kinematics and collision checks.
    Panda {
        #[command(subcommand)]
        which: PandaCommand,
    },
    /// PushT geometry.
    Pusht {
        #[command(subcommand)]
        which: PushtCommand,
    },
    /// Draw plans as SVG. toy: PACHS, ePA*SE and the single rollout on one instance; panda-shelf:
    /// three orthographic views of a PACHS plan.
    Render {
        /// Domain: toy or panda-shelf.
        #[arg(long, default_value = "toy")]
        domain: String,
        /// Instance (as for `plan`).
        #[arg(long)]
        instance: Option<String>,
        /// Critic of the hand proposer: euclidean or field.
        #[arg(long)]
        critic: Option<String>,
        /// Output file.
        #[arg(long, default_value = "plan.svg")]
        out: std::path::PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Print a model's mean action, log-std, and Q1/Q2 for an observation (and an action).
    Inspect {
        /// Weights: safetensors or a PyTorch `.pt` (a model card beside it is used when
        /// present). The observation is normalised as the card or the checkpoint says.
        #[arg(long)]
        weights: std::path::PathBuf,
        /// Key layout: pachs, cleanrl, maniskill.
        #[arg(long, default_value = "pachs")]
        layout: String,
        /// Observation v1,v2,...
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        obs: Vec<f32>,
        /// Action a1,... (default: the mean action).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        action: Option<Vec<f32>>,
        /// Backend: auto, wgpu, cpu.
        #[arg(long, default_value = "cpu")]
        backend: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Collect demonstrations: PACHS on training instances (never test ids) with the hand-made
    /// proposer or a trained model; every solved plan, replayed, into a `pachs-demos` file that
    /// `pachs train` takes (config field `demos`).
    Demos {
        /// Domain: toy, panda-shelf or pusht.
        #[arg(long)]
        domain: String,
        /// `hand` (the domain's hand-made proposer, with its obstacle-aware field) or a weights
        /// file (safetensors with its card).
        #[arg(long, default_value = "hand")]
        proposer: String,
        /// PushT variant of the training instances (fixed, random, obstacles).
        #[arg(long, default_value = "fixed")]
        variant: String,
        /// Training instances to search.
        #[arg(long, default_value_t = 200)]
        instances: usize,
        /// Edge budget per search.
        #[arg(long, default_value_t = 100_000)]
        budget: u64,
        /// Seed of the instance draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// PACHS threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// PACHS K.
        #[arg(long, default_value_t = 8)]
        k: usize,
        /// PACHS w.
        #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
        w: f64,
        /// Output file (written only when everything succeeded).
        #[arg(long)]
        out: std::path::PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Train a SAC model (Burn, autodiff) on a domain; writes model.safetensors + card, log.csv,
    /// curves.svg and a resumable checkpoint under --out.
    Train {
        /// Domain: toy, panda-shelf or pusht (PushT trains on the fixed goal).
        #[arg(long)]
        domain: String,
        /// Output directory.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Base name of the outputs (NAME.safetensors, NAME.json, NAME_log.csv, NAME_curves.svg,
        /// NAME.checkpoint/).
        #[arg(long, default_value = "model")]
        name: String,
        /// Training config JSON (fields not given keep the domain's defaults).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Seed (overrides the config's).
        #[arg(long)]
        seed: Option<u64>,
        /// Environment transitions (overrides the config's).
        #[arg(long)]
        steps: Option<u64>,
        /// Continue from --out/checkpoint when it exists.
        #[arg(long)]
        resume: bool,

        /// Backend: cpu (default) or wgpu.
        #[arg(long, default_value = "cpu")]
        backend: String,
        /// Print the config the run would use and exit.
        #[arg(long)]
        print_config: bool,
    },
    /// Redraw a training log's curves (return and success against steps) as SVG.
    Curves {
        /// The CSV log `pachs train` wrote.
        #[arg(long)]
        log: std::path::PathBuf,
        /// Output SVG.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Title (the domain).
        #[arg(long, default_value = "training")]
        title: String,
    },
    /// Evaluate a model: the actor's single rollout (mean action) on the fixed test instances,
    /// and the critic's Spearman correlation with realised costs.
    Eval {
        /// Weights (with the model card beside them).
        #[arg(long)]
        weights: std::path::PathBuf,
        /// Domain: toy, panda-shelf or pusht.
        #[arg(long)]
        domain: String,
        /// PushT variant: fixed, random, obstacles.
        #[arg(long, default_value = "fixed")]
        variant: String,
        /// Test instances.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Rollout horizon (default: the training episode limit from the card, else 200).
        #[arg(long)]
        horizon: Option<usize>,
        /// Backend: auto, wgpu, cpu.
        #[arg(long, default_value = "cpu")]
        backend: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Closed loop: plan under a wall-clock budget, execute the first actions in an execution
    /// world that is not the planning model, observe, replan; until success or a limit.
    ClosedLoop(pachs::cli::experiments::ClosedLoopArgs),
    /// The paper's experiments: run a suite (sharded, resumable), merge shards, report.
    Experiments {
        #[command(subcommand)]
        which: pachs::cli::experiments::ExperimentsCommand,
    },
    /// The HTTP planning service on one long-lived planner: POST /v1/plan, DELETE
    /// /v1/plan/{id}, GET /healthz, GET /metrics (Prometheus); stops on SIGTERM.
    Serve(pachs::cli::serve::ServeArgs),
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
}

#[derive(Subcommand)]
enum PushtCommand {
    /// The fixed test set of a variant (every experiment uses the first 100), as JSON.
    Instances {
        /// fixed, random or obstacles.
        #[arg(long, default_value = "fixed")]
        variant: Variant,
        /// How many.
        #[arg(long, default_value_t = 100)]
        n: u64,
    },
    /// The overlap of the block's T at a pose with the goal's T.
    Overlap {
        /// Block pose x,y,yaw (metres, radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        pose: Vec<f64>,
        /// Goal pose x,y,yaw (default: the fixed goal).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        goal: Option<Vec<f64>>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum PandaCommand {
    /// The fixed test set of the shelf task (every experiment uses the first 100), as JSON.
    Instances {
        /// How many.
        #[arg(long, default_value_t = 100)]
        n: u64,
    },
    /// Every link frame's pose, the flange pose and the TCP position for a configuration.
    Fk {
        /// Joint angles q1,...,q7 (radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Whether a configuration is valid in a scene: the first contact and the clearance.
    Check {
        /// Scene JSON (default: the shelf task's scene).
        #[arg(long)]
        scene: Option<std::path::PathBuf>,
        /// Joint angles q1,...,q7 (radians).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        q: Vec<f64>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Load test of `pachs serve`: a server on loopback, N requests from M client threads
    /// over HTTP; latency percentiles, status counts, the shared dispatchers' batches.
    Serve(pachs::cli::reliability::LoadArgs),
    /// Wall-clock limits: how far past its limit each search returns, per domain.
    Overshoot(pachs::cli::reliability::OvershootArgs),
    /// Many threads on one planner with a watchdog: no deadlock, every solved plan replays,
    /// every answer equal to a lone run of its request.
    Stress(pachs::cli::reliability::StressArgs),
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
        /// Backend: cpu, wgpu or auto.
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

#[derive(Args)]
struct PlanArgs {
    /// Domain: toy or panda-shelf.
    #[arg(long, default_value = "toy")]
    domain: String,
    /// Algorithm: pachs, epase, single-rollout, parallel-rollout, beam.
    #[arg(long, default_value = "pachs")]
    algo: Algorithm,
    /// Instance. toy: open-field, wall (default), u-trap, enclosed, easy:SEED, cluttered:SEED,
    /// trap:SEED. panda-shelf: an index of the fixed test set (default 0).
    #[arg(long)]
    instance: Option<String>,
    /// A toy configuration as JSON (overrides --instance).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// pusht: the variant (fixed, random, obstacles).
    #[arg(long, default_value = "fixed")]
    variant: Variant,
    /// pusht: draw a fresh instance with this seed instead of a test-set instance.
    #[arg(long)]
    instance_seed: Option<u64>,
    /// panda-shelf: a scene JSON instead of the shelf.
    #[arg(long)]
    scene: Option<std::path::PathBuf>,
    /// panda-shelf: the goal TCP position x,y,z (metres, base frame) instead of the instance's.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    goal: Option<Vec<f64>>,
    /// Critic of the hand proposer: `euclidean` (obstacle-blind; toy default) or `field`
    /// (obstacle-aware distance field, a stand-in for a trained critic; panda-shelf default).
    #[arg(long)]
    critic: Option<String>,
    /// Extra CPU work per evaluated edge, milliseconds (stands in for physics).
    #[arg(long, default_value_t = 0.0)]
    work_ms: f64,
    /// Worker threads.
    #[arg(long, default_value_t = AlgoParams::default().threads)]
    threads: usize,
    /// Actions per expansion (PACHS) or samples per beam state (beam).
    #[arg(long, default_value_t = AlgoParams::default().k)]
    k: usize,
    /// Heuristic weight w (default: 2 on toy, 5 on panda-shelf).
    #[arg(long, allow_hyphen_values = true)]
    w: Option<f64>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Do not force the mean action among the K.
    #[arg(long)]
    no_mean: bool,
    /// Beam width.
    #[arg(long, default_value_t = AlgoParams::default().beam_width)]
    beam_width: usize,
    /// Horizon of rollouts and beam layers.
    #[arg(long, default_value_t = AlgoParams::default().horizon)]
    horizon: usize,
    /// Most rollouts of parallel-rollout (0: until the budget ends, like every other algorithm).
    #[arg(long, default_value_t = 0)]
    max_rollouts: u64,
    /// PACHS: cost added to every edge in g, the critic's training step cost (default: the
    /// model card's `search.step_cost`, else 0).
    #[arg(long, allow_hyphen_values = true)]
    step_cost: Option<f64>,
    /// PACHS: progressive-widening rounds per state (default: the model card's, else 0).
    #[arg(long)]
    widen: Option<u32>,
    /// Most edges evaluated.
    #[arg(long)]
    budget_edges: Option<u64>,
    /// Most expansions.
    #[arg(long)]
    budget_expansions: Option<u64>,
    /// Wall-time limit, seconds.
    #[arg(long, allow_hyphen_values = true)]
    time_limit: Option<f64>,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    json: bool,
    /// A trained actor-critic (safetensors, model card beside it) instead of the hand proposer.
    #[arg(long)]
    weights: Option<std::path::PathBuf>,
    /// Key layout of --weights: pachs, cleanrl, maniskill.
    #[arg(long, default_value = "pachs")]
    layout: String,
    /// Backend of the networks: auto, wgpu, cpu (default: PACHS_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// Most observations per batched network call of the dispatcher.
    #[arg(long, default_value_t = 256)]
    max_batch: usize,
    /// With --weights: multiplier of the actor's sampling standard deviation (1 = the policy's
    /// own; wider proposals help the search, see the README). Default: the model card's
    /// `search.std_scale`, else 1.
    #[arg(long, allow_hyphen_values = true)]
    std_scale: Option<f32>,
}

fn toy_instance(name: &str) -> Result<ToyConfig, String> {
    let seeded = |prefix: &str| {
        name.strip_prefix(prefix).map(|s| {
            s.parse::<u64>()
                .map_err(|e| format!("bad seed in `{name}`: {e}"))
        })
    };
    Ok(match name {
        "open-field" => ToyConfig::open_field(),
        "wall" => ToyConfig::wall_with_gap(),
        "u-trap" => ToyConfig::u_trap(),
        "enclosed" => ToyConfig::enclosed_goal(),
        _ if name.starts_with("trap:") => {
            ToyConfig::trap(seeded("trap:").expect("prefix checked")?)
        }
        _ => {
            if let Some(s) = seeded("easy:") {
                ToyConfig::easy(s?)
            } else if let Some(s) = seeded("cluttered:") {
                ToyConfig::cluttered(s?, 14)
            } else {
                return Err(format!("unknown toy instance `{name}` (open-field, wall, u-trap, enclosed, easy:SEED, cluttered:SEED, trap:SEED)"));
            }
        }
    })
}

fn budget_of(args: &PlanArgs) -> Result<Budget, String> {
    let mut budget = Budget {
        max_edges: args.budget_edges,
        max_expansions: args.budget_expansions,
        ..Budget::default()
    };
    if let Some(t) = args.time_limit {
        if !(t.is_finite() && t >= 0.0) {
            return Err(format!(
                "--time-limit must be finite and non-negative, got {t}"
            ));
        }
        budget.time_limit = Some(Duration::from_secs_f64(t));
    }
    budget.cancel = Some(Cancel::new());
    Ok(budget)
}

use pachs::experiments::models::{
    card_search, check_model_for, machine_description, shipped_weights,
};

/// A dispatcher thread owning the network proposer of `path` (CPU backend unless
/// `PACHS_BACKEND` says otherwise).
fn network_dispatcher(path: &std::path::Path, std_scale: f32) -> Result<Dispatcher, String> {
    let backend = BackendChoice::from_env().map_err(|e| e.to_string())?;
    pachs::experiments::models::network_dispatcher(
        path,
        std_scale,
        backend,
        DispatcherConfig::default(),
    )
}

fn params_of(args: &PlanArgs, default_w: f64) -> AlgoParams {
    let card = card_search(args.weights.as_deref());
    AlgoParams {
        threads: args.threads,
        k: args.k,
        w: args.w.or(card.w).unwrap_or(default_w),
        seed: args.seed,
        include_mean: !args.no_mean,
        beam_width: args.beam_width,
        horizon: args.horizon,
        max_rollouts: (args.max_rollouts > 0).then_some(args.max_rollouts),
        step_cost: args.step_cost.unwrap_or(card.step_cost),
        widen: args.widen.unwrap_or(card.widen),
    }
}

fn run_and_print<D: MotionPrimitives>(
    args: &PlanArgs,
    domain: &D,
    hand: &dyn ProposerHandle,
    default_w: f64,
) -> Result<(), String> {
    let budget = budget_of(args)?;
    let dispatcher = match &args.weights {
        Some(path) => {
            check_model_for(path, domain.name())?;
            let layout: Layout = args
                .layout
                .parse()
                .map_err(|e: pachs::policy::weights::WeightsError| e.to_string())?;
            let backend = match &args.backend {
                Some(b) => b.parse::<BackendChoice>().map_err(|e| e.to_string())?,
                None => BackendChoice::from_env().map_err(|e| e.to_string())?,
            };
            let path = path.clone();
            let std_scale = args.std_scale.unwrap_or(card_search(Some(&path)).std_scale);
            Some(
                Dispatcher::spawn(
                    DispatcherConfig {
                        max_batch: args.max_batch,
                        ..DispatcherConfig::default()
                    },
                    move || {
                        NetworkProposer::load(&path, layout, backend)
                            .map_err(|e| pachs::policy::PolicyError::Backend(e.to_string()))?
                            .with_std_scale(std_scale)
                    },
                )
                .map_err(|e| e.to_string())?,
            )
        }
        None => None,
    };
    let proposer: &dyn ProposerHandle = match &dispatcher {
        Some(d) => d,
        None => hand,
    };
    let report = experiments::run_algorithm(
        args.algo,
        &params_of(args, default_w),
        domain,
        proposer,
        &budget,
    )
    .map_err(|e| e.to_string())?;
    if args.json {
        let mut v = experiments::report_json(domain, &report);
        v["proposer"] = json!(proposer.name());
        if let Some(d) = &dispatcher {
            let st = d.stats();
            v["dispatch"] = json!({"mean_batch": st.mean_batch(), "stats": st});
        }
        println!("{}", serde_json::to_string(&v).map_err(|e| e.to_string())?);
    } else {
        println!("{}", experiments::report_summary(domain, &report));
        if let Some(d) = &dispatcher {
            println!(
                "  proposer {}: {} submissions, mean batch {:.2}",
                proposer.name(),
                d.stats().submissions,
                d.stats().mean_batch()
            );
        }
    }
    Ok(())
}

fn inspect(
    weights_path: &std::path::Path,
    layout: &str,
    obs: &[f32],
    action: Option<&[f32]>,
    backend: &str,
    json_out: bool,
) -> Result<(), String> {
    let layout: Layout = layout
        .parse()
        .map_err(|e: pachs::policy::weights::WeightsError| e.to_string())?;
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    let p = NetworkProposer::load(weights_path, layout, backend).map_err(|e| e.to_string())?;
    let cfg = p.config();
    if obs.len() != cfg.obs_dim {
        return Err(format!(
            "--obs has {} values, the model takes {}",
            obs.len(),
            cfg.obs_dim
        ));
    }
    if let Some(a) = action {
        if a.len() != cfg.act_dim {
            return Err(format!(
                "--action has {} values, the model takes {}",
                a.len(),
                cfg.act_dim
            ));
        }
    }
    if !obs
        .iter()
        .chain(action.unwrap_or(&[]))
        .all(|v| v.is_finite())
    {
        return Err("--obs and --action must be finite".into());
    }
    // The networks see the normalised observation, as in planning (and as ManiSkill's
    // `actor(obs_rms.normalize(obs))`).
    let input = p.network_input(obs);
    let ins = p.model().inspect(cfg, &p.device().device, &input, action);
    if json_out {
        println!(
            "{}",
            json!({"weights": weights_path.display().to_string(), "backend": p.device().name, "config": cfg,
                   "obs_normalised": p.obs_norm().is_some(), "network_input": input, "inspection": ins})
        );
    } else {
        if p.obs_norm().is_some() {
            println!("observation normalised to {input:?}");
        }
        println!(
            "mean action {:?}, log-std {:?}, Q1 {:.6}, Q2 {:.6} at {:?}",
            ins.mean_action, ins.log_std, ins.q1, ins.q2, ins.action
        );
    }
    Ok(())
}

fn bench_inference(
    json_out: bool,
    backend: &str,
    obs_dim: usize,
    act_dim: usize,
    hidden: Vec<usize>,
    k: usize,
    batches: Vec<usize>,
) -> Result<(), String> {
    use pachs::policy::{ProposeRequest, Proposer};
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    let dev = pachs::policy::backend::select(backend).map_err(|e| e.to_string())?;
    let cfg = SacConfig {
        obs_dim,
        act_dim,
        actor_hidden: hidden.clone(),
        critic_hidden: hidden,
        ..SacConfig::default()
    };
    let model = SacModel::init(&cfg, &dev.device);
    let name = dev.name;
    let mut p = NetworkProposer::new(model, cfg.clone(), None, dev);
    let mut rows = Vec::new();
    for &b in &batches {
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
        let reps = (2000 / b).clamp(3, 300);
        let t0 = std::time::Instant::now();
        for _ in 0..reps {
            p.propose(&req).map_err(|e| e.to_string())?;
        }
        let per = t0.elapsed().as_secs_f64() / reps as f64;
        rows.push(json!({"states": b, "k": k, "ms_per_call": per * 1e3, "pairs_per_s": (b * k) as f64 / per}));
    }
    // Dispatcher overhead: single-state requests, direct vs through the dispatcher (1 client).
    let obs: Vec<f32> = (0..obs_dim).map(|i| i as f32 * 0.1).collect();
    let n = 300;
    let t0 = std::time::Instant::now();
    for i in 0..n {
        p.propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k,
            include_mean: true,
            seeds: &[i],
        })
        .map_err(|e| e.to_string())?;
    }
    let direct = t0.elapsed().as_secs_f64() / n as f64;
    let d =
        Dispatcher::spawn(DispatcherConfig::default(), move || Ok(p)).map_err(|e| e.to_string())?;
    d.propose(&ProposeRequest {
        observations: &obs,
        batch: 1,
        k,
        include_mean: true,
        seeds: &[0],
    })
    .map_err(|e| e.to_string())?;
    let t0 = std::time::Instant::now();
    for i in 0..n {
        d.propose(&ProposeRequest {
            observations: &obs,
            batch: 1,
            k,
            include_mean: true,
            seeds: &[i],
        })
        .map_err(|e| e.to_string())?;
    }
    let via = t0.elapsed().as_secs_f64() / n as f64;
    // 8 clients at once: the dispatcher folds them into batches.
    d.reset_stats();
    let t0 = std::time::Instant::now();
    std::thread::scope(|s| {
        for w in 0..8u64 {
            let (d, obs) = (&d, &obs);
            s.spawn(move || {
                for i in 0..n / 8 {
                    let _ = d.propose(&ProposeRequest {
                        observations: obs,
                        batch: 1,
                        k,
                        include_mean: true,
                        seeds: &[w * 1000 + i],
                    });
                }
            });
        }
    });
    let eight = t0.elapsed().as_secs_f64() / (8 * (n / 8)) as f64;
    let st = d.stats();
    let out = json!({
        "backend": name, "config": cfg, "batches": rows,
        "single_request_us_direct": direct * 1e6, "single_request_us_dispatched": via * 1e6,
        "dispatcher_overhead_us": (via - direct) * 1e6,
        "eight_clients_us_per_request": eight * 1e6, "eight_clients_mean_batch": st.mean_batch(),
    });
    if json_out {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        for r in &rows {
            println!(
                "{} states x {} samples: {:.3} ms, {:.0} pairs/s",
                r["states"],
                k,
                r["ms_per_call"].as_f64().unwrap_or(0.0),
                r["pairs_per_s"].as_f64().unwrap_or(0.0)
            );
        }
        println!("one request: {:.1} us direct, {:.1} us through the dispatcher; 8 clients: {:.1} us per request, mean batch {:.2}", direct * 1e6, via * 1e6, eight * 1e6, st.mean_batch());
    }
    Ok(())
}

fn toy_domain_of(args: &PlanArgs) -> Result<ToyDomain, String> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            serde_json::from_str(&text)
                .map_err(|e| format!("malformed toy config {}: {e}", path.display()))?
        }
        None => toy_instance(args.instance.as_deref().unwrap_or("wall"))?,
    };
    if !(args.work_ms.is_finite() && args.work_ms >= 0.0) {
        return Err(format!(
            "--work-ms must be finite and non-negative, got {}",
            args.work_ms
        ));
    }
    if args.work_ms > 0.0 {
        cfg.work = SyntheticWork::calibrate(Duration::from_secs_f64(args.work_ms / 1e3));
    }
    ToyDomain::new(cfg).map_err(|e| e.to_string())
}

fn panda_domain(
    instance: Option<&str>,
    scene: Option<&std::path::Path>,
    goal: Option<&[f64]>,
) -> Result<PandaDomain, String> {
    let id: u64 = instance
        .unwrap_or("0")
        .parse()
        .map_err(|e| format!("--instance for panda-shelf is a test-set index: {e}"))?;
    let shelf_cfg = ShelfConfig::default();
    let scene = match scene {
        Some(path) => Scene::from_file(path).map_err(|e| e.to_string())?,
        None => shelf_cfg.scene(),
    };
    let goal: [f64; 3] = match goal {
        Some(g) => g
            .try_into()
            .map_err(|_| format!("--goal takes 3 values x,y,z, got {}", g.len()))?,
        None => shelf::instance(&shelf_cfg, &CollisionChecker::new(&shelf_cfg.scene()), id).goal,
    };
    PandaDomain::new(scene, clamp_to_limits(&NEUTRAL), goal, Default::default())
        .map_err(|e| e.to_string())
}

fn panda_proposer(domain: &PandaDomain, critic: &str) -> Result<PandaHandProposer, String> {
    match critic {
        "euclidean" => Ok(PandaHandProposer::new(domain.config().clone())),
        "field" => Ok(PandaHandProposer::for_domain(domain)),
        other => Err(format!("unknown critic `{other}` (euclidean, field)")),
    }
}

fn plan(args: PlanArgs) -> Result<(), String> {
    match args.domain.as_str() {
        "toy" => {
            let domain = toy_domain_of(&args)?;
            let proposer = Locked::new(toy_proposer(
                &domain,
                args.critic.as_deref().unwrap_or("euclidean"),
            )?);
            run_and_print(&args, &domain, &proposer, 2.0)
        }
        "panda-shelf" => {
            let domain = panda_domain(
                args.instance.as_deref(),
                args.scene.as_deref(),
                args.goal.as_deref(),
            )?;
            let proposer = Locked::new(panda_proposer(
                &domain,
                args.critic.as_deref().unwrap_or("field"),
            )?);
            run_and_print(&args, &domain, &proposer, 5.0)
        }
        "pusht" => {
            let domain = pusht_domain(&args)?;
            let proposer = Locked::new(PushTHandProposer::new(domain.config()));
            run_and_print(&args, &domain, &proposer, 5.0)
        }
        other => Err(format!(
            "unknown domain `{other}` (available: toy, panda-shelf, pusht)"
        )),
    }
}

fn pusht_domain(args: &PlanArgs) -> Result<PushTDomain, String> {
    let cfg: PushTConfig = match (&args.config, args.instance_seed) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            serde_json::from_str(&text)
                .map_err(|e| format!("malformed PushT config {}: {e}", path.display()))?
        }
        (None, Some(seed)) => pusht::instance(args.variant, (1u64 << 40) + seed),
        (None, None) => {
            let id: u64 = args
                .instance
                .as_deref()
                .unwrap_or("0")
                .parse()
                .map_err(|e| format!("--instance for pusht is a test-set index: {e}"))?;
            pusht::instance(args.variant, id)
        }
    };
    PushTDomain::new(cfg).map_err(|e| e.to_string())
}

fn pose3(v: &[f64], what: &str) -> Result<Pose2, String> {
    match v {
        [x, y, yaw] if v.iter().all(|a| a.is_finite()) => Ok(Pose2::new(*x, *y, *yaw)),
        _ => Err(format!("{what} takes 3 finite values x,y,yaw, got {v:?}")),
    }
}

fn pusht_cmd(which: PushtCommand) -> Result<(), String> {
    match which {
        PushtCommand::Instances { variant, n } => {
            println!(
                "{}",
                serde_json::to_string_pretty(
                    &json!({"variant": variant, "instances": pusht::test_set(variant, n)})
                )
                .map_err(|e| e.to_string())?
            );
            Ok(())
        }
        PushtCommand::Overlap { pose, goal, json } => {
            let p = pose3(&pose, "--pose")?;
            let g = match goal {
                Some(g) => pose3(&g, "--goal")?,
                None => pusht::FIXED_GOAL,
            };
            let o = overlap(&p, &g);
            if json {
                println!(
                    "{}",
                    json!({"pose": [p.x, p.y, p.yaw], "goal": [g.x, g.y, g.yaw], "overlap": o, "success": o >= 0.9})
                );
            } else {
                println!("overlap {o:.6}");
            }
            Ok(())
        }
    }
}

fn q7(q: &[f64]) -> Result<[f64; 7], String> {
    q.try_into()
        .map_err(|_| format!("--q takes 7 joint angles, got {}", q.len()))
}

fn panda_cmd(which: PandaCommand) -> Result<(), String> {
    match which {
        PandaCommand::Instances { n } => {
            let cfg = ShelfConfig::default();
            println!(
                "{}",
                serde_json::to_string_pretty(
                    &json!({"shelf": cfg, "instances": shelf::test_set(&cfg, n)})
                )
                .map_err(|e| e.to_string())?
            );
            Ok(())
        }
        PandaCommand::Fk { q, json } => {
            let q = q7(&q)?;
            if !q.iter().all(|v| v.is_finite()) {
                return Err("--q must be finite".into());
            }
            let f = forward(&q);
            let pose = |t: &glam::DAffine3| {
                let (p, r) = pose_parts(t);
                json!({"position": p, "quaternion_xyzw": r})
            };
            let links: Vec<_> = f
                .links
                .iter()
                .enumerate()
                .map(|(i, t)| json!({"frame": format!("panda_link{i}"), "pose": pose(t)}))
                .collect();
            let out = json!({"q": q, "links": links, "flange": pose(&f.flange), "hand": pose(&f.hand), "tcp": f.tcp.translation.to_array()});
            if json {
                println!("{out}");
            } else {
                let t = f.tcp.translation;
                println!(
                    "flange {:.4?}, TCP ({:.4}, {:.4}, {:.4})",
                    f.flange.translation.to_array(),
                    t.x,
                    t.y,
                    t.z
                );
            }
            Ok(())
        }
        PandaCommand::Check { scene, q, json } => {
            let q = q7(&q)?;
            let scene = match scene {
                Some(p) => Scene::from_file(&p).map_err(|e| e.to_string())?,
                None => ShelfConfig::default().scene(),
            };
            let c = CollisionChecker::new(&scene).check(&q);
            if json {
                println!("{}", serde_json::to_string(&c).map_err(|e| e.to_string())?);
            } else {
                println!(
                    "valid: {}, contact: {:?}, min clearance {:.4} m",
                    c.valid, c.contact, c.min_clearance
                );
            }
            Ok(())
        }
    }
}

fn toy_proposer(domain: &ToyDomain, critic: &str) -> Result<ToyProposer, String> {
    match critic {
        "euclidean" => Ok(ToyProposer::for_domain(domain)),
        "field" => Ok(ToyProposer::with_distance_field(domain, 0.1)),
        other => Err(format!("unknown critic `{other}` (euclidean, field)")),
    }
}

fn render(
    domain: &str,
    instance: Option<&str>,
    critic: Option<&str>,
    out: &std::path::Path,
    seed: u64,
) -> Result<(), String> {
    let svg = match domain {
        "toy" => {
            let domain = ToyDomain::new(toy_instance(instance.unwrap_or("wall"))?)
                .map_err(|e| e.to_string())?;
            let proposer = Locked::new(toy_proposer(&domain, critic.unwrap_or("euclidean"))?);
            let params = AlgoParams {
                threads: 1,
                seed,
                ..AlgoParams::default()
            };
            let colors = ["#d1495b", "#edae49", "#00798c"];
            let mut reports = Vec::new();
            for algo in [Algorithm::Pachs, Algorithm::Epase, Algorithm::SingleRollout] {
                let r = experiments::run_algorithm(
                    algo,
                    &params,
                    &domain,
                    &proposer,
                    &Budget::edges(100_000),
                )
                .map_err(|e| e.to_string())?;
                println!("{}", experiments::report_summary(&domain, &r));
                reports.push(r);
            }
            let traces: Vec<_> = reports
                .iter()
                .zip(colors)
                .map(|(r, color)| experiments::svg::Trace {
                    label: format!(
                        "{}: {}, cost {:.2}, {} edges evaluated",
                        r.stats.algorithm,
                        r.outcome.status().as_str(),
                        r.outcome.plan().cost(),
                        r.stats.edges_evaluated
                    ),
                    color,
                    plan: r.outcome.plan(),
                })
                .collect();
            experiments::svg::toy_svg(&domain, &traces, 48.0)
        }
        "panda-shelf" => {
            let domain = panda_domain(instance, None, None)?;
            let proposer = Locked::new(panda_proposer(&domain, critic.unwrap_or("field"))?);
            let params = AlgoParams {
                threads: 2,
                seed,
                w: 5.0,
                ..AlgoParams::default()
            };
            let r = experiments::run_algorithm(
                Algorithm::Pachs,
                &params,
                &domain,
                &proposer,
                &Budget::edges(100_000),
            )
            .map_err(|e| e.to_string())?;
            println!("{}", experiments::report_summary(&domain, &r));
            let title = format!(
                "PACHS on panda-shelf instance {}: {}, cost {:.2} rad, {} edges evaluated",
                instance.unwrap_or("0"),
                r.outcome.status().as_str(),
                r.outcome.plan().cost(),
                r.stats.edges_evaluated
            );
            experiments::svg::panda_svg(&domain, r.outcome.plan(), &title)
        }
        "pusht" => {
            let id: u64 = instance
                .unwrap_or("0")
                .parse()
                .map_err(|e| format!("--instance for pusht is a test-set index: {e}"))?;
            let domain =
                PushTDomain::new(pusht::instance(Variant::Fixed, id)).map_err(|e| e.to_string())?;
            let proposer = Locked::new(PushTHandProposer::new(domain.config()));
            let params = AlgoParams {
                threads: 2,
                seed,
                w: 5.0,
                ..AlgoParams::default()
            };
            let r = experiments::run_algorithm(
                Algorithm::Pachs,
                &params,
                &domain,
                &proposer,
                &Budget::edges(100_000),
            )
            .map_err(|e| e.to_string())?;
            println!("{}", experiments::report_summary(&domain, &r));
            let title = format!("PACHS on PushT (fixed goal) instance {id}: {}, {} steps, overlap {:.2}, {} edges evaluated", r.outcome.status().as_str(), r.outcome.plan().steps(), domain.overlap(r.outcome.plan().last()), r.stats.edges_evaluated);
            experiments::svg::pusht_svg(&domain, r.outcome.plan(), &title)
        }
        other => {
            return Err(format!(
                "unknown domain `{other}` (available: toy, panda-shelf, pusht)"
            ))
        }
    };
    std::fs::write(out, svg).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

/// What a bench accumulates over a set of searches with one algorithm.
#[derive(Default)]
struct Tally {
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
}

impl Tally {
    fn add<S>(&mut self, r: &pachs::SearchReport<S>) {
        if r.outcome.is_solved() {
            self.solved_instances.push(self.instances);
        }
        self.instances += 1;
        self.solved += r.outcome.is_solved() as u64;
        self.edges += r.stats.edges_evaluated;
        self.expansions += r.stats.expansions;
        self.time_s += r.stats.wall_time_s;
        self.times.push(r.stats.wall_time_s);
        if r.outcome.is_solved() {
            self.cost_solved += r.outcome.plan().cost();
        }
    }

    /// `solved`, `instances`, `edges_per_expansion`, `mean_edges_evaluated`,
    /// `mean_planning_time_s`, `mean_cost_solved` (null when nothing was solved),
    /// `solved_instances`.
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
        })
    }
}

/// The median of `v` (0 when empty).
fn median(v: &[f64]) -> f64 {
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
fn tally_row(extra: serde_json::Value, tally: &Tally) -> serde_json::Value {
    let mut row = extra;
    if let (Some(r), serde_json::Value::Object(t)) = (row.as_object_mut(), tally.json()) {
        r.extend(t);
    }
    row
}

fn bench_pusht(json: bool, instances: u64, budget: u64) -> Result<(), String> {
    use pachs::domain::Domain;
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
                        experiments::run_algorithm(algo, &params, &d, &p, &Budget::edges(budget))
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

fn bench_panda(json: bool, n: usize, instances: u64) -> Result<(), String> {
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
            .filter(|(q, a)| pachs::domain::Domain::evaluate(&domain, q, a).valid)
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
                let r = experiments::run_algorithm(algo, &params, &d, &p, &Budget::edges(100_000))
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
        "spheres": pachs::domain::panda::spheres::ARM_SPHERES.len(),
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

/// The shipped weights `weights/NAME.safetensors` (from the working directory, else the source
/// tree the binary was built from).
fn demo_runs<D: MotionPrimitives>(
    domain: &D,
    hand: &dyn ProposerHandle,
    weights: Option<&std::path::Path>,
    params: &AlgoParams,
    extra: &dyn Fn(&D::State) -> String,
) -> Result<(), String> {
    let budget = || Budget::edges(50_000).with_time_limit(Duration::from_secs(30));
    if let Some(w) = weights {
        check_model_for(w, domain.name())?;
    }
    let network = weights
        .map(|w| network_dispatcher(w, card_search(Some(w)).std_scale))
        .transpose()?;
    let mut runs: Vec<(&str, Algorithm, &dyn ProposerHandle)> = Vec::new();
    if let Some(n) = &network {
        runs.push(("trained SAC", Algorithm::SingleRollout, n));
        runs.push(("trained SAC", Algorithm::Pachs, n));
    }
    runs.push(("hand-made", Algorithm::SingleRollout, hand));
    runs.push(("hand-made", Algorithm::Pachs, hand));
    runs.push(("primitives", Algorithm::Epase, hand));
    for (label, algo, proposer) in runs {
        let report = experiments::run_algorithm(algo, params, domain, proposer, &budget())
            .map_err(|e| e.to_string())?;
        println!(
            "  [{label}] {}{}",
            experiments::report_summary(domain, &report),
            extra(report.outcome.plan().last())
        );
    }
    if let (Some(n), Some(w)) = (&network, weights) {
        println!(
            "  (trained model {}: {} batched submissions, mean batch {:.2})",
            w.display(),
            n.stats().submissions,
            n.stats().mean_batch()
        );
    }
    Ok(())
}

fn demo() -> Result<(), String> {
    println!("pachs demo: one instance of every domain; the shipped SAC models where there are some, hand-made proposers and ePA*SE for comparison.");
    let budget = || Budget::edges(50_000).with_time_limit(Duration::from_secs(30));
    println!("\n[toy] point mass among discs, instance `wall` (a wall with a gap; the straight line is blocked).");
    println!("  proposer: the toy domain's hand-made proposer (noisy goal-directed actions, obstacle-blind Q).");
    let domain = ToyDomain::new(ToyConfig::wall_with_gap()).map_err(|e| e.to_string())?;
    let proposer = Locked::new(ToyProposer::for_domain(&domain));
    let params = AlgoParams {
        threads: 2,
        ..AlgoParams::default()
    };
    for algo in [Algorithm::SingleRollout, Algorithm::Pachs, Algorithm::Epase] {
        let report = experiments::run_algorithm(algo, &params, &domain, &proposer, &budget())
            .map_err(|e| e.to_string())?;
        println!("  {}", experiments::report_summary(&domain, &report));
    }

    println!("\n[panda-shelf] Franka Panda, TCP into a shelf cell (test-set instance 1).");
    let weights = shipped_weights("panda_shelf");
    if weights.is_none() {
        println!("  (weights/panda_shelf.safetensors not found: hand-made proposer only)");
    }
    let domain = panda_domain(Some("1"), None, None)?;
    let hand = Locked::new(PandaHandProposer::for_domain(&domain));
    let params = AlgoParams {
        threads: 2,
        w: 5.0,
        horizon: 100,
        ..AlgoParams::default()
    };
    demo_runs(&domain, &hand, weights.as_deref(), &params, &|_| {
        String::new()
    })?;

    println!("\n[pusht] push the T onto ManiSkill's fixed goal pose (test-set instance 6; success at 90% overlap), rapier2d physics.");
    let weights = shipped_weights("pusht");
    if weights.is_none() {
        println!("  (weights/pusht.safetensors not found: hand-made proposer only)");
    }
    let domain = PushTDomain::new(pusht::instance(Variant::Fixed, 6)).map_err(|e| e.to_string())?;
    let hand = Locked::new(PushTHandProposer::new(domain.config()));
    let params = AlgoParams {
        threads: 2,
        w: 5.0,
        horizon: 400,
        ..AlgoParams::default()
    };
    let d2 = domain.clone();
    demo_runs(&domain, &hand, weights.as_deref(), &params, &move |s| {
        format!(" (final overlap {:.2})", d2.overlap(s))
    })?;
    println!("\n(solved plans were re-checked by replaying every edge through the domain)");
    Ok(())
}

#[allow(clippy::too_many_arguments)]
/// `pachs demos` options.
struct DemosArgs {
    domain: String,
    proposer: String,
    variant: String,
    instances: usize,
    budget: u64,
    seed: u64,
    threads: usize,
    k: usize,
    w: f64,
    out: std::path::PathBuf,
    json: bool,
}

fn demos_cmd(a: &DemosArgs) -> Result<(), String> {
    use pachs::train::{collect_demos, demos::Demos, tasks, DemoProposer};
    if a.instances == 0 || a.budget == 0 {
        return Err("--instances and --budget must be positive".into());
    }
    let pachs_cfg = pachs::search::pachs::PachsConfig {
        threads: a.threads,
        k: a.k,
        w: a.w,
        ..pachs::search::pachs::PachsConfig::default()
    };
    pachs_cfg.validate().map_err(|e| e.to_string())?;
    let network = if a.proposer == "hand" {
        None
    } else {
        check_model_for(std::path::Path::new(&a.proposer), &a.domain)?;
        Some(network_dispatcher(
            std::path::Path::new(&a.proposer),
            card_search(Some(std::path::Path::new(&a.proposer))).std_scale,
        )?)
    };
    let bar = indicatif::ProgressBar::new(a.instances as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} demos [{bar:30}] {pos}/{len} (eta {eta})",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    fn run<T: tasks::Task>(
        task: &T,
        a: &DemosArgs,
        cfg: &pachs::search::pachs::PachsConfig,
        network: Option<&Dispatcher>,
        hand: &pachs::train::ProposerFactory<T::D>,
        bar: &indicatif::ProgressBar,
    ) -> Result<(Demos, pachs::train::CollectReport), String> {
        use pachs::domain::Domain;
        let probe =
            task.sample(&mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0));
        let source = if network.is_some() {
            format!(
                "pachs demos: PACHS with {} on {} training instances, seed {}",
                a.proposer, a.instances, a.seed
            )
        } else {
            format!(
                "pachs demos: PACHS with the hand-made proposer on {} training instances, seed {}",
                a.instances, a.seed
            )
        };
        let mut d = Demos::new(
            task.name(),
            task.observation_layout(),
            probe.observation_dim(),
            probe.action_dim(),
            &source,
        );
        let proposer = match network {
            Some(n) => DemoProposer::Shared(n),
            None => DemoProposer::PerInstance(hand),
        };
        let r = collect_demos(
            task,
            proposer,
            cfg,
            a.budget,
            a.instances,
            a.seed,
            &mut d,
            Some(bar),
        )
        .map_err(|e| e.to_string())?;
        Ok((d, r))
    }
    let (demos, report) = match a.domain.as_str() {
        "toy" => run(
            &tasks::ToyTask,
            a,
            &pachs_cfg,
            network.as_ref(),
            &|d: &pachs::domain::toy::ToyDomain| {
                Ok(Box::new(Locked::new(toy_proposer(d, "euclidean")?)) as Box<dyn ProposerHandle>)
            },
            &bar,
        )?,
        "panda-shelf" => run(
            &tasks::PandaShelfTask::default(),
            a,
            &pachs_cfg,
            network.as_ref(),
            &|d: &PandaDomain| {
                Ok(Box::new(Locked::new(panda_proposer(d, "field")?)) as Box<dyn ProposerHandle>)
            },
            &bar,
        )?,
        "pusht" => run(
            &tasks::PushTTask::new(a.variant.parse()?),
            a,
            &pachs_cfg,
            network.as_ref(),
            &|d: &PushTDomain| {
                Ok(Box::new(Locked::new(PushTHandProposer::new(d.config())))
                    as Box<dyn ProposerHandle>)
            },
            &bar,
        )?,
        other => {
            return Err(format!(
                "unknown domain `{other}` (toy, panda-shelf, pusht)"
            ))
        }
    };
    bar.finish_and_clear();
    demos.save(&a.out).map_err(|e| e.to_string())?;
    let out = json!({
        "domain": a.domain,
        "proposer": a.proposer,
        "out": a.out.display().to_string(),
        "report": report,
        "episodes": demos.episodes(),
        "transitions": demos.len(),
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        println!(
            "solved {}/{} training instances, {} transitions in {} ({:.1} s)",
            report.solved,
            report.instances,
            demos.len(),
            a.out.display(),
            report.wall_s
        );
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn train_cmd(
    domain: &str,
    out: &std::path::Path,
    name: &str,
    config: Option<&std::path::Path>,
    seed: Option<u64>,
    steps: Option<u64>,
    resume: bool,
    backend: &str,
    print_config: bool,
) -> Result<(), String> {
    use pachs::train::{self, tasks, TrainConfig, TrainOptions};
    let mut cfg = TrainConfig::for_task(domain).map_err(|e| e.to_string())?;
    if let Some(path) = config {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        // Fields in the file override the domain's defaults.
        let mut base = serde_json::to_value(&cfg).expect("config serialises");
        let over: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let (Some(b), Some(o)) = (base.as_object_mut(), over.as_object()) else {
            return Err(format!("{}: expected a JSON object", path.display()));
        };
        for (k, v) in o {
            b.insert(k.clone(), v.clone());
        }
        cfg = serde_json::from_value(base).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if let Some(s) = seed {
        cfg.seed = s;
    }
    if let Some(s) = steps {
        cfg.total_steps = s;
    }
    cfg.check().map_err(|e| e.to_string())?;
    if print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&cfg).expect("config serialises")
        );
        return Ok(());
    }
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    if backend == BackendChoice::Cpu && std::env::var_os("BURN_DEVICE").is_none() {
        // Burn materialises resumed optimiser moments on `Device::default()` (GPUs first):
        // a CPU run keeps them on the CPU, also where the wgpu feature is built but no adapter
        // exists. (No other thread runs yet.)
        std::env::set_var("BURN_DEVICE", "flex");
    }
    let dev = pachs::policy::backend::select(backend).map_err(|e| e.to_string())?;
    eprintln!("training {domain} on {}", dev.name);
    let mut provenance = std::collections::BTreeMap::new();
    provenance.insert(
        "command".into(),
        json!(std::env::args().collect::<Vec<_>>().join(" ")),
    );
    provenance.insert("machine".into(), json!(machine_description()));
    provenance.insert("pachs_version".into(), json!(env!("CARGO_PKG_VERSION")));
    let opts = TrainOptions {
        out: out.to_path_buf(),
        name: name.to_string(),
        resume,
        progress: true,
        device: dev.device.clone(),
        device_name: dev.name.to_string(),
        provenance,
    };
    let summary = match domain {
        "toy" => train::train(&tasks::ToyTask, &cfg, &opts),
        "panda-shelf" => train::train(&tasks::PandaShelfTask::default(), &cfg, &opts),
        "pusht" => train::train(
            &tasks::PushTTask {
                // `mixed`: half of the training instances with the fixed goal, half random.
                variant: if cfg.variant == "mixed" {
                    Variant::Fixed
                } else {
                    cfg.variant.parse()?
                },
                near_goal: cfg.curriculum,
                random_share: if cfg.variant == "mixed" { 0.5 } else { 0.0 },
            },
            &cfg,
            &opts,
        ),
        other => return Err(format!("unknown domain `{other}`")),
    }
    .map_err(|e| e.to_string())?;
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "steps": summary.steps,
            "updates": summary.updates,
            "episodes": summary.episodes,
            "wall_s": summary.wall_s,
            "updates_per_s": summary.updates_per_s,
            "weights": summary.weights,
            "eval": summary.eval,
        }))
        .expect("summary serialises")
    );
    Ok(())
}

/// CPU model and core count, for model cards.
fn eval_cmd(
    weights_path: &std::path::Path,
    domain: &str,
    variant: &str,
    episodes: usize,
    horizon: Option<usize>,
    backend: &str,
    json_out: bool,
) -> Result<(), String> {
    use pachs::train::{eval, tasks, tasks::Task};
    if episodes == 0 {
        return Err("--episodes must be positive".into());
    }
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    let p = {
        check_model_for(weights_path, domain)?;
        NetworkProposer::load(weights_path, Layout::Pachs, backend).map_err(|e| e.to_string())?
    };
    let card = pachs::policy::weights::ModelCard::load(
        &pachs::policy::weights::ModelCard::path_for(weights_path),
    )
    .map_err(|e| e.to_string())?;
    if card.domain != domain {
        return Err(format!(
            "the model was trained on `{}`, not `{domain}`",
            card.domain
        ));
    }
    let horizon = horizon.unwrap_or_else(|| {
        card.provenance
            .get("config")
            .and_then(|c| c.get("max_episode_steps"))
            .and_then(|v| v.as_u64())
            .map_or(200, |v| v as usize)
    });
    let report = match domain {
        "toy" => eval::evaluate(&tasks::ToyTask.test_set(episodes), p, horizon),
        "panda-shelf" => eval::evaluate(
            &tasks::PandaShelfTask::default().test_set(episodes),
            p,
            horizon,
        ),
        "pusht" => {
            let variant: Variant = variant.parse()?;
            eval::evaluate(
                &tasks::PushTTask::new(variant).test_set(episodes),
                p,
                horizon,
            )
        }
        other => return Err(format!("unknown domain `{other}`")),
    };
    if json_out {
        println!("{}", serde_json::to_string_pretty(&report).expect("report"));
    } else {
        println!(
            "{domain}: single rollout solved {}/{} ({:.0}%), mean cost {}; critic Spearman {} over {} states",
            report.successes,
            report.episodes,
            100.0 * report.success_rate,
            report.mean_cost_solved.map_or("-".into(), |c| format!("{c:.3}")),
            report.spearman.map_or("-".into(), |s| format!("{s:.3}")),
            report.spearman_states
        );
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
/// `pachs bench trained` options.
struct TrainedBench {
    domain: String,
    weights: Option<std::path::PathBuf>,
    variant: String,
    instances: usize,
    budget: u64,
    w: Option<f64>,
    threads: usize,
    std_scale: Option<f32>,
    step_cost: Option<f64>,
    widen: Option<u32>,
    algos: Option<String>,
    json: bool,
}

/// The rows of `bench trained`: label, algorithm, whether the critic is on.
const TRAINED_RUNS: [(&str, Algorithm, bool); 6] = [
    ("single-rollout", Algorithm::SingleRollout, true),
    ("parallel-rollout", Algorithm::ParallelRollout, true),
    ("beam", Algorithm::Beam, true),
    ("pachs", Algorithm::Pachs, true),
    ("pachs-critic-off", Algorithm::Pachs, false),
    ("epase", Algorithm::Epase, true),
];

fn bench_trained(b: &TrainedBench) -> Result<(), String> {
    use pachs::train::tasks::{self, Task};
    if b.instances == 0 || b.budget == 0 || b.threads == 0 {
        return Err("--instances, --budget and --threads must be positive".into());
    }
    let (name, horizon) = match b.domain.as_str() {
        "panda-shelf" => ("panda_shelf", 100),
        "pusht" => ("pusht", 200),
        other => return Err(format!("unknown domain `{other}` (panda-shelf, pusht)")),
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
    let params = AlgoParams {
        threads: b.threads,
        w: b.w.or(card.w).unwrap_or(5.0),
        horizon,
        step_cost: b.step_cost.unwrap_or(card.step_cost),
        widen: b.widen.unwrap_or(card.widen),
        ..AlgoParams::default()
    };
    let dispatcher = network_dispatcher(&path, std_scale)?;
    let rows = match b.domain.as_str() {
        "panda-shelf" => {
            let set = tasks::PandaShelfTask::default().test_set(b.instances);
            trained_rows(&set, &dispatcher, b.budget, &params, &runs)?
        }
        _ => {
            let v: Variant = b.variant.parse()?;
            let set = tasks::PushTTask::new(v).test_set(b.instances);
            trained_rows(&set, &dispatcher, b.budget, &params, &runs)?
        }
    };
    let report = json!({
        "domain": b.domain,
        "variant": b.variant,
        "weights": path.display().to_string(),
        "instances": b.instances,
        "edge_budget": b.budget,
        "w": params.w,
        "threads": b.threads,
        "std_scale": std_scale,
        "step_cost": params.step_cost,
        "widen": params.widen,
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

fn trained_rows<D: MotionPrimitives>(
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
        for d in set {
            let r = experiments::run_algorithm(algo, &params, d, network, &Budget::edges(budget))
                .map_err(|e| e.to_string())?;
            if r.outcome.is_solved() {
                if let Some((q, rest)) =
                    pachs::train::eval::critic_along(d, r.outcome.plan(), network)
                {
                    critic.extend(q);
                    realised.extend(rest);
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
                "critic_spearman": pachs::train::eval::spearman(&critic, &realised),
                "critic_spearman_states": critic.len(),
            }),
            &tally,
        ));
    }
    bar.finish_and_clear();
    Ok(rows)
}

fn bench_train(
    json_out: bool,
    updates: usize,
    batches: &[usize],
    hidden: usize,
    backend: &str,
) -> Result<(), String> {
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo => demo(),
        Command::Plan(args) => plan(args),
        Command::ClosedLoop(args) => pachs::cli::experiments::closed_loop(&args),
        Command::Experiments { which } => pachs::cli::experiments::experiments(&which),
        Command::Serve(args) => pachs::cli::serve::run(args),
        Command::Bench {
            which: BenchCommand::Serve(a),
        } => pachs::cli::reliability::bench_serve(&a),
        Command::Bench {
            which: BenchCommand::Overshoot(a),
        } => pachs::cli::reliability::bench_overshoot(&a),
        Command::Bench {
            which: BenchCommand::Stress(a),
        } => pachs::cli::reliability::bench_stress(&a),
        Command::Render {
            domain,
            instance,
            critic,
            out,
            seed,
        } => render(&domain, instance.as_deref(), critic.as_deref(), &out, seed),
        Command::Panda { which } => panda_cmd(which),
        Command::Pusht { which } => pusht_cmd(which),
        Command::Train {
            domain,
            out,
            name,
            config,
            seed,
            steps,
            resume,
            backend,
            print_config,
        } => train_cmd(
            &domain,
            &out,
            &name,
            config.as_deref(),
            seed,
            steps,
            resume,
            &backend,
            print_config,
        ),
        Command::Demos {
            domain,
            proposer,
            variant,
            instances,
            budget,
            seed,
            threads,
            k,
            w,
            out,
            json,
        } => demos_cmd(&DemosArgs {
            domain,
            proposer,
            variant,
            instances,
            budget,
            seed,
            threads,
            k,
            w,
            out,
            json,
        }),
        Command::Curves { log, out, title } => pachs::train::curves::read_csv(&log)
            .and_then(|rows| pachs::train::curves::plot(&out, &rows, &title))
            .map_err(|e| e.to_string()),
        Command::Eval {
            weights,
            domain,
            variant,
            episodes,
            horizon,
            backend,
            json,
        } => eval_cmd(
            &weights, &domain, &variant, episodes, horizon, &backend, json,
        ),
        Command::Inspect {
            weights,
            layout,
            obs,
            action,
            backend,
            json,
        } => inspect(&weights, &layout, &obs, action.as_deref(), &backend, json),
        Command::Bench {
            which:
                BenchCommand::Trained {
                    domain,
                    weights,
                    variant,
                    instances,
                    budget,
                    w,
                    threads,
                    std_scale,
                    step_cost,
                    widen,
                    algos,
                    json,
                },
        } => bench_trained(&TrainedBench {
            domain,
            weights,
            variant,
            instances,
            budget,
            w,
            threads,
            std_scale,
            step_cost,
            widen,
            algos,
            json,
        }),
        Command::Bench {
            which:
                BenchCommand::Train {
                    json,
                    updates,
                    batches,
                    hidden,
                    backend,
                },
        } => bench_train(json, updates, &batches, hidden, &backend),
        Command::Bench {
            which:
                BenchCommand::Inference {
                    json,
                    backend,
                    obs,
                    act,
                    hidden,
                    k,
                    batches,
                },
        } => bench_inference(json, &backend, obs, act, hidden, k, batches),
        Command::Bench {
            which:
                BenchCommand::Pusht {
                    json,
                    instances,
                    budget,
                },
        } => bench_pusht(json, instances, budget),
        Command::Bench {
            which: BenchCommand::Panda { json, n, instances },
        } => bench_panda(json, n, instances),
        Command::Bench {
            which:
                BenchCommand::Threads {
                    json,
                    threads,
                    work_ms,
                    edges,
                    repeats,
                    instances,
                },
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
