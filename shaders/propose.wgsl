// The fused proposal step of a SAC actor + twin critic (pachs, `--backend fused`).
//
// Two entry points, recorded in one command buffer:
//   actor:  observations [B][obs] -> actions [B][K][act]
//           (normalise, ReLU MLP, mean and log-std heads, log-std bounded as CleanRL / ManiSkill
//           do, a = tanh(mean + exp(log_std) * std_scale * eps) * scale + bias, eps supplied)
//   critic: (observation, action) pairs [B*K] -> min(Q1, Q2) [B*K]
//           (normalise, concat, ReLU MLP with optional LayerNorm, scalar head, twice)
//
// A workgroup of WG threads handles P rows (observations or pairs) at once: the rows'
// activations live in workgroup memory, thread t computes the outputs t, t + WG, ... of a layer
// for all P rows, so each weight read serves P rows. Every row is computed the same way whatever
// the batch, so an answer does not depend on which other rows shared its call.
//
// The host substitutes the constants below (`{WG}`, `{P}`, `{MAXW}`, `{OUTS}`, `{MAXA}`) for the
// model being loaded; see src/policy/fused.rs for the weight layout and the layer table.

const WG: u32 = {WG}u;      // threads per workgroup
const P: u32 = {P}u;        // rows per workgroup
const MAXW: u32 = {MAXW}u;  // widest layer input or output (a multiple of WG)
const OUTS: u32 = {OUTS}u;  // MAXW / WG: outputs per thread per row
const MAXA: u32 = {MAXA}u;  // largest action dimension (2 * MAXA <= WG)
const NONE: u32 = 0xffffffffu;
const LN_EPS: f32 = 1e-5;

struct Params {
    rows: u32,        // observations (actor) or pairs (critic)
    k: u32,           // samples per observation
    obs_dim: u32,
    act_dim: u32,
    std_scale: f32,
    log_std_min: f32,
    log_std_max: f32,
    groups_x: u32,    // workgroups along x (a 2-D grid when there are more than 65,535)
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> table: array<u32>;
@group(0) @binding(3) var<storage, read> obs: array<f32>;
@group(0) @binding(4) var<storage, read> eps: array<f32>;
@group(0) @binding(5) var<storage, read_write> actions: array<f32>;
@group(0) @binding(6) var<storage, read_write> q: array<f32>;

var<workgroup> h: array<f32, P * MAXW>;
var<workgroup> red: array<f32, P * WG>;
var<workgroup> stats: array<f32, 2u * P>;
var<workgroup> heads: array<f32, P * 2u * MAXA>;
var<workgroup> q1: array<f32, P>;

// Table: [0] actor hidden layers La, [1] critic hidden layers Lc, [2] obs mean offset,
// [3] obs std offset, [4] action scale offset, [5] action bias offset, [6], [7] unused;
// then La + 2 actor layers (hidden..., mean head, log-std head) of 4 words
// (weight offset, bias offset or NONE, inputs, outputs); then two critics of Lc + 1 layers of
// 6 words (weight, bias, inputs, outputs, LayerNorm gamma or NONE, beta or NONE).
fn actor_layer(l: u32) -> u32 { return 8u + 4u * l; }
fn critic_layer(c: u32, l: u32) -> u32 {
    let la = table[0];
    let lc = table[1];
    return 8u + 4u * (la + 2u) + 6u * ((lc + 1u) * c + l);
}

fn row_base(wid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * params.groups_x) * P;
}

fn normalised(i: u32, v: f32) -> f32 {
    return (v - weights[table[2] + i]) / weights[table[3] + i];
}

// h[p][0..n_out] = act(h[p][0..n_in] W + b) for the P rows, in place. With LayerNorm
// (gamma != NONE) the pre-activation is normalised over the n_out outputs of each row first.
fn dense(tid: u32, w_off: u32, b_off: u32, n_in: u32, n_out: u32, gamma: u32, beta: u32) {
    var acc: array<f32, OUTS * P>;
    for (var m = 0u; m < OUTS; m++) {
        let j = tid + WG * m;
        if (j < n_out) {
            var b = 0.0;
            if (b_off != NONE) { b = weights[b_off + j]; }
            var a: array<f32, P>;
            for (var i = 0u; i < n_in; i++) {
                let w = weights[w_off + i * n_out + j];
                for (var p = 0u; p < P; p++) {
                    a[p] = fma(h[p * MAXW + i], w, a[p]);
                }
            }
            for (var p = 0u; p < P; p++) { acc[m * P + p] = a[p] + b; }
        }
    }
    if (gamma != NONE) {
        // Mean, then the (biased) variance of each row, reduced over the workgroup.
        for (var ph = 0u; ph < 2u; ph++) {
            for (var p = 0u; p < P; p++) {
                var s = 0.0;
                for (var m = 0u; m < OUTS; m++) {
                    let j = tid + WG * m;
                    if (j < n_out) {
                        if (ph == 0u) {
                            s += acc[m * P + p];
                        } else {
                            let d = acc[m * P + p] - stats[p];
                            s += d * d;
                        }
                    }
                }
                red[p * WG + tid] = s;
            }
            workgroupBarrier();
            if (tid < P) {
                var s = 0.0;
                for (var t = 0u; t < WG; t++) { s += red[tid * WG + t]; }
                if (ph == 0u) {
                    stats[tid] = s / f32(n_out);
                } else {
                    stats[P + tid] = inverseSqrt(s / f32(n_out) + LN_EPS);
                }
            }
            workgroupBarrier();
        }
    }
    // Every thread has read its inputs: the outputs may overwrite them.
    workgroupBarrier();
    for (var m = 0u; m < OUTS; m++) {
        let j = tid + WG * m;
        if (j < n_out) {
            for (var p = 0u; p < P; p++) {
                var v = acc[m * P + p];
                if (gamma != NONE) {
                    v = (v - stats[p]) * stats[P + p] * weights[gamma + j];
                    if (beta != NONE) { v += weights[beta + j]; }
                }
                h[p * MAXW + j] = max(v, 0.0);
            }
        }
    }
    workgroupBarrier();
}

@compute @workgroup_size(WG)
fn actor(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let r0 = row_base(wid);
    let od = params.obs_dim;
    let ad = params.act_dim;
    for (var idx = tid; idx < P * od; idx += WG) {
        let p = idx / od;
        let i = idx % od;
        let r = r0 + p;
        var v = 0.0;
        if (r < params.rows) { v = normalised(i, obs[r * od + i]); }
        h[p * MAXW + i] = v;
    }
    workgroupBarrier();
    let la = table[0];
    for (var l = 0u; l < la; l++) {
        let e = actor_layer(l);
        dense(tid, table[e], table[e + 1u], table[e + 2u], table[e + 3u], NONE, NONE);
    }
    // The two heads side by side: thread j < ad computes mean j, ad <= j < 2 ad log-std j - ad.
    if (tid < 2u * ad) {
        var e = actor_layer(la);
        var j = tid;
        if (tid >= ad) {
            e = actor_layer(la + 1u);
            j = tid - ad;
        }
        let w_off = table[e];
        let b_off = table[e + 1u];
        let n_in = table[e + 2u];
        var b = 0.0;
        if (b_off != NONE) { b = weights[b_off + j]; }
        var a: array<f32, P>;
        for (var i = 0u; i < n_in; i++) {
            let w = weights[w_off + i * ad + j];
            for (var p = 0u; p < P; p++) { a[p] = fma(h[p * MAXW + i], w, a[p]); }
        }
        for (var p = 0u; p < P; p++) { heads[p * 2u * MAXA + tid] = a[p] + b; }
    }
    workgroupBarrier();
    let k = params.k;
    let lo = params.log_std_min;
    let hi = params.log_std_max;
    for (var idx = tid; idx < P * k * ad; idx += WG) {
        let p = idx / (k * ad);
        let r = r0 + p;
        if (r < params.rows) {
            let s = (idx / ad) % k;
            let d = idx % ad;
            let mean = heads[p * 2u * MAXA + d];
            let raw = tanh(heads[p * 2u * MAXA + ad + d]);
            let log_std = (raw + 1.0) * (0.5 * (hi - lo)) + lo;
            let o = (r * k + s) * ad + d;
            let u = mean + exp(log_std) * params.std_scale * eps[o];
            actions[o] = tanh(clamp(u, -30.0, 30.0)) * weights[table[4] + d] + weights[table[5] + d];
        }
    }
}

// The critic `c`'s value for each of the P rows in h (its input), into q1 or returned via red.
fn critic_net(tid: u32, c: u32) {
    let lc = table[1];
    for (var l = 0u; l < lc; l++) {
        let e = critic_layer(c, l);
        dense(tid, table[e], table[e + 1u], table[e + 2u], table[e + 3u], table[e + 4u], table[e + 5u]);
    }
    // The scalar head: each thread a partial dot product, reduced per row.
    let e = critic_layer(c, lc);
    let w_off = table[e];
    let n_in = table[e + 2u];
    for (var p = 0u; p < P; p++) {
        var s = 0.0;
        for (var i = tid; i < n_in; i += WG) { s = fma(h[p * MAXW + i], weights[w_off + i], s); }
        red[p * WG + tid] = s;
    }
    workgroupBarrier();
    if (tid < P) {
        var s = 0.0;
        for (var t = 0u; t < WG; t++) { s += red[tid * WG + t]; }
        if (table[e + 1u] != NONE) { s += weights[table[e + 1u]]; }
        stats[tid] = s;
    }
    workgroupBarrier();
}

fn load_pairs(tid: u32, r0: u32) {
    let od = params.obs_dim;
    let ad = params.act_dim;
    let n = od + ad;
    for (var idx = tid; idx < P * n; idx += WG) {
        let p = idx / n;
        let i = idx % n;
        let r = r0 + p;
        var v = 0.0;
        if (r < params.rows) {
            if (i < od) {
                v = normalised(i, obs[(r / params.k) * od + i]);
            } else {
                v = actions[r * ad + (i - od)];
            }
        }
        h[p * MAXW + i] = v;
    }
    workgroupBarrier();
}

@compute @workgroup_size(WG)
fn critic(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let r0 = row_base(wid);
    load_pairs(tid, r0);
    critic_net(tid, 0u);
    if (tid < P) { q1[tid] = stats[tid]; }
    workgroupBarrier();
    load_pairs(tid, r0);
    critic_net(tid, 1u);
    if (tid < P && r0 + tid < params.rows) {
        q[r0 + tid] = min(q1[tid], stats[tid]);
    }
}
