//! The pairwise consistency matrix of candidate correspondences (`shaders/consistency.wgsl`).

use glam::Vec3;

use crate::error::Result;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

/// A candidate correspondence as the kernel reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Candidate {
    /// The point in A, camera frame.
    pub p1: [f32; 3],
    /// Index of the keypoint it comes from (candidates of one keypoint exclude each other).
    pub source: u32,
    /// Its normal.
    pub n1: [f32; 3],
    /// Pixel it lands on, in a numbering shared by both directions (see `module.rs`).
    pub target_pixel: u32,
    /// The point in B, camera frame.
    pub p2: [f32; 3],
    /// |f(q1) - f(q2)|^2.
    pub feat: f32,
    /// Its normal.
    pub n2: [f32; 3],
    /// Padding to the WGSL struct's 16-byte alignment.
    pub _pad: f32,
}

/// The g's of DESIGN.md §4.3 and the separation gate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sigmas {
    /// g1: descriptor distance, in descriptor units.
    pub feat: f32,
    /// g2: difference of lengths, metres.
    pub dist: f32,
    /// g3: difference of normal angles, radians.
    pub normal: f32,
    /// g4, g5: difference of normal-to-direction angles, radians.
    pub direction: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    _pad: [u32; 3],
    g_feat: f32,
    g_dist: f32,
    g_normal: f32,
    g_direction: f32,
    min_sep: f32,
    _pad1: [f32; 3],
}

/// The candidates' and the parameters' layouts, which `consistency.wgsl` mirrors.
pub(crate) fn layouts() -> Vec<crate::gpu::layout::HostLayout> {
    vec![
        crate::gpu::layout::host_layout!(
            "Candidate",
            Candidate {
                p1,
                source,
                n1,
                target_pixel,
                p2,
                feat,
                n2,
                _pad
            }
        ),
        crate::gpu::layout::host_layout!(
            "Params",
            Params {
                n,
                _pad,
                g_feat,
                g_dist,
                g_normal,
                g_direction,
                min_sep,
                _pad1
            }
        ),
    ]
}

/// The cosine of the angle between two unit vectors, which [`acos_rounded`] makes the angle.
#[inline(always)]
fn cosine(a: Vec3, b: Vec3) -> f32 {
    a.dot(b).clamp(-1.0, 1.0)
}

/// asin(z) / z = sum_k ASIN_SERIES[k] z^(2k), k = 0..ASIN_TERMS: the Taylor series, whose
/// coefficients are (2k)! / (4^k (k!)^2 (2k + 1)). For z^2 <= 1/4 (all [`acos_rounded`] asks)
/// the terms left out add less than 1e-16 of the sum.
/// (Written out for 23 terms in [`asin_series`].)
const ASIN_TERMS: usize = 23;
const ASIN_SERIES: [f64; ASIN_TERMS] = {
    let mut c = [0f64; ASIN_TERMS];
    // b_k = (2k)! / (4^k (k!)^2) = b_(k-1) (2k - 1) / (2k).
    let mut b = 1.0;
    let mut k = 0;
    while k < ASIN_TERMS {
        if k > 0 {
            b = b * (2 * k - 1) as f64 / (2 * k) as f64;
        }
        c[k] = b / (2 * k + 1) as f64;
        k += 1;
    }
    c
};

/// The series of [`ASIN_SERIES`] at `x` = z^2 by Estrin's scheme: pairs of terms, then pairs
/// of pairs with x^2, x^4, x^8, x^16, so that its chain of dependent steps is 5 deep instead of
/// Horner's 22 (a matrix column's six acos per entry were waiting on that chain).
#[inline(always)]
fn asin_series(x: f64) -> f64 {
    const _: () = assert!(ASIN_TERMS == 23, "asin_series is written out for 23 terms");
    let c = &ASIN_SERIES;
    let x2 = x * x;
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    let x16 = x8 * x8;
    let q = |k: usize| c[k] + c[k + 1] * x;
    let (r0, r1, r2) = (q(0) + q(2) * x2, q(4) + q(6) * x2, q(8) + q(10) * x2);
    let (r3, r4, r5) = (q(12) + q(14) * x2, q(16) + q(18) * x2, q(20) + c[22] * x2);
    let (s0, s1, s2) = (r0 + r1 * x4, r2 + r3 * x4, r4 + r5 * x4);
    (s0 + s1 * x8) + s2 * x16
}

/// acos(x) for x in [-1, 1], computed in f64 and rounded once to f32, so the correctly rounded
/// value but for inputs within 1e-16 of a rounding boundary. Branch-free (the two ranges are
/// selected, not branched to), so that a loop of it vectorises: acos(a) = pi/2 - asin(a) for
/// |a| <= 1/2 and 2 asin(sqrt((1 - a) / 2)) above (where 1 - a is exact), acos(-a) = pi -
/// acos(a). glibc's acosf is vectorised by nothing and is not correctly rounded.
#[inline(always)]
fn acos_rounded(x: f32) -> f32 {
    let x = x as f64;
    let a = x.abs();
    let big = a > 0.5;
    let z2 = if big { 0.5 * (1.0 - a) } else { a * a };
    let z = if big { z2.sqrt() } else { a };
    let asin = z * asin_series(z2);
    let r = if big {
        2.0 * asin
    } else {
        std::f64::consts::FRAC_PI_2 - asin
    };
    (if x < 0.0 { std::f64::consts::PI - r } else { r }) as f32
}

/// exp(-x / 2) is exactly 0 in f32 once x / 2 passes 103.97 (where expf underflows); with a
/// margin, a sum of squares past this gives an entry of exactly 0. The terms are non-negative,
/// so once a partial sum passes it the whole sum gives that 0 too (and a NaN in a later term
/// gives no NaN entry, as when the later terms were skipped).
const UNDERFLOW_SUM: f32 = 220.0;

/// A symmetric `n x n` matrix from its columns' upper parts (`column(j)` is entries 0..=j of
/// column j): those in parallel, then the whole matrix from them, a band of columns at a time
/// so that the mirrored half is read in runs.
fn filled_symmetric(n: usize, column: impl Fn(usize) -> Vec<f32> + Sync) -> Vec<f32> {
    use rayon::prelude::*;
    let upper: Vec<Vec<f32>> = (0..n).into_par_iter().map(&column).collect();
    const BAND: usize = 32;
    let mut m = vec![0f32; n * n];
    m.par_chunks_mut((BAND * n).max(1))
        .enumerate()
        .for_each(|(band, out)| {
            let j0 = band * BAND;
            let width = out.len() / n;
            for (dj, col) in out.chunks_exact_mut(n).enumerate() {
                col[..=j0 + dj].copy_from_slice(&upper[j0 + dj]);
            }
            // Row i below the diagonal of column j is entry (j, i), in column i's upper part.
            for (i, source) in upper.iter().enumerate().skip(j0 + 1) {
                for dj in 0..width.min(i - j0) {
                    out[dj * n + i] = source[j0 + dj];
                }
            }
        });
    m
}

/// The candidates one field per array, so that a column's entries are computed 8 rows at a
/// time.
struct Columns {
    p1: [Vec<f32>; 3],
    n1: [Vec<f32>; 3],
    p2: [Vec<f32>; 3],
    n2: [Vec<f32>; 3],
    feat: Vec<f32>,
    source: Vec<u32>,
    target: Vec<u32>,
}

impl Columns {
    fn of(c: &[Candidate]) -> Columns {
        let axes = |f: &dyn Fn(&Candidate) -> [f32; 3]| {
            [0, 1, 2].map(|k| c.iter().map(|x| f(x)[k]).collect::<Vec<f32>>())
        };
        Columns {
            p1: axes(&|x| x.p1),
            n1: axes(&|x| x.n1),
            p2: axes(&|x| x.p2),
            n2: axes(&|x| x.n2),
            feat: c.iter().map(|x| x.feat).collect(),
            source: c.iter().map(|x| x.source).collect(),
            target: c.iter().map(|x| x.target_pixel).collect(),
        }
    }
}

/// The first `j` values of each axis.
#[inline(always)]
fn rows(v: &[Vec<f32>; 3], j: usize) -> [&[f32]; 3] {
    [&v[0][..j], &v[1][..j], &v[2][..j]]
}

/// Live entries of a column whose angle terms [`column_sums`] computes together.
const LIVE_BLOCK: usize = 64;

crate::simd::simd_dispatch! {
    /// -2 ln of the entries (i, j), i < j, of column j, into `out[..j]`: the kernel's sum of
    /// squares, with +inf where the entry is 0 (a gate, or a partial sum past
    /// [`UNDERFLOW_SUM`]). W is symmetric in exact arithmetic but not in f32 (acos(-x) is not
    /// exactly pi - acos(x), and the two direction terms swap places), so the CPU and the
    /// kernel both take each pair in the order i < j: the matrix is then symmetric to the bit,
    /// and the CPU computes one half of it.
    ///
    /// Two passes, each a loop that vectorises: the gates and the first two terms, which need
    /// no angle, for every row; then the six angles only for the rows those left open (about
    /// three in five with the shipped matcher), gathered [`LIVE_BLOCK`] at a time. Each entry
    /// is the same sum of the same terms either way.
    /// (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn column_sums(c: &Columns, j: usize, g: &Sigmas, min_sep: f32, out: &mut [f32]) {
        let at = |v: &[Vec<f32>; 3], i: usize| Vec3::new(v[0][i], v[1][i], v[2][i]);
        let (bp1, bn1, bp2, bn2) = (at(&c.p1, j), at(&c.n1, j), at(&c.p2, j), at(&c.n2, j));
        let (bf, bs, bt) = (c.feat[j], c.source[j], c.target[j]);
        let gf2 = g.feat * g.feat;
        // Every array cut to the rows 0..j, so that the loops index them without checks.
        let (p1, n1, p2, n2) = (
            rows(&c.p1, j),
            rows(&c.n1, j),
            rows(&c.p2, j),
            rows(&c.n2, j),
        );
        let (feat, source, target) = (&c.feat[..j], &c.source[..j], &c.target[..j]);
        let out = &mut out[..j];
        for i in 0..j {
            let ap1 = Vec3::new(p1[0][i], p1[1][i], p1[2][i]);
            let ap2 = Vec3::new(p2[0][i], p2[1][i], p2[2][i]);
            let (l1, l2) = ((bp1 - ap1).length(), (bp2 - ap2).length());
            let open = source[i] != bs && target[i] != bt && l1.min(l2) >= min_sep;
            let d1 = (feat[i] + bf) / gf2;
            let d2 = (l1 - l2) / g.dist;
            let s2 = d1 + d2 * d2;
            // A NaN sum stays open, as it would through every term.
            let stopped = s2 >= UNDERFLOW_SUM;
            out[i] = if open && !stopped { s2 } else { f32::INFINITY };
        }
        let mut live = [0usize; LIVE_BLOCK];
        let mut i = 0;
        while i < j {
            let mut count = 0;
            while i < j && count < LIVE_BLOCK {
                live[count] = i;
                count += (out[i] != f32::INFINITY) as usize;
                i += 1;
            }
            let live = &live[..count];
            let gather = |v: [&[f32]; 3]| -> [[f32; LIVE_BLOCK]; 3] {
                std::array::from_fn(|k| {
                    let mut g = [0f32; LIVE_BLOCK];
                    for (g, &i) in g.iter_mut().zip(live) {
                        *g = v[k][i];
                    }
                    g
                })
            };
            let (gp1, gn1, gp2, gn2) = (gather(p1), gather(n1), gather(p2), gather(n2));
            // The six angles' cosines, then the angles a whole array at a time (a loop the
            // compiler vectorises across entries; inside one entry's terms it packs only the
            // series' independent products, a few times slower), then the sums.
            let mut cosines = [[0f32; LIVE_BLOCK]; 6];
            for k in 0..count {
                let v = |a: &[[f32; LIVE_BLOCK]; 3]| Vec3::new(a[0][k], a[1][k], a[2][k]);
                let (ap1, an1, ap2, an2) = (v(&gp1), v(&gn1), v(&gp2), v(&gn2));
                let (e1, e2) = (bp1 - ap1, bp2 - ap2);
                let (l1, l2) = (e1.length(), e2.length());
                let (u1, u2) = (e1 / l1, e2 / l2);
                for (c, (a, b)) in cosines.iter_mut().zip([
                    (an1, bn1),
                    (an2, bn2),
                    (an1, u1),
                    (an2, u2),
                    (bn1, u1),
                    (bn2, u2),
                ]) {
                    c[k] = cosine(a, b);
                }
            }
            for c in &mut cosines {
                for v in c.iter_mut() {
                    *v = acos_rounded(*v);
                }
            }
            let [a3, b3, a4, b4, a5, b5] = &cosines;
            let mut sums = [0f32; LIVE_BLOCK];
            for (k, (s, &i)) in sums.iter_mut().zip(live).enumerate() {
                let d3 = (a3[k] - b3[k]) / g.normal;
                let s3 = out[i] + d3 * d3;
                let d4 = (a4[k] - b4[k]) / g.direction;
                let s4 = s3 + d4 * d4;
                let d5 = (a5[k] - b5[k]) / g.direction;
                let stopped = s3 >= UNDERFLOW_SUM || s4 >= UNDERFLOW_SUM;
                *s = if stopped { f32::INFINITY } else { s4 + d5 * d5 };
            }
            for (s, &i) in sums.iter().zip(live) {
                out[i] = *s;
            }
        }
    }
}

/// Entries 0..=j of column j: the sums of [`column_sums`], then exp per entry (exp(-inf) = 0
/// is skipped), and the diagonal's unary term.
fn column(c: &Columns, j: usize, g: &Sigmas, min_sep: f32) -> Vec<f32> {
    let mut out = vec![0f32; j + 1];
    column_sums(c, j, g, min_sep, &mut out);
    for v in &mut out[..j] {
        *v = if *v == f32::INFINITY {
            0.0
        } else {
            (-0.5 * *v).exp()
        };
    }
    out[j] = (-c.feat[j] / (g.feat * g.feat)).exp();
    out
}

/// CPU twin: the `n x n` matrix, symmetric, so row-major and column-major alike (the CPU power
/// iteration reads it column-major).
pub fn consistency_cpu(c: &[Candidate], g: &Sigmas, min_sep: f32) -> Vec<f32> {
    let columns = Columns::of(c);
    filled_symmetric(c.len(), |j| column(&columns, j, g, min_sep))
}

/// The matrix as the CPU power iteration reads it (entry (i, j) at `j * n + i`): the same as
/// [`consistency_cpu`], since W is symmetric.
pub fn consistency_cpu_columns(c: &[Candidate], g: &Sigmas, min_sep: f32) -> Vec<f32> {
    consistency_cpu(c, g, min_sep)
}

/// The matrix on the GPU, left there for the power iteration.
pub fn consistency_gpu_into(
    gpu: &Gpu,
    c: &GpuBuffer<Candidate>,
    g: &Sigmas,
    min_sep: f32,
    w: &GpuBuffer<f32>,
) -> Result<()> {
    let n = c.len() as u32;
    let p = Uniform::new(
        gpu,
        &Params {
            n,
            _pad: [0; 3],
            g_feat: g.feat,
            g_dist: g.dist,
            g_normal: g.normal,
            g_direction: g.direction,
            min_sep,
            _pad1: [0.0; 3],
        },
    )?;
    gpu.run(&[Dispatch {
        kernel: crate::gpu::shaders::kernel::CONSISTENCY,
        buffers: &[&c.buffer, &w.buffer, &p.buffer],
        workgroups: [n.div_ceil(16), n.div_ceil(16), 1],
    }])
}

/// The consistency matrix's parameters: one set of g's per recurrent step (the last repeats
/// for later steps) and the separation gate.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsistencyTerms {
    /// The g's of each recurrent step (the last repeats for later steps).
    pub steps: Vec<Sigmas>,
    /// Pairs of candidates whose points are closer than this (metres) do not constrain each other.
    pub min_separation: f32,
}

impl Default for ConsistencyTerms {
    /// The reference's values for SUNCG (DESIGN.md §4.6; its sigma_feat was in units of the
    /// descriptor / 100 and divided by 5, hence the factor 20 here).
    #[allow(clippy::approx_constant)] // 0.318 is the reference's fitted value, not 1/pi
    fn default() -> Self {
        let step = |a1: f32, a2: f32, d: f32, f: f32| Sigmas {
            feat: f * 20.0,
            dist: d,
            normal: a1,
            direction: a2,
        };
        ConsistencyTerms {
            steps: vec![
                step(1.297, 0.318, 0.0355, 0.00872),
                step(0.266, 0.273, 0.0402, 0.00908),
                step(0.241, 0.219, 0.0416, 0.00957),
            ],
            min_separation: 0.12,
        }
    }
}

impl ConsistencyTerms {
    /// The g's of recurrent step `step`; `None` when there are none at all.
    pub fn at(&self, step: usize) -> Option<Sigmas> {
        self.steps
            .get(step.min(self.steps.len().saturating_sub(1)))
            .copied()
    }

    pub(super) fn check(&self) -> std::result::Result<(), String> {
        if self.steps.is_empty() {
            return Err("`consistency.steps` is empty; give at least one set of g's".into());
        }
        if self.steps.len() > crate::limits::MAX_STEPS {
            return Err(format!(
                "`consistency.steps` has {} sets of g's; at most {} (one per recurrent step)",
                self.steps.len(),
                crate::limits::MAX_STEPS
            ));
        }
        for (k, g) in self.steps.iter().enumerate() {
            for (name, v) in [
                ("feat", g.feat),
                ("dist", g.dist),
                ("normal", g.normal),
                ("direction", g.direction),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(format!(
                        "`consistency.steps[{k}].{name}` is {v}; it must be finite and > 0"
                    ));
                }
            }
        }
        super::check_scale("consistency.min_separation", self.min_separation as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn angle(a: Vec3, b: Vec3) -> f32 {
        acos_rounded(cosine(a, b))
    }

    /// The entry as DESIGN.md §4.3 writes it, every term computed.
    fn direct(a: &Candidate, b: &Candidate, g: &Sigmas) -> f32 {
        let (e1, e2) = (
            Vec3::from(b.p1) - Vec3::from(a.p1),
            Vec3::from(b.p2) - Vec3::from(a.p2),
        );
        let (l1, l2) = (e1.length(), e2.length());
        let (u1, u2) = (e1 / l1, e2 / l2);
        let (an1, an2, bn1, bn2) = (
            Vec3::from(a.n1),
            Vec3::from(a.n2),
            Vec3::from(b.n1),
            Vec3::from(b.n2),
        );
        let d1 = (a.feat + b.feat) / (g.feat * g.feat);
        let d2 = (l1 - l2) / g.dist;
        let d3 = (angle(an1, bn1) - angle(an2, bn2)) / g.normal;
        let d4 = (angle(an1, u1) - angle(an2, u2)) / g.direction;
        let d5 = (angle(bn1, u1) - angle(bn2, u2)) / g.direction;
        (-0.5 * (d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5)).exp()
    }

    /// Every f32 in [-1, 1] in steps of a few hundred floats, and the ends: equal to the f64
    /// acos rounded once, but for a handful that sit next to a rounding boundary (an ulp off).
    #[test]
    fn acos_is_the_rounded_f64_one() {
        let (mut n, mut off) = (0usize, 0usize);
        for bits in (0..1f32.to_bits()).step_by(257) {
            for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
                let (got, want) = (acos_rounded(x), (x as f64).acos() as f32);
                assert!(
                    got.to_bits().abs_diff(want.to_bits()) <= 1,
                    "acos({x:e}) = {got:e}, want {want:e}"
                );
                n += 1;
                off += (got != want) as usize;
            }
        }
        assert!(off * 1_000_000 < n, "{off} of {n} values differ by an ulp");
        for (x, want) in [
            (1.0f32, 0.0f32),
            (-1.0, std::f32::consts::PI),
            (0.0, std::f32::consts::FRAC_PI_2),
            (0.5, std::f32::consts::FRAC_PI_3),
        ] {
            assert_eq!(acos_rounded(x).to_bits(), want.to_bits(), "acos({x})");
        }
        assert!(acos_rounded(f32::NAN).is_nan());
    }

    /// Every entry, to the bit, as the formula written out gives it: the early stops (a partial
    /// sum past the underflow) and the gates select the 0 the whole sum gives.
    #[test]
    fn stopped_sums_change_no_entry() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        // Tight g's like the shipped ones: most entries underflow, at every stage.
        let g = Sigmas {
            feat: 0.2,
            dist: 0.05,
            normal: 0.5,
            direction: 0.3,
        };
        let n = 120;
        // A's points are B's moved a little, so that some pairs agree and most do not.
        let c: Vec<Candidate> = (0..n)
            .map(|i| {
                let p1 = [
                    rng.range(-2.0, 2.0) as f32,
                    rng.range(-2.0, 2.0) as f32,
                    rng.range(0.5, 4.0) as f32,
                ];
                let jitter = if i % 3 == 0 { 0.02 } else { 1.0 };
                let p2 = p1.map(|v| v + (rng.normal() * jitter) as f32);
                let n1 = rng.unit_vector().to_array();
                Candidate {
                    p1,
                    source: i as u32,
                    n1,
                    target_pixel: i as u32,
                    p2,
                    feat: rng.range(0.0, 0.05) as f32,
                    n2: if i % 3 == 0 {
                        n1
                    } else {
                        rng.unit_vector().to_array()
                    },
                    _pad: 0.0,
                }
            })
            .collect();
        // The same entries at every instruction set the CPU has (`crate::simd`).
        let w = crate::simd::at_every_level(|| consistency_cpu(&c, &g, 0.12));
        let (mut zero, mut positive) = (0, 0);
        for i in 0..n {
            for j in 0..n {
                let got = w[i * n + j];
                if i == j {
                    continue;
                }
                let (e1, e2) = (
                    Vec3::from(c[j].p1) - Vec3::from(c[i].p1),
                    Vec3::from(c[j].p2) - Vec3::from(c[i].p2),
                );
                if e1.length().min(e2.length()) < 0.12 {
                    assert_eq!(got, 0.0);
                    continue;
                }
                // Both halves take the pair in index order.
                let want = direct(&c[i.min(j)], &c[i.max(j)], &g);
                assert_eq!(got.to_bits(), want.to_bits(), "({i}, {j}), seed {seed}");
                if want == 0.0 {
                    zero += 1;
                } else {
                    positive += 1;
                }
            }
        }
        // Both paths ran: entries that underflow and entries that do not.
        assert!(
            zero > n * n / 4 && positive > n,
            "{zero} zero, {positive} positive"
        );
    }
}
