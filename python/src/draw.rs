//! What Python needs to draw a problem: PushT's whole configuration (workspace, goal,
//! obstacles, the pusher's radius) and the T's two rectangles at a pose, the Panda's link chain
//! at a configuration, from the domains' own geometry (so a picture cannot disagree with the
//! physics).

use crate::{raise, BadRequestError};
use pachs::domain::pusht::geometry::{t_polygons, Pose2};
use pachs::problem::{Problem, PushTProblem};
use pyo3::prelude::*;

/// The `PushTConfig` (JSON text) of a PushT problem (`{"domain": "pusht", ...}`).
#[pyfunction]
pub fn pusht_config(py: Python<'_>, problem_json: &str) -> PyResult<String> {
    py.detach(|| pusht_config_of(problem_json))
}

fn pusht_config_of(problem_json: &str) -> PyResult<String> {
    let p = crate::problem(problem_json)?;
    let kind = p.kind();
    let Problem::Pusht(spec) = p else {
        return Err(BadRequestError::new_err(format!(
            "not a PushT problem: {kind}"
        )));
    };
    let cfg = PushTProblem::configuration(&spec).map_err(|e| raise(e.into()))?;
    serde_json::to_string(&cfg).map_err(|e| BadRequestError::new_err(e.to_string()))
}

/// An SVG of a PushT plan through `states` (n, 5) on `problem_json`'s problem: the library's
/// renderer ([`pachs::render::pusht_svg`], as `pachs render` draws it).
#[pyfunction]
pub fn pusht_plan_svg(
    problem_json: &str,
    states: numpy::PyReadonlyArray2<'_, f64>,
    title: &str,
) -> PyResult<String> {
    use pachs::domain::pusht::{PushTDomain, PushTState};
    let cfg: pachs::domain::pusht::PushTConfig =
        serde_json::from_str(&pusht_config_of(problem_json)?)
            .map_err(|e| BadRequestError::new_err(e.to_string()))?;
    let domain = PushTDomain::new(cfg).map_err(|e| raise(e.into()))?;
    let s = states.as_array();
    if s.ncols() != 5 || s.nrows() == 0 {
        return Err(BadRequestError::new_err(format!(
            "states must be (n >= 1, 5) PushT states, got {:?}",
            s.dim()
        )));
    }
    let states = s
        .rows()
        .into_iter()
        .map(|r| PushTState {
            pusher: [r[0], r[1]],
            block: Pose2 {
                x: r[2],
                y: r[3],
                yaw: r[4],
            },
        })
        .collect();
    let plan = pachs::search::Plan {
        states,
        actions: Vec::new(),
        costs: Vec::new(),
    };
    Ok(pachs::render::pusht_svg(&domain, &plan, title))
}

/// The T's two rectangles (4 corners each, metres) with its pose origin at (x, y), turned by
/// `yaw` radians.
#[pyfunction]
pub fn t_polygons_at(x: f64, y: f64, yaw: f64) -> Vec<Vec<[f64; 2]>> {
    t_polygons(&Pose2 { x, y, yaw })
        .iter()
        .map(|r| r.to_vec())
        .collect()
}

/// The Panda's link chain at configuration `q` (7 joint angles, radians): the base, each
/// joint's frame origin, the flange and the TCP, world coordinates (metres).
#[pyfunction]
pub fn panda_chain(q: [f64; 7]) -> PyResult<Vec<[f64; 3]>> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(BadRequestError::new_err(format!(
            "q must be 7 finite joint angles, got {q:?}"
        )));
    }
    Ok(pachs::render::panda_chain(&q))
}
