//! `pachs bench serve`, `pachs bench overshoot` and `pachs bench stress`: the reliability
//! figures of docs/service.md (each prints JSON with `--json`).

use crate::experiments::reliability;
#[cfg(feature = "serve")]
use crate::load::{self, LoadConfig};
use clap::Args;
use pachs::models::machine_description;
use pachs::planner::{Planner, PlannerConfig};
use serde_json::json;
use std::sync::Arc;
use std::time::Duration;

/// Flags of `pachs bench serve`.
#[cfg(feature = "serve")]
#[derive(Args, Debug)]
pub struct LoadArgs {
    /// Requests in all.
    #[arg(long, default_value_t = 1000)]
    pub requests: usize,
    /// Client threads (connections).
    #[arg(long, default_value_t = 32)]
    pub concurrency: usize,
    /// The server's slots (more concurrent requests get 503).
    #[arg(long, default_value_t = 64)]
    pub max_concurrent: usize,
    /// Requests not sent by then are skipped, seconds.
    #[arg(long, default_value_t = 900.0)]
    pub time_bound_s: f64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Flags of `pachs bench overshoot`.
#[derive(Args, Debug)]
pub struct OvershootArgs {
    /// Searches per domain.
    #[arg(long, default_value_t = 1000)]
    pub searches: usize,
    /// The wall-clock limit of each, milliseconds.
    #[arg(long, default_value_t = 20.0)]
    pub limit_ms: f64,
    /// Domains, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "toy,pusht,panda-shelf")]
    pub domains: Vec<String>,
    /// Search threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Flags of `pachs bench stress`.
#[derive(Args, Debug)]
pub struct StressArgs {
    /// Client threads, all on one planner.
    #[arg(long, default_value_t = 64)]
    pub threads: usize,
    /// Searches per thread.
    #[arg(long, default_value_t = 1000)]
    pub searches: usize,
    /// The watchdog, seconds.
    #[arg(long, default_value_t = 3600.0)]
    pub watchdog_s: f64,
    /// Batch-invariant network answers (`PlannerConfig::batch_invariant`): then every answer,
    /// with a model or not, must equal its lone run.
    #[arg(long)]
    pub batch_invariant: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

fn bar(n: u64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(n);
    b.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed} eta {eta}")
            .expect("valid template"),
    );
    b
}

fn planner(max_concurrent: usize) -> Result<Arc<Planner>, String> {
    planner_with(max_concurrent, false)
}

fn planner_with(max_concurrent: usize, batch_invariant: bool) -> Result<Arc<Planner>, String> {
    Planner::new(PlannerConfig {
        max_concurrent,
        batch_invariant,
        ..PlannerConfig::default()
    })
    .map(Arc::new)
    .map_err(|e| e.to_string())
}

/// The weights file of each model the planner loaded (domain -> path), for the reports.
fn weights_of(p: &Planner) -> serde_json::Value {
    p.config()
        .weights
        .iter()
        .filter(|(d, _)| p.model_domains().contains(d))
        .map(|(d, w)| (d.clone(), json!(w.display().to_string())))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

fn print(json_out: bool, v: &serde_json::Value, summary: &str) {
    if json_out {
        println!("{}", serde_json::to_string_pretty(v).expect("serialises"));
    } else {
        println!("{summary}");
    }
}

/// `pachs bench serve`.
#[cfg(feature = "serve")]
pub fn bench_serve(a: &LoadArgs) -> Result<(), String> {
    let p = planner(a.max_concurrent)?;
    let cfg = LoadConfig {
        requests: a.requests,
        concurrency: a.concurrency,
        time_bound_s: a.time_bound_s,
        ..LoadConfig::default()
    };
    let b = bar(a.requests as u64);
    let weights = weights_of(&p);
    let r = load::run(p, &cfg, &|| b.inc(1)).map_err(|e| e.to_string())?;
    b.finish_and_clear();
    let v = json!({"machine": machine_description(), "weights": weights, "request": load::pusht_body(0), "report": r});
    let summary = format!(
        "{} requests at concurrency {}: {} unexpected errors, p50 {:.1} ms, p99 {:.1} ms, {:.1} req/s; dispatchers {:?}",
        r.sent,
        r.concurrency,
        r.unexpected_errors,
        r.latency_p50_s * 1e3,
        r.latency_p99_s * 1e3,
        r.throughput_per_s,
        r.dispatchers
            .iter()
            .map(|(d, x)| format!("{d}: mean batch {:.2}", x.mean_batch))
            .collect::<Vec<_>>()
    );
    print(a.json, &v, &summary);
    Ok(())
}

/// `pachs bench overshoot`.
pub fn bench_overshoot(a: &OvershootArgs) -> Result<(), String> {
    if !(a.limit_ms.is_finite() && a.limit_ms > 0.0 && a.limit_ms <= 60_000.0) {
        return Err(format!(
            "--limit-ms must be in (0, 60000], got {}",
            a.limit_ms
        ));
    }
    let p = planner(4)?;
    let b = bar((a.searches * a.domains.len()) as u64);
    let mut rows = Vec::new();
    for d in &a.domains {
        // The search's overshoot, not a first use's setup: the Panda test instances are
        // built beforehand (a request's limit covers its setup, about 30 ms on a first use).
        p.prepare(d).map_err(|e| e.to_string())?;
        let r =
            reliability::overshoot(&p, d, a.searches, a.limit_ms / 1e3, a.threads, &|| b.inc(1))
                .map_err(|e| e.to_string())?;
        rows.push(r);
    }
    b.finish_and_clear();
    let summary = rows
        .iter()
        .map(|r| {
            format!(
                "{}: {}/{} timed out, overshoot p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
                r.domain,
                r.timed_out,
                r.searches,
                r.overshoot_p50_ms,
                r.overshoot_p99_ms,
                r.overshoot_max_ms
            )
        })
        .collect::<Vec<_>>()
        .join("\n");
    let v = json!({"machine": machine_description(), "weights": weights_of(&p), "threads": a.threads, "domains": rows});
    print(a.json, &v, &summary);
    Ok(())
}

/// `pachs bench stress`.
pub fn bench_stress(a: &StressArgs) -> Result<(), String> {
    if !(a.watchdog_s.is_finite() && a.watchdog_s > 0.0 && a.watchdog_s <= 86_400.0) {
        return Err(format!(
            "--watchdog-s must be in (0, 86400], got {}",
            a.watchdog_s
        ));
    }
    let p = planner_with(a.threads.max(1), a.batch_invariant)?;
    let b = bar((a.threads * a.searches) as u64);
    let r = reliability::stress(
        &p,
        a.threads,
        a.searches,
        Duration::from_secs_f64(a.watchdog_s),
        &|| b.inc(1),
    )
    .map_err(|e| e.to_string())?;
    b.finish_and_clear();
    let summary = format!(
        "{} threads x {}: {} answered, {} solved plans replayed, {} differ from a lone run ({:?}), {} errors, watchdog {}",
        r.threads,
        r.searches_per_thread,
        r.answered,
        r.replayed,
        r.differing_from_lone,
        r.differing_by_domain,
        r.errors.values().sum::<usize>(),
        if r.watchdog_fired { "FIRED" } else { "quiet" }
    );
    // Requests without a model (toy) must match their lone runs exactly, and with batch-invariant
    // answers every request must; otherwise batch composition may flip a tie with a model (see
    // `StressReport::differing_from_lone`): reported.
    let exact = if a.batch_invariant {
        r.differing_from_lone == 0
    } else {
        !r.differing_by_domain.contains_key("toy")
    };
    let ok = !r.watchdog_fired && r.errors.is_empty() && exact;
    let v = json!({"machine": machine_description(), "weights": weights_of(&p), "batch_invariant": a.batch_invariant, "report": r});
    print(a.json, &v, &summary);
    if ok {
        Ok(())
    } else {
        Err("the stress run found problems (see the report)".into())
    }
}
