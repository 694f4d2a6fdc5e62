//! Warping one scan into another's cube map (DESIGN.md §4, "Recurrent steps"; also the
//! training's "pair" samples): the source's observed points, moved by a pose and splatted into
//! the target's 4 faces with a deterministic z-buffer: the nearest point wins, and among points
//! at the same depth the lowest index (`shaders/warp_splat.wgsl`, `shaders/warp_resolve.wgsl`).
//! Each point covers one pixel; where the target sees the source magnified, holes remain.

use glam::{Mat3, Vec3};

use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::geom::cube::project;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform, groups};
use crate::scan::{Compute, Scan};

/// Points to warp, in the source camera frame.
pub struct WarpSource<'a> {
    /// Points, source camera frame.
    pub points: &'a [Vec3],
    /// Their normals.
    pub normals: &'a [Vec3],
    /// Their colours, RGB in [0, 1].
    pub colors: &'a [[f32; 3]],
}

/// The warped scan as the target's `s x 4s` panorama.
#[derive(Clone, Debug, PartialEq)]
pub struct Warped {
    /// Face size s.
    pub size: u32,
    /// z-depth along each target face's axis; 0 where nothing landed.
    pub depth: Vec<f32>,
    /// In the target camera frame.
    pub normal: Vec<[f32; 3]>,
    /// RGB in [0, 1] per pixel.
    pub color: Vec<[f32; 3]>,
}

impl Warped {
    /// 1 where a point landed.
    pub fn mask(&self) -> Vec<u8> {
        self.depth.iter().map(|d| (*d > 0.0) as u8).collect()
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    points: u32,
    size: u32,
    stage: u32,
    _pad: u32,
    // Rows of the rotation, as the kernel's r0, r1, r2.
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    t: [f32; 4],
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        Params {
            points,
            size,
            stage,
            _pad,
            r0,
            r1,
            r2,
            t
        }
    )
}

fn rotation_f32(pose: &Pose) -> (Mat3, Vec3) {
    let r = Mat3::from_cols_array(&std::array::from_fn(|k| pose.r[(k % 3, k / 3)] as f32));
    (
        r,
        Vec3::new(pose.t.x as f32, pose.t.y as f32, pose.t.z as f32),
    )
}

fn check(src: &WarpSource, size: u32) -> Result<()> {
    crate::scan::check_face_size(size)?;
    if src.normals.len() != src.points.len() || src.colors.len() != src.points.len() {
        return Err(Error::BadInput(format!(
            "warp: {} points, {} normals, {} colours",
            src.points.len(),
            src.normals.len(),
            src.colors.len()
        )));
    }
    if src.points.iter().any(|p| !p.is_finite()) {
        return Err(Error::BadInput("warp: a source point is not finite".into()));
    }
    Ok(())
}

/// Where point `p` (target frame) lands: (pixel, z-depth), as the kernel computes it.
fn land(q: Vec3, size: u32) -> Option<(usize, f32)> {
    let hit = project(q, size)?;
    let (column, row) = hit.pixel(size);
    Some(((row * 4 * size + column) as usize, hit.depth))
}

/// CPU twin of the three passes.
pub fn warp_cpu(src: &WarpSource, pose: &Pose, size: u32) -> Result<Warped> {
    check(src, size)?;
    let (r, t) = rotation_f32(pose);
    let (r0, r1, r2) = (r.row(0), r.row(1), r.row(2));
    let n = (4 * size * size) as usize;
    let mut best: Vec<Option<(u32, usize)>> = vec![None; n];
    for (i, p) in src.points.iter().enumerate() {
        let q = Vec3::new(r0.dot(*p), r1.dot(*p), r2.dot(*p)) + t;
        if let Some((k, z)) = land(q, size) {
            let key = (z.to_bits(), i);
            if best[k].is_none_or(|b| key < b) {
                best[k] = Some(key);
            }
        }
    }
    let mut out = Warped {
        size,
        depth: vec![0.0; n],
        normal: vec![[0.0; 3]; n],
        color: vec![[0.0; 3]; n],
    };
    for (k, b) in best.iter().enumerate() {
        if let Some((z, i)) = b {
            let nm = src.normals[*i];
            out.depth[k] = f32::from_bits(*z);
            out.normal[k] = [r0.dot(nm), r1.dot(nm), r2.dot(nm)];
            out.color[k] = src.colors[*i];
        }
    }
    Ok(out)
}

/// The warp on the GPU.
pub fn warp_gpu(gpu: &Gpu, src: &WarpSource, pose: &Pose, size: u32) -> Result<Warped> {
    let n = (4 * size * size) as usize;
    let depth = GpuBuffer::<f32>::zeros(gpu, n)?;
    let normal = GpuBuffer::<[f32; 4]>::zeros(gpu, n)?;
    let color = GpuBuffer::<[f32; 4]>::zeros(gpu, n)?;
    warp_gpu_into(gpu, src, pose, size, &depth, &normal, &color)?;
    let normal = normal.read(gpu)?;
    let color = color.read(gpu)?;
    Ok(Warped {
        size,
        depth: depth.read(gpu)?,
        normal: normal.iter().map(|v| [v[0], v[1], v[2]]).collect(),
        color: color.iter().map(|v| [v[0], v[1], v[2]]).collect(),
    })
}

/// [`warp_gpu`] into given output buffers (tests poison them).
pub fn warp_gpu_into(
    gpu: &Gpu,
    src: &WarpSource,
    pose: &Pose,
    size: u32,
    depth: &GpuBuffer<f32>,
    normal: &GpuBuffer<[f32; 4]>,
    color: &GpuBuffer<[f32; 4]>,
) -> Result<()> {
    check(src, size)?;
    let n = (4 * size * size) as usize;
    let (r, t) = rotation_f32(pose);
    let params = |stage| Params {
        points: src.points.len() as u32,
        size,
        stage,
        _pad: 0,
        r0: r.row(0).extend(0.0).to_array(),
        r1: r.row(1).extend(0.0).to_array(),
        r2: r.row(2).extend(0.0).to_array(),
        t: [t.x, t.y, t.z, 0.0],
    };
    let pad = |v: &Vec3| [v.x, v.y, v.z, 0.0];
    let points = GpuBuffer::from_slice(gpu, &src.points.iter().map(pad).collect::<Vec<_>>())?;
    let normals = GpuBuffer::from_slice(gpu, &src.normals.iter().map(pad).collect::<Vec<_>>())?;
    let colors = GpuBuffer::from_slice(
        gpu,
        &src.colors
            .iter()
            .map(|c| [c[0], c[1], c[2], 0.0])
            .collect::<Vec<_>>(),
    )?;
    let zbuf = GpuBuffer::filled(gpu, n, u32::MAX)?;
    let winner = GpuBuffer::filled(gpu, n, u32::MAX)?;
    let (p0, p1) = (
        Uniform::new(gpu, &params(0))?,
        Uniform::new(gpu, &params(1))?,
    );
    let splat = groups(src.points.len(), 64);
    gpu.run(&[
        Dispatch {
            kernel: crate::gpu::shaders::kernel::WARP_SPLAT,
            buffers: &[&points.buffer, &zbuf.buffer, &winner.buffer, &p0.buffer],
            workgroups: [splat, 1, 1],
        },
        Dispatch {
            kernel: crate::gpu::shaders::kernel::WARP_SPLAT,
            buffers: &[&points.buffer, &zbuf.buffer, &winner.buffer, &p1.buffer],
            workgroups: [splat, 1, 1],
        },
        Dispatch {
            kernel: crate::gpu::shaders::kernel::WARP_RESOLVE,
            buffers: &[
                &normals.buffer,
                &colors.buffer,
                &zbuf.buffer,
                &winner.buffer,
                &depth.buffer,
                &normal.buffer,
                &color.buffer,
                &p0.buffer,
            ],
            workgroups: [groups(n, 64), 1, 1],
        },
    ])
}

/// Warps the observed pixels of `scan` by `pose` (scan's frame -> target's) into a target
/// cube map of face size `size`.
pub(crate) fn warp_scan(compute: Compute, scan: &Scan, pose: &Pose, size: u32) -> Result<Warped> {
    use crate::geom::cube::CubeMap;
    let idx: Vec<usize> = (0..scan.depth.len())
        .filter(|&i| scan.mask[i] == 1)
        .collect();
    let points: Vec<Vec3> = idx.iter().map(|&i| scan.point(i)).collect();
    let normals: Vec<Vec3> = idx.iter().map(|&i| Vec3::from(scan.normal[i])).collect();
    let colors: Vec<[f32; 3]> = idx.iter().map(|&i| scan.color[i]).collect();
    let src = WarpSource {
        points: &points,
        normals: &normals,
        colors: &colors,
    };
    match compute {
        Compute::Gpu(gpu) => warp_gpu(gpu, &src, pose, size),
        Compute::Cpu => warp_cpu(&src, pose, size),
    }
}

impl crate::geom::cube::CubeMap for Warped {
    fn size(&self) -> u32 {
        self.size
    }

    fn depth(&self) -> &[f32] {
        &self.depth
    }
}
