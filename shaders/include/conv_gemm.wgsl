// Implicit-GEMM convolution with circular width padding, no bias: y[o][p] = sum_r w[o][r]
// col[r][p], where col is im2col's matrix (r = (c k + ky) k + kx, p = oy Wo + ox; rows outside
// [0, H) read as zero, columns wrap around the panorama) formed on the fly in workgroup memory,
// never in a buffer. A 1 x 1 kernel on a C x 1 x N tensor makes it a plain matmul, which the
// heads and the transposed convolutions use. The kernel files set the tile: TM output channels x
// TN output pixels per workgroup of THREADS, each thread a block of RM (2 or 4) channels x 4
// pixels (channels ty + TY i, pixels tx + TX j: neighbouring threads touch neighbouring pixels),
// stepping through r in slices of BK. Every output sums r in order with fused multiply-adds, as
// the tiled matmul does. Host: src/net/wgsl.rs `ops::conv_into`; CPU twin: candle's conv2d
// (`conv2d_circular`).

#include conv

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> weight: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> params: Params;

const TX: u32 = TN / 4u; // threads along the pixels
const TY: u32 = TM / RM; // threads along the channels
const ROW_STEP: u32 = THREADS / TN; // threads that load one pixel's column of a slice
const LOADS_B: u32 = BK / ROW_STEP; // rows of a slice each of them loads
const LOADS_A: u32 = (TM * BK + THREADS - 1u) / THREADS;

var<workgroup> tile_a: array<f32, TM * BK>; // tile_a[m * BK + kk]
var<workgroup> tile_b: array<f32, BK * TN>; // tile_b[kk * TN + n]

@compute @workgroup_size(THREADS)
fn main(@builtin(local_invocation_index) idx: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let k = params.kernel;
    let rows = params.channels * k * k;
    let pixels = params.out_height * params.out_width;
    let m0 = wid.y * TM;
    let p0 = wid.x * TN;
    let tx = idx % TX;
    let ty = idx / TX;
    // The pixel whose column this thread loads, and where its taps start in the input.
    let bn = idx % TN;
    let pixel = p0 + bn;
    let pixel_ok = pixel < pixels;
    let oy = pixel / params.out_width;
    let ox = pixel % params.out_width;
    let y0 = i32(oy * params.stride) - i32(params.padding);
    let x0 = i32(ox * params.stride) - i32(params.padding);
    let w = i32(params.width);
    let h = i32(params.height);
    // The row (c, ky, kx) this thread loads next: rows ROW_STEP apart, so the decomposition
    // advances by counting instead of dividing (an integer division per load would cost more
    // than the multiply-adds it feeds).
    var r = idx / TN;
    var c = r / (k * k);
    var ky = (r / k) % k;
    var kx = r % k;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var r0 = 0u; r0 < rows; r0 += BK) {
        for (var s = 0u; s < LOADS_A; s++) {
            let e = idx + s * THREADS;
            if e < TM * BK {
                let m = m0 + e / BK;
                let ra = r0 + e % BK;
                var va = 0.0;
                if m < params.out_channels && ra < rows {
                    va = weight[m * rows + ra];
                }
                tile_a[e] = va;
            }
        }
        for (var s = 0u; s < LOADS_B; s++) {
            let iy = y0 + i32(ky);
            let ix = wrap_near(x0 + i32(kx), w);
            var vb = 0.0;
            if pixel_ok && r < rows && iy >= 0 && iy < h {
                vb = x[(c * params.height + u32(iy)) * params.width + u32(ix)];
            }
            tile_b[(idx / TN + s * ROW_STEP) * TN + bn] = vb;
            r += ROW_STEP;
            kx += ROW_STEP;
            while kx >= k {
                kx -= k;
                ky += 1u;
                if ky == k {
                    ky = 0u;
                    c += 1u;
                }
            }
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            let bb = kk * TN + tx;
            let bv = vec4<f32>(tile_b[bb], tile_b[bb + TX], tile_b[bb + 2u * TX], tile_b[bb + 3u * TX]);
            let ab = ty * BK + kk;
            acc0 = fma(vec4<f32>(tile_a[ab]), bv, acc0);
            acc1 = fma(vec4<f32>(tile_a[ab + TY * BK]), bv, acc1);
            if RM == 4u {
                acc2 = fma(vec4<f32>(tile_a[ab + 2u * TY * BK]), bv, acc2);
                acc3 = fma(vec4<f32>(tile_a[ab + 3u * TY * BK]), bv, acc3);
            }
        }
        workgroupBarrier();
    }
    store_row(m0 + ty, p0 + tx, pixels, acc0);
    store_row(m0 + ty + TY, p0 + tx, pixels, acc1);
    if RM == 4u {
        store_row(m0 + ty + 2u * TY, p0 + tx, pixels, acc2);
        store_row(m0 + ty + 3u * TY, p0 + tx, pixels, acc3);
    }
}

fn store_row(m: u32, p: u32, pixels: u32, v: vec4<f32>) {
    if m >= params.out_channels {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let pj = p + j * TX;
        if pj < pixels {
            y[m * pixels + pj] = v[j];
        }
    }
}
