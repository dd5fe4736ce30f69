//! The dispatches of one call of the tiled layout: their parameter blocks, texture routing and
//! thread counts, in the order they run (the actor's, then the twin critics').

use super::pack::{Layer, NO_LAYER};
use super::{Dispatch, Tiled, PARAM_WORDS, TILE_ROWS};
use crate::policy::fused::gpu::NONE;

impl Tiled {
    /// The dispatches of one call of `batch` observations and `k` actions each: with `actor`,
    /// the actor's (which sample the actions), then the critics'.
    pub(super) fn plan(
        &self,
        batch: usize,
        k: usize,
        actor: bool,
        std_scale: f32,
    ) -> Vec<Dispatch> {
        let mut out = Vec::new();
        if actor {
            self.plan_actor(&mut out, batch, k, std_scale);
        }
        self.plan_critics(&mut out, batch, k, std_scale);
        out
    }

    /// The parameter block of a dispatch over `rows` rows of `nets` networks for layer `l`, in
    /// a call of `k` actions per observation (`groups_x`, the input offset and the ReLU flag
    /// zero: set by the caller or when encoding).
    fn params(
        &self,
        rows: usize,
        k: usize,
        nets: u32,
        l: &Layer,
        std_scale: f32,
    ) -> [u32; PARAM_WORDS] {
        let cfg = &self.cfg;
        let (od, ad) = (cfg.obs_dim as u32, cfg.act_dim as u32);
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
    }

    /// The actor's dispatches: load the observations, the hidden layers (ReLU), the two heads
    /// in one layer, then sample `k` actions per observation.
    fn plan_actor(&self, out: &mut Vec<Dispatch>, batch: usize, k: usize, std_scale: f32) {
        let (od, ad) = (self.cfg.obs_dim as u32, self.cfg.act_dim as u32);
        let pairs = batch * k;
        let base = |rows: usize, nets: u32, l: &Layer| self.params(rows, k, nets, l, std_scale);
        out.push(Dispatch {
            pipe: |p| &p.load_obs,
            params: base(batch, 1, &NO_LAYER),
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
            params: base(batch, 1, &NO_LAYER),
            src: 1 - src,
            dst: src,
            threads: pairs * ad as usize,
        });
    }

    /// The twin critics' dispatches on all `batch x k` pairs: load the pairs, the hidden layers
    /// (a LayerNorm after each where the critics have them), the heads, then `min(Q1, Q2)`.
    fn plan_critics(&self, out: &mut Vec<Dispatch>, batch: usize, k: usize, std_scale: f32) {
        let (od, ad) = (self.cfg.obs_dim as u32, self.cfg.act_dim as u32);
        let pairs = batch * k;
        let base = |rows: usize, nets: u32, l: &Layer| self.params(rows, k, nets, l, std_scale);
        out.push(Dispatch {
            pipe: |p| &p.load_pairs,
            params: base(pairs, 1, &NO_LAYER),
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
            params: base(pairs, 2, &NO_LAYER),
            src,
            dst: 1 - src,
            threads: pairs,
        });
    }
}

/// Threads of a dense dispatch: one per tile of `TILE_ROWS` rows x 4 units, for each of `nets`
/// networks.
fn tiles(rows: usize, nets: usize, l: &Layer) -> usize {
    nets * rows.div_ceil(TILE_ROWS) * (l.n_out as usize).div_ceil(4)
}
