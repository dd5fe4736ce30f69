//! The paper's experiments as one suite of runs: the list of runs, deterministic shards, a
//! resumable JSON-lines result file per directory, merging shard directories, and the report
//! (markdown table beside the paper's numbers, SVG plots; see [`super::report`]).
//!
//! A directory holds `manifest.json` (suite, instance count, shard, a fingerprint of the
//! suite's run list) and `results.jsonl` (one [`RunResult`] per line, appended and flushed as
//! each run ends). A rerun skips the runs already there; a half-written last line (a process
//! killed mid-write) is cut off and its run redone; a directory of another suite, instance count
//! or shard is refused, and nothing already written is rewritten.
//!
//! Shards: `i/n` (0-based, `i < n`) takes the runs whose position in the suite's list is `i`
//! modulo `n`; each shard is one process with its own directory (Slurm array task `i`,
//! Kubernetes indexed-Job completion index `i`), and [`merge`] joins them.

mod definition;
mod execute;
mod manifest;
mod merge;
mod results;
mod run;
mod spec;

pub use definition::{Suite, DEFAULT_WORLD, PAPER_SWEEP};
pub use execute::RunContext;
pub use manifest::Manifest;
pub use merge::{merge, MergeSummary};
pub use results::{read_results, RunResult};
pub use run::{run, RunSummary};
pub use spec::{Mode, RunSpec, Shard};

use std::path::Path;
use std::time::Duration;

/// The result-file format's name and version (in every manifest).
pub const FORMAT: &str = "pachs-experiments";
/// The result-file format's version.
pub const FORMAT_VERSION: u32 = 1;

/// Why a suite could not run, merge or report.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// A shard that is not `i/n` with `i < n`.
    #[error("malformed shard `{0}`: expected i/n with 0 <= i < n (e.g. 0/4)")]
    BadShard(String),
    /// An unknown suite name.
    #[error("unknown suite `{0}` (paper, quick)")]
    UnknownSuite(String),
    /// An option out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The directory holds another suite's (or shard's) results.
    #[error("{dir} holds results of {found}, not of {expected}: use another directory")]
    OtherSuite {
        /// The directory.
        dir: String,
        /// What its manifest says.
        found: String,
        /// What this run is.
        expected: String,
    },
    /// A result line that is complete but not a result (or of no run of this suite).
    #[error("{file}, line {line}: {reason}")]
    Malformed {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A directory with no `manifest.json` where a suite directory was expected.
    #[error("{0} is not a suite directory (no manifest.json)")]
    NotASuiteDir(String),
    /// A model could not be loaded.
    #[error("model: {0}")]
    Model(String),
    /// A run failed to start (bad parameters, proposer error).
    #[error("run {id}: {reason}")]
    Run {
        /// The run.
        id: String,
        /// Why.
        reason: String,
    },
    /// Reading or writing the directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// Maps an I/O error on `path` to [`SuiteError::Io`].
fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SuiteError + '_ {
    move |source| SuiteError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename (no half-written file).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SuiteError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// How long a suite's runs took, seconds (planning time summed), for reports.
pub fn total_planning_time(results: &[RunResult]) -> Duration {
    Duration::from_secs_f64(results.iter().map(|r| r.planning_time_s).sum())
}
