//! The tiled layout of the fused kernel (`shaders/propose_tiled.wgsl`), for software adapters.
//!
//! llvmpipe (lavapipe's rasterizer) loads a vec4 from a storage buffer or from workgroup memory
//! one SIMD lane at a time, about eight times what a texel fetch costs
//! (`examples/lavapipe_loads.rs`); the cooperative layout (`propose.wgsl`) keeps its weights in
//! the first and its activations in the second. Here every layer is a dispatch of its own (all
//! of them in one compute pass, one command buffer, one readback), the weights are one
//! rgba32float texture, transposed so that a texel holds 4 inputs of one output unit, and the
//! activations go from texture to texture. An invocation computes 8 rows x 4 units with named
//! accumulators; the twin critics share each dispatch.
//!
//! A call of more pairs than an activation texture holds (the adapter's largest 2-D texture)
//! is split into calls of whole observations.
//!
//! The host-side packing and upload of the weights is in `tiled/pack.rs`, the dispatches of a
//! call in `tiled/plan.rs`.

mod pack;
mod plan;

use self::pack::{check_fit, pack, upload_weights, Layer};
use super::gpu::{grid, io_buffers, submit_and_read_back, FusedError};
use crate::policy::sac::{SacConfig, SacModel};
use crate::policy::weights::ObsNorm;

const SHADER: &str = include_str!("../../../shaders/propose_tiled.wgsl");
/// Threads per workgroup (the shader's `@workgroup_size`).
pub(crate) const WG: usize = 64;
/// Rows of a dense tile (the shader's `TR`): texture heights are multiples of it. The shader's
/// `dense` has exactly 8 named row accumulators, so this must be 8 (checked at compile time).
/// Measured on lavapipe against 4 rows: 38k vs 27k pairs/s at 64 states (docs/networks.md).
pub(crate) const TILE_ROWS: usize = 8;
const _: () = assert!(
    TILE_ROWS == 8,
    "the shader's dense tile unrolls exactly 8 rows"
);
/// Words of the shader's `Params`.
const PARAM_WORDS: usize = 24;

/// The per-call resources, sized for `pair_cap` pairs.
struct Buffers {
    obs_cap: usize,
    pair_cap: usize,
    obs: wgpu::Buffer,
    actions: wgpu::Buffer,
    q: wgpu::Buffer,
    staging: wgpu::Buffer,
    /// `groups[s][d]`: the three activation textures, `s` read and `d` written (`s != d`).
    groups: Vec<Vec<Option<wgpu::BindGroup>>>,
}

struct Pipelines {
    load_obs: wgpu::ComputePipeline,
    load_pairs: wgpu::ComputePipeline,
    dense: wgpu::ComputePipeline,
    layer_norm: wgpu::ComputePipeline,
    head_q: wgpu::ComputePipeline,
    q_min: wgpu::ComputePipeline,
    sample: wgpu::ComputePipeline,
}

/// The kernel built for one model.
pub(crate) struct Tiled {
    pipes: Pipelines,
    layout: wgpu::BindGroupLayout,
    floats: wgpu::Buffer,
    wt_view: wgpu::TextureView,
    params: wgpu::Buffer,
    /// Bytes between two dispatches' parameter blocks.
    stride: usize,
    actor_hidden: Vec<Layer>,
    actor_head: Layer,
    critic_hidden: Vec<Layer>,
    critic_head: Layer,
    /// Weight-texture rows and floats from critic 0's copy of a layer to critic 1's.
    w_net: u32,
    p_net: u32,
    /// Offsets of the observation mean, std, action scale, action bias.
    scalars: [u32; 4],
    /// Texels of one net's activations in a row of an activation texture.
    width4: u32,
    /// Rows an activation texture may have (the adapter's 2-D texture limit).
    row_cap: usize,
    bufs: Option<Buffers>,
    cfg: SacConfig,
}

/// The dispatches of one call.
struct Dispatch {
    pipe: fn(&Pipelines) -> &wgpu::ComputePipeline,
    params: [u32; PARAM_WORDS],
    src: usize,
    dst: usize,
    threads: usize,
}

impl Tiled {
    /// Packs `model` and builds the pipelines; `Unsupported` where a layer does not fit the
    /// adapter's textures.
    pub(crate) fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        model: &SacModel,
        cfg: &SacConfig,
        norm: &ObsNorm,
    ) -> Result<Self, FusedError> {
        let limits = device.limits();
        let max_tex = limits.max_texture_dimension_2d as usize;
        let (width4, rows) = check_fit(model, cfg, max_tex)?;
        let packed = pack(model, cfg, norm, width4, rows)?;
        let module = shader_module(device);
        let layout = bind_group_layout(device);
        let pipes = pipelines(device, &module, &layout);
        let (floats, wt) = upload_weights(device, queue, &packed.pk, width4);
        let stride =
            (4 * PARAM_WORDS).next_multiple_of(limits.min_uniform_buffer_offset_alignment as usize);
        let most = 8 + 2 * (model.actor.hidden.len() + model.qf1.hidden.len()) + 2;
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dispatch params"),
            size: (stride * most) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Tiled {
            pipes,
            layout,
            floats,
            wt_view: wt.create_view(&Default::default()),
            params,
            stride,
            actor_hidden: packed.actor_hidden,
            actor_head: packed.actor_head,
            critic_hidden: packed.critic_hidden,
            critic_head: packed.critic_head,
            w_net: packed.w_net,
            p_net: packed.p_net,
            scalars: packed.scalars,
            width4: width4 as u32,
            row_cap: max_tex / TILE_ROWS * TILE_ROWS,
            bufs: None,
            cfg: cfg.clone(),
        })
    }

    /// The widest layer (input or output), rounded up to a multiple of 4.
    pub(crate) fn max_width(&self) -> usize {
        4 * self.width4 as usize
    }

    /// At most `rows` pairs (rounded down to a multiple of the tile's rows, at least one tile)
    /// per submission.
    pub(crate) fn limit_rows(&mut self, rows: usize) {
        let cap = (rows / TILE_ROWS * TILE_ROWS).max(TILE_ROWS);
        if cap < self.row_cap {
            self.row_cap = cap;
            self.bufs = None;
        }
    }

    /// Pairs one submission holds.
    pub(crate) fn row_cap(&self) -> usize {
        self.row_cap
    }

    /// Forgets the per-call buffers (after a failed call they may be invalid).
    pub(crate) fn reset(&mut self) {
        self.bufs = None;
    }

    /// Makes the per-call buffers, textures and bind groups hold `obs_rows` observations and
    /// `pairs` pairs (kept while they do; grown to powers of two otherwise).
    fn ensure(
        &mut self,
        device: &wgpu::Device,
        obs_rows: usize,
        pairs: usize,
    ) -> Result<(), FusedError> {
        if self
            .bufs
            .as_ref()
            .is_some_and(|b| b.obs_cap >= obs_rows && b.pair_cap >= pairs)
        {
            return Ok(());
        }
        let limits = device.limits();
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        let (old_o, old_p) = self
            .bufs
            .as_ref()
            .map_or((0, 0), |b| (b.obs_cap, b.pair_cap));
        let obs_cap = obs_rows.max(old_o).next_power_of_two();
        // Whole tiles of rows, within the texture limit.
        let pair_cap = pairs
            .max(old_p)
            .next_power_of_two()
            .max(TILE_ROWS)
            .min(self.row_cap);
        let biggest = 4 * (obs_cap * od).max(pair_cap * ad).max(2 * pair_cap) as u64;
        if biggest
            > limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size)
        {
            return Err(FusedError::Unsupported(format!(
                "a call of {obs_rows} observations needs a buffer of {biggest} bytes, over the \
                 adapter's limit"
            )));
        }
        // Q of both critics (then their minimum in the first half).
        let [obs, actions, q, staging] = io_buffers(
            device,
            obs_cap * od,
            pair_cap * ad,
            2 * pair_cap,
            pair_cap * (ad + 1),
        );
        let views = self.activation_views(device, pair_cap);
        let groups = self.bind_groups(device, &views, [&obs, &actions, &q]);
        self.bufs = Some(Buffers {
            obs_cap,
            pair_cap,
            obs,
            actions,
            q,
            staging,
            groups,
        });
        Ok(())
    }

    /// The three activation textures of a call of up to `pair_cap` pairs (a dispatch reads one
    /// and writes another).
    fn activation_views(&self, device: &wgpu::Device, pair_cap: usize) -> Vec<wgpu::TextureView> {
        (0..3)
            .map(|_| {
                device
                    .create_texture(&wgpu::TextureDescriptor {
                        label: Some("activations"),
                        size: wgpu::Extent3d {
                            width: 2 * self.width4,
                            // Rows of pairs (at least the observations), whole tiles.
                            height: pair_cap as u32,
                            depth_or_array_layers: 1,
                        },
                        mip_level_count: 1,
                        sample_count: 1,
                        dimension: wgpu::TextureDimension::D2,
                        format: wgpu::TextureFormat::Rgba32Float,
                        usage: wgpu::TextureUsages::TEXTURE_BINDING
                            | wgpu::TextureUsages::STORAGE_BINDING,
                        view_formats: &[],
                    })
                    .create_view(&Default::default())
            })
            .collect()
    }

    /// The bind groups of a call, `groups[s][d]` reading activation texture `s` and writing `d`
    /// (`None` where `s == d`), over the call's observation, action and Q buffers.
    fn bind_groups(
        &self,
        device: &wgpu::Device,
        views: &[wgpu::TextureView],
        [obs, actions, q]: [&wgpu::Buffer; 3],
    ) -> Vec<Vec<Option<wgpu::BindGroup>>> {
        (0..3)
            .map(|s| {
                (0..3)
                    .map(|d| {
                        (s != d).then(|| {
                            fn e(
                                binding: u32,
                                resource: wgpu::BindingResource<'_>,
                            ) -> wgpu::BindGroupEntry<'_> {
                                wgpu::BindGroupEntry { binding, resource }
                            }
                            device.create_bind_group(&wgpu::BindGroupDescriptor {
                                label: Some("pachs fused tiled"),
                                layout: &self.layout,
                                entries: &[
                                    e(
                                        0,
                                        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                                            buffer: &self.params,
                                            offset: 0,
                                            size: wgpu::BufferSize::new(4 * PARAM_WORDS as u64),
                                        }),
                                    ),
                                    e(1, self.floats.as_entire_binding()),
                                    e(2, wgpu::BindingResource::TextureView(&self.wt_view)),
                                    e(3, wgpu::BindingResource::TextureView(&views[s])),
                                    e(4, wgpu::BindingResource::TextureView(&views[d])),
                                    e(5, obs.as_entire_binding()),
                                    e(6, actions.as_entire_binding()),
                                    e(7, q.as_entire_binding()),
                                ],
                            })
                        })
                    })
                    .collect()
            })
            .collect()
    }

    /// Runs the kernel; see `FusedNet::run` (`noise` and `given` as there).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run<'a>(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        observations: &[f32],
        batch: usize,
        k: usize,
        std_scale: f32,
        noise: Option<&'a [f32]>,
        given: Option<&'a [f32]>,
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        if k > self.row_cap {
            return Err(FusedError::Unsupported(format!(
                "{k} samples per observation, the adapter's textures hold {} rows",
                self.row_cap
            )));
        }
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        // Calls of whole observations that fit the activation textures.
        let per_call = (self.row_cap / k).max(1);
        let (mut acts, mut qs) = (Vec::new(), Vec::new());
        let mut b0 = 0;
        while b0 < batch {
            let n = per_call.min(batch - b0);
            let range = b0 * k * ad..(b0 + n) * k * ad;
            let pick = |v: Option<&'a [f32]>| v.map(|v| &v[range.clone()]);
            let (a, q) = self.submit_and_read(
                device,
                queue,
                &observations[b0 * od..(b0 + n) * od],
                n,
                k,
                std_scale,
                pick(noise),
                pick(given),
            )?;
            acts.extend(a);
            qs.extend(q);
            b0 += n;
        }
        Ok((acts, qs))
    }

    #[allow(clippy::too_many_arguments)]
    fn submit_and_read(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        observations: &[f32],
        batch: usize,
        k: usize,
        std_scale: f32,
        noise: Option<&[f32]>,
        given: Option<&[f32]>,
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        let pairs = batch * k;
        self.ensure(device, batch, pairs)?;
        let ad = self.cfg.act_dim;
        let plan = self.plan(batch, k, noise.is_some(), std_scale);
        let mut bytes = vec![0u8; self.stride * plan.len()];
        let mut grids = Vec::with_capacity(plan.len());
        for (i, d) in plan.iter().enumerate() {
            let (x, y) = grid(d.threads, WG);
            let mut w = d.params;
            w[7] = x;
            bytes[i * self.stride..i * self.stride + 4 * PARAM_WORDS]
                .copy_from_slice(bytemuck::cast_slice(&w));
            grids.push((x, y));
        }
        let b = self.bufs.as_ref().expect("ensured");
        queue.write_buffer(&self.params, 0, &bytes);
        queue.write_buffer(&b.obs, 0, bytemuck::cast_slice(observations));
        if let Some(v) = noise.or(given) {
            queue.write_buffer(&b.actions, 0, bytemuck::cast_slice(v));
        }
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("propose (tiled)"),
                timestamp_writes: None,
            });
            for (i, (d, (x, y))) in plan.iter().zip(&grids).enumerate() {
                let group = b.groups[d.src][d.dst].as_ref().expect("src != dst");
                pass.set_pipeline((d.pipe)(&self.pipes));
                pass.set_bind_group(0, group, &[(i * self.stride) as u32]);
                pass.dispatch_workgroups(*x, *y, 1);
            }
        }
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

/// The tiled shader, with its tile rows and workgroup size filled in.
fn shader_module(device: &wgpu::Device) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("propose_tiled.wgsl"),
        source: wgpu::ShaderSource::Wgsl(
            SHADER
                .replace("{TR}", &TILE_ROWS.to_string())
                .replace("{WG}", &WG.to_string())
                .into(),
        ),
    })
}

/// The one bind group layout every dispatch uses: its parameter block (a dynamic offset), the
/// weights (floats and texture), the activation textures read and written, and the call's
/// observations, actions and Q values.
fn bind_group_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let buffer =
        |binding: u32, ty: wgpu::BufferBindingType, dynamic: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: dynamic,
                min_binding_size: None,
            },
            count: None,
        };
    let sampled = |binding: u32| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: false },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    };
    use wgpu::BufferBindingType as B;
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("pachs fused tiled"),
        entries: &[
            buffer(0, B::Uniform, true),
            buffer(1, B::Storage { read_only: true }, false),
            sampled(2),
            sampled(3),
            wgpu::BindGroupLayoutEntry {
                binding: 4,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::StorageTexture {
                    access: wgpu::StorageTextureAccess::WriteOnly,
                    format: wgpu::TextureFormat::Rgba32Float,
                    view_dimension: wgpu::TextureViewDimension::D2,
                },
                count: None,
            },
            buffer(5, B::Storage { read_only: true }, false),
            buffer(6, B::Storage { read_only: false }, false),
            buffer(7, B::Storage { read_only: false }, false),
        ],
    })
}

/// The seven entry points of `module` as compute pipelines on `layout`.
fn pipelines(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::BindGroupLayout,
) -> Pipelines {
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("pachs fused tiled"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    let pipeline = |entry: &str| {
        device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&pl),
            module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        })
    };
    Pipelines {
        load_obs: pipeline("load_obs"),
        load_pairs: pipeline("load_pairs"),
        dense: pipeline("dense"),
        layer_norm: pipeline("layer_norm"),
        head_q: pipeline("head_q"),
        q_min: pipeline("q_min"),
        sample: pipeline("sample"),
    }
}
