//! `pachs._native`: the [`pachs::planner::Planner`] for Python. The pure-Python package
//! (`pachs/__init__.py`) wraps it: it turns keyword arguments into a plan request (the JSON
//! object `POST /v1/plan` takes, so the request is read by the same typed registry) and the
//! answer into a `PlanResult` whose plan is NumPy arrays.
//!
//! Every search runs with the GIL released ([`Python::detach`]), so Python threads plan at once
//! and share the planner's dispatchers; a [`CancelToken`] stops a search from another thread.

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyReadonlyArray3};
use pachs::planner::{ModelOptions, PlanRequest, Planner as Inner, PlannerConfig, PlannerError};
use pachs::policy::ProposerHandle;
use pachs::problem::Problem;
use pachs::search::{Algorithm, Cancel};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

mod draw;
mod env;

create_exception!(
    pachs,
    PachsError,
    PyException,
    "The base of every error pachs raises."
);
create_exception!(
    pachs,
    BadRequestError,
    PachsError,
    "The request is malformed, out of range, or its fields do not go together."
);
create_exception!(
    pachs,
    DomainError,
    PachsError,
    "The problem is invalid: a start in collision, a goal outside the joint limits."
);
create_exception!(
    pachs,
    BusyError,
    PachsError,
    "As many requests as the planner's `max_concurrent` are planning."
);
create_exception!(
    pachs,
    SearchError,
    PachsError,
    "The search failed: a proposer error (NaN from a network), a worker panic."
);
create_exception!(
    pachs,
    ModelError,
    PachsError,
    "A model could not be loaded: a malformed or truncated weights file, a shape mismatch."
);

/// The Python exception of a planner error (one class per kind, [`PachsError`] above all).
pub(crate) fn raise(e: PlannerError) -> PyErr {
    let m = e.to_string();
    match e {
        PlannerError::BadRequest(_) | PlannerError::Field(_) => BadRequestError::new_err(m),
        PlannerError::Domain(_) => DomainError::new_err(m),
        PlannerError::Busy(_) => BusyError::new_err(m),
        PlannerError::Search(_) => SearchError::new_err(m),
        PlannerError::Model(_) => ModelError::new_err(m),
        _ => PachsError::new_err(m),
    }
}

/// A plan request from its JSON text (the service's request body).
fn request(json: &str) -> PyResult<PlanRequest> {
    serde_json::from_str(json)
        .map_err(|e| BadRequestError::new_err(format!("malformed request: {e}")))
}

/// A problem from its JSON text (`{"domain": ..., fields}`, as a plan request names it).
pub(crate) fn problem(json: &str) -> PyResult<Problem> {
    let v: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| BadRequestError::new_err(format!("malformed problem: {e}")))?;
    let serde_json::Value::Object(m) = v else {
        return Err(BadRequestError::new_err("a problem is a JSON object"));
    };
    Problem::from_json(m).map_err(|e| raise(e.into()))
}

/// A cancel token: hand it to `Planner.plan(cancel=...)` and call `cancel()` from any thread;
/// the search stops between edges and answers with status `cancelled`.
#[pyclass(frozen, module = "pachs._native")]
#[derive(Clone, Default)]
struct CancelToken(Cancel);

#[pymethods]
impl CancelToken {
    #[new]
    fn new() -> Self {
        CancelToken::default()
    }

    /// Requests cancellation; True when this call is the one that cancelled.
    fn cancel(&self) -> bool {
        self.0.cancel()
    }

    /// Whether cancellation was requested.
    #[getter]
    fn cancelled(&self) -> bool {
        self.0.is_cancelled()
    }
}

/// The plan of an answer as arrays: states (n+1, state_dim) float64, actions (n, action_dim)
/// float32, costs (n,) float64, and the cost-to-go each edge was ranked by (n,) float64 or None
/// (the rollouts and beam rank none).
type PlanArrays<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f64>>,
    Option<Bound<'py, PyArray1<f64>>>,
);

fn plan_arrays<'py>(
    py: Python<'py>,
    report: &serde_json::Value,
    state_dim: usize,
    action_dim: usize,
    ranked: bool,
) -> PyResult<PlanArrays<'py>> {
    let p = &report["plan"];
    let bad = |what: &str| PachsError::new_err(format!("the planner's report has no plan {what}"));
    let rows = |v: &serde_json::Value, width: usize, what: &str| -> PyResult<(usize, Vec<f64>)> {
        let a = v.as_array().ok_or_else(|| bad(what))?;
        let mut flat = Vec::with_capacity(a.len() * width);
        for r in a {
            let r = r
                .as_array()
                .filter(|r| r.len() == width)
                .ok_or_else(|| bad(what))?;
            flat.extend(r.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)));
        }
        Ok((a.len(), flat))
    };
    let column = |v: &serde_json::Value, what: &str| -> PyResult<Vec<f64>> {
        let a = v.as_array().ok_or_else(|| bad(what))?;
        Ok(a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
    };
    let (n_states, states) = rows(&p["states"], state_dim, "states")?;
    let (n_actions, actions) = rows(&p["actions"], action_dim, "actions")?;
    let shape = |e: numpy::ndarray::ShapeError| PachsError::new_err(e.to_string());
    let states = Array2::from_shape_vec((n_states, state_dim), states).map_err(shape)?;
    let actions: Vec<f32> = actions.into_iter().map(|x| x as f32).collect();
    let actions = Array2::from_shape_vec((n_actions, action_dim), actions).map_err(shape)?;
    let costs = Array1::from(column(&p["costs"], "costs")?);
    let heuristic = column(&p["heuristic"], "heuristic")?;
    // The open-list searches rank every plan edge (an empty plan: an empty array); the rollouts
    // and beam rank none. An infinite value travels as JSON null and arrives as inf.
    let heuristic = ranked.then(|| {
        let h: Vec<f64> = heuristic
            .into_iter()
            .map(|x| if x.is_nan() { f64::INFINITY } else { x })
            .collect();
        Array1::from(h).into_pyarray(py)
    });
    Ok((
        states.into_pyarray(py),
        actions.into_pyarray(py),
        costs.into_pyarray(py),
        heuristic,
    ))
}

/// The long-lived planner: the models loaded once, one shared dispatcher per model, `plan`
/// from any Python thread.
#[pyclass(frozen, module = "pachs._native")]
struct Planner(Inner);

#[pymethods]
impl Planner {
    /// `weights`: a weights file per domain (`toy`, `panda-shelf`, `pusht`; safetensors or a
    /// PyTorch `.pt`); `layouts`: a key layout per domain (`pachs`, `cleanrl`, `maniskill`);
    /// `backend`: `cpu`, `auto` (the GPU when one answers) or `wgpu`.
    #[new]
    #[pyo3(signature = (weights, layouts=None, backend="cpu", max_concurrent=64, max_time_limit_s=60.0, batch_invariant=false, cap_params=false))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments, one each
    fn new(
        py: Python<'_>,
        weights: BTreeMap<String, PathBuf>,
        layouts: Option<BTreeMap<String, String>>,
        backend: &str,
        max_concurrent: usize,
        max_time_limit_s: f64,
        batch_invariant: bool,
        cap_params: bool,
    ) -> PyResult<Self> {
        let backend = backend
            .parse()
            .map_err(|e: pachs::policy::PolicyError| BadRequestError::new_err(e.to_string()))?;
        let max_time_limit = Duration::try_from_secs_f64(max_time_limit_s)
            .ok()
            .filter(|d| !d.is_zero())
            .ok_or_else(|| {
                BadRequestError::new_err(format!(
                    "max_time_limit_s must be positive and finite, got {max_time_limit_s}"
                ))
            })?;
        let mut model_options = BTreeMap::new();
        for (domain, layout) in layouts.unwrap_or_default() {
            let layout = layout
                .parse()
                .map_err(|e: pachs::policy::weights::WeightsError| {
                    BadRequestError::new_err(e.to_string())
                })?;
            model_options.insert(
                domain,
                ModelOptions {
                    layout,
                    std_scale: None,
                },
            );
        }
        let cfg = PlannerConfig {
            weights,
            model_options,
            backend,
            max_concurrent,
            max_time_limit,
            batch_invariant,
            cap_params,
            ..PlannerConfig::default()
        };
        py.detach(|| Inner::new(cfg)).map(Planner).map_err(raise)
    }

    /// Plans the request `request_json` (the JSON of `POST /v1/plan`). Returns the report's
    /// JSON text without its plan, and the plan as arrays ([`PlanArrays`]).
    #[pyo3(signature = (request_json, cancel=None))]
    fn plan<'py>(
        &self,
        py: Python<'py>,
        request_json: &str,
        cancel: Option<&CancelToken>,
    ) -> PyResult<(String, PlanArrays<'py>)> {
        let req = request(request_json)?;
        let cancel = cancel.map(|c| c.0.clone());
        let mut report = py.detach(|| self.0.plan(&req, cancel)).map_err(raise)?;
        let kind = req.problem.kind();
        let ranked = matches!(req.algorithm, Algorithm::Pachs | Algorithm::Epase);
        let arrays = plan_arrays(py, &report, kind.state_dim(), kind.action_dim(), ranked)?;
        // The plan travels as the arrays; the report's text goes without it.
        if let Some(r) = report.as_object_mut() {
            r.remove("plan");
        }
        Ok((report.to_string(), arrays))
    }

    /// Replays the plan of `report_json` (an answer to `request_json`) through the request's
    /// domain; raises `BadRequestError` saying where it fails.
    fn verify(&self, py: Python<'_>, request_json: &str, report_json: &str) -> PyResult<()> {
        let req = request(request_json)?;
        let report: serde_json::Value = serde_json::from_str(report_json)
            .map_err(|e| BadRequestError::new_err(format!("malformed report: {e}")))?;
        py.detach(|| self.0.verify(&req, &report)).map_err(raise)
    }

    /// Replays `actions` (m, action_dim) from the request's start up to the first edge the
    /// domain refuses; returns the simulation's JSON text.
    fn simulate(
        &self,
        py: Python<'_>,
        request_json: &str,
        actions: PyReadonlyArray2<'_, f32>,
    ) -> PyResult<String> {
        let req = request(request_json)?;
        let a = actions.as_array();
        let actions: Vec<Vec<f32>> = a.rows().into_iter().map(|r| r.to_vec()).collect();
        let sim = py
            .detach(|| self.0.simulate(&req, &actions))
            .map_err(raise)?;
        serde_json::to_string(&sim).map_err(|e| PachsError::new_err(e.to_string()))
    }

    /// The cost-to-go `domain`'s model gives each of `actions` (batch, n, action_dim) from
    /// `observations` (batch, obs_dim): its critic, through the shared dispatcher; (batch, n).
    fn q_values<'py>(
        &self,
        py: Python<'py>,
        domain: &str,
        observations: PyReadonlyArray2<'_, f32>,
        actions: PyReadonlyArray3<'_, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let d = self
            .0
            .dispatcher(domain)
            .ok_or_else(|| BadRequestError::new_err(format!("no model loaded for `{domain}`")))?;
        let (o, a) = (observations.as_array(), actions.as_array());
        let (batch, od) = o.dim();
        let (ab, n, ad) = a.dim();
        if od != d.observation_dim() {
            return Err(BadRequestError::new_err(format!(
                "observations must be (batch, {}), got ({batch}, {od})",
                d.observation_dim()
            )));
        }
        if ab != batch || ad != d.action_dim() {
            return Err(BadRequestError::new_err(format!(
                "actions must be ({batch}, n, {}), got ({ab}, {n}, {ad})",
                d.action_dim()
            )));
        }
        if o.iter().chain(a.iter()).any(|x| !x.is_finite()) {
            return Err(BadRequestError::new_err(
                "observations and actions must be finite",
            ));
        }
        let obs: Vec<f32> = o.iter().copied().collect();
        let act: Vec<f32> = a.iter().copied().collect();
        let q = py
            .detach(|| d.q_values(&obs, batch, &act, n))
            .map_err(|e| SearchError::new_err(e.to_string()))?;
        let q = Array2::from_shape_vec((batch, n), q)
            .map_err(|e| PachsError::new_err(e.to_string()))?;
        Ok(q.into_pyarray(py))
    }

    /// The domains with a loaded model.
    fn model_domains(&self) -> Vec<String> {
        self.0.model_domains()
    }

    /// Requests planning now.
    fn in_flight(&self) -> usize {
        self.0.in_flight()
    }

    /// The shared dispatcher's statistics of `domain`'s model (JSON text), or None.
    fn dispatcher_stats(&self, domain: &str) -> Option<String> {
        self.0
            .dispatcher(domain)
            .and_then(|d| serde_json::to_string(&d.stats()).ok())
    }
}

/// The length of an action and of a state of `domain` (`toy`, `panda-shelf`, `pusht`).
#[pyfunction]
fn dims(domain: &str) -> PyResult<(usize, usize)> {
    let kind: pachs::domain::DomainKind = domain
        .parse()
        .map_err(|e: pachs::util::UnknownName| BadRequestError::new_err(e.to_string()))?;
    Ok((kind.action_dim(), kind.state_dim()))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<Planner>()?;
    m.add_class::<CancelToken>()?;
    m.add_class::<env::Env>()?;
    m.add_class::<env::VecEnv>()?;
    m.add_function(wrap_pyfunction!(dims, m)?)?;
    m.add_function(wrap_pyfunction!(draw::pusht_config, m)?)?;
    m.add_function(wrap_pyfunction!(draw::t_polygons_at, m)?)?;
    m.add_function(wrap_pyfunction!(draw::pusht_plan_svg, m)?)?;
    m.add_function(wrap_pyfunction!(draw::panda_chain, m)?)?;
    m.add("PachsError", py.get_type::<PachsError>())?;
    m.add("BadRequestError", py.get_type::<BadRequestError>())?;
    m.add("DomainError", py.get_type::<DomainError>())?;
    m.add("BusyError", py.get_type::<BusyError>())?;
    m.add("SearchError", py.get_type::<SearchError>())?;
    m.add("ModelError", py.get_type::<ModelError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
