// Warping one scan into another's cube map, passes 1 and 2 of 3: each source point (moved into
// the target camera frame by the pose) lands on one target pixel. Pass 1 (`stage` 0) keeps the
// nearest z-depth per pixel with atomicMin on the depth's bits (positive floats order like
// their bits); pass 2 (`stage` 1) keeps, among the points at exactly that depth, the lowest
// source index, so the winner never depends on thread timing (the reference let the last write
// win). Pass 3 is `warp_resolve.wgsl`. CPU twin: src/warp.rs `warp_cpu`.

#include cube

struct Params {
    points: u32,
    size: u32,
    stage: u32,
    _pad: u32,
    // Rows of the rotation, then the translation: p_target = R p_source + t.
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    t: vec4<f32>,
}

@group(0) @binding(0) var<storage, read> source: array<vec4<f32>>; // xyz in the source frame, w unused
@group(0) @binding(1) var<storage, read_write> zbuf: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read_write> winner: array<atomic<u32>>;
@group(0) @binding(3) var<uniform> params: Params;

// The target pixel and z-depth of source point i, or pixel = 0xffffffff when it lands nowhere.
fn land(i: u32) -> vec2<u32> {
    let p = source[i].xyz;
    let q = vec3<f32>(dot(params.r0.xyz, p), dot(params.r1.xyz, p), dot(params.r2.xyz, p)) + params.t.xyz;
    let s = params.size;
    let half = f32(s) * 0.5;
    let face = project_face(q);
    let f = transpose(face_rotation(face)) * q;
    if f.z <= 0.0 || abs(f.y) > f.z {
        return vec2<u32>(0xffffffffu, 0u);
    }
    let u = half + half * f.x / f.z;
    let v = half + half * f.y / f.z;
    let col = min(u32(max(floor(u), 0.0)), s - 1u);
    let row = min(u32(max(floor(v), 0.0)), s - 1u);
    return vec2<u32>(row * 4u * s + face * s + col, bitcast<u32>(f.z));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= params.points {
        return;
    }
    let hit = land(i);
    if hit.x == 0xffffffffu {
        return;
    }
    if params.stage == 0u {
        atomicMin(&zbuf[hit.x], hit.y);
    } else if atomicLoad(&zbuf[hit.x]) == hit.y {
        atomicMin(&winner[hit.x], i);
    }
}
