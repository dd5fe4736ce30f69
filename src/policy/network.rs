//! A [`Proposer`] backed by the Burn SAC networks.

use super::backend::{select, BackendChoice, SelectedDevice};
use super::sac::{SacConfig, SacModel};
use super::weights::{self, Layout, ModelCard, QSign, WeightsError};
use super::{PolicyError, Proposals, ProposeRequest, Proposer};
use std::path::Path;

/// Batch sizes observations are padded up to on backends that compile a kernel per shape
/// (wgpu): a few buckets instead of every size.
pub const BUCKETS: [usize; 6] = [1, 8, 32, 64, 256, 1024];

/// SAC actor + twin critic as a proposer: `K` samples per observation (the mean first when
/// asked), cost-to-go from `min(Q1, Q2)` by the model card's sign and scale.
pub struct NetworkProposer {
    model: SacModel,
    cfg: SacConfig,
    q_sign: QSign,
    q_scale: f32,
    obs_norm: Option<super::weights::ObsNorm>,
    potential: Option<super::weights::Potential>,
    device: SelectedDevice,
    pad: bool,
    name: String,
    std_scale: f32,
}

impl std::fmt::Debug for NetworkProposer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetworkProposer")
            .field("name", &self.name)
            .field("cfg", &self.cfg)
            .finish()
    }
}

impl NetworkProposer {
    /// Wraps a model. Without a card the critic is taken as trained on negated costs (scale 1).
    pub fn new(
        model: SacModel,
        cfg: SacConfig,
        card: Option<&ModelCard>,
        device: SelectedDevice,
    ) -> Self {
        let pad = device.name == "wgpu";
        NetworkProposer {
            model,
            cfg,
            q_sign: card.map_or(QSign::NegatedCost, |c| c.q_sign),
            q_scale: card.map_or(1.0, |c| c.q_scale),
            obs_norm: card.and_then(|c| c.obs_norm.clone()),
            potential: card.and_then(|c| c.potential.clone()),
            name: format!("sac on {}", device.name),
            device,
            pad,
            std_scale: 1.0,
        }
    }

    /// Multiplies the sampling distribution's standard deviation by `scale` (1 = the policy's
    /// own spread, the default). A trained SAC actor is nearly deterministic; a search gains
    /// from wider proposals: on Panda-Shelf with the shipped model, 10 raised beam search from
    /// 71 to 78 and PACHS from 68-69 to 73 solved test instances of 100 (20k edges; README). The
    /// mean action (`include_mean`) is unchanged. `scale` must be finite and positive.
    pub fn with_std_scale(mut self, scale: f32) -> Result<Self, PolicyError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(PolicyError::InvalidOption(format!(
                "std scale must be finite and positive, got {scale}"
            )));
        }
        self.std_scale = scale;
        Ok(self)
    }

    /// The sampling spread multiplier ([`NetworkProposer::with_std_scale`]).
    pub fn std_scale(&self) -> f32 {
        self.std_scale
    }

    /// Loads `weights` (safetensors or a PyTorch `.pt`; the card beside it, if there is one) on
    /// the chosen backend.
    pub fn load(
        weights_path: &Path,
        layout: Layout,
        backend: BackendChoice,
    ) -> Result<Self, WeightsError> {
        let card_path = ModelCard::path_for(weights_path);
        let card = if card_path.exists() {
            Some(ModelCard::load(&card_path)?)
        } else {
            None
        };
        let device = select(backend).map_err(|e| WeightsError::Card(format!("backend: {e}")))?;
        let c = weights::load_checkpoint(weights_path, layout, card.as_ref(), &device.device)?;
        let mut p = NetworkProposer::new(c.model, c.cfg, card.as_ref(), device);
        if p.obs_norm.is_none() {
            p.obs_norm = c.obs_norm; // the checkpoint's own (ManiSkill's obs_rms)
        }
        Ok(p)
    }

    /// The observation normalisation applied before the networks (the card's, or the
    /// checkpoint's own), if any.
    pub fn obs_norm(&self) -> Option<&super::weights::ObsNorm> {
        self.obs_norm.as_ref()
    }

    /// `obs` (one or more observations, concatenated) as the networks see it: normalised.
    pub fn network_input(&self, obs: &[f32]) -> Vec<f32> {
        self.normalise(obs)
    }

    /// The network shapes.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }
    /// The model.
    pub fn model(&self) -> &SacModel {
        &self.model
    }
    /// The device.
    pub fn device(&self) -> &SelectedDevice {
        &self.device
    }

    fn normalise(&self, obs: &[f32]) -> Vec<f32> {
        match &self.obs_norm {
            None => obs.to_vec(),
            Some(n) => obs
                .chunks(self.cfg.obs_dim)
                .flat_map(|o| {
                    o.iter()
                        .zip(n.mean.iter().zip(&n.std))
                        .map(|(v, (m, s))| (v - m) / s)
                })
                .collect(),
        }
    }

    /// Cost-to-go from the network's `min(Q1, Q2)` at the raw observation `obs`: sign and scale
    /// of the card, plus the shaping potential the critic was trained with.
    fn cost(&self, q: f32, obs: &[f32]) -> f32 {
        let c = match self.q_sign {
            QSign::NegatedCost => -q * self.q_scale,
            QSign::Cost => q * self.q_scale,
        };
        match &self.potential {
            None => c,
            Some(p) => c - p.phi(obs),
        }
    }

    fn padded(&self, batch: usize) -> usize {
        if !self.pad {
            return batch;
        }
        BUCKETS
            .iter()
            .copied()
            .find(|b| *b >= batch)
            .unwrap_or(batch)
    }
}

impl Proposer for NetworkProposer {
    fn name(&self) -> &str {
        &self.name
    }
    fn observation_dim(&self) -> usize {
        self.cfg.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.cfg.act_dim
    }
    fn propose(&mut self, req: &ProposeRequest<'_>) -> Result<Proposals, PolicyError> {
        if req.observations.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::Shape("observations must be finite".into()));
        }
        let b = self.padded(req.batch);
        let mut obs = self.normalise(req.observations);
        obs.resize(b * self.cfg.obs_dim, 0.0);
        let mut seeds = req.seeds.to_vec();
        seeds.resize(b, 0);
        let padded = ProposeRequest {
            observations: &obs,
            batch: b,
            k: req.k,
            include_mean: req.include_mean,
            seeds: &seeds,
        };
        let out = self
            .model
            .propose(&self.cfg, &self.device.device, &padded, self.std_scale);
        let n = req.batch * req.k;
        let actions = out.actions[..n * self.cfg.act_dim].to_vec();
        let od = self.cfg.obs_dim;
        let q = out.q_min[..n]
            .iter()
            .enumerate()
            .map(|(r, q)| {
                let i = r / req.k;
                self.cost(*q, &req.observations[i * od..(i + 1) * od])
            })
            .collect();
        Ok(Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: self.cfg.act_dim,
            actions,
            q,
        })
    }
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        let obs = self.normalise(observations);
        Ok(self
            .model
            .q_min(&self.cfg, &self.device.device, &obs, batch, actions, n)
            .into_iter()
            .enumerate()
            .map(|(r, q)| {
                let i = r / n;
                let od = self.cfg.obs_dim;
                self.cost(q, &observations[i * od..(i + 1) * od])
            })
            .collect())
    }
}
