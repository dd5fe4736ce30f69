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

use super::gpu::{grid, io_buffers, submit_and_read_back, FusedError, NONE};
use crate::policy::sac::{to_vec, SacConfig, SacModel};
use crate::policy::weights::ObsNorm;
use burn::nn::Linear;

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

/// One layer's place in the weight texture and the float buffer (net 0's copy for critics).
#[derive(Clone, Copy, Debug)]
struct Layer {
    n_in: u32,
    n_out: u32,
    /// First row in the weight texture.
    w_y: u32,
    /// Offsets in floats (`NONE`: absent).
    bias: u32,
    gamma: u32,
    beta: u32,
}

/// What the host packs: the weight texture's texels and the float buffer, and the layers.
struct Packing {
    texels: Vec<[f32; 4]>,
    /// Texels per row of the weight texture.
    width: usize,
    rows: usize,
    floats: Vec<f32>,
}

impl Packing {
    /// Appends units `0..n_out` of the given `[n_in][n_out]` matrices (side by side: the actor's
    /// two heads become one layer of `2 x act` units) transposed, rows padded to 4; returns the
    /// first row.
    fn matrices(&mut self, mats: &[(&[f32], usize)], n_in: usize) -> u32 {
        let y = self.rows as u32;
        let n_out: usize = mats.iter().map(|m| m.1).sum();
        let padded = n_out.next_multiple_of(4);
        self.texels
            .resize((self.rows + padded) * self.width, [0.0; 4]);
        let mut unit = 0;
        for &(w, cols) in mats {
            for j in 0..cols {
                let row = self.rows + unit;
                for i in 0..n_in {
                    self.texels[row * self.width + i / 4][i % 4] = w[i * cols + j];
                }
                unit += 1;
            }
        }
        self.rows += padded;
        y
    }
    fn push(&mut self, v: &[f32]) -> u32 {
        let off = self.floats.len() as u32;
        self.floats.extend_from_slice(v);
        off
    }
    fn opt(&mut self, v: Option<Vec<f32>>) -> u32 {
        match v {
            Some(v) => self.push(&v),
            None => NONE,
        }
    }
    fn linear(&mut self, l: &Linear) -> Layer {
        let [n_in, n_out] = l.weight.val().dims();
        let w = to_vec(l.weight.val());
        let w_y = self.matrices(&[(&w, n_out)], n_in);
        let bias = self.opt(l.bias.as_ref().map(|b| to_vec(b.val())));
        Layer {
            n_in: n_in as u32,
            n_out: n_out as u32,
            w_y,
            bias,
            gamma: NONE,
            beta: NONE,
        }
    }
}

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
        let a = &model.actor;
        let (od, ad) = (cfg.obs_dim, cfg.act_dim);
        let widths: Vec<usize> = a
            .hidden
            .iter()
            .chain(&model.qf1.hidden)
            .chain(&model.qf2.hidden)
            .flat_map(|l| l.weight.val().dims())
            .chain([od, od + ad, 2 * ad])
            .collect();
        let widest = widths.iter().copied().max().unwrap_or(1);
        let width4 = widest.div_ceil(4);
        if 2 * width4 > max_tex {
            return Err(FusedError::Unsupported(format!(
                "a layer of width {widest} needs activation textures {} texels wide, the \
                 adapter allows {max_tex}",
                2 * width4
            )));
        }
        // The weight texture's rows (every layer's units padded to 4; the critics twice), known
        // before anything is packed: a model too large is refused without allocating it.
        let units = |l: &Linear| l.weight.val().dims()[1].next_multiple_of(4);
        let rows: usize = a.hidden.iter().map(units).sum::<usize>()
            + (2 * ad).next_multiple_of(4)
            + [&model.qf1, &model.qf2]
                .iter()
                .map(|q| q.hidden.iter().map(units).sum::<usize>() + units(&q.out))
                .sum::<usize>();
        if rows > max_tex {
            return Err(FusedError::Unsupported(format!(
                "the weights need a texture of {rows} rows (widest layer {widest}), the adapter \
                 allows {max_tex}"
            )));
        }
        if model.qf2.hidden.len() != model.qf1.hidden.len() {
            return Err(FusedError::Unsupported(
                "the two Q networks differ in depth".into(),
            ));
        }
        let mut pk = Packing {
            texels: Vec::new(),
            width: width4,
            rows: 0,
            floats: Vec::new(),
        };
        let scalars = [
            pk.push(&norm.mean),
            pk.push(&norm.std),
            pk.push(&to_vec(a.action_scale.val())),
            pk.push(&to_vec(a.action_bias.val())),
        ];
        let actor_hidden: Vec<Layer> = a.hidden.iter().map(|l| pk.linear(l)).collect();
        let head_in = a.mean.weight.val().dims()[0];
        let (wm, ws) = (to_vec(a.mean.weight.val()), to_vec(a.log_std.weight.val()));
        let w_y = pk.matrices(&[(&wm, ad), (&ws, ad)], head_in);
        let bias = match (&a.mean.bias, &a.log_std.bias) {
            (Some(m), Some(s)) => {
                let off = pk.push(&to_vec(m.val()));
                pk.push(&to_vec(s.val()));
                off
            }
            (None, None) => NONE,
            _ => {
                return Err(FusedError::Unsupported(
                    "one actor head has a bias and the other not".into(),
                ))
            }
        };
        let actor_head = Layer {
            n_in: head_in as u32,
            n_out: 2 * ad as u32,
            w_y,
            bias,
            gamma: NONE,
            beta: NONE,
        };
        // The two critics, packed the same way one after the other: net 1's copy of a layer is
        // `w_net` rows and `p_net` floats after net 0's.
        let mut nets: Vec<(Vec<Layer>, Layer)> = Vec::new();
        let (rows0, floats0) = (pk.rows, pk.floats.len());
        let mut strides = (0u32, 0u32);
        for (c, qn) in [&model.qf1, &model.qf2].into_iter().enumerate() {
            if c == 1 {
                strides = ((pk.rows - rows0) as u32, (pk.floats.len() - floats0) as u32);
            }
            let mut hidden = Vec::new();
            for (i, l) in qn.hidden.iter().enumerate() {
                let mut layer = pk.linear(l);
                if let Some(n) = qn.norms.get(i) {
                    layer.gamma = pk.push(&to_vec(n.gamma.val()));
                    layer.beta = pk.opt(n.beta.as_ref().map(|b| to_vec(b.val())));
                }
                hidden.push(layer);
            }
            let head = pk.linear(&qn.out);
            nets.push((hidden, head));
        }
        let (w_net, p_net) = strides;
        let same = |x: &Layer, y: &Layer| {
            let off = |o: u32| if o == NONE { NONE } else { o + p_net };
            x.n_in == y.n_in
                && x.n_out == y.n_out
                && x.w_y + w_net == y.w_y
                && off(x.bias) == y.bias
                && off(x.gamma) == y.gamma
                && off(x.beta) == y.beta
        };
        let (h0, q0) = &nets[0];
        let (h1, q1) = &nets[1];
        if !(h0.iter().zip(h1).all(|(x, y)| same(x, y)) && same(q0, q1)) {
            return Err(FusedError::Unsupported(
                "the two Q networks differ in shape".into(),
            ));
        }
        debug_assert_eq!(pk.rows, rows);
        if pk.floats.iter().any(|v| !v.is_finite())
            || pk.texels.iter().flatten().any(|v| !v.is_finite())
        {
            return Err(FusedError::Unsupported("non-finite weights".into()));
        }
        let (critic_hidden, critic_head) = nets.swap_remove(0);

        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("propose_tiled.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                SHADER
                    .replace("{TR}", &TILE_ROWS.to_string())
                    .replace("{WG}", &WG.to_string())
                    .into(),
            ),
        });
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
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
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
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("pachs fused tiled"),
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
        let pipes = Pipelines {
            load_obs: pipeline("load_obs"),
            load_pairs: pipeline("load_pairs"),
            dense: pipeline("dense"),
            layer_norm: pipeline("layer_norm"),
            head_q: pipeline("head_q"),
            q_min: pipeline("q_min"),
            sample: pipeline("sample"),
        };
        let floats = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("weights (floats)"),
            size: (4 * pk.floats.len() as u64).max(16),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        queue.write_buffer(&floats, 0, bytemuck::cast_slice(&pk.floats));
        let size = wgpu::Extent3d {
            width: width4 as u32,
            height: pk.rows.max(1) as u32,
            depth_or_array_layers: 1,
        };
        let wt = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("weights (texture)"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        if pk.rows > 0 {
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &wt,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                bytemuck::cast_slice(&pk.texels),
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(16 * width4 as u32),
                    rows_per_image: None,
                },
                size,
            );
        }
        let stride =
            (4 * PARAM_WORDS).next_multiple_of(limits.min_uniform_buffer_offset_alignment as usize);
        let most = 8 + 2 * (a.hidden.len() + model.qf1.hidden.len()) + 2;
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
            actor_hidden,
            actor_head,
            critic_hidden,
            critic_head,
            w_net,
            p_net,
            scalars,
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
        let views: Vec<wgpu::TextureView> = (0..3)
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
            .collect();
        let groups = (0..3)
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
            .collect();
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

    /// The dispatches of one call of `batch` observations and `k` actions each.
    fn plan(&self, batch: usize, k: usize, actor: bool, std_scale: f32) -> Vec<Dispatch> {
        let cfg = &self.cfg;
        let (od, ad) = (cfg.obs_dim as u32, cfg.act_dim as u32);
        let pairs = batch * k;
        let base = |rows: usize, nets: u32, l: &Layer| {
            let mut w = [0u32; PARAM_WORDS];
            w[..21].copy_from_slice(&[
                rows as u32,
                k as u32,
                od,
                ad,
                l.n_in,
                l.n_out,
                nets,
                0, // groups_x, set when encoding
                l.w_y,
                self.w_net,
                l.bias,
                l.gamma,
                l.beta,
                self.p_net,
                0,
                self.width4,
                0,
                self.scalars[0],
                self.scalars[1],
                self.scalars[2],
                self.scalars[3],
            ]);
            w[21] = std_scale.to_bits();
            w[22] = cfg.log_std_min.to_bits();
            w[23] = cfg.log_std_max.to_bits();
            w
        };
        let tiles = |rows: usize, nets: usize, l: &Layer| {
            nets * rows.div_ceil(TILE_ROWS) * (l.n_out as usize).div_ceil(4)
        };
        let none = Layer {
            n_in: 0,
            n_out: 0,
            w_y: 0,
            bias: NONE,
            gamma: NONE,
            beta: NONE,
        };
        let mut out = Vec::new();
        if actor {
            out.push(Dispatch {
                pipe: |p| &p.load_obs,
                params: base(batch, 1, &none),
                src: 1,
                dst: 0,
                threads: batch * (od as usize).div_ceil(4),
            });
            let mut src = 0;
            for l in &self.actor_hidden {
                let mut w = base(batch, 1, l);
                w[16] = 1; // ReLU
                out.push(Dispatch {
                    pipe: |p| &p.dense,
                    params: w,
                    src,
                    dst: 1 - src,
                    threads: tiles(batch, 1, l),
                });
                src = 1 - src;
            }
            out.push(Dispatch {
                pipe: |p| &p.dense,
                params: base(batch, 1, &self.actor_head),
                src,
                dst: 1 - src,
                threads: tiles(batch, 1, &self.actor_head),
            });
            out.push(Dispatch {
                pipe: |p| &p.sample,
                params: base(batch, 1, &none),
                src: 1 - src,
                dst: src,
                threads: pairs * ad as usize,
            });
        }
        out.push(Dispatch {
            pipe: |p| &p.load_pairs,
            params: base(pairs, 1, &none),
            src: 1,
            dst: 0,
            threads: pairs * (od + ad).div_ceil(4) as usize,
        });
        let mut src = 0;
        for (i, l) in self.critic_hidden.iter().enumerate() {
            let mut w = base(pairs, 2, l);
            // Layer 0 reads the input both critics share.
            w[14] = if i == 0 { 0 } else { self.width4 };
            if l.gamma == NONE {
                w[16] = 1;
                out.push(Dispatch {
                    pipe: |p| &p.dense,
                    params: w,
                    src,
                    dst: 1 - src,
                    threads: tiles(pairs, 2, l),
                });
            } else {
                out.push(Dispatch {
                    pipe: |p| &p.dense,
                    params: w,
                    src,
                    dst: 2,
                    threads: tiles(pairs, 2, l),
                });
                let mut n = base(pairs, 2, l);
                n[14] = self.width4;
                out.push(Dispatch {
                    pipe: |p| &p.layer_norm,
                    params: n,
                    src: 2,
                    dst: 1 - src,
                    threads: 2 * pairs,
                });
            }
            src = 1 - src;
        }
        let mut w = base(pairs, 2, &self.critic_head);
        w[14] = if self.critic_hidden.is_empty() {
            0
        } else {
            self.width4
        };
        out.push(Dispatch {
            pipe: |p| &p.head_q,
            params: w,
            src,
            dst: 1 - src,
            threads: 2 * pairs,
        });
        out.push(Dispatch {
            pipe: |p| &p.q_min,
            params: base(pairs, 2, &none),
            src,
            dst: 1 - src,
            threads: pairs,
        });
        out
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
