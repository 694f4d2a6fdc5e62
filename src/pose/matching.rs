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

/// How far panorama pixel `at` is from `centre` (both (column, row)) for the suppression box:
/// the larger of the row and the column distance, columns wrapping round the `width`.
#[inline(always)]
fn box_distance(at: (i64, i64), centre: (i64, i64), width: i64) -> i64 {
    let dc = (at.0 - centre.0).abs();
    dc.min(width - dc).max((at.1 - centre.1).abs())
}

/// Pixels per block of [`top_two_cpu`]'s layout: one AVX register of f32.
const LANES: usize = 8;
/// Queries whose products are summed together, so that each load of a pixel block's channel
/// serves all of them.
const QUERY_GROUP: usize = 4;

/// A product added to a sum, as each build of [`products_of_group`] forms it: fused where the
/// CPU has FMA, a product then a sum elsewhere. Either is within [`search_slack`]'s bound.
trait MulAdd {
    fn mul_add(a: f32, b: f32, c: f32) -> f32;
}
struct Fused;
struct Separate;
impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}
impl MulAdd for Separate {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}

/// `QUERY_GROUP` queries' dot products with the `LANES x BLOCKS` pixels of `blocks` (channel-
/// major inside each block of `LANES`), summed over the channels in order; `qt` holds the
/// queries channel-major (channel k of query g at `k * QUERY_GROUP + g`).
#[inline(always)]
fn block_products<M: MulAdd, const BLOCKS: usize>(
    qt: &[f32],
    dim: usize,
    blocks: &[f32],
) -> [[[f32; LANES]; BLOCKS]; QUERY_GROUP] {
    let mut acc = [[[0f32; LANES]; BLOCKS]; QUERY_GROUP];
    let block: [&[f32]; BLOCKS] =
        std::array::from_fn(|j| &blocks[j * dim * LANES..][..dim * LANES]);
    for (k, qk) in qt.chunks_exact(QUERY_GROUP).enumerate() {
        let channels: [&[f32; LANES]; BLOCKS] = std::array::from_fn(|j| {
            block[j][k * LANES..][..LANES]
                .try_into()
                .expect("LANES values")
        });
        for (sums, &q) in acc.iter_mut().zip(qk) {
            for (sums, channel) in sums.iter_mut().zip(&channels) {
                for (d, v) in sums.iter_mut().zip(channel.iter()) {
                    *d = M::mul_add(q, *v, *d);
                }
            }
        }
    }
    acc
}

/// One block's approximate distances from its dot products `sums` with query `g` (squared
/// norm `qn`), into that query's row of `rows` at pixel `at`.
#[inline(always)]
fn write(
    rows: &mut [f32],
    stride: usize,
    pixel_norms: &[f32],
    qn: f32,
    at: usize,
    g: usize,
    sums: &[f32; LANES],
) {
    let out = &mut rows[g * stride + at..][..LANES];
    for ((o, s), vn) in out.iter_mut().zip(sums).zip(&pixel_norms[at..at + LANES]) {
        // An excluded pixel (norm +inf) is +inf whatever its product, even NaN.
        let d = (qn + vn) - 2.0 * s;
        *o = if *vn < f32::INFINITY {
            d
        } else {
            f32::INFINITY
        };
    }
}

/// The body of [`products_of_group`]: `B` blocks at a time (`4 B` independent sums in
/// registers), then the last blocks one at a time.
#[inline(always)]
fn products_body<M: MulAdd, const B: usize>(
    q: &[f32],
    norms: &[f32; QUERY_GROUP],
    dim: usize,
    blocks: &[f32],
    pixel_norms: &[f32],
    rows: &mut [f32],
) {
    let stride = rows.len() / QUERY_GROUP;
    let mut qt = vec![0f32; QUERY_GROUP * dim];
    for (g, query) in q.chunks_exact(dim).take(QUERY_GROUP).enumerate() {
        for (k, v) in query.iter().enumerate() {
            qt[k * QUERY_GROUP + g] = *v;
        }
    }
    let groups = blocks.chunks_exact(B * dim * LANES);
    let last = groups.remainder();
    let full = groups.len();
    for (b, group) in groups.enumerate() {
        let acc = block_products::<M, B>(&qt, dim, group);
        for (g, sums) in acc.iter().enumerate() {
            for (j, sums) in sums.iter().enumerate() {
                write(
                    rows,
                    stride,
                    pixel_norms,
                    norms[g],
                    (B * b + j) * LANES,
                    g,
                    sums,
                );
            }
        }
    }
    for (j, block) in last.chunks_exact(dim * LANES).enumerate() {
        let acc = block_products::<M, 1>(&qt, dim, block);
        for (g, sums) in acc.iter().enumerate() {
            write(
                rows,
                stride,
                pixel_norms,
                norms[g],
                (B * full + j) * LANES,
                g,
                &sums[0],
            );
        }
    }
}

/// Approximate squared distances |q|^2 + |v|^2 - 2 q.v of `QUERY_GROUP` queries (`q`, `dim`
/// each; `norms`, their |q|^2) to every pixel of `blocks` (`pixel_norms`: |v|^2, +inf where a
/// pixel may not match), into `rows` (`QUERY_GROUP` rows of every pixel). A product and a sum
/// per channel, where the exact distance takes a difference too: over twice as fast
/// here, and within [`search_slack`] of the exact distances, which [`peaks_of`] then computes
/// for the few pixels that can be nearest.
fn products_of_group(
    q: &[f32],
    norms: &[f32; QUERY_GROUP],
    dim: usize,
    blocks: &[f32],
    pixel_norms: &[f32],
    rows: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    use crate::simd::{Level, level};
    #[cfg(target_arch = "x86_64")]
    if level() == Level::Avx512 {
        // 32 vector registers: four blocks of sums per pass.
        #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
        fn fused512(
            q: &[f32],
            norms: &[f32; QUERY_GROUP],
            dim: usize,
            blocks: &[f32],
            pixel_norms: &[f32],
            rows: &mut [f32],
        ) {
            products_body::<Fused, 4>(q, norms, dim, blocks, pixel_norms, rows)
        }
        // SAFETY: the CPU has AVX-512 F and VL, AVX2 and FMA (`Level::Avx512`).
        return unsafe { fused512(q, norms, dim, blocks, pixel_norms, rows) };
    }
    #[cfg(target_arch = "x86_64")]
    if level() == Level::Avx2 && std::arch::is_x86_feature_detected!("fma") {
        #[target_feature(enable = "avx2,fma")]
        fn fused(
            q: &[f32],
            norms: &[f32; QUERY_GROUP],
            dim: usize,
            blocks: &[f32],
            pixel_norms: &[f32],
            rows: &mut [f32],
        ) {
            products_body::<Fused, 2>(q, norms, dim, blocks, pixel_norms, rows)
        }
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        return unsafe { fused(q, norms, dim, blocks, pixel_norms, rows) };
    }
    products_body::<Separate, 2>(q, norms, dim, blocks, pixel_norms, rows)
}

/// The squared distance as [`nearest_cpu`] and the kernel sum it: each channel's squared
/// difference, added in channel order from 0.
#[inline(always)]
fn exact_distance(q: &[f32], v: &[f32]) -> f32 {
    let mut d = 0f32;
    for (a, b) in q.iter().zip(v) {
        d += (a - b) * (a - b);
    }
    d
}

/// |q|^2 summed in channel order.
fn squared_norm(v: &[f32]) -> f32 {
    v.iter().fold(0f32, |s, x| s + x * x)
}

/// Twice a bound on |approximate - exact| for a query of squared norm `qn` against pixels of
/// squared norm at most `vmax`, `dim` channels each: both differ from the true value by at
/// most about (2 dim + 5) u (|q|^2 + |v|^2) and (2 dim + 4) u (|q|^2 + |v|^2), u = 2^-24
/// (a sum of n rounded terms is within (n - 1) u of its own terms' sum, and (q - v)^2 <=
/// 2 (q^2 + v^2)); the bound is taken twice over. None where the norms are not finite or so
/// large that a sum could overflow: the distances are then computed exactly.
fn search_slack(qn: f32, vmax: f32, dim: usize) -> Option<f32> {
    let total = qn as f64 + vmax as f64;
    (total.is_finite() && total < 1e30)
        .then(|| (2.0 * (8 * dim + 32) as f64 * f64::from(f32::EPSILON) * 0.5 * total) as f32)
}

/// [`top_two`] on the CPU: the same peaks, to the bit, as two passes of [`nearest_cpu`] (the
/// nearest, then the nearest outside the box around it), in one pass over the pixels per
/// query. That pass computes approximate distances from dot products; only the pixels whose
/// approximate distance is within twice its error bound of the smallest get their exact one.
pub fn top_two_cpu(queries: &[f32], map: &DescriptorMap, suppression: f32) -> Vec<Vec<(u32, f32)>> {
    use rayon::prelude::*;
    let dim = map.dim;
    let pixels = map.weights.len();
    if dim == 0 {
        return Vec::new();
    }
    // Descriptors in blocks of LANES pixels, channel-major inside a block: a block's sums stay
    // in one register through all channels (padding pixels may not match).
    let padded = pixels.div_ceil(LANES) * LANES;
    // Both in parallel, a block of pixels per task: on one thread they took about a sixth of
    // a search.
    let mut blocks = vec![0f32; dim * padded];
    blocks
        .par_chunks_mut(dim * LANES)
        .zip(map.descriptors.par_chunks(dim * LANES))
        .for_each(|(block, pixels)| {
            for (lane, d) in pixels.chunks_exact(dim).enumerate() {
                for (k, v) in d.iter().enumerate() {
                    block[k * LANES + lane] = *v;
                }
            }
        });
    let mut pixel_norms = vec![f32::INFINITY; padded];
    pixel_norms
        .par_iter_mut()
        .zip(map.descriptors.par_chunks_exact(dim))
        .zip(map.weights.par_iter())
        .with_min_len(1024)
        .for_each(|((n, d), &weight)| {
            if weight > 0.0 {
                *n = squared_norm(d);
            }
        });
    // NaN, too, makes the bound fail: `max` would skip it.
    let vmax = pixel_norms[..pixels]
        .iter()
        .zip(map.weights)
        .filter(|(_, w)| **w > 0.0)
        .fold(0f32, |m, (n, _)| if n.is_nan() || *n > m { *n } else { m });
    let n = queries.len() / dim;
    queries[..n * dim]
        .par_chunks(dim * QUERY_GROUP)
        .flat_map_iter(|group| {
            // A short last group repeats its first query (its rows are dropped).
            let count = group.len() / dim;
            let mut q = group.to_vec();
            while q.len() < dim * QUERY_GROUP {
                q.extend_from_slice(&group[..dim]);
            }
            let norms: [f32; QUERY_GROUP] =
                std::array::from_fn(|g| squared_norm(&q[g * dim..][..dim]));
            // Every value of the rows is written before it is read.
            crate::scratch::with_scratch(QUERY_GROUP * padded, |rows| {
                products_of_group(&q, &norms, dim, &blocks, &pixel_norms, rows);
                (0..count)
                    .map(|g| {
                        let query = &q[g * dim..][..dim];
                        let row = &mut rows[g * padded..][..pixels];
                        let slack = search_slack(norms[g], vmax, dim).unwrap_or_else(|| {
                            // Exact distances (the bound does not hold): slack 0.
                            for (p, d) in row.iter_mut().enumerate() {
                                *d = if map.weights[p] > 0.0 {
                                    exact_distance(query, &map.descriptors[p * dim..][..dim])
                                } else {
                                    f32::INFINITY
                                };
                            }
                            0.0
                        });
                        peaks_of(row, slack, query, map, suppression)
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect()
}

/// The smallest value of `d` (NaN is never smallest; +inf when none is smaller).
#[inline(always)]
fn smallest(d: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; LANES];
    let chunks = d.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            lanes[l] = if c[l] < lanes[l] { c[l] } else { lanes[l] };
        }
    }
    tail.iter()
        .chain(&lanes)
        .fold(f32::INFINITY, |a, &v| if v < a { v } else { a })
}

/// The smallest value of `d` where `keep` is set (as [`smallest`]; +inf when none is kept).
#[inline(always)]
fn smallest_where(d: &[f32], keep: &[bool]) -> f32 {
    let mut lanes = [f32::INFINITY; LANES];
    let chunks = d.chunks_exact(LANES).zip(keep.chunks_exact(LANES));
    let done = d.len() - d.len() % LANES;
    for (c, k) in chunks {
        for l in 0..LANES {
            let v = if k[l] { c[l] } else { f32::INFINITY };
            lanes[l] = if v < lanes[l] { v } else { lanes[l] };
        }
    }
    d[done..]
        .iter()
        .zip(&keep[done..])
        .filter(|(_, k)| **k)
        .map(|(v, _)| v)
        .chain(&lanes)
        .fold(f32::INFINITY, |a, &v| if v < a { v } else { a })
}

crate::simd::simd_dispatch! {
    /// The two peaks of one query (`q`) from its approximate distances to every pixel
    /// (`approx`, +inf where a pixel may not match), each within `slack / 2` of the exact one:
    /// the nearest pixel, then the nearest outside the box of `suppression` pixels around it,
    /// as scans of the exact distances in pixel order with `<` from f32::MAX find them. The
    /// exact nearest is within `slack` of the smallest approximate distance, so only pixels
    /// that close (in the panorama rows whose smallest is that close) get their exact distance.
    /// (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn peaks_of(
        approx: &[f32],
        slack: f32,
        q: &[f32],
        map: &DescriptorMap,
        suppression: f32,
    ) -> Vec<(u32, f32)> {
        let (width, dim) = (map.width, map.dim);
        let w = width as i64;
        let mut row_smallest = Vec::with_capacity(approx.len().div_ceil(width));
        for row in approx.chunks(width) {
            row_smallest.push(smallest(row));
        }
        // The first pixel in order whose exact distance is the smallest, among the pixels of
        // `rows` within `slack` of `floor` that `allowed` lets through.
        let nearest = |floor: f32, allowed: &dyn Fn(usize, usize) -> bool| {
            let limit = floor as f64 + slack as f64;
            let mut best: Option<(f32, usize)> = None;
            for (r, &m) in row_smallest.iter().enumerate() {
                if (m as f64) <= limit {
                    let start = r * width;
                    let row = &approx[start..(start + width).min(approx.len())];
                    for (c, &a) in row.iter().enumerate() {
                        if (a as f64) <= limit && allowed(r, c) {
                            let p = start + c;
                            let e = exact_distance(q, &map.descriptors[p * dim..][..dim]);
                            if e < best.map_or(f32::MAX, |b| b.0) {
                                best = Some((e, p));
                            }
                        }
                    }
                }
            }
            best
        };
        let first_floor = smallest(&row_smallest);
        let Some((bd, bi)) = (first_floor < f32::INFINITY)
            .then(|| nearest(first_floor, &|_, _| true))
            .flatten()
        else {
            return Vec::new();
        };
        let (c0, r0) = (bi as i64 % w, bi as i64 / w);
        let outside =
            |r: usize, c: usize| box_distance((c as i64, r as i64), (c0, r0), w) as f32 > suppression;
        // The smallest approximate distance outside the box: whole rows beyond it, the
        // columns outside it in the rows it reaches. In those rows a pixel is outside exactly
        // when its column is outside in row r0 (the box distance is the larger of the column's
        // and the row's, and the row's is within the box), so one mask of columns serves them.
        let outside_column: Vec<bool> = (0..width).map(|c| outside(r0 as usize, c)).collect();
        let mut second_floor = f32::INFINITY;
        for (r, &m) in row_smallest.iter().enumerate() {
            let m = if ((r as i64 - r0).abs() as f32) > suppression {
                m
            } else {
                let start = r * width;
                smallest_where(&approx[start..(start + width).min(approx.len())], &outside_column)
            };
            second_floor = if m < second_floor { m } else { second_floor };
        }
        let mut peaks = vec![(bi as u32, bd)];
        if second_floor < f32::INFINITY
            && let Some((sd, si)) = nearest(second_floor, &outside)
        {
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
