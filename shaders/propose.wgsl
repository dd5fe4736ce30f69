// The fused proposal step of a SAC actor + twin critic (pachs, `--backend fused`).
//
// Two entry points, recorded in one command buffer:
//   actor:  observations [B][obs] -> actions [B][K][act]
//           (normalise, ReLU MLP, mean and log-std heads, log-std bounded as CleanRL / ManiSkill
//           do, a = tanh(mean + exp(log_std) * std_scale * eps) * scale + bias; the noise eps
//           arrives in the actions buffer and is overwritten by the actions)
//   critic: (observation, action) pairs [B*K] -> min(Q1, Q2) [B*K]
//           (normalise, concat, ReLU MLP with optional LayerNorm, scalar head, twice)
//
// A workgroup of WG threads handles P rows (observations or pairs), P a multiple of 4. The
// activations live in workgroup memory as vec4s across 4 rows (`hv[g * MAXW + i]` holds unit i
// of rows 4g..4g+3), in two halves that layers read from and write to in turn. An invocation
// computes 4 consecutive units of 4 rows: per input it loads one vec4 of activations and one
// vec4 of weights (the weights are stored with their output columns padded to a multiple of 4)
// and does 4 vector FMAs. Accumulators are named variables, not arrays (software rasterisers
// such as llvmpipe spill per-invocation arrays to memory).
//
// Every row is computed by the same instructions in the same order whatever the batch, so an
// answer does not depend on which other rows shared its call.
//
// The host substitutes `{WG}`, `{P}` and `{MAXW}` for the model being loaded; see
// src/policy/fused.rs for the weight layout and the layer table.

const WG: u32 = {WG}u;      // threads per workgroup
const P: u32 = {P}u;        // rows per workgroup: 4 or 8
const G: u32 = P / 4u;      // groups of 4 rows
const MAXW: u32 = {MAXW}u;  // widest layer input or output, a multiple of 8
const HALF: u32 = G * MAXW; // one half of the activation memory, in vec4s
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
// The same buffer twice: scalars (normalisation, action scale) and vec4 rows of weight matrices.
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> w4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> table: array<u32>;
@group(0) @binding(4) var<storage, read> obs: array<f32>;
@group(0) @binding(5) var<storage, read_write> actions: array<f32>;
@group(0) @binding(6) var<storage, read_write> q: array<f32>;

var<workgroup> hv: array<vec4<f32>, 2u * HALF>;
var<workgroup> stats: array<f32, 2u * P>;
var<workgroup> q1: array<f32, P>;

// Table: [0] actor hidden layers La, [1] critic hidden layers Lc, [2] obs mean offset,
// [3] obs std offset, [4] action scale offset, [5] action bias offset (in floats), [6], [7]
// unused; then La + 2 actor layers (hidden..., mean head, log-std head) of 4 words, then two
// critics of Lc + 1 layers of 6 words: weight offset and bias offset (in vec4s; bias NONE when
// absent), inputs, outputs (unpadded), LayerNorm gamma and beta offsets (critics only, in
// floats, NONE when absent).
fn actor_layer(l: u32) -> u32 { return 8u + 4u * l; }
fn critic_layer(c: u32, l: u32) -> u32 {
    return 8u + 4u * (table[0] + 2u) + 6u * ((table[1] + 1u) * c + l);
}

fn row_base(wid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * params.groups_x) * P;
}

fn normalised(i: u32, v: f32) -> f32 {
    return (v - weights[table[2] + i]) / weights[table[3] + i];
}

// out = in W + b (then ReLU when `relu`) for all P rows (rows past the batch hold zeros).
// W is [n_in][n4] vec4s row-major (n4 = outputs / 4, rounded up; padded columns are zero).
// Invocation t computes units 4 j4 .. 4 j4 + 3 (j4 = t, t + WG, ...) of every row: the
// activations it reads are the same for the whole workgroup (one broadcast load per input and
// row group), the weights are consecutive across invocations.
fn affine(tid: u32, src: u32, dst: u32, e: u32, relu: bool) {
    let w_off = table[e];
    let b_off = table[e + 1u];
    let n_in = table[e + 2u];
    let n4 = (table[e + 3u] + 3u) / 4u;
    for (var j4 = tid; j4 < n4; j4 += WG) {
        var a0 = vec4<f32>(0.0);
        var a1 = vec4<f32>(0.0);
        var a2 = vec4<f32>(0.0);
        var a3 = vec4<f32>(0.0);
        var b0 = vec4<f32>(0.0);
        var b1 = vec4<f32>(0.0);
        var b2 = vec4<f32>(0.0);
        var b3 = vec4<f32>(0.0);
        var wi = w_off + j4;
        for (var i = 0u; i < n_in; i++) {
            let w = w4[wi];
            let v = hv[src + i];
            a0 = fma(vec4<f32>(v.x), w, a0);
            a1 = fma(vec4<f32>(v.y), w, a1);
            a2 = fma(vec4<f32>(v.z), w, a2);
            a3 = fma(vec4<f32>(v.w), w, a3);
            if (G == 2u) {
                let u = hv[src + MAXW + i];
                b0 = fma(vec4<f32>(u.x), w, b0);
                b1 = fma(vec4<f32>(u.y), w, b1);
                b2 = fma(vec4<f32>(u.z), w, b2);
                b3 = fma(vec4<f32>(u.w), w, b3);
            }
            wi += n4;
        }
        if (b_off != NONE) {
            let b = w4[b_off + j4];
            a0 += b;
            a1 += b;
            a2 += b;
            a3 += b;
            b0 += b;
            b1 += b;
            b2 += b;
            b3 += b;
        }
        if (relu) {
            a0 = max(a0, vec4<f32>(0.0));
            a1 = max(a1, vec4<f32>(0.0));
            a2 = max(a2, vec4<f32>(0.0));
            a3 = max(a3, vec4<f32>(0.0));
            b0 = max(b0, vec4<f32>(0.0));
            b1 = max(b1, vec4<f32>(0.0));
            b2 = max(b2, vec4<f32>(0.0));
            b3 = max(b3, vec4<f32>(0.0));
        }
        let o = dst + 4u * j4;
        hv[o] = vec4<f32>(a0.x, a1.x, a2.x, a3.x);
        hv[o + 1u] = vec4<f32>(a0.y, a1.y, a2.y, a3.y);
        hv[o + 2u] = vec4<f32>(a0.z, a1.z, a2.z, a3.z);
        hv[o + 3u] = vec4<f32>(a0.w, a1.w, a2.w, a3.w);
        if (G == 2u) {
            hv[o + MAXW] = vec4<f32>(b0.x, b1.x, b2.x, b3.x);
            hv[o + MAXW + 1u] = vec4<f32>(b0.y, b1.y, b2.y, b3.y);
            hv[o + MAXW + 2u] = vec4<f32>(b0.z, b1.z, b2.z, b3.z);
            hv[o + MAXW + 3u] = vec4<f32>(b0.w, b1.w, b2.w, b3.w);
        }
    }
    workgroupBarrier();
}

// A hidden layer: affine, then LayerNorm over each row's outputs (gamma != NONE), then ReLU.
fn hidden(tid: u32, rows: u32, src: u32, dst: u32, e: u32, gamma: u32, beta: u32) {
    if (gamma == NONE) {
        affine(tid, src, dst, e, true);
        return;
    }
    affine(tid, src, dst, e, false);
    let n_out = table[e + 3u];
    if (tid < rows) {
        let x = dst + (tid / 4u) * MAXW;
        let c = tid % 4u;
        var s = 0.0;
        for (var j = 0u; j < n_out; j++) { s += hv[x + j][c]; }
        let mean = s / f32(n_out);
        var v = 0.0;
        for (var j = 0u; j < n_out; j++) {
            let d = hv[x + j][c] - mean;
            v = fma(d, d, v);
        }
        stats[tid] = mean;
        stats[P + tid] = inverseSqrt(v / f32(n_out) + LN_EPS);
    }
    workgroupBarrier();
    let groups = (rows + 3u) / 4u;
    for (var idx = tid; idx < groups * n_out; idx += WG) {
        let g = idx / n_out;
        let j = idx - g * n_out;
        let o = dst + g * MAXW + j;
        let mean = vec4<f32>(stats[4u * g], stats[4u * g + 1u], stats[4u * g + 2u], stats[4u * g + 3u]);
        let inv = vec4<f32>(stats[P + 4u * g], stats[P + 4u * g + 1u], stats[P + 4u * g + 2u], stats[P + 4u * g + 3u]);
        var v = (hv[o] - mean) * inv * weights[gamma + j];
        if (beta != NONE) { v += vec4<f32>(weights[beta + j]); }
        hv[o] = max(v, vec4<f32>(0.0));
    }
    workgroupBarrier();
}

@compute @workgroup_size(WG)
fn actor(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let r0 = row_base(wid);
    if (r0 >= params.rows) { return; }
    let rows = min(P, params.rows - r0);
    let od = params.obs_dim;
    let ad = params.act_dim;
    // One whole vec4 (4 rows of one input) per invocation: no two invocations write parts of
    // the same vector.
    for (var idx = tid; idx < G * od; idx += WG) {
        let g = idx / od;
        let i = idx - g * od;
        var v = vec4<f32>(0.0);
        for (var c = 0u; c < 4u; c++) {
            let p = 4u * g + c;
            if (p < rows) { v[c] = normalised(i, obs[(r0 + p) * od + i]); }
        }
        hv[g * MAXW + i] = v;
    }
    workgroupBarrier();
    let la = table[0];
    var src = 0u;
    for (var l = 0u; l < la; l++) {
        hidden(tid, rows, src, HALF - src, actor_layer(l), NONE, NONE);
        src = HALF - src;
    }
    // Mean head into the other half at unit 0, log-std head at unit MAXW / 2 (act <= MAXW / 2).
    let dst = HALF - src;
    affine(tid, src, dst, actor_layer(la), false);
    affine(tid, src, dst + MAXW / 2u, actor_layer(la + 1u), false);
    let k = params.k;
    let lo = params.log_std_min;
    let hi = params.log_std_max;
    for (var idx = tid; idx < rows * k * ad; idx += WG) {
        let p = idx / (k * ad);
        let s = (idx / ad) % k;
        let d = idx % ad;
        let x = dst + (p / 4u) * MAXW;
        let mean = hv[x + d][p % 4u];
        let raw = tanh(clamp(hv[x + MAXW / 2u + d][p % 4u], -30.0, 30.0));
        let log_std = (raw + 1.0) * (0.5 * (hi - lo)) + lo;
        let o = ((r0 + p) * k + s) * ad + d;
        let u = mean + exp(log_std) * params.std_scale * actions[o];
        actions[o] = tanh(clamp(u, -30.0, 30.0)) * weights[table[4] + d] + weights[table[5] + d];
    }
}

fn load_pairs(tid: u32, r0: u32, rows: u32) {
    let od = params.obs_dim;
    let ad = params.act_dim;
    let n = od + ad;
    for (var idx = tid; idx < G * n; idx += WG) {
        let g = idx / n;
        let i = idx - g * n;
        var v = vec4<f32>(0.0);
        for (var c = 0u; c < 4u; c++) {
            let p = 4u * g + c;
            let r = r0 + p;
            if (p < rows) {
                if (i < od) {
                    v[c] = normalised(i, obs[(r / params.k) * od + i]);
                } else {
                    v[c] = actions[r * ad + (i - od)];
                }
            }
        }
        hv[g * MAXW + i] = v;
    }
    workgroupBarrier();
}

// Critic `c` on the pairs loaded into the first half; its values end up in stats[0..rows].
fn critic_net(tid: u32, rows: u32, c: u32) {
    let lc = table[1];
    var src = 0u;
    for (var l = 0u; l < lc; l++) {
        let e = critic_layer(c, l);
        hidden(tid, rows, src, HALF - src, e, table[e + 4u], table[e + 5u]);
        src = HALF - src;
    }
    let dst = HALF - src;
    affine(tid, src, dst, critic_layer(c, lc), false);
    if (tid < rows) { stats[tid] = hv[dst + (tid / 4u) * MAXW][tid % 4u]; }
    workgroupBarrier();
}

@compute @workgroup_size(WG)
fn critic(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let r0 = row_base(wid);
    if (r0 >= params.rows) { return; }
    let rows = min(P, params.rows - r0);
    load_pairs(tid, r0, rows);
    critic_net(tid, rows, 0u);
    if (tid < rows) { q1[tid] = stats[tid]; }
    workgroupBarrier();
    load_pairs(tid, r0, rows);
    critic_net(tid, rows, 1u);
    if (tid < rows) { q[r0 + tid] = min(q1[tid], stats[tid]); }
}
