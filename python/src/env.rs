//! Our domains as reinforcement-learning environments, stepped in Rust: [`Env`] (one) and
//! [`VecEnv`] (many, one call per vector step). The Gymnasium classes of `pachs/gym.py` wrap
//! them. An episode is one problem (a spec of the typed registry, as a plan request names it);
//! a step evaluates one edge through the domain:
//!
//! * the action is clipped to the domain's bounds, then evaluated;
//! * reward = -(edge cost); an edge the domain refuses (a collision, leaving the workspace)
//!   ends the episode (terminated) with reward `-collision_cost` (1, the trainer's) and the
//!   state unchanged;
//! * terminated at the goal; truncated after `horizon` steps (the domain's default horizon
//!   unless given).

use crate::{raise, BadRequestError, PachsError};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pachs::domain::Domain;
use pachs::planner::PlannerError;
use pachs::problem::{Problem, ProblemCache, ProblemSpec, ProblemVisitor};
use pyo3::prelude::*;

/// What the trainer charges for a refused edge (`TrainConfig::collision_cost`).
const COLLISION_COST: f64 = 1.0;

/// One step's outcome.
struct Step {
    obs: Vec<f32>,
    reward: f64,
    terminated: bool,
    truncated: bool,
    valid: bool,
    cost: f64,
}

/// A domain's episode behind an object-safe face (the state's type stays inside).
trait Episode: Send + Sync {
    fn observe(&self) -> Vec<f32>;
    fn state(&self) -> Vec<f64>;
    fn step(&mut self, action: &[f32]) -> Step;
    fn distance_to_goal(&self) -> f64;
}

struct Typed<D: Domain> {
    domain: D,
    state: D::State,
    steps: usize,
    horizon: usize,
}

impl<D: Domain> Episode for Typed<D> {
    fn observe(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.domain.observation_dim());
        self.domain.observe(&self.state, &mut out);
        out
    }
    fn state(&self) -> Vec<f64> {
        self.domain.state_to_vec(&self.state)
    }
    fn step(&mut self, action: &[f32]) -> Step {
        let b = self.domain.action_bounds();
        let a: Vec<f32> = action
            .iter()
            .zip(b.low.iter().zip(&b.high))
            .map(|(x, (lo, hi))| x.clamp(*lo, *hi))
            .collect();
        self.steps += 1;
        let t = self.domain.evaluate(&self.state, &a);
        let (reward, terminated, valid, cost) = if t.valid {
            self.state = t.next;
            (-t.cost, self.domain.is_goal(&self.state), true, t.cost)
        } else {
            (-COLLISION_COST, true, false, 0.0)
        };
        Step {
            obs: self.observe(),
            reward,
            terminated,
            truncated: !terminated && self.steps >= self.horizon,
            valid,
            cost,
        }
    }
    fn distance_to_goal(&self) -> f64 {
        self.domain.distance_to_goal(&self.state)
    }
}

/// Builds a problem's episode (an episode owns its domain: a clone of the one the registry
/// built, or kept, as the Panda-Shelf test set is).
struct Make {
    horizon: Option<usize>,
}

impl ProblemVisitor for Make {
    type Out = Result<(Box<dyn Episode>, Dims), PlannerError>;
    fn visit<S: ProblemSpec>(self, _spec: &S, built: &S::Domain) -> Self::Out {
        let domain = built.clone();
        let b = domain.action_bounds();
        let dims = Dims {
            obs: domain.observation_dim(),
            low: b.low,
            high: b.high,
        };
        let state = domain.start();
        let horizon = self.horizon.unwrap_or(S::KIND.default_horizon());
        Ok((
            Box::new(Typed {
                domain,
                state,
                steps: 0,
                horizon,
            }),
            dims,
        ))
    }
}

#[derive(Clone, PartialEq)]
struct Dims {
    obs: usize,
    low: Vec<f32>,
    high: Vec<f32>,
}

fn problem(json: &str) -> PyResult<Problem> {
    let v: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| BadRequestError::new_err(format!("malformed problem: {e}")))?;
    let serde_json::Value::Object(m) = v else {
        return Err(BadRequestError::new_err("a problem is a JSON object"));
    };
    Problem::from_json(m).map_err(|e| raise(e.into()))
}

fn start(
    cache: &ProblemCache,
    json: &str,
    horizon: Option<usize>,
) -> PyResult<(Box<dyn Episode>, Dims)> {
    problem(json)?
        .visit(cache, Make { horizon })
        .map_err(|e| raise(e.into()))?
        .map_err(raise)
}

/// One environment. `reset(problem_json)` starts an episode of that problem.
#[pyclass(module = "pachs._native")]
pub struct Env {
    cache: ProblemCache,
    horizon: Option<usize>,
    episode: Option<(Box<dyn Episode>, Dims)>,
}

fn not_reset() -> PyErr {
    PachsError::new_err("call reset() before step()")
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (horizon=None))]
    fn new(horizon: Option<usize>) -> PyResult<Self> {
        if horizon == Some(0) {
            return Err(BadRequestError::new_err("horizon must be positive"));
        }
        Ok(Env {
            cache: ProblemCache::default(),
            horizon,
            episode: None,
        })
    }

    /// Starts an episode of `problem_json`; returns (observation, state).
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        problem_json: &str,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f64>>)> {
        let e = py.detach(|| start(&self.cache, problem_json, self.horizon))?;
        let out = (
            Array1::from(e.0.observe()).into_pyarray(py),
            Array1::from(e.0.state()).into_pyarray(py),
        );
        self.episode = Some(e);
        Ok(out)
    }

    /// One step: (observation, reward, terminated, truncated, info: (valid, cost,
    /// distance_to_goal, state)).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: Vec<f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        (bool, f64, f64, Bound<'py, PyArray1<f64>>),
    )> {
        let (e, d) = self.episode.as_mut().ok_or_else(not_reset)?;
        check_action(&action, d)?;
        let s = py.detach(|| e.step(&action));
        Ok((
            Array1::from(s.obs).into_pyarray(py),
            s.reward,
            s.terminated,
            s.truncated,
            (
                s.valid,
                s.cost,
                e.distance_to_goal(),
                Array1::from(e.state()).into_pyarray(py),
            ),
        ))
    }

    /// (observation length, action low, action high) of the current episode.
    fn spaces(&self) -> PyResult<(usize, Vec<f32>, Vec<f32>)> {
        let (_, d) = self.episode.as_ref().ok_or_else(not_reset)?;
        Ok((d.obs, d.low.clone(), d.high.clone()))
    }
}

fn check_action(a: &[f32], d: &Dims) -> PyResult<()> {
    if a.len() != d.low.len() {
        return Err(BadRequestError::new_err(format!(
            "an action has {} values here, got {}",
            d.low.len(),
            a.len()
        )));
    }
    if a.iter().any(|x| !x.is_finite()) {
        return Err(BadRequestError::new_err(format!(
            "actions must be finite, got {a:?}"
        )));
    }
    Ok(())
}

/// Many environments of one domain, stepped together in one call (no Python per step and
/// environment). Each slot is reset by `reset(i, problem_json)`.
#[pyclass(module = "pachs._native")]
pub struct VecEnv {
    cache: ProblemCache,
    horizon: Option<usize>,
    slots: Vec<Option<(Box<dyn Episode>, Dims)>>,
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (n, horizon=None))]
    fn new(n: usize, horizon: Option<usize>) -> PyResult<Self> {
        if n == 0 || horizon == Some(0) {
            return Err(BadRequestError::new_err("n and horizon must be positive"));
        }
        Ok(VecEnv {
            cache: ProblemCache::default(),
            horizon,
            slots: (0..n).map(|_| None).collect(),
        })
    }

    /// Starts slot `i`'s episode of `problem_json`; returns its first observation.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        problem_json: &str,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let n = self.slots.len();
        if i >= n {
            return Err(BadRequestError::new_err(format!("slot {i} of {n}")));
        }
        let e = py.detach(|| start(&self.cache, problem_json, self.horizon))?;
        if let Some(Some((_, d))) = self.slots.iter().find(|s| s.is_some()) {
            if *d != e.1 {
                return Err(BadRequestError::new_err(
                    "every slot of a VecEnv must have the same spaces (one domain)",
                ));
            }
        }
        let obs = Array1::from(e.0.observe()).into_pyarray(py);
        self.slots[i] = Some(e);
        Ok(obs)
    }

    /// Steps every slot with its row of `actions` (n, action_dim), except those `skip` marks
    /// (they are left as they are and answer their current observation, reward 0): (observations
    /// (n, obs), rewards (n,), terminated (n,), truncated (n,), valid (n,)).
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (actions, skip=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'_, f32>,
        skip: Option<Vec<bool>>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let a = actions.as_array();
        let n = self.slots.len();
        if a.nrows() != n {
            return Err(BadRequestError::new_err(format!(
                "actions must have one row per environment ({n}), got {}",
                a.nrows()
            )));
        }
        let skip = skip.unwrap_or_else(|| vec![false; n]);
        if skip.len() != n {
            return Err(BadRequestError::new_err(format!(
                "skip must have one flag per environment ({n}), got {}",
                skip.len()
            )));
        }
        let rows: Vec<Vec<f32>> = a.rows().into_iter().map(|r| r.to_vec()).collect();
        for ((slot, row), skip) in self.slots.iter().zip(&rows).zip(&skip) {
            let (_, d) = slot.as_ref().ok_or_else(not_reset)?;
            if !skip {
                check_action(row, d)?;
            }
        }
        let steps: Vec<Step> = py.detach(|| {
            self.slots
                .iter_mut()
                .zip(&rows)
                .zip(&skip)
                .map(|((s, r), skip)| {
                    let e = &mut s.as_mut().expect("checked above").0;
                    if *skip {
                        Step {
                            obs: e.observe(),
                            reward: 0.0,
                            terminated: false,
                            truncated: false,
                            valid: true,
                            cost: 0.0,
                        }
                    } else {
                        e.step(r)
                    }
                })
                .collect()
        });
        let od = steps.first().map_or(0, |s| s.obs.len());
        let obs: Vec<f32> = steps.iter().flat_map(|s| s.obs.iter().copied()).collect();
        let obs =
            Array2::from_shape_vec((n, od), obs).map_err(|e| PachsError::new_err(e.to_string()))?;
        let col = |f: &dyn Fn(&Step) -> bool| {
            Array1::from(steps.iter().map(f).collect::<Vec<_>>()).into_pyarray(py)
        };
        Ok((
            obs.into_pyarray(py),
            Array1::from(steps.iter().map(|s| s.reward).collect::<Vec<_>>()).into_pyarray(py),
            col(&|s| s.terminated),
            col(&|s| s.truncated),
            col(&|s| s.valid),
        ))
    }

    /// The number of environments.
    fn __len__(&self) -> usize {
        self.slots.len()
    }
}
