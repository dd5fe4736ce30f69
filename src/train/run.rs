//! A training run as a value: created fresh or resumed from its checkpoint ([`Run::new`]),
//! stepped one vector step at a time ([`Run::step`]: the environments' transitions, the updates
//! they pay for, and the log row, distillation round and checkpoint that fall due), then
//! finished ([`Run::finish`]: the last checkpoint, the model with its card, evaluated).

use super::bar::Bar;
use super::card::{model_path, Setup};
use super::checkpoint::{self, Progress, Start};
use super::config::{TrainConfig, TrainOptions};
use super::curves::{self, LogRow};
use super::distill::{demo_overflow, Demonstrations};
use super::env::{self, Env, Shaper, StepOut};
use super::error::{io, TrainError};
use super::eval;
use super::learner::{act, Learner, UpdateInfo};
use super::replay::{Batch, ReplayBuffer};
use super::tasks::Task;
use crate::policy::weights::{self, ModelCard};
use crate::policy::Locked;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::time::Instant;

/// The outcome of a run.
#[derive(Clone, Debug, Serialize)]
pub struct TrainSummary {
    /// Transitions.
    pub steps: u64,
    /// Updates.
    pub updates: u64,
    /// Episodes.
    pub episodes: u64,
    /// Wall seconds (all segments).
    pub wall_s: f64,
    /// Updates per second over the whole run (this segment).
    pub updates_per_s: f64,
    /// The log.
    pub log: Vec<LogRow>,
    /// Where the weights are.
    pub weights: PathBuf,
    /// The evaluation, if one was run.
    pub eval: Option<eval::EvalReport>,
}

/// The log's current interval: the updates' statistics since the last row, and the time and
/// counts at it.
struct Interval {
    infos: Vec<UpdateInfo>,
    last_t: f64,
    last_ep: u64,
    last_up: u64,
    /// The step at which the next row is due.
    next: u64,
    every: u64,
}

impl Interval {
    /// The interval that starts at `step` with these counts (a row every `every` steps).
    fn new(step: u64, every: u64, episodes: u64, updates: u64) -> Self {
        Interval {
            infos: Vec::new(),
            last_t: 0.0,
            last_ep: episodes,
            last_up: updates,
            next: (step / every + 1) * every,
            every,
        }
    }

    /// Whether a row is due at `step` (always at `total`); a due row moves the next one on.
    fn due(&mut self, step: u64, total: u64) -> bool {
        if step >= self.next || step >= total {
            self.next += self.every;
            true
        } else {
            false
        }
    }

    /// The mean of `f` over the interval's updates (NaN without any).
    fn mean(&self, f: impl Fn(&UpdateInfo) -> f32) -> f64 {
        if self.infos.is_empty() {
            f64::NAN
        } else {
            self.infos.iter().map(|i| f(i) as f64).sum::<f64>() / self.infos.len() as f64
        }
    }
}

/// A SAC training run on a task: its networks, buffers, environments, counters and outputs.
/// [`train`](super::train) is `Run::new`, [`Run::step`] until [`Run::is_done`], and
/// [`Run::finish`].
pub struct Run<'a, T: Task> {
    task: &'a T,
    cfg: &'a TrainConfig,
    opts: &'a TrainOptions,
    setup: Setup,
    /// The checkpoint directory.
    ckpt: PathBuf,
    /// The CSV log.
    log_path: PathBuf,
    learner: Learner,
    buffer: ReplayBuffer,
    demos: Demonstrations<T>,
    /// The counters (its environments and recent outcomes live in `envs` and `recent` and are
    /// written back before each checkpoint).
    progress: Progress,
    /// Outcomes of the last 100 episodes (success, return).
    recent: VecDeque<(bool, f64)>,
    log: Vec<LogRow>,
    shaper: Shaper,
    envs: Vec<Env<T::D>>,
    act_rng: ChaCha8Rng,
    sample_rng: ChaCha8Rng,
    obs_batch: Vec<f32>,
    interval: Interval,
    /// The step at which the next checkpoint is due (`u64::MAX`: only at the end).
    next_ckpt: u64,
    bar: Bar,
    /// Wall seconds of the segments before this one.
    wall_before: f64,
    /// When this segment started.
    start: Instant,
    /// Updates in this segment.
    segment_updates: u64,
}

impl<'a, T: Task> Run<'a, T> {
    /// A run of `cfg` on `task` writing under `opts.out`: resumed from its checkpoint when
    /// `opts.resume` is set and one exists (its config must agree, see [`TrainConfig`]), else
    /// fresh.
    pub fn new(
        task: &'a T,
        cfg: &'a TrainConfig,
        opts: &'a TrainOptions,
    ) -> Result<Self, TrainError> {
        cfg.check()?;
        std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
        let setup = Setup::new(task, cfg)?;
        let ckpt = opts.out.join(format!("{}.checkpoint", opts.name));
        let log_path = opts.out.join(format!("{}_log.csv", opts.name));
        let Start {
            learner,
            buffer,
            mut progress,
            log,
            act_rng,
        } = if opts.resume && ckpt.join("trainer.json").exists() {
            Start::resume(&ckpt, &log_path, &setup, cfg, &opts.device)?
        } else {
            Start::fresh(&setup, cfg, &opts.device)?
        };
        let wall_before = progress.wall_s;
        let card = &setup.card;
        let shaper = Shaper::new(cfg, card.potential.clone(), card.obs_norm.clone());
        let envs = env::vector(task, cfg, progress.envs.take(), progress.step, &shaper);
        let demos = Demonstrations::open(task, cfg, opts, &ckpt, &setup, &shaper, &mut progress)?;
        let bar = Bar::new(
            opts.progress.as_ref(),
            cfg.total_steps,
            task.name(),
            progress.step,
        );
        let start = Instant::now();
        let recent = std::mem::take(&mut progress.recent).into();
        let interval = Interval::new(
            progress.step,
            cfg.log_every,
            progress.episodes,
            learner.updates(),
        );
        let next_ckpt = progress
            .step
            .checked_div(cfg.checkpoint_every)
            .map_or(u64::MAX, |n| (n + 1) * cfg.checkpoint_every);
        let mut sample_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5A3);
        sample_rng.set_word_pos(progress.sample_word_pos);
        let obs_batch = Vec::with_capacity(cfg.num_envs * setup.od);
        Ok(Run {
            task,
            cfg,
            opts,
            setup,
            ckpt,
            log_path,
            learner,
            buffer,
            demos,
            progress,
            recent,
            log,
            shaper,
            envs,
            act_rng,
            sample_rng,
            obs_batch,
            interval,
            next_ckpt,
            bar,
            wall_before,
            start,
            segment_updates: 0,
        })
    }

    /// Whether the run has made its `total_steps` transitions.
    pub fn is_done(&self) -> bool {
        self.progress.step >= self.cfg.total_steps
    }

    /// One vector step: an action for every environment, their transitions into the replay, the
    /// updates the update-to-data ratio pays for, then the log row, distillation round and
    /// checkpoint that fall due.
    pub fn step(&mut self) -> Result<(), TrainError> {
        let cfg = self.cfg;
        let actions = self.actions()?;
        let outs = env::step_all(
            &mut self.envs,
            self.task,
            &actions,
            self.setup.ad,
            cfg.env_threads,
            &self.shaper,
        );
        self.record(outs);
        self.progress.step += cfg.num_envs as u64;
        self.bar
            .set_position(self.progress.step.min(cfg.total_steps));
        self.update()?;
        if self.interval.due(self.progress.step, cfg.total_steps) {
            self.log_row()?;
        }
        if self.demos.due(self.progress.step, cfg) {
            self.distill_round()?;
        }
        if self.progress.step >= self.next_ckpt {
            self.next_ckpt += cfg.checkpoint_every;
            self.sync_progress();
            self.save_checkpoint()?;
        }
        Ok(())
    }

    /// Actions for the whole vector in one actor call (uniformly random before learning
    /// starts); refuses non-finite ones.
    fn actions(&mut self) -> Result<Vec<f32>, TrainError> {
        let cfg = self.cfg;
        let actions: Vec<f32> = if self.progress.step < cfg.learning_starts {
            (0..cfg.num_envs * self.setup.ad)
                .map(|_| self.act_rng.random_range(-1.0f32..1.0))
                .collect()
        } else {
            self.obs_batch.clear();
            for e in &self.envs {
                self.obs_batch.extend(self.shaper.normalise(&e.raw_obs));
            }
            let actor = self.learner.actor_snapshot();
            let device = &self.opts.device;
            act(
                &actor,
                &self.setup.sac,
                device,
                &self.obs_batch,
                &mut self.act_rng,
                false,
            )
        };
        if actions.iter().any(|v| !v.is_finite()) {
            return Err(TrainError::Diverged(format!(
                "non-finite action at step {}",
                self.progress.step
            )));
        }
        Ok(actions)
    }

    /// The environments' transitions into the replay, finished episodes into the counters.
    fn record(&mut self, outs: Vec<StepOut>) {
        for o in outs {
            self.buffer.push(&o.transition);
            for r in &o.relabelled {
                self.buffer.push(r);
            }
            if let Some((success, cost, _)) = o.done {
                self.progress.episodes += 1;
                self.recent.push_back((success, -cost));
                if self.recent.len() > 100 {
                    self.recent.pop_front();
                }
            }
        }
    }

    /// The updates this step's transitions pay for (none before learning starts or while the
    /// replay holds less than a batch); refuses non-finite losses.
    fn update(&mut self) -> Result<(), TrainError> {
        let cfg = self.cfg;
        if self.progress.step < cfg.learning_starts || self.buffer.len() < cfg.sac.batch_size {
            return Ok(());
        }
        self.progress.update_credit += cfg.num_envs as f64 * cfg.updates_per_step;
        while self.progress.update_credit >= 1.0 {
            self.progress.update_credit -= 1.0;
            let batch = self.minibatch();
            let info = self.learner.update(&batch);
            if !(info.q_loss.is_finite() && info.actor_loss.is_finite()) {
                return Err(TrainError::Diverged(format!(
                    "non-finite loss at update {}",
                    self.learner.updates()
                )));
            }
            self.interval.infos.push(info);
            self.segment_updates += 1;
        }
        Ok(())
    }

    /// A minibatch: from the replay, with RLPD's fixed share from the demonstrations while
    /// there are any.
    fn minibatch(&mut self) -> Batch {
        let bs = self.cfg.sac.batch_size;
        if self.demos.buf.is_empty() || self.cfg.demo_ratio == 0.0 {
            self.buffer.sample(bs, &mut self.sample_rng)
        } else {
            let nd = self.cfg.demo_rows_per_batch();
            let d = self.demos.buf.sample(nd, &mut self.sample_rng);
            Batch::concat(d, self.buffer.sample(bs - nd, &mut self.sample_rng))
        }
    }

    /// The interval's row into the log (and the bar's message), the CSV rewritten.
    fn log_row(&mut self) -> Result<(), TrainError> {
        let t = self.start.elapsed().as_secs_f64();
        let iv = &self.interval;
        let dt = (t - iv.last_t).max(1e-9);
        let (episodes, updates) = (self.progress.episodes, self.learner.updates());
        let n = self.recent.len().max(1) as f64;
        let row = LogRow {
            step: self.progress.step,
            updates,
            episodes,
            wall_s: self.wall_before + t,
            episodes_per_s: (episodes - iv.last_ep) as f64 / dt,
            updates_per_s: (updates - iv.last_up) as f64 / dt,
            recent_return: self.recent.iter().map(|r| r.1).sum::<f64>() / n,
            recent_success: self.recent.iter().filter(|r| r.0).count() as f64 / n,
            q_loss: iv.mean(|i| i.q_loss),
            actor_loss: iv.mean(|i| i.actor_loss),
            alpha: self.learner.alpha() as f64,
            entropy: iv.mean(|i| i.entropy),
        };
        self.bar.set_message(format!(
            "{:.1} ep/s, {:.0} upd/s, return {:.2}, success {:.0}%",
            row.episodes_per_s,
            row.updates_per_s,
            row.recent_return,
            100.0 * row.recent_success
        ));
        self.log.push(row);
        curves::write_csv(&self.log_path, &self.log).map_err(io(&self.log_path))?;
        let iv = &mut self.interval;
        iv.infos.clear();
        (iv.last_t, iv.last_ep, iv.last_up) = (t, episodes, updates);
        Ok(())
    }

    /// A search-distillation round with the current networks.
    fn distill_round(&mut self) -> Result<(), TrainError> {
        let t0 = Instant::now();
        let proposer = self
            .setup
            .proposer(self.learner.snapshot(), &self.opts.device)
            .with_std_scale(self.cfg.distill.std_scale)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let handle = Locked::new(proposer);
        let line = self.demos.distill(
            self.task,
            self.cfg,
            &handle,
            &self.shaper,
            &mut self.progress,
            t0,
        )?;
        self.bar.println(line);
        Ok(())
    }

    /// Writes the learner's state, the generators' positions, the environments' places and
    /// the recent outcomes into the counters.
    fn sync_progress(&mut self) {
        let p = &mut self.progress;
        p.wall_s = self.wall_before + self.start.elapsed().as_secs_f64();
        p.learner = self.learner.state();
        p.act_word_pos = self.act_rng.get_word_pos();
        p.sample_word_pos = self.sample_rng.get_word_pos();
        p.envs = Some(self.envs.iter().map(Env::checkpoint).collect());
        p.recent = self.recent.iter().copied().collect();
    }

    /// The checkpoint of the run as it is.
    fn save_checkpoint(&self) -> Result<(), TrainError> {
        checkpoint::save(
            &self.ckpt,
            &self.learner,
            &self.buffer,
            &self.demos.buf,
            &self.progress,
        )
    }

    /// Ends the run: the last checkpoint (when checkpoints are on), the model and its card
    /// (with the evaluation on the test set and the run's provenance).
    pub fn finish(mut self) -> Result<TrainSummary, TrainError> {
        self.bar.finish_and_clear();
        self.sync_progress();
        if self.cfg.checkpoint_every > 0 {
            self.save_checkpoint()?;
        }
        let model = self.learner.snapshot();
        let path = model_path(&self.opts.out, &self.opts.name);
        weights::save(&model, &path)?;
        let eval = (self.cfg.eval_episodes > 0).then(|| {
            let proposer = self.setup.proposer(model, &self.opts.device);
            let domains = self.task.test_set(self.cfg.eval_episodes);
            eval::evaluate(&domains, proposer, self.cfg.max_episode_steps)
        });
        let secs = self.start.elapsed().as_secs_f64();
        self.setup.card.provenance = self.provenance(eval.as_ref());
        self.setup.card.save(&ModelCard::path_for(&path))?;
        Ok(TrainSummary {
            steps: self.progress.step,
            updates: self.learner.updates(),
            episodes: self.progress.episodes,
            wall_s: self.progress.wall_s,
            updates_per_s: self.segment_updates as f64 / secs.max(1e-9),
            log: self.log,
            weights: path,
            eval,
        })
    }

    /// The card's provenance: the caller's, and the trainer, config, counts, device, reward,
    /// demonstrations, evaluation and last log row of this run.
    fn provenance(&self, eval: Option<&eval::EvalReport>) -> BTreeMap<String, serde_json::Value> {
        let (cfg, progress) = (self.cfg, &self.progress);
        let mut prov = self.opts.provenance.clone();
        prov.insert("trainer".into(), "pachs train (SAC, src/train)".into());
        prov.insert("config".into(), serde_json::to_value(cfg).expect("config"));
        prov.insert("steps".into(), progress.step.into());
        prov.insert("updates".into(), self.learner.updates().into());
        prov.insert("episodes".into(), progress.episodes.into());
        prov.insert("wall_s".into(), (progress.wall_s.round()).into());
        prov.insert("device".into(), self.opts.device_name.clone().into());
        prov.insert(
            "reward".into(),
            "negated domain step cost, termination at the goal, an invalid edge keeps the state at a penalty of collision_cost, plus step_cost per step (so Q estimates the discounted sum of cost + step_cost), potential-based shaping (see potential); hindsight relabelling with her_k future goals per transition when her_k > 0 (rewards, terminations and potential recomputed for the relabelled goal)".into(),
        );
        prov.insert("gamma".into(), (cfg.sac.gamma as f64).into());
        prov.insert(
            "demo_file_transitions".into(),
            progress.demo_file_transitions.into(),
        );
        prov.insert(
            "demo_file_transitions_overwritten_at_start".into(),
            demo_overflow(progress.demo_file_transitions, cfg.demo_capacity)
                .unwrap_or(0)
                .into(),
        );
        if let Some(e) = eval {
            prov.insert("evaluation".into(), serde_json::to_value(e).expect("eval"));
        }
        if let Some(last) = self.log.last() {
            prov.insert(
                "final_log_row".into(),
                serde_json::to_value(last).expect("row"),
            );
        }
        prov
    }
}
