//! Descriptor matching of keypoints into the other cube map: the nearest descriptor, twice,
//! with non-max suppression between the two peaks (`shaders/match_descriptors.wgsl`).

use crate::error::Result;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};
use crate::scan::Compute;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    queries: u32,
    pixels: u32,
    dim: u32,
    width: u32,
}

/// A descriptor map: `pixels x dim` values, a weight per pixel (0 = not a candidate).
pub struct DescriptorMap<'a> {
    pub descriptors: &'a [f32],
    pub weights: &'a [f32],
    pub dim: usize,
    /// Panorama width (4s), for wrapping column distances.
    pub width: usize,
}

/// Exclusion zone per query: (column, row, radius); radius < 0 = none.
pub type Exclusion = [f32; 4];

pub const NONE: Exclusion = [0.0, 0.0, -1.0, 0.0];

/// CPU twin of the kernel: per query (index, squared distance) of the nearest allowed pixel;
/// index u32::MAX when none is allowed.
pub fn nearest_cpu(queries: &[f32], map: &DescriptorMap, exclude: &[Exclusion]) -> Vec<(u32, f32)> {
    use rayon::prelude::*;
    let dim = map.dim;
    let w = map.width as i64;
    // Queries in parallel: each scans the pixels in the same order as on one thread.
    queries
        .par_chunks_exact(dim)
        .zip(exclude.par_iter())
        .map(|(q, ex)| {
            let (mut bd, mut bi) = (f32::MAX, u32::MAX);
            for p in 0..map.weights.len() {
                if map.weights[p] <= 0.0 {
                    continue;
                }
                if ex[2] >= 0.0 {
                    let dc0 = ((p as i64 % w) - ex[0] as i64).abs();
                    let dc = dc0.min(w - dc0);
                    let dr = ((p as i64 / w) - ex[1] as i64).abs();
                    if dc.max(dr) as f32 <= ex[2] {
                        continue;
                    }
                }
                let mut d = 0f32;
                for (a, b) in q.iter().zip(&map.descriptors[p * dim..(p + 1) * dim]) {
                    d += (a - b) * (a - b);
                }
                if d < bd {
                    bd = d;
                    bi = p as u32;
                }
            }
            (bi, bd)
        })
        .collect()
}

/// The kernel on the GPU; outputs into given buffers (tests poison them).
pub fn nearest_gpu_into(
    gpu: &Gpu,
    queries: &[f32],
    map: &DescriptorMap,
    exclude: &[Exclusion],
    best_index: &GpuBuffer<u32>,
    best_dist: &GpuBuffer<f32>,
) -> Result<()> {
    let n = exclude.len();
    let q = GpuBuffer::from_slice(gpu, queries)?;
    let d = GpuBuffer::from_slice(gpu, map.descriptors)?;
    let wt = GpuBuffer::from_slice(gpu, map.weights)?;
    let ex = GpuBuffer::from_slice(gpu, exclude)?;
    let p = Uniform::new(
        gpu,
        &Params {
            queries: n as u32,
            pixels: map.weights.len() as u32,
            dim: map.dim as u32,
            width: map.width as u32,
        },
    )?;
    gpu.run(&[Dispatch {
        kernel: "match_descriptors",
        buffers: &[
            &q.buffer,
            &d.buffer,
            &wt.buffer,
            &ex.buffer,
            &best_index.buffer,
            &best_dist.buffer,
            &p.buffer,
        ],
        workgroups: [n.max(1) as u32, 1, 1],
    }])
}

fn nearest(
    compute: Compute,
    queries: &[f32],
    map: &DescriptorMap,
    exclude: &[Exclusion],
) -> Result<Vec<(u32, f32)>> {
    match compute {
        Compute::Cpu => Ok(nearest_cpu(queries, map, exclude)),
        Compute::Gpu(gpu) => {
            let idx = GpuBuffer::<u32>::zeros(gpu, exclude.len())?;
            let dist = GpuBuffer::<f32>::zeros(gpu, exclude.len())?;
            nearest_gpu_into(gpu, queries, map, exclude, &idx, &dist)?;
            Ok(idx.read(gpu)?.into_iter().zip(dist.read(gpu)?).collect())
        }
    }
}

/// The top 2 peaks per query: the nearest pixel, then the nearest outside a box of
/// `suppression` pixels around it. Missing peaks are left out.
pub fn top_two(
    compute: Compute,
    queries: &[f32],
    map: &DescriptorMap,
    suppression: f32,
) -> Result<Vec<Vec<(u32, f32)>>> {
    let n = queries.len() / map.dim;
    if n == 0 {
        return Ok(Vec::new());
    }
    let first = nearest(compute, queries, map, &vec![NONE; n])?;
    let exclude: Vec<Exclusion> = first
        .iter()
        .map(|&(i, _)| {
            if i == u32::MAX {
                NONE
            } else {
                [
                    (i as usize % map.width) as f32,
                    (i as usize / map.width) as f32,
                    suppression,
                    0.0,
                ]
            }
        })
        .collect();
    let second = nearest(compute, queries, map, &exclude)?;
    Ok(first
        .into_iter()
        .zip(second)
        .map(|(a, b)| [a, b].into_iter().filter(|(i, _)| *i != u32::MAX).collect())
        .collect())
}
