//! Pinhole frame -> face 1 of the panorama: `shaders/resample_face.wgsl` and its CPU twin.

use super::Frame;
use crate::error::{Error, Result};
use crate::geom::cube::pixel_ray;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    size: u32,
    taps: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        Params {
            width,
            height,
            size,
            taps,
            fx,
            fy,
            cx,
            cy
        }
    )
}

/// Samples per side of a face pixel's footprint: about one per sensor pixel, at most 8.
pub fn taps_for(frame: &Frame, size: u32) -> u32 {
    let foot = frame.intrinsics.fx.max(frame.intrinsics.fy) / (size as f64 * 0.5);
    (foot.ceil() as u32).clamp(1, 8)
}

fn params(frame: &Frame, size: u32) -> Params {
    let k = frame.intrinsics;
    Params {
        width: frame.width as u32,
        height: frame.height as u32,
        size,
        taps: taps_for(frame, size),
        fx: k.fx as f32,
        fy: k.fy as f32,
        cx: k.cx as f32,
        cy: k.cy as f32,
    }
}

/// Returns (depth `s x 4s`, colour `s x 4s x 3`).
pub fn resample_gpu(gpu: &Gpu, frame: &Frame, size: u32) -> Result<(Vec<f32>, Vec<f32>)> {
    let pixels = (4 * size * size) as usize;
    let depth = GpuBuffer::<f32>::zeros(gpu, pixels)?;
    let color = GpuBuffer::<f32>::zeros(gpu, 3 * pixels)?;
    resample_gpu_into(gpu, frame, size, &depth, &color)?;
    Ok((depth.read(gpu)?, color.read(gpu)?))
}

/// [`resample_gpu`] into given output buffers (tests poison them first).
pub fn resample_gpu_into(
    gpu: &Gpu,
    frame: &Frame,
    size: u32,
    depth_out: &GpuBuffer<f32>,
    color_out: &GpuBuffer<f32>,
) -> Result<()> {
    let pixels = (4 * size * size) as usize;
    if depth_out.len() != pixels || color_out.len() != 3 * pixels {
        return Err(Error::BadInput(
            "resample: output buffers have the wrong length".into(),
        ));
    }
    let packed: Vec<u32> = frame
        .color
        .iter()
        .map(|c| c[0] as u32 | (c[1] as u32) << 8 | (c[2] as u32) << 16 | 0xff00_0000)
        .collect();
    let depth_in = GpuBuffer::from_slice(gpu, &frame.depth)?;
    let color_in = GpuBuffer::from_slice(gpu, &packed)?;
    let p = Uniform::new(gpu, &params(frame, size))?;
    gpu.run(&[Dispatch {
        kernel: crate::gpu::shaders::kernel::RESAMPLE_FACE,
        buffers: &[
            &depth_in.buffer,
            &color_in.buffer,
            &depth_out.buffer,
            &color_out.buffer,
            &p.buffer,
        ],
        workgroups: [(4 * size).div_ceil(8), size.div_ceil(8), 1],
    }])
}

/// CPU twin of [`resample_gpu`]: the same samples, the same choices.
pub fn resample_cpu(frame: &Frame, size: u32) -> (Vec<f32>, Vec<f32>) {
    let p = params(frame, size);
    let (s, t) = (size, p.taps);
    let mut depth = vec![0f32; (4 * s * s) as usize];
    let mut color = vec![0f32; 3 * depth.len()];
    let (w, h) = (p.width as f32, p.height as f32);
    let foot_x = p.fx / (s as f32 * 0.5);
    let foot_y = p.fy / (s as f32 * 0.5);
    for row in 0..s {
        for column in s..2 * s {
            let ray = pixel_ray(column, row, s);
            let x = p.fx * ray.x + p.cx;
            let y = p.fy * ray.y + p.cy;
            if !(x >= -0.5 && x < w - 0.5 && y >= -0.5 && y < h - 0.5) {
                continue;
            }
            let out = (row * 4 * s + column) as usize;
            let mut best = u32::MAX;
            let mut sum = [0f32; 3];
            let mut count = 0u32;
            for j in 0..t {
                for i in 0..t {
                    let sx = x + foot_x * ((i as f32 + 0.5) / t as f32 - 0.5);
                    let sy = y + foot_y * ((j as f32 + 0.5) / t as f32 - 0.5);
                    let (ix, iy) = ((sx + 0.5).floor() as i64, (sy + 0.5).floor() as i64);
                    if ix < 0 || iy < 0 || ix >= p.width as i64 || iy >= p.height as i64 {
                        continue;
                    }
                    let k = iy as usize * frame.width + ix as usize;
                    for (acc, c) in sum.iter_mut().zip(frame.color[k]) {
                        *acc += c as f32 / 255.0;
                    }
                    count += 1;
                    let (di, dj) = (2 * i + 1, 2 * j + 1);
                    let dist = di.abs_diff(t).pow(2) + dj.abs_diff(t).pow(2);
                    let d = frame.depth[k];
                    if d > 0.0 && dist < best {
                        best = dist;
                        depth[out] = d;
                    }
                }
            }
            if count > 0 {
                for c in 0..3 {
                    color[3 * out + c] = sum[c] / count as f32;
                }
            }
        }
    }
    (depth, color)
}
