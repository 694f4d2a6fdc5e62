// GroupNorm (per sample: inference does not depend on the batch) fused with LeakyReLU, on a
// C x (H W) tensor: one workgroup per group computes the group's mean, then its variance (two
// passes, for accuracy), then writes y = leaky((x - mean) / sqrt(var + eps) gamma + beta).
// CPU twin: src/net/candle.rs `group_norm_leaky`.

struct Params {
    channels: u32,
    pixels: u32,
    groups: u32,
    _pad: u32,
    eps: f32,
    slope: f32,
    _pad1: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> gamma: array<f32>;
@group(0) @binding(2) var<storage, read> beta: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<uniform> params: Params;

const WG: u32 = 256u;
var<workgroup> partial: array<f32, 256>;

fn fold(lid: u32) -> f32 {
    workgroupBarrier();
    for (var width = WG / 2u; width > 0u; width = width / 2u) {
        if lid < width {
            partial[lid] += partial[lid + width];
        }
        workgroupBarrier();
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let per_group = params.channels / params.groups;
    let start = wid.x * per_group * params.pixels;
    let n = per_group * params.pixels;
    var acc = 0.0;
    for (var i = lid.x; i < n; i += WG) {
        acc += x[start + i];
    }
    partial[lid.x] = acc;
    let mean = fold(lid.x) / f32(n);
    acc = 0.0;
    for (var i = lid.x; i < n; i += WG) {
        let d = x[start + i] - mean;
        acc += d * d;
    }
    partial[lid.x] = acc;
    let inv = 1.0 / sqrt(fold(lid.x) / f32(n) + params.eps);
    for (var i = lid.x; i < n; i += WG) {
        let c = wid.x * per_group + i / params.pixels;
        let v = (x[start + i] - mean) * inv * gamma[c] + beta[c];
        y[start + i] = select(v * params.slope, v, v >= 0.0);
    }
}
