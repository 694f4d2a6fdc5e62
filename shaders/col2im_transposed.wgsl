// The gather half of a transposed convolution: after cols = W^T x (a 1 x 1 conv_gemm, W^T being
// the out*k*k x in matrix of the weights), each output pixel sums the columns that land on it:
// y[o][oy][ox] = sum over (ky, kx) with oy = iy s - p + ky in [0, Ho) and
// ox = (ix s - p + kx) mod Wo, of cols[(o k + ky) k + kx][iy W + ix]. Rows beyond the padding
// are cropped, columns wrap around. CPU twin: src/net/candle.rs `conv_transpose2d_circular`.

#include conv

@group(0) @binding(0) var<storage, read> cols: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

@compute @workgroup_size(64, 4)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let pixel = gid.x;
    let o = gid.y + gid.z * 65535u * 4u;
    let pixels = params.out_height * params.out_width;
    if pixel >= pixels || o >= params.out_channels {
        return;
    }
    let oy = i32(pixel / params.out_width);
    let ox = i32(pixel % params.out_width);
    let k = i32(params.kernel);
    let s = i32(params.stride);
    let p = i32(params.padding);
    let wo = i32(params.out_width);
    let in_pixels = params.height * params.width;
    var acc = 0.0;
    for (var ky = 0; ky < k; ky++) {
        let ty = oy + p - ky;
        if ty < 0 || ty % s != 0 || ty / s >= i32(params.height) {
            continue;
        }
        let iy = ty / s;
        for (var kx = 0; kx < k; kx++) {
            let tx = wrap(ox + p - kx, wo);
            if tx % s != 0 {
                continue;
            }
            let ix = tx / s;
            let row = (o * params.kernel + u32(ky)) * params.kernel + u32(kx);
            acc += cols[row * in_pixels + u32(iy) * params.width + u32(ix)];
        }
    }
    y[o * pixels + pixel] = acc;
}
