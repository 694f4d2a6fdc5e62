//! Normals from a depth panorama: `shaders/normals.wgsl` and its CPU twin.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geom::cube::pixel_ray;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

/// The relative range difference between neighbouring pixels above which they are taken to lie
/// across a depth edge, at face size `size`: what a surface seen at a grazing angle of 15°
/// produces over one pixel (2/s radians at the face centre), but at least 3% (sensor noise).
pub fn depth_jump(size: u32) -> f32 {
    (2.0 / size as f32 / 15f32.to_radians().tan()).max(0.03)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    size: u32,
    jump: f32,
    _pad: [u32; 2],
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!("Params", Params { size, jump, _pad })
}

fn check(depth: &[f32], size: u32) -> Result<()> {
    if depth.len() != (4 * size * size) as usize {
        return Err(Error::BadInput(format!(
            "normals: {} depth values for a panorama of face size {size}",
            depth.len()
        )));
    }
    Ok(())
}

/// Normals (`s x 4s x 3`) of a depth panorama (`s x 4s`), see the kernel for the rules.
pub fn normals_gpu(gpu: &Gpu, depth: &[f32], size: u32, jump: f32) -> Result<Vec<f32>> {
    let normal = GpuBuffer::<f32>::zeros(gpu, 3 * depth.len())?;
    normals_gpu_into(gpu, depth, &normal, size, jump)?;
    normal.read(gpu)
}

/// [`normals_gpu`] into a given output buffer (tests poison it first).
pub fn normals_gpu_into(
    gpu: &Gpu,
    depth: &[f32],
    normal: &GpuBuffer<f32>,
    size: u32,
    jump: f32,
) -> Result<()> {
    check(depth, size)?;
    if normal.len() != 3 * depth.len() {
        return Err(Error::BadInput(
            "normals: output buffer has the wrong length".into(),
        ));
    }
    let d = GpuBuffer::from_slice(gpu, depth)?;
    let p = Uniform::new(
        gpu,
        &Params {
            size,
            jump,
            _pad: [0; 2],
        },
    )?;
    gpu.run(&[Dispatch {
        kernel: crate::gpu::shaders::kernel::NORMALS,
        buffers: &[&d.buffer, &normal.buffer, &p.buffer],
        workgroups: [(4 * size).div_ceil(8), size.div_ceil(8), 1],
    }])
}

/// CPU twin of [`normals_gpu`].
pub fn normals_cpu(depth: &[f32], size: u32, jump: f32) -> Vec<f32> {
    let (s, width) = (size, 4 * size);
    let mut out = vec![0f32; 3 * depth.len()];
    let at = |c: u32, r: u32| (r * width + c) as usize;
    let point = |c: u32, r: u32| pixel_ray(c, r, s) * depth[at(c, r)];
    let continuous =
        |q: Vec3, dq: f32, range: f32| dq > 0.0 && (q.length() - range).abs() <= jump * range;
    for row in 0..s {
        for column in 0..width {
            let i = at(column, row);
            if depth[i] <= 0.0 {
                continue;
            }
            let p = point(column, row);
            let range = p.length();
            let (left, right) = ((column + width - 1) % width, (column + 1) % width);
            let (pl, pr) = (point(left, row), point(right, row));
            let okl = continuous(pl, depth[at(left, row)], range);
            let okr = continuous(pr, depth[at(right, row)], range);
            let (mut pu, mut pd, mut oku, mut okd) = (p, p, false, false);
            if row > 0 {
                pu = point(column, row - 1);
                oku = continuous(pu, depth[at(column, row - 1)], range);
            }
            if row + 1 < s {
                pd = point(column, row + 1);
                okd = continuous(pd, depth[at(column, row + 1)], range);
            }
            if !((okl || okr) && (oku || okd)) {
                continue;
            }
            let du = if okr { pr } else { p } - if okl { pl } else { p };
            let dv = if okd { pd } else { p } - if oku { pu } else { p };
            let c = dv.cross(du);
            let len = c.length();
            if len > 0.0 {
                let mut n = c / len;
                if n.dot(p) > 0.0 {
                    n = -n;
                }
                out[3 * i..3 * i + 3].copy_from_slice(&n.to_array());
            }
        }
    }
    out
}
