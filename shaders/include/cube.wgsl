// Cube-map geometry, mirroring src/geom/cube.rs (DESIGN.md §3): 4 side faces of s x s pixels,
// focal s/2, centre s/2, pixel u covering [u, u+1); face k is the camera turned about y (down)
// by (k - 1) * 90°: 0 looks along -x, 1 along +z, 2 along +x, 3 along -z.

fn face_rotation(face: u32) -> mat3x3<f32> {
    var s = 0.0;
    var c = 1.0;
    switch face {
        case 0u: { s = -1.0; c = 0.0; }
        case 2u: { s = 1.0; c = 0.0; }
        case 3u: { s = 0.0; c = -1.0; }
        default: {}
    }
    // Columns: the face's x, y, z axes in the camera frame.
    return mat3x3<f32>(vec3<f32>(c, 0.0, -s), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(s, 0.0, c));
}

// Ray through continuous face coordinate (u, v) in the camera frame, unit z-depth on its face.
fn face_ray(face: u32, u: f32, v: f32, size: u32) -> vec3<f32> {
    let half = f32(size) * 0.5;
    return face_rotation(face) * vec3<f32>((u - half) / half, (v - half) / half, 1.0);
}

// Ray through the centre of panorama pixel (column, row), column in 0..4s.
fn pixel_ray(column: u32, row: u32, size: u32) -> vec3<f32> {
    return face_ray(column / size, f32(column % size) + 0.5, f32(row) + 0.5, size);
}

// The face a camera-frame point projects onto (as src/geom/cube.rs `project`): the one whose
// axis it is most aligned with; on a seam, the face on the seam's left in the panorama (3 at
// the wrap 3|0).
fn project_face(q: vec3<f32>) -> u32 {
    if abs(q.x) > abs(q.z) {
        return select(2u, 0u, q.x < 0.0);
    }
    if q.z >= 0.0 {
        return select(1u, 0u, q.x < 0.0 && abs(q.x) == q.z);
    }
    return select(3u, 2u, q.x > 0.0 && abs(q.x) == abs(q.z));
}
