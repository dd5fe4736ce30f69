//! SAC training in Burn (autodiff), so the shipped models are made by this crate, reproducibly.
//!
//! * [`learner`]: the SAC update (twin Q with Polyak targets, automatic entropy tuning);
//! * [`replay`]: the replay buffer;
//! * [`tasks`]: what is trained on (instance distributions, held-out test sets, shaping);
//! * [`curves`]: the CSV log and the SVG plot of return and success against steps;
//! * [`eval`]: single-rollout success on the test set and the critic's rank correlation with
//!   realised costs.
//!
//! ## Rewards that keep the critic a heuristic
//!
//! The reward is the negated step cost the search accumulates in `g` (the domain's
//! [`Transition::cost`](crate::domain::Transition)), the episode terminates at the goal, and an
//! invalid edge (collision, leaving the workspace) terminates it with `collision_cost`. The only
//! shaping is potential-based, `r + gamma * Phi(s') - Phi(s)` with `Phi(terminal) = 0`, which
//! keeps the optimal policy and makes the critic learn `Q - Phi(s)`; the model card records the
//! potential, the reward scale (`q_scale = 1 / reward_scale`) and the sign, and
//! [`NetworkProposer`](crate::policy::network::NetworkProposer) turns the network's output back
//! into a cost-to-go: `-(Q * q_scale) - Phi(obs)`. Q is discounted (`gamma` in the card), so it
//! approximates the realised cost from below on long horizons.
//!
//! A discounted cost-minimiser may prefer never reaching the goal: never finishing costs at most
//! `c / (1 - gamma)` for a per-step cost `c`, and nothing at all where the step cost vanishes with
//! the action (the Panda's joint-space length). So the Panda run adds a time cost
//! (`step_cost` per step, recorded in the card: its critic estimates cost plus that), and the
//! PushT run, whose pushes take 50-150 steps of cost 1-2, uses `gamma = 0.995`.

mod bar;
pub mod curves;
pub mod demos;
pub mod eval;
pub mod learner;
pub mod replay;
pub mod tasks;

use crate::domain::Domain;
use crate::policy::sac::{SacConfig, SacModel};
use crate::policy::weights::{self, Layout, ModelCard, ObsNorm, Potential, QSign};
use burn::tensor::Device;
use learner::{act, Learner, LearnerState, SacHyper, UpdateInfo};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use replay::{Batch, ReplayBuffer, Transition};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tasks::Task;

/// Everything a training run depends on (written into the model card).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of everything (network initialisation is Burn's and not seeded by this).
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
    /// Demonstration files (`pachs-demos`, [`demos`]) loaded into the demonstration buffer at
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
        if self.distill.every > 0 {
            let d = &self.distill;
            if d.instances == 0 || d.budget_edges == 0 {
                return bad("distill.instances and distill.budget_edges must be positive");
            }
            if !(d.std_scale.is_finite() && d.std_scale > 0.0) {
                return bad("distill.std_scale must be finite and positive");
            }
            if d.random_share.is_some_and(|r| !(0.0..=1.0).contains(&r)) {
                return bad("distill.random_share must be in [0, 1]");
            }
            d.pachs
                .validate()
                .map_err(|e| TrainError::Config(format!("distill.pachs: {e}")))?;
            d.starts
                .check()
                .map_err(|e| TrainError::Config(format!("distill.starts: {e}")))?;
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
}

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

fn io<E: std::fmt::Display>(what: &Path) -> impl FnOnce(E) -> TrainError + '_ {
    move |e| TrainError::Io(format!("{}: {e}", what.display()))
}

/// One environment of the vector.
struct Env<D: Domain> {
    domain: D,
    state: D::State,
    raw_obs: Vec<f32>,
    steps: usize,
    cost: f64,
    rng: ChaCha8Rng,
    /// This episode so far (raw observation, action, cost, raw next observation, edge valid),
    /// kept only when hindsight relabelling is on.
    episode: Vec<EpisodeStep>,
    /// The generator as it was when this episode's instance was drawn, and the actions taken
    /// since: a checkpoint stores both, and a resumed run redraws the instance and replays the
    /// actions, so it continues exactly where the interrupted one was.
    episode_rng: RngState,
    actions: Vec<Vec<f32>>,
}

/// A ChaCha8 generator's full state (seed, stream, word position).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        RngState {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }
    fn rng(&self) -> ChaCha8Rng {
        let mut r = ChaCha8Rng::from_seed(self.seed);
        r.set_stream(self.stream);
        r.set_word_pos(self.word_pos);
        r
    }
}

/// One environment's place in its episode, as a checkpoint stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvCheckpoint {
    episode_rng: RngState,
    actions: Vec<Vec<f32>>,
}

/// One step of an episode kept for hindsight relabelling: raw observation, action, cost, raw
/// next observation, edge valid.
type EpisodeStep = (Vec<f32>, Vec<f32>, f64, Vec<f32>, bool);

/// What one environment step reports.
struct StepOut {
    transition: Transition,
    /// Hindsight-relabelled transitions of the episode that just ended.
    relabelled: Vec<Transition>,
    done: Option<(bool, f64, usize)>,
}

struct Shaper<'a> {
    potential: Option<&'a Potential>,
    norm: Option<&'a ObsNorm>,
    gamma: f32,
    reward_scale: f32,
    collision_cost: f64,
    step_cost: f64,
    max_steps: usize,
    her_k: usize,
}

impl Shaper<'_> {
    /// A demonstration step as the learner stores it: the same reward rules as an online
    /// valid step (step cost, potential, termination at the goal, scale).
    fn demo_transition(&self, d: &demos::Demos, i: usize) -> Transition {
        let (obs, action, cost, next, terminal) = d.step(i);
        let cost = cost as f64 + self.step_cost;
        let phi_next = if terminal { 0.0 } else { self.phi(next) };
        let reward = (-(cost as f32) + self.gamma * phi_next - self.phi(obs)) * self.reward_scale;
        Transition {
            obs: self.normalise(obs),
            action: action.to_vec(),
            reward,
            next_obs: self.normalise(next),
            terminal: if terminal { 1.0 } else { 0.0 },
        }
    }

    fn phi(&self, raw: &[f32]) -> f32 {
        self.potential.map_or(0.0, |p| p.phi(raw))
    }
    fn normalise(&self, raw: &[f32]) -> Vec<f32> {
        match self.norm {
            None => raw.to_vec(),
            Some(n) => raw
                .iter()
                .zip(n.mean.iter().zip(&n.std))
                .map(|(v, (m, s))| (v - m) / s)
                .collect(),
        }
    }
}

impl<D: Domain> Env<D> {
    fn new<T: Task<D = D>>(task: &T, mut rng: ChaCha8Rng) -> Self {
        let episode_rng = RngState::of(&rng);
        let domain = task.sample(&mut rng);
        let state = domain.start();
        let mut raw_obs = Vec::new();
        domain.observe(&state, &mut raw_obs);
        Env {
            domain,
            state,
            raw_obs,
            steps: 0,
            cost: 0.0,
            rng,
            episode: Vec::new(),
            episode_rng,
            actions: Vec::new(),
        }
    }

    /// The environment of a checkpoint: the episode's instance redrawn, its actions replayed.
    fn restore<T: Task<D = D>>(task: &T, c: &EnvCheckpoint, sh: &Shaper<'_>) -> Self {
        let mut env = Env::new(task, c.episode_rng.rng());
        for a in &c.actions {
            let out = env.step(task, a, sh);
            debug_assert!(out.done.is_none(), "a checkpointed episode is unfinished");
        }
        env
    }

    fn checkpoint(&self) -> EnvCheckpoint {
        EnvCheckpoint {
            episode_rng: self.episode_rng.clone(),
            actions: self.actions.clone(),
        }
    }

    /// `k` relabelled copies of every step of the finished episode ("future" strategy: the goal
    /// is what a later step of the same episode achieved), with reward and termination
    /// recomputed for that goal by the same rules.
    fn relabel<T: Task<D = D>>(&mut self, task: &T, sh: &Shaper<'_>) -> Vec<Transition> {
        let ep = std::mem::take(&mut self.episode);
        let mut out = Vec::new();
        if sh.her_k == 0 || task.achieved_goal(&self.raw_obs).is_none() {
            return out;
        }
        for t in 0..ep.len() {
            for _ in 0..sh.her_k {
                let f = self.rng.random_range(t..ep.len());
                let Some(goal) = task.achieved_goal(&ep[f].3) else {
                    continue;
                };
                let (raw, action, cost, next, valid) = &ep[t];
                let obs = task.with_goal(raw, &goal);
                let next_obs = task.with_goal(next, &goal);
                let reached = *valid
                    && task
                        .achieved_goal(next)
                        .is_some_and(|a| task.goal_reached(&a, &goal));
                let phi_next = if reached { 0.0 } else { sh.phi(&next_obs) };
                let reward =
                    (-(*cost as f32) + sh.gamma * phi_next - sh.phi(&obs)) * sh.reward_scale;
                out.push(Transition {
                    obs: sh.normalise(&obs),
                    action: action.clone(),
                    reward,
                    next_obs: sh.normalise(&next_obs),
                    terminal: if reached { 1.0 } else { 0.0 },
                });
            }
        }
        out
    }

    fn step<T: Task<D = D>>(&mut self, task: &T, action: &[f32], sh: &Shaper<'_>) -> StepOut {
        let t = self.domain.evaluate(&self.state, action);
        let phi_s = sh.phi(&self.raw_obs);
        let obs = sh.normalise(&self.raw_obs);
        let (cost, terminal, success, next_raw) = if t.valid {
            let mut next_raw = Vec::new();
            self.domain.observe(&t.next, &mut next_raw);
            let goal = self.domain.is_goal(&t.next);
            self.state = t.next;
            (t.cost, goal, goal, next_raw)
        } else {
            // An invalid edge is not taken: the state stays, at a penalty. (Terminating instead
            // would let a policy end a hopeless episode more cheaply than by wandering.)
            (sh.collision_cost, false, false, self.raw_obs.clone())
        };
        let cost = cost + sh.step_cost;
        let phi_next = if terminal { 0.0 } else { sh.phi(&next_raw) };
        let reward = (-(cost as f32) + sh.gamma * phi_next - phi_s) * sh.reward_scale;
        self.steps += 1;
        self.cost += cost;
        self.actions.push(action.to_vec());
        let transition = Transition {
            obs,
            action: action.to_vec(),
            reward,
            next_obs: sh.normalise(&next_raw),
            terminal: if terminal { 1.0 } else { 0.0 },
        };
        if sh.her_k > 0 {
            self.episode.push((
                self.raw_obs.clone(),
                action.to_vec(),
                cost,
                next_raw.clone(),
                t.valid,
            ));
        }
        self.raw_obs = next_raw;
        let mut relabelled = Vec::new();
        let done = if terminal || self.steps >= sh.max_steps {
            let report = (success, self.cost, self.steps);
            relabelled = self.relabel(task, sh);
            // The next episode: a new instance from this env's generator.
            *self = Env::new(task, self.rng.clone());
            Some(report)
        } else {
            None
        };
        StepOut {
            transition,
            relabelled,
            done,
        }
    }
}

/// One CSV row of the training log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    /// Transitions so far.
    pub step: u64,
    /// Gradient updates so far.
    pub updates: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Wall time, seconds (this process; a resumed run adds to the checkpoint's).
    pub wall_s: f64,
    /// Episodes per second over the last interval.
    pub episodes_per_s: f64,
    /// Updates per second over the last interval.
    pub updates_per_s: f64,
    /// Mean return (negated unshaped cost) of the last 100 episodes.
    pub recent_return: f64,
    /// Success rate of the last 100 episodes.
    pub recent_success: f64,
    /// Mean critic loss over the interval.
    pub q_loss: f64,
    /// Mean actor loss over the interval.
    pub actor_loss: f64,
    /// Temperature.
    pub alpha: f64,
    /// Policy entropy estimate.
    pub entropy: f64,
}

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

/// How many of `loaded` demonstration-file transitions a ring of `capacity` overwrites at the
/// start (`None` when all fit).
fn demo_overflow(loaded: u64, capacity: usize) -> Option<u64> {
    loaded.checked_sub(capacity as u64).filter(|&n| n > 0)
}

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

/// Options of [`train`] that are not part of the run's identity.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Output directory: `{name}.safetensors` (+ card `{name}.json`), `{name}_log.csv`,
    /// `{name}_curves.svg`, and the checkpoint directory `{name}.checkpoint/`.
    pub out: PathBuf,
    /// Base name of the outputs.
    pub name: String,
    /// Resume from `out/checkpoint` if it exists.
    pub resume: bool,
    /// Show the progress bar.
    pub progress: bool,
    /// The device (plain; autodiff is added).
    pub device: Device,
    /// Its name for the card.
    pub device_name: String,
    /// Extra provenance for the card (command line, machine).
    pub provenance: std::collections::BTreeMap<String, serde_json::Value>,
}

/// Where a run's weights go.
pub fn model_path(out: &Path, name: &str) -> PathBuf {
    out.join(format!("{name}.safetensors"))
}

fn card_for<T: Task>(task: &T, cfg: &TrainConfig, sac: &SacConfig) -> ModelCard {
    let (layout, version) = task.observation_layout();
    ModelCard {
        domain: task.name().into(),
        observation_layout: layout,
        observation_version: version,
        sac: sac.clone(),
        q_sign: QSign::NegatedCost,
        q_scale: 1.0 / cfg.reward_scale,
        obs_norm: task.obs_norm(),
        potential: if cfg.shaping { task.potential() } else { None },
        // A distilled model is written with the search settings it was distilled with.
        search: (cfg.distill.every > 0).then_some(weights::SearchDefaults {
            std_scale: cfg.distill.std_scale,
            step_cost: cfg.distill.pachs.step_cost,
            w: Some(cfg.distill.pachs.w),
            widen: cfg.distill.pachs.widen,
            ..Default::default()
        }),
        provenance: Default::default(),
    }
}

/// Trains a SAC model on `task`, writing the model (and its card), the log, the curves and
/// checkpoints under `opts.out`.
pub fn train<T: Task>(
    task: &T,
    cfg: &TrainConfig,
    opts: &TrainOptions,
) -> Result<TrainSummary, TrainError> {
    cfg.check()?;
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
    let probe = task.sample(&mut ChaCha8Rng::seed_from_u64(cfg.seed));
    let (od, ad) = (probe.observation_dim(), probe.action_dim());
    drop(probe);
    let sac = SacConfig {
        obs_dim: od,
        act_dim: ad,
        actor_hidden: cfg.actor_hidden.clone(),
        critic_hidden: cfg.critic_hidden.clone(),
        critic_layer_norm: cfg.critic_layer_norm,
        ..SacConfig::default()
    };
    let card = card_for(task, cfg, &sac);
    card.check()?;
    let ckpt = opts.out.join(format!("{}.checkpoint", opts.name));
    let log_path = opts.out.join(format!("{}_log.csv", opts.name));

    // Fresh or resumed state.
    let mut learner;
    let mut buffer;
    let mut progress;
    let mut log: Vec<LogRow> = Vec::new();
    let mut act_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xAC7);
    if opts.resume && ckpt.join("trainer.json").exists() {
        let text = std::fs::read_to_string(ckpt.join("trainer.json")).map_err(io(&ckpt))?;
        progress = serde_json::from_str::<Progress>(&text)
            .map_err(|e| TrainError::Io(format!("checkpoint: {e}")))?;
        // A resumed run may go on for longer (and log, checkpoint, evaluate or use threads
        // differently); everything that shapes the learning must be the same.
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
            Some(&card),
            &opts.device.clone().autodiff(),
        )?;
        let (targets, _) = weights::load(
            &ckpt.join("target.safetensors"),
            Layout::Pachs,
            Some(&card),
            &opts.device,
        )?;
        learner = Learner::from_model(
            sac.clone(),
            cfg.sac.clone(),
            &opts.device,
            model,
            Some((targets.qf1, targets.qf2)),
            cfg.seed,
        );
        learner.restore_state(progress.learner.clone());
        if ckpt.join("param_ids.json").exists() {
            learner.load_optimizers(&ckpt).map_err(TrainError::Io)?;
        }
        buffer = ReplayBuffer::load(&ckpt.join("replay.bin"), od, ad).map_err(io(&ckpt))?;
        act_rng.set_word_pos(progress.act_word_pos);
        log = curves::read_csv(&log_path).unwrap_or_default();
        log.retain(|r| r.step <= progress.step);
    } else {
        learner = match &cfg.init {
            None => Learner::new(sac.clone(), cfg.sac.clone(), &opts.device, cfg.seed),
            Some(path) => {
                let model = load_init(path, &card, &opts.device.clone().autodiff())?;
                Learner::from_model(
                    sac.clone(),
                    cfg.sac.clone(),
                    &opts.device,
                    model,
                    None,
                    cfg.seed,
                )
            }
        };
        buffer = ReplayBuffer::new(od, ad, cfg.buffer_size);
        progress = Progress {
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
    }
    let wall_before = progress.wall_s;

    let potential = card.potential.clone();
    let norm = card.obs_norm.clone();
    let shaper = Shaper {
        potential: potential.as_ref(),
        norm: norm.as_ref(),
        gamma: cfg.sac.gamma,
        reward_scale: cfg.reward_scale,
        collision_cost: cfg.collision_cost,
        step_cost: cfg.step_cost,
        max_steps: cfg.max_episode_steps,
        her_k: cfg.her_k,
    };
    // Environments: each with its own generator, derived from the seed and the env index; a
    // resumed run puts each back where the checkpoint left it (older checkpoints: fresh
    // episodes from generators that also depend on the step).
    let mut envs: Vec<Env<T::D>> = match progress.envs.take() {
        Some(saved) if saved.len() == cfg.num_envs => saved
            .iter()
            .map(|c| Env::restore(task, c, &shaper))
            .collect(),
        _ => (0..cfg.num_envs)
            .map(|i| {
                let s = cfg.seed ^ ((i as u64 + 1) << 32) ^ progress.step.wrapping_mul(0x9E37_79B9);
                Env::new(task, ChaCha8Rng::seed_from_u64(s))
            })
            .collect(),
    };

    // Demonstrations: the files named in the config (or, on resume, the checkpoint's buffer),
    // and the search-distilled ones of this run so far.
    let distilled_path = opts.out.join(format!("{}_distilled.demos", opts.name));
    let distill_log = opts.out.join(format!("{}_distill.jsonl", opts.name));
    let mut demo_buf = ReplayBuffer::new(od, ad, cfg.demo_capacity);
    let mut distilled = demos::Demos::new(
        task.name(),
        task.observation_layout(),
        od,
        ad,
        "pachs train: search distillation (PACHS with the networks of the run)",
    );
    let resumed_demos = opts.resume && ckpt.join("demos.bin").exists() && progress.step > 0;
    if resumed_demos {
        demo_buf = ReplayBuffer::load(&ckpt.join("demos.bin"), od, ad).map_err(io(&ckpt))?;
        if distilled_path.exists() {
            distilled = demos::Demos::load(&distilled_path)?;
        }
    } else {
        let mut loaded = 0u64;
        for path in &cfg.demos {
            let d = demos::Demos::load(path)?;
            let (l, v) = task.observation_layout();
            d.check_matches(task.name(), (&l, v))?;
            for i in 0..d.len() {
                demo_buf.push(&shaper.demo_transition(&d, i));
            }
            loaded += d.len() as u64;
        }
        progress.demo_file_transitions = loaded;
        // The buffer is a ring: files larger than it lose their first transitions before a
        // single update. Said at the start of the run and recorded in the card.
        if let Some(lost) = demo_overflow(progress.demo_file_transitions, cfg.demo_capacity) {
            eprintln!(
                "pachs train: the demonstration files hold {} transitions, more than \
                 demo_capacity {}: the first {lost} are overwritten before training starts \
                 (raise demo_capacity to keep them)",
                progress.demo_file_transitions, cfg.demo_capacity
            );
        }
    }
    let distill_task = task.distillation_task(&cfg.distill);
    let mut next_distill = progress
        .step
        .checked_div(cfg.distill.every)
        .map_or(u64::MAX, |n| (n + 1) * cfg.distill.every);

    let bar = bar::Bar::new(opts.progress, cfg.total_steps, task.name(), progress.step);

    let start = Instant::now();
    let mut recent: VecDeque<(bool, f64)> = std::mem::take(&mut progress.recent).into();
    let mut interval: Vec<UpdateInfo> = Vec::new();
    let (mut last_t, mut last_ep, mut last_up) = (0.0f64, progress.episodes, learner.updates());
    let mut segment_updates = 0u64;
    let mut next_log = (progress.step / cfg.log_every + 1) * cfg.log_every;
    let mut next_ckpt = progress
        .step
        .checked_div(cfg.checkpoint_every)
        .map_or(u64::MAX, |n| (n + 1) * cfg.checkpoint_every);
    let mut sample_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5A3);
    sample_rng.set_word_pos(progress.sample_word_pos);
    let mut obs_batch = Vec::with_capacity(cfg.num_envs * od);

    while progress.step < cfg.total_steps {
        // Actions for the whole vector in one actor call (random before learning starts).
        let actions: Vec<f32> = if progress.step < cfg.learning_starts {
            (0..cfg.num_envs * ad)
                .map(|_| act_rng.random_range(-1.0f32..1.0))
                .collect()
        } else {
            obs_batch.clear();
            for e in &envs {
                obs_batch.extend(shaper.normalise(&e.raw_obs));
            }
            let actor = learner.actor_snapshot();
            act(&actor, &sac, &opts.device, &obs_batch, &mut act_rng, false)
        };
        if actions.iter().any(|v| !v.is_finite()) {
            return Err(TrainError::Diverged(format!(
                "non-finite action at step {}",
                progress.step
            )));
        }
        // Step the environments on `env_threads` threads (each env owns its generator, so the
        // result does not depend on the thread count).
        let chunk = cfg.num_envs.div_ceil(cfg.env_threads);
        let outs: Vec<StepOut> = if cfg.env_threads == 1 {
            envs.iter_mut()
                .enumerate()
                .map(|(i, e)| e.step(task, &actions[i * ad..(i + 1) * ad], &shaper))
                .collect()
        } else {
            std::thread::scope(|s| {
                let handles: Vec<_> = envs
                    .chunks_mut(chunk)
                    .enumerate()
                    .map(|(c, part)| {
                        let actions = &actions;
                        let shaper = &shaper;
                        s.spawn(move || {
                            part.iter_mut()
                                .enumerate()
                                .map(|(j, e)| {
                                    let i = c * chunk + j;
                                    e.step(task, &actions[i * ad..(i + 1) * ad], shaper)
                                })
                                .collect::<Vec<_>>()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .flat_map(|h| h.join().expect("environment thread panicked"))
                    .collect()
            })
        };
        for o in outs {
            buffer.push(&o.transition);
            for r in &o.relabelled {
                buffer.push(r);
            }
            if let Some((success, cost, _)) = o.done {
                progress.episodes += 1;
                recent.push_back((success, -cost));
                if recent.len() > 100 {
                    recent.pop_front();
                }
            }
        }
        progress.step += cfg.num_envs as u64;
        bar.set_position(progress.step.min(cfg.total_steps));

        // Updates.
        if progress.step >= cfg.learning_starts && buffer.len() >= cfg.sac.batch_size {
            progress.update_credit += cfg.num_envs as f64 * cfg.updates_per_step;
            while progress.update_credit >= 1.0 {
                progress.update_credit -= 1.0;
                let bs = cfg.sac.batch_size;
                let batch = if demo_buf.is_empty() || cfg.demo_ratio == 0.0 {
                    buffer.sample(bs, &mut sample_rng)
                } else {
                    // RLPD: a fixed share of every minibatch from the demonstrations.
                    let nd = cfg.demo_rows_per_batch();
                    let d = demo_buf.sample(nd, &mut sample_rng);
                    Batch::concat(d, buffer.sample(bs - nd, &mut sample_rng))
                };
                let info = learner.update(&batch);
                if !(info.q_loss.is_finite() && info.actor_loss.is_finite()) {
                    return Err(TrainError::Diverged(format!(
                        "non-finite loss at update {}",
                        learner.updates()
                    )));
                }
                interval.push(info);
                segment_updates += 1;
            }
        }

        if progress.step >= next_log || progress.step >= cfg.total_steps {
            next_log += cfg.log_every;
            let t = start.elapsed().as_secs_f64();
            let dt = (t - last_t).max(1e-9);
            let mean = |f: &dyn Fn(&UpdateInfo) -> f32| {
                if interval.is_empty() {
                    f64::NAN
                } else {
                    interval.iter().map(|i| f(i) as f64).sum::<f64>() / interval.len() as f64
                }
            };
            let n = recent.len().max(1) as f64;
            let row = LogRow {
                step: progress.step,
                updates: learner.updates(),
                episodes: progress.episodes,
                wall_s: wall_before + t,
                episodes_per_s: (progress.episodes - last_ep) as f64 / dt,
                updates_per_s: (learner.updates() - last_up) as f64 / dt,
                recent_return: recent.iter().map(|r| r.1).sum::<f64>() / n,
                recent_success: recent.iter().filter(|r| r.0).count() as f64 / n,
                q_loss: mean(&|i| i.q_loss),
                actor_loss: mean(&|i| i.actor_loss),
                alpha: learner.alpha() as f64,
                entropy: mean(&|i| i.entropy),
            };
            bar.set_message(format!(
                "{:.1} ep/s, {:.0} upd/s, return {:.2}, success {:.0}%",
                row.episodes_per_s,
                row.updates_per_s,
                row.recent_return,
                100.0 * row.recent_success
            ));
            log.push(row);
            curves::write_csv(&log_path, &log).map_err(io(&log_path))?;
            interval.clear();
            (last_t, last_ep, last_up) = (t, progress.episodes, learner.updates());
        }
        if progress.step >= next_distill && progress.step >= cfg.learning_starts {
            next_distill += cfg.distill.every;
            let t0 = Instant::now();
            let before = distilled.len();
            let round = progress.distill_rounds;
            progress.distill_rounds += 1;
            let handle = crate::policy::Locked::new(
                crate::policy::network::NetworkProposer::new(
                    learner.snapshot(),
                    sac.clone(),
                    Some(&card),
                    crate::policy::backend::SelectedDevice {
                        device: opts.device.clone(),
                        name: "cpu (flex)",
                    },
                )
                .with_std_scale(cfg.distill.std_scale)
                .map_err(|e| TrainError::Config(e.to_string()))?,
            );
            let r = collect_demos(
                distill_task.as_ref().unwrap_or(task),
                DemoProposer::Shared(&handle),
                &CollectConfig {
                    pachs: cfg.distill.pachs.clone(),
                    budget_edges: cfg.distill.budget_edges,
                    instances: cfg.distill.instances,
                    seed: distill_seed(cfg.seed, round),
                    starts: cfg.distill.starts,
                },
                &mut distilled,
                None,
            )?;
            for i in before..distilled.len() {
                demo_buf.push(&shaper.demo_transition(&distilled, i));
            }
            if distilled.len() > before {
                distilled.save(&distilled_path)?;
            }
            let row = serde_json::json!({
                "round": round,
                "step": progress.step,
                "instances": r.instances,
                "searches": r.searches,
                "solved": r.solved,
                "rollouts_solved": r.rollouts_solved,
                "rollout_edges_evaluated": r.rollout_edges_evaluated,
                "transitions_added": distilled.len() - before,
                "demo_buffer": demo_buf.len(),
                "mean_edges_evaluated": r.edges_evaluated as f64 / r.searches.max(1) as f64,
                "wall_s": t0.elapsed().as_secs_f64(),
            });
            use std::io::Write as _;
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&distill_log)
                .and_then(|mut f| writeln!(f, "{row}"))
                .map_err(io(&distill_log))?;
            bar.println(format!(
                "distill round {round} at step {}: PACHS solved {}/{} searches on {} training instances, {} demo transitions",
                progress.step,
                r.solved,
                r.searches,
                r.instances,
                demo_buf.len()
            ));
        }
        if progress.step >= next_ckpt {
            next_ckpt += cfg.checkpoint_every;
            progress.wall_s = wall_before + start.elapsed().as_secs_f64();
            progress.learner = learner.state();
            progress.act_word_pos = act_rng.get_word_pos();
            progress.sample_word_pos = sample_rng.get_word_pos();
            progress.envs = Some(envs.iter().map(Env::checkpoint).collect());
            progress.recent = recent.iter().copied().collect();
            save_checkpoint(&ckpt, &learner, &buffer, &demo_buf, &progress)?;
        }
    }
    bar.finish_and_clear();
    progress.wall_s = wall_before + start.elapsed().as_secs_f64();
    progress.learner = learner.state();
    progress.act_word_pos = act_rng.get_word_pos();
    progress.sample_word_pos = sample_rng.get_word_pos();
    progress.envs = Some(envs.iter().map(Env::checkpoint).collect());
    progress.recent = recent.iter().copied().collect();
    if cfg.checkpoint_every > 0 {
        save_checkpoint(&ckpt, &learner, &buffer, &demo_buf, &progress)?;
    }

    // The model, evaluated, with its card.
    let model = learner.snapshot();
    let path = model_path(&opts.out, &opts.name);
    weights::save(&model, &path)?;
    let mut card = card;
    let eval = if cfg.eval_episodes > 0 {
        let proposer = crate::policy::network::NetworkProposer::new(
            model,
            sac.clone(),
            Some(&card),
            crate::policy::backend::SelectedDevice {
                device: opts.device.clone(),
                name: "cpu (flex)",
            },
        );
        let domains = task.test_set(cfg.eval_episodes);
        Some(eval::evaluate(&domains, proposer, cfg.max_episode_steps))
    } else {
        None
    };
    let secs = start.elapsed().as_secs_f64();
    let mut prov = opts.provenance.clone();
    prov.insert("trainer".into(), "pachs train (SAC, src/train)".into());
    prov.insert("config".into(), serde_json::to_value(cfg).expect("config"));
    prov.insert("steps".into(), progress.step.into());
    prov.insert("updates".into(), learner.updates().into());
    prov.insert("episodes".into(), progress.episodes.into());
    prov.insert("wall_s".into(), (progress.wall_s.round()).into());
    prov.insert("device".into(), opts.device_name.clone().into());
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
    if let Some(e) = &eval {
        prov.insert("evaluation".into(), serde_json::to_value(e).expect("eval"));
    }
    if let Some(last) = log.last() {
        prov.insert(
            "final_log_row".into(),
            serde_json::to_value(last).expect("row"),
        );
    }
    card.provenance = prov;
    card.save(&ModelCard::path_for(&path))?;
    let svg = opts.out.join(format!("{}_curves.svg", opts.name));
    // The curves' SVG needs plotters (the `cli` feature); the CSV log is written either way.
    #[cfg(feature = "cli")]
    curves::plot(&svg, &log, task.name()).map_err(io(&svg))?;
    #[cfg(not(feature = "cli"))]
    let _ = &svg;
    Ok(TrainSummary {
        steps: progress.step,
        updates: learner.updates(),
        episodes: progress.episodes,
        wall_s: progress.wall_s,
        updates_per_s: segment_updates as f64 / secs.max(1e-9),
        log,
        weights: path,
        eval,
    })
}

/// `n` transitions of uniformly random actions on `task`, with the rewards and observations the
/// trainer would store (its shaping, normalisation, termination and hindsight rules, so with
/// `her_k > 0` up to `n * (1 + her_k)` transitions): a fixed data set for measuring a critic.
pub fn random_transitions<T: Task>(
    task: &T,
    cfg: &TrainConfig,
    n: usize,
    seed: u64,
) -> ReplayBuffer {
    let potential = if cfg.shaping { task.potential() } else { None };
    let norm = task.obs_norm();
    let shaper = Shaper {
        potential: potential.as_ref(),
        norm: norm.as_ref(),
        gamma: cfg.sac.gamma,
        reward_scale: cfg.reward_scale,
        collision_cost: cfg.collision_cost,
        step_cost: cfg.step_cost,
        max_steps: cfg.max_episode_steps,
        her_k: cfg.her_k,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = Env::new(task, ChaCha8Rng::seed_from_u64(seed ^ 0xE));
    let (od, ad) = (env.domain.observation_dim(), env.domain.action_dim());
    let mut buffer = ReplayBuffer::new(od, ad, (n * (1 + cfg.her_k)).max(1));
    for _ in 0..n {
        let a: Vec<f32> = (0..ad).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let out = env.step(task, &a, &shaper);
        buffer.push(&out.transition);
        for r in &out.relabelled {
            buffer.push(r);
        }
    }
    buffer
}

fn save_checkpoint(
    dir: &Path,
    learner: &Learner,
    buffer: &ReplayBuffer,
    demo_buf: &ReplayBuffer,
    progress: &Progress,
) -> Result<(), TrainError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    weights::save(&learner.snapshot(), &dir.join("online.safetensors"))?;
    weights::save(&learner.target_snapshot(), &dir.join("target.safetensors"))?;
    learner.save_optimizers(dir).map_err(TrainError::Io)?;
    buffer.save(&dir.join("replay.bin")).map_err(io(dir))?;
    demo_buf.save(&dir.join("demos.bin")).map_err(io(dir))?;
    let text = serde_json::to_string_pretty(progress).expect("progress");
    std::fs::write(dir.join("trainer.json"), text).map_err(io(dir))
}

/// The networks of a warm start: `path`'s card must be of the run's task, shapes, reward scale,
/// potential and observation normalisation (the critic's values mean the same thing).
fn load_init(path: &Path, card: &ModelCard, device: &Device) -> Result<SacModel, TrainError> {
    let init = ModelCard::load(&ModelCard::path_for(path))?;
    let same_shapes = init.sac.obs_dim == card.sac.obs_dim
        && init.sac.act_dim == card.sac.act_dim
        && init.sac.actor_hidden == card.sac.actor_hidden
        && init.sac.critic_hidden == card.sac.critic_hidden
        && init.sac.critic_layer_norm == card.sac.critic_layer_norm;
    if init.domain != card.domain
        || init.observation_layout != card.observation_layout
        || init.observation_version != card.observation_version
        || !same_shapes
        || init.q_scale != card.q_scale
        || init.potential != card.potential
        || init.obs_norm != card.obs_norm
    {
        return Err(TrainError::Config(format!(
            "init model {} does not match this run (domain, observation layout, network shapes, q_scale, potential and obs_norm must agree)",
            path.display()
        )));
    }
    let (m, _) = weights::load(path, Layout::Pachs, Some(&init), device)?;
    Ok(m)
}

/// The seed of distillation round `round`'s training instances.
fn distill_seed(seed: u64, round: u64) -> u64 {
    crate::search::mix_seed(seed ^ 0xD157_111E, round)
}

/// Makes the proposer of one instance (e.g. a hand-made proposer with the instance's field).
pub type ProposerFactory<D> = dyn Fn(&D) -> Result<Box<dyn crate::policy::ProposerHandle>, String>;

/// Where a demonstration search gets its actions.
pub enum DemoProposer<'a, D> {
    /// One proposer for every instance (a network).
    Shared(&'a dyn crate::policy::ProposerHandle),
    /// A proposer made for each instance.
    PerInstance(&'a ProposerFactory<D>),
}

/// Where the searches of [`collect_demos`] start on each training instance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DemoStarts {
    /// One search from the instance's own start.
    #[default]
    Start,
    /// DAgger-style relabelling of the deployed policy's own states (Ross et al., 2011): the
    /// proposer's mean-action rollout (at most `horizon` steps) runs from the instance's start
    /// first. When it reaches the goal, nothing is searched (the policy needs no correction
    /// there). When it fails, `per_instance` searches start from states spaced evenly along its
    /// prefix that ends closest to the goal, the last one at that closest state (where the
    /// policy went wrong), so the solutions teach the actions from the states the policy
    /// actually reaches rather than only from the search's own.
    Rollout {
        /// Searches per failed rollout (at least 1).
        per_instance: usize,
        /// Most rollout steps (at least 1).
        horizon: usize,
    },
}

impl DemoStarts {
    /// Refuses a zero count or horizon.
    pub fn check(&self) -> Result<(), TrainError> {
        match *self {
            DemoStarts::Rollout {
                per_instance,
                horizon,
            } if per_instance == 0 || horizon == 0 => Err(TrainError::Config(
                "demonstration starts from rollouts need per_instance and horizon >= 1".into(),
            )),
            _ => Ok(()),
        }
    }

    /// The indices into a rollout prefix of `len` states (`len >= 1`) that searches start
    /// from: `per_instance` evenly spaced, the last at `len - 1`, increasing, no repeats (fewer
    /// when the prefix is short; `[0]` for a prefix of the start alone).
    pub fn indices(per_instance: usize, len: usize) -> Vec<usize> {
        let (n, m) = (per_instance.max(1), len.saturating_sub(1));
        let mut idx: Vec<usize> = (1..=n).map(|j| (m * j + n / 2) / n).collect();
        idx.dedup();
        idx
    }
}

/// What [`collect_demos`] runs.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectConfig {
    /// The PACHS settings of every search.
    pub pachs: crate::search::pachs::PachsConfig,
    /// Edge budget of each search.
    pub budget_edges: u64,
    /// Training instances drawn.
    pub instances: usize,
    /// Seed of the instance draw.
    pub seed: u64,
    /// Where the searches start.
    pub starts: DemoStarts,
}

impl Default for CollectConfig {
    fn default() -> Self {
        CollectConfig {
            pachs: crate::search::pachs::PachsConfig::default(),
            budget_edges: 100_000,
            instances: 200,
            seed: 0,
            starts: DemoStarts::Start,
        }
    }
}

/// What [`collect_demos`] did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CollectReport {
    /// Training instances drawn.
    pub instances: usize,
    /// Searches run (one per instance from the start; per failed rollout with
    /// [`DemoStarts::Rollout`]).
    pub searches: usize,
    /// Searches solved (their plans were added).
    pub solved: usize,
    /// With [`DemoStarts::Rollout`]: rollouts that reached the goal themselves (nothing searched).
    pub rollouts_solved: usize,
    /// With [`DemoStarts::Rollout`]: states of failed rollouts the domain refused as a start
    /// (not searched).
    pub starts_refused: usize,
    /// Transitions added.
    pub transitions: usize,
    /// Edges evaluated by the searches.
    pub edges_evaluated: u64,
    /// Edges evaluated by the rollouts ([`DemoStarts::Rollout`]).
    pub rollout_edges_evaluated: u64,
    /// Wall seconds.
    pub wall_s: f64,
}

/// Runs PACHS on `cfg.instances` training instances of `task` (drawn from `cfg.seed`; never
/// test ids), from where `cfg.starts` says, and appends every solved plan, replayed through its
/// domain, to `out`.
pub fn collect_demos<T: Task>(
    task: &T,
    proposer: DemoProposer<'_, T::D>,
    cfg: &CollectConfig,
    out: &mut demos::Demos,
    on_instance: Option<&dyn Fn()>,
) -> Result<CollectReport, TrainError> {
    use crate::domain::execution::Rooted;
    cfg.starts.check()?;
    if cfg.budget_edges == 0 {
        return Err(TrainError::Config(
            "demonstration searches need an edge budget >= 1".into(),
        ));
    }
    let planner = crate::search::pachs::Pachs::new(cfg.pachs.clone())
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let search_err = |e: crate::search::SearchError| TrainError::Search(e.to_string());
    let t0 = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut r = CollectReport {
        instances: cfg.instances,
        ..CollectReport::default()
    };
    let budget = crate::search::Budget::edges(cfg.budget_edges);
    for _ in 0..cfg.instances {
        let domain = task.sample(&mut rng);
        let made;
        let p: &dyn crate::policy::ProposerHandle = match &proposer {
            DemoProposer::Shared(p) => *p,
            DemoProposer::PerInstance(make) => {
                made = make(&domain).map_err(TrainError::Search)?;
                made.as_ref()
            }
        };
        match cfg.starts {
            DemoStarts::Start => search_into(&planner, &domain, p, &budget, &mut r, out)?,
            DemoStarts::Rollout {
                per_instance,
                horizon,
            } => {
                let ro = crate::search::rollout::SingleRollout::new(
                    crate::search::rollout::SingleRolloutConfig { horizon },
                )
                .map_err(search_err)?
                .plan(&domain, p, &crate::search::Budget::edges(horizon as u64))
                .map_err(search_err)?;
                r.rollout_edges_evaluated += ro.stats.edges_evaluated;
                if ro.outcome.is_solved() {
                    r.rollouts_solved += 1;
                } else {
                    let states = &ro.outcome.plan().states;
                    for i in DemoStarts::indices(per_instance, states.len()) {
                        // States of a rollout passed its edges' checks; one the domain still
                        // refuses as a start (e.g. on the goal) is skipped.
                        let Ok(rooted) = Rooted::new(&domain, states[i].clone()) else {
                            r.starts_refused += 1;
                            continue;
                        };
                        search_into(&planner, &rooted, p, &budget, &mut r, out)?;
                    }
                }
            }
        }
        if let Some(f) = on_instance {
            f();
        }
    }
    r.wall_s = t0.elapsed().as_secs_f64();
    Ok(r)
}

/// One demonstration search in `domain`; a solved plan goes, replayed, into `out`.
fn search_into<D: Domain>(
    planner: &crate::search::pachs::Pachs,
    domain: &D,
    proposer: &dyn crate::policy::ProposerHandle,
    budget: &crate::search::Budget,
    r: &mut CollectReport,
    out: &mut demos::Demos,
) -> Result<(), TrainError> {
    let report = planner
        .plan(domain, proposer, budget)
        .map_err(|e| TrainError::Search(e.to_string()))?;
    r.searches += 1;
    r.edges_evaluated += report.stats.edges_evaluated;
    if report.outcome.is_solved() {
        r.solved += 1;
        r.transitions += out.push_plan(domain, report.outcome.plan())?;
    }
    Ok(())
}

/// Loads a model with its card for evaluation.
pub fn load_model(
    path: &Path,
    device: &Device,
) -> Result<(SacModel, SacConfig, ModelCard), TrainError> {
    let card = ModelCard::load(&ModelCard::path_for(path))?;
    let (m, c) = weights::load(path, Layout::Pachs, Some(&card), device)?;
    Ok((m, c, card))
}
