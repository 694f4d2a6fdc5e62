//! Geometric hypotheses: what classical registration does with two overlapping frames, as
//! one more source of hypotheses beside the recurrent steps' matches. Each frame's
//! full-resolution cloud is voxel-downsampled, given normals and FPFH features
//! ([`crate::geom::fpfh`]); features are matched both ways (mutual nearest neighbours); a
//! RANSAC over those correspondences, with the edge-length and distance checks of Open3D's
//! feature-matching registration, finds the rigid motions most of them agree with. With
//! overlap this is the answer the peers get right; without it the hypotheses are scored, refined
//! and chosen among like every other, and lose.

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geom::fpfh::{FPFH_DIM, Fpfh, estimate_normals, fpfh, voxel_down};
use crate::geom::nearest::NearestTree;
use crate::geom::{HornInput, Pose, fit_rigid, rotation_error_deg};
use crate::rng::Rng;

/// The geometric source's settings; the defaults are those of Open3D's global registration
/// tutorial (and the reference implementation's baseline), which the peers' rows run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometricParams {
    /// Voxel side of the downsampling, metres.
    pub voxel: f64,
    /// Neighbourhood of a normal: radius (metres) and most neighbours.
    pub normal_radius: f64,
    /// Most neighbours of a normal.
    pub normal_neighbours: usize,
    /// Neighbourhood of a feature: radius (metres).
    pub feature_radius: f64,
    /// Most neighbours of a feature.
    pub feature_neighbours: usize,
    /// A correspondence agrees with a motion when it moves A's point within this of B's, metres.
    pub distance: f64,
    /// Edge-length check: the sample's three distances in A and in B agree to this ratio.
    pub edge_ratio: f64,
    /// RANSAC draws at most this many samples.
    pub max_iterations: usize,
    /// ... and stops earlier once a better motion is this unlikely to exist.
    pub confidence: f64,
    /// Distinct motions returned (more than 10° apart), best first.
    pub modes: usize,
    /// Seeds the draws (the answer is the same on any number of threads).
    pub seed: u64,
}

impl Default for GeometricParams {
    fn default() -> Self {
        GeometricParams {
            voxel: 0.05,
            normal_radius: 0.1,
            normal_neighbours: 30,
            feature_radius: 0.25,
            feature_neighbours: 100,
            distance: 0.075,
            edge_ratio: 0.9,
            max_iterations: 100_000,
            confidence: 0.999,
            modes: 2,
            seed: 0,
        }
    }
}

impl GeometricParams {
    /// The problem with these settings, if any.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("voxel", self.voxel),
            ("normal_radius", self.normal_radius),
            ("feature_radius", self.feature_radius),
            ("distance", self.distance),
        ];
        if let Some((name, v)) = positive
            .iter()
            .find(|(_, v)| !(v.is_finite() && *v > 0.0 && *v <= 10.0))
        {
            return Err(Error::BadInput(format!(
                "geometric hypotheses: {name} {v} must be above 0 and at most 10 m"
            )));
        }
        if !(self.edge_ratio > 0.0 && self.edge_ratio < 1.0) {
            return Err(Error::BadInput(format!(
                "geometric hypotheses: edge_ratio {} must be between 0 and 1",
                self.edge_ratio
            )));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(Error::BadInput(format!(
                "geometric hypotheses: confidence {} must be between 0 and 1",
                self.confidence
            )));
        }
        let counts = [
            ("normal_neighbours", self.normal_neighbours, 3, 1000),
            ("feature_neighbours", self.feature_neighbours, 3, 1000),
            ("max_iterations", self.max_iterations, 1, 10_000_000),
            ("modes", self.modes, 1, 16),
        ];
        if let Some((name, v, lo, hi)) = counts.iter().find(|(_, v, lo, hi)| v < lo || v > hi) {
            return Err(Error::BadInput(format!(
                "geometric hypotheses: {name} {v} must be {lo} to {hi}"
            )));
        }
        Ok(())
    }
}

/// A cloud as the matching sees it: voxel centres that have a normal, with their features.
pub struct Described {
    /// Voxel centres, metres.
    pub points: Vec<Vector3<f64>>,
    /// One feature per point.
    pub features: Vec<Fpfh>,
}

/// Downsamples `points`, estimates normals and describes every point that has one.
pub fn describe(points: &[Vector3<f64>], p: &GeometricParams) -> Described {
    let down = voxel_down(points, p.voxel);
    let tree = NearestTree::new(&down);
    let normals = estimate_normals(&down, &tree, p.normal_radius, p.normal_neighbours);
    let (points, normals): (Vec<_>, Vec<_>) = down
        .iter()
        .zip(&normals)
        .filter_map(|(x, n)| n.map(|n| (*x, n)))
        .unzip();
    let tree = NearestTree::new(&points);
    let features = fpfh(
        &points,
        &normals,
        &tree,
        p.feature_radius,
        p.feature_neighbours,
    );
    Described { points, features }
}

/// Rows of A's features compared at once (a block's distances to all of B's stay small).
const BLOCK: usize = 256;

/// Each feature's nearest in the other set (squared Euclidean; the first of equals): A's in B
/// and B's in A. Distances come from one product of the two sets (`|a|² + |b|² - 2 a·b`).
pub fn nearest_features(a: &[Fpfh], b: &[Fpfh]) -> (Vec<u32>, Vec<u32>) {
    if a.is_empty() || b.is_empty() {
        return (vec![0; a.len()], vec![0; b.len()]);
    }
    let flat = |f: &[Fpfh]| -> Vec<f32> { f.iter().flatten().copied().collect() };
    let norms =
        |f: &[Fpfh]| -> Vec<f32> { f.iter().map(|x| x.iter().map(|v| v * v).sum()).collect() };
    let (fa, fb) = (flat(a), flat(b));
    let (na, nb) = (norms(a), norms(b));
    let mut a_to_b = vec![0u32; a.len()];
    // B's least distance so far and the first A feature at it, one array each (so that the
    // block's loop updates them a register of B's features at a time).
    let (mut b_least, mut b_best) = (vec![f32::INFINITY; b.len()], vec![0u32; b.len()]);
    let mut dots = vec![0f32; BLOCK * b.len()];
    for (block, rows) in fa.chunks(BLOCK * FPFH_DIM).enumerate() {
        let m = rows.len() / FPFH_DIM;
        let dots = &mut dots[..m * b.len()];
        crate::gemm::gemm((m, FPFH_DIM, b.len()), rows, false, &fb, true, dots, false);
        let first = block * BLOCK;
        a_to_b[first..first + m]
            .par_iter_mut()
            .zip(dots.par_chunks(b.len()))
            .for_each(|(best, row)| *best = nearest_in_row(row, &nb));
        let dots = &*dots;
        b_least
            .par_chunks_mut(BLOCK)
            .zip(b_best.par_chunks_mut(BLOCK))
            .enumerate()
            .for_each(|(c, (least, best))| {
                let rows = na[first..first + m].iter().zip(dots.chunks_exact(b.len()));
                for (i, (na, row)) in rows.enumerate() {
                    nearer_in_row(
                        *na,
                        &row[c * BLOCK..][..least.len()],
                        (first + i) as u32,
                        least,
                        best,
                    );
                }
            });
    }
    (a_to_b, b_best)
}

/// Lanes of [`nearest_in_row`]'s running minimums: two AVX-512 registers.
const LANES: usize = 32;

/// The squared distance from a feature to a candidate, less the feature's own squared norm
/// (the same for every candidate, so the ranking is that of the distances): the candidate's
/// squared norm `norm` less twice their product `dot`.
#[inline(always)]
fn ranked_distance(norm: f32, dot: f32) -> f32 {
    norm - 2.0 * dot
}

/// One step of a search for the first least distance: `k` at `d2` takes the place of the
/// least so far only where it is strictly less, so among equals the first seen stays.
/// Branch-free, so that a loop of them over lanes or over B's features vectorises.
#[inline(always)]
fn keep_first_least(least: &mut f32, at: &mut u32, d2: f32, k: u32) {
    let lt = d2 < *least;
    *least = if lt { d2 } else { *least };
    *at = if lt { k } else { *at };
}

crate::simd::simd_dispatch! {
    /// The first k of least `|b_k|² - 2 a·b_k` over one row of A's products with B's features
    /// (the first of equals): lane l of [`LANES`] keeps the first least of the ks l, l + LANES,
    /// ..., then the least of the lanes' wins, of equals the lowest k. (Compiled for AVX-512
    /// and AVX2 too: `crate::simd`.)
    fn nearest_in_row(row: &[f32], nb: &[f32]) -> u32 {
        let mut least = [f32::INFINITY; LANES];
        let mut at = [0u32; LANES];
        let whole = row.len() / LANES * LANES;
        let chunks = row[..whole].chunks_exact(LANES).zip(nb[..whole].chunks_exact(LANES));
        for (c, (r, n)) in chunks.enumerate() {
            for l in 0..LANES {
                let d2 = ranked_distance(n[l], r[l]);
                keep_first_least(&mut least[l], &mut at[l], d2, (c * LANES + l) as u32);
            }
        }
        // The rest, one to a lane: each lane's ks still come in order.
        for (l, k) in (whole..row.len()).enumerate() {
            let d2 = ranked_distance(nb[k], row[k]);
            keep_first_least(&mut least[l], &mut at[l], d2, k as u32);
        }
        let mut best = (f32::INFINITY, 0u32);
        for (d2, k) in least.into_iter().zip(at) {
            if d2 < best.0 || (d2 == best.0 && k < best.1) {
                best = (d2, k);
            }
        }
        best.1
    }
}

crate::simd::simd_dispatch! {
    /// One A feature (its squared norm `na`, index `i`, products `row` with a run of B's
    /// features) against that run's least distances so far and the A features at them: where
    /// `na - 2 a·b` is less, `i` takes its place. (Compiled for AVX-512 and AVX2 too.)
    fn nearer_in_row(na: f32, row: &[f32], i: u32, least: &mut [f32], best: &mut [u32]) {
        for ((d, l), b) in row.iter().zip(least.iter_mut()).zip(best.iter_mut()) {
            keep_first_least(l, b, ranked_distance(na, *d), i);
        }
    }
}

/// Correspondences (A's point, B's point) of features that are each other's nearest; where
/// fewer than 10 are, every A feature's nearest in B (as Open3D falls back).
pub fn correspondences(a: &Described, b: &Described) -> Vec<(u32, u32)> {
    let (ab, ba) = nearest_features(&a.features, &b.features);
    let mutual: Vec<(u32, u32)> = ab
        .iter()
        .enumerate()
        .filter(|(i, j)| ba[**j as usize] as usize == *i)
        .map(|(i, j)| (i as u32, *j))
        .collect();
    if mutual.len() >= 10 || b.features.is_empty() {
        mutual
    } else {
        ab.iter().enumerate().map(|(i, j)| (i as u32, *j)).collect()
    }
}

/// A motion found by the RANSAC.
#[derive(Clone, Debug)]
pub struct GeometricMatch {
    /// Maps A's points into B's frame.
    pub pose: Pose,
    /// Correspondences it moves within the distance.
    pub inliers: usize,
    /// Correspondences there were.
    pub correspondences: usize,
}

/// One candidate motion of the search with its support.
#[derive(Clone, Copy)]
struct Model {
    pose: Pose,
    inliers: usize,
    /// Sum of the inliers' squared distances (the tie-break: lower is better).
    error: f64,
}

impl Model {
    fn better_than(&self, other: &Model) -> bool {
        self.inliers > other.inliers || (self.inliers == other.inliers && self.error < other.error)
    }
}

/// Distinct motions (rotations more than this apart, degrees) kept during the search.
const DISTINCT_DEG: f64 = 10.0;
/// Models kept per search chunk and over the search.
const KEPT: usize = 8;
/// Samples per chunk; a round runs [`CHUNKS`] chunks side by side.
const CHUNK: usize = 512;
const CHUNKS: usize = 4;

/// Inserts `m` into `kept` (best first): it replaces a kept model within [`DISTINCT_DEG`] if
/// better, else takes its place by rank; at most [`KEPT`] stay.
fn keep(kept: &mut Vec<Model>, m: Model) {
    if let Some(k) = kept
        .iter()
        .position(|x| rotation_error_deg(&x.pose, &m.pose) <= DISTINCT_DEG)
    {
        if !m.better_than(&kept[k]) {
            return;
        }
        kept.remove(k);
    }
    let at = kept
        .iter()
        .position(|x| m.better_than(x))
        .unwrap_or(kept.len());
    kept.insert(at, m);
    kept.truncate(KEPT);
}

/// The correspondences `motion` moves within `d2` (squared metres): count and squared error.
fn support(src: &[Vector3<f64>], dst: &[Vector3<f64>], pose: &Pose, d2: f64) -> (usize, f64) {
    let mut count = 0;
    let mut error = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let e = (pose.apply_point(s) - d).norm_squared();
        if e < d2 {
            count += 1;
            error += e;
        }
    }
    (count, error)
}

/// The rigid motion of these correspondences' points (equal weights), if determined.
fn fit(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Pose> {
    let weights = vec![1.0; src.len()];
    fit_rigid(&HornInput {
        p1: src,
        p2: dst,
        n1: &[],
        n2: &[],
        weights: &weights,
        mu: 0.0,
    })
    .ok()
}

/// `CHUNK` samples of the search from its own generator: the models they found.
fn search_chunk(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    p: &GeometricParams,
    chunk: u64,
) -> Vec<Model> {
    let mut rng = Rng::new(p.seed ^ chunk.wrapping_mul(0xA076_1D64_78BD_642F));
    let n = src.len();
    let d2 = p.distance * p.distance;
    let mut kept = Vec::new();
    for _ in 0..CHUNK {
        let i = rng.below(n);
        let mut j = rng.below(n);
        while j == i {
            j = rng.below(n);
        }
        let mut k = rng.below(n);
        while k == i || k == j {
            k = rng.below(n);
        }
        let sample = [i, j, k];
        // Rigid motions keep lengths: the sample's three edges must agree in A and in B.
        let edges_agree = [(0, 1), (0, 2), (1, 2)].iter().all(|&(x, y)| {
            let la = (src[sample[x]] - src[sample[y]]).norm();
            let lb = (dst[sample[x]] - dst[sample[y]]).norm();
            la >= p.edge_ratio * lb && lb >= p.edge_ratio * la
        });
        if !edges_agree {
            continue;
        }
        let (s3, d3) = (sample.map(|x| src[x]), sample.map(|x| dst[x]));
        let Some(pose) = fit(&s3, &d3) else { continue };
        if s3
            .iter()
            .zip(&d3)
            .any(|(s, d)| (pose.apply_point(s) - d).norm_squared() >= d2)
        {
            continue;
        }
        let (inliers, error) = support(src, dst, &pose, d2);
        keep(
            &mut kept,
            Model {
                pose,
                inliers,
                error,
            },
        );
    }
    kept
}

/// Samples needed to draw one of only inliers with probability `confidence`, at this share of
/// inliers (3 correspondences a sample).
fn needed_samples(inlier_share: f64, confidence: f64) -> f64 {
    let all_in = inlier_share.powi(3);
    if all_in >= 1.0 {
        return 1.0;
    }
    if all_in <= 0.0 {
        return f64::INFINITY;
    }
    (1.0 - confidence).ln() / (1.0 - all_in).ln()
}

/// The RANSAC over correspondences `corr` of `a`'s points with `b`'s: the distinct motions that
/// most correspondences agree with, each refitted to its inliers, best first (at most
/// `p.modes`; none with fewer than 3 correspondences).
pub fn ransac(
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
    corr: &[(u32, u32)],
    p: &GeometricParams,
) -> Vec<GeometricMatch> {
    if corr.len() < 3 {
        return Vec::new();
    }
    let src: Vec<Vector3<f64>> = corr.iter().map(|c| a[c.0 as usize]).collect();
    let dst: Vec<Vector3<f64>> = corr.iter().map(|c| b[c.1 as usize]).collect();
    let d2 = p.distance * p.distance;
    let mut kept: Vec<Model> = Vec::new();
    let mut drawn = 0usize;
    let mut round = 0u64;
    while drawn < p.max_iterations {
        let found: Vec<Vec<Model>> = (0..CHUNKS as u64)
            .into_par_iter()
            .map(|c| search_chunk(&src, &dst, p, round * CHUNKS as u64 + c))
            .collect();
        for m in found.into_iter().flatten() {
            keep(&mut kept, m);
        }
        drawn += CHUNKS * CHUNK;
        round += 1;
        let share = kept
            .first()
            .map_or(0.0, |m| m.inliers as f64 / src.len() as f64);
        if drawn as f64 >= needed_samples(share, p.confidence) {
            break;
        }
    }
    // Each motion refitted to its inliers, twice (the second fit's inliers are the first's
    // refit's), kept only if that does not lose support.
    let mut refined: Vec<Model> = kept
        .into_iter()
        .map(|mut m| {
            for _ in 0..2 {
                let (s, d): (Vec<_>, Vec<_>) = src
                    .iter()
                    .zip(&dst)
                    .filter(|(s, d)| (m.pose.apply_point(s) - *d).norm_squared() < d2)
                    .map(|(s, d)| (*s, *d))
                    .unzip();
                let Some(pose) = fit(&s, &d) else { break };
                let (inliers, error) = support(&src, &dst, &pose, d2);
                let refit = Model {
                    pose,
                    inliers,
                    error,
                };
                if !refit.better_than(&m) {
                    break;
                }
                m = refit;
            }
            m
        })
        .collect();
    refined.sort_by(|x, y| y.inliers.cmp(&x.inliers).then(x.error.total_cmp(&y.error)));
    let mut out: Vec<GeometricMatch> = Vec::new();
    for m in refined {
        if out.len() == p.modes {
            break;
        }
        if out
            .iter()
            .all(|o| rotation_error_deg(&o.pose, &m.pose) > DISTINCT_DEG)
        {
            out.push(GeometricMatch {
                pose: m.pose,
                inliers: m.inliers,
                correspondences: corr.len(),
            });
        }
    }
    out
}

/// The geometric hypotheses for two clouds (each in its camera frame): the distinct motions
/// of A's points onto B's that [`ransac`] finds between their described voxels.
pub fn estimate(
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
    p: &GeometricParams,
) -> Result<Vec<GeometricMatch>> {
    p.validate()?;
    let (da, db) = rayon::join(|| describe(a, p), || describe(b, p));
    let corr = correspondences(&da, &db);
    Ok(ransac(&da.points, &db.points, &corr, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::fpfh::tests::{bumpy_surface, random_motion};

    fn random_features(rng: &mut Rng, n: usize) -> Vec<Fpfh> {
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.range(0.0, 50.0) as f32))
            .collect()
    }

    #[test]
    fn feature_neighbours_equal_a_scan_of_every_pair() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        for (na, nb) in [(1, 1), (7, 300), (600, 257), (300, 5)] {
            let (a, b) = (random_features(&mut rng, na), random_features(&mut rng, nb));
            let (ab, ba) = nearest_features(&a, &b);
            let d2 =
                |x: &Fpfh, y: &Fpfh| -> f32 { x.iter().zip(y).map(|(u, v)| (u - v).powi(2)).sum() };
            for (from, to, found) in [(&a, &b, &ab), (&b, &a, &ba)] {
                assert_eq!(found.len(), from.len());
                for (x, k) in from.iter().zip(found.iter()) {
                    let best = to.iter().map(|y| d2(x, y)).fold(f32::INFINITY, f32::min);
                    // The product's rounding may pick a near-tie: its distance must be the least.
                    let got = d2(x, &to[*k as usize]);
                    assert!(
                        got <= best * (1.0 + 1e-4) + 1e-2,
                        "seed {seed}: {got} > {best}"
                    );
                }
            }
        }
        let (ab, ba) = nearest_features(&[], &random_features(&mut rng, 3));
        assert!(ab.is_empty() && ba == vec![0; 3]);
    }

    /// The lane-wise searches find what a scan in order finds (the first of equals), at every
    /// instruction set, on rows with many ties and of lengths around the lanes'.
    #[test]
    fn least_distances_are_the_first_of_equals() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        for len in [1, 5, LANES - 1, LANES, LANES + 1, 3 * LANES + 7, 300] {
            // Coarse values, so that equal distances are common.
            let coarse = |rng: &mut Rng| (rng.range(0.0, 6.0) as f32).floor();
            let row: Vec<f32> = (0..len).map(|_| coarse(&mut rng)).collect();
            let nb: Vec<f32> = (0..len).map(|_| coarse(&mut rng)).collect();
            let d2 = |k: usize| nb[k] - 2.0 * row[k];
            let want = (0..len).fold(0, |b, k| if d2(k) < d2(b) { k } else { b });
            let got = crate::simd::at_every_level(|| nearest_in_row(&row, &nb));
            assert_eq!(got as usize, want, "seed {seed}: length {len}");
            // A's features one at a time against B's: each B keeps the first A at its least.
            let na: Vec<f32> = (0..4).map(|_| coarse(&mut rng)).collect();
            let rows: Vec<Vec<f32>> = na
                .iter()
                .map(|_| (0..len).map(|_| coarse(&mut rng)).collect())
                .collect();
            let got = crate::simd::at_every_level(|| {
                let (mut least, mut best) = (vec![f32::INFINITY; len], vec![0u32; len]);
                for (i, (a, r)) in na.iter().zip(&rows).enumerate() {
                    nearer_in_row(*a, r, i as u32, &mut least, &mut best);
                }
                best
            });
            for (k, g) in got.iter().enumerate() {
                let d2 = |i: usize| na[i] - 2.0 * rows[i][k];
                let want = (0..na.len()).fold(0, |b, i| if d2(i) < d2(b) { i } else { b });
                assert_eq!(
                    *g as usize, want,
                    "seed {seed}: length {len}, B feature {k}"
                );
            }
        }
    }

    #[test]
    fn ransac_finds_the_motion_among_outliers() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let truth = random_motion(&mut rng, (0.1, 3.0), 1.0);
        let n = 400;
        let a: Vec<Vector3<f64>> = (0..n)
            .map(|_| {
                Vector3::new(
                    rng.range(-2.0, 2.0),
                    rng.range(-1.5, 1.5),
                    rng.range(1.0, 5.0),
                )
            })
            .collect();
        // A quarter agree with the motion (with 1 cm of noise), the rest point anywhere.
        let b: Vec<Vector3<f64>> = a
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if i % 4 == 0 {
                    truth.apply_point(p)
                        + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.01
                } else {
                    Vector3::new(
                        rng.range(-3.0, 3.0),
                        rng.range(-3.0, 3.0),
                        rng.range(0.0, 6.0),
                    )
                }
            })
            .collect();
        let corr: Vec<(u32, u32)> = (0..n as u32).map(|i| (i, i)).collect();
        let p = GeometricParams {
            seed,
            ..Default::default()
        };
        let found = ransac(&a, &b, &corr, &p);
        let best = found.first().expect("a motion");
        assert!(
            rotation_error_deg(&best.pose, &truth) < 1.0,
            "seed {seed}: {}° off",
            rotation_error_deg(&best.pose, &truth)
        );
        assert!((best.pose.t - truth.t).norm() < 0.03, "seed {seed}");
        assert!(
            best.inliers >= n / 4 - 5 && best.inliers < n / 4 + 20,
            "seed {seed}: {}",
            best.inliers
        );
        assert!(found.len() <= p.modes);
        // The same answer again (seeded draws, any number of threads).
        let again = ransac(&a, &b, &corr, &p);
        assert_eq!(again[0].pose, best.pose);
        assert!(ransac(&a[..2], &b[..2], &corr[..2], &p).is_empty());
    }

    #[test]
    fn two_views_of_a_bumpy_surface_are_registered() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let surface = bumpy_surface(&mut rng, 0.01);
        // A sees the left two thirds, B the right two thirds from a camera moved by `truth`.
        let truth = random_motion(&mut rng, (0.1, 0.6), 0.3);
        let a: Vec<Vector3<f64>> = surface.iter().filter(|p| p.x < 0.33).copied().collect();
        let b: Vec<Vector3<f64>> = surface
            .iter()
            .filter(|p| p.x > -0.33)
            .map(|p| truth.apply_point(p))
            .collect();
        let p = GeometricParams {
            seed,
            ..Default::default()
        };
        let found = estimate(&a, &b, &p).unwrap();
        // Within the ICP's reach (RANSAC's answer is as good as its 7.5 cm inlier distance).
        let err = rotation_error_deg(&found[0].pose, &truth);
        assert!(
            err < 5.0,
            "seed {seed}: {err}° off, {} inliers",
            found[0].inliers
        );
        let centroid = a.iter().sum::<Vector3<f64>>() / a.len() as f64;
        let off = crate::geom::translation_error(&found[0].pose, &truth, &centroid);
        assert!(off < 0.1, "seed {seed}: {off} m off at A's centroid");
    }

    #[test]
    fn settings_are_checked() {
        assert!(GeometricParams::default().validate().is_ok());
        for bad in [
            GeometricParams {
                voxel: 0.0,
                ..Default::default()
            },
            GeometricParams {
                distance: f64::NAN,
                ..Default::default()
            },
            GeometricParams {
                edge_ratio: 1.0,
                ..Default::default()
            },
            GeometricParams {
                confidence: 1.0,
                ..Default::default()
            },
            GeometricParams {
                modes: 0,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
