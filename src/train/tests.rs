//! Training's own checks.

use super::*;

/// Every form of the descriptor loss against the same loss written out in plain Rust, on
/// fresh random descriptors.
#[test]
fn the_descriptor_term_is_each_hinge_and_the_softmax_written_out() {
    let (dim, n, k) = (5, 7, 3);
    let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
    eprintln!("RELPOSE_TEST_SEED={seed}");
    let mut draw =
        |len: usize| -> Vec<f32> { (0..len).map(|_| (rng.f64() * 2.0 - 1.0) as f32).collect() };
    let (a, b, neg) = (draw(dim * n), draw(dim * n), draw(dim * n * k));
    let t =
        |v: &[f32], cols: usize| Tensor::from_vec(v.to_vec(), (dim, cols), &Device::Cpu).unwrap();
    let d2 = |x: &[f32], i: usize, y: &[f32], j: usize, cols_y: usize| -> f64 {
        (0..dim)
            .map(|c| (x[c * n + i] - y[c * cols_y + j]) as f64)
            .map(|d| d * d)
            .sum()
    };
    let mut opts = TrainOptions::new(NetConfig::small());
    opts.descriptor_margin = 0.8;
    opts.descriptor_temperature = 0.3;
    for hinge in [Hinge::Squared, Hinge::Distance, Hinge::Softmax] {
        opts.descriptor_hinge = hinge;
        let got = descriptor_term(&t(&a, n), &t(&b, n), &t(&neg, n * k), &opts)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        let mut want = 0.0;
        for p in 0..n {
            let pos = d2(&a, p, &b, p, n);
            let negs: Vec<f64> = (0..k).map(|j| d2(&a, p, &neg, p * k + j, n * k)).collect();
            want += match hinge {
                Hinge::Softmax => {
                    let t = opts.descriptor_temperature;
                    let sum: f64 = std::iter::once(pos)
                        .chain(negs.iter().copied())
                        .map(|d| (-d / t).exp())
                        .sum();
                    pos / t + sum.ln()
                }
                _ => {
                    let hardest = negs.iter().copied().fold(f64::INFINITY, f64::min);
                    let d = if hinge == Hinge::Distance {
                        (hardest + 1e-6).sqrt()
                    } else {
                        hardest
                    };
                    pos + (opts.descriptor_margin - d).max(0.0)
                }
            } / n as f64;
        }
        assert!(
            (got - want).abs() < 1e-4 * want.abs().max(1.0),
            "{hinge:?}: {got} against {want}"
        );
    }
}

/// Two views of one row of `n` surface points 0.2 m apart, B's shifted by `shift` pixels.
fn views(n: usize, shift: usize) -> (View, View) {
    let view = |offset: usize| View {
        size: 1,
        color: vec![[0; 3]; n],
        depth: vec![1.0; n],
        normal: vec![[0.0, 0.0, -1.0]; n],
        surface: (0..n)
            .map(|i| [((i + offset) % n) as f32 * 0.2, 0.0, 0.0])
            .collect(),
        instance: vec![1; n],
        semantic: vec![1; n],
    };
    (view(0), view(shift))
}

#[test]
fn observed_to_completed_draws_take_observed_pixels_with_completed_partners() {
    let n = 400;
    let (a, b) = views(n, 7);
    let mut rng = Rng::new(3);
    let mask_a: Vec<u8> = (0..n).map(|_| (rng.f64() < 0.3) as u8).collect();
    let mask_b: Vec<u8> = (0..n).map(|_| (rng.f64() < 0.5) as u8).collect();
    let cross = |i: u32, j: u32| mask_a[i as usize] == 1 && mask_b[j as usize] == 0;
    // The partner is the same surface point: pixel i of A is pixel i - 7 of B.
    let partner = |i: u32| ((i as usize + n - 7) % n) as u32;
    // Draws with observed-to-completed positives at `share`.
    let draw =
        |count: usize, hard: usize, mask_b: &[u8], share: f64, negatives: bool, rng: &mut Rng| {
            let cross = Cross {
                observed_a: &mask_a,
                observed_b: mask_b,
                share,
                observed_negatives: negatives,
            };
            correspondences(&a, &b, count, hard, Some(cross), rng)
        };
    let (ia, ib, neg) = draw(300, 2, &mask_b, 1.0, false, &mut rng);
    assert_eq!((ia.len(), ib.len(), neg.len()), (300, 300, 600));
    assert!(
        ia.iter()
            .zip(&ib)
            .all(|(&i, &j)| j == partner(i) && cross(i, j))
    );
    // Random negatives fall on B's observed half about half the time; with
    // observed_negatives always (but for the few draws that found no observed-to-completed
    // pair in CROSS_TRIES and fell back to an ordinary one), and still far from the partner.
    let observed_share = |neg: &[u32]| {
        neg.iter().filter(|&&j| mask_b[j as usize] == 1).count() as f64 / neg.len() as f64
    };
    assert!(
        (0.35..0.65).contains(&observed_share(&neg)),
        "{}",
        observed_share(&neg)
    );
    let (ia, ib, neg) = draw(300, 2, &mask_b, 1.0, true, &mut rng);
    assert!(observed_share(&neg) > 0.95, "{}", observed_share(&neg));
    let fell_back = ia.iter().zip(&ib).filter(|(i, j)| !cross(**i, **j)).count();
    assert!(fell_back < 15, "{fell_back}");
    let far = |j: u32, p: u32| (b.surface[j as usize][0] - b.surface[p as usize][0]).abs() >= 0.3;
    assert!(
        neg.chunks(2)
            .zip(&ib)
            .all(|(ks, &p)| ks.iter().all(|&j| far(j, p)))
    );
    // About half of the draws at share 0.5; ordinary draws are cross about 0.3 x 0.5.
    let (ia, ib, _) = draw(2000, 0, &mask_b, 0.5, false, &mut rng);
    let share = ia.iter().zip(&ib).filter(|(i, j)| cross(**i, **j)).count() as f64 / 2000.0;
    assert!((0.5..0.7).contains(&share), "cross share {share}");
    let (ia, ib, _) = correspondences(&a, &b, 2000, 0, None, &mut rng);
    let share = ia.iter().zip(&ib).filter(|(i, j)| cross(**i, **j)).count() as f64 / 2000.0;
    assert!(
        (0.08..0.25).contains(&share),
        "ordinary cross share {share}"
    );
    // Where B observed everything, the draws fall back to ordinary ones.
    let all = vec![1u8; n];
    let (ia, ib, _) = draw(100, 0, &all, 1.0, true, &mut rng);
    assert_eq!(ia.len(), 100);
    assert!(ia.iter().zip(&ib).all(|(&i, &j)| j == partner(i)));
    assert!(ia.iter().any(|&i| mask_a[i as usize] == 0));
}
