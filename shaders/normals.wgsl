// Normals from a z-depth panorama (s x 4s, 0 = unknown), in the scan's camera frame, facing the
// camera. Each pixel is lifted to 3D with its own face's ray, so differences across face seams
// are valid and the panorama wraps around horizontally. Per axis the difference is central when
// both neighbours are continuous with the pixel, one-sided when one is, and the normal is
// unknown (0, 0, 0) when neither is. Continuous: the neighbour's range differs by at most
// `jump` times this pixel's range (src/scan/normals.rs `depth_jump`: scaled with the pixel's angle). CPU twin: src/scan/normals.rs `normals_cpu`.

#include cube

struct Params {
    size: u32,
    jump: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> depth: array<f32>;
@group(0) @binding(1) var<storage, read_write> normal: array<f32>; // s x 4s x 3
@group(0) @binding(2) var<uniform> params: Params;

fn point_at(column: u32, row: u32) -> vec3<f32> {
    return pixel_ray(column, row, params.size) * depth[row * 4u * params.size + column];
}

fn continuous(q: vec3<f32>, dq: f32, range: f32) -> bool {
    return dq > 0.0 && abs(length(q) - range) <= params.jump * range;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = params.size;
    let width = 4u * s;
    let column = gid.x;
    let row = gid.y;
    if column >= width || row >= s {
        return;
    }
    let out = row * width + column;
    var n = vec3<f32>(0.0);
    let d = depth[out];
    if d > 0.0 {
        let p = point_at(column, row);
        let range = length(p);
        let left = (column + width - 1u) % width;
        let right = (column + 1u) % width;
        let pl = point_at(left, row);
        let pr = point_at(right, row);
        let okl = continuous(pl, depth[row * width + left], range);
        let okr = continuous(pr, depth[row * width + right], range);
        var okd = false;
        var oku = false;
        var pu = p;
        var pd = p;
        if row > 0u {
            pu = point_at(column, row - 1u);
            oku = continuous(pu, depth[out - width], range);
        }
        if row + 1u < s {
            pd = point_at(column, row + 1u);
            okd = continuous(pd, depth[out + width], range);
        }
        if (okl || okr) && (oku || okd) {
            let du = select(p, pr, okr) - select(p, pl, okl);
            let dv = select(p, pd, okd) - select(p, pu, oku);
            let c = cross(dv, du);
            let len = length(c);
            if len > 0.0 {
                n = c / len;
                if dot(n, p) > 0.0 {
                    n = -n;
                }
            }
        }
    }
    normal[3u * out] = n.x;
    normal[3u * out + 1u] = n.y;
    normal[3u * out + 2u] = n.z;
}
