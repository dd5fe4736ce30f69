//! Helpers shared by the integration tests: a watchdog, scratch folders, and misbehaving domains
//! and proposers.
#![allow(dead_code)]

use pachs::domain::toy::{ToyConfig, ToyDomain, ToyProposer};
use pachs::domain::{
    ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition,
};
use pachs::policy::{Locked, PolicyError, Proposals, ProposeRequest, Proposer};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// A fresh folder under the system temp dir (`{prefix}-{pid}-{name}`), removed with everything
/// in it when dropped, a failing test included. Derefs to its path.
pub struct Scratch(PathBuf);

impl Scratch {
    /// Empties (or creates) the folder.
    pub fn new(prefix: &str, name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
}

impl std::ops::Deref for Scratch {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `f` on its own thread and fails the test if it does not finish within `limit`
/// (a hang becomes a failure instead of a stuck CI job).
pub fn watchdog<T: Send + 'static>(limit: Duration, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    });
    match rx.recv_timeout(limit) {
        Ok(Ok(v)) => v,
        Ok(Err(p)) => std::panic::resume_unwind(p),
        Err(_) => panic!("watchdog: the search did not finish within {limit:?} (deadlock or hang)"),
    }
}

pub fn toy(cfg: ToyConfig) -> (ToyDomain, Locked<ToyProposer>) {
    let d = ToyDomain::new(cfg).expect("valid toy config");
    let p = Locked::new(ToyProposer::for_domain(&d));
    (d, p)
}

/// Wraps the toy proposer and corrupts some of its answers.
pub struct NanProposer {
    pub inner: ToyProposer,
    /// Every `every`-th proposal gets a NaN Q; every `every`-th + 1 a NaN action coordinate.
    pub every: usize,
    /// Corrupt everything.
    pub all: bool,
}

impl Proposer for NanProposer {
    fn name(&self) -> &str {
        "nan"
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        let mut p = self.inner.propose(req)?;
        for i in 0..p.q.len() {
            if self.all || i % self.every == 0 {
                p.q[i] = f32::NAN;
            } else if i % self.every == 1 {
                p.actions[i * 2] = f32::NAN;
            } else if i % self.every == 2 {
                p.q[i] = f32::INFINITY;
            }
        }
        Ok(p)
    }
    fn q_values(
        &mut self,
        o: &[f32],
        b: usize,
        a: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        self.inner.q_values(o, b, a, n)
    }
}

/// A proposer that answers with the wrong number of actions.
pub struct ShortProposer;

impl Proposer for ShortProposer {
    fn name(&self) -> &str {
        "short"
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: 2,
            actions: vec![0.5; 2],
            q: vec![1.0],
        })
    }
    fn q_values(
        &mut self,
        _: &[f32],
        b: usize,
        _: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        Ok(vec![0.0; b * n])
    }
}

/// A proposer that answers like `inner` until its `fail_at`-th call, then errors on every call
/// (a lost device).
pub struct FailingProposer {
    pub inner: ToyProposer,
    pub calls: usize,
    pub fail_at: usize,
}

impl Proposer for FailingProposer {
    fn name(&self) -> &str {
        "failing"
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        self.calls += 1;
        if self.calls >= self.fail_at {
            return Err(PolicyError::Backend("device lost".into()));
        }
        self.inner.propose(req)
    }
    fn q_values(
        &mut self,
        o: &[f32],
        b: usize,
        a: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        self.inner.q_values(o, b, a, n)
    }
}

/// A proposer that panics on its `n`-th call.
pub struct PanickingProposer {
    pub inner: ToyProposer,
    pub calls: usize,
    pub panic_at: usize,
}

impl Proposer for PanickingProposer {
    fn name(&self) -> &str {
        "panicking"
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        self.calls += 1;
        if self.calls == self.panic_at {
            panic!("proposer exploded on call {}", self.calls);
        }
        self.inner.propose(req)
    }
    fn q_values(
        &mut self,
        o: &[f32],
        b: usize,
        a: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        self.inner.q_values(o, b, a, n)
    }
}

/// The toy domain with a start that can be overridden (to reach the search's own start check),
/// an `evaluate` that panics on its `panic_at`-th call, and motion primitives that can be
/// withheld (a domain that has none).
pub struct Wrapped {
    pub inner: ToyDomain,
    pub start: Option<pachs::domain::toy::ToyState>,
    pub panic_at: Option<u64>,
    pub calls: AtomicU64,
    pub without_primitives: bool,
}

impl Wrapped {
    pub fn new(inner: ToyDomain) -> Self {
        Wrapped {
            inner,
            start: None,
            panic_at: None,
            calls: AtomicU64::new(0),
            without_primitives: false,
        }
    }
}

impl Domain for Wrapped {
    type State = pachs::domain::toy::ToyState;
    fn name(&self) -> &str {
        "wrapped-toy"
    }
    fn start(&self) -> Self::State {
        self.start.unwrap_or_else(|| self.inner.start())
    }
    fn check_start(&self, s: &Self::State) -> Result<(), DomainError> {
        self.inner.check_start(s)
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn observe(&self, s: &Self::State, out: &mut Vec<f32>) {
        self.inner.observe(s, out)
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn action_bounds(&self) -> ActionBounds {
        self.inner.action_bounds()
    }
    fn evaluate(&self, s: &Self::State, a: &[f32]) -> Transition<Self::State> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if self.panic_at == Some(n) {
            panic!("physics exploded on edge {n}");
        }
        self.inner.evaluate(s, a)
    }
    fn is_goal(&self, s: &Self::State) -> bool {
        self.inner.is_goal(s)
    }
    fn distance_to_goal(&self, s: &Self::State) -> f64 {
        self.inner.distance_to_goal(s)
    }
    fn state_key(&self, s: &Self::State) -> StateKey {
        self.inner.state_key(s)
    }
    fn state_to_vec(&self, s: &Self::State) -> Vec<f64> {
        self.inner.state_to_vec(s)
    }
    fn goal(&self) -> Goal {
        self.inner.goal()
    }
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = Self::State>> {
        (!self.without_primitives).then_some(self as &dyn MotionPrimitives<State = Self::State>)
    }
}

impl MotionPrimitives for Wrapped {
    fn primitives(&self) -> Vec<Vec<f32>> {
        self.inner.primitives()
    }
    fn heuristic(&self, s: &Self::State) -> f64 {
        self.inner.heuristic(s)
    }
}

/// A file of the PyTorch fixtures (tests/fixtures/pt, made by scripts/make_pt_fixtures.py).
pub fn pt_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .find(|d| d.join("tests/fixtures/pt").is_dir())
        .expect("the repository's tests/fixtures/pt")
        .join("tests/fixtures/pt")
        .join(name)
}

/// PyTorch's own numbers for fixture `file` (its entry of reference.json).
pub fn pt_reference(file: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(pt_fixture("reference.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["files"][file].clone()
}

/// A JSON array of numbers as f32.
pub fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

/// A JSON array of arrays of numbers as rows of f32.
pub fn rows(v: &serde_json::Value) -> Vec<Vec<f32>> {
    v.as_array().unwrap().iter().map(floats).collect()
}

/// Equal to PyTorch's number within 1e-5, relative.
pub fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-5 * (1.0 + b.abs())
}
