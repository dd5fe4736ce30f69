//! A load test of the service (`pachs bench serve`): a real server on a loopback port, a fixed
//! number of requests from a fixed number of client threads over HTTP, bounded in count and in
//! time; reports latency percentiles, the status counts and what the shared dispatchers did.

use crate::experiments::reliability::percentile;
use pachs::planner::Planner;
use pachs::serve::{serve, ServeConfig, Service};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// What a load test sends.
#[derive(Clone, Debug)]
pub struct LoadConfig {
    /// Requests in all.
    pub requests: usize,
    /// Client threads, each with its own connection, sending one request after another.
    pub concurrency: usize,
    /// The body of request `i` (e.g. cycling through test instances).
    pub body: fn(usize) -> serde_json::Value,
    /// Requests not sent by then are skipped (and counted), seconds.
    pub time_bound_s: f64,
    /// Client timeout of one request, seconds.
    pub request_timeout_s: f64,
}

/// Request `i`: PushT fixed-goal test instance `i % 100`, PACHS on one thread, 2,000 edges.
pub fn pusht_body(i: usize) -> serde_json::Value {
    serde_json::json!({
        "domain": "pusht", "instance": i % 100,
        "params": {"threads": 1, "seed": i},
        "budget": {"max_edges": 2000}
    })
}

impl Default for LoadConfig {
    fn default() -> Self {
        LoadConfig {
            requests: 1000,
            concurrency: 32,
            body: pusht_body,
            time_bound_s: 900.0,
            request_timeout_s: 120.0,
        }
    }
}

/// What a load test measured.
#[derive(Clone, Debug, Serialize)]
pub struct LoadReport {
    /// Requests sent.
    pub sent: usize,
    /// Requests skipped because the time bound passed.
    pub skipped: usize,
    /// Client threads.
    pub concurrency: usize,
    /// The planner's slot count.
    pub max_concurrent: usize,
    /// HTTP status -> responses.
    pub by_status: BTreeMap<u16, usize>,
    /// Transport errors (no response).
    pub transport_errors: usize,
    /// Responses other than 200 plus transport errors.
    pub unexpected_errors: usize,
    /// Search status -> 200 responses.
    pub by_outcome: BTreeMap<String, usize>,
    /// Wall time of the whole test, seconds.
    pub wall_s: f64,
    /// Requests answered per second.
    pub throughput_per_s: f64,
    /// Client-side latency percentiles, seconds.
    pub latency_p50_s: f64,
    /// 90th percentile.
    pub latency_p90_s: f64,
    /// 99th percentile.
    pub latency_p99_s: f64,
    /// Longest.
    pub latency_max_s: f64,
    /// Per model: network submissions, requests answered and their mean per submission.
    pub dispatchers: BTreeMap<String, DispatcherLoad>,
}

/// One shared dispatcher during a load test.
#[derive(Clone, Debug, Serialize)]
pub struct DispatcherLoad {
    /// Batched network calls.
    pub submissions: u64,
    /// Requests folded into them.
    pub requests: u64,
    /// Mean requests per submission.
    pub mean_batch: f64,
    /// Mean time from a request's arrival to its answer, seconds.
    pub mean_queue_latency_s: f64,
}

/// Runs the load test against a server on `planner` started on 127.0.0.1 (any free port) and
/// stopped at the end. `progress` is called once per answered request.
pub fn run(
    planner: Arc<Planner>,
    cfg: &LoadConfig,
    progress: &(dyn Fn() + Sync),
) -> std::io::Result<LoadReport> {
    validate(cfg)?;
    let before: BTreeMap<String, pachs::policy::BatchStats> = planner
        .model_domains()
        .into_iter()
        .filter_map(|d| planner.dispatcher(&d).map(|x| (d, x.stats())))
        .collect();
    let server = start_server(&planner)?;
    let counts = Counts::new(cfg.requests);
    let t0 = Instant::now();
    let bound = Duration::from_secs_f64(cfg.time_bound_s.clamp(0.0, 86_400.0));
    std::thread::scope(|s| {
        for _ in 0..cfg.concurrency {
            s.spawn(|| client(cfg, &server.url, &counts, t0, bound, progress));
        }
    });
    let wall_s = t0.elapsed().as_secs_f64();
    server.stop()?;
    Ok(report(&planner, cfg, &before, counts, wall_s))
}

/// Refuses infinite time bounds and zero requests or clients.
fn validate(cfg: &LoadConfig) -> std::io::Result<()> {
    if !(cfg.time_bound_s.is_finite() && cfg.request_timeout_s.is_finite()) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "time bounds must be finite",
        ));
    }
    if cfg.concurrency == 0 || cfg.requests == 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "requests and concurrency must be positive",
        ));
    }
    Ok(())
}

/// The service on its own thread and tokio runtime, listening on a loopback port.
struct Server {
    /// `http://127.0.0.1:<port>/v1/plan`.
    url: String,
    stop_tx: tokio::sync::oneshot::Sender<()>,
    thread: std::thread::JoinHandle<std::io::Result<()>>,
}

/// Binds 127.0.0.1 on any free port and serves `planner` there (default limits) on a
/// two-worker runtime until stopped.
fn start_server(planner: &Arc<Planner>) -> std::io::Result<Server> {
    let service = Service::new(planner.clone(), ServeConfig::default());
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    listener.set_nonblocking(true)?;
    let url = format!("http://{}/v1/plan", listener.local_addr()?);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::spawn(move || -> std::io::Result<()> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        rt.block_on(async move {
            let l = tokio::net::TcpListener::from_std(listener)?;
            serve(l, service, async {
                let _ = stop_rx.await;
            })
            .await
            .map(|_| ())
        })
    });
    Ok(Server {
        url,
        stop_tx,
        thread,
    })
}

impl Server {
    /// Tells the server to shut down and waits for its thread; its error, if any.
    fn stop(self) -> std::io::Result<()> {
        let _ = self.stop_tx.send(());
        self.thread
            .join()
            .map_err(|_| std::io::Error::other("the server thread panicked"))?
    }
}

/// What the clients count, shared between their threads.
struct Counts {
    /// The index of the next request to send.
    next: AtomicUsize,
    /// Client-side latency of every response, seconds.
    latencies: Mutex<Vec<f64>>,
    statuses: Mutex<BTreeMap<u16, usize>>,
    /// Search status of each 200 response (`unparsed` when its body had none).
    outcomes: Mutex<BTreeMap<String, usize>>,
    /// Requests with no response.
    transport: AtomicUsize,
    /// Requests not sent because the time bound had passed.
    skipped: AtomicUsize,
}

impl Counts {
    /// Empty counts, room for `requests` latencies.
    fn new(requests: usize) -> Self {
        Counts {
            next: AtomicUsize::new(0),
            latencies: Mutex::new(Vec::with_capacity(requests)),
            statuses: Mutex::new(BTreeMap::new()),
            outcomes: Mutex::new(BTreeMap::new()),
            transport: AtomicUsize::new(0),
            skipped: AtomicUsize::new(0),
        }
    }
}

/// One client thread: its own connection, taking the next request index until all are
/// taken, skipping (and counting) those past the time bound, posting the others to `url`.
fn client(
    cfg: &LoadConfig,
    url: &str,
    counts: &Counts,
    t0: Instant,
    bound: Duration,
    progress: &(dyn Fn() + Sync),
) {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs_f64(
            cfg.request_timeout_s.clamp(0.001, 86_400.0),
        )))
        .build()
        .into();
    loop {
        let i = counts.next.fetch_add(1, Ordering::Relaxed);
        if i >= cfg.requests {
            break;
        }
        if t0.elapsed() > bound {
            counts.skipped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        let body = (cfg.body)(i).to_string();
        let t = Instant::now();
        let r = agent
            .post(url)
            .content_type("application/json")
            .send(body.as_str());
        match r {
            Ok(mut resp) => {
                let status = resp.status().as_u16();
                let text = resp.body_mut().read_to_string().unwrap_or_default();
                let dt = t.elapsed().as_secs_f64();
                record_response(counts, status, &text, dt);
            }
            Err(_) => {
                counts.transport.fetch_add(1, Ordering::Relaxed);
            }
        }
        progress();
    }
}

/// Counts one response: its latency, its status and, for a 200, the search status in its body.
fn record_response(counts: &Counts, status: u16, text: &str, dt: f64) {
    counts
        .latencies
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .push(dt);
    *counts
        .statuses
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .entry(status)
        .or_default() += 1;
    if status == 200 {
        let o = serde_json::from_str::<serde_json::Value>(text)
            .ok()
            .and_then(|v| v["status"].as_str().map(str::to_string))
            .unwrap_or_else(|| "unparsed".into());
        *counts
            .outcomes
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .entry(o)
            .or_default() += 1;
    }
}

/// The report from the clients' counts and what each shared dispatcher did since `before`.
fn report(
    planner: &Planner,
    cfg: &LoadConfig,
    before: &BTreeMap<String, pachs::policy::BatchStats>,
    counts: Counts,
    wall_s: f64,
) -> LoadReport {
    let mut lat = counts
        .latencies
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner);
    lat.sort_by(f64::total_cmp);
    let by_status = counts
        .statuses
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner);
    let transport_errors = counts.transport.into_inner();
    let ok = by_status.get(&200).copied().unwrap_or(0);
    let answered: usize = by_status.values().sum();
    let dispatchers = before
        .iter()
        .filter_map(|(d, b)| {
            let now = planner.dispatcher(d)?.stats().since(b);
            Some((
                d.clone(),
                DispatcherLoad {
                    submissions: now.submissions,
                    requests: now.requests,
                    mean_batch: now.requests as f64 / now.submissions.max(1) as f64,
                    mean_queue_latency_s: now.queue_latency_s / now.requests.max(1) as f64,
                },
            ))
        })
        .collect();
    LoadReport {
        sent: answered + transport_errors,
        skipped: counts.skipped.into_inner(),
        concurrency: cfg.concurrency,
        max_concurrent: planner.config().max_concurrent,
        unexpected_errors: answered - ok + transport_errors,
        by_status,
        transport_errors,
        by_outcome: counts
            .outcomes
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner),
        wall_s,
        throughput_per_s: answered as f64 / wall_s.max(1e-9),
        latency_p50_s: percentile(&lat, 0.5),
        latency_p90_s: percentile(&lat, 0.9),
        latency_p99_s: percentile(&lat, 0.99),
        latency_max_s: lat.last().copied().unwrap_or(f64::NAN),
        dispatchers,
    }
}
