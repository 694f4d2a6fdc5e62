//! Descriptor matching of keypoints into the other cube map: the nearest descriptor, twice,
//! with non-max suppression between the two peaks (`shaders/match_descriptors.wgsl`).

use super::{Candidate, FeatureMap};
use crate::error::Result;
use crate::geom::cube::CubeMap;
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

pub(crate) fn layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!(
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

/// Pixels per block of [`top_two_cpu`]'s layout: one AVX register of f32.
const LANES: usize = 8;
/// Queries whose distances are summed together, so that each load of a pixel block's channel
/// serves all of them.
const QUERY_GROUP: usize = 4;

crate::simd::avx2_dispatch! {
    /// Squared distances of `QUERY_GROUP` queries (`q`, `dim` each, the rest of the group padded
    /// with copies) to every pixel of `blocks` (`LANES` pixels x `dim` channels per block,
    /// channel-major inside), into `rows` (`QUERY_GROUP` rows of `blocks x LANES`). Each pixel's sum
    /// runs over the channels in order from 0, as [`nearest_cpu`]'s does, so the values are the
    /// same to the bit.
    /// (Compiled for AVX2 too, chosen at run time: `crate::simd`.)
    fn distances_of_group(q: &[f32], dim: usize, blocks: &[f32], rows: &mut [f32]) {
        let stride = rows.len() / QUERY_GROUP;
        for (b, block) in blocks.chunks_exact(dim * LANES).enumerate() {
            let mut acc = [[0f32; LANES]; QUERY_GROUP];
            for (k, channel) in block.chunks_exact(LANES).enumerate() {
                for (g, sums) in acc.iter_mut().enumerate() {
                    let qk = q[g * dim + k];
                    for (d, v) in sums.iter_mut().zip(channel) {
                        *d += (qk - v) * (qk - v);
                    }
                }
            }
            for (g, sums) in acc.iter().enumerate() {
                rows[g * stride + b * LANES..][..LANES].copy_from_slice(sums);
            }
        }
    }
}

/// [`top_two`] on the CPU in one pass over the pixels per query: the same distances, in the
/// same order, as two passes of [`nearest_cpu`] (so the same peaks), at half the cost.
pub fn top_two_cpu(queries: &[f32], map: &DescriptorMap, suppression: f32) -> Vec<Vec<(u32, f32)>> {
    use rayon::prelude::*;
    let dim = map.dim;
    let w = map.width as i64;
    let pixels = map.weights.len();
    if dim == 0 {
        return Vec::new();
    }
    // Descriptors in blocks of LANES pixels, channel-major inside a block: a block's sums stay
    // in one register through all channels (padding pixels have weight 0 and are never read).
    let padded = pixels.div_ceil(LANES) * LANES;
    let mut blocks = vec![0f32; dim * padded];
    for (p, d) in map.descriptors.chunks_exact(dim).enumerate() {
        let (b, lane) = (p / LANES, p % LANES);
        for (k, v) in d.iter().enumerate() {
            blocks[(b * dim + k) * LANES + lane] = *v;
        }
    }
    let n = queries.len() / dim;
    queries[..n * dim]
        .par_chunks(dim * QUERY_GROUP)
        .flat_map_iter(|group| {
            // A short last group repeats its first query (its rows are dropped).
            let mut q = group.to_vec();
            while q.len() < dim * QUERY_GROUP {
                q.extend_from_slice(&group[..dim]);
            }
            let mut rows = vec![0f32; QUERY_GROUP * padded];
            distances_of_group(&q, dim, &blocks, &mut rows);
            let count = group.len() / dim;
            (0..count)
                .map(|g| top_two_of_row(&rows[g * padded..][..pixels], map, w, suppression))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The nearest allowed pixel of one panorama row (distances `d`, weights `weights`): (distance,
/// column) of the first of the smallest, as a scan in pixel order with `<` from f32::MAX finds
/// it (a weight <= 0 is not allowed; NaN is never nearest); None when there is none.
#[inline(always)]
fn row_nearest(d: &[f32], weights: &[f32]) -> Option<(f32, usize)> {
    let masked = |v: f32, w: f32| if w <= 0.0 { f32::INFINITY } else { v };
    // The smallest value by lanes (the minimum of a set does not depend on the order), then the
    // first column that holds it.
    let mut lanes = [f32::INFINITY; LANES];
    let (dc, wc) = (d.chunks_exact(LANES), weights.chunks_exact(LANES));
    let tail = dc.remainder().iter().zip(wc.remainder());
    for (dd, ww) in dc.zip(wc) {
        for l in 0..LANES {
            let v = masked(dd[l], ww[l]);
            lanes[l] = if v < lanes[l] { v } else { lanes[l] };
        }
    }
    let smallest = tail
        .map(|(&v, &w)| masked(v, w))
        .chain(lanes)
        .fold(f32::INFINITY, |a, v| if v < a { v } else { a });
    // Never NaN: `v < a` keeps NaN out of the fold.
    if smallest >= f32::MAX {
        return None;
    }
    let column = d
        .iter()
        .zip(weights)
        .position(|(&v, &w)| masked(v, w) == smallest)?;
    Some((smallest, column))
}

crate::simd::avx2_dispatch! {
    /// The two peaks of one query's distances to every pixel (`row`): the answers of a scan in
    /// pixel order for the nearest, then for the nearest outside the box around it. Each panorama
    /// row's nearest is found once; only the rows the box reaches are scanned again.
    /// (Compiled for AVX2 too, chosen at run time: `crate::simd`.)
    fn top_two_of_row(
        row: &[f32],
        map: &DescriptorMap,
        w: i64,
        suppression: f32,
    ) -> Vec<(u32, f32)> {
        let width = w as usize;
        // A loop, not a closure: a closure would be compiled outside the AVX2 copy.
        let mut nearest: Vec<Option<(f32, usize)>> = Vec::with_capacity(row.len().div_ceil(width));
        for (d, weights) in row.chunks(width).zip(map.weights.chunks(width)) {
            nearest.push(row_nearest(d, weights));
        }
        // Rows in order with `<`: ties go to the earlier pixel, as in one scan.
        let first_of = |candidates: &mut dyn Iterator<Item = (f32, usize)>| {
            candidates.fold(None, |best: Option<(f32, usize)>, (d, p)| match best {
                // d is never NaN here (see row_nearest and the rescan below).
                Some((bd, _)) if d >= bd => best,
                _ => Some((d, p)),
            })
        };
        let Some((bd, bi)) = first_of(
            &mut nearest
                .iter()
                .enumerate()
                .filter_map(|(r, m)| m.map(|(d, c)| (d, r * width + c))),
        ) else {
            return Vec::new();
        };
        let (c0, r0) = (bi as i64 % w, bi as i64 / w);
        let second = first_of(&mut nearest.iter().enumerate().filter_map(|(r, m)| {
            let dr = (r as i64 - r0).abs();
            if dr as f32 > suppression {
                return m.map(|(d, c)| (d, r * width + c));
            }
            // A row the box reaches: the nearest of its pixels outside the box.
            let (dists, weights) = (
                &row[r * width..row.len().min((r + 1) * width)],
                &map.weights[r * width..row.len().min((r + 1) * width)],
            );
            let mut best = None;
            for (c, (&d, &weight)) in dists.iter().zip(weights).enumerate() {
                if weight <= 0.0 {
                    continue;
                }
                let dc0 = (c as i64 - c0).abs();
                if dc0.min(w - dc0).max(dr) as f32 <= suppression {
                    continue;
                }
                if d < best.map_or(f32::MAX, |(bd, _)| bd) {
                    best = Some((d, r * width + c));
                }
            }
            best
        }));
        let mut peaks = vec![(bi as u32, bd)];
        if let Some((sd, si)) = second {
            peaks.push((si as u32, sd));
        }
        peaks
    }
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
        let mut raw = self.match_into(compute, a, keys_a, b)?;
        raw.extend(
            self.match_into(compute, b, keys_b, a)?
                .into_iter()
                .map(|(pb, pa, d)| (pa, pb, d)),
        );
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
