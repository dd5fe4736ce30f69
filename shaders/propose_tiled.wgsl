// The fused proposal step, tiled layout (pachs, `--backend fused` on software adapters).
//
// The same computation as propose.wgsl (actor: normalise, ReLU MLP, mean and log-std heads,
// bounded log-std, a = tanh(mean + exp(log_std) * std_scale * eps) * scale + bias; twin critic
// on all B x K pairs with optional LayerNorm, min(Q1, Q2)), laid out for llvmpipe, where a
// texel fetch costs about an eighth of a storage-buffer or workgroup-memory vec4 load
// (examples/lavapipe_loads.rs, docs/lavapipe_loads.txt):
//
// - every layer is its own dispatch, all of them in one compute pass of one command buffer;
// - activations live in rgba32float textures, one texel = 4 consecutive units of one row:
//   texel (net * dst_net + u4, row). A layer reads its input with textureLoad and writes its
//   output with textureStore into another texture (the host alternates three);
// - weight matrices live in an rgba32float texture transposed (biases, LayerNorm parameters,
//   normalisation and action scale in a small storage buffer): texel (i4, w_y + unit) holds inputs
//   4 i4 .. 4 i4 + 3 of that output unit (zero-padded), so one fetch serves 4 inputs;
// - an invocation computes a tile of 8 rows x 4 units with named accumulators (no arrays:
//   per-invocation arrays are what llvmpipe's coroutine pass chokes on);
// - the two critics run side by side in the same dispatches (net = 0, 1).
//
// Each row is computed by the same instructions whatever else is in the call, so an answer
// does not depend on the rest of its batch. The host (src/policy/fused_tiled.rs) sets one
// Params block per dispatch (dynamic uniform offset).

const NONE: u32 = 0xffffffffu;
const TR: u32 = {TR}u;      // rows of a dense tile (the host's TILE_ROWS; 8 accumulators)
const WG: u32 = {WG}u;      // threads per workgroup (the host's WG)
const LN_EPS: f32 = 1e-5;

struct Params {
    rows: u32,       // rows of this dispatch: observations (actor) or pairs (critic)
    k: u32,          // samples per observation
    obs_dim: u32,
    act_dim: u32,
    n_in: u32,       // inputs of the layer
    n_out: u32,      // outputs of the layer
    nets: u32,       // 1 (actor) or 2 (the twin critics)
    groups_x: u32,   // workgroups along x (a 2-D grid when there are more than 65,535)
    w_y: u32,        // the layer's first row in the weight texture (net 0)
    w_net: u32,      // rows from net 0's copy of the layer to net 1's
    bias: u32,       // bias offset in floats (NONE: no bias)
    gamma: u32,      // LayerNorm scale offset in floats (layer_norm only)
    beta: u32,       // LayerNorm shift offset in floats (NONE: none)
    p_net: u32,      // floats from net 0's bias / gamma / beta to net 1's
    src_net: u32,    // texels from net 0's input columns to net 1's (0: the nets share the input)
    dst_net: u32,    // texels from net 0's output columns to net 1's
    relu: u32,
    obs_mean: u32,   // offsets in floats: observation mean and std, action scale and bias
    obs_std: u32,
    act_scale: u32,
    act_bias: u32,
    std_scale: f32,
    log_std_min: f32,
    log_std_max: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var wt: texture_2d<f32>;
@group(0) @binding(3) var src: texture_2d<f32>;
@group(0) @binding(4) var dst: texture_storage_2d<rgba32float, write>;
@group(0) @binding(5) var<storage, read> obs: array<f32>;
@group(0) @binding(6) var<storage, read_write> actions: array<f32>;
@group(0) @binding(7) var<storage, read_write> q: array<f32>;

fn index(wid: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * p.groups_x) * WG + lid;
}

fn normalised(i: u32, v: f32) -> f32 {
    return (v - weights[p.obs_mean + i]) / weights[p.obs_std + i];
}

// Normalised observations, one texel per invocation: rows x ceil(obs / 4).
@compute @workgroup_size(WG)
fn load_obs(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    let n4 = (p.obs_dim + 3u) / 4u;
    if (idx >= p.rows * n4) { return; }
    let r = idx / n4;
    let c = idx - r * n4;
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let i = 4u * c + j;
        if (i < p.obs_dim) { v[j] = normalised(i, obs[r * p.obs_dim + i]); }
    }
    textureStore(dst, vec2<u32>(c, r), v);
}

// Critic inputs (normalised observation of the pair's state, then its action), one texel per
// invocation: pairs x ceil((obs + act) / 4), in net 0's columns (both critics read them).
@compute @workgroup_size(WG)
fn load_pairs(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    let od = p.obs_dim;
    let ad = p.act_dim;
    let n4 = (od + ad + 3u) / 4u;
    if (idx >= p.rows * n4) { return; }
    let r = idx / n4;
    let c = idx - r * n4;
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let i = 4u * c + j;
        if (i < od) {
            v[j] = normalised(i, obs[(r / p.k) * od + i]);
        } else if (i < od + ad) {
            v[j] = actions[r * ad + (i - od)];
        }
    }
    textureStore(dst, vec2<u32>(c, r), v);
}

fn bias4(net: u32, u: u32) -> vec4<f32> {
    var b = vec4<f32>(0.0);
    if (p.bias == NONE) { return b; }
    let o = p.bias + net * p.p_net;
    for (var j = 0u; j < 4u; j++) {
        if (u + j < p.n_out) { b[j] = weights[o + u + j]; }
    }
    return b;
}

// out = in W + b (ReLU when p.relu = 1): one invocation per tile of 8 rows x 4 units and net.
@compute @workgroup_size(WG)
fn dense(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    let u4s = (p.n_out + 3u) / 4u;
    let rts = (p.rows + TR - 1u) / TR;
    if (idx >= p.nets * rts * u4s) { return; }
    let net = idx / (rts * u4s);
    let rest = idx - net * rts * u4s;
    let t = rest / u4s;
    let u4 = rest - t * u4s;
    let r0 = TR * t;
    let sx = net * p.src_net;
    let wy = p.w_y + net * p.w_net + 4u * u4;
    let n4 = (p.n_in + 3u) / 4u;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0);
    var a5 = vec4<f32>(0.0);
    var a6 = vec4<f32>(0.0);
    var a7 = vec4<f32>(0.0);
    for (var i = 0u; i < n4; i++) {
        let w0 = textureLoad(wt, vec2<u32>(i, wy), 0);
        let w1 = textureLoad(wt, vec2<u32>(i, wy + 1u), 0);
        let w2 = textureLoad(wt, vec2<u32>(i, wy + 2u), 0);
        let w3 = textureLoad(wt, vec2<u32>(i, wy + 3u), 0);
        let x0 = textureLoad(src, vec2<u32>(sx + i, r0), 0);
        let x1 = textureLoad(src, vec2<u32>(sx + i, r0 + 1u), 0);
        let x2 = textureLoad(src, vec2<u32>(sx + i, r0 + 2u), 0);
        let x3 = textureLoad(src, vec2<u32>(sx + i, r0 + 3u), 0);
        a0 += vec4<f32>(dot(x0, w0), dot(x0, w1), dot(x0, w2), dot(x0, w3));
        a1 += vec4<f32>(dot(x1, w0), dot(x1, w1), dot(x1, w2), dot(x1, w3));
        a2 += vec4<f32>(dot(x2, w0), dot(x2, w1), dot(x2, w2), dot(x2, w3));
        a3 += vec4<f32>(dot(x3, w0), dot(x3, w1), dot(x3, w2), dot(x3, w3));
        let x4 = textureLoad(src, vec2<u32>(sx + i, r0 + 4u), 0);
        let x5 = textureLoad(src, vec2<u32>(sx + i, r0 + 5u), 0);
        let x6 = textureLoad(src, vec2<u32>(sx + i, r0 + 6u), 0);
        let x7 = textureLoad(src, vec2<u32>(sx + i, r0 + 7u), 0);
        a4 += vec4<f32>(dot(x4, w0), dot(x4, w1), dot(x4, w2), dot(x4, w3));
        a5 += vec4<f32>(dot(x5, w0), dot(x5, w1), dot(x5, w2), dot(x5, w3));
        a6 += vec4<f32>(dot(x6, w0), dot(x6, w1), dot(x6, w2), dot(x6, w3));
        a7 += vec4<f32>(dot(x7, w0), dot(x7, w1), dot(x7, w2), dot(x7, w3));
    }
    let b = bias4(net, 4u * u4);
    let relu = p.relu == 1u;
    let dx = net * p.dst_net + u4;
    textureStore(dst, vec2<u32>(dx, r0), finish(a0 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 1u), finish(a1 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 2u), finish(a2 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 3u), finish(a3 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 4u), finish(a4 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 5u), finish(a5 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 6u), finish(a6 + b, relu));
    textureStore(dst, vec2<u32>(dx, r0 + 7u), finish(a7 + b, relu));
}

fn finish(v: vec4<f32>, relu: bool) -> vec4<f32> {
    if (relu) { return max(v, vec4<f32>(0.0)); }
    return v;
}

// LayerNorm over each row's n_out units (biased variance, as Burn's), then ReLU: one
// invocation per row and net. Padded units stay zero.
@compute @workgroup_size(WG)
fn layer_norm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    if (idx >= p.nets * p.rows) { return; }
    let net = idx / p.rows;
    let r = idx - net * p.rows;
    let n = p.n_out;
    let n4 = (n + 3u) / 4u;
    let sx = net * p.src_net;
    var s = 0.0;
    for (var i = 0u; i < n4; i++) {
        s += dot(textureLoad(src, vec2<u32>(sx + i, r), 0), vec4<f32>(1.0));
    }
    let mean = s / f32(n);
    var v = 0.0;
    for (var i = 0u; i < n4; i++) {
        let x = textureLoad(src, vec2<u32>(sx + i, r), 0);
        for (var j = 0u; j < 4u; j++) {
            if (4u * i + j < n) {
                let d = x[j] - mean;
                v = fma(d, d, v);
            }
        }
    }
    let inv = inverseSqrt(v / f32(n) + LN_EPS);
    let go = p.gamma + net * p.p_net;
    let bo = p.beta + net * p.p_net;
    for (var i = 0u; i < n4; i++) {
        let x = textureLoad(src, vec2<u32>(sx + i, r), 0);
        var y = vec4<f32>(0.0);
        for (var j = 0u; j < 4u; j++) {
            let u = 4u * i + j;
            if (u < n) {
                var t = (x[j] - mean) * inv * weights[go + u];
                if (p.beta != NONE) { t += weights[bo + u]; }
                y[j] = max(t, 0.0);
            }
        }
        textureStore(dst, vec2<u32>(net * p.dst_net + i, r), y);
    }
}

// The critics' scalar heads: one invocation per row and net, Q of net c into q[c * rows + r].
@compute @workgroup_size(WG)
fn head_q(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    if (idx >= p.nets * p.rows) { return; }
    let net = idx / p.rows;
    let r = idx - net * p.rows;
    let sx = net * p.src_net;
    let wy = p.w_y + net * p.w_net;
    let n4 = (p.n_in + 3u) / 4u;
    var a = 0.0;
    for (var i = 0u; i < n4; i++) {
        a += dot(textureLoad(src, vec2<u32>(sx + i, r), 0), textureLoad(wt, vec2<u32>(i, wy), 0));
    }
    if (p.bias != NONE) { a += weights[p.bias + net * p.p_net]; }
    q[net * p.rows + r] = a;
}

// min(Q1, Q2) into q[0 .. rows].
@compute @workgroup_size(WG)
fn q_min(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let r = index(wid, lid);
    if (r >= p.rows) { return; }
    q[r] = min(q[r], q[p.rows + r]);
}

// Actions from the heads (mean: units 0 .. act, log-std: units act .. 2 act of the texture the
// head wrote) and the noise found in `actions`, which they overwrite: one invocation per value.
@compute @workgroup_size(WG)
fn sample(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = index(wid, lid);
    let ad = p.act_dim;
    let k = p.k;
    if (idx >= p.rows * k * ad) { return; }
    let r = idx / (k * ad);
    let d = idx % ad;
    let mean = textureLoad(src, vec2<u32>(d / 4u, r), 0)[d % 4u];
    let l = ad + d;
    let raw = tanh(clamp(textureLoad(src, vec2<u32>(l / 4u, r), 0)[l % 4u], -30.0, 30.0));
    let lo = p.log_std_min;
    let hi = p.log_std_max;
    let log_std = (raw + 1.0) * (0.5 * (hi - lo)) + lo;
    let u = mean + exp(log_std) * p.std_scale * actions[idx];
    actions[idx] = tanh(clamp(u, -30.0, 30.0)) * weights[p.act_scale + d] + weights[p.act_bias + d];
}
