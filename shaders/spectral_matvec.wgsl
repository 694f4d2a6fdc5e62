// y = A x for the spectral step (DESIGN.md §4.4): A[i][j] = max(0, W[i][j] (delta - r_i - r_j))
// when `plain` is 0, A = W when it is 1 (for the robust fit's a_c = x_c sum_j W[c][j] x_j).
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

// A workgroup takes ROWS rows, LANES threads each; a thread sums every LANES-th product of its
// row, then the row's LANES partial sums fold as a tree. Several rows per workgroup: with one
// row per workgroup, its eight barrier rounds, not the products, took most of the time.
const ROWS: u32 = 8u;
const LANES: u32 = 32u;
var<workgroup> partial: array<f32, 256>; // ROWS x LANES

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) t: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let n = params.n;
    let i = wid.x * ROWS + t / LANES;
    let lane = t % LANES;
    var acc = 0.0;
    if i < n {
        let ri = params.delta - r[i];
        let row = i * n;
        if params.plain == 0u {
            for (var j = lane; j < n; j += LANES) {
                acc += max(0.0, w[row + j] * (ri - r[j])) * x[j];
            }
        } else {
            for (var j = lane; j < n; j += LANES) {
                acc += w[row + j] * x[j];
            }
        }
    }
    partial[t] = acc;
    workgroupBarrier();
    for (var width = LANES / 2u; width > 0u; width = width / 2u) {
        if lane < width {
            partial[t] += partial[t + width];
        }
        workgroupBarrier();
    }
    if lane == 0u && i < n {
        y[i] = partial[t];
    }
}
