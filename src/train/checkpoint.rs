//! Checkpoints: what one holds ([`Progress`] beside the networks, optimisers and buffers), how
//! one is written, and the state a run starts from, fresh or a checkpoint's.

use super::card::{load_init, Setup};
use super::config::TrainConfig;
use super::curves::{self, LogRow};
use super::env::EnvCheckpoint;
use super::error::{io, TrainError};
use super::learner::{Learner, LearnerState};
use super::replay::ReplayBuffer;
use crate::policy::weights::{self, Layout};
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The trainer's own counters (a checkpoint's `trainer.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Transitions so far.
    pub step: u64,
    /// Episodes so far.
    pub episodes: u64,
    /// Wall seconds spent so far (over all resumed segments).
    pub wall_s: f64,
    /// Fractional update credit carried over.
    pub update_credit: f64,
    /// Learner state.
    pub learner: LearnerState,
    /// Acting-noise generator word position.
    pub act_word_pos: u128,
    /// Minibatch-sampling generator word position.
    #[serde(default)]
    pub sample_word_pos: u128,
    /// Search-distillation rounds done.
    #[serde(default)]
    pub distill_rounds: u64,
    /// Every environment's place in its episode (`None` in checkpoints of older versions,
    /// whose resumed runs start fresh episodes).
    #[serde(default)]
    pub envs: Option<Vec<EnvCheckpoint>>,
    /// Outcomes of the last 100 episodes (success, return), for the log.
    #[serde(default)]
    pub recent: Vec<(bool, f64)>,
    /// Transitions in the config's demonstration files, loaded at the start (0 in checkpoints
    /// of older versions).
    #[serde(default)]
    pub demo_file_transitions: u64,
    /// The config the run started with.
    pub config: TrainConfig,
}

/// What a run starts from: its learner, replay, counters, log so far and acting-noise
/// generator.
pub(super) struct Start {
    /// The networks and their optimisers.
    pub(super) learner: Learner,
    /// The online replay.
    pub(super) buffer: ReplayBuffer,
    /// The counters (a checkpoint's, or zero).
    pub(super) progress: Progress,
    /// The log rows so far.
    pub(super) log: Vec<LogRow>,
    /// The acting-noise generator.
    pub(super) act_rng: ChaCha8Rng,
}

impl Start {
    /// A fresh start: new networks (or the warm start's, `cfg.init`), an empty replay, zero
    /// counters.
    pub(super) fn fresh(
        setup: &Setup,
        cfg: &TrainConfig,
        device: &Device,
    ) -> Result<Start, TrainError> {
        let act_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xAC7);
        let (sac, card) = (&setup.sac, &setup.card);
        let learner = match &cfg.init {
            None => Learner::new(sac.clone(), cfg.sac.clone(), device, cfg.seed),
            Some(path) => {
                let model = load_init(path, card, &device.clone().autodiff())?;
                Learner::from_model(sac.clone(), cfg.sac.clone(), device, model, None, cfg.seed)
            }
        };
        let buffer = ReplayBuffer::new(setup.od, setup.ad, cfg.buffer_size);
        let progress = Progress {
            step: 0,
            episodes: 0,
            wall_s: 0.0,
            update_credit: 0.0,
            learner: learner.state(),
            act_word_pos: 0,
            sample_word_pos: 0,
            distill_rounds: 0,
            envs: None,
            recent: Vec::new(),
            demo_file_transitions: 0,
            config: cfg.clone(),
        };
        Ok(Start {
            learner,
            buffer,
            progress,
            log: Vec::new(),
            act_rng,
        })
    }

    /// The start of the checkpoint in `ckpt` (and the log rows in `log_path` up to its step).
    /// A resumed run may go on for longer (and log, checkpoint, evaluate or use threads
    /// differently); everything that shapes the learning must be the same.
    pub(super) fn resume(
        ckpt: &Path,
        log_path: &Path,
        setup: &Setup,
        cfg: &TrainConfig,
        device: &Device,
    ) -> Result<Start, TrainError> {
        let mut act_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xAC7);
        let (sac, card) = (&setup.sac, &setup.card);
        let text = std::fs::read_to_string(ckpt.join("trainer.json")).map_err(io(ckpt))?;
        let mut progress = serde_json::from_str::<Progress>(&text)
            .map_err(|e| TrainError::Io(format!("checkpoint: {e}")))?;
        let same = |c: &TrainConfig| TrainConfig {
            total_steps: 0,
            log_every: 0,
            checkpoint_every: 0,
            eval_episodes: 0,
            env_threads: 0,
            ..c.clone()
        };
        if same(&progress.config) != same(cfg) {
            return Err(TrainError::Config(
                "the checkpoint was made with a different config (only total_steps, log_every, checkpoint_every, eval_episodes and env_threads may change on resume)".into(),
            ));
        }
        if progress.step >= cfg.total_steps {
            return Err(TrainError::Config(format!(
                "the checkpoint is at step {} already; give a larger total_steps to continue",
                progress.step
            )));
        }
        progress.config = cfg.clone();
        let (model, _) = weights::load(
            &ckpt.join("online.safetensors"),
            Layout::Pachs,
            Some(card),
            &device.clone().autodiff(),
        )?;
        let (targets, _) = weights::load(
            &ckpt.join("target.safetensors"),
            Layout::Pachs,
            Some(card),
            device,
        )?;
        let mut learner = Learner::from_model(
            sac.clone(),
            cfg.sac.clone(),
            device,
            model,
            Some((targets.qf1, targets.qf2)),
            cfg.seed,
        );
        learner.restore_state(progress.learner.clone());
        if ckpt.join("param_ids.json").exists() {
            learner
                .load_optimizers(ckpt)
                .map_err(|e| TrainError::Io(e.to_string()))?;
        }
        let buffer =
            ReplayBuffer::load(&ckpt.join("replay.bin"), setup.od, setup.ad).map_err(io(ckpt))?;
        act_rng.set_word_pos(progress.act_word_pos);
        let mut log = curves::read_csv(log_path).unwrap_or_default();
        log.retain(|r| r.step <= progress.step);
        Ok(Start {
            learner,
            buffer,
            progress,
            log,
            act_rng,
        })
    }
}

/// Writes a checkpoint into `dir`: online and target networks, optimisers, both buffers and
/// the counters.
pub(super) fn save(
    dir: &Path,
    learner: &Learner,
    buffer: &ReplayBuffer,
    demo_buf: &ReplayBuffer,
    progress: &Progress,
) -> Result<(), TrainError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    weights::save(&learner.snapshot(), &dir.join("online.safetensors"))?;
    weights::save(&learner.target_snapshot(), &dir.join("target.safetensors"))?;
    learner
        .save_optimizers(dir)
        .map_err(|e| TrainError::Io(e.to_string()))?;
    buffer.save(&dir.join("replay.bin")).map_err(io(dir))?;
    demo_buf.save(&dir.join("demos.bin")).map_err(io(dir))?;
    let text = serde_json::to_string_pretty(progress).expect("progress");
    std::fs::write(dir.join("trainer.json"), text).map_err(io(dir))
}
