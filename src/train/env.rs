//! The vector of environments the trainer steps: each draws its instances from its own
//! generator, turns every step into the transition the learner stores (the [`Shaper`]'s reward
//! and observation rules, hindsight relabelling), and can be checkpointed mid-episode and put
//! back exactly where it was.

use super::config::TrainConfig;
use super::demos;
use super::replay::{ReplayBuffer, Transition};
use super::tasks::Task;
use crate::domain::Domain;
use crate::policy::weights::{ObsNorm, Potential};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One environment of the vector.
pub(super) struct Env<D: Domain> {
    domain: D,
    state: D::State,
    /// The current raw observation (unnormalised).
    pub(super) raw_obs: Vec<f32>,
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
pub(super) struct StepOut {
    /// The step's transition.
    pub(super) transition: Transition,
    /// Hindsight-relabelled transitions of the episode that just ended.
    pub(super) relabelled: Vec<Transition>,
    /// When the episode ended: success, its unshaped cost and its length.
    pub(super) done: Option<(bool, f64, usize)>,
}

/// The reward and observation rules of stored transitions: shaping potential, normalisation,
/// costs, time limit and hindsight relabelling.
pub(super) struct Shaper {
    potential: Option<Potential>,
    norm: Option<ObsNorm>,
    gamma: f32,
    reward_scale: f32,
    collision_cost: f64,
    step_cost: f64,
    max_steps: usize,
    her_k: usize,
}

impl Shaper {
    /// The rules of `cfg` with the given potential and normalisation (the model card's).
    pub(super) fn new(
        cfg: &TrainConfig,
        potential: Option<Potential>,
        norm: Option<ObsNorm>,
    ) -> Self {
        Shaper {
            potential,
            norm,
            gamma: cfg.sac.gamma,
            reward_scale: cfg.reward_scale,
            collision_cost: cfg.collision_cost,
            step_cost: cfg.step_cost,
            max_steps: cfg.max_episode_steps,
            her_k: cfg.her_k,
        }
    }

    /// A demonstration step as the learner stores it: the same reward rules as an online
    /// valid step (step cost, potential, termination at the goal, scale).
    pub(super) fn demo_transition(&self, d: &demos::Demos, i: usize) -> Transition {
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
        self.potential.as_ref().map_or(0.0, |p| p.phi(raw))
    }
    pub(super) fn normalise(&self, raw: &[f32]) -> Vec<f32> {
        match &self.norm {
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
    pub(super) fn new<T: Task<D = D>>(task: &T, mut rng: ChaCha8Rng) -> Self {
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
    pub(super) fn restore<T: Task<D = D>>(task: &T, c: &EnvCheckpoint, sh: &Shaper) -> Self {
        let mut env = Env::new(task, c.episode_rng.rng());
        for a in &c.actions {
            let out = env.step(task, a, sh);
            debug_assert!(out.done.is_none(), "a checkpointed episode is unfinished");
        }
        env
    }

    pub(super) fn checkpoint(&self) -> EnvCheckpoint {
        EnvCheckpoint {
            episode_rng: self.episode_rng.clone(),
            actions: self.actions.clone(),
        }
    }

    /// `k` relabelled copies of every step of the finished episode ("future" strategy: the goal
    /// is what a later step of the same episode achieved), with reward and termination
    /// recomputed for that goal by the same rules.
    fn relabel<T: Task<D = D>>(&mut self, task: &T, sh: &Shaper) -> Vec<Transition> {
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

    pub(super) fn step<T: Task<D = D>>(
        &mut self,
        task: &T,
        action: &[f32],
        sh: &Shaper,
    ) -> StepOut {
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

/// The run's environments: each with its own generator, derived from the seed and the env
/// index; `saved` (a checkpoint's) puts each back where it was left (older checkpoints, or a
/// different count: fresh episodes from generators that also depend on `step`).
pub(super) fn vector<T: Task>(
    task: &T,
    cfg: &TrainConfig,
    saved: Option<Vec<EnvCheckpoint>>,
    step: u64,
    shaper: &Shaper,
) -> Vec<Env<T::D>> {
    match saved {
        Some(saved) if saved.len() == cfg.num_envs => saved
            .iter()
            .map(|c| Env::restore(task, c, shaper))
            .collect(),
        _ => (0..cfg.num_envs)
            .map(|i| {
                let s = cfg.seed ^ ((i as u64 + 1) << 32) ^ step.wrapping_mul(0x9E37_79B9);
                Env::new(task, ChaCha8Rng::seed_from_u64(s))
            })
            .collect(),
    }
}

/// Steps every environment by its `ad` entries of `actions`, on `threads` threads (each env owns
/// its generator, so the result does not depend on the thread count).
pub(super) fn step_all<T: Task>(
    envs: &mut [Env<T::D>],
    task: &T,
    actions: &[f32],
    ad: usize,
    threads: usize,
    shaper: &Shaper,
) -> Vec<StepOut> {
    let chunk = envs.len().div_ceil(threads);
    if threads == 1 {
        return envs
            .iter_mut()
            .enumerate()
            .map(|(i, e)| e.step(task, &actions[i * ad..(i + 1) * ad], shaper))
            .collect();
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = envs
            .chunks_mut(chunk)
            .enumerate()
            .map(|(c, part)| {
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
    let shaper = Shaper::new(cfg, potential, task.obs_norm());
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
