//! Why training could not run.

use super::demos;
use crate::policy::weights;
use std::path::Path;

/// Why training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A bad configuration.
    #[error("training config: {0}")]
    Config(String),
    /// Files.
    #[error("{0}")]
    Io(String),
    /// Weights.
    #[error(transparent)]
    Weights(#[from] weights::WeightsError),
    /// The learner produced non-finite values.
    #[error("training diverged: {0}")]
    Diverged(String),
    /// A demonstration file.
    #[error(transparent)]
    Demos(#[from] demos::DemoError),
    /// A search during distillation or demonstration collection failed.
    #[error("search: {0}")]
    Search(String),
}

/// A file error as a [`TrainError::Io`] naming `what`.
pub(super) fn io<E: std::fmt::Display>(what: &Path) -> impl FnOnce(E) -> TrainError + '_ {
    move |e| TrainError::Io(format!("{}: {e}", what.display()))
}
