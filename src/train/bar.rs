//! How the trainer reports its progress: a [`TrainProgress`] the caller gives in
//! [`TrainOptions::progress`](super::TrainOptions). The library draws nothing itself (the
//! `pachs` command line draws an indicatif bar); [`EvalLines`] prints the evaluation lines on
//! stderr and nothing else.

use std::sync::Arc;

/// A display of a training run's progress. Every method is called from the training thread.
pub trait TrainProgress: Send + Sync + std::fmt::Debug {
    /// A run of `total` steps starts (or resumes) at step `position`; `label` is the task.
    fn start(&self, total: u64, label: &str, position: u64);
    /// The run is at step `position`.
    fn set_position(&self, position: u64);
    /// The last interval in a few words (return, success, update rate).
    fn set_message(&self, message: &str);
    /// A line to keep (an evaluation's result).
    fn println(&self, line: &str);
    /// The run is over.
    fn finish(&self);
}

/// Progress as lines on stderr: the evaluation lines, no bar.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalLines;

impl TrainProgress for EvalLines {
    fn start(&self, _: u64, _: &str, _: u64) {}
    fn set_position(&self, _: u64) {}
    fn set_message(&self, _: &str) {}
    fn println(&self, line: &str) {
        eprintln!("{line}");
    }
    fn finish(&self) {}
}

/// The run's handle on its display (none: nothing is shown).
pub(crate) struct Bar(Option<Arc<dyn TrainProgress>>);

impl Bar {
    /// Starts `progress` for a run of `total` steps at `position`, labelled `label`.
    pub(crate) fn new(
        progress: Option<&Arc<dyn TrainProgress>>,
        total: u64,
        label: &str,
        position: u64,
    ) -> Bar {
        if let Some(p) = progress {
            p.start(total, label, position);
        }
        Bar(progress.cloned())
    }

    pub(crate) fn set_position(&self, position: u64) {
        if let Some(p) = &self.0 {
            p.set_position(position);
        }
    }

    pub(crate) fn set_message(&self, message: String) {
        if let Some(p) = &self.0 {
            p.set_message(&message);
        }
    }

    pub(crate) fn println(&self, line: String) {
        if let Some(p) = &self.0 {
            p.println(&line);
        }
    }

    pub(crate) fn finish_and_clear(&self) {
        if let Some(p) = &self.0 {
            p.finish();
        }
    }
}
