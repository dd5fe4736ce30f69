//! The SAC actor (tanh-squashed Gaussian) and twin-Q critic in Burn, as SAC trainers define
//! them, so that models trained elsewhere load unchanged.
//!
//! * Actor: an MLP (ReLU) to a mean head and a log-std head; the log-std is bounded to
//!   `[log_std_min, log_std_max]` by `min + (max - min) * (tanh(x) + 1) / 2` (CleanRL's and
//!   ManiSkill's form, default [-5, 2]); actions are `tanh(mean + std * eps) * scale + bias`,
//!   and the mean action is `tanh(mean) * scale + bias`.
//! * Critic: two Q networks on `concat(obs, action)` (ReLU, optional LayerNorm after each
//!   hidden layer, as ManiSkill's newer critics have).
//! * [`SacModel::propose`]: observations `[B, obs]` to actions `[B, K, act]` and the cost-to-go
//!   `[B, K]` in one batched forward of the actor and of both critics. The Gaussian noise is drawn
//!   on the CPU from the per-observation seeds and uploaded, so samples are identical on every
//!   backend and independent of how observations were batched.
//!
//! Burn 0.22 keeps the backend in the [`Device`]: the same code runs on `Device::flex()` (CPU)
//! or `Device::wgpu(..)`.

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Shapes and constants of a SAC model (the part of the model card the networks need).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SacConfig {
    /// Observation length.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Hidden sizes of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden sizes of each Q network.
    pub critic_hidden: Vec<usize>,
    /// LayerNorm after each hidden layer of the Q networks.
    pub critic_layer_norm: bool,
    /// Lower bound of the log-std.
    pub log_std_min: f32,
    /// Upper bound of the log-std.
    pub log_std_max: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            obs_dim: 0,
            act_dim: 0,
            actor_hidden: vec![256, 256, 256],
            critic_hidden: vec![256, 256, 256],
            critic_layer_norm: false,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }
}

/// The actor.
#[derive(Module, Debug)]
pub struct Actor {
    /// Hidden layers.
    pub hidden: Vec<Linear>,
    /// Mean head.
    pub mean: Linear,
    /// Log-std head.
    pub log_std: Linear,
    /// Action scale (per dimension).
    pub action_scale: Param<Tensor<1>>,
    /// Action bias (per dimension).
    pub action_bias: Param<Tensor<1>>,
}

/// One Q network.
#[derive(Module, Debug)]
pub struct QNet {
    /// Hidden layers.
    pub hidden: Vec<Linear>,
    /// LayerNorms after the hidden layers (empty when the model has none).
    pub norms: Vec<LayerNorm>,
    /// Output layer (one value).
    pub out: Linear,
}

/// Actor and twin critic.
#[derive(Module, Debug)]
pub struct SacModel {
    /// The actor.
    pub actor: Actor,
    /// First Q network.
    pub qf1: QNet,
    /// Second Q network.
    pub qf2: QNet,
}

fn mlp(input: usize, hidden: &[usize], device: &Device) -> (Vec<Linear>, usize) {
    let mut layers = Vec::with_capacity(hidden.len());
    let mut d = input;
    for &h in hidden {
        layers.push(LinearConfig::new(d, h).init(device));
        d = h;
    }
    (layers, d)
}

impl Actor {
    fn init(cfg: &SacConfig, device: &Device) -> Self {
        let (hidden, d) = mlp(cfg.obs_dim, &cfg.actor_hidden, device);
        Actor {
            hidden,
            mean: LinearConfig::new(d, cfg.act_dim).init(device),
            log_std: LinearConfig::new(d, cfg.act_dim).init(device),
            action_scale: Param::from_tensor(Tensor::ones([cfg.act_dim], device)),
            action_bias: Param::from_tensor(Tensor::zeros([cfg.act_dim], device)),
        }
    }

    /// `(mean, log_std)` of the pre-tanh Gaussian, each `[B, act]`.
    pub fn forward(
        &self,
        obs: Tensor<2>,
        log_std_min: f32,
        log_std_max: f32,
    ) -> (Tensor<2>, Tensor<2>) {
        let mut x = obs;
        for l in &self.hidden {
            x = relu(l.forward(x));
        }
        let mean = self.mean.forward(x.clone());
        let raw = self.log_std.forward(x).tanh();
        let log_std = (raw + 1.0) * (0.5 * (log_std_max - log_std_min)) + log_std_min;
        (mean, log_std)
    }

    /// `tanh(u) * scale + bias` for pre-tanh actions `u` `[N, act]`.
    pub fn squash(&self, u: Tensor<2>) -> Tensor<2> {
        let n = u.dims()[1];
        u.tanh() * self.action_scale.val().reshape([1, n]) + self.action_bias.val().reshape([1, n])
    }
}

impl QNet {
    fn init(cfg: &SacConfig, device: &Device) -> Self {
        let (hidden, d) = mlp(cfg.obs_dim + cfg.act_dim, &cfg.critic_hidden, device);
        let norms = if cfg.critic_layer_norm {
            cfg.critic_hidden
                .iter()
                .map(|h| LayerNormConfig::new(*h).init(device))
                .collect()
        } else {
            Vec::new()
        };
        QNet {
            hidden,
            norms,
            out: LinearConfig::new(d, 1).init(device),
        }
    }

    /// `Q(obs, act)` for `x = concat(obs, act)` `[N, obs + act]`, as `[N, 1]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for (i, l) in self.hidden.iter().enumerate() {
            x = l.forward(x);
            if let Some(n) = self.norms.get(i) {
                x = n.forward(x);
            }
            x = relu(x);
        }
        self.out.forward(x)
    }
}

/// The numbers one batched proposal returns.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchOutput {
    /// Actions `[B][K][act]`.
    pub actions: Vec<f32>,
    /// `min(Q1, Q2)` `[B][K]` (the trainer's sign: a return, not yet a cost).
    pub q_min: Vec<f32>,
}

impl SacModel {
    /// A randomly initialised model (Burn's default initialisers) on `device`.
    pub fn init(cfg: &SacConfig, device: &Device) -> Self {
        SacModel {
            actor: Actor::init(cfg, device),
            qf1: QNet::init(cfg, device),
            qf2: QNet::init(cfg, device),
        }
    }

    /// `K` actions per observation and `min(Q1, Q2)` for each, in one batched forward.
    /// `req.observations` is `[B][obs_dim]` row-major; `req.seeds` one per observation; with
    /// `req.include_mean` the first action of each observation is the mean action. The
    /// Gaussian's standard deviation is multiplied by `std_scale` (1 = the policy's own spread;
    /// larger explores more; the mean action is unaffected).
    pub fn propose(
        &self,
        cfg: &SacConfig,
        device: &Device,
        req: &crate::policy::ProposeRequest<'_>,
        std_scale: f32,
    ) -> BatchOutput {
        let (obs, batch, k, include_mean, seeds) = (
            req.observations,
            req.batch,
            req.k,
            req.include_mean,
            req.seeds,
        );
        let (od, ad) = (cfg.obs_dim, cfg.act_dim);
        let obs_t = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [batch, od]), device);
        let (mean, log_std) = self
            .actor
            .forward(obs_t.clone(), cfg.log_std_min, cfg.log_std_max);
        // Row i * k + j of the expanded batch is sample j of observation i.
        let idx: Vec<i64> = (0..batch * k).map(|r| (r / k) as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [batch * k]), device);
        let mean_k = mean.select(0, idx.clone());
        let std_k = (log_std.exp() * std_scale).select(0, idx.clone());
        let eps = noise(seeds, batch, k, ad, include_mean);
        let eps = Tensor::<2>::from_data(TensorData::new(eps, [batch * k, ad]), device);
        let actions = self.actor.squash(mean_k + std_k * eps);
        let x = Tensor::cat(vec![obs_t.select(0, idx), actions.clone()], 1);
        let q = self.qf1.forward(x.clone()).min_pair(self.qf2.forward(x));
        // One readback per batch: actions and Q side by side, split on the host.
        let both = to_vec(Tensor::cat(vec![actions, q], 1));
        let mut out = BatchOutput {
            actions: Vec::with_capacity(batch * k * ad),
            q_min: Vec::with_capacity(batch * k),
        };
        for row in both.chunks_exact(ad + 1) {
            out.actions.extend_from_slice(&row[..ad]);
            out.q_min.push(row[ad]);
        }
        out
    }

    /// `min(Q1, Q2)` (trainer's sign) for given actions: `obs` `[B][obs]`, `actions` `[B][n][act]`.
    pub fn q_min(
        &self,
        cfg: &SacConfig,
        device: &Device,
        obs: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Vec<f32> {
        let obs_t =
            Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [batch, cfg.obs_dim]), device);
        let idx: Vec<i64> = (0..batch * n).map(|r| (r / n) as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [batch * n]), device);
        let act = Tensor::<2>::from_data(
            TensorData::new(actions.to_vec(), [batch * n, cfg.act_dim]),
            device,
        );
        let x = Tensor::cat(vec![obs_t.select(0, idx), act], 1);
        to_vec(self.qf1.forward(x.clone()).min_pair(self.qf2.forward(x)))
    }

    /// The actor's mean action and log-std, and `Q1`, `Q2` of `action` (or of the mean action),
    /// for one observation: what `pachs inspect` prints.
    pub fn inspect(
        &self,
        cfg: &SacConfig,
        device: &Device,
        obs: &[f32],
        action: Option<&[f32]>,
    ) -> Inspection {
        let obs_t = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [1, cfg.obs_dim]), device);
        let (mean, log_std) = self
            .actor
            .forward(obs_t.clone(), cfg.log_std_min, cfg.log_std_max);
        let mean_action = self.actor.squash(mean.clone());
        let act = match action {
            Some(a) => {
                Tensor::<2>::from_data(TensorData::new(a.to_vec(), [1, cfg.act_dim]), device)
            }
            None => mean_action.clone(),
        };
        let x = Tensor::cat(vec![obs_t, act.clone()], 1);
        Inspection {
            mean_action: to_vec(mean_action),
            pre_tanh_mean: to_vec(mean),
            log_std: to_vec(log_std),
            action: to_vec(act),
            q1: to_vec(self.qf1.forward(x.clone()))[0],
            q2: to_vec(self.qf2.forward(x))[0],
        }
    }
}

/// The standard-normal noise of a proposal, `[batch][k][act]`: observation `i`'s from a ChaCha8
/// stream seeded with `seeds[i]` (so it does not depend on batching), zeros for the mean action
/// (`include_mean`: the first of the `k`). Every backend samples from this.
pub fn noise(seeds: &[u64], batch: usize, k: usize, ad: usize, include_mean: bool) -> Vec<f32> {
    let mut eps = Vec::with_capacity(batch * k * ad);
    for seed in seeds.iter().take(batch) {
        let mut rng = ChaCha8Rng::seed_from_u64(*seed);
        for j in 0..k {
            for _ in 0..ad {
                let e: f32 = StandardNormal.sample(&mut rng);
                eps.push(if include_mean && j == 0 { 0.0 } else { e });
            }
        }
    }
    eps
}

/// What [`SacModel::inspect`] returns.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Inspection {
    /// `tanh(mean) * scale + bias`.
    pub mean_action: Vec<f32>,
    /// The Gaussian's mean before tanh.
    pub pre_tanh_mean: Vec<f32>,
    /// The bounded log-std.
    pub log_std: Vec<f32>,
    /// The action Q was evaluated at.
    pub action: Vec<f32>,
    /// Q1 (trainer's sign).
    pub q1: f32,
    /// Q2 (trainer's sign).
    pub q2: f32,
}

/// A tensor's values as `f32`, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 tensor data")
}
