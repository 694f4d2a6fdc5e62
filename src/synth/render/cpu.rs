//! The renderer's CPU twin: a ray caster over the same room, and the views' cube-map access.

use super::*;

pub(super) fn class_of(classes: &[u8], instance: u32) -> u8 {
    if instance == 0 {
        255
    } else {
        classes.get(instance as usize).copied().unwrap_or(255)
    }
}

/// Maps a readback buffer and strips the row padding.
pub(super) fn read_rows(
    gpu: &Gpu,
    buffer: &wgpu::Buffer,
    padded: usize,
    row: usize,
    rows: usize,
) -> Result<Vec<u8>> {
    let view = crate::gpu::map_read(gpu, buffer)?;
    let mut out = Vec::with_capacity(row * rows);
    for r in 0..rows {
        out.extend_from_slice(&view[r * padded..r * padded + row]);
    }
    Ok(out)
}

/// CPU twin of [`Renderer::render`]: casts each pixel's ray against every box.
pub fn render_cpu(room: &Room, size: u32, camera_to_room: &Pose) -> View {
    let (r, t) = room_to_camera(camera_to_room);
    let rt = r.transpose();
    let origin = -(rt * t);
    let seed = room_seed(room);
    let classes: Vec<u8> = room.instances.iter().map(|i| i.class).collect();
    let n = (4 * size * size) as usize;
    let mut view = View {
        size,
        color: vec![[0; 3]; n],
        depth: vec![0.0; n],
        normal: vec![[0.0; 3]; n],
        surface: vec![[0.0; 3]; n],
        instance: vec![0; n],
        semantic: vec![255; n],
    };
    for i in 0..n {
        let (column, row) = (i as u32 % (4 * size), i as u32 / (4 * size));
        let ray_cam = pixel_ray(column, row, size);
        let dir = rt * ray_cam;
        let mut best: Option<(f32, usize, usize)> = None;
        for (pi, p) in room.parts.iter().enumerate() {
            let (mut t0, mut t1, mut axis0) = (f32::MIN, f32::MAX, 0);
            for k in 0..3 {
                let inv = 1.0 / dir[k];
                let (a, b) = ((p.min[k] - origin[k]) * inv, (p.max[k] - origin[k]) * inv);
                let (lo, hi) = (a.min(b), a.max(b));
                if lo > t0 {
                    t0 = lo;
                    axis0 = k;
                }
                t1 = t1.min(hi);
            }
            // t is the z-depth on the face (the ray has unit depth there); skip what is behind
            // the near plane, as the rasterizer clips it.
            if t0 <= t1 && t0 > NEAR && best.is_none_or(|(bt, _, _)| t0 < bt) {
                best = Some((t0, pi, axis0));
            }
        }
        let Some((depth, pi, axis)) = best else {
            continue;
        };
        let part = &room.parts[pi];
        let mut nw = Vec3::ZERO;
        nw[axis] = if dir[axis] > 0.0 { -1.0 } else { 1.0 };
        let world = origin + dir * depth;
        let mut nc = r * nw;
        if nc.dot(ray_cam) > 0.0 {
            nc = -nc;
        }
        let c = material_color(
            &room.materials[part.material as usize],
            world,
            nw,
            seed.wrapping_add(part.material),
        );
        view.color[i] = c.to_array().map(|x| (x * 255.0).round() as u8);
        view.depth[i] = depth;
        view.normal[i] = nc.to_array();
        view.surface[i] = world.to_array();
        view.instance[i] = part.instance;
        view.semantic[i] = class_of(&classes, part.instance);
    }
    view
}
