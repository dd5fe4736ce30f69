//! The SAC update (Haarnoja et al. 2018, with CleanRL's choices): twin Q networks regressed on
//! `r + gamma * (1 - terminal) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s'))` with Polyak
//! averaged target critics, the actor trained on `alpha * log pi(a|s) - min(Q1, Q2)(s, a)` by
//! the reparameterisation trick, and the temperature tuned towards a target entropy.
//!
//! The networks are the inference ones of [`crate::policy::sac`], on an autodiff device
//! (`device.autodiff()`); the target critics and the acting snapshot live on the plain device.

use crate::policy::sac::{to_vec, Actor, QNet, SacConfig, SacModel};
use crate::train::replay::Batch;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// SAC hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SacHyper {
    /// Discount.
    pub gamma: f32,
    /// Polyak factor of the target critics.
    pub tau: f32,
    /// Actor learning rate (Adam).
    pub actor_lr: f64,
    /// Critic learning rate (Adam).
    pub critic_lr: f64,
    /// Temperature learning rate (Adam on `log alpha`).
    pub alpha_lr: f32,
    /// Initial temperature.
    pub init_alpha: f32,
    /// Target entropy (`None`: `-act_dim`).
    pub target_entropy: Option<f32>,
    /// Minibatch size.
    pub batch_size: usize,
    /// Gradient clipping by norm, applied by Adam to each parameter tensor's gradient (Burn's
    /// `GradientClipping::Norm`), for all three networks (`None`: off).
    pub grad_clip: Option<f32>,
    /// Weight of a behaviour-cloning term on the actor: the mean squared difference between the
    /// actor's squashed mean action and the demonstrated action, over the demonstration rows of
    /// a minibatch ([`Batch::demo`]; 0: off).
    pub bc_weight: f32,
    /// Weight of the SAC term `alpha log pi - min Q` in the actor loss (1: plain SAC). 0 with a
    /// positive `bc_weight` trains the actor by behaviour cloning on the demonstration rows
    /// alone: the critics still learn by SAC, the temperature is held at its value (the actor
    /// no longer sees it, so tuning it would have no feedback), and a minibatch without
    /// demonstration rows leaves the actor as it is (its reported actor loss is then 0).
    pub actor_sac_weight: f32,
}

impl Default for SacHyper {
    fn default() -> Self {
        SacHyper {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 1e-3,
            alpha_lr: 1e-3,
            init_alpha: 0.2,
            target_entropy: None,
            batch_size: 256,
            grad_clip: None,
            bc_weight: 0.0,
            actor_sac_weight: 1.0,
        }
    }
}

/// Losses and temperature of one update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateInfo {
    /// Mean squared TD error of Q1 and Q2 (their mean).
    pub q_loss: f32,
    /// Actor loss.
    pub actor_loss: f32,
    /// Temperature after the update.
    pub alpha: f32,
    /// Entropy estimate `-mean log pi`.
    pub entropy: f32,
}

/// A tiny Adam for the scalar `log alpha`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScalarAdam {
    m: f32,
    v: f32,
    t: u32,
}

impl ScalarAdam {
    fn step(&mut self, x: f32, grad: f32, lr: f32) -> f32 {
        let (b1, b2) = (0.9f32, 0.999f32);
        self.t += 1;
        self.m = b1 * self.m + (1.0 - b1) * grad;
        self.v = b2 * self.v + (1.0 - b2) * grad * grad;
        let mh = self.m / (1.0 - b1.powi(self.t as i32));
        let vh = self.v / (1.0 - b2.powi(self.t as i32));
        x - lr * mh / (vh.sqrt() + 1e-8)
    }
}

/// The learner's scalar state (what a checkpoint needs besides the networks).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    /// `log alpha`.
    pub log_alpha: f32,
    /// Its optimiser.
    pub alpha_adam: ScalarAdam,
    /// Updates done.
    pub updates: u64,
    /// Seed of the reparameterisation noise, and how many words of it were used.
    pub noise_seed: u64,
    /// Word position of the noise generator.
    pub noise_word_pos: u128,
}

/// Why [`Learner::save_optimizers`] or [`Learner::load_optimizers`] failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OptimizerStateError {
    /// `param_ids.json` (or, on saving, its folder) could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file read (on saving: the folder written to).
        path: std::path::PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// `param_ids.json` is not the ids' JSON.
    #[error("param_ids.json: {0}")]
    ParamIds(serde_json::Error),
    /// `param_ids.json` lists other numbers of parameters (actor/qf1/qf2) than the networks have.
    #[error(
        "param_ids.json lists {}/{}/{} parameters, the networks have {}/{}/{}",
        .saved.0, .saved.1, .saved.2, .networks.0, .networks.1, .networks.2
    )]
    ParamCount {
        /// Actor, qf1 and qf2 parameters listed.
        saved: (usize, usize, usize),
        /// Actor, qf1 and qf2 parameters of the networks.
        networks: (usize, usize, usize),
    },
    /// An optimiser's record could not be written or read.
    #[error("{}: {error:?}", .path.display())]
    Record {
        /// The record file.
        path: std::path::PathBuf,
        /// Burn's error.
        error: burn::store::RecordError,
    },
}

/// Networks, targets and optimisers.
pub struct Learner {
    /// Shapes.
    pub cfg: SacConfig,
    /// Hyper-parameters.
    pub hp: SacHyper,
    ad: Device,
    plain: Device,
    actor: Option<Actor>,
    qf1: Option<QNet>,
    qf2: Option<QNet>,
    target1: QNet,
    target2: QNet,
    opt_actor: ModuleOptimizer,
    opt_q1: ModuleOptimizer,
    opt_q2: ModuleOptimizer,
    state: LearnerState,
    noise: ChaCha8Rng,
}

fn freeze_buffers(mut actor: Actor) -> Actor {
    actor.action_scale = actor.action_scale.set_require_grad(false);
    actor.action_bias = actor.action_bias.set_require_grad(false);
    actor
}

fn polyak_linear(target: Linear, online: &Linear, tau: f32) -> Linear {
    let w = online.weight.val();
    let b = online.bias.as_ref().map(|b| b.val());
    Linear {
        weight: target.weight.map(|t| t * (1.0 - tau) + w * tau),
        bias: match (target.bias, b) {
            (Some(t), Some(b)) => Some(t.map(|t| t * (1.0 - tau) + b * tau)),
            (t, _) => t,
        },
    }
}

fn polyak(target: QNet, online: &QNet, tau: f32) -> QNet {
    let hidden = target
        .hidden
        .into_iter()
        .zip(&online.hidden)
        .map(|(t, o)| polyak_linear(t, o, tau))
        .collect();
    let norms = target
        .norms
        .into_iter()
        .zip(&online.norms)
        .map(|(mut t, o)| {
            let g = o.gamma.val();
            t.gamma = t.gamma.map(|x| x * (1.0 - tau) + g * tau);
            if let (Some(tb), Some(ob)) = (t.beta.take(), o.beta.as_ref()) {
                let b = ob.val();
                t.beta = Some(tb.map(|x| x * (1.0 - tau) + b * tau));
            }
            t
        })
        .collect();
    QNet {
        hidden,
        norms,
        out: polyak_linear(target.out, &online.out, tau),
    }
}

/// The parameter ids of the three networks, in visiting order (what the optimiser records are
/// keyed by).
#[derive(Serialize, Deserialize)]
struct ParamIds {
    actor: Vec<u64>,
    qf1: Vec<u64>,
    qf2: Vec<u64>,
}

struct CollectIds(Vec<u64>);
impl ModuleVisitor for CollectIds {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

struct AssignIds<'a> {
    ids: &'a [u64],
    next: usize,
}
impl ModuleMapper for AssignIds<'_> {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if let Some(id) = self.ids.get(self.next) {
            param.id = ParamId::from(*id);
        }
        self.next += 1;
        param
    }
}

fn ids_of<M: Module>(m: &M) -> Vec<u64> {
    let mut v = CollectIds(Vec::new());
    m.visit(&mut v);
    v.0
}

fn set_ids<M: Module>(m: M, ids: &[u64]) -> M {
    m.map(&mut AssignIds { ids, next: 0 })
}

/// `(tanh-squashed action, log pi)` for pre-tanh Gaussian `(mean, log_std)` and noise `eps`.
fn sample_with_logp(
    actor: &Actor,
    mean: Tensor<2>,
    log_std: Tensor<2>,
    eps: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let ad = mean.dims()[1];
    let u = mean + log_std.clone().exp() * eps.clone();
    let y = u.tanh();
    let scale = actor.action_scale.val().reshape([1, ad]);
    let bias = actor.action_bias.val().reshape([1, ad]);
    let action = y.clone() * scale.clone() + bias;
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let gauss = (eps.powf_scalar(2.0) * -0.5 - log_std - half_log_2pi).sum_dim(1);
    let jac = ((y.powf_scalar(2.0).neg() + 1.0) * scale + 1e-6)
        .log()
        .sum_dim(1);
    (action, gauss - jac)
}

impl Learner {
    /// Fresh networks (Burn's default initialisation, drawn from `seed`:
    /// [`crate::policy::weights::seeded_model`]) on `device` (plain; autodiff is added here).
    pub fn new(cfg: SacConfig, hp: SacHyper, device: &Device, seed: u64) -> Self {
        let model = crate::policy::weights::seeded_model(&cfg, &device.clone().autodiff(), seed);
        Learner::from_model(cfg, hp, device, model, None, seed)
    }

    /// Continues from a model on `device.autodiff()` (load it there: its parameters are then
    /// gradient-tracking leaves), and target critics on `device` when a checkpoint has them.
    pub fn from_model(
        cfg: SacConfig,
        hp: SacHyper,
        device: &Device,
        model: SacModel,
        targets: Option<(QNet, QNet)>,
        seed: u64,
    ) -> Self {
        let ad = device.clone().autodiff();
        let (target1, target2) = match targets {
            Some((a, b)) => (a.valid(), b.valid()),
            None => (model.qf1.valid(), model.qf2.valid()),
        };
        // PyTorch's Adam epsilon (Burn's default is 1e-5).
        let clip = hp
            .grad_clip
            .map(burn::optim::grad_clipping::GradientClippingConfig::Norm);
        let adam = || {
            AdamConfig::new()
                .with_epsilon(1e-8)
                .with_grad_clipping(clip.clone())
                .init()
        };
        Learner {
            state: LearnerState {
                log_alpha: hp.init_alpha.ln(),
                alpha_adam: ScalarAdam::default(),
                updates: 0,
                noise_seed: seed,
                noise_word_pos: 0,
            },
            noise: ChaCha8Rng::seed_from_u64(seed),
            cfg,
            hp,
            plain: device.clone(),
            actor: Some(freeze_buffers(model.actor)),
            qf1: Some(model.qf1),
            qf2: Some(model.qf2),
            target1,
            target2,
            ad,
            opt_actor: adam(),
            opt_q1: adam(),
            opt_q2: adam(),
        }
    }

    /// Writes the three Adam optimisers' moments (burnpack files `opt_actor.bpk`, `opt_qf1.bpk`,
    /// `opt_qf2.bpk`) and the networks' parameter ids they are keyed by (`param_ids.json`) into
    /// `dir`, so that [`Learner::load_optimizers`] continues exactly where this learner is.
    pub fn save_optimizers(&self, dir: &Path) -> Result<(), OptimizerStateError> {
        let ids = ParamIds {
            actor: ids_of(self.actor.as_ref().expect("actor")),
            qf1: ids_of(self.qf1.as_ref().expect("qf1")),
            qf2: ids_of(self.qf2.as_ref().expect("qf2")),
        };
        std::fs::write(
            dir.join("param_ids.json"),
            serde_json::to_string(&ids).expect("ids"),
        )
        .map_err(|source| OptimizerStateError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        for (name, opt) in [
            ("opt_actor.bpk", &self.opt_actor),
            ("opt_qf1.bpk", &self.opt_q1),
            ("opt_qf2.bpk", &self.opt_q2),
        ] {
            opt.save(dir.join(name))
                .map_err(|error| OptimizerStateError::Record {
                    path: dir.join(name),
                    error,
                })?;
        }
        Ok(())
    }

    /// Restores what [`Learner::save_optimizers`] wrote: the networks take back the saved
    /// parameter ids and the optimisers their moments. An error leaves the learner unchanged.
    ///
    /// Burn 0.22 materialises the moments on `Device::default()` (the first enabled backend,
    /// GPUs first; `BURN_DEVICE` overrides) and moves them to the parameters' device at the next
    /// step: a CPU-only embedder of a build with the `wgpu` feature sets `BURN_DEVICE=flex`
    /// (as `pachs train --backend cpu` does).
    pub fn load_optimizers(&mut self, dir: &Path) -> Result<(), OptimizerStateError> {
        let text = std::fs::read_to_string(dir.join("param_ids.json")).map_err(|source| {
            OptimizerStateError::Io {
                path: dir.join("param_ids.json"),
                source,
            }
        })?;
        let ids: ParamIds = serde_json::from_str(&text).map_err(OptimizerStateError::ParamIds)?;
        let counts = (
            ids_of(self.actor.as_ref().expect("actor")).len(),
            ids_of(self.qf1.as_ref().expect("qf1")).len(),
            ids_of(self.qf2.as_ref().expect("qf2")).len(),
        );
        let saved = (ids.actor.len(), ids.qf1.len(), ids.qf2.len());
        if counts != saved {
            return Err(OptimizerStateError::ParamCount {
                saved,
                networks: counts,
            });
        }
        let load = |name: &str| {
            burn::optim::OptimizerRecord::load(dir.join(name)).map_err(|error| {
                OptimizerStateError::Record {
                    path: dir.join(name),
                    error,
                }
            })
        };
        let (ra, r1, r2) = (
            load("opt_actor.bpk")?,
            load("opt_qf1.bpk")?,
            load("opt_qf2.bpk")?,
        );
        self.actor = self.actor.take().map(|m| set_ids(m, &ids.actor));
        self.qf1 = self.qf1.take().map(|m| set_ids(m, &ids.qf1));
        self.qf2 = self.qf2.take().map(|m| set_ids(m, &ids.qf2));
        // `load_record` keeps the optimiser's own settings (epsilon, clipping).
        let take = |o: &mut ModuleOptimizer| std::mem::replace(o, AdamConfig::new().init());
        self.opt_actor = take(&mut self.opt_actor).load_record(ra);
        self.opt_q1 = take(&mut self.opt_q1).load_record(r1);
        self.opt_q2 = take(&mut self.opt_q2).load_record(r2);
        Ok(())
    }

    /// Restores the scalar state of a checkpoint.
    pub fn restore_state(&mut self, state: LearnerState) {
        self.noise = ChaCha8Rng::seed_from_u64(state.noise_seed);
        self.noise.set_word_pos(state.noise_word_pos);
        self.state = state;
    }

    /// The scalar state (for checkpoints).
    pub fn state(&self) -> LearnerState {
        LearnerState {
            noise_word_pos: self.noise.get_word_pos(),
            ..self.state.clone()
        }
    }

    /// The current temperature.
    pub fn alpha(&self) -> f32 {
        self.state.log_alpha.exp()
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.state.updates
    }

    /// The current networks on the plain device (for acting, evaluation and saving).
    pub fn snapshot(&self) -> SacModel {
        SacModel {
            actor: self.actor.as_ref().expect("actor").valid(),
            qf1: self.qf1.as_ref().expect("qf1").valid(),
            qf2: self.qf2.as_ref().expect("qf2").valid(),
        }
    }

    /// The target critics (plain device), paired with the actor for saving.
    pub fn target_snapshot(&self) -> SacModel {
        SacModel {
            actor: self.actor.as_ref().expect("actor").valid(),
            qf1: self.target1.clone(),
            qf2: self.target2.clone(),
        }
    }

    /// The actor's acting snapshot (plain device).
    pub fn actor_snapshot(&self) -> Actor {
        self.actor.as_ref().expect("actor").valid()
    }

    fn noise(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| StandardNormal.sample(&mut self.noise))
            .collect()
    }

    fn t2(&self, data: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), device)
    }

    /// Mean squared TD error of both critics on `batch` against the current targets, without
    /// updating anything (for monitoring and tests).
    pub fn td_error(&mut self, batch: &Batch) -> f32 {
        let y = self.td_target(batch);
        let (n, od, ad) = (batch.len, self.cfg.obs_dim, self.cfg.act_dim);
        let x = Tensor::cat(
            vec![
                self.t2(&batch.obs, n, od, &self.plain),
                self.t2(&batch.action, n, ad, &self.plain),
            ],
            1,
        );
        let snap = self.snapshot();
        let y = Tensor::<2>::from_data(TensorData::new(y, [n, 1]), &self.plain);
        let l1 = (snap.qf1.forward(x.clone()) - y.clone())
            .powf_scalar(2.0)
            .mean();
        let l2 = (snap.qf2.forward(x) - y).powf_scalar(2.0).mean();
        0.5 * (to_vec(l1)[0] + to_vec(l2)[0])
    }

    /// `r + gamma (1 - terminal) (min Q'(s', a') - alpha log pi(a'|s'))`, on the plain device.
    fn td_target(&mut self, batch: &Batch) -> Vec<f32> {
        let (n, od, ad) = (batch.len, self.cfg.obs_dim, self.cfg.act_dim);
        let actor = self.actor_snapshot();
        let next = self.t2(&batch.next_obs, n, od, &self.plain);
        let (mean, log_std) =
            actor.forward(next.clone(), self.cfg.log_std_min, self.cfg.log_std_max);
        let eps = self.noise(n * ad);
        let eps = self.t2(&eps, n, ad, &self.plain);
        let (a2, logp2) = sample_with_logp(&actor, mean, log_std, eps);
        let x = Tensor::cat(vec![next, a2], 1);
        let q = self
            .target1
            .forward(x.clone())
            .min_pair(self.target2.forward(x))
            - logp2 * self.alpha();
        let q = to_vec(q);
        (0..n)
            .map(|i| batch.reward[i] + self.hp.gamma * (1.0 - batch.terminal[i]) * q[i])
            .collect()
    }

    /// One SAC update on `batch`.
    pub fn update(&mut self, batch: &Batch) -> UpdateInfo {
        let (n, od, ad) = (batch.len, self.cfg.obs_dim, self.cfg.act_dim);
        // Critics.
        let y = self.td_target(batch);
        let dev = self.ad.clone();
        let obs = self.t2(&batch.obs, n, od, &dev);
        let act = self.t2(&batch.action, n, ad, &dev);
        let y = self.t2(&y, n, 1, &dev);
        let x = Tensor::cat(vec![obs.clone(), act], 1);
        let (qf1, qf2) = (self.qf1.take().expect("qf1"), self.qf2.take().expect("qf2"));
        let l1 = (qf1.forward(x.clone()) - y.clone()).powf_scalar(2.0).mean();
        let l2 = (qf2.forward(x) - y).powf_scalar(2.0).mean();
        let loss = l1 + l2;
        let q_loss = 0.5 * to_vec(loss.clone().detach())[0];
        let mut grads = loss.backward();
        let g1 = GradientsParams::from_module(&mut grads, &qf1);
        let g2 = GradientsParams::from_module(&mut grads, &qf2);
        let qf1 = self.opt_q1.step(self.hp.critic_lr, qf1, g1);
        let qf2 = self.opt_q2.step(self.hp.critic_lr, qf2, g2);

        // Actor (gradients flow through the updated critics into the action; only the actor's
        // are applied).
        let actor = self.actor.take().expect("actor");
        let (mean, log_std) =
            actor.forward(obs.clone(), self.cfg.log_std_min, self.cfg.log_std_max);
        let mean_pre = mean.clone();
        let eps = self.noise(n * ad);
        let eps = self.t2(&eps, n, ad, &dev);
        let (a_pi, logp) = sample_with_logp(&actor, mean, log_std, eps);
        let sac_on = self.hp.actor_sac_weight > 0.0;
        // The SAC term only where it counts (a zero weight must not let a NaN of the critics
        // through).
        let mut actor_loss = sac_on.then(|| {
            let x = Tensor::cat(vec![obs, a_pi], 1);
            let q_pi = qf1.forward(x.clone()).min_pair(qf2.forward(x));
            (logp.clone() * self.alpha() - q_pi).mean() * self.hp.actor_sac_weight
        });
        let nd = batch.demo.min(n);
        if nd > 0 && self.hp.bc_weight > 0.0 {
            // Behaviour cloning on the demonstration rows (they come first in the batch).
            let demo_act = self.t2(&batch.action[..nd * ad], nd, ad, &dev);
            let mean_act = actor.squash(mean_pre.slice([0..nd, 0..ad]));
            let bc = (mean_act - demo_act).powf_scalar(2.0).sum_dim(1).mean() * self.hp.bc_weight;
            actor_loss = Some(match actor_loss {
                Some(l) => l + bc,
                None => bc,
            });
        }
        let (actor, actor_loss_v) = match actor_loss {
            Some(loss) => {
                let v = to_vec(loss.clone().detach())[0];
                let mut grads = loss.backward();
                let ga = GradientsParams::from_module(&mut grads, &actor);
                (self.opt_actor.step(self.hp.actor_lr, actor, ga), v)
            }
            // Nothing trains the actor on this minibatch: no step (Adam's momentum would
            // still move it).
            None => (actor, 0.0),
        };
        let logp = to_vec(logp.detach());
        let mean_logp = logp.iter().sum::<f32>() / n as f32;

        // Temperature: d/d(log alpha) of -log_alpha * (log pi + target_entropy).
        let target_entropy = self.hp.target_entropy.unwrap_or(-(ad as f32));
        let grad = -(mean_logp + target_entropy);
        if sac_on {
            self.state.log_alpha =
                self.state
                    .alpha_adam
                    .step(self.state.log_alpha, grad, self.hp.alpha_lr);
        }
        // else the actor never sees the temperature: tuning it would have no feedback, so it
        // stays where it is (it still enters the critics' target).

        // Targets.
        let (o1, o2) = (qf1.valid(), qf2.valid());
        let tau = self.hp.tau;
        let t1 = std::mem::replace(&mut self.target1, o1.clone());
        let t2 = std::mem::replace(&mut self.target2, o2.clone());
        self.target1 = polyak(t1, &o1, tau);
        self.target2 = polyak(t2, &o2, tau);

        self.actor = Some(actor);
        self.qf1 = Some(qf1);
        self.qf2 = Some(qf2);
        self.state.updates += 1;
        UpdateInfo {
            q_loss,
            actor_loss: actor_loss_v,
            alpha: self.alpha(),
            entropy: -mean_logp,
        }
    }
}

/// Samples one action per observation from `actor` (plain device), with host noise from `rng`:
/// `tanh(mean + std * eps) * scale + bias`, or the mean action when `deterministic`.
pub fn act(
    actor: &Actor,
    cfg: &SacConfig,
    device: &Device,
    obs: &[f32],
    rng: &mut ChaCha8Rng,
    deterministic: bool,
) -> Vec<f32> {
    let n = obs.len() / cfg.obs_dim;
    let x = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [n, cfg.obs_dim]), device);
    let (mean, log_std) = actor.forward(x, cfg.log_std_min, cfg.log_std_max);
    let u = if deterministic {
        mean
    } else {
        let eps: Vec<f32> = (0..n * cfg.act_dim)
            .map(|_| StandardNormal.sample(rng))
            .collect();
        let eps = Tensor::<2>::from_data(TensorData::new(eps, [n, cfg.act_dim]), device);
        mean + log_std.exp() * eps
    };
    to_vec(actor.squash(u))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optimiser_state_that_is_missing_or_malformed_is_refused() {
        let cfg = SacConfig {
            obs_dim: 2,
            act_dim: 1,
            actor_hidden: vec![4],
            critic_hidden: vec![4],
            ..SacConfig::default()
        };
        let mut learner = Learner::new(cfg, SacHyper::default(), &Device::flex(), 0);
        let dir = std::env::temp_dir().join(format!("pachs-learner-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = learner.load_optimizers(&dir).unwrap_err();
        assert!(
            matches!(&e, OptimizerStateError::Io { path, .. } if path.ends_with("param_ids.json")),
            "{e:?}"
        );
        assert!(e
            .to_string()
            .starts_with(&format!("{}: ", dir.join("param_ids.json").display())));
        std::fs::write(dir.join("param_ids.json"), "[").unwrap();
        let e = learner.load_optimizers(&dir).unwrap_err();
        assert!(matches!(e, OptimizerStateError::ParamIds(_)), "{e:?}");
        assert!(e.to_string().starts_with("param_ids.json: "), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
