// Difference-of-Gaussians extrema (SIFT's detector) in one octave: `levels` blurred images
// G_0..G_{L-1}, DoG_k = G_{k+1} - G_k; a pixel of DoG_k (0 < k < L-2) is a keypoint when it is
// the strict maximum or minimum of its 26 scale-space neighbours, |DoG| exceeds the contrast
// threshold, and it is not on an edge (principal curvature ratio below `edge`, Lowe's test).
// Output per (DoG level, pixel): |DoG| for keypoints, 0 otherwise (borders and the first and
// last DoG levels are written as 0 too). CPU twin: src/pose/keypoints.rs `dog_extrema_cpu`.

struct Params {
    width: u32,
    height: u32,
    levels: u32,
    _pad: u32,
    contrast: f32,
    edge: f32,
    _pad1: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<storage, read> blurred: array<f32>; // levels x height x width
@group(0) @binding(1) var<storage, read_write> response: array<f32>; // (levels - 1) x height x width
@group(0) @binding(2) var<uniform> params: Params;

fn dog(k: u32, x: u32, y: u32) -> f32 {
    let plane = params.width * params.height;
    let i = y * params.width + x;
    return blurred[(k + 1u) * plane + i] - blurred[k * plane + i];
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let k = gid.z;
    if x >= params.width || y >= params.height || k + 1u >= params.levels {
        return;
    }
    let out = (k * params.height + y) * params.width + x;
    var result = 0.0;
    let inside = x > 0u && y > 0u && x + 1u < params.width && y + 1u < params.height;
    if inside && k > 0u && k + 2u < params.levels {
        let v = dog(k, x, y);
        if abs(v) > params.contrast {
            var is_max = true;
            var is_min = true;
            for (var dk = 0u; dk < 3u; dk++) {
                for (var dy = 0u; dy < 3u; dy++) {
                    for (var dx = 0u; dx < 3u; dx++) {
                        if dk == 1u && dy == 1u && dx == 1u {
                            continue;
                        }
                        let n = dog(k + dk - 1u, x + dx - 1u, y + dy - 1u);
                        is_max = is_max && v > n;
                        is_min = is_min && v < n;
                    }
                }
            }
            if is_max || is_min {
                let dxx = dog(k, x + 1u, y) + dog(k, x - 1u, y) - 2.0 * v;
                let dyy = dog(k, x, y + 1u) + dog(k, x, y - 1u) - 2.0 * v;
                let dxy = (dog(k, x + 1u, y + 1u) - dog(k, x - 1u, y + 1u) - dog(k, x + 1u, y - 1u) + dog(k, x - 1u, y - 1u)) * 0.25;
                let tr = dxx + dyy;
                let det = dxx * dyy - dxy * dxy;
                let r = params.edge;
                if det > 0.0 && tr * tr * r < (r + 1.0) * (r + 1.0) * det {
                    result = abs(v);
                }
            }
        }
    }
    response[out] = result;
}
