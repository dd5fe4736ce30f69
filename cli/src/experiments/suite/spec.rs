//! A suite's cells: the shard of a process, a run's mode (open or closed loop) and one run's
//! spec with its stable id.

use super::SuiteError;
use pachs::search::Algorithm;
use serde::{Deserialize, Serialize};

/// A deterministic shard of a suite: runs at positions `index`, `index + count`, ...
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based index.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole suite.
    pub const ALL: Shard = Shard { index: 0, count: 1 };
}

impl std::str::FromStr for Shard {
    type Err = SuiteError;
    fn from_str(s: &str) -> Result<Self, SuiteError> {
        let bad = || SuiteError::BadShard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (i, n): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if n == 0 || i >= n {
            return Err(bad());
        }
        Ok(Shard { index: i, count: n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Open loop (one search, its plan judged) or closed loop (plan, execute, replan).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum Mode {
    /// One search with an edge budget.
    Open {
        /// Edge budget.
        budget_edges: u64,
    },
    /// The closed loop in the perturbed execution world.
    Closed {
        /// Wall-clock budget per plan, seconds.
        budget_s: f64,
        /// Edge budget per plan (deterministic suites).
        plan_edges: Option<u64>,
        /// Actions executed per plan.
        horizon: usize,
        /// Most actions per episode.
        max_actions: usize,
        /// The execution world ([`WorldChoice`]'s name; results written before worlds were
        /// named ran `perturbed`).
        ///
        /// [`WorldChoice`]: crate::experiments::closed_loop::WorldChoice
        #[serde(default = "first_world")]
        world: String,
    },
}

/// The world of closed-loop results written before the suite named its world.
pub(super) fn first_world() -> String {
    "perturbed".into()
}

/// One run of a suite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Which table or plot the run belongs to: `open`, `closed` or `sweep`.
    pub table: String,
    /// `panda-shelf` or `pusht`.
    pub domain: String,
    /// `shelf` (Panda), `fixed`, `random`, `obstacles` (PushT).
    pub variant: String,
    /// Test-set index.
    pub instance: u64,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// Open or closed loop, with its budget.
    #[serde(flatten)]
    pub mode: Mode,
    /// Search threads.
    pub threads: usize,
}

impl RunSpec {
    /// The run's stable identity (the resume key).
    pub fn id(&self) -> String {
        let budget = match &self.mode {
            Mode::Open { budget_edges } => format!("e{budget_edges}"),
            Mode::Closed {
                budget_s,
                plan_edges,
                horizon,
                world,
                ..
            } => format!(
                "s{budget_s}-e{}-h{horizon}-w{world}",
                plan_edges.unwrap_or(0)
            ),
        };
        // The sweep's runs at the open-loop budget are the open-loop runs themselves.
        let table = if self.table == "sweep" {
            "open"
        } else {
            &self.table
        };
        format!(
            "{table}/{}/{}/{}/{budget}/t{}/{}",
            self.domain,
            self.variant,
            self.algorithm.name(),
            self.threads,
            self.instance
        )
    }
}
