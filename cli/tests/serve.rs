//! `pachs serve` for real: the server on an ephemeral 127.0.0.1 port, spoken to over HTTP with
//! a real client (ureq); the binary itself for SIGTERM.
#![cfg(feature = "serve")]

use pachs::domain::toy::{ToyConfig, ToyDomain, ToyState};
use pachs::planner::{Planner, PlannerConfig};
use pachs::search::{verify_plan, Plan};
use pachs::serve::{self, ServeConfig, Service};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Server {
    base: String,
    service: Arc<Service>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<serve::Stopped>>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A server with hand-made proposers only (no model to load: fast to start).
fn start(max_concurrent: usize, serve_cfg: ServeConfig) -> Server {
    let planner = Planner::new(PlannerConfig {
        weights: BTreeMap::new(),
        max_concurrent,
        max_time_limit: Duration::from_secs(30),
        ..PlannerConfig::default()
    })
    .unwrap();
    start_with(Arc::new(planner), serve_cfg)
}

fn start_with(planner: Arc<Planner>, serve_cfg: ServeConfig) -> Server {
    let service = Service::new(planner, serve_cfg);
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let svc = service.clone();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let l = tokio::net::TcpListener::from_std(listener).unwrap();
            serve::serve(l, svc, async {
                let _ = rx.await;
            })
            .await
        })
    });
    Server {
        base,
        service,
        stop: Some(tx),
        thread: Some(thread),
    }
}

fn agent(timeout: Option<Duration>) -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(timeout)
        .build()
        .into()
}

/// POST /v1/plan: status, body, the X-Request-Id and Retry-After headers.
fn post(
    a: &ureq::Agent,
    base: &str,
    body: &str,
    id: Option<&str>,
) -> (u16, serde_json::Value, Option<String>, Option<String>) {
    let mut r = a.post(format!("{base}/v1/plan"));
    if let Some(i) = id {
        r = r.header("x-request-id", i);
    }
    let mut resp = r
        .content_type("application/json")
        .send(body)
        .expect("the server answers");
    let status = resp.status().as_u16();
    let h = |n: &str| {
        resp.headers()
            .get(n)
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
    };
    let (rid, retry) = (h("x-request-id"), h("retry-after"));
    let text = resp.body_mut().read_to_string().unwrap();
    let v = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
    (status, v, rid, retry)
}

fn get(a: &ureq::Agent, url: &str) -> (u16, String) {
    let mut resp = a.get(url).call().expect("the server answers");
    (
        resp.status().as_u16(),
        resp.body_mut().read_to_string().unwrap(),
    )
}

fn metric(text: &str, line_start: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(line_start))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no metric `{line_start}` in\n{text}"))
}

fn in_flight(a: &ureq::Agent, base: &str) -> u64 {
    let (_, h) = get(a, &format!("{base}/healthz"));
    let v: serde_json::Value = serde_json::from_str(&h).unwrap();
    v["in_flight"].as_u64().unwrap()
}

/// Polls until `f` holds, failing after `limit` (a watchdog, not a speed target).
fn wait_until(limit: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < limit, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The reliability benches' toy problem without a solution, with heavier edges: a search on
/// it runs until its budget, its time limit or its cancellation.
fn endless_toy() -> serde_json::Value {
    serde_json::to_value(pachs::domain::toy::ToyConfig::endless(20_000)).unwrap()
}

fn toy_request(time_limit_s: f64) -> String {
    serde_json::json!({
        "domain": "toy", "toy": endless_toy(), "params": {"threads": 1},
        "budget": {"time_limit_s": time_limit_s}
    })
    .to_string()
}

#[test]
fn plans_health_and_metrics_over_http() {
    let s = start(4, ServeConfig::default());
    let a = agent(Some(Duration::from_secs(60)));
    let (status, v, rid, _) = post(
        &a,
        &s.base,
        r#"{"domain": "toy", "params": {"threads": 2, "seed": 3}, "budget": {"max_edges": 20000}}"#,
        Some("first-1"),
    );
    assert_eq!(status, 200, "{v}");
    assert_eq!(rid.as_deref(), Some("first-1"));
    assert_eq!(v["request_id"], "first-1");
    assert_eq!(v["status"], "solved", "{v}");
    // The plan that came over the wire replays through the domain.
    let d = ToyDomain::new(ToyConfig::wall_with_gap()).unwrap();
    let states = v["plan"]["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| ToyState {
            x: p[0].as_f64().unwrap(),
            y: p[1].as_f64().unwrap(),
        })
        .collect();
    let plan = Plan {
        states,
        actions: serde_json::from_value(v["plan"]["actions"].clone()).unwrap(),
        costs: serde_json::from_value(v["plan"]["costs"].clone()).unwrap(),
    };
    verify_plan(&d, &plan).expect("the served plan replays");

    // A request without an id gets one.
    let (status, v2, rid2, _) = post(
        &a,
        &s.base,
        r#"{"domain": "pusht", "instance": 2, "budget": {"max_edges": 300}}"#,
        None,
    );
    assert_eq!(status, 200, "{v2}");
    assert!(rid2.as_deref().is_some_and(|r| r.starts_with("srv-")));
    assert_eq!(
        v2["proposer"].as_str().map(|p| p.contains("hand")),
        Some(true),
        "{v2}"
    );

    let (hs, h) = get(&a, &format!("{}/healthz", s.base));
    assert_eq!(hs, 200);
    let h: serde_json::Value = serde_json::from_str(&h).unwrap();
    assert_eq!(h["status"], "ok");
    assert_eq!(h["in_flight"], 0);
    assert_eq!(h["broken_models"], serde_json::json!([]));

    let (ms, m) = get(&a, &format!("{}/metrics", s.base));
    assert_eq!(ms, 200);
    assert_eq!(metric(&m, "pachs_requests_total{status=\"200\"}"), 2.0);
    assert_eq!(metric(&m, "pachs_planning_seconds_count"), 2.0);
    assert_eq!(
        metric(&m, "pachs_planning_seconds_bucket{le=\"+Inf\"}"),
        2.0
    );
    // The buckets are cumulative: never decreasing, ending at the count.
    let buckets: Vec<f64> = m
        .lines()
        .filter(|l| l.starts_with("pachs_planning_seconds_bucket"))
        .map(|l| l.rsplit(' ').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(buckets.len(), 15);
    assert!(buckets.windows(2).all(|w| w[0] <= w[1]), "{buckets:?}");
    assert_eq!(
        metric(&m, "pachs_plan_outcomes_total{outcome=\"solved\"}"),
        1.0
    );
    assert_eq!(metric(&m, "pachs_requests_in_flight"), 0.0);
    let (nf, _) = get(&a, &format!("{}/v2/nothing", s.base));
    assert_eq!(nf, 404);
}

#[test]
fn bad_requests_are_400_with_the_error_text_and_change_nothing() {
    let s = start(
        4,
        ServeConfig {
            max_body_bytes: 4096,
            ..ServeConfig::default()
        },
    );
    let a = agent(Some(Duration::from_secs(60)));
    let cases: &[(&str, u16, &str)] = &[
        (r#"{"domain": "toy""#, 400, "malformed request"),
        (r#"[1, 2]"#, 400, "malformed request"),
        (
            r#"{"domain": "toy", "colour": 3}"#,
            400,
            "unknown field `colour`",
        ),
        (r#"{"domain": "mars"}"#, 400, "unknown domain"),
        (
            r#"{"domain": "toy", "budget": {"time_limit_s": 1e9}}"#,
            400,
            "exceeds",
        ),
        (
            r#"{"domain": "toy", "budget": {"time_limit_s": -1}}"#,
            400,
            "finite and >= 0",
        ),
        (
            r#"{"domain": "toy", "params": {"k": 0}}"#,
            400,
            "invalid parameter",
        ),
        (
            r#"{"domain": "toy", "params": {"w": -2}}"#,
            400,
            "invalid parameter",
        ),
        (
            r#"{"domain": "toy", "params": {"wings": 2}}"#,
            400,
            "unknown field `wings`",
        ),
        (r#"{"domain": "toy", "start": [5.0, 3.0]}"#, 400, "collides"),
        (
            r#"{"domain": "panda-shelf", "instance_seed": 3}"#,
            400,
            "applies to pusht",
        ),
        (
            r#"{"domain": "pusht", "start": [0, 0, 0]}"#,
            400,
            "5 values",
        ),
        (
            r#"{"domain": "pusht", "variant": "sideways"}"#,
            400,
            "variant",
        ),
        (
            r#"{"domain": "toy", "proposer": "model"}"#,
            400,
            "no model loaded",
        ),
        (
            r#"{"domain": "toy", "params": {"k": 100000000}}"#,
            400,
            "params.k must be at most",
        ),
        (
            r#"{"domain": "toy", "params": {"beam_width": 5000}}"#,
            400,
            "at most 1024",
        ),
        (
            r#"{"domain": "toy", "params": {"horizon": 1000000}}"#,
            400,
            "at most 10000",
        ),
    ];
    for (body, want, text) in cases {
        let (status, v, _, _) = post(&a, &s.base, body, None);
        assert_eq!(status, *want, "{body} -> {v}");
        let msg = v["error"]["message"].as_str().unwrap_or_default();
        assert!(
            msg.to_lowercase().contains(&text.to_lowercase()),
            "{body}: `{msg}` lacks `{text}`"
        );
    }
    // Over the body limit: 413, before any parsing.
    let big = format!(r#"{{"domain": "toy", "pad": "{}"}}"#, "x".repeat(8192));
    let (status, v, _, _) = post(&agent(Some(Duration::from_secs(60))), &s.base, &big, None);
    assert_eq!(status, 413);
    assert_eq!(v["error"]["kind"], "payload_too_large", "{v}");
    // A malformed body is answered with the request's own id.
    let (status, _, rid, _) = post(&a, &s.base, "{not json", Some("client-7"));
    assert_eq!((status, rid.as_deref()), (400, Some("client-7")));
    // Bad request ids: a space, and the server's own prefix.
    for id in ["no spaces", "srv-1"] {
        let (status, v, _, _) = post(&a, &s.base, r#"{"domain": "toy"}"#, Some(id));
        assert_eq!(status, 400, "{id}: {v}");
    }
    // Nothing was left planning, and a good request still plans.
    assert_eq!(in_flight(&a, &s.base), 0);
    assert!(s.service.running().is_empty());
    let (status, v, _, _) = post(
        &a,
        &s.base,
        r#"{"domain": "toy", "budget": {"max_edges": 20000}}"#,
        None,
    );
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["status"], "solved");
    let (_, m) = get(&a, &format!("{}/metrics", s.base));
    assert_eq!(
        metric(&m, "pachs_requests_total{status=\"400\"}"),
        cases.len() as f64 + 3.0
    );
}

#[test]
fn a_full_server_refuses_with_503_and_a_delete_cancels() {
    let s = start(1, ServeConfig::default());
    let base = s.base.clone();
    let long = std::thread::spawn(move || {
        post(
            &agent(Some(Duration::from_secs(60))),
            &base,
            &toy_request(25.0),
            Some("long"),
        )
    });
    let a = agent(Some(Duration::from_secs(60)));
    wait_until(Duration::from_secs(20), "the long request to start", || {
        s.service.running() == vec!["long".to_string()]
    });
    // The one slot is taken: refused at once, with Retry-After, not queued.
    let (status, v, _, retry) = post(&a, &s.base, r#"{"domain": "toy"}"#, None);
    assert_eq!(status, 503, "{v}");
    assert_eq!(retry.as_deref(), Some("1"));
    // A simulation takes a slot too: refused while the one slot is taken.
    let (status, v) = post_simulate(
        &a,
        &s.base,
        r#"{"problem": {"domain": "toy"}, "actions": [[0.1, 0.0]]}"#,
    );
    assert_eq!(
        (status, v["error"]["kind"].clone()),
        (503, "busy".into()),
        "{v}"
    );
    // Anytime access: its best partial plan while it runs.
    wait_until(Duration::from_secs(20), "a published partial plan", || {
        let (st, body) = get(&a, &format!("{}/v1/plan/long", s.base));
        assert_eq!(st, 200, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        // Past the start: at least one edge in the published plan.
        v["best_so_far"]["plan"]["actions"]
            .as_array()
            .is_some_and(|x| !x.is_empty())
    });
    let (st, _) = get(&a, &format!("{}/v1/plan/nobody", s.base));
    assert_eq!(st, 404);
    // Cancel it.
    let mut resp = a.delete(format!("{}/v1/plan/long", s.base)).call().unwrap();
    assert_eq!(resp.status().as_u16(), 202);
    let _ = resp.body_mut().read_to_string();
    let (status, v, rid, _) = long.join().unwrap();
    assert_eq!(status, 200, "{v}");
    assert_eq!(rid.as_deref(), Some("long"));
    assert_eq!(v["status"], "cancelled", "{v}");
    assert!(
        v["planning_time_s"].as_f64().unwrap() < 25.0,
        "stopped by the cancellation, not the limit"
    );
    let resp = a.delete(format!("{}/v1/plan/long", s.base)).call().unwrap();
    assert_eq!(resp.status().as_u16(), 404);
    // The slot is free again.
    let (status, v, _, _) = post(
        &a,
        &s.base,
        r#"{"domain": "toy", "budget": {"max_edges": 20000}}"#,
        None,
    );
    assert_eq!(status, 200, "{v}");
    let (status, v) = post_simulate(
        &a,
        &s.base,
        r#"{"problem": {"domain": "toy"}, "actions": [[0.1, 0.0]]}"#,
    );
    assert_eq!(status, 200, "{v}");
    let n = v["states"].as_array().unwrap().len();
    assert_eq!(n, if v["refused_at"].is_null() { 2 } else { 1 }, "{v}");
    let (_, m) = get(&a, &format!("{}/metrics", s.base));
    assert_eq!(metric(&m, "pachs_requests_total{status=\"503\"}"), 1.0);
    assert_eq!(
        metric(&m, "pachs_plan_outcomes_total{outcome=\"cancelled\"}"),
        1.0
    );
}

#[test]
fn a_duplicate_request_id_is_a_conflict() {
    let s = start(2, ServeConfig::default());
    let base = s.base.clone();
    let long = std::thread::spawn(move || {
        post(
            &agent(Some(Duration::from_secs(60))),
            &base,
            &toy_request(25.0),
            Some("twin"),
        )
    });
    let a = agent(Some(Duration::from_secs(60)));
    wait_until(
        Duration::from_secs(20),
        "the first request to start",
        || !s.service.running().is_empty(),
    );
    let (status, v, _, _) = post(&a, &s.base, r#"{"domain": "toy"}"#, Some("twin"));
    assert_eq!(status, 409, "{v}");
    s.service.cancel_all();
    let (status, v, _, _) = long.join().unwrap();
    assert_eq!((status, v["status"].as_str()), (200, Some("cancelled")));
}

#[test]
fn a_dropped_client_cancels_its_search() {
    use std::io::Write as _;
    let s = start(2, ServeConfig::default());
    // A raw connection: send the request, wait until it plans, hang up.
    let body = toy_request(25.0);
    let mut conn = std::net::TcpStream::connect(s.base.trim_start_matches("http://")).unwrap();
    write!(
        conn,
        "POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    wait_until(Duration::from_secs(20), "the request to start", || {
        !s.service.running().is_empty()
    });
    drop(conn);
    // The search stops long before its 25 s limit.
    let a = agent(Some(Duration::from_secs(60)));
    wait_until(
        Duration::from_secs(15),
        "the abandoned search to stop",
        || in_flight(&a, &s.base) == 0,
    );
    let (_, m) = get(&a, &format!("{}/metrics", s.base));
    assert!(metric(&m, "pachs_requests_cancelled_total") >= 1.0);
}

#[test]
fn shutdown_cancels_after_the_grace_and_returns() {
    let mut s = start(
        2,
        ServeConfig {
            shutdown_grace: Duration::from_millis(300),
            shutdown_hard: Duration::from_secs(5),
            ..ServeConfig::default()
        },
    );
    let base = s.base.clone();
    let long = std::thread::spawn(move || {
        post(
            &agent(Some(Duration::from_secs(60))),
            &base,
            &toy_request(25.0),
            None,
        )
    });
    wait_until(Duration::from_secs(20), "the request to start", || {
        !s.service.running().is_empty()
    });
    let _ = s.stop.take().unwrap().send(());
    let (status, v, _, _) = long.join().unwrap();
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["status"], "cancelled");
    // The server returns by itself (a watchdog, generous against a loaded machine).
    let server = s.thread.take().unwrap();
    wait_until(Duration::from_secs(30), "the server to return", || {
        server.is_finished()
    });
    let r = server.join().unwrap();
    assert_eq!(r.unwrap(), serve::Stopped::Drained);
}

#[test]
fn the_binary_stops_on_sigterm() {
    let mut child = crate::common::bin()
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--no-models",
            "--shutdown-grace-s",
            "0.3",
            "--prepare",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    // `--prepare`: the Panda test instances are built before the address is printed.
    let prepared = lines.next().unwrap().unwrap();
    assert!(
        prepared.contains("Panda-Shelf test instances built (100)"),
        "{prepared}"
    );
    let first = lines.next().unwrap().unwrap();
    let base = first
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no address in `{first}`"))
        .to_string();
    let b2 = base.clone();
    let long = std::thread::spawn(move || {
        post(
            &agent(Some(Duration::from_secs(60))),
            &b2,
            &toy_request(25.0),
            None,
        )
    });
    let a = agent(Some(Duration::from_secs(60)));
    wait_until(Duration::from_secs(20), "the request to start", || {
        in_flight(&a, &base) == 1
    });
    // SAFETY: kill(2) with a child's pid and SIGTERM has no memory effects.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(rc, 0);
    let (status, v, _, _) = long.join().unwrap();
    assert_eq!(
        (status, v["status"].as_str()),
        (200, Some("cancelled")),
        "{v}"
    );
    let t0 = Instant::now();
    let exit = loop {
        if let Some(e) = child.try_wait().unwrap() {
            break e;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("the server did not stop after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(exit.success(), "{exit:?}");
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(rest.iter().any(|l| l.contains("SIGTERM")), "{rest:?}");
}

/// POST /v1/simulate: status and body.
fn post_simulate(a: &ureq::Agent, base: &str, body: &str) -> (u16, serde_json::Value) {
    let mut resp = a
        .post(format!("{base}/v1/simulate"))
        .content_type("application/json")
        .send(body)
        .expect("the server answers");
    let status = resp.status().as_u16();
    let text = resp.body_mut().read_to_string().unwrap();
    (
        status,
        serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text)),
    )
}

#[test]
fn simulate_replays_actions_from_a_start_and_stops_at_the_first_refused_edge() {
    use pachs::domain::pusht::{self, PushTDomain, PushTState};
    use pachs::domain::Domain;
    use serde_json::json;
    let s = start(2, ServeConfig::default());
    let a = agent(Some(Duration::from_secs(30)));
    // The pusher 3 cm left of the T's crossbar end, pushing +x: the block moves.
    let cfg = pusht::PushTConfig {
        start: PushTState {
            pusher: [-0.3, -0.0375],
            block: pusht::geometry::Pose2::new(-0.15, 0.0, 0.0),
        },
        ..pusht::PushTConfig::default()
    };
    let problem = json!({"domain": "pusht", "pusht": cfg});
    let actions: Vec<[f32; 2]> = vec![[1.0, 0.0]; 4];
    let (st, v) = post_simulate(
        &a,
        &s.base,
        &json!({"problem": problem, "actions": actions}).to_string(),
    );
    assert_eq!(st, 200, "{v}");
    // The same replay in process, edge by edge.
    let d = PushTDomain::new(cfg.clone()).unwrap();
    let mut state = d.start();
    let states: Vec<Vec<f64>> = serde_json::from_value(v["states"].clone()).unwrap();
    assert_eq!(states.len(), 5);
    for (i, a) in actions.iter().enumerate() {
        let t = d.evaluate(&state, a);
        assert!(t.valid);
        state = t.next;
        assert_eq!(states[i + 1], d.state_to_vec(&state), "state {}", i + 1);
    }
    assert!(
        states[4][2] > -0.15 + 0.005,
        "the block was pushed: {:?}",
        states[4]
    );
    assert_eq!(v["refused_at"], serde_json::Value::Null);
    assert_eq!(v["goal_at"], serde_json::Value::Null);
    assert_eq!(v["costs"].as_array().unwrap().len(), 4);
    // A start given as `start` overrides the problem's; an action into the wall is refused
    // and the replay stops there.
    let problem2 = json!({"domain": "pusht", "pusht": cfg, "start": [0.135, 0.3, -0.15, 0.0, 0.0]});
    let (st, v) = post_simulate(
        &a,
        &s.base,
        &json!({"problem": problem2, "actions": [[0.0, -1.0], [1.0, 0.0], [0.0, -1.0]]})
            .to_string(),
    );
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["refused_at"], json!(1), "{v}");
    assert_eq!(v["states"].as_array().unwrap().len(), 2);
    // From a goal state, goal_at is 0.
    let g = pusht::FIXED_GOAL;
    let problem3 = json!({"domain": "pusht", "pusht": cfg, "start": [0.1, 0.25, g.x, g.y, g.yaw]});
    let (st, v) = post_simulate(
        &a,
        &s.base,
        &json!({"problem": problem3, "actions": []}).to_string(),
    );
    assert_eq!((st, v["goal_at"].clone()), (200, json!(0)), "{v}");
    // Bad input: an action of the wrong length, a start in the block, unknown fields.
    for (body, kind) in [
        (
            json!({"problem": problem, "actions": [[1.0]]}),
            "bad_request",
        ),
        (
            json!({"problem": {"domain": "pusht", "pusht": cfg, "start": [-0.15, 0.0, -0.15, 0.0, 0.0]}, "actions": []}),
            "invalid_problem",
        ),
        (
            json!({"problem": problem, "actions": [], "extra": 1}),
            "bad_request",
        ),
    ] {
        let (st, v) = post_simulate(&a, &s.base, &body.to_string());
        assert_eq!(st, 400, "{body}: {v}");
        assert_eq!(v["error"]["kind"], kind, "{body}: {v}");
    }
}
