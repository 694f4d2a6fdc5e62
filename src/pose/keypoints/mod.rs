//! Keypoints: difference-of-Gaussians extrema (SIFT's detector) on the observed face's colour,
//! `shaders/blur.wgsl` and `shaders/dog_extrema.wgsl` with their CPU twins.

use crate::error::Result;
use crate::geom::cube::{CubeMap, FRONT, pixel_face};
use crate::gpu::Compute;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

/// Scale-space levels of the one octave searched: sigma_k = 1.6 * 2^(k/3), k = 0..5, giving
/// 5 DoG levels of which the middle 3 can hold extrema.
pub const LEVELS: usize = 6;
/// Lowe's edge threshold on the ratio of principal curvatures.
pub(crate) const EDGE_RATIO: f32 = 10.0;

pub(crate) fn level_sigma(k: usize) -> f32 {
    1.6 * 2f32.powf(k as f32 / 3.0)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BlurParams {
    width: u32,
    height: u32,
    direction: u32,
    _pad: u32,
    sigma: f32,
    _pad1: [f32; 3],
}

pub(crate) fn blur_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        BlurParams {
            width,
            height,
            direction,
            _pad,
            sigma,
            _pad1
        }
    )
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DogParams {
    width: u32,
    height: u32,
    levels: u32,
    _pad: u32,
    contrast: f32,
    edge: f32,
    _pad1: [f32; 2],
}

pub(crate) fn dog_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        DogParams {
            width,
            height,
            levels,
            _pad,
            contrast,
            edge,
            _pad1
        }
    )
}

/// CPU twin of one `blur.wgsl` pass.
pub fn blur_cpu(src: &[f32], width: usize, height: usize, sigma: f32, direction: u32) -> Vec<f32> {
    use rayon::prelude::*;
    let radius = (3.0 * sigma).ceil() as usize;
    // The taps and their sum once, not per pixel: the same values in the same order.
    let taps: Vec<f32> = (-(radius as i64)..=radius as i64)
        .map(|k| (-((k * k) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm = taps.iter().fold(0f32, |n, t| n + t);
    let mut out = vec![0f32; src.len()];
    if width == 0 || height == 0 {
        return out;
    }
    // A whole row of sums at a time, one tap after another over contiguous values
    // (vectorised): each pixel's sum still runs in tap order with the kernel's clamped
    // neighbours, so the values are the per-pixel loop's. Rows in parallel.
    if direction == 0 {
        out.par_chunks_mut(width)
            .zip(src.par_chunks(width))
            .for_each(|(out_row, row)| {
                // The row with its end values repeated: the clamp at the borders.
                let mut padded = Vec::with_capacity(width + 2 * radius);
                padded.extend(std::iter::repeat_n(row[0], radius));
                padded.extend_from_slice(row);
                padded.extend(std::iter::repeat_n(row[width - 1], radius));
                let sources: Vec<&[f32]> = (0..taps.len()).map(|k| &padded[k..k + width]).collect();
                blur_row(&taps, &sources, norm, out_row);
            });
    } else {
        out.par_chunks_mut(width)
            .enumerate()
            .for_each(|(y, out_row)| {
                let sources: Vec<&[f32]> = (0..taps.len())
                    .map(|k| {
                        let sy = (y + k).saturating_sub(radius).min(height - 1);
                        &src[sy * width..(sy + 1) * width]
                    })
                    .collect();
                blur_row(&taps, &sources, norm, out_row);
            });
    }
    out
}

crate::simd::simd_dispatch! {
    /// One row of [`blur_cpu`]: `out = sum_k taps[k] sources[k] / norm`, the terms added in
    /// tap order from 0 (`sources[k]`: the row's values under tap k). Outside the parallel
    /// loop's closure, so that it is compiled for AVX-512 and AVX2 too (`crate::simd`).
    fn blur_row(taps: &[f32], sources: &[&[f32]], norm: f32, out: &mut [f32]) {
        out.fill(0.0);
        for (wk, source) in taps.iter().zip(sources) {
            for (s, v) in out.iter_mut().zip(source.iter()) {
                *s += wk * v;
            }
        }
        for o in out.iter_mut() {
            *o /= norm;
        }
    }
}

/// CPU twin of `dog_extrema.wgsl`: `blurred` holds LEVELS planes; returns (LEVELS-1) planes.
pub fn dog_extrema_cpu(
    blurred: &[f32],
    width: usize,
    height: usize,
    levels: usize,
    contrast: f32,
    edge: f32,
) -> Vec<f32> {
    use rayon::prelude::*;
    let plane = width * height;
    let mut out = vec![0f32; (levels - 1) * plane];
    if width == 0 || height < 3 || levels < 4 {
        return out;
    }
    // The differences once, each the value the test below would take again for every
    // neighbour that reads it (27 times).
    let mut dog = vec![0f32; (levels - 1) * plane];
    dog.par_chunks_mut(width)
        .enumerate()
        .for_each(|(row, line)| {
            let (lower, upper) = (&blurred[row * width..], &blurred[plane + row * width..]);
            for ((d, a), b) in line.iter_mut().zip(lower).zip(upper) {
                *d = b - a;
            }
        });
    // Rows in parallel, of the levels that have a level on each side: each pixel's test reads
    // `dog` alone.
    out[plane..(levels - 2) * plane]
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(row, line)| {
            let (k, y) = (1 + row / height, row % height);
            if y >= 1 && y + 1 < height {
                let at = |dk: usize, x: usize, y: usize| dog[(k - 1 + dk) * plane + y * width + x];
                extrema_of_row(at, y, contrast, edge, line);
            }
        });
    out
}

/// Row `y` of the middle one of three DoG levels into `line` (the row's width): a pixel beyond
/// the contrast that is above or below all 26 neighbours and passes the edge test keeps its
/// |DoG|. `at(dk, x, y)` is the DoG at (x, y) of the level below (dk = 0), of this one (1) and
/// of the one above (2).
#[inline(always)]
fn extrema_of_row(
    at: impl Fn(usize, usize, usize) -> f32,
    y: usize,
    contrast: f32,
    edge: f32,
    line: &mut [f32],
) {
    for x in 1..line.len() - 1 {
        let v = at(1, x, y);
        if v.abs() <= contrast {
            continue;
        }
        let (mut is_max, mut is_min) = (true, true);
        for dk in 0..3 {
            for dy in 0..3 {
                for dx in 0..3 {
                    if dk == 1 && dy == 1 && dx == 1 {
                        continue;
                    }
                    let n = at(dk, x + dx - 1, y + dy - 1);
                    is_max = is_max && v > n;
                    is_min = is_min && v < n;
                }
            }
        }
        if !(is_max || is_min) {
            continue;
        }
        let dxx = at(1, x + 1, y) + at(1, x - 1, y) - 2.0 * v;
        let dyy = at(1, x, y + 1) + at(1, x, y - 1) - 2.0 * v;
        let dxy = (at(1, x + 1, y + 1) - at(1, x - 1, y + 1) - at(1, x + 1, y - 1)
            + at(1, x - 1, y - 1))
            * 0.25;
        let (tr, det) = (dxx + dyy, dxx * dyy - dxy * dxy);
        if det > 0.0 && tr * tr * edge < (edge + 1.0) * (edge + 1.0) * det {
            line[x] = v.abs();
        }
    }
}

/// The scale space of a grey image: LEVELS planes blurred to `level_sigma(k)`.
pub fn scale_space_cpu(grey: &[f32], width: usize, height: usize) -> Vec<f32> {
    let mut planes = Vec::with_capacity(LEVELS * grey.len());
    for k in 0..LEVELS {
        let h = blur_cpu(grey, width, height, level_sigma(k), 0);
        planes.extend_from_slice(&blur_cpu(&h, width, height, level_sigma(k), 1));
    }
    planes
}

fn scale_space_gpu(gpu: &Gpu, grey: &[f32], width: usize, height: usize) -> Result<GpuBuffer<f32>> {
    let plane = width * height;
    let src = GpuBuffer::from_slice(gpu, grey)?;
    let tmp = GpuBuffer::<f32>::zeros(gpu, plane)?;
    let planes: Vec<GpuBuffer<f32>> = (0..LEVELS)
        .map(|_| GpuBuffer::<f32>::zeros(gpu, plane))
        .collect::<Result<_>>()?;
    let params: Vec<[Uniform<BlurParams>; 2]> = (0..LEVELS)
        .map(|k| {
            let p = |direction| BlurParams {
                width: width as u32,
                height: height as u32,
                direction,
                _pad: 0,
                sigma: level_sigma(k),
                _pad1: [0.0; 3],
            };
            Ok([Uniform::new(gpu, &p(0))?, Uniform::new(gpu, &p(1))?])
        })
        .collect::<Result<_>>()?;
    let groups = [(width as u32).div_ceil(8), (height as u32).div_ceil(8), 1];
    let mut dispatches = Vec::new();
    let bufs: Vec<[&wgpu::Buffer; 3]> = (0..LEVELS)
        .flat_map(|k| {
            [
                [&src.buffer, &tmp.buffer, &params[k][0].buffer],
                [&tmp.buffer, &planes[k].buffer, &params[k][1].buffer],
            ]
        })
        .collect();
    for b in &bufs {
        dispatches.push(Dispatch {
            kernel: crate::gpu::shaders::kernel::BLUR,
            buffers: b,
            workgroups: groups,
        });
    }
    gpu.run(&dispatches)?;
    // Stack the planes into one buffer for the extrema kernel.
    let mut stacked = Vec::with_capacity(LEVELS * plane);
    for p in &planes {
        stacked.extend(p.read(gpu)?);
    }
    GpuBuffer::from_slice(gpu, &stacked)
}

/// DoG responses on the GPU into a given (poisoned, in tests) output of (LEVELS-1) planes.
pub fn dog_extrema_gpu_into(
    gpu: &Gpu,
    blurred: &GpuBuffer<f32>,
    width: usize,
    height: usize,
    contrast: f32,
    out: &GpuBuffer<f32>,
) -> Result<()> {
    let p = Uniform::new(
        gpu,
        &DogParams {
            width: width as u32,
            height: height as u32,
            levels: LEVELS as u32,
            _pad: 0,
            contrast,
            edge: EDGE_RATIO,
            _pad1: [0.0; 2],
        },
    )?;
    gpu.run(&[Dispatch {
        kernel: crate::gpu::shaders::kernel::DOG_EXTREMA,
        buffers: &[&blurred.buffer, &out.buffer, &p.buffer],
        workgroups: [
            (width as u32).div_ceil(8),
            (height as u32).div_ceil(8),
            (LEVELS - 1) as u32,
        ],
    }])
}

/// One blur pass on the GPU into `out` (for the kernel test).
pub fn blur_gpu_into(
    gpu: &Gpu,
    src: &GpuBuffer<f32>,
    out: &GpuBuffer<f32>,
    width: usize,
    height: usize,
    sigma: f32,
    direction: u32,
) -> Result<()> {
    let p = Uniform::new(
        gpu,
        &BlurParams {
            width: width as u32,
            height: height as u32,
            direction,
            _pad: 0,
            sigma,
            _pad1: [0.0; 3],
        },
    )?;
    gpu.run(&[Dispatch {
        kernel: crate::gpu::shaders::kernel::BLUR,
        buffers: &[&src.buffer, &out.buffer, &p.buffer],
        workgroups: [(width as u32).div_ceil(8), (height as u32).div_ceil(8), 1],
    }])
}

/// DoG keypoints of a grey image (values in [0, 1]) as (x, y) pixel positions, strongest
/// first, at most `max` of them. SIFT's contrast threshold applies per DoG level (OpenCV
/// divides it by the 3 levels per octave).
pub fn dog_keypoints(
    compute: Compute,
    grey: &[f32],
    width: usize,
    height: usize,
    contrast_threshold: f32,
    max: usize,
) -> Result<Vec<(usize, usize)>> {
    let contrast = contrast_threshold / 3.0;
    let response = match compute {
        Compute::Cpu => dog_extrema_cpu(
            &scale_space_cpu(grey, width, height),
            width,
            height,
            LEVELS,
            contrast,
            EDGE_RATIO,
        ),
        Compute::Gpu(gpu) => {
            let blurred = scale_space_gpu(gpu, grey, width, height)?;
            let out = GpuBuffer::<f32>::zeros(gpu, (LEVELS - 1) * width * height)?;
            dog_extrema_gpu_into(gpu, &blurred, width, height, contrast, &out)?;
            out.read(gpu)?
        }
    };
    let plane = width * height;
    // Strongest response per pixel over the levels.
    let mut best = vec![0f32; plane];
    for level in response.chunks_exact(plane.max(1)) {
        for (b, v) in best.iter_mut().zip(level) {
            *b = b.max(*v);
        }
    }
    let mut points: Vec<(f32, usize)> = best
        .iter()
        .enumerate()
        .filter(|(_, v)| **v > 0.0)
        .map(|(i, v)| (*v, i))
        .collect();
    points.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    Ok(points
        .into_iter()
        .take(max)
        .map(|(_, i)| (i % width, i / width))
        .collect())
}

/// Which pixels of a feature map become keypoints (DESIGN.md §4.1).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointParams {
    /// SIFT's contrast threshold on the observed face's grey values.
    pub contrast_threshold: f32,
    /// At most this many DoG keypoints, the strongest. A sensor frame's scan holds at most
    /// 200 (its keypoints are found when it is loaded, before any matcher), so above 200 only
    /// the face's own DoG and the observed top-up give more.
    pub max_keypoints: usize,
    /// Random pixels with depth outside the observed face added as keypoints.
    pub random_keypoints: usize,
    /// Observed pixels (with depth) drawn at random to bring the keypoints found on the
    /// observed pixels up to this many; 0 = none. At s = 64 the DoG finds about ten on a
    /// rendered face, too few for the matcher where little of the rest is right.
    #[serde(default)]
    pub observed_keypoints: usize,
}

/// Upper bound on both keypoint counts: a parameter file cannot make the candidate set grow
/// without bound.
pub use crate::limits::MAX_KEYPOINTS;

impl Default for KeypointParams {
    fn default() -> Self {
        KeypointParams {
            contrast_threshold: 0.02,
            max_keypoints: 200,
            random_keypoints: 100,
            observed_keypoints: 0,
        }
    }
}

impl KeypointParams {
    pub(super) fn check(&self) -> std::result::Result<(), String> {
        super::check_count(
            "keypoints.max_keypoints",
            self.max_keypoints,
            1,
            MAX_KEYPOINTS,
        )?;
        super::check_count(
            "keypoints.random_keypoints",
            self.random_keypoints,
            0,
            MAX_KEYPOINTS,
        )?;
        super::check_count(
            "keypoints.observed_keypoints",
            self.observed_keypoints,
            0,
            MAX_KEYPOINTS,
        )?;
        super::check_scale(
            "keypoints.contrast_threshold",
            self.contrast_threshold as f64,
        )
    }

    /// The keypoints of a map as pixel indices, sorted: the sensor image's keypoints when the
    /// map has them, else DoG extrema on the observed face, those with depth; observed pixels
    /// at random up to `observed_keypoints`; then random pixels with depth outside the observed
    /// face.
    pub fn detect(
        &self,
        compute: Compute,
        map: &super::FeatureMap,
        rng: &mut crate::rng::Rng,
    ) -> Result<Vec<usize>> {
        let s = map.size as usize;
        let w = 4 * s;
        let grey: Vec<f32> = (0..s * s)
            .map(|i| {
                let c = map.color[(i / s) * w + s + i % s];
                (c[0] + c[1] + c[2]) / 3.0
            })
            .collect();
        let mut out: Vec<usize> = if map.sensor_keypoints.is_empty() {
            dog_keypoints(
                compute,
                &grey,
                s,
                s,
                self.contrast_threshold,
                self.max_keypoints,
            )?
            .into_iter()
            .map(|(x, y)| y * w + s + x)
            .filter(|&i| map.depth[i] > 0.0)
            .collect()
        } else {
            map.sensor_keypoints
                .iter()
                .map(|&i| i as usize)
                .filter(|&i| i < map.pixels() && map.depth[i] > 0.0)
                .take(self.max_keypoints)
                .collect()
        };
        if out.len() < self.observed_keypoints {
            let have: std::collections::HashSet<usize> = out.iter().copied().collect();
            let mut seen: Vec<usize> = (0..map.pixels())
                .filter(|&i| map.observed[i] == 1 && map.depth[i] > 0.0 && !have.contains(&i))
                .collect();
            // Distinct pixels, exactly as many as asked or as there are.
            let need = self.observed_keypoints - out.len();
            out.extend_from_slice(rng.pick_distinct(&mut seen, need));
        }
        let outside: Vec<usize> = (0..map.pixels())
            .filter(|&i| map.depth[i] > 0.0 && pixel_face(i, map.size) != FRONT)
            .collect();
        if !outside.is_empty() {
            for _ in 0..self.random_keypoints {
                out.push(outside[rng.below(outside.len())]);
            }
        }
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }
}

#[cfg(test)]
mod tests;
