//! `pachs closed-loop` and `pachs experiments {run, merge, report}`.

use crate::experiments::closed_loop::{self, WorldChoice};
use crate::experiments::report;
use crate::experiments::suite::{self, RunContext, Shard, Suite};
use clap::{Args, Subcommand};
use pachs::domain::panda::execution::PandaMismatch;
use pachs::domain::pusht::execution::PushTMismatch;
use pachs::domain::pusht::Variant;
use pachs::domain::Domain;
use pachs::domain::DomainKind;
use pachs::models;
use pachs::planner::{ModelOptions, Planner, PlannerConfig};
use pachs::policy::backend::BackendChoice;
use pachs::problem::{PandaProblem, ProblemSpec, PushTProblem, SpecError};
use pachs::replan::{EpisodeReport, ReplanConfig};
use pachs::search::{AlgoParams, Algorithm};
use serde_json::json;
use std::path::PathBuf;

/// Flags of `pachs closed-loop`.
#[derive(Args, Debug)]
pub struct ClosedLoopArgs {
    /// Domain: panda-shelf or pusht.
    #[arg(long)]
    pub domain: String,
    /// PushT variant: fixed (the default), random, obstacles.
    #[arg(long)]
    pub variant: Option<Variant>,
    /// Test-set index (default 0).
    #[arg(long)]
    pub instance: Option<u64>,
    /// A fresh PushT instance drawn with this seed (held out from the test set, as
    /// `pachs plan --instance-seed` draws it), instead of `--instance`.
    #[arg(long, conflicts_with_all = ["instance", "config"])]
    pub instance_seed: Option<u64>,
    /// A PushT problem as a JSON `PushTConfig` (as `pachs plan --config`), instead of
    /// `--instance`.
    #[arg(long, conflicts_with = "instance")]
    pub config: Option<PathBuf>,
    /// PushT: the goal test, `exact` or `maniskill` (ManiSkill PushT-v1's raster), over the
    /// instance's or the configuration's.
    #[arg(long)]
    pub success: Option<pachs::domain::pusht::SuccessRule>,
    /// Weights (default: the shipped model of the domain).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Algorithm: pachs, epase, single-rollout, parallel-rollout, beam.
    #[arg(long, default_value = "pachs")]
    pub algo: Algorithm,
    /// Wall-clock budget per plan, seconds.
    #[arg(long, default_value_t = 3.0)]
    pub budget_s: f64,
    /// Edge budget per plan (with --threads 1, makes every plan deterministic).
    #[arg(long)]
    pub budget_edges: Option<u64>,
    /// Actions executed per plan before replanning.
    #[arg(long, default_value_t = 10)]
    pub horizon: usize,
    /// Most actions in the episode.
    #[arg(long, default_value_t = 300)]
    pub max_actions: usize,
    /// Wall-clock limit of the episode, seconds.
    #[arg(long, default_value_t = 600.0)]
    pub max_wall_s: f64,
    /// Execution world: none (the planning model), maniskill (the default: ManiSkill
    /// PushT-v1's constants; Panda: joint noise), harsh, perturbed (the first PushT world).
    #[arg(long, default_value = "maniskill")]
    pub world: WorldChoice,
    /// A mismatch as JSON (PushT: friction_scale, density_scale, table_friction,
    /// linear_damping, angular_damping, pusher_radius, pusher_noise, pusher_lag_s; Panda:
    /// joint_noise): the knobs it names over the `--world` preset's.
    #[arg(long)]
    pub world_config: Option<PathBuf>,
    /// Keep a solved plan (no replanning) while every observed coordinate is within this of
    /// the plan's prediction (metres / radians; default: only an exact match).
    #[arg(long, default_value_t = ReplanConfig::default().track_tolerance)]
    pub track_tolerance: f64,
    /// What happens to a solved plan once the world drifts from it: track (after every
    /// action, re-simulate its rest from the observed state and follow it while it still
    /// reaches the goal), repair (the same check at each horizon's end) or replan (search
    /// afresh every horizon).
    #[arg(long, default_value = "track")]
    pub commit: pachs::replan::Commit,
    /// How near the goal (the domain's distance to goal; PushT: metres of pose distance) a
    /// committed plan's re-simulated rest may end and still be followed.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub track_slack: f64,
    /// Warm-start each search with the rest of the committed plan it replaces (PACHS).
    #[arg(long)]
    pub warm_start: bool,
    /// Seed of the searches and of the execution noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Search threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// PACHS K.
    #[arg(long, default_value_t = AlgoParams::default().k)]
    pub k: usize,
    /// Heuristic weight (default: the card's, else 5).
    #[arg(long)]
    pub w: Option<f64>,
    /// Proposal spread (default: the card's).
    #[arg(long)]
    pub std_scale: Option<f32>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pachs closed-loop`.
pub fn closed_loop(a: &ClosedLoopArgs) -> Result<(), String> {
    let kind: DomainKind = a.domain.parse()?;
    if kind == DomainKind::Toy {
        return Err("closed-loop plans with a trained model: panda-shelf or pusht, not toy".into());
    }
    let path = match &a.weights {
        Some(p) => p.clone(),
        None => models::shipped_for(&a.domain)
            .ok_or_else(|| format!("no shipped weights for domain `{}`", a.domain))?,
    };
    let card = models::card_search(Some(&path));
    let world = episode_world(a, kind)?;
    let replan = ReplanConfig {
        plan_time_s: a.budget_s,
        plan_edges: a.budget_edges,
        horizon: a.horizon,
        max_actions: a.max_actions,
        max_wall_s: a.max_wall_s,
        track_tolerance: a.track_tolerance,
        commit: a.commit,
        track_slack: a.track_slack,
        warm_start: a.warm_start,
        ..ReplanConfig::default()
    };
    replan.validate().map_err(|e| e.to_string())?;
    let mut params = AlgoParams {
        threads: a.threads,
        k: a.k,
        w: pachs::policy::weights::MODEL_W,
        seed: a.seed,
        horizon: pachs::domain::default_horizon(&a.domain),
        ..AlgoParams::default()
    }
    .with_card(&card);
    if let Some(w) = a.w {
        params.w = w;
    }
    // The model is loaded by a Planner (as for `plan` and `serve`); the episode's searches
    // share its dispatcher.
    let planner = Planner::new(PlannerConfig {
        weights: [(a.domain.clone(), path.clone())].into(),
        model_options: [(
            a.domain.clone(),
            ModelOptions {
                std_scale: a.std_scale,
                ..ModelOptions::default()
            },
        )]
        .into(),
        backend: BackendChoice::from_env().map_err(|e| e.to_string())?,
        ..PlannerConfig::default()
    })
    .map_err(crate::cmd::plan::cli_error)?;
    let dispatcher = planner
        .dispatcher(&a.domain)
        .expect("the planner loaded this domain's model");
    let (rep, describe, extra) = if kind == DomainKind::Pusht {
        pusht_episode(a, &world, &params, dispatcher, &replan)?
    } else {
        panda_episode(a, &world, &params, dispatcher, &replan)?
    };
    print_episode(a, &rep, &describe, extra, dispatcher.stats().mean_batch())
}

/// The execution world of `--world`, with the knobs `--world-config` names over the preset's.
fn episode_world(a: &ClosedLoopArgs, kind: DomainKind) -> Result<WorldChoice, String> {
    Ok(match &a.world_config {
        None => a.world.clone(),
        Some(p) => {
            let bad = |e: serde_json::Error| format!("malformed mismatch {}: {e}", p.display());
            let given: serde_json::Value = super::read_json(p, "mismatch")?;
            if kind == DomainKind::Pusht {
                let base = match &a.world {
                    WorldChoice::Harsh => PushTMismatch::harsh(),
                    WorldChoice::Perturbed => PushTMismatch::perturbed(),
                    _ => PushTMismatch::maniskill(),
                };
                WorldChoice::PushT(overlay(&base, given).map_err(bad)?)
            } else {
                WorldChoice::Panda(overlay(&PandaMismatch::default(), given).map_err(bad)?)
            }
        }
    })
}

/// One episode's report, its world's description and the domain's extra JSON fields.
type Episode = (EpisodeReport, String, serde_json::Value);

/// The PushT problem the flags name, through the same spec as `pachs plan` and the service
/// (a `--config` beside `--variant` or `--instance` is refused by name).
fn pusht_problem(a: &ClosedLoopArgs) -> Result<pachs::domain::pusht::PushTConfig, String> {
    let spec = PushTProblem {
        instance: a.instance,
        variant: a.variant,
        instance_seed: a.instance_seed,
        pusht: a
            .config
            .as_deref()
            .map(|p| super::read_json(p, "PushT config"))
            .transpose()?,
        success: a.success,
    };
    spec.configuration().map_err(|e| match e {
        SpecError::Field(f) => f.describe(super::plan::flag_of),
        e => e.to_string(),
    })
}

/// A PushT episode in `world`; the extra fields are the final overlap and the goal.
fn pusht_episode(
    a: &ClosedLoopArgs,
    world: &WorldChoice,
    params: &AlgoParams,
    dispatcher: &pachs::policy::dispatch::Dispatcher,
    replan: &ReplanConfig,
) -> Result<Episode, String> {
    let cfg = pusht_problem(a)?;
    let d = pachs::domain::pusht::PushTDomain::new(cfg).map_err(|e| e.to_string())?;
    let mut w = closed_loop::pusht_world(world, a.seed)?;
    let desc = w.describe();
    let r = closed_loop::episode(&d, w.as_mut(), a.algo, params, dispatcher, replan)
        .map_err(|e| e.to_string())?;
    let last = pachs::domain::pusht::PushTState {
        pusher: [r.final_state[0], r.final_state[1]],
        block: pachs::domain::pusht::geometry::Pose2::new(
            r.final_state[2],
            r.final_state[3],
            r.final_state[4],
        ),
    };
    let extra = json!({"final_overlap": d.overlap(&last), "goal": d.goal()});
    Ok((r, desc, extra))
}

/// A Panda-Shelf episode on the test-set instance `--instance` in `world`; the extra fields
/// are the final distance and the goal.
fn panda_episode(
    a: &ClosedLoopArgs,
    world: &WorldChoice,
    params: &AlgoParams,
    dispatcher: &pachs::policy::dispatch::Dispatcher,
    replan: &ReplanConfig,
) -> Result<Episode, String> {
    if a.instance_seed.is_some() || a.config.is_some() || a.success.is_some() || a.variant.is_some()
    {
        return Err(
            "--variant, --instance-seed, --config and --success are PushT's (Panda-Shelf: --instance)"
                .into(),
        );
    }
    let d = PandaProblem::test(a.instance.unwrap_or(0))
        .build()
        .map_err(|e| e.to_string())?;
    let mut w = closed_loop::panda_world(world, a.seed)?;
    let desc = w.describe();
    let r = closed_loop::episode(&d, w.as_mut(), a.algo, params, dispatcher, replan)
        .map_err(|e| e.to_string())?;
    let extra = json!({"final_distance_m": r.final_distance, "goal": d.goal()});
    Ok((r, desc, extra))
}

/// `base` with the fields a JSON object names replaced (an unknown field or a value of the
/// wrong type is refused).
fn overlay<T: serde::Serialize + serde::de::DeserializeOwned>(
    base: &T,
    given: serde_json::Value,
) -> Result<T, serde_json::Error> {
    let mut v = serde_json::to_value(base)?;
    match given {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                v[k] = x;
            }
        }
        other => {
            return Err(serde::de::Error::custom(format!(
                "expected a JSON object, got {other}"
            )))
        }
    }
    serde_json::from_value(v)
}

fn print_episode(
    a: &ClosedLoopArgs,
    r: &EpisodeReport,
    world: &str,
    extra: serde_json::Value,
    mean_batch: f64,
) -> Result<(), String> {
    let times = r.planning_times();
    let mean = if times.is_empty() {
        0.0
    } else {
        times.iter().sum::<f64>() / times.len() as f64
    };
    if a.json {
        let mut v = serde_json::to_value(r).map_err(|e| e.to_string())?;
        v["domain"] = json!(a.domain);
        v["variant"] = json!(a.variant.unwrap_or(Variant::Fixed).name());
        v["instance"] = json!(a.instance.unwrap_or(0));
        v["instance_seed"] = json!(a.instance_seed);
        v["algorithm"] = json!(a.algo.name());
        v["world"] = json!(world);
        v["planning_time_s"] = json!(times);
        v["mean_planning_time_s"] = json!(mean);
        v["mean_batch"] = json!(mean_batch);
        v["plan_decrease_per_action"] = json!(r.plan_decrease_per_action());
        v["budget_s"] = json!(a.budget_s);
        v["horizon"] = json!(a.horizon);
        for (k, x) in extra.as_object().into_iter().flatten() {
            v[k] = x.clone();
        }
        println!("{}", serde_json::to_string(&v).map_err(|e| e.to_string())?);
    } else {
        println!(
            "{} closed loop on {} {} #{} in {world}: {} — {} actions executed, {} searches (mean {:.3} s), {} repairs, final distance {:.4}",
            a.algo.name(),
            a.domain,
            a.variant.unwrap_or(Variant::Fixed).name(),
            a.instance.unwrap_or(0),
            r.end.as_str(),
            r.steps_executed,
            r.plans,
            mean,
            r.repairs,
            r.final_distance
        );
    }
    Ok(())
}

/// The runs a command takes: a suite, its size and a shard.
#[derive(Args, Debug)]
pub struct SuiteArgs {
    /// Suite: paper (every cell of the paper's tables, 100 instances) or quick (seconds).
    #[arg(long, default_value = "quick")]
    pub suite: String,
    /// Instances per cell (default: the suite's).
    #[arg(long)]
    pub instances: Option<usize>,
    /// Shard i/n (0-based): the runs at positions i, i+n, ... of the suite.
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Search threads per run.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Execution world of the closed-loop runs: none, maniskill, harsh, perturbed (part of
    /// each run's id).
    #[arg(long, default_value = suite::DEFAULT_WORLD)]
    pub world: String,
    /// Only these tables (open, closed, sweep), variants (shelf, fixed, random, obstacles)
    /// and/or algorithms, comma-separated (default: every run of the suite); recorded in the
    /// manifest.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
}

impl SuiteArgs {
    /// The suite and the shard, checked.
    pub fn resolve(&self) -> Result<(Suite, Shard), String> {
        let shard: Shard = self
            .shard
            .parse()
            .map_err(|e: suite::SuiteError| e.to_string())?;
        let mut s = Suite::new(&self.suite, self.instances, self.threads)
            .and_then(|s| s.with_world(&self.world))
            .map_err(|e| e.to_string())?;
        if !self.only.is_empty() {
            s = s.only(&self.only).map_err(|e| e.to_string())?;
        }
        Ok((s, shard))
    }
}

/// `pachs experiments ...`.
#[derive(Subcommand, Debug)]
pub enum ExperimentsCommand {
    /// Run a suite (or one shard of it) into a directory; resumable.
    Run {
        /// Which runs.
        #[command(flatten)]
        which: SuiteArgs,
        /// Output directory (reruns skip the runs already in it).
        #[arg(long)]
        out: PathBuf,
        /// Panda-Shelf weights (default: shipped).
        #[arg(long)]
        panda_weights: Option<PathBuf>,
        /// PushT weights (default: shipped).
        #[arg(long)]
        pusht_weights: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Join shard directories of one suite into a new directory.
    Merge {
        /// Output directory (must not hold results).
        #[arg(long)]
        out: PathBuf,
        /// The shard directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
    },
    /// Write report.md (ours beside the paper's) and SVG plots into a suite directory.
    Report {
        /// The suite (or merged) directory.
        dir: PathBuf,
    },
    /// Closed-loop success against the execution world: one suite directory per world (run
    /// with `--world`), mildest first; writes an SVG plot and prints a markdown table.
    Worlds {
        /// The plot to write.
        #[arg(long)]
        out: PathBuf,
        /// Suite directories, one per world.
        dirs: Vec<PathBuf>,
    },
    /// List a suite's runs (ids), optionally of one shard.
    List {
        /// Which runs.
        #[command(flatten)]
        which: SuiteArgs,
    },
}

/// Runs `pachs experiments ...`.
pub fn experiments(cmd: &ExperimentsCommand) -> Result<(), String> {
    match cmd {
        ExperimentsCommand::Run {
            which,
            out,
            panda_weights,
            pusht_weights,
            quiet,
        } => {
            let (s, shard) = which.resolve()?;
            let mut ctx = RunContext {
                backend: BackendChoice::from_env().map_err(|e| e.to_string())?,
                ..RunContext::default()
            };
            if let Some(p) = panda_weights {
                ctx.weights.insert("panda-shelf".into(), p.clone());
            }
            if let Some(p) = pusht_weights {
                ctx.weights.insert("pusht".into(), p.clone());
            }
            let total = s.shard(shard).len() as u64;
            let bar = if *quiet {
                indicatif::ProgressBar::hidden()
            } else {
                let b = indicatif::ProgressBar::new(total);
                b.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{spinner} {prefix} [{bar:30}] {pos}/{len} runs {msg} (eta {eta})",
                    )
                    .expect("template")
                    .progress_chars("=> "),
                );
                b.set_prefix(format!("{} {shard}", s.name));
                b
            };
            let t0 = std::time::Instant::now();
            let summary = suite::run(&s, shard, out, &ctx, |done, _, r| {
                bar.set_position(done as u64);
                bar.set_message(format!(
                    "{} {}",
                    r.id,
                    if r.success { "ok" } else { "fail" }
                ));
            })
            .map_err(|e| e.to_string())?;
            bar.finish_and_clear();
            let mut v = serde_json::to_value(&summary).map_err(|e| e.to_string())?;
            v["dir"] = json!(out.display().to_string());
            v["wall_s"] = json!(t0.elapsed().as_secs_f64());
            v["machine"] = json!(models::machine_description());
            println!("{}", serde_json::to_string(&v).map_err(|e| e.to_string())?);
            Ok(())
        }
        ExperimentsCommand::Merge { out, dirs } => {
            let m = suite::merge(dirs, out).map_err(|e| e.to_string())?;
            println!("{}", serde_json::to_string(&m).map_err(|e| e.to_string())?);
            Ok(())
        }
        ExperimentsCommand::Report { dir } => {
            let files = report::write(dir).map_err(|e| e.to_string())?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(())
        }
        ExperimentsCommand::Worlds { out, dirs } => {
            if dirs.is_empty() {
                return Err("give one suite directory per world".into());
            }
            let mut suites = Vec::new();
            for d in dirs {
                let m = suite::Manifest::load(d)
                    .map_err(|e| e.to_string())?
                    .ok_or_else(|| format!("{} is not a suite directory", d.display()))?;
                let (results, _, _) = suite::read_results(d).map_err(|e| e.to_string())?;
                suites.push((m.world, results));
            }
            let md = report::success_vs_world(out, &suites).map_err(|e| e.to_string())?;
            print!("{md}");
            Ok(())
        }
        ExperimentsCommand::List { which } => {
            let (s, shard) = which.resolve()?;
            for r in s.shard(shard) {
                println!("{}", r.id());
            }
            Ok(())
        }
    }
}
