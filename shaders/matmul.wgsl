// C = A B for row-major f32 matrices, A: m x k, B: k x n, C: m x n, any sizes.
// Register-blocked tiling: a 16 x 16 workgroup computes a 64 x 64 tile of C, each thread a
// 4 x 4 block (rows ty + 16 i, columns tx + 16 j, so neighbouring threads touch neighbouring
// addresses), stepping through k in slices of 16 staged in workgroup memory (8 KiB).
// Host: src/gpu/matmul.rs (CPU twin `matmul_cpu`).

struct Params {
    m: u32,
    n: u32,
    k: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> c: array<f32>;
@group(0) @binding(3) var<uniform> params: Params;

const TILE: u32 = 64u;
const BK: u32 = 16u;
var<workgroup> tile_a: array<f32, 1024>; // TILE x BK, tile_a[r * BK + kk]
var<workgroup> tile_b: array<f32, 1024>; // BK x TILE, tile_b[kk * TILE + col]

@compute @workgroup_size(16, 16)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let row0 = wid.y * TILE;
    let col0 = wid.x * TILE;
    let tid = lid.y * 16u + lid.x;
    // acc_i holds rows ty + 16 i, columns tx + 16 j in component j (explicit registers: arrays
    // indexed in loops spill to memory on some drivers).
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var k0 = 0u; k0 < params.k; k0 += BK) {
        for (var s = 0u; s < 4u; s++) {
            let e = tid + s * 256u;
            let ra = row0 + e / BK;
            let ka = k0 + e % BK;
            var va = 0.0;
            if ra < params.m && ka < params.k {
                va = a[ra * params.k + ka];
            }
            tile_a[e] = va;
            let kb = k0 + e / TILE;
            let cb = col0 + e % TILE;
            var vb = 0.0;
            if kb < params.k && cb < params.n {
                vb = b[kb * params.n + cb];
            }
            tile_b[e] = vb;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            let bb = kk * TILE + lid.x;
            let bv = vec4<f32>(tile_b[bb], tile_b[bb + 16u], tile_b[bb + 32u], tile_b[bb + 48u]);
            let ab = lid.y * BK + kk;
            acc0 = fma(vec4<f32>(tile_a[ab]), bv, acc0);
            acc1 = fma(vec4<f32>(tile_a[ab + 16u * BK]), bv, acc1);
            acc2 = fma(vec4<f32>(tile_a[ab + 32u * BK]), bv, acc2);
            acc3 = fma(vec4<f32>(tile_a[ab + 48u * BK]), bv, acc3);
        }
        workgroupBarrier();
    }
    store_row(row0 + lid.y, col0 + lid.x, acc0);
    store_row(row0 + lid.y + 16u, col0 + lid.x, acc1);
    store_row(row0 + lid.y + 32u, col0 + lid.x, acc2);
    store_row(row0 + lid.y + 48u, col0 + lid.x, acc3);
}

fn store_row(r: u32, col: u32, v: vec4<f32>) {
    if r >= params.m {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let cj = col + 16u * j;
        if cj < params.n {
            c[r * params.n + cj] = v[j];
        }
    }
}
