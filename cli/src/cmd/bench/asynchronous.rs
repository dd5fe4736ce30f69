//! `pachs bench async`: asynchronous vs blocking expansions. PACHS's edges/s, mean dispatcher
//! batch, planning time and success by threads, in-flight bound and an added proposer latency
//! (a stand-in for a GPU round trip), on the shipped models' test sets or the toy domain.

use super::shared::{print_json, Tally};
use pachs::domain::pusht::Variant;
use pachs::domain::Domain;
use pachs::domain::DomainKind;
use pachs::models::card_search;
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::{Dispatcher, DispatcherConfig};
use pachs::policy::weights::SearchDefaults;
use pachs::policy::Latency;
use pachs::search::AlgoParams;
use pachs::search::Algorithm;
use serde_json::json;
use std::path::PathBuf;
use std::time::Duration;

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

/// A model domain's shipped model: its weights, its card's search settings and the backend.
type ShippedModel = (PathBuf, SearchDefaults, BackendChoice);

/// One configuration of the grid.
struct Cell {
    threads: usize,
    in_flight: usize,
    latency_us: u64,
    /// `latency_us` as a duration.
    delay: Duration,
}

/// Runs `pachs bench async`: every latency x threads x in-flight cell, then each latency's
/// edges/s relative to none.
pub(crate) fn bench_async(b: &AsyncBench) -> Result<(), String> {
    if b.instances == 0 || b.budget == 0 || b.threads.contains(&0) {
        return Err("--instances, --budget and --threads must be positive".into());
    }
    let mut rows = Vec::new();
    let bar = indicatif::ProgressBar::new(
        (b.latency_us.len() * b.threads.len() * b.in_flight.len() * b.instances) as u64,
    );
    let kind: DomainKind = b.domain.parse()?;
    let model = shipped_model(kind)?;
    for &lat in &b.latency_us {
        let delay = Duration::from_micros(lat);
        // One dispatcher (one model load) per latency, shared by that latency's cells: the
        // searches run one after another and each reports its own batching.
        let model_disp = model_dispatcher(model.as_ref(), delay)?;
        for &threads in &b.threads {
            for &in_flight in &b.in_flight {
                let cell = Cell {
                    threads,
                    in_flight,
                    latency_us: lat,
                    delay,
                };
                rows.push(run_cell(
                    b,
                    kind,
                    model.as_ref(),
                    model_disp.as_ref(),
                    &cell,
                    &bar,
                )?);
            }
        }
    }
    bar.finish_and_clear();
    let ratios = latency_ratios(&rows);
    let weights = model.as_ref().map(|(path, ..)| path.display().to_string());
    let out = json!({"domain": b.domain, "weights": weights, "instances": b.instances, "edge_budget": b.budget, "rows": rows, "ratios": ratios});
    if b.json {
        print_json(&out);
    } else {
        print_text(&rows, &ratios);
    }
    Ok(())
}

/// The shipped model of a model domain, checked and its card read once (none for the toy).
fn shipped_model(kind: DomainKind) -> Result<Option<ShippedModel>, String> {
    match kind.shipped_model() {
        Some(stem) => {
            let name = kind.name();
            let path = pachs::models::shipped_for(name)
                .ok_or(format!("weights/{stem}.safetensors not found"))?;
            pachs::models::check_model_for(&path, name)?;
            let card = card_search(Some(&path));
            let backend = BackendChoice::from_env().map_err(|e| e.to_string())?;
            Ok(Some((path, card, backend)))
        }
        None => Ok(None),
    }
}

/// A dispatcher on the model's network with `delay` added to every call (none without a
/// model).
fn model_dispatcher(
    model: Option<&ShippedModel>,
    delay: Duration,
) -> Result<Option<Dispatcher>, String> {
    model
        .map(|(path, card, backend)| {
            let (path, std_scale, backend) = (path.clone(), card.std_scale, *backend);
            Dispatcher::spawn(DispatcherConfig::default(), move || {
                let inner = pachs::models::network_proposer(
                    &path,
                    pachs::policy::weights::Layout::Pachs,
                    std_scale,
                    backend,
                    false,
                )?;
                Ok(Latency { inner, delay })
            })
            .map_err(|e| e.to_string())
        })
        .transpose()
}

/// PACHS on every test instance with one cell's threads, in-flight bound and latency: the
/// cell's row (the tally, edges/s, mean batch, in-flight peak).
fn run_cell(
    b: &AsyncBench,
    kind: DomainKind,
    model: Option<&ShippedModel>,
    model_disp: Option<&Dispatcher>,
    cell: &Cell,
    bar: &indicatif::ProgressBar,
) -> Result<serde_json::Value, String> {
    use pachs::train::tasks::{self, Task};
    let mut params = AlgoParams {
        threads: cell.threads,
        in_flight: cell.in_flight,
        ..AlgoParams::default()
    };
    let mut t = Tally::default();
    let mut batch = pachs::policy::BatchStats::default();
    let mut peak = 0usize;
    let budget = pachs::Budget::edges(b.budget);
    let mut record = |r: &pachs::search::Stats| {
        peak = peak.max(r.in_flight_peak);
        if let Some(bs) = &r.batching {
            batch.submissions += bs.submissions;
            batch.requests += bs.requests;
        }
        bar.inc(1);
    };
    match kind {
        DomainKind::Toy => {
            pachs_on_toy(b, &params, cell.delay, &budget, &mut t, &mut record)?;
        }
        DomainKind::Pusht | DomainKind::PandaShelf => {
            let (Some((_, card, _)), Some(disp)) = (model, model_disp) else {
                unreachable!("a model domain has its model");
            };
            params = AlgoParams {
                w: pachs::policy::weights::MODEL_W,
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
    row["threads"] = json!(cell.threads);
    row["in_flight"] = json!(cell.in_flight);
    row["latency_us"] = json!(cell.latency_us);
    row["edges_per_s"] = json!(t.edges as f64 / t.time_s.max(1e-12));
    row["mean_batch"] = json!(batch.mean_batch());
    row["in_flight_peak"] = json!(peak);
    Ok(row)
}

/// PACHS on the toy's test instances with `--work` per edge, each on its own dispatcher over
/// the toy proposer with `delay` added; each report added to `tally` and shown to `each`.
fn pachs_on_toy(
    b: &AsyncBench,
    params: &AlgoParams,
    delay: Duration,
    budget: &pachs::Budget,
    tally: &mut Tally,
    each: &mut dyn FnMut(&pachs::search::Stats),
) -> Result<(), String> {
    use pachs::train::tasks::{self, Task};
    for d in tasks::ToyTask.test_set(b.instances) {
        let mut cfg = d.config().clone();
        cfg.work = pachs::domain::SyntheticWork { iterations: b.work };
        let d = pachs::domain::toy::ToyDomain::new(cfg).map_err(|e| e.to_string())?;
        let inner = pachs::domain::toy::ToyProposer::for_domain(&d);
        let disp = Dispatcher::spawn(DispatcherConfig::default(), move || {
            Ok(Latency { inner, delay })
        })
        .map_err(|e| e.to_string())?;
        let r = pachs::search::run_algorithm(Algorithm::Pachs, params, &d, &disp, budget)
            .map_err(|e| e.to_string())?;
        each(&r.stats);
        tally.add(&r);
    }
    Ok(())
}

/// PACHS on every instance of `set`, each report added to `tally` and its stats shown to
/// `each`.
fn pachs_on_set<D: Domain>(
    set: &[D],
    params: &AlgoParams,
    handle: &dyn pachs::policy::ProposerHandle,
    budget: &pachs::Budget,
    tally: &mut Tally,
    each: &mut dyn FnMut(&pachs::search::Stats),
) -> Result<(), String> {
    for d in set {
        let r = pachs::search::run_algorithm(Algorithm::Pachs, params, d, handle, budget)
            .map_err(|e| e.to_string())?;
        each(&r.stats);
        tally.add(&r);
    }
    Ok(())
}

/// Edges/s with the added latency relative to none, configuration by configuration.
fn latency_ratios(rows: &[serde_json::Value]) -> Vec<serde_json::Value> {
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
    ratios
}

/// The text report: one line per cell, then the ratios.
fn print_text(rows: &[serde_json::Value], ratios: &[serde_json::Value]) {
    for r in rows {
        println!(
            "latency {:>4} us, {:>2} threads, in flight {:>2}: solved {}/{}, {:.0} edges/s, mean batch {:.2}, mean edges {:.0}",
            r["latency_us"], r["threads"], r["in_flight"], r["solved"], r["instances"],
            r["edges_per_s"].as_f64().unwrap_or(0.0), r["mean_batch"].as_f64().unwrap_or(0.0),
            r["mean_edges_evaluated"].as_f64().unwrap_or(0.0)
        );
    }
    for r in ratios {
        println!("{r}");
    }
}
