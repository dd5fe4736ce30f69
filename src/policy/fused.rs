//! The fused proposal kernel (`--backend fused`): the whole proposal step of a batch of states,
//! actor and twin critic, in WGSL on raw wgpu, in one of two layouts ([`Kernel`]):
//!
//! - cooperative (`shaders/propose.wgsl`, the default on GPUs): one command buffer holds two
//!   dispatches (actor, then critic on all `B x K` pairs); a workgroup carries a few rows through
//!   the whole network with the activations in workgroup memory;
//! - tiled (`shaders/propose_tiled.wgsl`, `src/policy/fused_tiled.rs`, the default on software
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

use super::sac::{to_vec, SacConfig, SacModel};
use super::weights::ObsNorm;
use burn::nn::{LayerNorm, Linear};
use std::sync::{Arc, Mutex};

/// Threads per workgroup.
pub const WORKGROUP: usize = 64;
/// Largest action dimension the kernel's head layout supports (the two heads share a row of
/// at least `WORKGROUP` values).
pub const MAX_ACTION_DIM: usize = WORKGROUP / 2;
/// Most rows one workgroup handles (4 or 8: rows come in groups of 4).
pub const MAX_ROWS_PER_GROUP: usize = 8;

const SHADER: &str = include_str!("../../shaders/propose.wgsl");
/// The longest one call may take on the device before it is reported as failed.
pub const CALL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);
/// An absent offset in the kernels' layer tables.
pub(crate) const NONE: u32 = u32::MAX;

/// Why the fused kernel cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusedError {
    /// No adapter, or the device could not be created.
    #[error("no usable wgpu adapter for the fused kernel: {0}")]
    NoAdapter(String),
    /// The model's shapes are outside what the kernel supports.
    #[error("the fused kernel does not support this model: {0}")]
    Unsupported(String),
    /// A wgpu call failed (validation, device lost, out of memory, a call that did not
    /// finish within [`CALL_TIMEOUT`]).
    #[error("fused kernel: {0}")]
    Device(String),
    /// A call's buffers do not match its declared shape.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A setting of the kernel itself is wrong (e.g. an unknown `PACHS_FUSED_KERNEL`).
    #[error("fused kernel: {0}")]
    InvalidOption(String),
}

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

/// Per-call buffers, sized for `rows` observations and `pairs` pairs.
struct CallBuffers {
    obs_cap: usize,
    pair_cap: usize,
    obs: wgpu::Buffer,
    actions: wgpu::Buffer,
    q: wgpu::Buffer,
    staging: wgpu::Buffer,
    actor_group: wgpu::BindGroup,
    critic_group: wgpu::BindGroup,
}

/// The cooperative layout's pipelines and buffers (`shaders/propose.wgsl`).
struct Cooperative {
    actor: wgpu::ComputePipeline,
    critic: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    weights: wgpu::Buffer,
    table: wgpu::Buffer,
    actor_params: wgpu::Buffer,
    critic_params: wgpu::Buffer,
    bufs: Option<CallBuffers>,
    /// Rows per workgroup.
    rows: usize,
}

/// Which layout runs a model.
enum Engine {
    Cooperative(Box<Cooperative>),
    Tiled(Box<super::fused_tiled::Tiled>),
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

struct Packer {
    data: Vec<f32>,
}

impl Packer {
    /// Appends `v`; returns its offset in floats.
    fn push(&mut self, v: &[f32]) -> u32 {
        let off = self.data.len() as u32;
        self.data.extend_from_slice(v);
        off
    }
    /// Appends `[rows][cols]` with the columns padded to a multiple of 4, at a vec4 boundary;
    /// returns its offset in vec4s.
    fn push4(&mut self, v: &[f32], rows: usize, cols: usize) -> u32 {
        self.data.resize(self.data.len().next_multiple_of(4), 0.0);
        let off = (self.data.len() / 4) as u32;
        let padded = cols.next_multiple_of(4);
        for r in 0..rows {
            self.data.extend_from_slice(&v[r * cols..(r + 1) * cols]);
            self.data.resize(self.data.len() + padded - cols, 0.0);
        }
        off
    }
    fn linear(&mut self, l: &Linear) -> [u32; 4] {
        let [n_in, n_out] = l.weight.val().dims();
        let w = self.push4(&to_vec(l.weight.val()), n_in, n_out);
        let b = match &l.bias {
            Some(b) => self.push4(&to_vec(b.val()), 1, n_out),
            None => NONE,
        };
        [w, b, n_in as u32, n_out as u32]
    }
    fn norm(&mut self, n: Option<&LayerNorm>) -> [u32; 2] {
        match n {
            None => [NONE, NONE],
            Some(n) => {
                let g = self.push(&to_vec(n.gamma.val()));
                let b = match &n.beta {
                    Some(b) => self.push(&to_vec(b.val())),
                    None => NONE,
                };
                [g, b]
            }
        }
    }
}

fn params_bytes(rows: usize, k: usize, cfg: &SacConfig, std_scale: f32, groups_x: u32) -> [u8; 32] {
    let words: [u32; 8] = [
        rows as u32,
        k as u32,
        cfg.obs_dim as u32,
        cfg.act_dim as u32,
        std_scale.to_bits(),
        cfg.log_std_min.to_bits(),
        cfg.log_std_max.to_bits(),
        groups_x,
    ];
    let mut out = [0u8; 32];
    for (i, w) in words.iter().enumerate() {
        out[4 * i..4 * i + 4].copy_from_slice(&w.to_le_bytes());
    }
    out
}

/// Workgroups for `rows` rows, `per_group` each: `(x, y)` with `x <= 65,535`.
pub(crate) fn grid(rows: usize, per_group: usize) -> (u32, u32) {
    let groups = rows.div_ceil(per_group).max(1) as u32;
    let x = groups.min(65_535);
    (x, groups.div_ceil(x))
}

impl Cooperative {
    /// Packs `model` and builds the two pipelines; also returns rows per workgroup, the
    /// widest layer rounded up and the workgroup memory used.
    fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        model: &SacModel,
        cfg: &SacConfig,
        norm: &ObsNorm,
    ) -> Result<(Self, usize, usize, usize), FusedError> {
        let widest = cfg
            .actor_hidden
            .iter()
            .chain(&cfg.critic_hidden)
            .copied()
            .chain([cfg.obs_dim + cfg.act_dim])
            .max()
            .unwrap_or(1);
        let max_width = widest.div_ceil(WORKGROUP) * WORKGROUP;
        let limit = device.limits().max_compute_workgroup_storage_size as usize;
        let bytes = |p: usize| 4 * (2 * p * max_width + 3 * p);
        // Rows come in groups of 4 (one vec4 of activations per unit).
        let mut rows = MAX_ROWS_PER_GROUP;
        while rows > 4 && bytes(rows) > limit {
            rows /= 2;
        }
        if bytes(rows) > limit {
            return Err(FusedError::Unsupported(format!(
                "a layer of width {widest} needs {} bytes of workgroup memory for 4 rows, the \
                 adapter has {limit}",
                bytes(rows)
            )));
        }
        // The weights, in the order of the shader's layer table.
        let mut pk = Packer { data: Vec::new() };
        let a = &model.actor;
        let mut table: Vec<u32> = vec![
            a.hidden.len() as u32,
            model.qf1.hidden.len() as u32,
            pk.push(&norm.mean),
            pk.push(&norm.std),
            pk.push(&to_vec(a.action_scale.val())),
            pk.push(&to_vec(a.action_bias.val())),
            0,
            0,
        ];
        for l in a.hidden.iter().chain([&a.mean, &a.log_std]) {
            table.extend(pk.linear(l));
        }
        for q in [&model.qf1, &model.qf2] {
            if q.hidden.len() != model.qf1.hidden.len() {
                return Err(FusedError::Unsupported(
                    "the two Q networks differ in depth".into(),
                ));
            }
            for (i, l) in q.hidden.iter().enumerate() {
                table.extend(pk.linear(l));
                table.extend(pk.norm(q.norms.get(i)));
            }
            table.extend(pk.linear(&q.out));
            table.extend([NONE, NONE]);
        }
        // Every layer's shapes within the kernel's layout (a loaded model's are checked against
        // the card already; this guards the kernel itself).
        let layer_ok = |e: &[u32]| (e[2] as usize) <= max_width && (e[3] as usize) <= max_width;
        let actor_layers = a.hidden.len() + 2;
        if !table[8..8 + 4 * actor_layers].chunks(4).all(layer_ok)
            || !table[8 + 4 * actor_layers..].chunks(6).all(layer_ok)
        {
            return Err(FusedError::Unsupported(
                "a layer wider than the kernel layout".into(),
            ));
        }
        if pk.data.iter().any(|v| !v.is_finite()) {
            return Err(FusedError::Unsupported("non-finite weights".into()));
        }

        let src = SHADER
            .replace("{WG}", &WORKGROUP.to_string())
            .replace("{P}", &rows.to_string())
            .replace("{MAXW}", &max_width.to_string());
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("propose.wgsl"),
            source: wgpu::ShaderSource::Wgsl(src.into()),
        });
        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("pachs fused"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, true),
                storage(4, true),
                storage(5, false),
                storage(6, false),
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("pachs fused"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let actor = pipeline("actor");
        let critic = pipeline("critic");
        let upload = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            let b = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (bytes.len() as u64).max(16).next_multiple_of(4),
                usage: usage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&b, 0, bytes);
            b
        };
        let weights = upload(
            "weights",
            bytemuck::cast_slice(&pk.data),
            wgpu::BufferUsages::STORAGE,
        );
        let table_buf = upload(
            "table",
            bytemuck::cast_slice(&table),
            wgpu::BufferUsages::STORAGE,
        );
        let actor_params = upload("actor params", &[0; 32], wgpu::BufferUsages::UNIFORM);
        let critic_params = upload("critic params", &[0; 32], wgpu::BufferUsages::UNIFORM);
        let c = Cooperative {
            actor,
            critic,
            layout,
            weights,
            table: table_buf,
            actor_params,
            critic_params,
            bufs: None,
            rows,
        };
        Ok((c, rows, max_width, bytes(rows)))
    }

    fn ensure(
        &mut self,
        device: &wgpu::Device,
        cfg: &SacConfig,
        obs_rows: usize,
        pairs: usize,
    ) -> Result<(), FusedError> {
        let fits = self
            .bufs
            .as_ref()
            .is_some_and(|b| b.obs_cap >= obs_rows && b.pair_cap >= pairs);
        if fits {
            return Ok(());
        }
        let limits = device.limits();
        let biggest = 4 * (obs_rows * cfg.obs_dim).max(pairs * (cfg.act_dim + 1)) as u64;
        if biggest
            > limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size)
        {
            return Err(FusedError::Unsupported(format!(
                "a call of {obs_rows} observations x {} samples needs a buffer of {biggest} bytes, \
                 over the adapter's limit",
                pairs / obs_rows.max(1)
            )));
        }
        let (old_o, old_p) = self
            .bufs
            .as_ref()
            .map_or((0, 0), |b| (b.obs_cap, b.pair_cap));
        let obs_cap = obs_rows.max(old_o).next_power_of_two();
        let pair_cap = pairs.max(old_p).next_power_of_two();
        let (od, ad) = (cfg.obs_dim, cfg.act_dim);
        let [obs, actions, q, staging] = io_buffers(
            device,
            obs_cap * od,
            pair_cap * ad,
            pair_cap,
            pair_cap * (ad + 1),
        );
        let group = |params: &wgpu::Buffer| {
            let entries: Vec<wgpu::BindGroupEntry> = [
                params,
                &self.weights,
                &self.weights,
                &self.table,
                &obs,
                &actions,
                &q,
            ]
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("pachs fused"),
                layout: &self.layout,
                entries: &entries,
            })
        };
        let actor_group = group(&self.actor_params);
        let critic_group = group(&self.critic_params);
        self.bufs = Some(CallBuffers {
            obs_cap,
            pair_cap,
            obs,
            actions,
            q,
            staging,
            actor_group,
            critic_group,
        });
        Ok(())
    }

    /// One call on buffers that fit it (see [`FusedNet::run`]).
    #[allow(clippy::too_many_arguments)]
    fn submit_and_read(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        cfg: &SacConfig,
        observations: &[f32],
        batch: usize,
        k: usize,
        std_scale: f32,
        noise: Option<&[f32]>,
        given: Option<&[f32]>,
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        let ad = cfg.act_dim;
        let pairs = batch * k;
        let b = self.bufs.as_ref().expect("ensured");
        let rows = self.rows;
        let (ax, ay) = grid(batch, rows);
        let (cx, cy) = grid(pairs, rows);
        queue.write_buffer(&b.obs, 0, bytemuck::cast_slice(observations));
        queue.write_buffer(
            &self.actor_params,
            0,
            &params_bytes(batch, k, cfg, std_scale, ax),
        );
        queue.write_buffer(
            &self.critic_params,
            0,
            &params_bytes(pairs, k, cfg, std_scale, cx),
        );
        // The actor reads its noise from the actions buffer and overwrites it with the actions;
        // the critic alone scores the actions found there.
        if let Some(v) = noise.or(given) {
            queue.write_buffer(&b.actions, 0, bytemuck::cast_slice(v));
        }
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("propose"),
                timestamp_writes: None,
            });
            if noise.is_some() {
                pass.set_pipeline(&self.actor);
                pass.set_bind_group(0, &b.actor_group, &[]);
                pass.dispatch_workgroups(ax, ay, 1);
            }
            pass.set_pipeline(&self.critic);
            pass.set_bind_group(0, &b.critic_group, &[]);
            pass.dispatch_workgroups(cx, cy, 1);
        }
        // Scoring given actions reads back the values only.
        let read_ad = if noise.is_some() { ad } else { 0 };
        submit_and_read_back(
            device,
            queue,
            enc,
            [&b.actions, &b.q, &b.staging],
            pairs,
            read_ad,
        )
    }
}

/// The per-call buffers both layouts use, of the given sizes in floats: observations (in),
/// actions (noise in, actions out), Q values, and the staging copy that is read back.
pub(crate) fn io_buffers(
    device: &wgpu::Device,
    obs: usize,
    actions: usize,
    q: usize,
    staging: usize,
) -> [wgpu::Buffer; 4] {
    use wgpu::BufferUsages as U;
    let buf = |label: &str, floats: usize, usage: wgpu::BufferUsages| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (4 * floats as u64).max(16),
            usage,
            mapped_at_creation: false,
        })
    };
    [
        buf("observations", obs, U::STORAGE | U::COPY_DST),
        buf("actions", actions, U::STORAGE | U::COPY_DST | U::COPY_SRC),
        buf("q", q, U::STORAGE | U::COPY_SRC),
        buf("staging", staging, U::MAP_READ | U::COPY_DST),
    ]
}

/// Records the copy of the first `pairs * read_ad` actions and `pairs` Q values into staging,
/// submits `enc` and reads them back: `(actions, q)`.
pub(crate) fn submit_and_read_back(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    mut enc: wgpu::CommandEncoder,
    [actions, q, staging]: [&wgpu::Buffer; 3],
    pairs: usize,
    read_ad: usize,
) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
    let act_bytes = (4 * pairs * read_ad) as u64;
    if act_bytes > 0 {
        enc.copy_buffer_to_buffer(actions, 0, staging, 0, act_bytes);
    }
    enc.copy_buffer_to_buffer(q, 0, staging, act_bytes, (4 * pairs) as u64);
    queue.submit([enc.finish()]);
    let mut vals = readback(device, staging, act_bytes + (4 * pairs) as u64)?;
    let q = vals.split_off(pairs * read_ad);
    Ok((vals, q))
}

/// Maps the first `bytes` of `staging` (a copy into it has been submitted), waits for it (at
/// most [`CALL_TIMEOUT`]) and returns its floats.
pub(crate) fn readback(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    bytes: u64,
) -> Result<Vec<f32>, FusedError> {
    let slice = staging.slice(..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(CALL_TIMEOUT),
        })
        .map_err(|e| FusedError::Device(format!("poll: {e}")))?;
    rx.recv()
        .map_err(|_| FusedError::Device("the readback was dropped".into()))?
        .map_err(|e| FusedError::Device(format!("readback: {e}")))?;
    let out = {
        let view = slice
            .get_mapped_range()
            .map_err(|e| FusedError::Device(format!("readback: {e}")))?;
        bytemuck::cast_slice::<u8, f32>(&view).to_vec()
    };
    staging.unmap();
    Ok(out)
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
            Kernel::Tiled => super::fused_tiled::Tiled::new(&device, &queue, model, cfg, &norm)
                .map(|t| {
                    let layout = KernelLayout {
                        workgroup: super::fused_tiled::WG,
                        rows_per_group: super::fused_tiled::TILE_ROWS,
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
                Engine::Cooperative(c) => c.bufs = None,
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
