//! The service's counters and their Prometheus text exposition (format 0.0.4), written by hand:
//! a handful of counters, one histogram and the dispatchers' statistics need no registry.

use crate::planner::Planner;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::{Mutex, PoisonError};

/// Upper bounds (seconds) of the planning-time histogram's buckets.
pub const PLANNING_BUCKETS_S: [f64; 14] = [
    0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
];

/// Upper bounds of the dispatcher batch-size histogram's buckets (requests per submission).
pub const BATCH_BUCKETS: [usize; 9] = [1, 2, 4, 8, 16, 32, 64, 128, 256];

#[derive(Default)]
struct Inner {
    /// HTTP status -> answered `/v1/plan` requests.
    by_status: BTreeMap<u16, u64>,
    /// Search status (`solved`, `timed_out`, ...) -> planned requests.
    by_outcome: BTreeMap<String, u64>,
    /// Per planning bucket, requests at or under its bound (not cumulative here).
    planning_counts: [u64; PLANNING_BUCKETS_S.len()],
    planning_over: u64,
    planning_sum_s: f64,
    cancelled: u64,
    refused_busy: u64,
}

/// The service's request counters.
#[derive(Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
}

impl Metrics {
    /// Records an answered `/v1/plan` request: its HTTP status and, when it was planned, the
    /// search's status and wall time.
    pub fn record(&self, http_status: u16, outcome: Option<&str>, seconds: f64) {
        let mut m = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        *m.by_status.entry(http_status).or_default() += 1;
        if http_status == 503 {
            m.refused_busy += 1;
        }
        if let Some(o) = outcome {
            *m.by_outcome.entry(o.to_string()).or_default() += 1;
            match PLANNING_BUCKETS_S.iter().position(|b| seconds <= *b) {
                Some(i) => m.planning_counts[i] += 1,
                None => m.planning_over += 1,
            }
            m.planning_sum_s += seconds;
        }
    }

    /// Records a cancellation (a `DELETE`, a dropped client or the shutdown's).
    pub fn record_cancel(&self) {
        self.inner
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .cancelled += 1;
    }

    /// Answered requests with this HTTP status so far.
    pub fn count(&self, http_status: u16) -> u64 {
        let m = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        m.by_status.get(&http_status).copied().unwrap_or(0)
    }

    /// The exposition text: these counters, the planner's requests in flight and every shared
    /// dispatcher's statistics.
    pub fn render(&self, planner: &Planner) -> String {
        let m = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        let mut o = String::new();
        render_requests(&mut o, &m, planner);
        render_planning(&mut o, &m);
        drop(m);
        render_dispatchers(&mut o, planner);
        o
    }
}

/// Writes the `# HELP` and `# TYPE` lines of a metric.
fn head(o: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// The request counters (by status, by outcome, cancelled, refused) and the planner's
/// requests in flight.
fn render_requests(o: &mut String, m: &Inner, planner: &Planner) {
    head(
        o,
        "pachs_requests_total",
        "counter",
        "Answered /v1/plan requests by HTTP status.",
    );
    for (s, n) in &m.by_status {
        let _ = writeln!(o, "pachs_requests_total{{status=\"{s}\"}} {n}");
    }
    head(
        o,
        "pachs_plan_outcomes_total",
        "counter",
        "Planned requests by the search's status.",
    );
    for (s, n) in &m.by_outcome {
        let _ = writeln!(o, "pachs_plan_outcomes_total{{outcome=\"{s}\"}} {n}");
    }
    head(
        o,
        "pachs_requests_cancelled_total",
        "counter",
        "Requests cancelled (DELETE, dropped client, shutdown).",
    );
    let _ = writeln!(o, "pachs_requests_cancelled_total {}", m.cancelled);
    head(
        o,
        "pachs_requests_refused_total",
        "counter",
        "Requests refused with 503 (full or shutting down).",
    );
    let _ = writeln!(o, "pachs_requests_refused_total {}", m.refused_busy);
    head(
        o,
        "pachs_requests_in_flight",
        "gauge",
        "Requests planning now.",
    );
    let _ = writeln!(o, "pachs_requests_in_flight {}", planner.in_flight());
}

/// The planning-time histogram (cumulative buckets, sum, count).
fn render_planning(o: &mut String, m: &Inner) {
    head(
        o,
        "pachs_planning_seconds",
        "histogram",
        "Wall time of planned requests.",
    );
    let mut cum = 0;
    for (b, n) in PLANNING_BUCKETS_S.iter().zip(m.planning_counts) {
        cum += n;
        let _ = writeln!(o, "pachs_planning_seconds_bucket{{le=\"{b}\"}} {cum}");
    }
    cum += m.planning_over;
    let _ = writeln!(o, "pachs_planning_seconds_bucket{{le=\"+Inf\"}} {cum}");
    let _ = writeln!(o, "pachs_planning_seconds_sum {}", m.planning_sum_s);
    let _ = writeln!(o, "pachs_planning_seconds_count {cum}");
}

/// Every shared dispatcher's statistics: batch sizes, observations, queue latency.
fn render_dispatchers(o: &mut String, planner: &Planner) {
    let models = planner.model_domains();
    head(
        o,
        "pachs_dispatcher_batch_requests",
        "histogram",
        "Requests folded into one network submission, per shared dispatcher.",
    );
    let stats: Vec<_> = models
        .iter()
        .filter_map(|d| planner.dispatcher(d).map(|x| (d, x.stats())))
        .collect();
    for (d, s) in &stats {
        render_batch_histogram(o, d, s);
    }
    head(
        o,
        "pachs_dispatcher_observations_total",
        "counter",
        "Observations answered by each shared dispatcher.",
    );
    for (d, s) in &stats {
        let _ = writeln!(
            o,
            "pachs_dispatcher_observations_total{{model=\"{d}\"}} {}",
            s.observations
        );
    }
    head(
        o,
        "pachs_dispatcher_queue_latency_seconds",
        "summary",
        "Time from a request's arrival at a dispatcher to its answer.",
    );
    for (d, s) in &stats {
        let _ = writeln!(
            o,
            "pachs_dispatcher_queue_latency_seconds_sum{{model=\"{d}\"}} {}",
            s.queue_latency_s
        );
        let _ = writeln!(
            o,
            "pachs_dispatcher_queue_latency_seconds_count{{model=\"{d}\"}} {}",
            s.requests
        );
    }
    head(
        o,
        "pachs_dispatcher_queue_latency_max_seconds",
        "gauge",
        "Longest queue latency seen by each shared dispatcher.",
    );
    for (d, s) in &stats {
        let _ = writeln!(
            o,
            "pachs_dispatcher_queue_latency_max_seconds{{model=\"{d}\"}} {}",
            s.max_queue_latency_s
        );
    }
}

/// One dispatcher's batch-size histogram: cumulative counts at each of `BATCH_BUCKETS`, then
/// +Inf, the sum of the batch sizes and the count.
fn render_batch_histogram(o: &mut String, d: &str, s: &crate::policy::BatchStats) {
    let mut cum = 0u64;
    let mut it = s.batch_histogram.iter().peekable();
    for b in BATCH_BUCKETS {
        while let Some((k, n)) = it.next_if(|(k, _)| **k <= b) {
            let _ = k;
            cum += n;
        }
        let _ = writeln!(
            o,
            "pachs_dispatcher_batch_requests_bucket{{model=\"{d}\",le=\"{b}\"}} {cum}"
        );
    }
    let total: u64 = s.batch_histogram.values().sum();
    let _ = writeln!(
        o,
        "pachs_dispatcher_batch_requests_bucket{{model=\"{d}\",le=\"+Inf\"}} {total}"
    );
    let summed: u64 = s.batch_histogram.iter().map(|(k, n)| *k as u64 * n).sum();
    let _ = writeln!(
        o,
        "pachs_dispatcher_batch_requests_sum{{model=\"{d}\"}} {summed}"
    );
    let _ = writeln!(
        o,
        "pachs_dispatcher_batch_requests_count{{model=\"{d}\"}} {total}"
    );
}
