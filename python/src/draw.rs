//! What Python needs to draw a PushT problem: its whole configuration (workspace, goal,
//! obstacles, the pusher's radius) and the T's two rectangles at a pose, from the domain's own
//! geometry (so a picture cannot disagree with the physics).

use crate::{raise, BadRequestError};
use pachs::domain::pusht::geometry::{t_polygons, Pose2};
use pachs::problem::{Problem, PushTProblem};
use pyo3::prelude::*;

/// The `PushTConfig` (JSON text) of a PushT problem (`{"domain": "pusht", ...}`).
#[pyfunction]
pub fn pusht_config(py: Python<'_>, problem_json: &str) -> PyResult<String> {
    let v: serde_json::Value = serde_json::from_str(problem_json)
        .map_err(|e| BadRequestError::new_err(format!("malformed problem: {e}")))?;
    let serde_json::Value::Object(m) = v else {
        return Err(BadRequestError::new_err("a problem is a JSON object"));
    };
    let p = Problem::from_json(m).map_err(|e| raise(e.into()))?;
    let kind = p.kind();
    let Problem::Pusht(spec) = p else {
        return Err(BadRequestError::new_err(format!(
            "not a PushT problem: {kind}"
        )));
    };
    let cfg = py
        .detach(|| PushTProblem::configuration(&spec))
        .map_err(|e| raise(e.into()))?;
    serde_json::to_string(&cfg).map_err(|e| BadRequestError::new_err(e.to_string()))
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
