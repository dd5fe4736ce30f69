//! Our domains as reinforcement-learning environments, stepped in Rust: [`Env`] (one) and
//! [`VecEnv`] (many, one call per vector step). The Gymnasium classes of `pachs/gym.py` wrap
//! them. An episode is one problem (a spec of the typed registry, as a plan request names it);
//! a step evaluates one edge through the domain:
//!
//! * the action is clipped to the domain's bounds, then evaluated;
//! * reward = -(edge cost); an edge the domain refuses (a collision, leaving the workspace) is
//!   not taken, as in the trainer's environments: the state stays, at the reward
//!   `-collision_cost` of the domain's training config (`TrainConfig::for_task`: 1 on the toy
//!   and the Panda, 5 on PushT);
//! * terminated at the goal; truncated after `horizon` steps (the domain's default horizon
//!   unless given).

use crate::{problem, raise, BadRequestError, PachsError};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pachs::domain::Domain;
use pachs::problem::{ProblemCache, ProblemSpec, ProblemVisitor};
use pachs::train::TrainConfig;
use pyo3::prelude::*;

/// One step's outcome (its observation is written where the caller says).
struct Step {
    reward: f64,
    terminated: bool,
    truncated: bool,
    valid: bool,
    cost: f64,
}

/// A domain's episode behind an object-safe face (the state's type stays inside).
trait Episode: Send + Sync {
    /// (observation length, action low, action high).
    fn spaces(&self) -> Spaces;
    fn action_dim(&self) -> usize;
    fn observation_dim(&self) -> usize;
    /// Appends the current observation to `out` (`Domain::observe` itself overwrites).
    fn observe_into(&self, out: &mut Vec<f32>);
    fn observe(&self) -> Vec<f32> {
        let mut out = Vec::new();
        self.observe_into(&mut out);
        out
    }
    fn state(&self) -> Vec<f64>;
    /// One step; the next observation is appended to `obs`.
    fn step(&mut self, action: &[f32], obs: &mut Vec<f32>) -> Step;
    fn distance_to_goal(&self) -> f64;
    /// What a picture of the episode's problem needs (JSON): the toy's and PushT's
    /// configurations, the Panda's [`pachs::render::PandaPicture`].
    fn picture(&self) -> String;
}

struct Typed<D: Domain> {
    domain: D,
    state: D::State,
    steps: usize,
    horizon: usize,
    collision_cost: f64,
    /// The last observation (reused: no allocation per step).
    scratch: Vec<f32>,
}

/// (observation length, action low, action high).
type Spaces = (usize, Vec<f32>, Vec<f32>);

impl<D: Domain + 'static> Episode for Typed<D> {
    fn spaces(&self) -> Spaces {
        let b = self.domain.action_bounds();
        (self.domain.observation_dim(), b.low, b.high)
    }
    fn action_dim(&self) -> usize {
        self.domain.action_dim()
    }
    fn observation_dim(&self) -> usize {
        self.domain.observation_dim()
    }
    fn observe_into(&self, out: &mut Vec<f32>) {
        let mut o = Vec::with_capacity(self.domain.observation_dim());
        self.domain.observe(&self.state, &mut o);
        out.extend_from_slice(&o);
    }
    fn state(&self) -> Vec<f64> {
        self.domain.state_to_vec(&self.state)
    }
    fn step(&mut self, action: &[f32], obs: &mut Vec<f32>) -> Step {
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
            (-self.collision_cost, false, false, 0.0)
        };
        // `Domain::observe` overwrites its buffer: observe into this episode's own, then append.
        self.domain.observe(&self.state, &mut self.scratch);
        obs.extend_from_slice(&self.scratch);
        Step {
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
    fn picture(&self) -> String {
        use pachs::domain::{panda::PandaDomain, pusht::PushTDomain, toy::ToyDomain};
        let any = &self.domain as &dyn std::any::Any;
        let json = if let Some(d) = any.downcast_ref::<ToyDomain>() {
            serde_json::to_string(d.config())
        } else if let Some(d) = any.downcast_ref::<PushTDomain>() {
            serde_json::to_string(d.config())
        } else if let Some(d) = any.downcast_ref::<PandaDomain>() {
            serde_json::to_string(&pachs::render::PandaPicture::of(d))
        } else {
            Ok("null".to_string())
        };
        json.expect("a picture serialises")
    }
}

/// Builds a problem's episode (an episode owns its domain: a clone of the one the registry
/// built, or kept, as the Panda-Shelf test set is).
struct Make {
    horizon: Option<usize>,
}

impl ProblemVisitor for Make {
    type Out = Box<dyn Episode>;
    fn visit<S: ProblemSpec>(self, _spec: &S, built: &S::Domain) -> Self::Out {
        let domain = built.clone();
        let state = domain.start();
        let collision_cost =
            TrainConfig::for_task(S::KIND.name()).map_or(1.0, |c| c.collision_cost);
        Box::new(Typed {
            domain,
            state,
            steps: 0,
            horizon: self.horizon.unwrap_or(S::KIND.default_horizon()),
            collision_cost,
            scratch: Vec::new(),
        })
    }
}

fn start(cache: &ProblemCache, json: &str, horizon: Option<usize>) -> PyResult<Box<dyn Episode>> {
    problem(json)?
        .visit(cache, Make { horizon })
        .map_err(|e| raise(e.into()))
}

/// An observation and the state it observes, as NumPy arrays.
type ObsState<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f64>>);

/// One environment. `reset(problem_json)` starts an episode of that problem.
#[pyclass(module = "pachs._native")]
pub struct Env {
    cache: ProblemCache,
    horizon: Option<usize>,
    episode: Option<Box<dyn Episode>>,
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
    fn reset<'py>(&mut self, py: Python<'py>, problem_json: &str) -> PyResult<ObsState<'py>> {
        let e = py.detach(|| start(&self.cache, problem_json, self.horizon))?;
        let out = (
            Array1::from(e.observe()).into_pyarray(py),
            Array1::from(e.state()).into_pyarray(py),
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
        let e = self.episode.as_mut().ok_or_else(not_reset)?;
        check_action(&action, e.action_dim())?;
        let mut obs = Vec::new();
        let s = py.detach(|| e.step(&action, &mut obs));
        Ok((
            Array1::from(obs).into_pyarray(py),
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
    fn spaces(&self) -> PyResult<Spaces> {
        Ok(self.episode.as_ref().ok_or_else(not_reset)?.spaces())
    }

    /// What a picture of the current episode's problem needs, as JSON: the toy's or PushT's
    /// configuration, or the Panda's obstacles (with world bounds) and goal.
    fn picture(&self) -> PyResult<String> {
        Ok(self.episode.as_ref().ok_or_else(not_reset)?.picture())
    }
}

fn check_action(a: &[f32], dim: usize) -> PyResult<()> {
    if a.len() != dim {
        return Err(BadRequestError::new_err(format!(
            "an action has {dim} values here, got {}",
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
    slots: Vec<Option<Box<dyn Episode>>>,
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
        if let Some(Some(other)) = self.slots.iter().find(|s| s.is_some()) {
            if other.spaces() != e.spaces() {
                return Err(BadRequestError::new_err(
                    "every slot of a VecEnv must have the same spaces (one domain)",
                ));
            }
        }
        let obs = Array1::from(e.observe()).into_pyarray(py);
        self.slots[i] = Some(e);
        Ok(obs)
    }

    /// Steps every slot with its row of `actions` (n, action_dim), except those `skip` marks
    /// (they are left as they are and answer zeros, reward 0: the caller resets them): (observations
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
        let flat = actions
            .as_slice()
            .map_err(|_| BadRequestError::new_err("actions must be a contiguous array"))?;
        let ad = a.ncols();
        if ad == 0 {
            return Err(BadRequestError::new_err(
                "actions must have at least one column",
            ));
        }
        let mut od = 0;
        for ((slot, skip), row) in self.slots.iter().zip(&skip).zip(flat.chunks(ad)) {
            let e = slot.as_ref().ok_or_else(not_reset)?;
            od = e.observation_dim();
            if !skip {
                check_action(row, e.action_dim())?;
            }
        }
        let mut obs = Vec::with_capacity(n * od);
        let steps: Vec<Step> = py.detach(|| {
            self.slots
                .iter_mut()
                .zip(flat.chunks(ad))
                .zip(&skip)
                .map(|((s, r), skip)| {
                    let e = s.as_mut().expect("checked above");
                    if *skip {
                        obs.extend(std::iter::repeat_n(0.0, od));
                        Step {
                            reward: 0.0,
                            terminated: false,
                            truncated: false,
                            valid: true,
                            cost: 0.0,
                        }
                    } else {
                        e.step(r, &mut obs)
                    }
                })
                .collect()
        });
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
