// im2col for a k x k convolution of a C x H x W tensor (one sample): cols[(c k + ky) k + kx]
// [oy Wo + ox] = x[c][oy s - p + ky][ox s - p + kx], rows outside [0, H) read as zero, columns
// wrapping around (the panorama is circular in its width). The tiled matmul then does the
// convolution. CPU twin: candle's conv2d via src/net/candle.rs `conv2d_circular`.

#include conv

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> cols: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

@compute @workgroup_size(64, 4)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let pixel = gid.x;
    let row = gid.y + gid.z * 65535u * 4u;
    let k = params.kernel;
    let pixels = params.out_height * params.out_width;
    if pixel >= pixels || row >= params.channels * k * k {
        return;
    }
    let c = row / (k * k);
    let ky = (row / k) % k;
    let kx = row % k;
    let oy = pixel / params.out_width;
    let ox = pixel % params.out_width;
    let iy = i32(oy * params.stride + ky) - i32(params.padding);
    let w = i32(params.width);
    let ix = wrap(i32(ox * params.stride + kx) - i32(params.padding), w);
    var v = 0.0;
    if iy >= 0 && iy < i32(params.height) {
        v = x[(c * params.height + u32(iy)) * params.width + u32(ix)];
    }
    cols[row * pixels + pixel] = v;
}
