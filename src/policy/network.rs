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
    batch_invariant: bool,
    /// The fused WGSL kernel, when the model runs on it (`--backend fused`); `model` then stays
    /// on the CPU as the reference and for inspection.
    #[cfg(feature = "wgpu")]
    fused: Option<super::fused::FusedNet>,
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
            batch_invariant: false,
            #[cfg(feature = "wgpu")]
            fused: None,
        }
    }

    /// Moves inference onto the fused WGSL kernel ([`super::fused`]): proposals and Q values
    /// are then computed by one command buffer per call on the first wgpu adapter. Refused
    /// (the proposer unchanged) where no adapter exists or the model's shapes do not fit the
    /// kernel.
    #[cfg(feature = "wgpu")]
    pub fn use_fused(&mut self) -> Result<(), super::fused::FusedError> {
        let net = super::fused::FusedNet::new(&self.model, &self.cfg, self.obs_norm.as_ref())?;
        self.name = format!(
            "sac on fused, {} layout ({})",
            net.layout().kernel,
            net.layout().adapter
        );
        self.pad = false;
        self.fused = Some(net);
        Ok(())
    }

    /// The fused kernel's layout, when the proposer runs on it.
    #[cfg(feature = "wgpu")]
    pub fn fused_layout(&self) -> Option<&super::fused::KernelLayout> {
        self.fused.as_ref().map(|f| f.layout())
    }

    /// Multiplies the sampling distribution's standard deviation by `scale` (1 = the policy's
    /// own spread, the default). A trained SAC actor is nearly deterministic; a search gains
    /// from wider proposals: on Panda-Shelf with the shipped model, 10 raised beam search from
    /// 71 to 78 and PACHS from 68-69 to 73 solved test instances of 100 (20k edges; docs/results.md). The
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

    /// Batch-invariant answers on the Burn backends: every observation of a batched call is
    /// run through the networks on its own, so the bits of an answer do not depend on which
    /// other observations shared the call (a blocked matmul's summation order depends on the
    /// number of rows, and a near-tie in OPEN can then break the other way). Costs the batching
    /// gain (on flex about 25% of the throughput at 8+ states). The fused kernel is
    /// batch-invariant anyway.
    pub fn with_batch_invariant(mut self, on: bool) -> Self {
        self.batch_invariant = on;
        self
    }

    /// The backend this proposer runs on, `auto` resolved (what a second model should be
    /// loaded with to run where this one does, without deciding again).
    pub fn backend(&self) -> BackendChoice {
        #[cfg(feature = "wgpu")]
        if self.fused.is_some() {
            return BackendChoice::Fused;
        }
        match self.device.name {
            "wgpu" => BackendChoice::Wgpu,
            "cpu (ndarray)" => BackendChoice::Ndarray,
            _ => BackendChoice::Cpu,
        }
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
        let wants_fused = matches!(backend, BackendChoice::Fused | BackendChoice::Auto);
        let device = match backend {
            // The fused kernel reads its weights from a CPU copy of the model.
            BackendChoice::Fused => select(BackendChoice::Cpu),
            BackendChoice::Auto if cfg!(feature = "wgpu") => select(BackendChoice::Cpu),
            other => select(other),
        }
        .map_err(|e| WeightsError::Backend(e.to_string()))?;
        let c = weights::load_checkpoint(weights_path, layout, card.as_ref(), &device.device)?;
        let mut p = NetworkProposer::new(c.model, c.cfg, card.as_ref(), device);
        if p.obs_norm.is_none() {
            p.obs_norm = c.obs_norm; // the checkpoint's own (ManiSkill's obs_rms)
        }
        if wants_fused {
            p.place_fused(backend)?;
        }
        Ok(p)
    }

    #[cfg(feature = "wgpu")]
    fn place_fused(&mut self, backend: BackendChoice) -> Result<(), WeightsError> {
        if backend == BackendChoice::Auto {
            // A wrong setting of the kernel is the caller's to fix, also under auto.
            super::fused::kernel_from_env().map_err(|e| WeightsError::Backend(e.to_string()))?;
            // Ask the adapter first, before building a kernel auto would not keep.
            match super::fused::adapter() {
                Ok((adapter, true)) => {
                    // A software rasterizer (lavapipe) runs the networks far slower than flex
                    // on the same cores (`bench inference`): auto keeps the CPU backend.
                    eprintln!("pachs: backend auto -> cpu (flex): the only adapter, {adapter}, is a software rasterizer");
                    return Ok(());
                }
                Err(e) => {
                    super::backend::auto_fallback(&e);
                    return Ok(());
                }
                Ok((_, false)) => {}
            }
        }
        match self.use_fused() {
            Ok(()) => {
                if backend == BackendChoice::Auto {
                    eprintln!("pachs: backend auto -> fused ({})", self.name);
                }
                Ok(())
            }
            // A wrong setting of the kernel is the caller's to fix, also under auto.
            Err(e)
                if backend == BackendChoice::Fused
                    || matches!(e, super::fused::FusedError::InvalidOption(_)) =>
            {
                Err(WeightsError::Backend(e.to_string()))
            }
            Err(e) => {
                // Auto, on a hardware adapter (checked above): Burn's wgpu backend for a model
                // the kernel cannot hold, else the CPU; `select` says which. (The adapter gone
                // since: the CPU.)
                if matches!(e, super::fused::FusedError::NoAdapter(_)) {
                    super::backend::auto_fallback(&e);
                    return Ok(());
                }
                eprintln!("pachs: backend auto: not fused ({e})");
                let device = select(BackendChoice::Auto)
                    .map_err(|e| WeightsError::Backend(e.to_string()))?;
                if device.name != self.device.name {
                    use burn::module::Module as _;
                    self.model = self.model.clone().to_device(&device.device);
                    self.pad = device.name == "wgpu";
                    self.name = format!("sac on {}", device.name);
                    self.device = device;
                }
                Ok(())
            }
        }
    }

    #[cfg(not(feature = "wgpu"))]
    fn place_fused(&mut self, backend: BackendChoice) -> Result<(), WeightsError> {
        match backend {
            BackendChoice::Fused => Err(WeightsError::Backend(
                "this build has no fused kernel (build with `--features wgpu`)".into(),
            )),
            // Auto without wgpu: `select` chose (and said) the CPU.
            _ => Ok(()),
        }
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

    /// Actions and the card's cost-to-go of `min(Q1, Q2)` as the search's answer.
    fn answer(&self, req: &ProposeRequest<'_>, actions: Vec<f32>, q_min: &[f32]) -> Proposals {
        let od = self.cfg.obs_dim;
        let q = q_min
            .iter()
            .enumerate()
            .map(|(r, q)| {
                let i = r / req.k;
                self.cost(*q, &req.observations[i * od..(i + 1) * od])
            })
            .collect();
        Proposals {
            batch: req.batch,
            k: req.k,
            action_dim: self.cfg.act_dim,
            actions,
            q,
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

#[cfg(feature = "wgpu")]
fn fused_error(e: super::fused::FusedError) -> PolicyError {
    match e {
        super::fused::FusedError::Shape(m) => PolicyError::Shape(m),
        other => PolicyError::Backend(other.to_string()),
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
        #[cfg(feature = "wgpu")]
        if let Some(f) = self.fused.as_mut() {
            let ad = self.cfg.act_dim;
            if req.seeds.len() != req.batch {
                return Err(PolicyError::Shape(format!(
                    "{} seeds for batch {}",
                    req.seeds.len(),
                    req.batch
                )));
            }
            let eps = super::sac::noise(req.seeds, req.batch, req.k, ad, req.include_mean);
            let (actions, q_min) = f
                .propose(req.observations, req.batch, req.k, &eps, self.std_scale)
                .map_err(fused_error)?;
            return Ok(self.answer(req, actions, &q_min));
        }
        if self.batch_invariant && req.batch > 1 {
            let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
            let mut actions = Vec::with_capacity(req.batch * req.k * ad);
            let mut q = Vec::with_capacity(req.batch * req.k);
            for i in 0..req.batch {
                let one = self.propose(&ProposeRequest {
                    observations: &req.observations[i * od..(i + 1) * od],
                    batch: 1,
                    k: req.k,
                    include_mean: req.include_mean,
                    seeds: &req.seeds[i..i + 1],
                })?;
                actions.extend_from_slice(&one.actions);
                q.extend_from_slice(&one.q);
            }
            return Ok(Proposals {
                batch: req.batch,
                k: req.k,
                action_dim: ad,
                actions,
                q,
            });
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
        Ok(self.answer(req, actions, &out.q_min[..n]))
    }
    fn q_values(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        #[cfg(feature = "wgpu")]
        let fused = self.fused.as_mut().map(|f| {
            f.q_min(observations, batch, actions, n)
                .map_err(fused_error)
        });
        #[cfg(not(feature = "wgpu"))]
        let fused: Option<Result<Vec<f32>, PolicyError>> = None;
        let q = match fused {
            Some(q) => q?,
            None => {
                let obs = self.normalise(observations);
                self.model
                    .q_min(&self.cfg, &self.device.device, &obs, batch, actions, n)
            }
        };
        Ok(q.into_iter()
            .enumerate()
            .map(|(r, q)| {
                let i = r / n;
                let od = self.cfg.obs_dim;
                self.cost(q, &observations[i * od..(i + 1) * od])
            })
            .collect())
    }
}
