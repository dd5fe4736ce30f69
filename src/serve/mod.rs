//! The HTTP service on a [`Planner`] (`pachs serve`): routes, limits, cancellation, metrics and
//! graceful shutdown. No planning logic lives here: a request body is a [`PlanRequest`], the
//! answer is what [`Planner::plan`] returns.
//!
//! | route | answer |
//! |---|---|
//! | `POST /v1/plan` | `200` the plan report (the JSON `pachs plan --json` prints, plus `request_id`); `400` malformed JSON, unknown fields, out-of-range values or an invalid problem, with the error text; `409` a request id already planning; `413` a body over the limit; `503` + `Retry-After` when `max_concurrent` requests are planning or the server is shutting down; `500` a failed search |
//! | `GET /v1/plan/{id}` | `200` `{"request_id", "running": true, "best_so_far": null or {elapsed_s, edges_reserved, expansions, distance_to_goal, plan: {states, actions, costs}}}`: the running search's best partial plan (PACHS, ePA*SE; anytime access); `404` none such |
//! | `DELETE /v1/plan/{id}` | `202` the running request `id` is cancelled (it answers `200` with its best partial plan, status `cancelled`); `404` none such |
//! | `POST /v1/simulate` | `200` `{"states", "costs", "refused_at", "goal_at", "distance_to_goal"}` ([`crate::planner::Simulation`]): body `{"problem": <a plan request>, "actions": [[...], ...]}` (at most 10,000), the actions replayed from the problem's start through its domain up to the first refused edge (no search; it takes a slot while it runs); `400` as for `/v1/plan`; `503` + `Retry-After` when every slot is taken or the server is shutting down |
//! | `GET /healthz` | `200` `{"status": "ok", ...}`; `503` while shutting down |
//! | `GET /metrics` | Prometheus text: requests by status and outcome, planning-time histogram, requests in flight, per shared dispatcher the batch-size histogram and queue latency |
//!
//! A request's id is the client's `X-Request-Id` header (1 to 128 characters of
//! `[A-Za-z0-9._-]`) or one the server makes; the answer carries it in the same header. A client
//! that drops its connection cancels its search. There is no queue: a request that finds every
//! slot taken is refused at once.
//!
//! Shutdown ([`serve`]'s `shutdown` future, SIGTERM or Ctrl-C in `pachs serve`): the listener
//! closes at once (new connections are refused; a request that slips in on an open connection
//! gets `503`), idle connections close, running searches have [`ServeConfig::shutdown_grace`]
//! to finish and are then cancelled (they answer with status `cancelled`); [`serve`] returns
//! at the latest [`ServeConfig::shutdown_hard`] after that, saying how many searches had not
//! returned yet ([`Stopped`]).
//!
//! Ids the server makes start with `srv-`, which clients may not use.

pub mod metrics;

use crate::planner::{PlanRequest, Planner, PlannerError};
use crate::search::{Cancel, Progress};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::Router;
use metrics::Metrics;
use serde::Deserialize;
use serde_json::json;
use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use tokio::sync::{Notify, Semaphore};

/// Limits and timings of the service.
#[derive(Clone, Debug, PartialEq)]
pub struct ServeConfig {
    /// Largest request body, bytes (`413` above).
    pub max_body_bytes: usize,
    /// Seconds a refused client is told to wait (`Retry-After`).
    pub retry_after_s: u64,
    /// How long running searches may go on after the shutdown signal before they are cancelled.
    pub shutdown_grace: Duration,
    /// After the grace and the cancellation, how long the server waits for connections to
    /// close before it returns anyway.
    pub shutdown_hard: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            max_body_bytes: 1 << 20,
            retry_after_s: 1,
            shutdown_grace: Duration::from_secs(10),
            shutdown_hard: Duration::from_secs(5),
        }
    }
}

/// The service's state, shared by every handler.
pub struct Service {
    planner: Arc<Planner>,
    cfg: ServeConfig,
    slots: Arc<Semaphore>,
    running: Mutex<HashMap<String, (Cancel, Progress)>>,
    next_id: AtomicU64,
    shutting_down: AtomicBool,
    metrics: Metrics,
}

impl Service {
    /// A service on `planner` (its `max_concurrent` is the number of slots).
    pub fn new(planner: Arc<Planner>, cfg: ServeConfig) -> Arc<Service> {
        let slots = Arc::new(Semaphore::new(planner.config().max_concurrent));
        Arc::new(Service {
            planner,
            cfg,
            slots,
            running: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            shutting_down: AtomicBool::new(false),
            metrics: Metrics::default(),
        })
    }

    /// The planner.
    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    /// The request counters.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// Ids of the requests planning now.
    pub fn running(&self) -> Vec<String> {
        let mut v: Vec<String> = self.lock_running().keys().cloned().collect();
        v.sort();
        v
    }

    /// Cancels every running request (the end of the shutdown grace).
    pub fn cancel_all(&self) {
        let r = self.lock_running();
        for (c, _) in r.values() {
            if c.cancel() {
                self.metrics.record_cancel();
            }
        }
    }

    fn lock_running(&self) -> std::sync::MutexGuard<'_, HashMap<String, (Cancel, Progress)>> {
        self.running.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The routes on `service`.
pub fn router(service: Arc<Service>) -> Router {
    let limit = service.cfg.max_body_bytes;
    Router::new()
        .route("/v1/plan", post(plan))
        .route("/v1/plan/{id}", delete(cancel).get(progress))
        .route("/v1/simulate", post(simulate))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics_text))
        .fallback(|| async {
            error_response(StatusCode::NOT_FOUND, "not_found", "no such route".into())
        })
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::map_response(json_payload_too_large))
        .with_state(service)
}

/// axum answers a body over the limit with a plain-text `413` before the handler runs: give it
/// the service's JSON error shape.
async fn json_payload_too_large(r: Response) -> Response {
    let plain = r
        .headers()
        .get(header::CONTENT_TYPE)
        .is_none_or(|v| !v.as_bytes().starts_with(b"application/json"));
    if r.status() == StatusCode::PAYLOAD_TOO_LARGE && plain {
        return error_response(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            "the request body is over the server's --max-body-bytes".into(),
        );
    }
    r
}

/// How [`serve`] stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stopped {
    /// Every connection closed and every search returned.
    Drained,
    /// The hard bound passed first: this many searches had not returned (their threads are
    /// left to the caller, e.g. a runtime shut down with a timeout).
    Abandoned(usize),
}

/// Serves `service` on `listener` until `shutdown` resolves, then shuts down as the module docs
/// say. Returns the listener's I/O error, if any.
pub async fn serve<F>(
    listener: tokio::net::TcpListener,
    service: Arc<Service>,
    shutdown: F,
) -> std::io::Result<Stopped>
where
    F: Future<Output = ()> + Send + 'static,
{
    let started = Arc::new(Notify::new());
    let signal = {
        let started = started.clone();
        let service = service.clone();
        async move {
            shutdown.await;
            service.shutting_down.store(true, Ordering::SeqCst);
            started.notify_one();
        }
    };
    let app = router(service.clone());
    let server = axum::serve(listener, app).with_graceful_shutdown(signal);
    let grace = service.cfg.shutdown_grace;
    let hard = service.cfg.shutdown_hard;
    let bound = {
        let service = service.clone();
        async move {
            started.notified().await;
            tokio::time::sleep(grace).await;
            service.cancel_all();
            tokio::time::sleep(hard).await;
        }
    };
    tokio::select! {
        r = server => r.map(|()| Stopped::Drained),
        _ = bound => Ok(Stopped::Abandoned(service.planner.in_flight())),
    }
}

/// `503` `busy` with `Retry-After`: every slot taken, or the server shutting down.
fn busy_response(svc: &Service, message: String) -> Response {
    let mut r = error_response(StatusCode::SERVICE_UNAVAILABLE, "busy", message);
    r.headers_mut().insert(
        header::RETRY_AFTER,
        HeaderValue::from(svc.cfg.retry_after_s),
    );
    r
}

fn error_response(status: StatusCode, kind: &str, message: String) -> Response {
    (
        status,
        axum::Json(json!({"error": {"kind": kind, "message": message}})),
    )
        .into_response()
}

fn planner_error(e: &PlannerError) -> (StatusCode, &'static str) {
    match e {
        PlannerError::BadRequest(_) | PlannerError::Field(_) => {
            (StatusCode::BAD_REQUEST, "bad_request")
        }
        PlannerError::Domain(_) => (StatusCode::BAD_REQUEST, "invalid_problem"),
        PlannerError::Busy(_) => (StatusCode::SERVICE_UNAVAILABLE, "busy"),
        PlannerError::Search(_) => (StatusCode::INTERNAL_SERVER_ERROR, "search_failed"),
        PlannerError::Model(_) => (StatusCode::INTERNAL_SERVER_ERROR, "model"),
    }
}

fn valid_id(s: &str) -> bool {
    (1..=128).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Removes a request from the running set when its handler ends, and cancels its search when
/// the handler ends before the search does (the client went away).
struct Running {
    service: Arc<Service>,
    id: String,
    cancel: Cancel,
    finished: bool,
}

impl Drop for Running {
    fn drop(&mut self) {
        if !self.finished && self.cancel.cancel() {
            self.service.metrics.record_cancel();
        }
        self.service.lock_running().remove(&self.id);
    }
}

async fn plan(State(svc): State<Arc<Service>>, headers: HeaderMap, body: Bytes) -> Response {
    let t0 = Instant::now();
    let retry = || {
        busy_response(
            &svc,
            format!(
                "{} requests are planning (the limit) or the server is shutting down; retry",
                svc.planner.config().max_concurrent
            ),
        )
    };
    let finish = |mut r: Response, id: Option<&str>, outcome: Option<&str>| {
        svc.metrics
            .record(r.status().as_u16(), outcome, t0.elapsed().as_secs_f64());
        if let Some(v) = id.and_then(|i| HeaderValue::from_str(i).ok()) {
            r.headers_mut().insert("x-request-id", v);
        }
        r
    };
    if svc.shutting_down.load(Ordering::SeqCst) {
        return finish(retry(), None, None);
    }
    let id = match headers.get("x-request-id") {
        Some(v) => match v.to_str().ok().filter(|s| valid_id(s)) {
            Some(s) if !s.starts_with("srv-") => s.to_string(),
            _ => {
                let r = error_response(
                    StatusCode::BAD_REQUEST,
                    "bad_request",
                    "X-Request-Id must be 1 to 128 characters of [A-Za-z0-9._-], not starting \
                     with `srv-` (the server's own ids)"
                        .into(),
                );
                return finish(r, None, None);
            }
        },
        None => format!("srv-{}", svc.next_id.fetch_add(1, Ordering::Relaxed)),
    };
    let req: PlanRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            let r = error_response(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("malformed request: {e}"),
            );
            return finish(r, Some(&id), None);
        }
    };
    let cancel = Cancel::new();
    let slot = Progress::new();
    let permit = {
        let mut running = svc.lock_running();
        if running.contains_key(&id) {
            drop(running);
            let r = error_response(
                StatusCode::CONFLICT,
                "conflict",
                format!("a request with id `{id}` is planning"),
            );
            return finish(r, Some(&id), None);
        }
        let Ok(permit) = svc.slots.clone().try_acquire_owned() else {
            drop(running);
            return finish(retry(), Some(&id), None);
        };
        running.insert(id.clone(), (cancel.clone(), slot.clone()));
        permit
    };
    let mut guard = Running {
        service: svc.clone(),
        id: id.clone(),
        cancel: cancel.clone(),
        finished: false,
    };
    let planner = svc.planner.clone();
    let task = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        planner.plan_with_progress(&req, Some(cancel), Some(slot))
    });
    let joined = task.await;
    guard.finished = true;
    drop(guard);
    match joined {
        Ok(Ok(mut v)) => {
            v["request_id"] = json!(id);
            let outcome = v["status"].as_str().unwrap_or("unknown").to_string();
            finish(axum::Json(v).into_response(), Some(&id), Some(&outcome))
        }
        Ok(Err(PlannerError::Busy(_))) => finish(retry(), Some(&id), None),
        Ok(Err(e)) => {
            let (status, kind) = planner_error(&e);
            finish(error_response(status, kind, e.to_string()), Some(&id), None)
        }
        Err(e) => {
            let what = if e.is_panic() {
                "the planner panicked"
            } else {
                "the planning task was aborted"
            };
            let r = error_response(
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                format!("{what}; the service goes on"),
            );
            finish(r, Some(&id), None)
        }
    }
}

/// The body of `POST /v1/simulate`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SimulateBody {
    problem: PlanRequest,
    actions: Vec<Vec<f32>>,
}

/// Most actions one `/v1/simulate` replays (a plan's rest is tens).
const MAX_SIMULATE_ACTIONS: usize = 10_000;

async fn simulate(State(svc): State<Arc<Service>>, body: Bytes) -> Response {
    // Not a planning request (the planning metrics do not count it), but it takes one of the
    // service's slots while it runs and is refused while shutting down, as a plan is.
    let busy = || {
        busy_response(
            &svc,
            "every slot is taken or the server is shutting down; retry".into(),
        )
    };
    if svc.shutting_down.load(Ordering::SeqCst) {
        return busy();
    }
    let req: SimulateBody = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return error_response(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("malformed simulate request: {e}"),
            )
        }
    };
    if req.actions.len() > MAX_SIMULATE_ACTIONS {
        return error_response(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "{} actions: at most {MAX_SIMULATE_ACTIONS} per request",
                req.actions.len()
            ),
        );
    }
    let Ok(permit) = svc.slots.clone().try_acquire_owned() else {
        return busy();
    };
    let planner = svc.planner.clone();
    let task = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        planner.simulate(&req.problem, &req.actions)
    })
    .await;
    match task {
        Ok(Ok(sim)) => axum::Json(sim).into_response(),
        Ok(Err(e)) => {
            let (status, kind) = planner_error(&e);
            error_response(status, kind, e.to_string())
        }
        Err(_) => error_response(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "the simulation panicked; the service goes on".into(),
        ),
    }
}

async fn cancel(State(svc): State<Arc<Service>>, Path(id): Path<String>) -> Response {
    let found = svc.lock_running().get(&id).cloned();
    match found {
        Some((c, _)) => {
            if c.cancel() {
                svc.metrics.record_cancel();
            }
            (StatusCode::ACCEPTED, axum::Json(json!({"cancelled": id}))).into_response()
        }
        None => error_response(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no request `{id}` is planning"),
        ),
    }
}

async fn progress(State(svc): State<Arc<Service>>, Path(id): Path<String>) -> Response {
    let found = svc.lock_running().get(&id).cloned();
    match found {
        Some((_, p)) => axum::Json(json!({
            "request_id": id,
            "running": true,
            "best_so_far": p.latest().as_deref(),
        }))
        .into_response(),
        None => error_response(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no request `{id}` is planning"),
        ),
    }
}

async fn healthz(State(svc): State<Arc<Service>>) -> Response {
    let down = svc.shutting_down.load(Ordering::SeqCst);
    let broken = svc.planner.broken_models();
    let body = json!({
        "status": if down { "shutting-down" } else if broken.is_empty() { "ok" } else { "degraded" },
        "models": svc.planner.model_domains(),
        "broken_models": broken,
        "in_flight": svc.planner.in_flight(),
        "max_concurrent": svc.planner.config().max_concurrent,
        "version": env!("CARGO_PKG_VERSION"),
    });
    // A model that cannot answer takes the instance out of a load balancer's rotation.
    let status = if down || !broken.is_empty() {
        StatusCode::SERVICE_UNAVAILABLE
    } else {
        StatusCode::OK
    };
    (status, axum::Json(body)).into_response()
}

async fn metrics_text(State(svc): State<Arc<Service>>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4"),
        )],
        svc.metrics.render(&svc.planner),
    )
        .into_response()
}
