//! Packing a model for the tiled layout ([`super`]): the weight texture's texels (every
//! layer transposed, a texel holding 4 inputs of one output unit, units padded to 4; the twin
//! critics one after the other) and the float buffer (observation normalisation, action scale
//! and bias, biases, LayerNorm parameters), with each layer's place in them. The texture's size
//! is checked against the adapter before anything is packed; both are uploaded at the end.

use crate::policy::fused::gpu::{FusedError, NONE};
use crate::policy::sac::{to_vec, Actor, SacConfig, SacModel};
use crate::policy::weights::ObsNorm;
use burn::nn::Linear;

/// One layer's place in the weight texture and the float buffer (net 0's copy for critics).
#[derive(Clone, Copy, Debug)]
pub(super) struct Layer {
    pub(super) n_in: u32,
    pub(super) n_out: u32,
    /// First row in the weight texture.
    pub(super) w_y: u32,
    /// Offsets in floats (`NONE`: absent).
    pub(super) bias: u32,
    pub(super) gamma: u32,
    pub(super) beta: u32,
}

/// A layer without weights: the parameters of the dispatches that only move or combine values.
pub(super) const NO_LAYER: Layer = Layer {
    n_in: 0,
    n_out: 0,
    w_y: 0,
    bias: NONE,
    gamma: NONE,
    beta: NONE,
};

/// What the host packs: the weight texture's texels and the float buffer, and the layers.
pub(super) struct Packing {
    pub(super) texels: Vec<[f32; 4]>,
    /// Texels per row of the weight texture.
    width: usize,
    pub(super) rows: usize,
    pub(super) floats: Vec<f32>,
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

/// A packed model: the buffers' contents and where each layer lies in them.
pub(super) struct Packed {
    pub(super) pk: Packing,
    /// Offsets of the observation mean, std, action scale, action bias.
    pub(super) scalars: [u32; 4],
    pub(super) actor_hidden: Vec<Layer>,
    pub(super) actor_head: Layer,
    /// Critic 0's layers (critic 1's lie `w_net` rows and `p_net` floats further).
    pub(super) critic_hidden: Vec<Layer>,
    pub(super) critic_head: Layer,
    pub(super) w_net: u32,
    pub(super) p_net: u32,
}

/// Checks that `model` fits the adapter's textures (`max_tex` texels a side) before anything
/// is packed; returns the activations' width in texels per net and the weight texture's rows.
/// `Unsupported` where a layer is too wide, the weights too many, or the critics' depths differ.
pub(super) fn check_fit(
    model: &SacModel,
    cfg: &SacConfig,
    max_tex: usize,
) -> Result<(usize, usize), FusedError> {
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
    Ok((width4, rows))
}

/// Packs `model` (already checked by [`check_fit`], which gave `width4` and `rows`): the
/// scalars, the actor, the two critics; `Unsupported` where the actor's heads or the critics
/// differ in shape, or a weight is not finite.
pub(super) fn pack(
    model: &SacModel,
    cfg: &SacConfig,
    norm: &ObsNorm,
    width4: usize,
    rows: usize,
) -> Result<Packed, FusedError> {
    let mut pk = Packing {
        texels: Vec::new(),
        width: width4,
        rows: 0,
        floats: Vec::new(),
    };
    let a = &model.actor;
    let scalars = [
        pk.push(&norm.mean),
        pk.push(&norm.std),
        pk.push(&to_vec(a.action_scale.val())),
        pk.push(&to_vec(a.action_bias.val())),
    ];
    let actor_hidden: Vec<Layer> = a.hidden.iter().map(|l| pk.linear(l)).collect();
    let actor_head = pack_actor_head(&mut pk, a, cfg.act_dim)?;
    let (mut nets, w_net, p_net) = pack_critics(&mut pk, model);
    check_twins(&nets, w_net, p_net)?;
    debug_assert_eq!(pk.rows, rows);
    if pk.floats.iter().any(|v| !v.is_finite())
        || pk.texels.iter().flatten().any(|v| !v.is_finite())
    {
        return Err(FusedError::Unsupported("non-finite weights".into()));
    }
    let (critic_hidden, critic_head) = nets.swap_remove(0);
    Ok(Packed {
        pk,
        scalars,
        actor_hidden,
        actor_head,
        critic_hidden,
        critic_head,
        w_net,
        p_net,
    })
}

/// Packs the actor's mean and log-std heads side by side as one layer of `2 x ad` units.
fn pack_actor_head(pk: &mut Packing, a: &Actor, ad: usize) -> Result<Layer, FusedError> {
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
    Ok(Layer {
        n_in: head_in as u32,
        n_out: 2 * ad as u32,
        w_y,
        bias,
        gamma: NONE,
        beta: NONE,
    })
}

/// Packs the two critics the same way one after the other; returns each one's hidden layers
/// and head, and how far net 1's copy of a layer lies after net 0's (`w_net` rows, `p_net`
/// floats).
fn pack_critics(pk: &mut Packing, model: &SacModel) -> (Vec<(Vec<Layer>, Layer)>, u32, u32) {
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
    (nets, w_net, p_net)
}

/// Fails unless critic 1's every layer has critic 0's shape and lies exactly `w_net` rows and
/// `p_net` floats after it (one dispatch serves both).
fn check_twins(nets: &[(Vec<Layer>, Layer)], w_net: u32, p_net: u32) -> Result<(), FusedError> {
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
    Ok(())
}

/// Uploads the packed weights: the float buffer and the weight texture (`width4` texels wide).
pub(super) fn upload_weights(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    pk: &Packing,
    width4: usize,
) -> (wgpu::Buffer, wgpu::Texture) {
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
    (floats, wt)
}
