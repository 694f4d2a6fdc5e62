//! The CPU ops' own checks: bits of the runs, gemm's split.

use super::conv::*;
use super::norm::*;
use super::*;
use crate::gemm::gemm_raw;

/// The stride-2 col2im gives the runs' bits, onto non-zero big values too: transposed
/// convolutions' windows (k 4 p 1, k 2 p 0, k 3 p 1, k 4 p 2) and a convolution's (k 4 s 2
/// p 1), narrow widths where the wrap-around cuts every run, several planes.
#[test]
fn stride_2_col2im_is_the_runs_to_the_bit() {
    let mut rng = crate::rng::Rng::new(5);
    let mut windows = Vec::new();
    for (h, w) in [(1, 1), (2, 3), (5, 2), (4, 8), (7, 13)] {
        for (k, p) in [(4, 1), (2, 0), (3, 1), (4, 2)] {
            let t = ConvTranspose {
                stride: 2,
                padding: p,
            };
            windows.extend(t.window((h, w), k));
        }
    }
    for (h, w) in [(4, 8), (6, 16), (8, 2)] {
        let c = Conv {
            stride: 2,
            padding: 1,
        };
        windows.push(c.window((h, w), 4).unwrap());
    }
    let mut checked = 0;
    for win in windows {
        if win.big.1 != 2 * win.small.1 {
            continue;
        }
        let planes = 3;
        let cols = rng.vec_f32(planes * win.k * win.k * win.small_len(), -1.0, 1.0);
        let start = rng.vec_f32(planes * win.big_len(), -1.0, 1.0);
        let (mut fast, mut runs) = (start.clone(), start);
        win.scatter_add_stride2(&cols, &mut fast);
        win.scatter_add_runs(&cols, &mut runs);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast), bits(&runs), "{win:?}");
        checked += 1;
    }
    assert!(checked >= 15, "{checked} windows checked");
}

/// The product in one sgemm call and in blocks gives the same bits, and the value of a
/// plain triple loop: both sides split (rows and columns), both operand layouts, the thin
/// swapped case, accumulating.
#[test]
fn gemm_in_blocks_gives_one_call_s_bits() {
    let mut rng = crate::rng::Rng::new(11);
    for (m, k, n, at, bt, acc) in [
        (300, 70, 90, false, false, false),
        (40, 50, 700, true, false, true),
        (8, 36, 5000, false, true, false),
        (90, 64, 400, true, true, true),
    ] {
        let a = rng.vec_f32(m * k, -1.0, 1.0);
        let b = rng.vec_f32(k * n, -1.0, 1.0);
        let c0 = rng.vec_f32(m * n, -1.0, 1.0);
        let run = |threads: usize| {
            let mut c = c0.clone();
            // SAFETY: c is initialised and holds m x n values.
            unsafe {
                gemm_raw(
                    (m, k, n),
                    &a,
                    at,
                    &b,
                    bt,
                    (c.as_mut_ptr(), c.len()),
                    acc,
                    threads,
                )
            };
            c
        };
        let one = run(1);
        for threads in [2, 3] {
            let split = run(threads);
            assert!(
                one.iter()
                    .zip(&split)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{m}x{k}x{n}: {threads} blocks differ from one call"
            );
        }
        let at_ = |i: usize, l: usize| if at { a[l * m + i] } else { a[i * k + l] };
        let bt_ = |l: usize, j: usize| if bt { b[j * k + l] } else { b[l * n + j] };
        for i in (0..m).step_by(7) {
            for j in (0..n).step_by(13) {
                let want: f64 = (0..k)
                    .map(|l| at_(i, l) as f64 * bt_(l, j) as f64)
                    .sum::<f64>()
                    + if acc { c0[i * n + j] as f64 } else { 0.0 };
                let got = one[i * n + j] as f64;
                assert!(
                    (got - want).abs() < 1e-4,
                    "{m}x{k}x{n} ({i}, {j}): {got} against {want}"
                );
            }
        }
    }
}

/// The dispatched loops give the same bits at every instruction set the CPU has
/// (`crate::simd`), on lengths that are and are not multiples of the lanes, with values of
/// both signs and large ones.
#[test]
fn dispatched_loops_are_the_same_at_every_level() {
    let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
    for n in [1usize, 7, 8, 17, 37, 1000] {
        let x: Vec<f32> = (0..n)
            .map(|_| rng.range(-4.0, 4.0) as f32 * if rng.below(8) == 0 { 1e3 } else { 1.0 })
            .collect();
        let gy = rng.vec_f32(n, -1.0, 1.0);
        let (affine, slope) = ((1.3f32, -0.2f32), 0.2f32);
        let got = crate::simd::at_every_level(|| {
            let m = moments(&x, 1e-5);
            let mut y = vec![f32::NAN; n];
            normalize_leaky(&mut y, &x, affine, m, slope);
            let mut gx = vec![f32::NAN; n];
            let lanes = channel_grad(&mut gx, &x, &gy, affine, m, slope);
            let mut t = vec![f32::NAN; n];
            tanh_all(&mut t, &x);
            let (mut b, mut c) = (x.clone(), x.clone());
            add_bias_tanh(&mut b, 0.3, true);
            add_bias_tanh(&mut c, 0.3, false);
            (m, y, gx, lanes, t, b, c)
        });
        // And the values they stand for (the reference for the rest is elsewhere).
        let (m, _, _, _, t, _, c) = got;
        let mean = x.iter().map(|v| *v as f64).sum::<f64>() / n as f64;
        assert!(
            (m.0 as f64 - mean).abs() <= 1e-4 * (1.0 + mean.abs()),
            "seed {seed}"
        );
        for ((t, c), x) in t.iter().zip(&c).zip(&x) {
            assert_eq!(t.to_bits(), tanh_f32(*x).to_bits(), "seed {seed}");
            assert_eq!(c.to_bits(), (x + 0.3).to_bits(), "seed {seed}");
        }
    }
}

/// The f64 tanh (glibc's, within an ulp of f64) rounded to f32: the reference.
fn reference(x: f32) -> f32 {
    (x as f64).tanh() as f32
}

fn ulps(a: f32, b: f32) -> u32 {
    let key = |v: f32| {
        let b = v.to_bits() as i32;
        if b < 0 { i32::MIN - b } else { b }
    };
    key(a).abs_diff(key(b))
}

/// Every f32 from 2^-30 to 12 in steps of a few hundred floats (and their negatives), and
/// the cases at the ends: all within an ulp of the rounded f64 tanh, nearly all equal.
#[test]
fn tanh_is_within_an_ulp_of_the_f64_one_nearly_always_equal() {
    let (lo, hi) = (2f32.powi(-30).to_bits(), 12f32.to_bits());
    let (mut n, mut off) = (0usize, 0usize);
    for bits in (lo..hi).step_by(301) {
        for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
            let (got, want) = (tanh_f32(x), reference(x));
            assert!(ulps(got, want) <= 1, "tanh({x:e}) = {got:e}, want {want:e}");
            n += 1;
            off += (got != want) as usize;
        }
    }
    assert!(off * 100_000 < n, "{off} of {n} values differ by an ulp");
    for (x, want) in [
        (0.0f32, 0.0f32),
        (1e-40, 1e-40),
        (30.0, 1.0),
        (-1e30, -1.0),
        (f32::INFINITY, 1.0),
        (f32::NEG_INFINITY, -1.0),
    ] {
        assert_eq!(tanh_f32(x).to_bits(), want.to_bits(), "tanh({x:e})");
    }
    assert_eq!(tanh_f32(-0.0).to_bits(), (-0.0f32).to_bits());
    assert!(tanh_f32(f32::NAN).is_nan());
}
