// For each query descriptor, the target pixel whose descriptor is nearest (squared L2), among
// pixels with a positive weight and outside the query's exclusion zone (a column/row box of
// the given radius around a centre, columns wrapping around the panorama; radius < 0: none).
// Running it twice, the second time excluding around the first answer, gives the top 2 peaks
// with non-max suppression. One workgroup per query; ties go to the lower pixel index.
// CPU twin: src/pose/matching.rs `nearest_cpu`.

struct Params {
    queries: u32,
    pixels: u32,
    dim: u32,
    width: u32, // panorama width, for wrapping column distances
}

@group(0) @binding(0) var<storage, read> query: array<f32>;   // queries x dim
@group(0) @binding(1) var<storage, read> target_desc: array<f32>; // pixels x dim
@group(0) @binding(2) var<storage, read> target_weight: array<f32>; // pixels
@group(0) @binding(3) var<storage, read> exclude: array<vec4<f32>>; // per query: column, row, radius, _
@group(0) @binding(4) var<storage, read_write> best_index: array<u32>;
@group(0) @binding(5) var<storage, read_write> best_dist: array<f32>;
@group(0) @binding(6) var<uniform> params: Params;

const WG: u32 = 256u;
var<workgroup> wg_dist: array<f32, 256>;
var<workgroup> wg_index: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let q = wid.x;
    var bd = 3.4028235e38;
    var bi = 0xffffffffu;
    if q < params.queries {
        let ex = exclude[q];
        let w = i32(params.width);
        for (var p = lid.x; p < params.pixels; p += WG) {
            if target_weight[p] <= 0.0 {
                continue;
            }
            if ex.z >= 0.0 {
                let dc0 = abs(i32(p % params.width) - i32(ex.x));
                let dc = min(dc0, w - dc0);
                let dr = abs(i32(p / params.width) - i32(ex.y));
                if f32(max(dc, dr)) <= ex.z {
                    continue;
                }
            }
            var d = 0.0;
            for (var k = 0u; k < params.dim; k++) {
                let diff = query[q * params.dim + k] - target_desc[p * params.dim + k];
                d += diff * diff;
            }
            if d < bd {
                bd = d;
                bi = p;
            }
        }
    }
    wg_dist[lid.x] = bd;
    wg_index[lid.x] = bi;
    workgroupBarrier();
    for (var width = WG / 2u; width > 0u; width = width / 2u) {
        if lid.x < width {
            let od = wg_dist[lid.x + width];
            let oi = wg_index[lid.x + width];
            if od < wg_dist[lid.x] || (od == wg_dist[lid.x] && oi < wg_index[lid.x]) {
                wg_dist[lid.x] = od;
                wg_index[lid.x] = oi;
            }
        }
        workgroupBarrier();
    }
    if lid.x == 0u && q < params.queries {
        best_index[q] = wg_index[0];
        best_dist[q] = wg_dist[0];
    }
}
