//! `pachs bench trained`: a trained model on a domain's test instances, every algorithm to the
//! same edge budget, with the critic's rank correlation against the realised cost-to-go.

use super::shared::{print_json, tally_row, Tally};
use crate::cmd::plan::network_dispatcher;
use pachs::domain::pusht::Variant;
use pachs::domain::Domain;
use pachs::domain::DomainKind;
use pachs::models::card_search;
use pachs::models::check_model_for;
use pachs::models::machine_description;
use pachs::models::shipped_weights;
use pachs::policy::dispatch::Dispatcher;
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use pachs::search::Budget;
use serde_json::json;

/// Flags of `pachs bench trained`.
#[derive(clap::Args)]
pub struct TrainedArgs {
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
    #[arg(long, default_value_t = pachs::search::AlgoParams::default().k)]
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

/// Runs `pachs bench trained`: checks the flags and the model, builds the search parameters
/// from the card and the flags, runs every selected algorithm and reports.
pub(crate) fn bench_trained(b: &TrainedArgs) -> Result<(), String> {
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
    let runs = selected_runs(b.algos.as_deref())?;
    check_model_for(&path, &b.domain)?;
    let card = card_search(Some(&path));
    let std_scale = b.std_scale.unwrap_or(card.std_scale);
    let params = search_params(b, &card, horizon);
    let dispatcher = network_dispatcher(&path, std_scale)?;
    let members: Vec<String> = pachs::models::ensemble_members(&path)?
        .iter()
        .map(|m| m.display().to_string())
        .collect();
    let lattice = b.key_resolution.is_some() || b.yaw_resolution.is_some();
    if lattice && kind != DomainKind::Pusht {
        return Err("--key-resolution and --yaw-resolution apply to pusht only".into());
    }
    let (rows, lattice_cells) = domain_rows(b, kind, &dispatcher, &params, &runs, lattice)?;
    let report = json!({
        "domain": b.domain,
        "variant": b.variant,
        "weights": path.display().to_string(),
        // An ensemble's name lists its members; `ensemble` their files.
        "proposer": pachs::policy::ProposerHandle::name(&dispatcher),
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
        print_json(&report);
    } else {
        print_rows(&report, b.instances);
    }
    Ok(())
}

/// The rows of `TRAINED_RUNS` that `--algos` names, in its order (all of them without it).
fn selected_runs(algos: Option<&str>) -> Result<Vec<(&'static str, Algorithm, bool)>, String> {
    match algos {
        None => Ok(TRAINED_RUNS.to_vec()),
        Some(list) => list
            .split(',')
            .map(|a| {
                TRAINED_RUNS
                    .iter()
                    .find(|r| r.0 == a.trim())
                    .copied()
                    .ok_or(format!("unknown algorithm `{a}` in --algos"))
            })
            .collect(),
    }
}

/// The search parameters: the flags' threads, k and epsilon, the card's search settings, and
/// `--w`, `--step-cost`, `--widen` over the card's where given.
fn search_params(
    b: &TrainedArgs,
    card: &pachs::policy::weights::SearchDefaults,
    horizon: usize,
) -> AlgoParams {
    let card_params = AlgoParams {
        threads: b.threads,
        k: b.k,
        w: pachs::policy::weights::MODEL_W,
        horizon,
        epsilon: b.epsilon,
        ..AlgoParams::default()
    }
    .with_card(card);
    AlgoParams {
        w: b.w.unwrap_or(card_params.w),
        step_cost: b.step_cost.unwrap_or(card_params.step_cost),
        widen: b.widen.unwrap_or(card_params.widen),
        ..card_params
    }
}

/// Every run on the domain's test instances (PushT: of `--variant`, on the lattice of
/// `--key-resolution` / `--yaw-resolution` when `lattice`); the rows and PushT's lattice cells
/// (position, yaw) of the instances searched.
fn domain_rows(
    b: &TrainedArgs,
    kind: DomainKind,
    dispatcher: &Dispatcher,
    params: &AlgoParams,
    runs: &[(&str, Algorithm, bool)],
    lattice: bool,
) -> Result<(Vec<serde_json::Value>, Option<(f64, f64)>), String> {
    use pachs::train::tasks::{self, Task};
    match kind {
        DomainKind::PandaShelf => {
            let set = tasks::PandaShelfTask::default().test_set(b.instances);
            Ok((
                trained_rows(&set, dispatcher, b.budget, params, runs)?,
                None,
            ))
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
                        pachs::domain::pusht::PushTDomain::new(c).map_err(|e| e.to_string())
                    })
                    .collect::<Result<_, _>>()?;
            }
            let lattice_cells = set
                .first()
                .map(|d| (d.config().key_resolution, d.config().yaw_resolution));
            Ok((
                trained_rows(&set, dispatcher, b.budget, params, runs)?,
                lattice_cells,
            ))
        }
    }
}

/// The text table: one line per algorithm of `report`.
fn print_rows(report: &serde_json::Value, instances: usize) {
    for r in report["algorithms"].as_array().expect("rows") {
        println!(
            "{:<22} solved {:>3}/{}  edges/expansion {:>5.2}  mean edges {:>8.0}  median time {:.3} s",
            r["algorithm"].as_str().unwrap_or(""),
            r["solved"],
            instances,
            r["edges_per_expansion"].as_f64().unwrap_or(0.0),
            r["mean_edges_evaluated"].as_f64().unwrap_or(0.0),
            r["median_planning_time_s"].as_f64().unwrap_or(0.0)
        );
    }
}

/// Each of `runs` on every instance of `set` to `budget` edges (the critic-off runs with
/// w = 0): a row per run with its tally and the critic's and the ranking values' Spearman
/// correlation with the realised cost-to-go along its solutions.
pub(crate) fn trained_rows<D: Domain>(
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
            let r = pachs::search::run_algorithm(algo, &params, d, network, &Budget::edges(budget))
                .map_err(|e| e.to_string())?;
            if r.outcome.is_solved() {
                let plan = r.outcome.plan();
                let (q, rest) = match pachs::train::eval::critic_along(d, plan, network) {
                    Some((q, rest)) => (Some(q), rest),
                    None => (None, pachs::train::eval::cost_to_go(plan)),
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
                "critic_spearman": pachs::train::eval::spearman(&critic, &realised),
                "critic_spearman_states": critic.len(),
                // The same against the value the search ranked each solution edge by
                // (`plan_heuristic`: with an ensemble in `own` mode each edge's proposing
                // member's critic, clamped at 0; `critic_spearman` scores every step with the
                // first member's critic under `own`, the mean under `mean`). Null at w = 0.
                "ranked_spearman": pachs::train::eval::spearman(&ranked, &ranked_realised),
                "ranked_spearman_states": ranked.len(),
            }),
            &tally,
        ));
    }
    bar.finish_and_clear();
    Ok(rows)
}
