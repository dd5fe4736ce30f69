//! The fused proposal kernel (`--backend fused`): the whole proposal step of a batch of states,
//! actor and twin critic, in WGSL on raw wgpu, in one of two layouts ([`Kernel`]):
//!
//! - cooperative (`shaders/propose.wgsl`, the default on GPUs): one command buffer holds two
//!   dispatches (actor, then critic on all `B x K` pairs); a workgroup carries a few rows through
//!   the whole network with the activations in workgroup memory;
//! - tiled (`shaders/propose_tiled.wgsl`, `src/policy/fused/tiled.rs`, the default on software
//!   rasterizers such as lavapipe): one dispatch per layer in one compute pass, weights and
//!   activations in textures, where llvmpipe reads far faster than from storage buffers or
//!   workgroup memory.
//!
//! Burn's wgpu path runs a proposal as about ten kernels with a readback per call; here one
//! staging copy brings actions and `min(Q1, Q2)` back together. The weights are uploaded once
//! per model; the per-call buffers are kept and grown when a larger batch arrives. The Gaussian
//! noise is drawn on the CPU from the per-observation seeds exactly as
//! [`super::sac::SacModel::propose`] draws it, so samples equal the Burn path's up to float
//! rounding (the reference test compares both layouts with flex within 1e-4).
//!
//! Each row (observation or pair) is computed by the same instructions whatever the batch, so
//! answers do not depend on which other requests shared a call (unlike a blocked matmul).
//!
//! Shapes: the cooperative layout keeps `P` rows of the widest layer in workgroup memory, twice;
//! the tiled layout needs textures as wide as the widest layer and as tall as all layers' units.
//! A model that does not fit the adapter, or whose action dimension exceeds
//! [`MAX_ACTION_DIM`] (both layouts), is refused by [`FusedNet::new`] with
//! [`FusedError::Unsupported`] (never wrong answers); so is a tiled call whose observations have
//! more samples each than one submission holds.

mod cooperative;
mod gpu;
mod tiled;

pub use gpu::{FusedError, CALL_TIMEOUT, MAX_ACTION_DIM, MAX_ROWS_PER_GROUP, WORKGROUP};

use super::sac::{SacConfig, SacModel};
use super::weights::ObsNorm;
use cooperative::Cooperative;
use std::sync::{Arc, Mutex};

/// How the kernel was laid out for a model.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct KernelLayout {
    /// Threads per workgroup.
    pub workgroup: usize,
    /// Rows (observations or pairs) per workgroup.
    pub rows_per_group: usize,
    /// Widest layer, rounded up to a multiple of the workgroup (cooperative) or of 4 (tiled).
    pub max_width: usize,
    /// Workgroup memory used, bytes.
    pub workgroup_bytes: usize,
    /// The adapter's name and backend.
    pub adapter: String,
    /// Whether the adapter is a software rasterizer on the CPU (lavapipe's llvmpipe).
    pub software: bool,
    /// The layout that runs the model: [`Kernel::Tiled`] on software rasterizers,
    /// [`Kernel::Cooperative`] elsewhere, unless `PACHS_FUSED_KERNEL` or
    /// [`FusedNet::with_kernel`] says otherwise.
    pub kernel: Kernel,
    /// Pairs one submission holds (tiled layout: the adapter's largest 2-D texture; larger
    /// calls are split); `None`: any.
    pub rows_per_submission: Option<usize>,
}

/// Which layout runs a model.
enum Engine {
    Cooperative(Box<Cooperative>),
    Tiled(Box<tiled::Tiled>),
}

/// The two layouts of the kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// `shaders/propose.wgsl`: one workgroup computes a few rows through the whole network,
    /// activations in workgroup memory, two dispatches per call. For GPUs.
    Cooperative,
    /// `shaders/propose_tiled.wgsl`: one dispatch per layer, weights and activations in
    /// textures, tiles of 8 rows x 4 units. For software rasterizers (lavapipe), where a texel
    /// fetch is far cheaper than a storage or workgroup load.
    Tiled,
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Kernel::Cooperative => "cooperative",
            Kernel::Tiled => "tiled",
        })
    }
}

impl std::str::FromStr for Kernel {
    type Err = FusedError;
    fn from_str(s: &str) -> Result<Self, FusedError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cooperative" => Ok(Kernel::Cooperative),
            "tiled" => Ok(Kernel::Tiled),
            _ => Err(FusedError::InvalidOption(format!(
                "unknown layout `{s}` (PACHS_FUSED_KERNEL: cooperative or tiled)"
            ))),
        }
    }
}

/// A SAC model uploaded for the fused kernel.
pub struct FusedNet {
    device: wgpu::Device,
    queue: wgpu::Queue,
    engine: Engine,
    cfg: SacConfig,
    info: KernelLayout,
    errors: Arc<Mutex<Option<String>>>,
}

impl std::fmt::Debug for FusedNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedNet")
            .field("info", &self.info)
            .finish()
    }
}

/// The device the fused kernel runs on: the first adapter wgpu offers (high performance) on
/// the backends `WGPU_BACKEND` allows (default: all compiled in).
fn open_device() -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo), FusedError> {
    // `WGPU_BACKEND` (vulkan, metal, dx12, gl) limits the backends tried, as elsewhere in wgpu.
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
        ..Default::default()
    }))
    .map_err(|e| FusedError::NoAdapter(e.to_string()))?;
    let info = adapter.get_info();
    let limits = adapter.limits();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("pachs fused"),
        required_features: wgpu::Features::empty(),
        // What the adapter offers: the workgroup memory decides how many rows a workgroup holds.
        required_limits: limits,
        ..Default::default()
    }))
    .map_err(|e| FusedError::NoAdapter(e.to_string()))?;
    Ok((device, queue, info))
}

/// The layout `PACHS_FUSED_KERNEL` asks for (`None`: unset or empty, the adapter's type
/// decides); an unknown name is [`FusedError::InvalidOption`]. Needs no adapter.
pub fn kernel_from_env() -> Result<Option<Kernel>, FusedError> {
    match std::env::var("PACHS_FUSED_KERNEL") {
        Ok(v) if !v.is_empty() => Ok(Some(v.parse()?)),
        _ => Ok(None),
    }
}

/// Whether an adapter for the fused kernel exists (creates and drops a device): its name and
/// backend.
pub fn available() -> Result<String, FusedError> {
    Ok(adapter()?.0)
}

/// The fused kernel's adapter (creates and drops a device): its name and backend, as
/// [`KernelLayout::adapter`] says them, and whether it is a software rasterizer on the CPU.
pub fn adapter() -> Result<(String, bool), FusedError> {
    let (_, _, info) = open_device()?;
    Ok((
        format!("{} ({:?})", info.name, info.backend),
        info.device_type == wgpu::DeviceType::Cpu,
    ))
}

impl FusedNet {
    /// Uploads `model` (its weights are read from whatever device it lives on) with the
    /// observation normalisation `obs_norm` (none: identity) and builds the kernel for its
    /// shapes. Fails with [`FusedError::NoAdapter`] where no adapter exists and with
    /// [`FusedError::Unsupported`] for shapes the kernel cannot hold.
    pub fn new(
        model: &SacModel,
        cfg: &SacConfig,
        obs_norm: Option<&ObsNorm>,
    ) -> Result<Self, FusedError> {
        Self::with_kernel(model, cfg, obs_norm, kernel_from_env()?)
    }

    /// [`FusedNet::new`] with the layout chosen by the caller (`None`: by the adapter's type).
    pub fn with_kernel(
        model: &SacModel,
        cfg: &SacConfig,
        obs_norm: Option<&ObsNorm>,
        kernel: Option<Kernel>,
    ) -> Result<Self, FusedError> {
        if cfg.act_dim == 0 || cfg.act_dim > MAX_ACTION_DIM {
            return Err(FusedError::Unsupported(format!(
                "action dimension {} (the kernel supports 1..={MAX_ACTION_DIM})",
                cfg.act_dim
            )));
        }
        if cfg.obs_dim == 0 {
            return Err(FusedError::Unsupported("observation dimension 0".into()));
        }
        let norm = obs_norm.cloned().unwrap_or(ObsNorm {
            mean: vec![0.0; cfg.obs_dim],
            std: vec![1.0; cfg.obs_dim],
        });
        if norm.mean.len() != cfg.obs_dim || norm.std.len() != cfg.obs_dim {
            return Err(FusedError::Unsupported(format!(
                "observation normalisation of {} / {} values for observations of {}",
                norm.mean.len(),
                norm.std.len(),
                cfg.obs_dim
            )));
        }
        let (device, queue, info) = open_device()?;
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let kernel = kernel.unwrap_or(if software {
            Kernel::Tiled
        } else {
            Kernel::Cooperative
        });
        let errors: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        {
            let errors = errors.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                let mut g = errors.lock().unwrap_or_else(|p| p.into_inner());
                if g.is_none() {
                    *g = Some(e.to_string());
                }
            }));
        }
        let adapter = format!("{} ({:?})", info.name, info.backend);
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let built = match kernel {
            Kernel::Cooperative => Cooperative::new(&device, &queue, model, cfg, &norm).map(
                |(c, rows, max_width, bytes)| {
                    let layout = KernelLayout {
                        workgroup: WORKGROUP,
                        rows_per_group: rows,
                        max_width,
                        workgroup_bytes: bytes,
                        adapter: adapter.clone(),
                        software,
                        kernel,
                        rows_per_submission: None,
                    };
                    (Engine::Cooperative(Box::new(c)), layout)
                },
            ),
            Kernel::Tiled => tiled::Tiled::new(&device, &queue, model, cfg, &norm).map(|t| {
                let layout = KernelLayout {
                    workgroup: tiled::WG,
                    rows_per_group: tiled::TILE_ROWS,
                    max_width: t.max_width(),
                    workgroup_bytes: 0,
                    adapter: adapter.clone(),
                    software,
                    kernel,
                    rows_per_submission: Some(t.row_cap()),
                };
                (Engine::Tiled(Box::new(t)), layout)
            }),
        };
        let scoped = pollster::block_on(scope.pop());
        let (engine, info) = built?;
        if let Some(e) = scoped {
            return Err(FusedError::Device(format!("kernel build: {e}")));
        }
        let net = FusedNet {
            device,
            queue,
            engine,
            cfg: cfg.clone(),
            info,
            errors,
        };
        net.check_errors()?;
        Ok(net)
    }

    /// Bounds the tiled layout's activation textures to `rows` pairs (rounded down to a
    /// multiple of its 8-row tiles, at least one tile): larger calls are split into several
    /// submissions of whole observations. Less device memory per call; the answers are the
    /// same. It only lowers the bound (the adapter's largest texture is the most). A call
    /// whose observations have more samples each than the bound is refused
    /// ([`FusedError::Unsupported`]). No effect on the cooperative layout, which holds any
    /// batch in one submission.
    pub fn limit_rows_per_submission(&mut self, rows: usize) {
        if let Engine::Tiled(t) = &mut self.engine {
            t.limit_rows(rows);
            self.info.rows_per_submission = Some(t.row_cap());
        }
    }

    /// How the kernel was laid out.
    pub fn layout(&self) -> &KernelLayout {
        &self.info
    }

    fn check_errors(&self) -> Result<(), FusedError> {
        match self.errors.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(e) => Err(FusedError::Device(e)),
            None => Ok(()),
        }
    }

    /// Runs the kernel: with `eps` the actor samples `k` actions per observation from it (then
    /// the critic scores them); with `given` the actor is skipped and the critic scores the given
    /// `[batch][k][act]` actions. Returns actions and `min(Q1, Q2)` (the trainer's sign).
    fn run(
        &mut self,
        observations: &[f32],
        batch: usize,
        k: usize,
        std_scale: f32,
        noise: Option<&[f32]>,
        given: Option<&[f32]>,
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        let pairs = batch * k;
        if pairs == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        // An error left from an earlier call is not this call's.
        let _ = self.check_errors();
        let (device, queue, cfg) = (&self.device, &self.queue, &self.cfg);
        let out = match &mut self.engine {
            Engine::Cooperative(c) => c.ensure(device, cfg, batch, pairs).and_then(|()| {
                c.submit_and_read(
                    device,
                    queue,
                    cfg,
                    observations,
                    batch,
                    k,
                    std_scale,
                    noise,
                    given,
                )
            }),
            Engine::Tiled(t) => t.run(
                device,
                queue,
                observations,
                batch,
                k,
                std_scale,
                noise,
                given,
            ),
        };
        let out = out.and_then(|o| self.check_errors().map(|()| o));
        if out.is_err() {
            // Buffers of a failed call may be invalid: build fresh ones next time.
            match &mut self.engine {
                Engine::Cooperative(c) => c.drop_buffers(),
                Engine::Tiled(t) => t.reset(),
            }
        }
        out
    }

    /// `k` actions per observation and `min(Q1, Q2)` for each; `observations` raw
    /// `[batch][obs]` (the kernel normalises), `eps` the standard-normal noise `[batch][k][act]`
    /// (zeros give the mean action).
    pub fn propose(
        &mut self,
        observations: &[f32],
        batch: usize,
        k: usize,
        eps: &[f32],
        std_scale: f32,
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        if observations.len() != batch * od || eps.len() != batch * k * ad {
            return Err(FusedError::Shape(format!(
                "{} observation values and {} noise values for batch {batch}, k {k}",
                observations.len(),
                eps.len()
            )));
        }
        self.run(observations, batch, k, std_scale, Some(eps), None)
    }

    /// `min(Q1, Q2)` of given actions `[batch][n][act]` at raw observations `[batch][obs]`.
    pub fn q_min(
        &mut self,
        observations: &[f32],
        batch: usize,
        actions: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, FusedError> {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        if observations.len() != batch * od || actions.len() != batch * n * ad {
            return Err(FusedError::Shape(format!(
                "{} observation values and {} action values for batch {batch}, n {n}",
                observations.len(),
                actions.len()
            )));
        }
        self.run(observations, batch, n, 1.0, None, Some(actions))
            .map(|(_, q)| q)
    }
}
