//! The proposer side: where actions and heuristics come from.
//!
//! A [`Proposer`] turns a batch of observations into `K` actions per observation plus a
//! cost-to-go estimate `Q(s, a)` for each (lower is better: a critic trained on negated costs,
//! already converted to a cost by the model card's sign convention). It also scores given
//! actions ([`Proposer::q_values`]), which beam search and model inspection use.
//!
//! Proposers are `Send` but need not be `Sync` (Burn modules are not). The search reaches one
//! through a [`ProposerHandle`], which is `Sync`: [`Locked`] is the simplest handle (a mutex
//! around the proposer); the batching dispatcher is the fast one.
//!
//! Sampling is seeded per observation ([`ProposeRequest::seeds`]), so the proposals for a state
//! do not depend on which thread asked or how requests were batched.

pub mod backend;
pub mod dispatch;
pub mod ensemble;
#[cfg(feature = "wgpu")]
pub mod fused;
pub mod network;
pub mod sac;
pub mod weights;

use std::collections::BTreeMap;
use std::sync::Mutex;

/// Why a proposer could not answer.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PolicyError {
    /// The request or the answer has the wrong shape.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// The backend failed (device lost, out of memory, ...).
    #[error("backend error: {0}")]
    Backend(String),
    /// The proposer panicked or its thread is gone.
    #[error("proposer unavailable: {0}")]
    Unavailable(String),
    /// A proposer option out of its range.
    #[error("invalid proposer option: {0}")]
    InvalidOption(String),
}

/// A batch request: `batch` observations of `obs_dim` values each, row-major.
#[derive(Clone, Debug)]
pub struct ProposeRequest<'a> {
    /// Observations, `batch * obs_dim` values.
    pub observations: &'a [f32],
    /// Number of observations.
    pub batch: usize,
    /// Actions wanted per observation (at least 1).
    pub k: usize,
    /// Whether the first of the `k` actions is the policy's mean (greedy) action.
    pub include_mean: bool,
    /// One sampling seed per observation (`batch` values).
    pub seeds: &'a [u64],
}

/// The answer to a [`ProposeRequest`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Proposals {
    /// Number of observations answered.
    pub batch: usize,
    /// Actions per observation.
    pub k: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Actions, `[batch][k][action_dim]` row-major.
    pub actions: Vec<f32>,
    /// Cost-to-go estimates `Q(s, a)`, `[batch][k]` row-major.
    pub q: Vec<f32>,
}

impl Proposals {
    /// The `j`-th action for observation `i`.
    pub fn action(&self, i: usize, j: usize) -> &[f32] {
        let start = (i * self.k + j) * self.action_dim;
        &self.actions[start..start + self.action_dim]
    }

    /// The cost-to-go of the `j`-th action for observation `i`.
    pub fn q(&self, i: usize, j: usize) -> f32 {
        self.q[i * self.k + j]
    }

    /// Checks that the buffers match the declared shape.
    pub fn check_shape(
        &self,
        batch: usize,
        k: usize,
        action_dim: usize,
    ) -> Result<(), PolicyError> {
        if self.batch != batch || self.k != k || self.action_dim != action_dim {
            return Err(PolicyError::Shape(format!(
                "asked for batch {batch} x k {k} x action {action_dim}, got {} x {} x {}",
                self.batch, self.k, self.action_dim
            )));
        }
        if self.actions.len() != batch * k * action_dim || self.q.len() != batch * k {
            return Err(PolicyError::Shape(format!(
                "buffers hold {} actions values and {} Q values, expected {} and {}",
                self.actions.len(),
                self.q.len(),
                batch * k * action_dim,
                batch * k
            )));
        }
        Ok(())
    }
}

fn check_request(req: &ProposeRequest<'_>, obs_dim: usize) -> Result<(), PolicyError> {
    if req.k == 0 {
        return Err(PolicyError::Shape("k must be at least 1".into()));
    }
    if req.observations.len() != req.batch * obs_dim {
        return Err(PolicyError::Shape(format!(
            "{} observation values for batch {} of dimension {obs_dim}",
            req.observations.len(),
            req.batch
        )));
    }
    if req.seeds.len() != req.batch {
        return Err(PolicyError::Shape(format!(
            "{} seeds for batch {}",
            req.seeds.len(),
            req.batch
        )));
    }
    Ok(())
}

/// Actions and cost-to-go estimates from observations. See the module docs.
pub trait Proposer: Send {
    /// A short name for reports.
    fn name(&self) -> &str;
    /// Observation length this proposer expects.
    fn observation_dim(&self) -> usize;
    /// Dimension of the actions it produces.
    fn action_dim(&self) -> usize;
    /// `K` actions and their `Q` per observation.
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError>;
    /// `Q(s, a)` for given actions: `n` actions per observation, `actions` is
    /// `[batch][n][action_dim]`; the answer is `[batch][n]`.
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError>;
}

/// What a batching proposer (the dispatcher) did: submissions, the batch-size histogram and
/// queue latency.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BatchStats {
    /// Batched proposer calls.
    pub submissions: u64,
    /// Requests answered.
    pub requests: u64,
    /// Observations answered.
    pub observations: u64,
    /// Histogram: requests per submission -> count.
    pub batch_histogram: BTreeMap<usize, u64>,
    /// Summed time from a request's arrival to its answer, seconds.
    pub queue_latency_s: f64,
    /// Longest such time, seconds.
    pub max_queue_latency_s: f64,
    /// Time inside the proposer, seconds.
    pub proposer_time_s: f64,
}

impl BatchStats {
    /// What happened between `earlier` (a snapshot of the same counters) and `self`. The
    /// longest queue latency cannot be differenced and is the later snapshot's.
    pub fn since(&self, earlier: &BatchStats) -> BatchStats {
        let mut hist = self.batch_histogram.clone();
        for (k, v) in &earlier.batch_histogram {
            if let Some(c) = hist.get_mut(k) {
                *c = c.saturating_sub(*v);
            }
        }
        hist.retain(|_, v| *v > 0);
        BatchStats {
            submissions: self.submissions.saturating_sub(earlier.submissions),
            requests: self.requests.saturating_sub(earlier.requests),
            observations: self.observations.saturating_sub(earlier.observations),
            batch_histogram: hist,
            queue_latency_s: (self.queue_latency_s - earlier.queue_latency_s).max(0.0),
            max_queue_latency_s: self.max_queue_latency_s,
            proposer_time_s: (self.proposer_time_s - earlier.proposer_time_s).max(0.0),
        }
    }

    /// Mean requests per submission.
    pub fn mean_batch(&self) -> f64 {
        if self.submissions == 0 {
            0.0
        } else {
            self.requests as f64 / self.submissions as f64
        }
    }
}

/// A proposal request on its way ([`ProposerHandle::submit`]): answered already, or by a
/// batching dispatcher later. Dropping it abandons the answer.
pub struct Ticket {
    inner: TicketInner,
}

enum TicketInner {
    Ready(Option<Result<Proposals, PolicyError>>),
    Waiting {
        rx: crossbeam_channel::Receiver<Result<Proposals, PolicyError>>,
        batch: usize,
        k: usize,
        action_dim: usize,
        abandoned: std::sync::Arc<std::sync::atomic::AtomicBool>,
    },
}

impl Drop for Ticket {
    fn drop(&mut self) {
        // Tell the dispatcher not to compute an answer nobody will take.
        if let TicketInner::Waiting { abandoned, .. } = &self.inner {
            abandoned.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

impl Ticket {
    /// An answer that is already there.
    pub fn ready(answer: Result<Proposals, PolicyError>) -> Ticket {
        Ticket {
            inner: TicketInner::Ready(Some(answer)),
        }
    }

    /// An answer that arrives on `rx`, checked against the request's shape when taken; the
    /// ticket sets `abandoned` when it is dropped unanswered.
    pub fn waiting(
        rx: crossbeam_channel::Receiver<Result<Proposals, PolicyError>>,
        batch: usize,
        k: usize,
        action_dim: usize,
        abandoned: std::sync::Arc<std::sync::atomic::AtomicBool>,
    ) -> Ticket {
        Ticket {
            inner: TicketInner::Waiting {
                rx,
                batch,
                k,
                action_dim,
                abandoned,
            },
        }
    }

    /// The answer if it has arrived (each answer is handed out once), without waiting; with
    /// `block`, waits for it.
    pub fn take(&mut self, block: bool) -> Option<Result<Proposals, PolicyError>> {
        self.take_within(if block {
            None
        } else {
            Some(std::time::Duration::ZERO)
        })
    }

    /// The answer if it arrives within `wait` (`None`: however long it takes).
    pub fn take_within(
        &mut self,
        wait: Option<std::time::Duration>,
    ) -> Option<Result<Proposals, PolicyError>> {
        match &mut self.inner {
            TicketInner::Ready(r) => r.take(),
            TicketInner::Waiting {
                rx,
                batch,
                k,
                action_dim,
                ..
            } => {
                let got = match wait {
                    None => spin_then_recv(rx).ok_or(()),
                    Some(w) if w.is_zero() => match rx.try_recv() {
                        Ok(v) => Ok(v),
                        Err(crossbeam_channel::TryRecvError::Empty) => return None,
                        Err(crossbeam_channel::TryRecvError::Disconnected) => Err(()),
                    },
                    Some(w) => match rx.recv_timeout(w) {
                        Ok(v) => Ok(v),
                        Err(crossbeam_channel::RecvTimeoutError::Timeout) => return None,
                        Err(crossbeam_channel::RecvTimeoutError::Disconnected) => Err(()),
                    },
                };
                let (b, k, a) = (*batch, *k, *action_dim);
                self.inner = TicketInner::Ready(None);
                Some(match got {
                    Ok(r) => r.and_then(|p| p.check_shape(b, k, a).map(|_| p)),
                    Err(()) => Err(PolicyError::Unavailable(
                        "the dispatcher dropped the request".into(),
                    )),
                })
            }
        }
    }
}

/// How long a waiting thread polls a channel (yielding between polls) before it parks: an
/// answer that comes within this time is picked up without a futex wake-up (5-50 us each on
/// these machines), which is most of a lone request's round trip through the dispatcher.
pub const SPIN_BEFORE_PARK: std::time::Duration = std::time::Duration::from_micros(50);

/// Receives from `rx`, polling for up to [`SPIN_BEFORE_PARK`] before blocking; `None` when
/// every sender is gone.
pub fn spin_then_recv<T>(rx: &crossbeam_channel::Receiver<T>) -> Option<T> {
    let t0 = std::time::Instant::now();
    loop {
        match rx.try_recv() {
            Ok(v) => return Some(v),
            Err(crossbeam_channel::TryRecvError::Disconnected) => return None,
            Err(crossbeam_channel::TryRecvError::Empty) => {}
        }
        if t0.elapsed() >= SPIN_BEFORE_PARK {
            return rx.recv().ok();
        }
        std::thread::yield_now();
    }
}

/// A shareable way to reach a proposer from many search threads.
pub trait ProposerHandle: Send + Sync {
    /// Cumulative batching statistics, for handles that batch requests (the dispatcher); the
    /// searches record the difference over their run in `Stats::batching`.
    fn batch_stats(&self) -> Option<BatchStats> {
        None
    }
    /// A short name for reports.
    fn name(&self) -> String;
    /// Observation length the proposer expects.
    fn observation_dim(&self) -> usize;
    /// Dimension of the actions it produces.
    fn action_dim(&self) -> usize;
    /// See [`Proposer::propose`]. The answer's shape is checked.
    fn propose(&self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError>;
    /// Starts `req` and returns at once when the handle can answer later (the dispatcher: the
    /// request joins the next batch while the caller goes on); by default it answers now.
    fn submit(&self, req: &ProposeRequest<'_>) -> Ticket {
        Ticket::ready(self.propose(req))
    }
    /// See [`Proposer::q_values`]. The answer's length is checked.
    fn q_values(
        &self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError>;
}

/// A proposer that answers like `inner` after a fixed delay per call, whatever the batch size:
/// a stand-in for a GPU round trip (submission, kernels, readback) when measuring how well a
/// search keeps a batching dispatcher busy. The delay is slept, so it costs no CPU.
pub struct Latency<P: Proposer> {
    /// The proposer that computes the answers.
    pub inner: P,
    /// The delay added to every call.
    pub delay: std::time::Duration,
}

impl<P: Proposer> Proposer for Latency<P> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        self.inner.propose(req)
    }
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        self.inner.q_values(observations, batch, actions, n)
    }
}

/// The simplest [`ProposerHandle`]: a mutex around one proposer. Every call is serialised;
/// fine for cheap hand-made proposers, while networks go through the batching dispatcher.
pub struct Locked<P: Proposer> {
    inner: Mutex<P>,
    name: String,
    obs_dim: usize,
    act_dim: usize,
}

impl<P: Proposer> Locked<P> {
    /// Wraps `proposer`.
    pub fn new(proposer: P) -> Self {
        let name = proposer.name().to_string();
        let obs_dim = proposer.observation_dim();
        let act_dim = proposer.action_dim();
        Locked {
            inner: Mutex::new(proposer),
            name,
            obs_dim,
            act_dim,
        }
    }

    /// Unwraps the proposer.
    pub fn into_inner(self) -> P {
        self.inner.into_inner().unwrap_or_else(|p| p.into_inner())
    }

    fn with<R>(&self, f: impl FnOnce(&mut P) -> Result<R, PolicyError>) -> Result<R, PolicyError> {
        // A panic inside a proposer poisons the mutex; the proposer's own state is then
        // suspect, so refuse further calls instead of continuing with it.
        let mut guard = self
            .inner
            .lock()
            .map_err(|_| PolicyError::Unavailable("an earlier call panicked".into()))?;
        f(&mut guard)
    }
}

impl<P: Proposer> ProposerHandle for Locked<P> {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn observation_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.act_dim
    }
    fn propose(&self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        check_request(req, self.obs_dim)?;
        let out = self.with(|p| p.propose(req))?;
        out.check_shape(req.batch, req.k, self.act_dim)?;
        Ok(out)
    }
    fn q_values(
        &self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        if observations.len() != batch * self.obs_dim || actions.len() != batch * n * self.act_dim {
            return Err(PolicyError::Shape(format!(
                "q_values: {} observation values and {} action values for batch {batch}, n {n}",
                observations.len(),
                actions.len()
            )));
        }
        let q = self.with(|p| p.q_values(observations, batch, actions, n))?;
        if q.len() != batch * n {
            return Err(PolicyError::Shape(format!(
                "q_values returned {} values, expected {}",
                q.len(),
                batch * n
            )));
        }
        Ok(q)
    }
}
