//! The model card of a run (its networks' shapes, reward scale, potential and observation
//! normalisation), the warm start that must match it, and the run's networks as a proposer.

use super::config::TrainConfig;
use super::error::TrainError;
use super::tasks::Task;
use crate::domain::Domain;
use crate::policy::backend::SelectedDevice;
use crate::policy::network::NetworkProposer;
use crate::policy::sac::{SacConfig, SacModel};
use crate::policy::weights::{self, Layout, ModelCard, QSign};
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// What a run's networks are: the observation and action sizes of the task, the SAC shapes,
/// and the model card the weights are written with.
pub(super) struct Setup {
    /// Observation size.
    pub(super) od: usize,
    /// Action size.
    pub(super) ad: usize,
    /// The networks' shapes.
    pub(super) sac: SacConfig,
    /// The card (provenance empty until the run finishes).
    pub(super) card: ModelCard,
}

impl Setup {
    /// The networks of `cfg` on `task` (sizes read from one instance drawn from the seed),
    /// with a checked card.
    pub(super) fn new<T: Task>(task: &T, cfg: &TrainConfig) -> Result<Setup, TrainError> {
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
        Ok(Setup { od, ad, sac, card })
    }

    /// `model` as a proposer with this card on `device` (the trainer's CPU backend).
    pub(super) fn proposer(&self, model: SacModel, device: &Device) -> NetworkProposer {
        NetworkProposer::new(
            model,
            self.sac.clone(),
            Some(&self.card),
            SelectedDevice {
                device: device.clone(),
                name: "cpu (flex)",
            },
        )
    }
}

/// The card of `cfg`'s networks on `task`: observation layout, reward scale and sign, shaping
/// potential, normalisation, and the search settings a distilled model was distilled with.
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

/// The networks of a warm start: `path`'s card must be of the run's task, shapes, reward scale,
/// potential and observation normalisation (the critic's values mean the same thing).
pub(super) fn load_init(
    path: &Path,
    card: &ModelCard,
    device: &Device,
) -> Result<SacModel, TrainError> {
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

/// Where a run's weights go.
pub fn model_path(out: &Path, name: &str) -> PathBuf {
    out.join(format!("{name}.safetensors"))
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

/// Which source the run was trained from, for its card: `git_commit` (`git rev-parse HEAD` in
/// `dir`) and `git_dirty` (whether tracked files differ from that commit, `git status
/// --porcelain --untracked-files=no`); empty outside a git checkout or without git.
pub fn git_provenance(dir: &Path) -> std::collections::BTreeMap<String, serde_json::Value> {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let mut out = std::collections::BTreeMap::new();
    let Some(commit) = git(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty()) else {
        return out;
    };
    out.insert("git_commit".into(), serde_json::json!(commit));
    if let Some(status) = git(&["status", "--porcelain", "--untracked-files=no"]) {
        out.insert("git_dirty".into(), serde_json::json!(!status.is_empty()));
    }
    out
}
