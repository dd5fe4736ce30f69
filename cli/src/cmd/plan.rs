//! `pachs plan` (one instance, one algorithm) and `pachs demo`.

use clap::Args;
use pachs::domain::panda::problem::PandaProblem;
use pachs::domain::panda::proposer::PandaHandProposer;
use pachs::domain::panda::scene::Scene;
use pachs::domain::panda::PandaDomain;
use pachs::domain::pusht;
use pachs::domain::pusht::problem::PushTProblem;
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::PushTConfig;
use pachs::domain::pusht::PushTDomain;
use pachs::domain::pusht::Variant;
use pachs::domain::spec::ProblemSpec;
use pachs::domain::toy::problem::ToyProblem;
use pachs::domain::toy::ToyConfig;
use pachs::domain::toy::ToyDomain;
use pachs::domain::toy::ToyProposer;
use pachs::domain::Domain;
use pachs::domain::DomainKind;
use pachs::domain::SyntheticWork;
use pachs::models::card_search;
use pachs::models::check_model_for;
use pachs::models::shipped_weights;
use pachs::planner::{
    panda_problem, BudgetSpec, HandCritic, ModelOptions, PlanRequest, Planner, PlannerConfig,
    PlannerError, ProposerChoice,
};
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::Dispatcher;
use pachs::policy::dispatch::DispatcherConfig;
use pachs::policy::weights::Layout;
use pachs::policy::Locked;
use pachs::policy::ProposerHandle;
use pachs::problem::{self, Problem};
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use pachs::search::Budget;
use serde_json::json;
use std::collections::BTreeMap;
use std::time::Duration;

#[derive(Args)]
/// Flags of `pachs plan`.
pub struct PlanArgs {
    /// Domain: toy, panda-shelf or pusht.
    #[arg(long, default_value = "toy")]
    domain: String,
    /// Algorithm: pachs, epase, single-rollout, parallel-rollout, beam.
    #[arg(long, default_value = "pachs")]
    algo: Algorithm,
    /// Instance. toy: open-field, wall (default), u-trap, enclosed, easy:SEED, cluttered:SEED,
    /// trap:SEED. panda-shelf, pusht: an instance index (default 0; 0..100 is the test set).
    #[arg(long)]
    instance: Option<String>,
    /// A toy or PushT configuration as JSON: the whole problem (refused beside --instance,
    /// --instance-seed or --variant).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// pusht: the variant (fixed, random, obstacles; default fixed). Refused beside --config
    /// (the configuration names its problem) and on the other domains.
    #[arg(long)]
    variant: Option<Variant>,
    /// pusht: draw a fresh instance with this seed instead of a test-set instance.
    #[arg(long)]
    instance_seed: Option<u64>,
    /// pusht: the goal test, `exact` (the T's exact overlap) or `maniskill` (ManiSkill
    /// PushT-v1's 64 x 64 raster: a plan that ends solved is solved in ManiSkill's eyes), over
    /// the instance's or the configuration's.
    #[arg(long)]
    success: Option<pachs::domain::pusht::SuccessRule>,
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
    /// PACHS: asynchronous expansions, up to N waiting for the network at once while the
    /// workers go on evaluating edges (0: a worker waits for its expansion).
    #[arg(long, default_value_t = 0)]
    in_flight: usize,
    /// PACHS: stop with `no_solution` as soon as OPEN runs empty, instead of expanding every
    /// state once more with fresh samples and the motion primitives first (the default: a
    /// search that answers; see `PachsConfig::recover`).
    #[arg(long)]
    no_recover: bool,
    /// PACHS: epsilon-greedy exploration, the probability in [0, 1] that a worker takes a
    /// random edge of OPEN instead of the best [default: 0, best-first]
    #[arg(long)]
    epsilon: Option<f64>,
    /// Most edges evaluated [default: 100000 when neither --budget-expansions nor --time-limit
    /// is given, so that every algorithm returns on its own: parallel rollout restarts until
    /// its budget ends].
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
    /// Key layout of --weights: pachs (default), cleanrl, maniskill.
    #[arg(long)]
    layout: Option<String>,
    /// Backend of the networks of --weights: auto, wgpu, cpu (default: PACHS_BACKEND, else
    /// auto).
    #[arg(long)]
    backend: Option<String>,
    /// Most observations per batched network call of the dispatcher.
    #[arg(long, default_value_t = 256)]
    max_batch: usize,
    /// With --weights: multiplier of the actor's sampling standard deviation (1 = the policy's
    /// own; wider proposals help the search, see docs/models.md). Default: the model card's
    /// `search.std_scale`, else 1.
    #[arg(long, allow_hyphen_values = true)]
    std_scale: Option<f32>,
}

pub(crate) fn toy_instance(name: &str) -> Result<ToyConfig, String> {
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

/// A dispatcher thread owning the network proposer of `path` (CPU backend unless
/// `PACHS_BACKEND` says otherwise).
pub(crate) fn network_dispatcher(
    path: &std::path::Path,
    std_scale: f32,
) -> Result<Dispatcher, String> {
    let backend = BackendChoice::from_env().map_err(|e| e.to_string())?;
    Ok(pachs::models::network_dispatcher(
        path,
        std_scale,
        backend,
        DispatcherConfig::default(),
    )?)
}

/// The request `pachs plan`'s flags describe (problem, algorithm and settings, budget,
/// proposer). Settings not given on the command line (`w`, `step_cost`, `widen`) are left to
/// the model card, as the [`Planner`] does for every request.
pub(crate) fn request_of(args: &PlanArgs) -> Result<PlanRequest, String> {
    if args.config.is_some()
        && (args.instance.is_some() || args.instance_seed.is_some() || args.variant.is_some())
    {
        return Err(
            "--config is the whole problem: give it without --instance, --instance-seed or --variant"
                .into(),
        );
    }
    let kind: DomainKind = args.domain.parse()?;
    if args.config.is_some() && kind == DomainKind::PandaShelf {
        return Err(
            "--config is a toy or PushT configuration; panda-shelf takes --scene and --goal".into(),
        );
    }
    // Flags only a trained model or the toy's synthetic edge cost reads.
    if args.weights.is_none() {
        for (flag, given) in [
            ("--std-scale", args.std_scale.is_some()),
            ("--layout", args.layout.is_some()),
            ("--backend", args.backend.is_some()),
        ] {
            if given {
                return Err(format!(
                    "{flag} applies to a trained model: give it with --weights"
                ));
            }
        }
    }
    if args.work_ms != 0.0 && kind != DomainKind::Toy {
        return Err(format!(
            "--work-ms is the toy domain's synthetic edge cost; {} edges cost what their \
             physics costs",
            args.domain
        ));
    }
    let mut req = PlanRequest::new(problem_of(args, kind)?);
    req.algorithm = args.algo;
    // JSON carries no NaN or infinity: refuse them here, with the search's own wording.
    for (name, v) in [
        ("w", args.w),
        ("step_cost", args.step_cost),
        ("epsilon", args.epsilon),
    ] {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            return Err(format!(
                "invalid parameter `{name}`: must be finite, got {v}"
            ));
        }
    }
    let mut params = json!({
        "threads": args.threads,
        "k": args.k,
        "seed": args.seed,
        "include_mean": !args.no_mean,
        "beam_width": args.beam_width,
        "horizon": args.horizon,
        "max_rollouts": (args.max_rollouts > 0).then_some(args.max_rollouts),
        "in_flight": args.in_flight,
        "recover": !args.no_recover,
    });
    for (name, v) in [
        ("w", args.w.map(|w| json!(w))),
        ("step_cost", args.step_cost.map(|c| json!(c))),
        ("widen", args.widen.map(|n| json!(n))),
        ("epsilon", args.epsilon.map(|e| json!(e))),
    ] {
        if let Some(v) = v {
            params[name] = v;
        }
    }
    req.params = Some(params);
    if let Some(t) = args.time_limit {
        if !(t.is_finite() && t >= 0.0) {
            return Err(format!(
                "--time-limit must be finite and non-negative, got {t}"
            ));
        }
    }
    let unbounded = args.budget_edges.is_none()
        && args.budget_expansions.is_none()
        && args.time_limit.is_none();
    req.budget = BudgetSpec {
        max_edges: if unbounded {
            Some(DEFAULT_BUDGET_EDGES)
        } else {
            args.budget_edges
        },
        max_expansions: args.budget_expansions,
        time_limit_s: args.time_limit,
    };
    req.proposer = match args.weights {
        Some(_) => ProposerChoice::Model,
        None => ProposerChoice::Hand,
    };
    Ok(req)
}

/// The problem `pachs plan`'s flags name, typed by `kind`: a flag of another domain's problem
/// is refused by name (as the planner refuses such a field of a JSON request), not ignored.
fn problem_of(args: &PlanArgs, kind: DomainKind) -> Result<Problem, String> {
    // The hand-made proposer's critic (toy and Panda): an unknown one is named on every domain.
    let hand_critic = args
        .critic
        .as_deref()
        .map(str::parse::<HandCritic>)
        .transpose()?;
    for (field, given) in [
        ("variant", args.variant.is_some()),
        ("instance_seed", args.instance_seed.is_some()),
        ("success", args.success.is_some()),
        ("scene", args.scene.is_some()),
        ("goal", args.goal.is_some()),
        ("hand_critic", hand_critic.is_some()),
    ] {
        if given {
            problem::check_owner(kind, field).map_err(|e| e.describe(flag_of))?;
        }
    }
    // A test-set index (default 0) on the Panda and PushT.
    let index = || -> Result<Option<u64>, String> {
        let id = args.instance.as_deref().unwrap_or("0");
        id.parse()
            .map(Some)
            .map_err(|e| format!("--instance for {} is a test-set index: {e}", args.domain))
    };
    Ok(match kind {
        DomainKind::Toy => ToyProblem {
            toy: Some(toy_config_of(args)?),
            hand_critic,
        }
        .into(),
        DomainKind::PandaShelf => PandaProblem {
            instance: index()?,
            scene: args
                .scene
                .as_deref()
                .map(Scene::from_file)
                .transpose()
                .map_err(|e| e.to_string())?,
            goal: args
                .goal
                .as_deref()
                .map(|g| {
                    <[f64; 3]>::try_from(g)
                        .map_err(|_| format!("--goal takes 3 values x,y,z, got {}", g.len()))
                })
                .transpose()?,
            hand_critic,
        }
        .into(),
        DomainKind::Pusht => {
            let mut p = PushTProblem {
                variant: args.variant,
                instance_seed: args.instance_seed,
                success: args.success,
                ..PushTProblem::default()
            };
            match (&args.config, args.instance_seed) {
                (Some(path), _) => {
                    p.pusht = Some(super::read_json::<PushTConfig>(path, "PushT config")?);
                }
                (None, Some(_)) if args.instance.is_none() => {}
                // An index beside a seed goes in too, even one that does not parse: the spec
                // refuses the pair, and the pair is the mistake to name.
                (None, Some(_)) => p.instance = Some(index().ok().flatten().unwrap_or(0)),
                (None, None) => p.instance = index()?,
            }
            p.into()
        }
    })
}

/// The planner `pachs plan` runs its one request on: the model of `--weights` (if any) behind
/// one dispatcher, no wall-clock limit unless the request sets one.
pub(crate) fn planner_of(args: &PlanArgs) -> Result<Planner, String> {
    let mut cfg = PlannerConfig {
        weights: BTreeMap::new(),
        model_options: BTreeMap::new(),
        backend: BackendChoice::Cpu,
        dispatcher: DispatcherConfig {
            max_batch: args.max_batch,
            ..DispatcherConfig::default()
        },
        max_concurrent: 1,
        max_time_limit: NO_TIME_LIMIT,
        cap_params: false,
        batch_invariant: false,
    };
    if let Some(path) = &args.weights {
        cfg.weights.insert(args.domain.clone(), path.clone());
        let layout: Layout = args
            .layout
            .as_deref()
            .unwrap_or("pachs")
            .parse()
            .map_err(|e: pachs::policy::weights::WeightsError| e.to_string())?;
        cfg.model_options.insert(
            args.domain.clone(),
            ModelOptions {
                layout,
                std_scale: args.std_scale,
            },
        );
        cfg.backend = match &args.backend {
            Some(b) => b.parse::<BackendChoice>().map_err(|e| e.to_string())?,
            None => BackendChoice::from_env().map_err(|e| e.to_string())?,
        };
    }
    Planner::new(cfg).map_err(cli_error)
}

/// A planner error in the command line's words: a model's or a request's problem without the
/// service's `model:` / `bad request:` prefix.
pub(crate) fn cli_error(e: PlannerError) -> String {
    match e {
        PlannerError::Model(m) | PlannerError::BadRequest(m) => m,
        PlannerError::Field(f) => f.to_string(),
        other => other.to_string(),
    }
}

/// The flag that sets a request field (the field's own name where no flag maps to it).
pub(crate) fn flag_of(field: &str) -> String {
    let flag = match field {
        "hand_critic" => "--critic",
        "instance_seed" => "--instance-seed",
        "instance" => "--instance",
        "variant" => "--variant",
        "success" => "--success",
        "scene" => "--scene",
        "goal" => "--goal",
        "pusht" | "toy" => "--config",
        other => return format!("`{other}`"),
    };
    format!("`{flag}`")
}

/// A planner error in the command line's words: the request fields it names as the flags
/// that set them.
fn flag_error(e: PlannerError) -> String {
    match e {
        PlannerError::Field(f) => f.describe(flag_of),
        other => cli_error(other),
    }
}

/// The edge budget of `pachs plan` when it is given no budget at all.
pub(crate) const DEFAULT_BUDGET_EDGES: u64 = 100_000;

/// "No limit" for a command-line search: ten years.
const NO_TIME_LIMIT: Duration = Duration::from_secs(10 * 365 * 24 * 3600);

/// Runs `pachs plan`: one request on a [`Planner`] of its own.
pub fn plan(args: PlanArgs) -> Result<(), String> {
    let req = request_of(&args)?;
    // Flags that do not go together are refused before a model is loaded.
    req.check_fields()
        .map_err(|e| flag_error(PlannerError::Field(e)))?;
    let planner = planner_of(&args)?;
    let answer = planner.plan_answer(&req, None, None).map_err(flag_error)?;
    let dispatcher = planner.dispatcher(&args.domain);
    if args.json {
        let mut v = answer.report;
        if let Some(d) = dispatcher {
            let st = d.stats();
            v["dispatch"] = json!({"mean_batch": st.mean_batch(), "stats": st});
        }
        println!("{}", serde_json::to_string(&v).map_err(|e| e.to_string())?);
    } else {
        println!("{}", answer.summary);
        if let Some(d) = dispatcher {
            println!(
                "  proposer {}: {} submissions, mean batch {:.2}",
                answer.report["proposer"].as_str().unwrap_or("?"),
                d.stats().submissions,
                d.stats().mean_batch()
            );
        }
    }
    Ok(())
}

pub(crate) fn toy_config_of(args: &PlanArgs) -> Result<ToyConfig, String> {
    let mut cfg = match &args.config {
        Some(path) => super::read_json(path, "toy config")?,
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
    Ok(cfg)
}

pub(crate) fn panda_domain(instance: Option<&str>) -> Result<PandaDomain, String> {
    let id: u64 = instance
        .unwrap_or("0")
        .parse()
        .map_err(|e| format!("--instance for panda-shelf is a test-set index: {e}"))?;
    panda_problem(id, None, None).map_err(|e| e.to_string())
}

pub(crate) fn panda_proposer(
    domain: &PandaDomain,
    critic: &str,
) -> Result<PandaHandProposer, String> {
    let spec = PandaProblem {
        hand_critic: Some(critic.parse()?),
        ..PandaProblem::default()
    };
    Ok(spec.hand_proposer(domain))
}

pub(crate) fn toy_proposer(domain: &ToyDomain, critic: &str) -> Result<ToyProposer, String> {
    let spec = ToyProblem {
        hand_critic: Some(critic.parse()?),
        toy: None,
    };
    Ok(spec.hand_proposer(domain))
}

/// The shipped weights `weights/NAME.safetensors` (from the working directory, else the source
/// tree the binary was built from).
pub(crate) fn demo_runs<D: Domain>(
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
    // The trained model searches at its card's settings, the hand-made proposer at `params`.
    let network = weights
        .map(|w| {
            let card = card_search(Some(w));
            network_dispatcher(w, card.std_scale).map(|n| (n, params.clone().with_card(&card)))
        })
        .transpose()?;
    let mut runs: Vec<(&str, Algorithm, &dyn ProposerHandle, &AlgoParams)> = Vec::new();
    if let Some((n, p)) = &network {
        runs.push(("trained SAC", Algorithm::SingleRollout, n, p));
        runs.push(("trained SAC", Algorithm::Pachs, n, p));
    }
    runs.push(("hand-made", Algorithm::SingleRollout, hand, params));
    runs.push(("hand-made", Algorithm::Pachs, hand, params));
    runs.push(("primitives", Algorithm::Epase, hand, params));
    for (label, algo, proposer, params) in runs {
        let report = pachs::search::run_algorithm(algo, params, domain, proposer, &budget())
            .map_err(|e| e.to_string())?;
        println!(
            "  [{label}] {}{}",
            pachs::search::report_summary(domain, &report),
            extra(report.outcome.plan().last())
        );
    }
    if let (Some((n, _)), Some(w)) = (&network, weights) {
        println!(
            "  (trained model {}, {}: {} batched submissions, mean batch {:.2})",
            w.display(),
            n.name(),
            n.stats().submissions,
            n.stats().mean_batch()
        );
    }
    Ok(())
}

/// Runs `pachs demo`.
pub fn demo() -> Result<(), String> {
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
        let report = pachs::search::run_algorithm(algo, &params, &domain, &proposer, &budget())
            .map_err(|e| e.to_string())?;
        println!("  {}", pachs::search::report_summary(&domain, &report));
    }

    println!("\n[panda-shelf] Franka Panda, TCP into a shelf cell (test-set instance 1).");
    let weights = shipped_weights("panda_shelf");
    if weights.is_none() {
        println!("  (weights/panda_shelf.safetensors not found: hand-made proposer only)");
    }
    let domain = panda_domain(Some("1"))?;
    let hand = Locked::new(PandaHandProposer::for_domain(&domain));
    let params = AlgoParams {
        threads: 2,
        w: pachs::policy::weights::MODEL_W,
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
        w: pachs::policy::weights::MODEL_W,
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
