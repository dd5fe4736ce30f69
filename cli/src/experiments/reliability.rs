//! The reliability benches (`pachs bench overshoot`, `pachs bench stress`): wall-clock limits
//! that hold, and one [`Planner`] under many threads at once with a watchdog.

use pachs::domain::panda::problem::PandaProblem;
use pachs::domain::pusht::problem::PushTProblem;
use pachs::domain::pusht::Variant;
use pachs::domain::toy::problem::ToyProblem;
use pachs::domain::DomainKind;
use pachs::planner::{PlanRequest, Planner, PlannerError};
use pachs::problem::Problem;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Request `i` of the overshoot bench on `domain`: a wall-clock limit and nothing else, on a
/// problem the limit interrupts (toy: [`ToyConfig::endless`](pachs::domain::toy::ToyConfig::endless); PushT and Panda: test instances, whose
/// searches rarely finish within a few tens of milliseconds).
pub fn overshoot_request(
    domain: &str,
    i: usize,
    limit_s: f64,
    threads: usize,
) -> Result<PlanRequest, PlannerError> {
    let kind: DomainKind = domain
        .parse()
        .map_err(|e: pachs::util::UnknownName| PlannerError::BadRequest(e.to_string()))?;
    let id = (i % 100) as u64; // within the test sets (0..100)
    let mut req = PlanRequest::new(match kind {
        DomainKind::Toy => Problem::from(ToyProblem::config(
            pachs::domain::toy::ToyConfig::endless(2_000),
        )),
        DomainKind::PandaShelf => PandaProblem::test(id).into(),
        DomainKind::Pusht => PushTProblem::test(Variant::Fixed, id).into(),
    });
    req.params = Some(serde_json::json!({"threads": threads, "seed": i}));
    req.budget.time_limit_s = Some(limit_s);
    Ok(req)
}

/// Overshoot of one domain's searches past their wall-clock limit.
#[derive(Clone, Debug, Serialize)]
pub struct Overshoot {
    /// The domain.
    pub domain: String,
    /// Searches run.
    pub searches: usize,
    /// Of them, stopped by the time limit (the others solved first and do not count).
    pub timed_out: usize,
    /// The limit, milliseconds.
    pub limit_ms: f64,
    /// Overshoot (the call's wall time, measured by the caller, minus the limit) percentiles
    /// over the timed-out searches, milliseconds.
    pub overshoot_p50_ms: f64,
    /// 99th percentile.
    pub overshoot_p99_ms: f64,
    /// Largest.
    pub overshoot_max_ms: f64,
    /// The proposer the searches used.
    pub proposer: String,
    /// Search status -> count (the searches that ended otherwise are not overshoot samples).
    pub by_status: BTreeMap<String, usize>,
}

/// The `q` quantile (0..=1, nearest rank) of ascending `sorted`; NaN when it is empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted[i]
}

/// Runs `searches` planner calls with a `limit_s` wall-clock limit on `domain` and measures
/// how far past the limit each call returned.
pub fn overshoot(
    planner: &Planner,
    domain: &str,
    searches: usize,
    limit_s: f64,
    threads: usize,
    progress: &dyn Fn(),
) -> Result<Overshoot, PlannerError> {
    let mut over = Vec::with_capacity(searches);
    let mut proposer = String::new();
    let mut by_status = BTreeMap::new();
    for i in 0..searches {
        let req = overshoot_request(domain, i, limit_s, threads)?;
        let t0 = Instant::now();
        let v = planner.plan(&req, None)?;
        let dt = t0.elapsed().as_secs_f64();
        *by_status
            .entry(v["status"].as_str().unwrap_or("?").to_string())
            .or_default() += 1;
        if v["status"] == "timed_out" {
            over.push((dt - limit_s) * 1e3);
        }
        if proposer.is_empty() {
            proposer = v["proposer"].as_str().unwrap_or_default().to_string();
        }
        progress();
    }
    over.sort_by(f64::total_cmp);
    Ok(Overshoot {
        domain: domain.to_string(),
        searches,
        timed_out: over.len(),
        limit_ms: limit_s * 1e3,
        overshoot_p50_ms: percentile(&over, 0.5),
        overshoot_p99_ms: percentile(&over, 0.99),
        overshoot_max_ms: over.last().copied().unwrap_or(f64::NAN),
        proposer,
        by_status,
    })
}

/// Request `i` of the stress bench: small searches on every domain, one search thread each,
/// fixed seeds, edge budgets (so a request's answer does not depend on the machine's speed).
pub fn stress_request(i: usize) -> PlanRequest {
    let id = (i % 10) as u64;
    let (problem, edges) = match i % 3 {
        0 => (Problem::from(ToyProblem::default()), 3000),
        1 => (PushTProblem::test(Variant::Fixed, id).into(), 1500),
        _ => (PandaProblem::test(id).into(), 1500),
    };
    let mut req = PlanRequest::new(problem);
    req.params = Some(serde_json::json!({"threads": 1, "seed": i % 7}));
    req.budget.max_edges = Some(edges);
    req
}

/// What the stress bench saw.
#[derive(Clone, Debug, Serialize)]
pub struct StressReport {
    /// Client threads.
    pub threads: usize,
    /// Searches per thread.
    pub searches_per_thread: usize,
    /// Searches answered.
    pub answered: usize,
    /// Search status -> count.
    pub by_outcome: BTreeMap<String, usize>,
    /// Solved plans replayed through their domains (all of them).
    pub replayed: usize,
    /// Answers that differ from a lone run of the same request. One search thread, a fixed
    /// seed and an edge budget make a search deterministic, with one exception: a model's
    /// outputs for a state can differ in the last bits with the size of the batch the shared
    /// dispatcher put it in (the CPU matmul's blocking depends on it), and a tie broken the
    /// other way changes the search. Requests without a model must never differ.
    pub differing_from_lone: usize,
    /// The same, by domain.
    pub differing_by_domain: BTreeMap<String, usize>,
    /// Errors by message.
    pub errors: BTreeMap<String, usize>,
    /// Whether the watchdog fired (a deadlock or a search that ignores its budget).
    pub watchdog_fired: bool,
    /// Wall time, seconds.
    pub wall_s: f64,
}

/// The part of an answer that must not depend on concurrency.
fn fingerprint(v: &serde_json::Value) -> String {
    serde_json::json!([
        v["status"],
        v["plan"],
        v["expansions"],
        v["edges_evaluated"]
    ])
    .to_string()
}

/// Runs `threads` x `per_thread` [`stress_request`]s on one planner at once; every solved plan
/// is replayed, every answer compared with a lone run of its request. The watchdog: after
/// `watchdog` every running search is cancelled and the report says so; when the searches do
/// not return within 10 s more (a deadlock), the process is aborted with a message rather than
/// left hanging.
pub fn stress(
    planner: &Planner,
    threads: usize,
    per_thread: usize,
    watchdog: Duration,
    progress: &(dyn Fn() + Sync),
) -> Result<StressReport, PlannerError> {
    // The lone answers, one per distinct request.
    let distinct = 3 * 7 * 10;
    let mut lone = BTreeMap::new();
    for i in 0..distinct.min(threads * per_thread) {
        let key = stress_key(i);
        if let std::collections::btree_map::Entry::Vacant(e) = lone.entry(key) {
            e.insert(fingerprint(&planner.plan(&stress_request(i), None)?));
        }
    }
    let tally = StressTally::default();
    let done = AtomicBool::new(false);
    let fired = AtomicBool::new(false);
    let cancel = pachs::search::Cancel::new();
    let t0 = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| watch(t0, watchdog, &done, &fired, &cancel));
        let workers: Vec<_> = (0..threads)
            .map(|t| {
                let (tally, lone, fired, cancel) = (&tally, &lone, &fired, &cancel);
                s.spawn(move || {
                    for j in 0..per_thread {
                        if fired.load(Ordering::SeqCst) {
                            return;
                        }
                        let i = t * per_thread + j;
                        let req = stress_request(i);
                        let answer = planner.plan(&req, Some(cancel.clone()));
                        tally.record(planner, &req, lone.get(&stress_key(i)), answer);
                        progress();
                    }
                })
            })
            .collect();
        for w in workers {
            let _ = w.join();
        }
        done.store(true, Ordering::SeqCst);
    });
    Ok(tally.report(threads, per_thread, fired.into_inner(), t0))
}

/// The stress bench's watchdog: cancels every running search once `watchdog` has passed, and
/// aborts the process when they have not returned 10 s later (a deadlock), until `done`.
fn watch(
    t0: Instant,
    watchdog: Duration,
    done: &AtomicBool,
    fired: &AtomicBool,
    cancel: &pachs::search::Cancel,
) {
    while !done.load(Ordering::SeqCst) {
        if t0.elapsed() > watchdog && !fired.swap(true, Ordering::SeqCst) {
            cancel.cancel();
        }
        if t0.elapsed() > watchdog + Duration::from_secs(10) {
            eprintln!(
                "stress: searches still running 10 s after the watchdog cancelled them \
                 (a deadlock?); aborting"
            );
            std::process::abort();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// What the stress bench's client threads saw, counted as they go.
#[derive(Default)]
struct StressTally {
    answered: AtomicUsize,
    replayed: AtomicUsize,
    differing: AtomicUsize,
    differing_by: Mutex<BTreeMap<String, usize>>,
    outcomes: Mutex<BTreeMap<String, usize>>,
    errors: Mutex<BTreeMap<String, usize>>,
}

/// Adds one to `key`'s count in `map` (a poisoned lock is taken over: counts only grow).
fn count(map: &Mutex<BTreeMap<String, usize>>, key: String) {
    *map.lock()
        .unwrap_or_else(PoisonError::into_inner)
        .entry(key)
        .or_default() += 1;
}

impl StressTally {
    /// Counts one answer to `req`: its status, its replay when solved, and whether it differs
    /// from the lone run's `lone` fingerprint.
    fn record(
        &self,
        planner: &Planner,
        req: &PlanRequest,
        lone: Option<&String>,
        answer: Result<serde_json::Value, PlannerError>,
    ) {
        let v = match answer {
            Ok(v) => v,
            Err(e) => return count(&self.errors, e.to_string()),
        };
        self.answered.fetch_add(1, Ordering::Relaxed);
        if v["solved"] == true {
            match planner.verify(req, &v) {
                Ok(()) => {
                    self.replayed.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => count(&self.errors, format!("replay: {e}")),
            }
        }
        if lone != Some(&fingerprint(&v)) {
            self.differing.fetch_add(1, Ordering::Relaxed);
            count(&self.differing_by, req.problem.kind().name().to_string());
        }
        count(
            &self.outcomes,
            v["status"].as_str().unwrap_or("?").to_string(),
        );
    }

    /// The report of the counts.
    fn report(self, threads: usize, per_thread: usize, fired: bool, t0: Instant) -> StressReport {
        let take = |m: Mutex<BTreeMap<String, usize>>| {
            m.into_inner().unwrap_or_else(PoisonError::into_inner)
        };
        StressReport {
            threads,
            searches_per_thread: per_thread,
            answered: self.answered.into_inner(),
            by_outcome: take(self.outcomes),
            replayed: self.replayed.into_inner(),
            differing_from_lone: self.differing.into_inner(),
            differing_by_domain: take(self.differing_by),
            errors: take(self.errors),
            watchdog_fired: fired,
            wall_s: t0.elapsed().as_secs_f64(),
        }
    }
}

/// Requests `i` and `j` are the same request when their keys are equal.
fn stress_key(i: usize) -> (usize, usize, usize) {
    (i % 3, i % 10, i % 7)
}
