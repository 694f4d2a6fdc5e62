// Warping, pass 3 of 3: every target pixel takes the attributes of its winning source point
// (see warp_splat.wgsl): z-depth on its face, the normal rotated into the target frame, the
// colour; pixels no point reached are written as empty (depth 0, normal 0, colour 0).
// CPU twin: src/warp.rs `warp_cpu`.

struct Params {
    points: u32,
    size: u32,
    stage: u32,
    _pad: u32,
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    t: vec4<f32>,
}

@group(0) @binding(0) var<storage, read> normal_in: array<vec4<f32>>; // source frame
@group(0) @binding(1) var<storage, read> color_in: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> zbuf: array<u32>;
@group(0) @binding(3) var<storage, read> winner: array<u32>;
@group(0) @binding(4) var<storage, read_write> out_depth: array<f32>;
@group(0) @binding(5) var<storage, read_write> out_normal: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> out_color: array<vec4<f32>>;
@group(0) @binding(7) var<uniform> params: Params;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = gid.x;
    if k >= 4u * params.size * params.size {
        return;
    }
    let i = winner[k];
    if i == 0xffffffffu {
        out_depth[k] = 0.0;
        out_normal[k] = vec4<f32>(0.0);
        out_color[k] = vec4<f32>(0.0);
        return;
    }
    let n = normal_in[i].xyz;
    out_depth[k] = bitcast<f32>(zbuf[k]);
    out_normal[k] = vec4<f32>(dot(params.r0.xyz, n), dot(params.r1.xyz, n), dot(params.r2.xyz, n), 0.0);
    out_color[k] = color_in[i];
}
