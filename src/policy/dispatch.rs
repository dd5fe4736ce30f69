//! The batching dispatcher: one thread owns the proposer (Burn modules are `Send`, not `Sync`,
//! and Burn keeps per-thread device streams), search workers send it requests over crossbeam
//! channels, it gathers them into one batched call and answers each.
//!
//! Gathering: after the first request arrives, the dispatcher takes every request already
//! queued, and keeps waiting (up to `max_wait`) only while the batch is smaller than the recent
//! batch sizes suggest will come (an exponential average): under light load a lone request is
//! answered at once, under heavy load batches fill up to `max_batch`. Requests are grouped by
//! `(k, include_mean)`; each group is one proposer call (one GPU submission and one readback).
//!
//! Failure: a proposer error is returned to every request of that batch; a proposer panic is
//! caught, answered as [`PolicyError::Unavailable`], and from then on every request is refused
//! at once. When the [`Dispatcher`] is dropped, its channel closes and the thread ends (joined in
//! `drop`). A worker whose dispatcher is gone gets an error, never a hang.
//!
//! burn-rl's `AsyncPolicy` (an autobatching inference thread) serves a
//! `Policy` that maps an observation to one action; a PACHS expansion needs K samples plus Q
//! for each, per-observation seeds, grouping by K and batch statistics, and the dispatcher must
//! serve any `Proposer` (hand-made ones too), so this is our own. Its source was not compiled
//! here (the `rl` feature was not enabled).

use crate::policy::{PolicyError, Proposals, ProposeRequest, Proposer, ProposerHandle};
use crossbeam_channel::{bounded, unbounded, Receiver, RecvTimeoutError, Sender};
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Parameters of the dispatcher.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DispatcherConfig {
    /// Most observations in one batched call.
    pub max_batch: usize,
    /// Longest a request waits for company, microseconds.
    pub max_wait_us: u64,
}

impl Default for DispatcherConfig {
    fn default() -> Self {
        DispatcherConfig {
            max_batch: 256,
            max_wait_us: 2000,
        }
    }
}

/// What the dispatcher did (the policy layer's [`BatchStats`](crate::policy::BatchStats)).
pub type DispatchStats = crate::policy::BatchStats;

type ProposeReply = Result<Proposals, PolicyError>;

enum Msg {
    Propose {
        obs: Vec<f32>,
        batch: usize,
        k: usize,
        include_mean: bool,
        seeds: Vec<u64>,
        reply: Sender<ProposeReply>,
        arrived: Instant,
        /// Set when the caller gave up on the answer (a dropped ticket): not computed then.
        abandoned: Arc<std::sync::atomic::AtomicBool>,
    },
    QValues {
        obs: Vec<f32>,
        batch: usize,
        actions: Vec<f32>,
        n: usize,
        reply: Sender<Result<Vec<f32>, PolicyError>>,
    },
}

/// The dispatcher and its handle in one: `Sync`, so every search worker can share it.
pub struct Dispatcher {
    tx: Option<Sender<Msg>>,
    broken: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<Mutex<DispatchStats>>,
    name: String,
    obs_dim: usize,
    act_dim: usize,
}

impl Dispatcher {
    /// Starts the dispatcher thread; `make` builds the proposer on that thread (so a GPU
    /// context is created where it is used). Returns the proposer's construction error, if any.
    pub fn spawn<P, F>(config: DispatcherConfig, make: F) -> Result<Dispatcher, PolicyError>
    where
        P: Proposer + 'static,
        F: FnOnce() -> Result<P, PolicyError> + Send + 'static,
    {
        if config.max_batch == 0 {
            return Err(PolicyError::Shape("max_batch must be at least 1".into()));
        }
        let (tx, rx) = unbounded::<Msg>();
        let (ready_tx, ready_rx) = bounded::<Result<(String, usize, usize), PolicyError>>(1);
        let stats = Arc::new(Mutex::new(DispatchStats::default()));
        let st = stats.clone();
        let broken = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let broken_flag = broken.clone();
        let thread = std::thread::Builder::new()
            .name("pachs-dispatch".into())
            .spawn(move || {
                let proposer = match catch_unwind(AssertUnwindSafe(make)) {
                    Ok(Ok(p)) => p,
                    Ok(Err(e)) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                    Err(_) => {
                        let _ = ready_tx.send(Err(PolicyError::Unavailable(
                            "the proposer panicked while being built".into(),
                        )));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok((
                    proposer.name().to_string(),
                    proposer.observation_dim(),
                    proposer.action_dim(),
                )));
                run(proposer, config, rx, st, &broken_flag);
            })
            .map_err(|e| {
                PolicyError::Unavailable(format!("cannot start the dispatcher thread: {e}"))
            })?;
        let (name, obs_dim, act_dim) = match ready_rx.recv() {
            Ok(Ok(v)) => v,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                return Err(PolicyError::Unavailable(
                    "the dispatcher thread died while starting".into(),
                ))
            }
        };
        Ok(Dispatcher {
            tx: Some(tx),
            broken,
            thread: Some(thread),
            stats,
            name,
            obs_dim,
            act_dim,
        })
    }

    /// Whether the proposer panicked: the dispatcher then refuses every request (a service
    /// reports itself degraded).
    pub fn is_broken(&self) -> bool {
        self.broken.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// A snapshot of the statistics.
    pub fn stats(&self) -> DispatchStats {
        self.stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Resets the statistics (between searches).
    pub fn reset_stats(&self) {
        *self.stats.lock().unwrap_or_else(PoisonError::into_inner) = DispatchStats::default();
    }

    fn send(&self, msg: Msg) -> Result<(), PolicyError> {
        self.tx
            .as_ref()
            .ok_or_else(|| PolicyError::Unavailable("dispatcher stopped".into()))?
            .send(msg)
            .map_err(|_| PolicyError::Unavailable("the dispatcher thread is gone".into()))
    }
}

impl Drop for Dispatcher {
    fn drop(&mut self) {
        self.tx.take(); // closes the channel: the thread's loop ends
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl ProposerHandle for Dispatcher {
    fn batch_stats(&self) -> Option<crate::policy::BatchStats> {
        Some(self.stats())
    }
    fn name(&self) -> String {
        format!("{} (dispatched)", self.name)
    }
    fn observation_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.act_dim
    }
    fn propose(&self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        self.submit(req)
            .take(true)
            .expect("a blocking take always answers")
    }
    fn submit(&self, req: &ProposeRequest<'_>) -> crate::policy::Ticket {
        use crate::policy::Ticket;
        if req.k == 0
            || req.observations.len() != req.batch * self.obs_dim
            || req.seeds.len() != req.batch
        {
            return Ticket::ready(Err(PolicyError::Shape(format!(
                "request of {} observation values, batch {}, k {}, {} seeds for observations of {}",
                req.observations.len(),
                req.batch,
                req.k,
                req.seeds.len(),
                self.obs_dim
            ))));
        }
        let (reply, answer) = bounded(1);
        let abandoned = Arc::new(std::sync::atomic::AtomicBool::new(false));
        match self.send(Msg::Propose {
            obs: req.observations.to_vec(),
            batch: req.batch,
            k: req.k,
            include_mean: req.include_mean,
            seeds: req.seeds.to_vec(),
            reply,
            arrived: Instant::now(),
            abandoned: abandoned.clone(),
        }) {
            Ok(()) => Ticket::waiting(answer, req.batch, req.k, self.act_dim, abandoned),
            Err(e) => Ticket::ready(Err(e)),
        }
    }
    fn q_values(
        &self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        if observations.len() != batch * self.obs_dim || actions.len() != batch * n * self.act_dim {
            return Err(PolicyError::Shape(
                "q_values: buffers do not match batch and n".into(),
            ));
        }
        let (reply, answer) = bounded(1);
        self.send(Msg::QValues {
            obs: observations.to_vec(),
            batch,
            actions: actions.to_vec(),
            n,
            reply,
        })?;
        answer
            .recv()
            .map_err(|_| PolicyError::Unavailable("the dispatcher dropped the request".into()))?
    }
}

struct Pending {
    obs: Vec<f32>,
    batch: usize,
    k: usize,
    include_mean: bool,
    seeds: Vec<u64>,
    reply: Sender<ProposeReply>,
    arrived: Instant,
    abandoned: Arc<std::sync::atomic::AtomicBool>,
}

/// The dispatcher thread's proposer and what it knows of it.
struct Served<'a, P> {
    proposer: P,
    obs_dim: usize,
    act_dim: usize,
    /// Why every request is refused, once the proposer has panicked.
    broken: Option<String>,
    /// Raised with `broken`, for [`Dispatcher::is_broken`].
    broken_flag: &'a std::sync::atomic::AtomicBool,
}

/// The dispatcher thread's loop: gathers a batch, makes one proposer call per group of it,
/// answers each request and records the statistics; ends when every sender is gone.
fn run<P: Proposer>(
    proposer: P,
    cfg: DispatcherConfig,
    rx: Receiver<Msg>,
    stats: Arc<Mutex<DispatchStats>>,
    broken_flag: &std::sync::atomic::AtomicBool,
) {
    let obs_dim = proposer.observation_dim();
    let act_dim = proposer.action_dim();
    let mut served = Served {
        proposer,
        obs_dim,
        act_dim,
        broken: None,
        broken_flag,
    };
    let max_wait = Duration::from_micros(cfg.max_wait_us);
    let mut expected = 1.0f64; // running estimate of how many requests come together
    loop {
        let Some(first) = crate::policy::spin_then_recv(&rx) else {
            return; // every sender is gone: shut down
        };
        let pending = served.collect(first, &rx, cfg.max_batch, max_wait, expected);
        if pending.is_empty() {
            continue;
        }
        expected = 0.8 * expected + 0.2 * pending.len() as f64;
        // One proposer call per (k, include_mean) group.
        let mut groups: BTreeMap<(usize, bool), Vec<Pending>> = BTreeMap::new();
        for p in pending {
            groups.entry((p.k, p.include_mean)).or_default().push(p);
        }
        for ((k, include_mean), group) in groups {
            let (result, total, spent) = served.propose_group(&group, k, include_mean);
            deliver(&stats, group, &result, total, spent, k, act_dim);
        }
    }
}

impl<P: Proposer> Served<'_, P> {
    /// Gathers a batch from `first` on: every request already queued, then more (up to
    /// `max_wait` after the first) while fewer have come than the recent batches' size
    /// (`expected`) and fewer than `max_batch` observations. Q-value requests are answered as
    /// they come; proposal requests whose caller has given up are dropped.
    fn collect(
        &mut self,
        first: Msg,
        rx: &Receiver<Msg>,
        max_batch: usize,
        max_wait: Duration,
        expected: f64,
    ) -> Vec<Pending> {
        let mut pending: Vec<Pending> = Vec::new();
        let mut observations = 0usize;
        self.handle(first, &mut pending, &mut observations);
        let start = Instant::now();
        while observations < max_batch {
            match rx.try_recv() {
                Ok(m) => {
                    self.handle(m, &mut pending, &mut observations);
                    continue;
                }
                Err(_) => {
                    // Nothing queued: wait only if the load says more is coming.
                    if (pending.len() as f64) + 0.5 >= expected || start.elapsed() >= max_wait {
                        break;
                    }
                    match rx.recv_timeout(max_wait.saturating_sub(start.elapsed())) {
                        Ok(m) => self.handle(m, &mut pending, &mut observations),
                        Err(RecvTimeoutError::Timeout) => break,
                        Err(RecvTimeoutError::Disconnected) => break,
                    }
                }
            }
        }
        // Requests whose caller has given up (a finished search's expansions in flight) are
        // dropped unanswered rather than computed.
        pending.retain(|p| !p.abandoned.load(std::sync::atomic::Ordering::Relaxed));
        pending
    }

    /// Takes one message: a proposal request joins `pending` (its observations counted), a
    /// Q-value request is answered at once (refused once the proposer is broken; a panic
    /// answered as unavailable).
    fn handle(&mut self, m: Msg, pending: &mut Vec<Pending>, observations: &mut usize) {
        match m {
            Msg::Propose {
                obs,
                batch,
                k,
                include_mean,
                seeds,
                reply,
                arrived,
                abandoned,
            } => {
                *observations += batch;
                pending.push(Pending {
                    obs,
                    batch,
                    k,
                    include_mean,
                    seeds,
                    reply,
                    arrived,
                    abandoned,
                });
            }
            Msg::QValues {
                obs,
                batch,
                actions,
                n,
                reply,
            } => {
                let r = match &self.broken {
                    Some(b) => Err(PolicyError::Unavailable(b.clone())),
                    None => catch_unwind(AssertUnwindSafe(|| {
                        self.proposer.q_values(&obs, batch, &actions, n)
                    }))
                    .unwrap_or_else(|_| {
                        Err(PolicyError::Unavailable("the proposer panicked".into()))
                    }),
                };
                let _ = reply.send(r);
            }
        }
    }

    /// One proposer call on the requests of `group` (all of `k` samples and the same
    /// `include_mean`), their observations and seeds concatenated; returns the result (its
    /// shape checked), the group's observations and the seconds the call took. A panic breaks
    /// the dispatcher for good.
    fn propose_group(
        &mut self,
        group: &[Pending],
        k: usize,
        include_mean: bool,
    ) -> (ProposeReply, usize, f64) {
        let total: usize = group.iter().map(|p| p.batch).sum();
        let mut obs = Vec::with_capacity(total * self.obs_dim);
        let mut seeds = Vec::with_capacity(total);
        for p in group {
            obs.extend_from_slice(&p.obs);
            seeds.extend_from_slice(&p.seeds);
        }
        let act_dim = self.act_dim;
        let t0 = Instant::now();
        let result = match &self.broken {
            Some(b) => Err(PolicyError::Unavailable(b.clone())),
            None => match catch_unwind(AssertUnwindSafe(|| {
                self.proposer.propose(&ProposeRequest {
                    observations: &obs,
                    batch: total,
                    k,
                    include_mean,
                    seeds: &seeds,
                })
            })) {
                Ok(r) => r.and_then(|p| p.check_shape(total, k, act_dim).map(|_| p)),
                Err(_) => {
                    self.broken = Some(
                        "the proposer panicked; the dispatcher refuses further requests".into(),
                    );
                    self.broken_flag
                        .store(true, std::sync::atomic::Ordering::SeqCst);
                    Err(PolicyError::Unavailable("the proposer panicked".into()))
                }
            },
        };
        let spent = t0.elapsed().as_secs_f64();
        (result, total, spent)
    }
}

/// Answers each request of `group` with its slice of `result` (or the error), and records the
/// call in `stats` (one submission, its requests, `total` observations, `spent` seconds, each
/// request's queueing latency) under one lock held while answering.
fn deliver(
    stats: &Mutex<DispatchStats>,
    group: Vec<Pending>,
    result: &ProposeReply,
    total: usize,
    spent: f64,
    k: usize,
    act_dim: usize,
) {
    let now = Instant::now();
    let mut st = stats.lock().unwrap_or_else(PoisonError::into_inner);
    st.submissions += 1;
    st.requests += group.len() as u64;
    st.observations += total as u64;
    *st.batch_histogram.entry(group.len()).or_insert(0) += 1;
    st.proposer_time_s += spent;
    let mut offset = 0;
    for p in group {
        let lat = now.duration_since(p.arrived).as_secs_f64();
        st.queue_latency_s += lat;
        st.max_queue_latency_s = st.max_queue_latency_s.max(lat);
        let answer = match result {
            Ok(all) => {
                let (a0, a1) = (offset * k * act_dim, (offset + p.batch) * k * act_dim);
                let (q0, q1) = (offset * k, (offset + p.batch) * k);
                Ok(Proposals {
                    batch: p.batch,
                    k,
                    action_dim: act_dim,
                    actions: all.actions[a0..a1].to_vec(),
                    q: all.q[q0..q1].to_vec(),
                })
            }
            Err(e) => Err(e.clone()),
        };
        offset += p.batch;
        let _ = p.reply.send(answer);
    }
}
