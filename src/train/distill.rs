//! A run's demonstrations: the buffer every minibatch draws its demonstration rows from (the
//! config's files at the start, or a checkpoint's buffer), and the search-distillation rounds
//! that add to it (PACHS with the run's current networks on training instances, its solutions
//! replayed into the buffer and into `{name}_distilled.demos`).

use super::card::Setup;
use super::checkpoint::Progress;
use super::collect::{collect_demos, CollectConfig, CollectReport, DemoProposer};
use super::config::{TrainConfig, TrainOptions};
use super::demos::Demos;
use super::env::Shaper;
use super::error::{io, TrainError};
use super::replay::ReplayBuffer;
use super::tasks::Task;
use crate::policy::ProposerHandle;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The demonstrations of a run and its distillation rounds.
pub(super) struct Demonstrations<T> {
    /// The demonstration buffer (a ring of `demo_capacity`).
    pub(super) buf: ReplayBuffer,
    /// The search-distilled demonstrations of this run so far.
    distilled: Demos,
    /// Where they are written (`{name}_distilled.demos`).
    distilled_path: PathBuf,
    /// One JSON line per round (`{name}_distill.jsonl`).
    log_path: PathBuf,
    /// The task the rounds plan on, when it differs from the training episodes'.
    task: Option<T>,
    /// The step at which the next round is due (`u64::MAX`: never).
    next: u64,
}

/// How many of `loaded` demonstration-file transitions a ring of `capacity` overwrites at the
/// start (`None` when all fit).
pub(super) fn demo_overflow(loaded: u64, capacity: usize) -> Option<u64> {
    loaded.checked_sub(capacity as u64).filter(|&n| n > 0)
}

/// The seed of distillation round `round`'s training instances.
fn distill_seed(seed: u64, round: u64) -> u64 {
    crate::search::mix_seed(seed ^ 0xD157_111E, round)
}

impl<T: Task> Demonstrations<T> {
    /// The demonstrations a run starts with: on resume, the checkpoint's buffer in `ckpt` and
    /// the distilled file so far; else the config's files (their transition count into
    /// `progress`), shaped by `shaper`.
    pub(super) fn open(
        task: &T,
        cfg: &TrainConfig,
        opts: &TrainOptions,
        ckpt: &Path,
        setup: &Setup,
        shaper: &Shaper,
        progress: &mut Progress,
    ) -> Result<Self, TrainError> {
        let (od, ad) = (setup.od, setup.ad);
        let distilled_path = opts.out.join(format!("{}_distilled.demos", opts.name));
        let log_path = opts.out.join(format!("{}_distill.jsonl", opts.name));
        let mut buf = ReplayBuffer::new(od, ad, cfg.demo_capacity);
        let mut distilled = Demos::new(
            task.name(),
            task.observation_layout(),
            od,
            ad,
            "pachs train: search distillation (PACHS with the networks of the run)",
        );
        let resumed_demos = opts.resume && ckpt.join("demos.bin").exists() && progress.step > 0;
        if resumed_demos {
            buf = ReplayBuffer::load(&ckpt.join("demos.bin"), od, ad).map_err(io(ckpt))?;
            if distilled_path.exists() {
                distilled = Demos::load(&distilled_path)?;
            }
        } else {
            progress.demo_file_transitions = load_files(task, cfg, shaper, &mut buf)?;
        }
        let next = progress
            .step
            .checked_div(cfg.distill.every)
            .map_or(u64::MAX, |n| (n + 1) * cfg.distill.every);
        Ok(Demonstrations {
            buf,
            distilled,
            distilled_path,
            log_path,
            task: task.distillation_task(&cfg.distill),
            next,
        })
    }

    /// Whether a round is due at `step` (rounds wait for `learning_starts`); a due round moves
    /// the next one on by `distill.every`.
    pub(super) fn due(&mut self, step: u64, cfg: &TrainConfig) -> bool {
        if step >= self.next && step >= cfg.learning_starts {
            self.next += cfg.distill.every;
            true
        } else {
            false
        }
    }

    /// One round (started at `t0`) with `proposer`, the run's current networks: PACHS on
    /// `distill.instances` training instances, the solutions into the buffer and the distilled
    /// file, a line into the round log. Returns the line for the progress bar.
    pub(super) fn distill(
        &mut self,
        task: &T,
        cfg: &TrainConfig,
        proposer: &dyn ProposerHandle,
        shaper: &Shaper,
        progress: &mut Progress,
        t0: Instant,
    ) -> Result<String, TrainError> {
        let before = self.distilled.len();
        let round = progress.distill_rounds;
        progress.distill_rounds += 1;
        let r = collect_demos(
            self.task.as_ref().unwrap_or(task),
            DemoProposer::Shared(proposer),
            &CollectConfig {
                pachs: cfg.distill.pachs.clone(),
                budget_edges: cfg.distill.budget_edges,
                instances: cfg.distill.instances,
                seed: distill_seed(cfg.seed, round),
                starts: cfg.distill.starts,
            },
            &mut self.distilled,
            None,
        )?;
        for i in before..self.distilled.len() {
            self.buf.push(&shaper.demo_transition(&self.distilled, i));
        }
        if self.distilled.len() > before {
            self.distilled.save(&self.distilled_path)?;
        }
        self.log_round(round, progress.step, &r, before, t0)?;
        Ok(format!(
            "distill round {round} at step {}: PACHS solved {}/{} searches on {} training instances, {} demo transitions",
            progress.step,
            r.solved,
            r.searches,
            r.instances,
            self.buf.len()
        ))
    }

    /// Appends round `round`'s line to the round log (`before`: distilled transitions before it).
    fn log_round(
        &self,
        round: u64,
        step: u64,
        r: &CollectReport,
        before: usize,
        t0: Instant,
    ) -> Result<(), TrainError> {
        let row = serde_json::json!({
            "round": round,
            "step": step,
            "instances": r.instances,
            "searches": r.searches,
            "solved": r.solved,
            "rollouts_solved": r.rollouts_solved,
            "rollout_edges_evaluated": r.rollout_edges_evaluated,
            "transitions_added": self.distilled.len() - before,
            "demo_buffer": self.buf.len(),
            "mean_edges_evaluated": r.edges_evaluated as f64 / r.searches.max(1) as f64,
            "wall_s": t0.elapsed().as_secs_f64(),
        });
        use std::io::Write as _;
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log_path)
            .and_then(|mut f| writeln!(f, "{row}"))
            .map_err(io(&self.log_path))
    }
}

/// Loads the config's demonstration files into `buf` (shaped by `shaper`) and returns how many
/// transitions they hold. The buffer is a ring: files larger than it lose their first
/// transitions before a single update, which is said here (and recorded in the card).
fn load_files<T: Task>(
    task: &T,
    cfg: &TrainConfig,
    shaper: &Shaper,
    buf: &mut ReplayBuffer,
) -> Result<u64, TrainError> {
    let mut loaded = 0u64;
    for path in &cfg.demos {
        let d = Demos::load(path)?;
        let (l, v) = task.observation_layout();
        d.check_matches(task.name(), (&l, v))?;
        for i in 0..d.len() {
            buf.push(&shaper.demo_transition(&d, i));
        }
        loaded += d.len() as u64;
    }
    if let Some(lost) = demo_overflow(loaded, cfg.demo_capacity) {
        eprintln!(
            "pachs train: the demonstration files hold {loaded} transitions, more than \
             demo_capacity {}: the first {lost} are overwritten before training starts \
             (raise demo_capacity to keep them)",
            cfg.demo_capacity
        );
    }
    Ok(loaded)
}
