// The power iteration's normalisation, in one workgroup: x_new = y / |y|, and the statistics
// stats[0] = |y| (the eigenvalue estimate, as |x| = 1) and stats[1] = |x_new - x|^2 (the
// convergence test the host reads every few iterations). A zero y leaves x as it was.
// CPU twin: src/pose/spectral.rs `normalize_cpu`.

struct Params {
    n: u32,
    _pad: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> y: array<f32>;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> stats: array<f32>;
@group(0) @binding(3) var<uniform> params: Params;

const WG: u32 = 256u;
var<workgroup> partial: array<f32, 256>;

fn fold(lid: u32) {
    workgroupBarrier();
    for (var width = WG / 2u; width > 0u; width = width / 2u) {
        if lid < width {
            partial[lid] += partial[lid + width];
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_id) lid: vec3<u32>) {
    var acc = 0.0;
    for (var i = lid.x; i < params.n; i += WG) {
        acc += y[i] * y[i];
    }
    partial[lid.x] = acc;
    fold(lid.x);
    let norm = sqrt(partial[0]);
    workgroupBarrier();
    var change = 0.0;
    for (var i = lid.x; i < params.n; i += WG) {
        var v = x[i];
        if norm > 0.0 {
            v = y[i] / norm;
        }
        change += (v - x[i]) * (v - x[i]);
        x[i] = v;
    }
    partial[lid.x] = change;
    fold(lid.x);
    if lid.x == 0u {
        stats[0] = norm;
        stats[1] = partial[0];
    }
}
