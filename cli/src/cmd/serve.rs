//! `pachs serve`: the HTTP service ([`pachs::serve`]) on one long-lived [`Planner`].

use clap::Args;
use pachs::planner::{Planner, PlannerConfig};
use pachs::policy::backend::BackendChoice;
use pachs::policy::dispatch::DispatcherConfig;
use pachs::serve::{self, ServeConfig, Service};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Flags of `pachs serve`.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Address to listen on (port 0: any free port; the chosen one is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: String,
    /// A model per domain, `DOMAIN=PATH` (repeatable; default: the shipped weights found).
    #[arg(long = "weights", value_name = "DOMAIN=PATH")]
    pub weights: Vec<String>,
    /// Load no models: every request uses the domain's hand-made proposer.
    #[arg(long)]
    pub no_models: bool,
    /// The networks' backend: cpu, fused, wgpu or auto (the fused kernel or Burn's wgpu on a
    /// hardware GPU, else the CPU; the choice and its reason in one line on stderr).
    #[arg(long, default_value = "auto")]
    pub backend: BackendChoice,
    /// Batch-invariant network answers: a request plans the same whatever else shares the
    /// dispatcher's batches (one-thread seeded requests repeat exactly under load).
    #[arg(long)]
    pub batch_invariant: bool,
    /// Most requests planning at once (more get 503 with Retry-After).
    #[arg(long, default_value_t = 16)]
    pub max_concurrent: usize,
    /// Longest wall-clock limit a request may ask for, seconds (and the limit of one that
    /// names none).
    #[arg(long, default_value_t = 60.0)]
    pub max_time_limit_s: f64,
    /// Largest request body, bytes.
    #[arg(long, default_value_t = ServeConfig::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Seconds running searches may go on after SIGTERM before they are cancelled.
    #[arg(long, default_value_t = 10.0)]
    pub shutdown_grace_s: f64,
    /// Seconds after the cancellation before the process exits anyway.
    #[arg(long, default_value_t = 5.0)]
    pub shutdown_hard_s: f64,
    /// Dispatcher: most observations in one network submission.
    #[arg(long, default_value_t = DispatcherConfig::default().max_batch)]
    pub max_batch: usize,
    /// Dispatcher: longest a request waits for company, microseconds.
    #[arg(long, default_value_t = DispatcherConfig::default().max_wait_us)]
    pub max_wait_us: u64,
    /// Runtime threads of the HTTP side (searches run on their own threads).
    #[arg(long, default_value_t = 2)]
    pub http_threads: usize,
    /// Build the Panda-Shelf test instances before listening (about 30 ms each, over the
    /// cores), so that no request's time limit pays for its instance's first use.
    #[arg(long)]
    pub prepare: bool,
}

fn seconds(v: f64, what: &str) -> Result<Duration, String> {
    if v.is_finite() && (0.0..=86_400.0).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!("{what} must be in 0..=86400 seconds, got {v}"))
    }
}

/// The planner configuration the flags describe.
pub fn planner_config(a: &ServeArgs) -> Result<PlannerConfig, String> {
    let mut cfg = PlannerConfig {
        backend: a.backend,
        dispatcher: DispatcherConfig {
            max_batch: a.max_batch,
            max_wait_us: a.max_wait_us,
        },
        max_concurrent: a.max_concurrent,
        max_time_limit: seconds(a.max_time_limit_s, "--max-time-limit-s")?,
        batch_invariant: a.batch_invariant,
        ..PlannerConfig::default()
    };
    if a.no_models {
        if !a.weights.is_empty() {
            return Err("--no-models and --weights exclude each other".into());
        }
        cfg.weights = BTreeMap::new();
    } else if !a.weights.is_empty() {
        let mut w = BTreeMap::new();
        for s in &a.weights {
            let (d, p) = s
                .split_once('=')
                .ok_or_else(|| format!("--weights takes DOMAIN=PATH, got `{s}`"))?;
            if w.insert(d.to_string(), PathBuf::from(p)).is_some() {
                return Err(format!("--weights names `{d}` twice"));
            }
        }
        cfg.weights = w;
    }
    Ok(cfg)
}

/// Runs `pachs serve` until SIGTERM or Ctrl-C.
pub fn run(a: ServeArgs) -> Result<(), String> {
    let cfg = planner_config(&a)?;
    let serve_cfg = ServeConfig {
        max_body_bytes: a.max_body_bytes,
        shutdown_grace: seconds(a.shutdown_grace_s, "--shutdown-grace-s")?,
        shutdown_hard: seconds(a.shutdown_hard_s, "--shutdown-hard-s")?,
        ..ServeConfig::default()
    };
    if a.http_threads == 0 || a.http_threads > 256 {
        return Err("--http-threads must be in 1..=256".into());
    }
    let planner = Arc::new(Planner::new(cfg).map_err(|e| e.to_string())?);
    if a.prepare {
        let t = std::time::Instant::now();
        let n = planner.prepare("panda-shelf").map_err(|e| e.to_string())?;
        eprintln!(
            "pachs serve: Panda-Shelf test instances built ({n}) in {:.1} s",
            t.elapsed().as_secs_f64()
        );
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(a.http_threads)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let result = rt.block_on(async move {
        // The handlers first, so a SIGTERM right after the address is printed shuts down
        // gracefully instead of killing the process.
        let signal = shutdown_signal()?;
        let listener = tokio::net::TcpListener::bind(&a.addr)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", a.addr))?;
        let local = listener.local_addr().map_err(|e| e.to_string())?;
        let models = planner.model_domains();
        eprintln!(
            "pachs serve: listening on http://{local} (models: {}; at most {} requests planning)",
            if models.is_empty() {
                "none, hand-made proposers".to_string()
            } else {
                models.join(", ")
            },
            planner.config().max_concurrent
        );
        let service = Service::new(planner, serve_cfg);
        match serve::serve(listener, service, signal)
            .await
            .map_err(|e| format!("server: {e}"))?
        {
            serve::Stopped::Drained => eprintln!("pachs serve: stopped"),
            serve::Stopped::Abandoned(n) => {
                eprintln!("pachs serve: stopped with {n} searches still running (abandoned)")
            }
        }
        Ok(())
    });
    // `serve` already waited out the hard bound: searches that ignored their cancellation
    // must not keep the process alive any longer.
    rt.shutdown_background();
    result
}

/// Installs the SIGTERM and Ctrl-C (SIGINT) handlers now (inside a tokio runtime) and returns a
/// future that resolves on the first of them.
pub fn shutdown_signal() -> Result<impl std::future::Future<Output = ()> + Send + 'static, String> {
    #[cfg(unix)]
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| format!("cannot install the SIGTERM handler: {e}"))?;
    #[cfg(unix)]
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        .map_err(|e| format!("cannot install the SIGINT handler: {e}"))?;
    Ok(async move {
        #[cfg(unix)]
        tokio::select! {
            _ = int.recv() => eprintln!("pachs serve: interrupt, shutting down"),
            _ = term.recv() => eprintln!("pachs serve: SIGTERM, shutting down"),
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            eprintln!("pachs serve: interrupt, shutting down");
        }
    })
}
