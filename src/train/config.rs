//! What a training run is: its configuration ([`TrainConfig`], with the search distillation's
//! [`DistillConfig`]), the defaults of each task, the checks that refuse values that cannot
//! train, and the [`TrainOptions`] that are not part of the run's identity.

use super::collect::DemoStarts;
use super::error::TrainError;
use super::learner::SacHyper;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Everything a training run depends on (written into the model card).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of everything: the network initialisation ([`crate::policy::weights::seeded_model`]),
    /// the environments, the random actions, the minibatches and the distillation rounds.
    pub seed: u64,
    /// Environment transitions in total.
    pub total_steps: u64,
    /// Environments stepped together (one batched actor call per vector step).
    pub num_envs: usize,
    /// Threads stepping them.
    pub env_threads: usize,
    /// Transitions of uniformly random actions before learning starts.
    pub learning_starts: u64,
    /// Gradient updates per environment transition (the update-to-data ratio).
    pub updates_per_step: f64,
    /// Replay capacity.
    pub buffer_size: usize,
    /// Episode time limit (a truncation, not a termination).
    pub max_episode_steps: usize,
    /// Rewards are multiplied by this (the card's `q_scale` is its inverse).
    pub reward_scale: f32,
    /// Cost of an invalid edge (the state stays where it was).
    pub collision_cost: f64,
    /// A time cost added to every step's cost. Without one, a domain whose step cost vanishes
    /// with the action (the Panda's joint-space length) makes standing still forever the
    /// cheapest discounted policy; the critic then estimates the cost plus this per step.
    pub step_cost: f64,
    /// Whether to shape with the task's potential.
    pub shaping: bool,
    /// Fraction of training episodes started near the goal (PushT only; 0: none).
    pub curriculum: f64,
    /// PushT only: the variant whose instances are trained on: `fixed`, `random`, or `mixed`
    /// (half each; the goal is in the observation, so one model serves both).
    pub variant: String,
    /// Hindsight relabelling: relabelled copies per transition ("future" goals; 0: off; only
    /// for tasks with a goal in the observation).
    pub her_k: usize,
    /// Actor hidden sizes.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden sizes.
    pub critic_hidden: Vec<usize>,
    /// LayerNorm after every hidden layer of the critics (as in RLPD and ManiSkill's SAC: it
    /// keeps the critic from extrapolating wildly on actions the data does not cover, which
    /// demonstrations make likely).
    pub critic_layer_norm: bool,
    /// SAC hyper-parameters.
    pub sac: SacHyper,
    /// A CSV row every this many transitions.
    pub log_every: u64,
    /// A resumable checkpoint every this many transitions (0: only at the end).
    pub checkpoint_every: u64,
    /// Test instances evaluated at the end (0: none).
    pub eval_episodes: usize,
    /// Warm start: a model (safetensors with its card, of this task and these shapes) the
    /// networks start from; the target critics start as its critics. `None`: fresh networks.
    pub init: Option<PathBuf>,
    /// Demonstration files (`pachs-demos`, [`demos`](super::demos)) loaded into the demonstration buffer at
    /// the start (e.g. the hand-made proposer's PACHS solutions: `pachs demos`).
    pub demos: Vec<PathBuf>,
    /// Capacity of the demonstration buffer (a ring: the oldest go first).
    pub demo_capacity: usize,
    /// Fraction of every minibatch drawn from the demonstration buffer once it holds any
    /// (RLPD's symmetric sampling: 0.5); the rest comes from the online replay.
    pub demo_ratio: f64,
    /// Search distillation: PACHS with the current networks on training instances every so
    /// often, its solutions into the demonstration buffer.
    pub distill: DistillConfig,
    /// PushT only: the state-key lattice's position cell of the run's instances, metres
    /// (`None`: the domain's, 0.01). Only the distillation searches read it; the shipped
    /// PushT models were distilled on the lattice of their day, 5 mm and 3 degrees.
    pub key_resolution: Option<f64>,
    /// PushT only: the lattice's yaw cell, radians (`None`: the domain's, 2 pi / 60).
    pub yaw_resolution: Option<f64>,
}

/// Search-distilled training: every `every` transitions, PACHS with the current networks plans
/// on `instances` fresh training instances (never test ids), and every solved plan, replayed
/// through its domain, goes into the demonstration buffer (and into `{name}_distilled.demos`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistillConfig {
    /// Transitions between two rounds (0: off).
    pub every: u64,
    /// Training instances searched per round.
    pub instances: usize,
    /// Edge budget of each search.
    pub budget_edges: u64,
    /// PACHS settings of the searches (threads, K, w, step cost, widening).
    pub pachs: crate::search::pachs::PachsConfig,
    /// Sampling spread of the proposals ([`crate::policy::network::NetworkProposer::with_std_scale`]).
    pub std_scale: f32,
    /// Whether the searched instances follow the training episodes' reverse curriculum (starts
    /// near the goal, `curriculum`); `false`: the task's own instance distribution. Searches from
    /// near-goal starts mostly succeed and add short plans only. PushT only (the other tasks
    /// have no curriculum; ignored there).
    pub curriculum: bool,
    /// PushT: the share of searched instances with a random goal pose (`None`: as in training).
    pub random_share: Option<f64>,
    /// Where each round's searches start: the instances' starts, or states of the current
    /// actor's own failed rollouts ([`DemoStarts::Rollout`], DAgger-style).
    pub starts: DemoStarts,
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            every: 0,
            instances: 16,
            budget_edges: 20_000,
            pachs: crate::search::pachs::PachsConfig {
                threads: 1,
                w: 5.0,
                ..Default::default()
            },
            std_scale: 1.0,
            curriculum: true,
            random_share: None,
            starts: DemoStarts::Start,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 1,
            total_steps: 100_000,
            num_envs: 8,
            env_threads: 2,
            learning_starts: 5_000,
            updates_per_step: 0.5,
            buffer_size: 300_000,
            max_episode_steps: 100,
            reward_scale: 1.0,
            collision_cost: 1.0,
            step_cost: 0.0,
            shaping: true,
            curriculum: 0.0,
            variant: "fixed".into(),
            her_k: 0,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            critic_layer_norm: false,
            sac: SacHyper::default(),
            log_every: 5_000,
            checkpoint_every: 50_000,
            eval_episodes: 100,
            init: None,
            demos: Vec::new(),
            demo_capacity: 200_000,
            demo_ratio: 0.5,
            distill: DistillConfig::default(),
            key_resolution: None,
            yaw_resolution: None,
        }
    }
}

impl TrainConfig {
    /// The defaults of a task (`toy`, `panda-shelf`, `pusht`): the shipped runs use these.
    pub fn for_task(task: &str) -> Result<TrainConfig, TrainError> {
        let base = TrainConfig::default();
        let kind: crate::domain::DomainKind = task
            .parse()
            .map_err(|_| TrainError::Config(format!("unknown task `{task}`")))?;
        Ok(match kind {
            crate::domain::DomainKind::Toy => TrainConfig {
                total_steps: 4_000,
                num_envs: 4,
                learning_starts: 500,
                updates_per_step: 0.25,
                buffer_size: 20_000,
                max_episode_steps: 40,
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                sac: SacHyper {
                    batch_size: 64,
                    ..SacHyper::default()
                },
                log_every: 500,
                checkpoint_every: 0,
                eval_episodes: 50,
                ..base
            },
            crate::domain::DomainKind::PandaShelf => TrainConfig {
                total_steps: 500_000,
                max_episode_steps: 100,
                collision_cost: 1.0,
                step_cost: 0.05,
                // Hindsight relabelling: the first run without it reached 7% success in 150k
                // steps; on the toy domain it takes the default short run from 74% to 98% (`pachs train --domain toy --config` with `{"her_k": 4}`).
                her_k: 4,
                buffer_size: 1_000_000,
                updates_per_step: 0.5,
                ..base
            },
            crate::domain::DomainKind::Pusht => TrainConfig {
                total_steps: 500_000,
                max_episode_steps: 200,
                reward_scale: 0.1,
                collision_cost: 5.0,
                updates_per_step: 0.5,
                // Half of the training episodes start near the goal (a reverse curriculum).
                curriculum: 0.5,
                // Pushes take 50-150 steps at a cost of 1-2 each: with gamma 0.99 never
                // finishing (100 per unit of step cost) would cost about as much as finishing.
                sac: SacHyper {
                    gamma: 0.995,
                    ..SacHyper::default()
                },
                ..base
            },
        })
    }

    /// Whether a distillation round runs while updates still follow it: rounds wait for
    /// `learning_starts` and the first is due at `distill.every`, and one due at `total_steps`
    /// or later comes after the last update (or never).
    pub fn distills_before_the_last_update(&self) -> bool {
        self.distill.every > 0 && self.distill.every.max(self.learning_starts) < self.total_steps
    }

    /// Demonstration rows in every minibatch (RLPD's fixed share, `batch_size * demo_ratio`),
    /// while the demonstration buffer holds any.
    pub fn demo_rows_per_batch(&self) -> usize {
        ((self.sac.batch_size as f64 * self.demo_ratio).round() as usize).min(self.sac.batch_size)
    }

    /// Rejects values that cannot train.
    pub fn check(&self) -> Result<(), TrainError> {
        let bad = |m: &str| Err(TrainError::Config(m.into()));
        if self.total_steps == 0 {
            return bad("total_steps must be positive");
        }
        if self.num_envs == 0 || self.env_threads == 0 {
            return bad("num_envs and env_threads must be positive");
        }
        if self.max_episode_steps == 0 {
            return bad("max_episode_steps must be positive");
        }
        if self.log_every == 0 {
            return bad("log_every must be positive");
        }
        if !(self.updates_per_step.is_finite() && self.updates_per_step >= 0.0) {
            return bad("updates_per_step must be finite and non-negative");
        }
        if self.buffer_size < self.sac.batch_size || self.sac.batch_size == 0 {
            return bad("buffer_size must hold at least one batch, and batch_size be positive");
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return bad("reward_scale must be positive");
        }
        if !(self.collision_cost.is_finite() && self.collision_cost >= 0.0) {
            return bad("collision_cost must be finite and non-negative");
        }
        if !(0.0..=1.0).contains(&self.curriculum) {
            return bad("curriculum must be in [0, 1]");
        }
        if !(self.step_cost.is_finite() && self.step_cost >= 0.0) {
            return bad("step_cost must be finite and non-negative");
        }
        if !["fixed", "random", "mixed"].contains(&self.variant.as_str()) {
            return bad("variant must be fixed, random or mixed");
        }
        if !(0.0..=1.0).contains(&self.demo_ratio) || self.demo_capacity == 0 {
            return bad("demo_ratio must be in [0, 1] and demo_capacity positive");
        }
        if [self.key_resolution, self.yaw_resolution]
            .iter()
            .flatten()
            .any(|r| !(r.is_finite() && *r > 0.0))
        {
            return bad("key_resolution and yaw_resolution must be finite and positive");
        }
        self.check_actor()?;
        if self.distill.every > 0 {
            self.distill.check()?;
        }
        let s = &self.sac;
        if !((0.0..1.0).contains(&s.gamma) && s.tau > 0.0 && s.tau <= 1.0) {
            return bad("gamma must be in [0, 1) and tau in (0, 1]");
        }
        if !(s.init_alpha > 0.0 && s.actor_lr > 0.0 && s.critic_lr > 0.0 && s.alpha_lr >= 0.0) {
            return bad("learning rates and the initial temperature must be positive");
        }
        if self.actor_hidden.is_empty()
            || self.critic_hidden.is_empty()
            || self.actor_hidden.contains(&0)
            || self.critic_hidden.contains(&0)
        {
            return bad("hidden sizes must be non-empty and positive");
        }
        Ok(())
    }

    /// Rejects actor-training weights that cannot train (or leave nothing training the actor).
    fn check_actor(&self) -> Result<(), TrainError> {
        let bad = |m: &str| Err(TrainError::Config(m.into()));
        if !(self.sac.bc_weight.is_finite() && self.sac.bc_weight >= 0.0) {
            return bad("sac.bc_weight must be finite and non-negative");
        }
        if !(self.sac.actor_sac_weight.is_finite() && self.sac.actor_sac_weight >= 0.0) {
            return bad("sac.actor_sac_weight must be finite and non-negative");
        }
        if self.sac.actor_sac_weight == 0.0
            && (self.sac.bc_weight == 0.0
                || self.demo_rows_per_batch() == 0
                || (self.demos.is_empty() && !self.distills_before_the_last_update()))
        {
            return bad(
                "sac.actor_sac_weight 0 trains the actor by behaviour cloning alone: it needs \
                 sac.bc_weight above 0, at least one demonstration row per minibatch \
                 (batch_size * demo_ratio) and demonstrations (demos, or a distillation round \
                 before the last update: distill.every and learning_starts below total_steps), \
                 else nothing trains the actor",
            );
        }
        if self
            .sac
            .grad_clip
            .is_some_and(|c| !(c.is_finite() && c > 0.0))
        {
            return bad("sac.grad_clip must be finite and positive");
        }
        Ok(())
    }
}

impl DistillConfig {
    /// Rejects distillation settings that cannot run (checked only when `every > 0`).
    fn check(&self) -> Result<(), TrainError> {
        let bad = |m: &str| Err(TrainError::Config(m.into()));
        if self.instances == 0 || self.budget_edges == 0 {
            return bad("distill.instances and distill.budget_edges must be positive");
        }
        if !(self.std_scale.is_finite() && self.std_scale > 0.0) {
            return bad("distill.std_scale must be finite and positive");
        }
        if self.random_share.is_some_and(|r| !(0.0..=1.0).contains(&r)) {
            return bad("distill.random_share must be in [0, 1]");
        }
        self.pachs
            .validate()
            .map_err(|e| TrainError::Config(format!("distill.pachs: {e}")))?;
        self.starts
            .check()
            .map_err(|e| TrainError::Config(format!("distill.starts: {e}")))?;
        Ok(())
    }
}

/// Options of [`train`](super::train) that are not part of the run's identity.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Output directory: `{name}.safetensors` (+ card `{name}.json`), `{name}_log.csv` and the
    /// checkpoint directory `{name}.checkpoint/` (`pachs train` adds the curves,
    /// `{name}_curves.svg`, drawn from the log).
    pub out: PathBuf,
    /// Base name of the outputs.
    pub name: String,
    /// Resume from `out/checkpoint` if it exists.
    pub resume: bool,
    /// Where progress goes (`None`: nowhere; [`EvalLines`](super::EvalLines): the evaluation
    /// lines on stderr; the command line's indicatif bar).
    pub progress: Option<std::sync::Arc<dyn super::TrainProgress>>,
    /// The device (plain; autodiff is added).
    pub device: Device,
    /// Its name for the card.
    pub device_name: String,
    /// Extra provenance for the card (command line, machine).
    pub provenance: std::collections::BTreeMap<String, serde_json::Value>,
}
