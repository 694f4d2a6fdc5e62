//! Descriptor matching of keypoints into the other cube map: the nearest descriptor, twice,
//! with non-max suppression between the two peaks (`shaders/match_descriptors.wgsl`).

mod cpu;

pub use cpu::*;

use super::{Candidate, FeatureMap};
use crate::error::Result;
use crate::geom::cube::CubeMap;
use crate::gpu::Compute;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    queries: u32,
    pixels: u32,
    dim: u32,
    width: u32,
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        Params {
            queries,
            pixels,
            dim,
            width
        }
    )
}

/// A descriptor map: `pixels x dim` values, a weight per pixel (0 = not a candidate).
pub struct DescriptorMap<'a> {
    /// `pixels x dim` values.
    pub descriptors: &'a [f32],
    /// A weight per pixel (0 = not a candidate).
    pub weights: &'a [f32],
    /// Channels per pixel.
    pub dim: usize,
    /// Panorama width (4s), for wrapping column distances.
    pub width: usize,
}

/// Exclusion zone per query: (column, row, radius); radius < 0 = none.
pub type Exclusion = [f32; 4];

/// No exclusion zone.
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
                    let at = (p as i64 % w, p as i64 / w);
                    if box_distance(at, (ex[0] as i64, ex[1] as i64), w) as f32 <= ex[2] {
                        continue;
                    }
                }
                let d = exact_distance(q, &map.descriptors[p * dim..(p + 1) * dim]);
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
        kernel: crate::gpu::shaders::kernel::MATCH_DESCRIPTORS,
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

/// The kernel's answers for `queries` (the GPU half of [`top_two`]; its CPU half is
/// [`top_two_cpu`]).
fn nearest_gpu(
    gpu: &Gpu,
    queries: &[f32],
    map: &DescriptorMap,
    exclude: &[Exclusion],
) -> Result<Vec<(u32, f32)>> {
    let idx = GpuBuffer::<u32>::zeros(gpu, exclude.len())?;
    let dist = GpuBuffer::<f32>::zeros(gpu, exclude.len())?;
    nearest_gpu_into(gpu, queries, map, exclude, &idx, &dist)?;
    Ok(idx.read(gpu)?.into_iter().zip(dist.read(gpu)?).collect())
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
    let gpu = match compute {
        Compute::Cpu => return Ok(top_two_cpu(queries, map, suppression)),
        Compute::Gpu(gpu) => gpu,
    };
    let first = nearest_gpu(gpu, queries, map, &vec![NONE; n])?;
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
    let second = nearest_gpu(gpu, queries, map, &exclude)?;
    Ok(first
        .into_iter()
        .zip(second)
        .map(|(a, b)| [a, b].into_iter().filter(|(i, _)| *i != u32::MAX).collect())
        .collect())
}

/// Which descriptor matches become candidate correspondences, and with what prior weight
/// (DESIGN.md §4.2): both directions' top-2 peaks, pruned by affinity and capped per point.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateFilter {
    /// Non-max suppression box half-size between the two peaks, as a fraction of s (15/160).
    pub suppression: f32,
    /// Candidates at or below this affinity are dropped.
    pub min_affinity: f32,
    /// At most this many candidates per point (the best by affinity).
    pub top_per_point: usize,
    /// Prior weight of candidates with a point outside the observed regions.
    pub unobserved_weight: f64,
    /// Where a completion estimates its own depth error e (a confidence head), a completed
    /// point's weight is further scaled by exp(-e / error_scale_m); 0 = not used.
    #[serde(default)]
    pub error_scale_m: f64,
}

impl Default for CandidateFilter {
    fn default() -> Self {
        CandidateFilter {
            suppression: 15.0 / 160.0,
            min_affinity: 1e-2,
            top_per_point: 5,
            unobserved_weight: 0.5,
            error_scale_m: 0.0,
        }
    }
}

/// Candidate correspondences between two feature maps, in the kernels' layout, with the
/// pixels they come from and their prior weights.
#[derive(Clone, Debug, Default)]
pub struct Candidates {
    /// (pixel in A, pixel in B, |f_A - f_B|^2) per candidate.
    pub pixels: Vec<(usize, usize, f32)>,
    /// The candidates in the kernels' layout.
    pub candidates: Vec<Candidate>,
    /// Affinity, lowered where a point was completed (by the weight of its less trusted end).
    pub prior: Vec<f64>,
}

impl Candidates {
    /// Candidates held.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// True without candidates.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }
}

/// The affinity exp(-|df|^2 / (2 g1^2)) of a descriptor distance.
pub(crate) fn affinity(feat_distance: f32, g_feat: f32) -> f32 {
    (-feat_distance / (2.0 * g_feat * g_feat)).exp()
}

impl CandidateFilter {
    pub(super) fn check(&self) -> std::result::Result<(), String> {
        super::check_count("candidates.top_per_point", self.top_per_point, 1, 1000)?;
        super::check_scale("candidates.suppression", self.suppression as f64)?;
        super::check_unit("candidates.min_affinity", self.min_affinity as f64)?;
        super::check_unit("candidates.unobserved_weight", self.unobserved_weight)?;
        if !(self.error_scale_m.is_finite() && self.error_scale_m >= 0.0) {
            return Err(format!(
                "candidates.error_scale_m is {}; expected a finite value >= 0",
                self.error_scale_m
            ));
        }
        Ok(())
    }

    /// A point's prior weight: 1 where observed, `unobserved_weight` where completed, lowered
    /// by the completion's own depth-error estimate where there is one and `error_scale_m` > 0.
    fn point_weight(&self, map: &FeatureMap, pixel: usize) -> f64 {
        if map.observed[pixel] == 1 {
            return 1.0;
        }
        let trust = match (&map.depth_error, self.error_scale_m > 0.0) {
            (Some(e), true) => (-(e[pixel] as f64) / self.error_scale_m).exp(),
            _ => 1.0,
        };
        self.unobserved_weight * trust
    }

    /// Matches A's keypoints into B and B's into A, keeps distinct pairs whose affinity under
    /// `g_feat` is above `min_affinity`, at most `top_per_point` per point of either side.
    pub fn candidates(
        &self,
        compute: Compute,
        a: &FeatureMap,
        keys_a: &[usize],
        b: &FeatureMap,
        keys_b: &[usize],
        g_feat: f32,
    ) -> Result<Candidates> {
        // The two directions side by side on the CPU (each search's setup runs on one thread).
        let (into_b, into_a) = match compute {
            Compute::Cpu => rayon::join(
                || self.match_into(compute, a, keys_a, b),
                || self.match_into(compute, b, keys_b, a),
            ),
            Compute::Gpu(_) => (
                self.match_into(compute, a, keys_a, b),
                self.match_into(compute, b, keys_b, a),
            ),
        };
        let mut raw = into_b?;
        raw.extend(into_a?.into_iter().map(|(pb, pa, d)| (pa, pb, d)));
        raw.sort_by_key(|x| (x.0, x.1));
        raw.dedup_by(|x, y| x.0 == y.0 && x.1 == y.1);
        raw.retain(|c| affinity(c.2, g_feat) > self.min_affinity);
        // The best by descriptor distance first, so that the cap keeps them.
        raw.sort_by(|x, y| x.2.total_cmp(&y.2).then((x.0, x.1).cmp(&(y.0, y.1))));
        let mut per_a = std::collections::HashMap::new();
        let mut per_b = std::collections::HashMap::new();
        raw.retain(|c| {
            let (na, nb) = (
                per_a.entry(c.0).or_insert(0usize),
                per_b.entry(c.1).or_insert(0usize),
            );
            let keep = *na < self.top_per_point && *nb < self.top_per_point;
            if keep {
                *na += 1;
                *nb += 1;
            }
            keep
        });
        raw.truncate(crate::limits::MAX_CANDIDATES);
        let candidates = raw
            .iter()
            .map(|&(pa, pb, d)| Candidate {
                p1: a.point(pa).to_array(),
                source: pa as u32,
                n1: a.normal[pa],
                target_pixel: pb as u32,
                p2: b.point(pb).to_array(),
                feat: d,
                n2: b.normal[pb],
                _pad: 0.0,
            })
            .collect();
        let prior = raw
            .iter()
            .map(|&(pa, pb, d)| {
                // The less trusted end sets the weight: one completed end gives
                // `unobserved_weight`, as two do.
                let w = self.point_weight(a, pa).min(self.point_weight(b, pb));
                affinity(d, g_feat) as f64 * w
            })
            .collect();
        Ok(Candidates {
            pixels: raw,
            candidates,
            prior,
        })
    }

    /// Top-2 matches of `from`'s keypoints into `into`, as (pixel in from, pixel in into, |df|^2).
    fn match_into(
        &self,
        compute: Compute,
        from: &FeatureMap,
        keys: &[usize],
        into: &FeatureMap,
    ) -> Result<Vec<(usize, usize, f32)>> {
        let queries: Vec<f32> = keys
            .iter()
            .flat_map(|&k| from.descriptor_of(k).iter().copied())
            .collect();
        let weights: Vec<f32> = into.depth.iter().map(|d| (*d > 0.0) as u8 as f32).collect();
        let map = DescriptorMap {
            descriptors: &into.descriptor,
            weights: &weights,
            dim: into.dim,
            width: 4 * into.size as usize,
        };
        let suppression = (self.suppression * into.size as f32).round().max(1.0);
        let peaks = top_two(compute, &queries, &map, suppression)?;
        Ok(keys
            .iter()
            .zip(peaks)
            .flat_map(|(&k, p)| p.into_iter().map(move |(i, d)| (k, i as usize, d)))
            .collect())
    }
}
