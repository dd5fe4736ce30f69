//! The cooperative layout (`shaders/propose.wgsl`, the default on GPUs): one command buffer
//! holds two dispatches (actor, then critic on all `B x K` pairs); a workgroup carries a few rows
//! through the whole network with the activations in workgroup memory.

use super::gpu::{
    grid, io_buffers, submit_and_read_back, FusedError, MAX_ROWS_PER_GROUP, NONE, WORKGROUP,
};
use crate::policy::sac::{to_vec, SacConfig, SacModel};
use crate::policy::weights::ObsNorm;
use burn::nn::{LayerNorm, Linear};

const SHADER: &str = include_str!("../../../shaders/propose.wgsl");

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
pub(super) struct Cooperative {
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

impl Cooperative {
    /// Drops the per-call buffers (they are made again, at the size the next call needs).
    pub(super) fn drop_buffers(&mut self) {
        self.bufs = None;
    }

    /// Packs `model` and builds the two pipelines; also returns rows per workgroup, the
    /// widest layer rounded up and the workgroup memory used.
    pub(super) fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        model: &SacModel,
        cfg: &SacConfig,
        norm: &ObsNorm,
    ) -> Result<(Self, usize, usize, usize), FusedError> {
        let (rows, max_width) = rows_per_group(device, cfg)?;
        let (pk, table) = pack(model, norm, max_width)?;
        let (layout, actor, critic) = pipelines(device, rows, max_width);
        let weights = upload(
            device,
            queue,
            "weights",
            bytemuck::cast_slice(&pk.data),
            wgpu::BufferUsages::STORAGE,
        );
        let table_buf = upload(
            device,
            queue,
            "table",
            bytemuck::cast_slice(&table),
            wgpu::BufferUsages::STORAGE,
        );
        let uniform = wgpu::BufferUsages::UNIFORM;
        let actor_params = upload(device, queue, "actor params", &[0; 32], uniform);
        let critic_params = upload(device, queue, "critic params", &[0; 32], uniform);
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
        Ok((c, rows, max_width, workgroup_bytes(rows, max_width)))
    }

    pub(super) fn ensure(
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
    pub(super) fn submit_and_read(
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

/// Bytes of workgroup memory the shader uses for `rows` rows per workgroup and layers up to
/// `max_width` wide.
fn workgroup_bytes(rows: usize, max_width: usize) -> usize {
    4 * (2 * rows * max_width + 3 * rows)
}

/// Rows per workgroup (the most, halved down to 4, whose activations fit the adapter's
/// workgroup memory) and the widest layer rounded up to the workgroup; `Unsupported` where
/// even 4 rows do not fit.
fn rows_per_group(device: &wgpu::Device, cfg: &SacConfig) -> Result<(usize, usize), FusedError> {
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
    let bytes = |p: usize| workgroup_bytes(p, max_width);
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
    Ok((rows, max_width))
}

/// Packs the weights in the order of the shader's layer table and builds the table (counts,
/// scalar offsets, then per layer its offsets and shape); `Unsupported` where the critics
/// differ in depth, a layer is wider than `max_width`, or a weight is not finite.
fn pack(
    model: &SacModel,
    norm: &ObsNorm,
    max_width: usize,
) -> Result<(Packer, Vec<u32>), FusedError> {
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
    Ok((pk, table))
}

/// The shader for `rows` rows per workgroup and layers up to `max_width`, its bind group layout
/// and its two pipelines (actor, critic).
fn pipelines(
    device: &wgpu::Device,
    rows: usize,
    max_width: usize,
) -> (
    wgpu::BindGroupLayout,
    wgpu::ComputePipeline,
    wgpu::ComputePipeline,
) {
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
    (layout, actor, critic)
}

/// A buffer of `bytes` (at least 16, a multiple of 4) for `usage`, written through `queue`.
fn upload(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    label: &str,
    bytes: &[u8],
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    let b = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (bytes.len() as u64).max(16).next_multiple_of(4),
        usage: usage | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    queue.write_buffer(&b, 0, bytes);
    b
}
