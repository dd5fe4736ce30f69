//! A suite directory's `results.jsonl`: one [`RunResult`] per line.

use super::spec::RunSpec;
use super::{io_err, SuiteError};
use pachs::search::AlgoParams;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One line of `results.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The suite.
    pub suite: String,
    /// [`RunSpec::id`].
    pub id: String,
    /// The run.
    #[serde(flatten)]
    pub spec: RunSpec,
    /// The search's status (open loop) or how the episode ended (closed loop).
    pub status: String,
    /// Solved (open loop: a plan replayed to the goal; closed loop: the goal reached in the
    /// execution world).
    pub success: bool,
    /// Cost of the plan (open) or of the executed actions (closed).
    pub cost: f64,
    /// Steps of the plan (open) or actions executed (closed).
    pub steps: usize,
    /// Planning wall time, seconds (closed loop: summed over plans).
    pub planning_time_s: f64,
    /// Planning time of each plan (closed loop only).
    #[serde(default)]
    pub plan_times_s: Vec<f64>,
    /// Searches run (1 in open loop).
    pub plans: usize,
    /// Closed loop: plans kept by re-simulating their rest from a drifted state
    /// (`EpisodeReport::repairs`).
    #[serde(default)]
    pub repairs: usize,
    /// Closed loop: how much each new plan is shorter than the last per executed action
    /// (`EpisodeReport::plan_decrease_per_action`).
    #[serde(default)]
    pub plan_decrease_per_action: Option<f64>,
    /// Expansions (summed over plans).
    pub expansions: u64,
    /// Edges evaluated (summed over plans).
    pub edges_evaluated: u64,
    /// The dispatcher's mean batch during the run (`None`: no network).
    pub mean_batch: Option<f64>,
    /// The planning domain's distance to goal at the end.
    pub final_distance: f64,
    /// Seed of the run's searches (and of the execution noise).
    pub seed: u64,
    /// The algorithm settings.
    pub settings: AlgoParams,
    /// The machine.
    pub machine: String,
}

impl RunResult {
    /// The outcome fields that must repeat exactly for one thread and fixed seeds (timings
    /// and the machine excluded).
    pub fn outcome_key(&self) -> (String, String, bool, u64, usize, usize, u64, u64) {
        (
            self.id.clone(),
            self.status.clone(),
            self.success,
            self.cost.to_bits(),
            self.steps,
            self.plans,
            self.expansions,
            self.edges_evaluated,
        )
    }
}

/// Reads `results.jsonl` of `dir`: the complete lines' results and the byte length of the
/// complete part (a trailing partial line is not counted).
pub fn read_results(dir: &Path) -> Result<(Vec<RunResult>, u64, bool), SuiteError> {
    let path = dir.join("results.jsonl");
    if !path.exists() {
        return Ok((Vec::new(), 0, false));
    }
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    let partial = complete < bytes.len();
    let text = std::str::from_utf8(&bytes[..complete]).map_err(|e| SuiteError::Malformed {
        file: path.display().to_string(),
        line: 0,
        reason: format!("not UTF-8: {e}"),
    })?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let r: RunResult = serde_json::from_str(line).map_err(|e| SuiteError::Malformed {
            file: path.display().to_string(),
            line: k + 1,
            reason: e.to_string(),
        })?;
        out.push(r);
    }
    Ok((out, complete as u64, partial))
}
