// Direct convolution with circular width padding, no bias, for layers of at most 8 output
// channels and at most MAX_TAPS taps (c k k): the first full-resolution layers (2 or 4 channels
// in, 8 out, 18 or 36 taps). With so few output channels an implicit GEMM reuses each input
// value only 8 times after staging it in workgroup memory; here each thread reads its 4 pixels'
// taps straight from the input and applies all 8 channels' weights (kept in workgroup memory)
// to them, so every load feeds 8 multiply-adds without the staging. Each output sums its taps
// r = (c k + ky) k + kx in order with fused multiply-adds from 0, as the GEMM tiles do, so the
// outputs are theirs. Pixels p0 + idx + THREADS j (j < 4): neighbouring threads read
// neighbouring pixels. Host: src/net/wgsl.rs `conv_kernel` (same dispatch as conv_gemm_8x256:
// 256 pixels x 8 channels a workgroup); CPU twin: candle's conv2d (`conv2d_circular`).

#include conv

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> weight: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> params: Params;

const OC: u32 = 8u;
const MAX_TAPS: u32 = 64u; // src/net/wgsl.rs DIRECT_MAX_TAPS
const THREADS: u32 = 64u;
const PX: u32 = 4u;

var<workgroup> tile_w: array<f32, OC * MAX_TAPS>; // tile_w[r * OC + o]: tap r of channel o

@compute @workgroup_size(THREADS)
fn main(@builtin(local_invocation_index) idx: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let k = params.kernel;
    let taps = params.channels * k * k;
    let pixels = params.out_height * params.out_width;
    for (var e = idx; e < OC * MAX_TAPS; e += THREADS) {
        let o = e % OC;
        let r = e / OC;
        var v = 0.0;
        if o < params.out_channels && r < taps {
            v = weight[o * taps + r];
        }
        tile_w[e] = v;
    }
    workgroupBarrier();
    let w = i32(params.width);
    let h = i32(params.height);
    // Where each of the 4 pixels' taps start; a pixel past the end reads nothing.
    var y0: array<i32, 4>;
    var x0: array<i32, 4>;
    var ok: array<bool, 4>;
    let base = wid.x * THREADS * PX + idx;
    for (var j = 0u; j < PX; j++) {
        let p = base + j * THREADS;
        ok[j] = p < pixels;
        let oy = p / params.out_width;
        let ox = p % params.out_width;
        y0[j] = i32(oy * params.stride) - i32(params.padding);
        x0[j] = i32(ox * params.stride) - i32(params.padding);
    }
    var acc: array<vec4<f32>, 8>; // acc[o][j]: channel o, pixel j
    for (var o = 0u; o < OC; o++) {
        acc[o] = vec4<f32>(0.0);
    }
    var r = 0u;
    for (var c = 0u; c < params.channels; c++) {
        for (var ky = 0u; ky < k; ky++) {
            for (var kx = 0u; kx < k; kx++) {
                var v = vec4<f32>(0.0);
                for (var j = 0u; j < PX; j++) {
                    let iy = y0[j] + i32(ky);
                    let ix = wrap_near(x0[j] + i32(kx), w);
                    if ok[j] && iy >= 0 && iy < h {
                        v[j] = x[(c * params.height + u32(iy)) * params.width + u32(ix)];
                    }
                }
                for (var o = 0u; o < OC; o++) {
                    acc[o] = fma(vec4<f32>(tile_w[r * OC + o]), v, acc[o]);
                }
                r += 1u;
            }
        }
    }
    for (var o = 0u; o < min(OC, params.out_channels); o++) {
        for (var j = 0u; j < PX; j++) {
            if ok[j] {
                y[o * pixels + base + j * THREADS] = acc[o][j];
            }
        }
    }
}
