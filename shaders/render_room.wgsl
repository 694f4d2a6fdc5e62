// Renders a room of boxes into the 4-face cube map of one camera (DESIGN.md §3) with four
// render targets: colour, z-depth along the face's axis, normal in the camera frame (facing the
// camera), and the oracle (room-frame surface point, instance id). One draw per face, the face
// index passed as the instance index, its viewport the face's quarter of the panorama.
// CPU twin: src/synth/render.rs `render_cpu` (ray casting the same boxes).

#include cube
#include material

struct Vertex {
    pos: vec3<f32>,
    part: u32,
    normal: vec3<f32>,
    _pad: u32,
}

struct PartInfo {
    instance: u32,
    material: u32,
    _pad0: u32,
    _pad1: u32,
}

struct Camera {
    // Rows of the room-to-camera rotation, then its translation: p_cam = R p_room + t.
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    t: vec4<f32>,
    near: f32,
    far: f32,
    seed: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> vertices: array<Vertex>;
@group(0) @binding(1) var<storage, read> parts: array<PartInfo>;
@group(0) @binding(2) var<storage, read> materials: array<Material>;
@group(0) @binding(3) var<uniform> camera: Camera;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) cam_pos: vec3<f32>,
    @location(1) world: vec3<f32>,
    @location(2) face_z: f32,
    @location(3) @interpolate(flat) normal: vec3<f32>,
    @location(4) @interpolate(flat) part: u32,
}

fn to_camera(p: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(camera.r0.xyz, p), dot(camera.r1.xyz, p), dot(camera.r2.xyz, p));
}

@vertex
fn vs_main(@builtin(vertex_index) vid: u32, @builtin(instance_index) face: u32) -> VsOut {
    let v = vertices[vid];
    let pc = to_camera(v.pos) + camera.t.xyz;
    let pf = transpose(face_rotation(face)) * pc;
    var out: VsOut;
    // 90° pinhole: x_ndc = X / Z, y_ndc = -Y / Z (framebuffer rows grow downwards like Y).
    out.clip = vec4<f32>(pf.x, -pf.y, (pf.z - camera.near) * camera.far / (camera.far - camera.near), pf.z);
    out.cam_pos = pc;
    out.world = v.pos;
    out.face_z = pf.z;
    out.normal = v.normal;
    out.part = v.part;
    return out;
}

struct FsOut {
    @location(0) color: vec4<f32>,
    @location(1) depth: f32,
    @location(2) normal: vec4<f32>,
    @location(3) oracle: vec4<f32>,
}

@fragment
fn fs_main(in: VsOut) -> FsOut {
    let info = parts[in.part];
    var n = to_camera(in.normal);
    if dot(n, in.cam_pos) > 0.0 {
        n = -n;
    }
    var out: FsOut;
    out.color = vec4<f32>(material_color(materials[info.material], in.world, in.normal, camera.seed + info.material), 1.0);
    out.depth = in.face_z;
    out.normal = vec4<f32>(n, 0.0);
    out.oracle = vec4<f32>(in.world, f32(info.instance));
    return out;
}
