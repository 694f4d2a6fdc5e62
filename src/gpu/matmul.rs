//! Register-blocked tiled f32 matmul (`shaders/matmul.wgsl`) and its CPU twin. The roofline
//! that every kernel bench compares itself with is measured with it in `benches/common`.

use super::{Dispatch, Gpu, GpuBuffer, Recording, Uniform};
use crate::error::{Error, Result};

const TILE: u32 = 64;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    m: u32,
    n: u32,
    k: u32,
    _pad: u32,
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!("Params", Params { m, n, k, _pad })
}

/// Checks that buffers hold `m x k`, `k x n` and `m x n` elements.
fn check(a: usize, b: usize, c: usize, m: usize, k: usize, n: usize) -> Result<()> {
    if a != m * k || b != k * n || c != m * n {
        return Err(Error::BadInput(format!(
            "matmul {m}x{k} by {k}x{n}: buffers hold {a}, {b} and {c} elements"
        )));
    }
    Ok(())
}

/// `c = a b` on the GPU (row-major; `a` is m x k, `b` is k x n).
pub fn matmul(
    gpu: &Gpu,
    a: &GpuBuffer<f32>,
    b: &GpuBuffer<f32>,
    c: &GpuBuffer<f32>,
    mkn: (usize, usize, usize),
) -> Result<()> {
    let mut recording = Recording::default();
    record_matmul(gpu, &mut recording, a, b, c, mkn)?;
    gpu.submit(recording)
}

/// [`matmul`] recorded for a later submission.
pub(crate) fn record_matmul(
    gpu: &Gpu,
    recording: &mut Recording,
    a: &GpuBuffer<f32>,
    b: &GpuBuffer<f32>,
    c: &GpuBuffer<f32>,
    (m, k, n): (usize, usize, usize),
) -> Result<()> {
    check(a.len(), b.len(), c.len(), m, k, n)?;
    let params = Uniform::new(
        gpu,
        &Params {
            m: m as u32,
            n: n as u32,
            k: k as u32,
            _pad: 0,
        },
    )?;
    recording.dispatch(Dispatch {
        kernel: crate::gpu::shaders::kernel::MATMUL,
        buffers: &[&a.buffer, &b.buffer, &c.buffer, &params.buffer],
        workgroups: [
            (n as u32).div_ceil(TILE).max(1),
            (m as u32).div_ceil(TILE).max(1),
            1,
        ],
    });
    Ok(())
}

/// CPU twin: the same products summed in the same order with fused multiply-adds.
pub fn matmul_cpu(a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize)) -> Result<Vec<f32>> {
    check(a.len(), b.len(), m * n, m, k, n)?;
    let mut c = vec![0f32; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0f32;
            for p in 0..k {
                acc = a[i * k + p].mul_add(b[p * n + j], acc);
            }
            c[i * n + j] = acc;
        }
    }
    Ok(c)
}
