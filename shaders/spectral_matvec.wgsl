// y = A x for the spectral step (DESIGN.md §4.4): A[i][j] = max(0, W[i][j] (delta - r_i - r_j))
// when `plain` is 0, A = W when it is 1 (for the robust fit's a_c = x_c sum_j W[c][j] x_j).
// One workgroup per row; the row's products are folded as a tree.
// CPU twin: src/pose/spectral.rs `matvec_cpu`.

struct Params {
    n: u32,
    plain: u32,
    _pad: u32,
    _pad1: u32,
    delta: f32,
    _pad2: f32,
    _pad3: f32,
    _pad4: f32,
}

@group(0) @binding(0) var<storage, read> w: array<f32>;
@group(0) @binding(1) var<storage, read> r: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<uniform> params: Params;

const WG: u32 = 256u;
var<workgroup> partial: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x;
    var acc = 0.0;
    if i < params.n {
        for (var j = lid.x; j < params.n; j += WG) {
            var a = w[i * params.n + j];
            if params.plain == 0u {
                a = max(0.0, a * (params.delta - r[i] - r[j]));
            }
            acc += a * x[j];
        }
    }
    partial[lid.x] = acc;
    workgroupBarrier();
    for (var width = WG / 2u; width > 0u; width = width / 2u) {
        if lid.x < width {
            partial[lid.x] += partial[lid.x + width];
        }
        workgroupBarrier();
    }
    if lid.x == 0u && i < params.n {
        y[i] = partial[0];
    }
}
