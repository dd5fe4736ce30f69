//! `pachs bench threads`: edges evaluated per second against worker threads, with a synthetic
//! edge of a fixed amount of real CPU work, and edges evaluated per expansion of PACHS against
//! ePA*SE on the same toy instances.
//!
//! Throughput is measured on the toy instance whose goal is enclosed (no path), so every run
//! spends exactly its edge budget; each thread count is measured `repeats` times and the best
//! run is kept (background load only ever slows a run down).

use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::domain::SyntheticWork;
use pachs::policy::Locked;
use pachs::search::Budget;
use pachs::search::{run_algorithm, AlgoParams, Algorithm};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Parameters of the threads bench.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ThreadsBenchConfig {
    /// Thread counts to measure (1 must be among them for the efficiency).
    pub threads: Vec<usize>,
    /// CPU work per edge, milliseconds.
    pub work_ms: f64,
    /// Edge budget per run.
    pub edges: u64,
    /// Runs per thread count (best kept).
    pub repeats: usize,
    /// Toy instances per family for the comparison (cluttered seeds and trap seeds).
    pub instances: u64,
}

impl Default for ThreadsBenchConfig {
    fn default() -> Self {
        ThreadsBenchConfig {
            threads: vec![1, 2, 4],
            work_ms: 1.0,
            edges: 400,
            repeats: 3,
            instances: 20,
        }
    }
}

/// Throughput at one thread count.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ThreadPoint {
    /// Worker threads.
    pub threads: usize,
    /// Best edges evaluated per second over the repeats.
    pub edges_per_s: f64,
    /// `edges_per_s(T) / (T * edges_per_s(1))`.
    pub parallel_efficiency: f64,
    /// Lock wait as a fraction of the workers' total time, in the best run.
    pub lock_wait_fraction: f64,
}

/// One algorithm's totals on the comparison instances.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AlgoSummary {
    /// Which instance family (`cluttered`: random discs; `traps`: a U-shaped trap around the
    /// start, the goal behind it).
    pub instance_set: String,
    /// Algorithm name.
    pub algorithm: String,
    /// Instances solved.
    pub solved: usize,
    /// Instances tried.
    pub instances: usize,
    /// Edges evaluated per expansion, summed edges over summed expansions.
    pub edges_per_expansion: f64,
    /// Mean edges evaluated per instance.
    pub mean_edges_evaluated: f64,
    /// Mean expansions per instance.
    pub mean_expansions: f64,
    /// Mean cost over solved instances.
    pub mean_cost_solved: f64,
}

/// The report `pachs bench threads --json` prints.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ThreadsBenchReport {
    /// The configuration used.
    pub config: ThreadsBenchConfig,
    /// Logical CPUs of this machine.
    pub available_cores: usize,
    /// Iterations of the synthetic work loop per edge (calibrated to `work_ms`).
    pub work_iterations: u64,
    /// PACHS throughput per thread count.
    pub pachs: Vec<ThreadPoint>,
    /// Every algorithm on the same instances (1 thread, no synthetic work), plus PACHS with the
    /// toy proposer's distance-field critic (`pachs-field-critic`).
    pub comparison: Vec<AlgoSummary>,
    /// `edges_per_expansion(ePA*SE) / edges_per_expansion(PACHS)` over both instance sets, with
    /// the obstacle-blind (Euclidean) critic.
    pub epase_over_pachs_edges_per_expansion: f64,
    /// The same ratio with the obstacle-aware distance-field critic (a stand-in for a trained
    /// critic).
    pub epase_over_pachs_field_edges_per_expansion: f64,
}

/// Runs the bench. `progress` is told each finished step (for a progress bar).
pub fn run(cfg: &ThreadsBenchConfig, mut progress: impl FnMut(&str)) -> ThreadsBenchReport {
    let work = SyntheticWork::calibrate(Duration::from_secs_f64(cfg.work_ms / 1e3));
    let points = throughput(cfg, work, &mut progress);
    let comparison = compare(cfg, &mut progress);
    let epe = |name: &str| edges_per_expansion(&comparison, name);
    ThreadsBenchReport {
        config: cfg.clone(),
        available_cores: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        work_iterations: work.iterations,
        pachs: points,
        epase_over_pachs_edges_per_expansion: epe("epase") / epe("pachs"),
        epase_over_pachs_field_edges_per_expansion: epe("epase") / epe("pachs-field-critic"),
        comparison,
    }
}

/// PACHS's best edges/s over `repeats` runs at each thread count on the enclosed-goal toy
/// instance with `work` per edge, and each count's parallel efficiency against 1 thread.
fn throughput(
    cfg: &ThreadsBenchConfig,
    work: SyntheticWork,
    progress: &mut impl FnMut(&str),
) -> Vec<ThreadPoint> {
    let mut toy = ToyConfig::enclosed_goal();
    toy.work = work;
    let domain = ToyDomain::new(toy).expect("the enclosed-goal instance is valid");
    let proposer = Locked::new(ToyProposer::for_domain(&domain));
    let mut points: Vec<ThreadPoint> = Vec::new();
    for &t in &cfg.threads {
        let (mut best, mut best_lock) = (0.0f64, 0.0);
        for r in 0..cfg.repeats.max(1) {
            let params = AlgoParams {
                threads: t,
                seed: r as u64,
                ..AlgoParams::default()
            };
            let rep = run_algorithm(
                Algorithm::Pachs,
                &params,
                &domain,
                &proposer,
                &Budget::edges(cfg.edges),
            )
            .expect("bench search runs");
            let eps = rep.stats.edges_per_second();
            if eps > best {
                best = eps;
                best_lock = rep.stats.lock_wait_s / (rep.stats.wall_time_s * t as f64).max(1e-12);
            }
            progress(&format!(
                "pachs, {t} threads, run {}: {:.0} edges/s",
                r + 1,
                eps
            ));
        }
        points.push(ThreadPoint {
            threads: t,
            edges_per_s: best,
            parallel_efficiency: 0.0,
            lock_wait_fraction: best_lock,
        });
    }
    if let Some(one) = points
        .iter()
        .find(|p| p.threads == 1)
        .map(|p| p.edges_per_s)
    {
        for p in &mut points {
            p.parallel_efficiency = p.edges_per_s / (p.threads as f64 * one);
        }
    }
    points
}

/// Every algorithm, plus PACHS with the distance-field critic, on `instances` cluttered and
/// `instances` trap toy instances (1 thread, 50,000 edges each).
fn compare(cfg: &ThreadsBenchConfig, progress: &mut impl FnMut(&str)) -> Vec<AlgoSummary> {
    let mut comparison = Vec::new();
    for (group, make) in [
        (
            "cluttered",
            ToyConfig::cluttered as fn(u64, usize) -> ToyConfig,
        ),
        ("traps", |s, _| ToyConfig::trap(s)),
    ] {
        let instances: Vec<ToyDomain> = (0..cfg.instances)
            .map(|s| ToyDomain::new(make(s, 14)).expect("generated instances are valid"))
            .collect();
        let mut variants: Vec<(String, Algorithm, bool)> = Algorithm::ALL
            .iter()
            .map(|a| (a.name().to_string(), *a, false))
            .collect();
        variants.insert(1, ("pachs-field-critic".into(), Algorithm::Pachs, true));
        for (label, algo, field) in variants {
            let summary = summarise(group, &label, algo, field, &instances);
            progress(&format!(
                "{label} on {} {group} instances: {} solved",
                instances.len(),
                summary.solved
            ));
            comparison.push(summary);
        }
    }
    comparison
}

/// `algo` on every one of `instances` (with the distance-field critic when `field`), summed
/// into one row labelled `label`.
fn summarise(
    group: &str,
    label: &str,
    algo: Algorithm,
    field: bool,
    instances: &[ToyDomain],
) -> AlgoSummary {
    let (mut solved, mut edges, mut exps, mut cost) = (0usize, 0u64, 0u64, 0.0);
    for d in instances {
        let p = Locked::new(if field {
            ToyProposer::with_distance_field(d, 0.1)
        } else {
            ToyProposer::for_domain(d)
        });
        let params = AlgoParams {
            threads: 1,
            ..AlgoParams::default()
        };
        let rep = run_algorithm(algo, &params, d, &p, &Budget::edges(50_000))
            .expect("comparison search runs");
        edges += rep.stats.edges_evaluated;
        exps += rep.stats.expansions;
        if rep.outcome.is_solved() {
            solved += 1;
            cost += rep.outcome.plan().cost();
        }
    }
    let n = instances.len().max(1) as f64;
    AlgoSummary {
        instance_set: group.to_string(),
        algorithm: label.to_string(),
        solved,
        instances: instances.len(),
        edges_per_expansion: if exps > 0 {
            edges as f64 / exps as f64
        } else {
            0.0
        },
        mean_edges_evaluated: edges as f64 / n,
        mean_expansions: exps as f64 / n,
        mean_cost_solved: if solved > 0 {
            cost / solved as f64
        } else {
            f64::NAN
        },
    }
}

/// Summed mean edges over summed mean expansions of the rows of algorithm `name` across both
/// instance sets (NaN with no expansions).
fn edges_per_expansion(comparison: &[AlgoSummary], name: &str) -> f64 {
    let (e, x) = comparison
        .iter()
        .filter(|c| c.algorithm == name)
        .fold((0.0, 0.0), |(e, x), c| {
            (e + c.mean_edges_evaluated, x + c.mean_expansions)
        });
    if x > 0.0 {
        e / x
    } else {
        f64::NAN
    }
}
