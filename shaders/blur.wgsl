// One pass of a separable Gaussian blur of a grey image (clamped borders): along x when
// `direction` is 0, along y when 1. Taps reach ceil(3 sigma). Used for SIFT's scale space.
// CPU twin: src/pose/keypoints.rs `blur_cpu`.

struct Params {
    width: u32,
    height: u32,
    direction: u32,
    _pad: u32,
    sigma: f32,
    _pad1: f32,
    _pad2: f32,
    _pad3: f32,
}

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = i32(params.width);
    let h = i32(params.height);
    let x = i32(gid.x);
    let y = i32(gid.y);
    if x >= w || y >= h {
        return;
    }
    let radius = i32(ceil(3.0 * params.sigma));
    var sum = 0.0;
    var norm = 0.0;
    for (var k = -radius; k <= radius; k++) {
        let wk = exp(-f32(k * k) / (2.0 * params.sigma * params.sigma));
        var sx = x;
        var sy = y;
        if params.direction == 0u {
            sx = clamp(x + k, 0, w - 1);
        } else {
            sy = clamp(y + k, 0, h - 1);
        }
        sum += wk * src[sy * w + sx];
        norm += wk;
    }
    dst[y * w + x] = sum / norm;
}
