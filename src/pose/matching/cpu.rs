//! The CPU twin of the descriptor search: blocked, vectorised products with an exact check, the nearest and the two best per query.

use super::*;

/// How far panorama pixel `at` is from `centre` (both (column, row)) for the suppression box:
/// the larger of the row and the column distance, columns wrapping round the `width`.
#[inline(always)]
pub(super) fn box_distance(at: (i64, i64), centre: (i64, i64), width: i64) -> i64 {
    let dc = (at.0 - centre.0).abs();
    dc.min(width - dc).max((at.1 - centre.1).abs())
}

/// Pixels per block of [`top_two_cpu`]'s layout: one AVX register of f32.
pub(super) const LANES: usize = 8;
/// Queries whose products are summed together, so that each load of a pixel block's channel
/// serves all of them.
pub(super) const QUERY_GROUP: usize = 4;

/// A product added to a sum, as each build of [`products_of_group`] forms it: fused where the
/// CPU has FMA, a product then a sum elsewhere. Either is within [`search_slack`]'s bound.
pub(super) trait MulAdd {
    fn mul_add(a: f32, b: f32, c: f32) -> f32;
}
pub(super) struct Fused;
pub(super) struct Separate;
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
pub(super) fn block_products<M: MulAdd, const BLOCKS: usize>(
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
pub(super) fn write(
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
pub(super) fn products_body<M: MulAdd, const B: usize>(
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
pub(super) fn products_of_group(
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
pub(super) fn exact_distance(q: &[f32], v: &[f32]) -> f32 {
    let mut d = 0f32;
    for (a, b) in q.iter().zip(v) {
        d += (a - b) * (a - b);
    }
    d
}

/// |q|^2 summed in channel order.
pub(super) fn squared_norm(v: &[f32]) -> f32 {
    v.iter().fold(0f32, |s, x| s + x * x)
}

/// Twice a bound on |approximate - exact| for a query of squared norm `qn` against pixels of
/// squared norm at most `vmax`, `dim` channels each: both differ from the true value by at
/// most about (2 dim + 5) u (|q|^2 + |v|^2) and (2 dim + 4) u (|q|^2 + |v|^2), u = 2^-24
/// (a sum of n rounded terms is within (n - 1) u of its own terms' sum, and (q - v)^2 <=
/// 2 (q^2 + v^2)); the bound is taken twice over. None where the norms are not finite or so
/// large that a sum could overflow: the distances are then computed exactly.
pub(super) fn search_slack(qn: f32, vmax: f32, dim: usize) -> Option<f32> {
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
pub(super) fn smallest(d: &[f32]) -> f32 {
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
pub(super) fn smallest_where(d: &[f32], keep: &[bool]) -> f32 {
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
