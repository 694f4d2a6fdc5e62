//! The relative pose module: every kernel against its CPU twin on fresh random inputs (outputs
//! poisoned first), the power iteration against a dense eigensolver, and property tests of the
//! matching ablations under outliers.

mod common;

use common::{POISON, assert_close, gpu, rng};
use nalgebra::Vector3;
use relpose::gpu::GpuBuffer;
use relpose::pose::consistency::{consistency_cpu, consistency_cpu_columns, consistency_gpu_into};
use relpose::pose::keypoints::{
    LEVELS, blur_cpu, blur_gpu_into, dog_extrema_cpu, dog_extrema_gpu_into, dog_keypoints,
    scale_space_cpu,
};
use relpose::pose::matching::{DescriptorMap, Exclusion, NONE, nearest_cpu, nearest_gpu_into};
use relpose::pose::spectral::{
    PowerIteration, SpectralGpu, matvec_columns, matvec_cpu, normalize_cpu,
    power_iteration_columns, power_iteration_cpu, sub_matrix, transposed,
};
use relpose::pose::{Candidate, MatchMode, Matcher, Sigmas, solve};
use relpose::rng::Rng;
use relpose::{Compute, Pose};

#[test]
fn blur_matches_twin() {
    let mut rng = rng("blur");
    for (w, h, sigma) in [(17, 9, 0.8f32), (64, 64, 1.6), (33, 40, 4.0)] {
        let img = rng.vec_f32(w * h, 0.0, 1.0);
        let src = GpuBuffer::from_slice(gpu(), &img).unwrap();
        for direction in [0, 1] {
            let out = GpuBuffer::filled(gpu(), w * h, POISON).unwrap();
            blur_gpu_into(gpu(), &src, &out, w, h, sigma, direction).unwrap();
            assert_close(
                "blur",
                &out.read(gpu()).unwrap(),
                &blur_cpu(&img, w, h, sigma, direction),
                1e-5,
                1e-5,
            );
        }
    }
}

#[test]
fn dog_extrema_match_twin_and_find_blobs() {
    let mut rng = rng("dog");
    let (w, h) = (48, 40);
    // Random blobs on noise: extrema exist, and the twin must agree on each.
    let mut img = rng.vec_f32(w * h, 0.0, 0.05);
    for _ in 0..12 {
        let (cx, cy, r) = (
            rng.range(4.0, w as f64 - 4.0),
            rng.range(4.0, h as f64 - 4.0),
            rng.range(1.5, 4.0),
        );
        let sign = if rng.f64() < 0.5 { 1.0 } else { -1.0 };
        for (i, v) in img.iter_mut().enumerate() {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            *v += (sign * 0.6 * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * r * r)).exp())
                as f32;
        }
    }
    let blurred = scale_space_cpu(&img, w, h);
    let buf = GpuBuffer::from_slice(gpu(), &blurred).unwrap();
    let out = GpuBuffer::filled(gpu(), (LEVELS - 1) * w * h, POISON).unwrap();
    dog_extrema_gpu_into(gpu(), &buf, w, h, 0.02 / 3.0, &out).unwrap();
    let got = out.read(gpu()).unwrap();
    let want = dog_extrema_cpu(&blurred, w, h, LEVELS, 0.02 / 3.0, 10.0);
    assert_close("dog", &got, &want, 1e-6, 1e-4);
    assert!(
        want.iter().filter(|v| **v > 0.0).count() >= 4,
        "blobs give extrema"
    );
    let gpu_keys = dog_keypoints(Compute::Gpu(gpu()), &img, w, h, 0.02, 50).unwrap();
    let cpu_keys = dog_keypoints(Compute::Cpu, &img, w, h, 0.02, 50).unwrap();
    assert_eq!(gpu_keys, cpu_keys);
    // A flat image has none.
    assert!(
        dog_keypoints(Compute::Cpu, &vec![0.5; w * h], w, h, 0.02, 50)
            .unwrap()
            .is_empty()
    );
}

#[test]
fn descriptor_matching_matches_twin_with_exclusions() {
    let mut rng = rng("match");
    let (width, rows, dim, queries) = (64, 16, 5, 37);
    let pixels = width * rows;
    let descriptors = rng.vec_f32(pixels * dim, -1.0, 1.0);
    let weights: Vec<f32> = (0..pixels)
        .map(|_| if rng.f64() < 0.2 { 0.0 } else { 1.0 })
        .collect();
    let q = rng.vec_f32(queries * dim, -1.0, 1.0);
    let exclude: Vec<Exclusion> = (0..queries)
        .map(|i| {
            if i % 3 == 0 {
                NONE
            } else {
                [
                    rng.below(width) as f32,
                    rng.below(rows) as f32,
                    rng.below(6) as f32,
                    0.0,
                ]
            }
        })
        .collect();
    let map = DescriptorMap {
        descriptors: &descriptors,
        weights: &weights,
        dim,
        width,
    };
    let idx = GpuBuffer::filled(gpu(), queries, 0xdead_beefu32).unwrap();
    let dist = GpuBuffer::filled(gpu(), queries, POISON).unwrap();
    nearest_gpu_into(gpu(), &q, &map, &exclude, &idx, &dist).unwrap();
    let want = nearest_cpu(&q, &map, &exclude);
    let (gi, gd) = (idx.read(gpu()).unwrap(), dist.read(gpu()).unwrap());
    for k in 0..queries {
        assert_eq!(gi[k], want[k].0, "query {k}");
        assert!((gd[k] - want[k].1).abs() <= 1e-5 * want[k].1.max(1.0));
        let p = want[k].0 as usize;
        assert!(weights[p] > 0.0);
    }
}

/// The CPU path's one-pass top two is the same answer as the kernel's two passes (nearest,
/// then nearest outside the suppression box), on the GPU and on the twin.
#[test]
fn one_pass_top_two_equals_two_passes_of_the_kernel() {
    let mut rng = rng("top_two");
    // Pixels not a whole number of the CPU path's 8-pixel blocks, queries not of its groups of 4.
    let (width, rows, dim, queries) = (46, 13, 7, 29);
    let pixels = width * rows;
    let mut descriptors = rng.vec_f32(pixels * dim, -1.0, 1.0);
    // Copies of a few pixels' descriptors, so that distances tie and the earlier pixel must win.
    for p in 0..pixels {
        if rng.f64() < 0.3 {
            let from = rng.below(20);
            let copy = descriptors[from * dim..][..dim].to_vec();
            descriptors[p * dim..][..dim].copy_from_slice(&copy);
        }
    }
    // Some queries see only a few allowed pixels, so that a second peak can be missing.
    let sparse = rng.f64() < 0.5;
    let weights: Vec<f32> = (0..pixels)
        .map(|_| {
            let p = if sparse { 0.995 } else { 0.2 };
            if rng.f64() < p { 0.0 } else { 1.0 }
        })
        .collect();
    // Half the queries are those pixels' descriptors: distances of exactly 0, tied.
    let mut q = rng.vec_f32(queries * dim, -1.0, 1.0);
    for k in 0..queries / 2 {
        let from = rng.below(20);
        q[k * dim..][..dim].copy_from_slice(&descriptors[from * dim..][..dim]);
    }
    let map = DescriptorMap {
        descriptors: &descriptors,
        weights: &weights,
        dim,
        width,
    };
    let suppression = rng.below(8) as f32 + 1.0;
    let one = relpose::pose::matching::top_two_cpu(&q, &map, suppression);
    let two = relpose::pose::matching::top_two(Compute::Gpu(gpu()), &q, &map, suppression).unwrap();
    // The nearest, then the nearest outside the box around it, to the bit.
    let want = two_passes(&q, &map, suppression);
    for k in 0..queries {
        let g: Vec<u32> = two[k].iter().map(|p| p.0).collect();
        let c: Vec<u32> = one[k].iter().map(|p| p.0).collect();
        assert_eq!(c, g, "query {k}");
        assert_eq!(one[k], want[k], "query {k}");
    }
}

/// The peaks of two passes of [`nearest_cpu`]: the nearest allowed pixel, then the nearest
/// outside the suppression box around it (missing peaks left out).
fn two_passes(q: &[f32], map: &DescriptorMap, suppression: f32) -> Vec<Vec<(u32, f32)>> {
    let dim = map.dim;
    let first = nearest_cpu(q, map, &vec![NONE; q.len() / dim]);
    q.chunks_exact(dim)
        .zip(first)
        .map(|(q, f)| {
            if f.0 == u32::MAX {
                return Vec::new();
            }
            let (c0, r0) = (f.0 as usize % map.width, f.0 as usize / map.width);
            let second = nearest_cpu(q, map, &[[c0 as f32, r0 as f32, suppression, 0.0]])[0];
            if second.0 == u32::MAX {
                vec![f]
            } else {
                vec![f, second]
            }
        })
        .collect()
}

/// The CPU top two ranks pixels by approximate distances and computes the exact ones only near
/// the smallest: its peaks must still be the exact scan's to the bit, where distances differ by
/// an ulp or tie, at every scale, and where descriptors are huge, infinite or NaN.
#[test]
fn cpu_top_two_is_the_exact_scan_on_near_ties_and_odd_values() {
    let mut rng = rng("top_two_exact");
    for case in 0..8 {
        let (width, rows, dim, queries) = (
            8 * (1 + rng.below(12)),
            1 + rng.below(20),
            1 + rng.below(40),
            1 + rng.below(40),
        );
        let pixels = width * rows;
        let scale = [1e-3f32, 1.0, 300.0, 1e17][case % 4];
        let mut descriptors = rng.vec_f32(pixels * dim, -scale, scale);
        // Near copies of a few pixels: the same descriptor with channels moved by an ulp or
        // two, so that exact distances differ in their last bits or tie.
        for p in 0..pixels {
            if rng.f64() < 0.5 {
                let from = rng.below(6);
                for k in 0..dim {
                    let mut v = descriptors[from * dim + k];
                    for _ in 0..rng.below(3) {
                        // One ulp away from or towards zero.
                        let b = v.to_bits();
                        if v != 0.0 {
                            v = f32::from_bits(if rng.f64() < 0.5 { b + 1 } else { b - 1 });
                        }
                    }
                    descriptors[p * dim + k] = v;
                }
            }
        }
        let mut weights: Vec<f32> = (0..pixels)
            .map(|_| if rng.f64() < 0.3 { 0.0 } else { 1.0 })
            .collect();
        let mut q = rng.vec_f32(queries * dim, -scale, scale);
        for k in 0..queries {
            if rng.f64() < 0.7 {
                let from = rng.below(6);
                for c in 0..dim {
                    q[k * dim + c] =
                        descriptors[from * dim + c] + rng.range(-1e-6, 1e-6) as f32 * scale;
                }
            }
        }
        if case >= 4 {
            // Non-finite values, where pixels may and may not match.
            for _ in 0..3 {
                let p = rng.below(pixels);
                descriptors[p * dim + rng.below(dim)] =
                    [f32::NAN, f32::INFINITY, -f32::INFINITY][rng.below(3)];
                weights[p] = (rng.f64() < 0.5) as u8 as f32;
            }
            q[rng.below(queries * dim)] = f32::NAN;
        }
        let map = DescriptorMap {
            descriptors: &descriptors,
            weights: &weights,
            dim,
            width,
        };
        let suppression = rng.below(4) as f32 + 1.0;
        // The same peaks at every instruction set the CPU has.
        let got = relpose::simd::at_every_level(|| {
            relpose::pose::matching::top_two_cpu(&q, &map, suppression)
        });
        let want = two_passes(&q, &map, suppression);
        assert_eq!(got.len(), want.len());
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            let bits =
                |v: &Vec<(u32, f32)>| v.iter().map(|p| (p.0, p.1.to_bits())).collect::<Vec<_>>();
            assert_eq!(
                bits(g),
                bits(w),
                "case {case} (scale {scale}, dim {dim}), query {k}"
            );
        }
    }
}

fn random_candidates(rng: &mut Rng, n: usize) -> Vec<Candidate> {
    let v = |rng: &mut Rng| {
        [
            rng.range(-3.0, 3.0) as f32,
            rng.range(-3.0, 3.0) as f32,
            rng.range(0.5, 5.0) as f32,
        ]
    };
    let unit = |rng: &mut Rng| rng.unit_vector().to_array();
    (0..n)
        .map(|i| Candidate {
            p1: v(rng),
            source: (i / 2) as u32,
            n1: unit(rng),
            target_pixel: rng.below(n * 2) as u32,
            p2: v(rng),
            feat: rng.range(0.0, 0.05) as f32,
            n2: unit(rng),
            _pad: 0.0,
        })
        .collect()
}

const G: Sigmas = Sigmas {
    feat: 0.2,
    dist: 0.5,
    normal: 0.8,
    direction: 0.8,
};

#[test]
fn consistency_matrix_matches_twin() {
    let mut rng = rng("consistency");
    for n in [1usize, 15, 70] {
        let c = random_candidates(&mut rng, n);
        let buf = GpuBuffer::from_slice(gpu(), &c).unwrap();
        let w = GpuBuffer::filled(gpu(), n * n, POISON).unwrap();
        consistency_gpu_into(gpu(), &buf, &G, 0.12, &w).unwrap();
        let got = w.read(gpu()).unwrap();
        let want = consistency_cpu(&c, &G, 0.12);
        assert_close("consistency", &got, &want, 2e-5, 1e-3);
        // Both take each pair in index order, so both halves are the same bits (the CPU
        // computes one half and mirrors it; the kernel computes both).
        for m in [&got, &want] {
            assert_transposed_bits(m, m, n, "symmetric");
        }
        assert!(
            n < 15
                || want
                    .iter()
                    .enumerate()
                    .any(|(k, v)| k % (n + 1) != 0 && *v > 0.0)
        );
    }
}

/// Entry (i, j) of the `n x n` matrix `a` is entry (j, i) of `b`, to the bit.
fn assert_transposed_bits(a: &[f32], b: &[f32], n: usize, what: &str) {
    for i in 0..n {
        for j in 0..n {
            assert_eq!(
                a[i * n + j].to_bits(),
                b[j * n + i].to_bits(),
                "{what}: entry ({i}, {j}) of {n}"
            );
        }
    }
}

fn random_symmetric(rng: &mut Rng, n: usize) -> Vec<f32> {
    let mut w = vec![0f32; n * n];
    for i in 0..n {
        for j in i..n {
            let v = if rng.f64() < 0.3 { 0.0 } else { rng.f32() };
            w[i * n + j] = v;
            w[j * n + i] = v;
        }
    }
    w
}

#[test]
fn matvec_and_normalize_match_twins() {
    let mut rng = rng("matvec");
    // Rows that fill no workgroup (8 rows of 32 lanes each) and a ragged last one.
    for n in [5, 300] {
        let w = random_symmetric(&mut rng, n);
        let r = rng.vec_f32(n, 0.0, 20.0);
        let x = rng.vec_f32(n, 0.0, 1.0);
        let wb = GpuBuffer::from_slice(gpu(), &w).unwrap();
        let s = SpectralGpu::new(gpu(), &wb, n).unwrap();
        for delta in [Some(50.0f32), None] {
            s.fill_outputs(POISON).unwrap();
            let got = s.matvec(&r, &x, delta).unwrap();
            assert_close("matvec", &got, &matvec_cpu(&w, &r, &x, delta), 1e-3, 1e-4);
        }
    }
    let n = 300;
    let w = random_symmetric(&mut rng, n);
    let x = rng.vec_f32(n, 0.0, 1.0);
    let wb = GpuBuffer::from_slice(gpu(), &w).unwrap();
    let s = SpectralGpu::new(gpu(), &wb, n).unwrap();
    let y = rng.vec_f32(n, -1.0, 1.0);
    s.fill_outputs(POISON).unwrap();
    let (gx, stats) = s.normalize_once(&y, &x).unwrap();
    let mut cx = x.clone();
    let (norm, change) = normalize_cpu(&y, &mut cx);
    assert_close("normalize", &gx, &cx, 1e-6, 1e-5);
    assert_close("stats", &stats, &[norm, change], 1e-5, 1e-4);
}

/// The CPU power iteration clips W once and runs over its columns; its iterates must be
/// exactly those of the twin's matvec (the clip per entry, row by row) and normalisation.
#[test]
fn cpu_power_iteration_repeats_the_twin_matvec_exactly() {
    let mut rng = rng("power_exact");
    // Sizes that are and are not multiples of the CPU path's chunk of 64 rows and of its four
    // columns per pass; W not symmetric, so a transposition in the column-major path shows, and
    // residuals large enough that the clip max(W_ij (delta - r_i - r_j), 0) zeroes entries.
    // The last size reuses scratch memory that still holds the larger problem before it.
    for n in [1, 3, 63, 64, 65, 130, 64] {
        power_iteration_of_size(&mut rng, n);
    }
}

fn power_iteration_of_size(rng: &mut Rng, n: usize) {
    let w: Vec<f32> = (0..n * n)
        .map(|_| if rng.f64() < 0.3 { 0.0 } else { rng.f32() })
        .collect();
    let r = rng.vec_f32(n, 0.0, 25.0);
    let delta = 30.0;
    let iterations = 1 + rng.below(12);
    let opts = PowerIteration {
        max_iterations: iterations,
        tolerance: 0.0,
        check_every: 1,
    };
    let fast = power_iteration_cpu(&w, &r, delta, &opts);
    let columns = transposed(&w, n);
    // The same iterates at every instruction set the CPU has.
    let from_columns =
        relpose::simd::at_every_level(|| power_iteration_columns(&columns, &r, delta, &opts));
    let mut x = vec![1.0 / (n as f32).sqrt(); n];
    let mut value = 0.0;
    for _ in 0..iterations {
        let y = matvec_cpu(&w, &r, &x, Some(delta));
        value = normalize_cpu(&y, &mut x).0;
    }
    for e in [&fast, &from_columns] {
        assert_eq!(e.iterations, iterations);
        assert_eq!(e.vector, x, "n = {n}");
        assert_eq!(e.value, value);
    }
    // The plain W x that the spectral weights take, from the same column-major matrix.
    let got = relpose::simd::at_every_level(|| matvec_columns(&columns, &x));
    let want = matvec_cpu(&w, &r, &x, None);
    assert_eq!(
        got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}

/// The CPU pipeline's column-major consistency matrix is the row-major twin transposed, to the
/// bit.
#[test]
fn column_major_consistency_is_the_twin_transposed() {
    let mut rng = rng("consistency_columns");
    let n = 1 + rng.below(90);
    let c = random_candidates(&mut rng, n);
    let rows = consistency_cpu(&c, &G, 0.12);
    let columns = consistency_cpu_columns(&c, &G, 0.12);
    assert!(rows.iter().any(|v| *v > 0.0 && *v < 1.0) || n < 10);
    assert_transposed_bits(&rows, &columns, n, "column-major");
}

/// A later mode's problem is a subset of the first one's candidates: its matrix, cut out of
/// the first one's, is the one built for the subset, to the bit.
#[test]
fn a_subset_s_consistency_is_cut_from_the_whole_one() {
    let mut rng = rng("consistency_subset");
    let n = 20 + rng.below(60);
    let c = random_candidates(&mut rng, n);
    let whole = consistency_cpu_columns(&c, &G, 0.12);
    let keep: Vec<usize> = (0..n).filter(|_| rng.f64() < 0.6).collect();
    let sub: Vec<Candidate> = keep.iter().map(|&k| c[k]).collect();
    let want = consistency_cpu_columns(&sub, &G, 0.12);
    let got = sub_matrix(&whole, n, &keep);
    assert!(want.iter().filter(|v| **v > 0.0).count() > keep.len());
    assert_eq!(
        got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        "{} of {n} kept",
        keep.len()
    );
}

#[test]
fn power_iteration_finds_the_leading_eigenvector_on_gpu_and_cpu() {
    let mut rng = rng("power");
    let n = 120;
    let w = random_symmetric(&mut rng, n);
    let r = rng.vec_f32(n, 0.0, 10.0);
    let delta = 50.0;
    let a = nalgebra::DMatrix::<f64>::from_fn(n, n, |i, j| {
        ((w[i * n + j] * (delta - r[i] - r[j])).max(0.0)) as f64
    });
    let eig = a.clone().symmetric_eigen();
    let k = eig.eigenvalues.iamax();
    let lead = eig.eigenvectors.column(k);
    let sign = lead.sum().signum();
    let opts = PowerIteration {
        max_iterations: 500,
        tolerance: 1e-12,
        check_every: 10,
    };
    let wb = GpuBuffer::from_slice(gpu(), &w).unwrap();
    let g = SpectralGpu::new(gpu(), &wb, n)
        .unwrap()
        .power_iteration(&r, delta, &opts)
        .unwrap();
    let c = power_iteration_cpu(&w, &r, delta, &opts);
    for (name, e) in [("gpu", &g), ("cpu", &c)] {
        assert!(e.converged, "{name} did not converge in {}", e.iterations);
        assert!(
            ((e.value as f64) - eig.eigenvalues[k]).abs() < 1e-3 * eig.eigenvalues[k],
            "{name} eigenvalue"
        );
        for i in 0..n {
            assert!(
                (e.vector[i] as f64 - sign * lead[i]).abs() < 1e-3,
                "{name} component {i}"
            );
        }
    }
}

/// Candidates of a known pose: `inliers` true correspondences on random surfaces, the rest
/// outliers (random points), with descriptor distances that do not tell them apart.
fn synthetic_problem(
    rng: &mut Rng,
    truth: &Pose,
    n: usize,
    outlier_ratio: f64,
) -> (Vec<Candidate>, Vec<f64>) {
    problem(rng, truth, n, outlier_ratio, false)
}

/// Outliers are random points, or with `near_miss` the true point moved 0.15-0.4 m (a
/// neighbouring surface point, as a slightly wrong descriptor match gives).
fn problem(
    rng: &mut Rng,
    truth: &Pose,
    n: usize,
    outlier_ratio: f64,
    near_miss: bool,
) -> (Vec<Candidate>, Vec<f64>) {
    let mut cands = Vec::new();
    for i in 0..n {
        let p = Vector3::new(
            rng.range(-3.0, 3.0),
            rng.range(-1.5, 1.5),
            rng.range(0.5, 5.0),
        );
        let nrm = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        let outlier = (i as f64) < outlier_ratio * n as f64;
        let (q, qn) = if outlier && near_miss {
            let off = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize()
                * rng.range(0.15, 0.25);
            (truth.apply_point(&p) + off, truth.apply_normal(&nrm))
        } else if outlier {
            let q = Vector3::new(
                rng.range(-4.0, 4.0),
                rng.range(-1.5, 1.5),
                rng.range(-4.0, 4.0),
            );
            (
                q,
                Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize(),
            )
        } else {
            let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.01;
            (truth.apply_point(&p) + noise, truth.apply_normal(&nrm))
        };
        let f = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        cands.push(Candidate {
            p1: f(p),
            source: i as u32,
            n1: f(nrm),
            target_pixel: i as u32,
            p2: f(q),
            feat: rng.range(0.0, 0.01) as f32,
            n2: f(qn),
            _pad: 0.0,
        });
    }
    let prior = vec![1.0; n];
    (cands, prior)
}

#[test]
fn the_alternation_recovers_poses_where_spectral_or_irls_alone_fail() {
    let mut rng = rng("property");
    let g = Sigmas {
        feat: 0.2,
        dist: 0.05,
        normal: 0.3,
        direction: 0.3,
    };
    let mut successes = std::collections::HashMap::new();
    let trials = 8;
    for ratio in [0.0, 0.3, 0.6, 0.9] {
        for _ in 0..trials {
            let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            let truth = Pose::from_axis_angle(
                axis,
                rng.range(0.2, 3.0),
                Vector3::new(
                    rng.range(-2.0, 2.0),
                    rng.range(-0.5, 0.5),
                    rng.range(-2.0, 2.0),
                ),
            );
            let (cands, prior) = synthetic_problem(&mut rng, &truth, 120, ratio);
            for mode in [
                MatchMode::ClosedForm,
                MatchMode::IrlsOnly,
                MatchMode::SpectralOnly,
                MatchMode::Both,
            ] {
                let mut m = Matcher::default();
                m.fit.mode = mode;
                let ok = solve(Compute::Cpu, &cands, &prior, &m, &g)
                    .map(|s| {
                        relpose::geom::rotation_error_deg(&s.pose, &truth) < 3.0
                            && (s.pose.t - truth.t).norm() < 0.1
                    })
                    .unwrap_or(false);
                *successes
                    .entry((format!("{mode:?}"), (ratio * 10.0) as u32))
                    .or_insert(0) += ok as usize;
            }
        }
    }
    let rate = |mode: &str, r: u32| successes[&(mode.to_string(), r)];
    eprintln!("{successes:?}");
    for r in [0, 3, 6, 9] {
        assert!(
            rate("Both", r) >= trials - 1,
            "alternation at {r}0% outliers: {}/{trials}",
            rate("Both", r)
        );
    }
    assert_eq!(
        rate("ClosedForm", 0),
        trials,
        "no outliers: even the closed form works"
    );
    assert!(
        rate("IrlsOnly", 9) < rate("Both", 9),
        "IRLS alone breaks at 90% outliers"
    );
    assert!(rate("ClosedForm", 6) < rate("Both", 6));
}

#[test]
fn the_alternation_is_more_accurate_than_spectral_only_on_near_misses() {
    let mut rng = rng("property_near");
    let g = Sigmas {
        feat: 0.2,
        dist: 0.05,
        normal: 0.3,
        direction: 0.3,
    };
    let trials = 40;
    for ratio in [0.3, 0.6] {
        let mut err = std::collections::HashMap::new();
        for _ in 0..trials {
            let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            let truth = Pose::from_axis_angle(
                axis,
                rng.range(0.2, 3.0),
                Vector3::new(rng.range(-2.0, 2.0), 0.0, rng.range(-2.0, 2.0)),
            );
            let (cands, prior) = problem(&mut rng, &truth, 120, ratio, true);
            for mode in [
                MatchMode::SpectralOnly,
                MatchMode::IrlsOnly,
                MatchMode::Both,
            ] {
                let mut m = Matcher::default();
                m.fit.mode = mode;
                let s = solve(Compute::Cpu, &cands, &prior, &m, &g).unwrap();
                *err.entry(format!("{mode:?}")).or_insert(0.0) +=
                    relpose::geom::rotation_error_deg(&s.pose, &truth) / trials as f64;
            }
        }
        eprintln!("near misses at {ratio}: mean rotation error {err:?}");
        // Measured over 40 runs (40 trials each, near misses 0.15-0.25 m): the alternation's
        // error is at most 0.69x spectral-only's and 0.67x IRLS-only's at 30% near misses, 0.49x
        // and 0.55x at 60%. With 16 trials and misses up to 0.4 m (easy for the spectral step to
        // reject, leaving it at the noise floor) about 1% of seeds crossed 0.85x.
        assert!(err["Both"] < 0.85 * err["SpectralOnly"], "{ratio}: {err:?}");
        assert!(err["Both"] <= err["IrlsOnly"] * 1.05, "{ratio}: {err:?}");
    }
}

#[test]
fn gpu_and_cpu_solvers_agree() {
    let mut rng = rng("solve_twin");
    let truth = Pose::from_axis_angle(
        Vector3::new(0.2, 1.0, 0.1),
        1.2,
        Vector3::new(0.5, 0.1, -1.0),
    );
    let (cands, prior) = synthetic_problem(&mut rng, &truth, 150, 0.5);
    let g = Sigmas {
        feat: 0.2,
        dist: 0.05,
        normal: 0.3,
        direction: 0.3,
    };
    let m = Matcher::default();
    let a = solve(Compute::Cpu, &cands, &prior, &m, &g).unwrap();
    let b = solve(Compute::Gpu(gpu()), &cands, &prior, &m, &g).unwrap();
    assert!(relpose::geom::rotation_error_deg(&a.pose, &b.pose) < 0.05);
    assert!((a.confidence - b.confidence).abs() < 0.02);
    assert!(a.confidence > 0.3 && a.spectral_score > 0.0);
}

#[test]
fn degenerate_problems_are_errors_or_zero_confidence() {
    let m = Matcher::default();
    let g = G;
    assert!(solve(Compute::Cpu, &[], &[], &m, &g).is_err());
    let mut rng = rng("degenerate");
    let c = random_candidates(&mut rng, 4);
    assert!(
        solve(Compute::Cpu, &c, &[1.0; 3], &m, &g).is_err(),
        "prior length mismatch"
    );
    // All points equal: degenerate, never NaN.
    let same: Vec<Candidate> = (0..6)
        .map(|i| Candidate {
            source: i,
            target_pixel: i,
            ..c[0]
        })
        .collect();
    match solve(Compute::Cpu, &same, &[1.0; 6], &m, &g) {
        Err(relpose::Error::Degenerate(_)) => {}
        Ok(s) => assert!(s.pose.r.iter().all(|v| v.is_finite())),
        Err(e) => panic!("{e}"),
    }
}

/// Candidates' prior weights: affinity where both ends are observed, `unobserved_weight` times
/// it where either was completed, and further down by exp(-e / error_scale_m) where the
/// completion estimates its depth error e; a scale of 0 ignores the estimate.
#[test]
fn completed_candidates_are_weighted_by_the_completions_own_error() {
    use relpose::pose::{CandidateFilter, FeatureMap};
    let mut rng = rng("pose_confidence_prior");
    let s = 8u32;
    let n = (4 * s * s) as usize;
    let dim = 4;
    let descriptor = rng.vec_f32(n * dim, -1.0, 1.0);
    let error = rng.vec_f32(n, 0.0, 1.0);
    let map = |observed: Vec<u8>, depth_error: Option<Vec<f32>>| FeatureMap {
        size: s,
        color: vec![[0.5; 3]; n],
        depth: vec![2.0; n],
        normal: vec![[0.0, 0.0, 1.0]; n],
        descriptor: descriptor.clone(),
        dim,
        observed,
        depth_error,
        sensor_keypoints: Vec::new(),
    };
    let observed: Vec<u8> = (0..n).map(|i| (i % 3 != 0) as u8).collect();
    let a = map(observed.clone(), Some(error.clone()));
    let b = map(observed.clone(), Some(error.clone()));
    let keys: Vec<usize> = (0..n).step_by(5).collect();
    let g = 0.7f32;
    for scale in [0.0, 0.3] {
        let filter = CandidateFilter {
            error_scale_m: scale,
            ..CandidateFilter::default()
        };
        let c = filter
            .candidates(Compute::Cpu, &a, &keys, &b, &keys, g)
            .unwrap();
        assert!(c.len() > keys.len(), "{} candidates", c.len());
        let weight = |i: usize| match (observed[i], scale > 0.0) {
            (1, _) => 1.0,
            (_, false) => 0.5,
            (_, true) => 0.5 * (-(error[i] as f64) / scale).exp(),
        };
        let mut completed = 0;
        for (&(pa, pb, d), prior) in c.pixels.iter().zip(&c.prior) {
            let want = (-d as f64 / (2.0 * (g * g) as f64)).exp() * weight(pa).min(weight(pb));
            assert!(
                (prior - want).abs() <= 1e-5 * want.max(1e-3),
                "{pa} {pb}: {prior} vs {want}"
            );
            completed += (observed[pa] == 0 || observed[pb] == 0) as usize;
        }
        assert!(completed > 0, "no candidate has a completed end");
    }
    // Without an estimate the scale changes nothing.
    let (a0, b0) = (map(observed.clone(), None), map(observed.clone(), None));
    let prior = |scale| {
        CandidateFilter {
            error_scale_m: scale,
            ..CandidateFilter::default()
        }
        .candidates(Compute::Cpu, &a0, &keys, &b0, &keys, g)
        .unwrap()
        .prior
    };
    assert_eq!(prior(0.0), prior(0.3));
}
