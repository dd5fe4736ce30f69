//! `pachs bench threads`: edges evaluated per second at 1, 2, 4 threads (1 ms of CPU work per
//! edge), and edges per expansion of PACHS vs ePA*SE; the bench itself is
//! `experiments::threads`, this is its command line, progress bar and printing.

use super::shared::print_json;
use crate::experiments::threads;
use pachs::search::Algorithm;

/// Flags of `pachs bench threads`.
#[derive(clap::Args)]
pub struct ThreadsArgs {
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
}

/// Runs `pachs bench threads` with a progress bar over its steps, then prints the report.
pub(crate) fn bench_threads(a: &ThreadsArgs) -> Result<(), String> {
    let cfg = threads::ThreadsBenchConfig {
        threads: a.threads.clone(),
        work_ms: a.work_ms,
        edges: a.edges,
        repeats: a.repeats,
        instances: a.instances,
    };
    let steps = (cfg.threads.len() * cfg.repeats.max(1) + 2 * (Algorithm::ALL.len() + 1)) as u64;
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
    if a.json {
        print_json(&report);
    } else {
        print_text(&report);
    }
    Ok(())
}

/// The text report: throughput per thread count, then each algorithm on each instance set.
fn print_text(report: &threads::ThreadsBenchReport) {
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
