// Parallel reduction (sum or max) of an f32 array into one value per workgroup.
// Each thread folds a grid-strided slice, then the workgroup folds its 256 partials as a tree.
// Host: src/gpu/reduce.rs (CPU twin `reduce_cpu` folds in exactly this order).

struct Params {
    n: u32,
    op: u32, // 0 = sum, 1 = max
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> input: array<f32>;
@group(0) @binding(1) var<storage, read_write> output: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

const WG: u32 = 256u;
var<workgroup> partial: array<f32, 256>;

fn combine(a: f32, b: f32) -> f32 {
    if params.op == 0u {
        return a + b;
    }
    return max(a, b);
}

@compute @workgroup_size(256)
fn main(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let stride = nwg.x * WG;
    var acc = 0.0;
    if params.op != 0u {
        acc = -3.4028235e38;
    }
    var i = wid.x * WG + lid.x;
    loop {
        if i >= params.n {
            break;
        }
        acc = combine(acc, input[i]);
        i += stride;
    }
    partial[lid.x] = acc;
    workgroupBarrier();
    var width = WG / 2u;
    loop {
        if width == 0u {
            break;
        }
        if lid.x < width {
            partial[lid.x] = combine(partial[lid.x], partial[lid.x + width]);
        }
        workgroupBarrier();
        width = width / 2u;
    }
    if lid.x == 0u {
        output[wid.x] = partial[0];
    }
}
