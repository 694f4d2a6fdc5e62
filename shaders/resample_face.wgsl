// Resamples a pinhole RGB-D frame (any intrinsics, OpenCV pixel centres) into face 1 of an
// s x 4s panorama; every other pixel is written as unobserved (depth 0, colour 0).
// Each face pixel looks at a taps x taps grid of sensor samples spread over its footprint.
// Depth: the valid sample nearest the footprint centre (never an average, so nothing blends
// across a depth edge). Colour: the mean of the in-bounds samples. Outside the sensor's field
// of view: unobserved. CPU twin: src/scan/resample.rs `resample_cpu`.

#include cube

struct Params {
    width: u32,
    height: u32,
    size: u32,
    taps: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

@group(0) @binding(0) var<storage, read> depth_in: array<f32>;  // width x height, metres, 0 = none
@group(0) @binding(1) var<storage, read> color_in: array<u32>;  // RGBA8, red in the low byte
@group(0) @binding(2) var<storage, read_write> depth_out: array<f32>; // s x 4s
@group(0) @binding(3) var<storage, read_write> color_out: array<f32>; // s x 4s x 3
@group(0) @binding(4) var<uniform> params: Params;

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = params.size;
    let column = gid.x;
    let row = gid.y;
    if column >= 4u * s || row >= s {
        return;
    }
    let out = row * 4u * s + column;
    var depth = 0.0;
    var color = vec3<f32>(0.0);
    let ray = pixel_ray(column, row, s);
    let x = params.fx * ray.x + params.cx;
    let y = params.fy * ray.y + params.cy;
    let w = f32(params.width);
    let h = f32(params.height);
    if column / s == 1u && x >= -0.5 && x < w - 0.5 && y >= -0.5 && y < h - 0.5 {
        // Footprint of one face pixel in sensor pixels.
        let foot_x = params.fx / (f32(s) * 0.5);
        let foot_y = params.fy / (f32(s) * 0.5);
        let t = params.taps;
        var best = 0xffffffffu;
        var sum = vec3<f32>(0.0);
        var count = 0u;
        for (var j = 0u; j < t; j++) {
            for (var i = 0u; i < t; i++) {
                let sx = x + foot_x * ((f32(i) + 0.5) / f32(t) - 0.5);
                let sy = y + foot_y * ((f32(j) + 0.5) / f32(t) - 0.5);
                let ix = i32(floor(sx + 0.5));
                let iy = i32(floor(sy + 0.5));
                if ix < 0 || iy < 0 || ix >= i32(params.width) || iy >= i32(params.height) {
                    continue;
                }
                let k = u32(iy) * params.width + u32(ix);
                sum += unpack4x8unorm(color_in[k]).rgb;
                count += 1u;
                let d = depth_in[k];
                // Squared distance to the centre in half-tap units: integers, so the choice
                // is exact and the CPU twin makes the same one.
                let di = 2u * i + 1u;
                let dj = 2u * j + 1u;
                let ei = select(t - di, di - t, di >= t);
                let ej = select(t - dj, dj - t, dj >= t);
                let dist = ei * ei + ej * ej;
                if d > 0.0 && dist < best {
                    best = dist;
                    depth = d;
                }
            }
        }
        if count > 0u {
            color = sum / f32(count);
        }
    }
    depth_out[out] = depth;
    color_out[3u * out] = color.r;
    color_out[3u * out + 1u] = color.g;
    color_out[3u * out + 2u] = color.b;
}
