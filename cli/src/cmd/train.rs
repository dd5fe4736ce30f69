//! `pachs demos`, `pachs train`, `pachs curves` and `pachs eval`.

use super::plan::network_dispatcher;
use super::plan::panda_proposer;
use super::plan::toy_proposer;
use clap::Args;
use pachs::domain::panda::PandaDomain;
use pachs::domain::pusht::proposer::PushTHandProposer;
use pachs::domain::pusht::PushTDomain;
use pachs::domain::pusht::Variant;
use pachs::domain::DomainKind;
use pachs::models::card_search;
use pachs::models::check_model_for;
use pachs::models::machine_description;
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::Dispatcher;
use pachs::policy::network::NetworkProposer;
use pachs::policy::weights::Layout;
use pachs::policy::Locked;
use pachs::policy::ProposerHandle;
use serde_json::json;

/// Flags of `pachs demos`.
#[derive(Args, Debug)]
pub struct DemosArgs {
    /// Domain: toy, panda-shelf or pusht.
    #[arg(long)]
    pub domain: String,
    /// `hand` (the domain's hand-made proposer, with its obstacle-aware field) or a weights
    /// file (safetensors with its card).
    #[arg(long, default_value = "hand")]
    pub proposer: String,
    /// PushT variant of the training instances (fixed, random, obstacles).
    #[arg(long, default_value = "fixed")]
    pub variant: String,
    /// Training instances to search.
    #[arg(long, default_value_t = 200)]
    pub instances: usize,
    /// Edge budget per search.
    #[arg(long, default_value_t = 100_000)]
    pub budget: u64,
    /// Seed of the instance draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// PACHS threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// PACHS K.
    #[arg(long, default_value_t = 8)]
    pub k: usize,
    /// PACHS w.
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
    pub w: f64,
    /// DAgger-style starts: roll the proposer's mean action out from each instance's start
    /// first and, when the rollout fails, run this many searches from states along it (the
    /// last where it came closest to the goal). 0: one search from each instance's start.
    #[arg(long, default_value_t = 0)]
    pub from_rollout: usize,
    /// Most steps of those rollouts (default 200; only with `--from-rollout`).
    #[arg(long)]
    pub rollout_horizon: Option<usize>,
    /// Multiplier of the trained proposer's sampling standard deviation (default: its card's
    /// `search.std_scale`, else 1); only with a weights file.
    #[arg(long, allow_hyphen_values = true)]
    pub std_scale: Option<f32>,
    /// PushT: the duplicate-detection lattice's cell in metres (pusher and block position;
    /// default: the domain's, 0.01), as `bench trained --key-resolution`.
    #[arg(long)]
    pub key_resolution: Option<f64>,
    /// PushT: the lattice's cell in block yaw, radians (default: the domain's, 2 pi / 60).
    #[arg(long)]
    pub yaw_resolution: Option<f64>,
    /// Output file (written only when everything succeeded).
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

impl DemosArgs {
    /// The rollout horizon in effect: `--rollout-horizon`, else 200.
    fn horizon(&self) -> usize {
        self.rollout_horizon.unwrap_or(200)
    }
}

/// Runs `pachs demos`.
pub fn demos_cmd(a: &DemosArgs) -> Result<(), String> {
    let (pachs_cfg, network) = demos_settings(a)?;
    let bar = demos_bar(a.instances);
    let (demos, report) = generate_demos(a, &pachs_cfg, network.as_ref(), &bar)?;
    bar.finish_and_clear();
    demos.save(&a.out).map_err(|e| e.to_string())?;
    demos_report(a, network.as_ref().map(|(_, s)| *s), &demos, &report);
    Ok(())
}

/// Checks `pachs demos`' flags and makes the searches' PACHS settings and, with a weights file,
/// the trained proposer's dispatcher and sampling spread (the proposer refuses a spread that
/// is not finite and positive).
fn demos_settings(
    a: &DemosArgs,
) -> Result<(pachs::search::pachs::PachsConfig, Option<(Dispatcher, f32)>), String> {
    if a.instances == 0 || a.budget == 0 || a.rollout_horizon == Some(0) {
        return Err("--instances, --budget and --rollout-horizon must be positive".into());
    }
    if a.rollout_horizon.is_some() && a.from_rollout == 0 {
        return Err(
            "--rollout-horizon needs --from-rollout N (N > 0): without it every search starts \
             at the instance's start and no rollout is made"
                .into(),
        );
    }
    let mut pachs_cfg = pachs::search::pachs::PachsConfig {
        threads: a.threads,
        k: a.k,
        w: a.w,
        ..pachs::search::pachs::PachsConfig::default()
    };
    if a.key_resolution.is_some() || a.yaw_resolution.is_some() {
        if a.domain != "pusht" {
            return Err("--key-resolution and --yaw-resolution apply to pusht only".into());
        }
        if [a.key_resolution, a.yaw_resolution]
            .iter()
            .flatten()
            .any(|r| !(r.is_finite() && *r > 0.0))
        {
            return Err("--key-resolution and --yaw-resolution must be finite and positive".into());
        }
    }
    if a.std_scale.is_some() && a.proposer == "hand" {
        return Err("--std-scale is a trained proposer's: give --proposer a weights file".into());
    }
    let network = if a.proposer == "hand" {
        None
    } else {
        let path = std::path::Path::new(&a.proposer);
        check_model_for(path, &a.domain)?;
        let card = card_search(Some(path));
        // A trained critic counts the step cost it was trained with (`g` must count it too).
        pachs_cfg.step_cost = card.step_cost;
        pachs_cfg.widen = card.widen;
        let std_scale = a.std_scale.unwrap_or(card.std_scale);
        Some((network_dispatcher(path, std_scale)?, std_scale))
    };
    pachs_cfg.validate().map_err(|e| e.to_string())?;
    Ok((pachs_cfg, network))
}

/// The progress bar of `instances` demonstration instances.
fn demos_bar(instances: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(instances as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} demos [{bar:30}] {pos}/{len} (eta {eta})",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    bar
}

/// Collects the demonstrations on `a.domain`'s training task, with the trained proposer of
/// `network` or else the domain's hand-made one (made for each instance).
fn generate_demos(
    a: &DemosArgs,
    pachs_cfg: &pachs::search::pachs::PachsConfig,
    network: Option<&(Dispatcher, f32)>,
    bar: &indicatif::ProgressBar,
) -> Result<(pachs::train::demos::Demos, pachs::train::CollectReport), String> {
    use pachs::train::tasks;
    let network = network.map(|(n, s)| (n, *s));
    Ok(match a.domain.parse::<DomainKind>()? {
        DomainKind::Toy => collect_on(
            &tasks::ToyTask,
            a,
            pachs_cfg,
            network,
            &|d: &pachs::domain::toy::ToyDomain| {
                Ok(Box::new(Locked::new(toy_proposer(d, "euclidean")?)) as Box<dyn ProposerHandle>)
            },
            bar,
        )?,
        DomainKind::PandaShelf => collect_on(
            &tasks::PandaShelfTask::default(),
            a,
            pachs_cfg,
            network,
            &|d: &PandaDomain| {
                Ok(Box::new(Locked::new(panda_proposer(d, "field")?)) as Box<dyn ProposerHandle>)
            },
            bar,
        )?,
        DomainKind::Pusht => collect_on(
            &tasks::PushTTask {
                lattice: lattice_of(a.key_resolution, a.yaw_resolution),
                ..tasks::PushTTask::new(a.variant.parse()?)
            },
            a,
            pachs_cfg,
            network,
            &|d: &PushTDomain| {
                Ok(Box::new(Locked::new(PushTHandProposer::new(d.config())))
                    as Box<dyn ProposerHandle>)
            },
            bar,
        )?,
    })
}

/// Runs the demonstration searches of `a` on `task` into a new demonstration file (its source
/// line says who searched where), one tick of `bar` per instance.
fn collect_on<T: pachs::train::tasks::Task>(
    task: &T,
    a: &DemosArgs,
    cfg: &pachs::search::pachs::PachsConfig,
    network: Option<(&Dispatcher, f32)>,
    hand: &pachs::train::ProposerFactory<T::D>,
    bar: &indicatif::ProgressBar,
) -> Result<(pachs::train::demos::Demos, pachs::train::CollectReport), String> {
    use pachs::domain::Domain;
    use pachs::train::{collect_demos, demos::Demos, CollectConfig, DemoProposer, DemoStarts};
    let probe = task.sample(&mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0));
    let mut d = Demos::new(
        task.name(),
        task.observation_layout(),
        probe.observation_dim(),
        probe.action_dim(),
        &demos_source(a, network.map(|(_, s)| s)),
    );
    let proposer = match network {
        Some((n, _)) => DemoProposer::Shared(n),
        None => DemoProposer::PerInstance(hand),
    };
    let starts = match a.from_rollout {
        0 => DemoStarts::Start,
        n => DemoStarts::Rollout {
            per_instance: n,
            horizon: a.horizon(),
        },
    };
    let collect = CollectConfig {
        pachs: cfg.clone(),
        budget_edges: a.budget,
        instances: a.instances,
        seed: a.seed,
        starts,
    };
    let r = collect_demos(task, proposer, &collect, &mut d, Some(&|| bar.inc(1)))
        .map_err(|e| e.to_string())?;
    Ok((d, r))
}

/// The demonstration file's source line: the proposer (with the trained one's sampling
/// spread `std_scale`), the instances and seed, and the rollout starts.
fn demos_source(a: &DemosArgs, std_scale: Option<f32>) -> String {
    let who = match std_scale {
        Some(s) => format!("{} (sampling spread x {s})", a.proposer),
        None => "the hand-made proposer".to_string(),
    };
    let mut source = format!(
        "pachs demos: PACHS with {who} on {} training instances, seed {}",
        a.instances, a.seed
    );
    if a.from_rollout > 0 {
        source += &format!(
            ", {} searches from each failed {}-step mean-action rollout",
            a.from_rollout,
            a.horizon()
        );
    }
    if let Some((key, yaw)) = lattice_of(a.key_resolution, a.yaw_resolution) {
        source += &format!(", state-key lattice {key} m / {yaw} rad");
    }
    source
}

/// Prints what `pachs demos` did: JSON with `--json`, else a line (two with rollout starts).
fn demos_report(
    a: &DemosArgs,
    std_scale: Option<f32>,
    demos: &pachs::train::demos::Demos,
    report: &pachs::train::CollectReport,
) {
    let out = json!({
        "domain": a.domain,
        "proposer": a.proposer,
        "std_scale": std_scale,
        "key_resolution": a.key_resolution,
        "yaw_resolution": a.yaw_resolution,
        "out": a.out.display().to_string(),
        "report": report,
        "episodes": demos.episodes(),
        "transitions": demos.len(),
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    } else {
        if a.from_rollout > 0 {
            println!(
                "{} of {} rollouts reached the goal; {} searches from the others' states",
                report.rollouts_solved, report.instances, report.searches
            );
        }
        println!(
            "solved {}/{} searches on {} training instances, {} transitions in {} ({:.1} s)",
            report.solved,
            report.searches,
            report.instances,
            demos.len(),
            a.out.display(),
            report.wall_s
        );
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn train_cmd(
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
        // Fields in the file override the domain's defaults.
        let mut base = serde_json::to_value(&cfg).expect("config serialises");
        let over: serde_json::Value = super::read_json(path, "training config")?;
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
    if (cfg.key_resolution.is_some() || cfg.yaw_resolution.is_some()) && domain != "pusht" {
        return Err("key_resolution and yaw_resolution apply to pusht only".into());
    }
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
    provenance.extend(pachs::train::git_provenance(std::path::Path::new(".")));
    let opts = TrainOptions {
        out: out.to_path_buf(),
        name: name.to_string(),
        resume,
        progress: Some(std::sync::Arc::new(TrainBar::default())),
        device: dev.device.clone(),
        device_name: dev.name.to_string(),
        provenance,
    };
    let summary = match domain.parse::<DomainKind>()? {
        DomainKind::Toy => train::train(&tasks::ToyTask, &cfg, &opts),
        DomainKind::PandaShelf => train::train(&tasks::PandaShelfTask::default(), &cfg, &opts),
        DomainKind::Pusht => train::train(
            &tasks::PushTTask {
                // `mixed`: half of the training instances with the fixed goal, half random.
                variant: if cfg.variant == "mixed" {
                    Variant::Fixed
                } else {
                    cfg.variant.parse()?
                },
                near_goal: cfg.curriculum,
                random_share: if cfg.variant == "mixed" { 0.5 } else { 0.0 },
                lattice: lattice_of(cfg.key_resolution, cfg.yaw_resolution),
            },
            &cfg,
            &opts,
        ),
    }
    .map_err(|e| e.to_string())?;
    let svg = out.join(format!("{name}_curves.svg"));
    crate::curves::plot(&svg, &summary.log, domain)
        .map_err(|e| format!("{}: {e}", svg.display()))?;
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

/// PushT's state-key lattice from a config's or the command line's `key_resolution` and
/// `yaw_resolution` (`None` when neither is given; a missing one keeps the domain's).
pub(crate) fn lattice_of(key: Option<f64>, yaw: Option<f64>) -> Option<(f64, f64)> {
    let d = pachs::domain::pusht::PushTConfig::default();
    (key.is_some() || yaw.is_some()).then(|| {
        (
            key.unwrap_or(d.key_resolution),
            yaw.unwrap_or(d.yaw_resolution),
        )
    })
}

/// Evaluates a model's single rollout and critic on the test instances (`pachs eval`).
pub(crate) fn eval_cmd(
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
    let report = match domain.parse::<DomainKind>()? {
        DomainKind::Toy => eval::evaluate(&tasks::ToyTask.test_set(episodes), p, horizon),
        DomainKind::PandaShelf => eval::evaluate(
            &tasks::PandaShelfTask::default().test_set(episodes),
            p,
            horizon,
        ),
        DomainKind::Pusht => {
            let variant: Variant = variant.parse()?;
            eval::evaluate(
                &tasks::PushTTask::new(variant).test_set(episodes),
                p,
                horizon,
            )
        }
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

/// Flags of `pachs train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Domain: toy, panda-shelf or pusht (PushT trains on the fixed goal).
    #[arg(long)]
    pub domain: String,
    /// Output directory.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Base name of the outputs (NAME.safetensors, NAME.json, NAME_log.csv, NAME_curves.svg,
    /// NAME.checkpoint/).
    #[arg(long, default_value = "model")]
    pub name: String,
    /// Training config JSON (fields not given keep the domain's defaults).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Seed (overrides the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Environment transitions (overrides the config's).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Continue from --out/checkpoint when it exists.
    #[arg(long)]
    pub resume: bool,

    /// Backend: cpu (default) or wgpu.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// Print the config the run would use and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// Runs `pachs train`.
pub fn train(a: &TrainArgs) -> Result<(), String> {
    train_cmd(
        &a.domain,
        &a.out,
        &a.name,
        a.config.as_deref(),
        a.seed,
        a.steps,
        a.resume,
        &a.backend,
        a.print_config,
    )
}

/// Flags of `pachs curves`.
#[derive(Args, Debug)]
pub struct CurvesArgs {
    /// The CSV log `pachs train` wrote.
    #[arg(long)]
    pub log: std::path::PathBuf,
    /// Output SVG.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Title (the domain).
    #[arg(long, default_value = "training")]
    pub title: String,
}

/// Runs `pachs curves`.
pub fn curves(a: &CurvesArgs) -> Result<(), String> {
    pachs::train::curves::read_csv(&a.log)
        .and_then(|rows| crate::curves::plot(&a.out, &rows, &a.title))
        .map_err(|e| e.to_string())
}

/// Flags of `pachs eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Weights (with the model card beside them).
    #[arg(long)]
    pub weights: std::path::PathBuf,
    /// Domain: toy, panda-shelf or pusht.
    #[arg(long)]
    pub domain: String,
    /// PushT variant: fixed, random, obstacles.
    #[arg(long, default_value = "fixed")]
    pub variant: String,
    /// Test instances.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Rollout horizon (default: the training episode limit from the card, else 200).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Backend: auto, wgpu, cpu.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pachs eval`.
pub fn eval(a: &EvalArgs) -> Result<(), String> {
    eval_cmd(
        &a.weights, &a.domain, &a.variant, a.episodes, a.horizon, &a.backend, a.json,
    )
}

/// The trainer's progress as an indicatif bar, with the evaluation lines above it.
#[derive(Debug, Default)]
struct TrainBar(std::sync::OnceLock<indicatif::ProgressBar>);

impl TrainBar {
    fn bar(&self) -> Option<&indicatif::ProgressBar> {
        self.0.get()
    }
}

impl pachs::train::TrainProgress for TrainBar {
    fn start(&self, total: u64, label: &str, position: u64) {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} train {prefix} [{bar:30}] {pos}/{len} steps {msg} (eta {eta})",
            )
            .expect("template")
            .progress_chars("=> "),
        );
        b.set_prefix(label.to_string());
        b.set_position(position);
        let _ = self.0.set(b);
    }
    fn set_position(&self, position: u64) {
        if let Some(b) = self.bar() {
            b.set_position(position);
        }
    }
    fn set_message(&self, message: &str) {
        if let Some(b) = self.bar() {
            b.set_message(message.to_string());
        }
    }
    fn println(&self, line: &str) {
        match self.bar() {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }
    fn finish(&self) {
        if let Some(b) = self.bar() {
            b.finish_and_clear();
        }
    }
}
