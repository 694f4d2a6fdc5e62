//! The keypoint detector's own checks.

use super::{LEVELS, blur_cpu, dog_extrema_cpu, scale_space_cpu};

/// A flat grey map (the DoG finds nothing on it) of face size 16: observed where `seen`,
/// depth everywhere but in column 0 of every face.
fn flat_map(seen: impl Fn(usize) -> bool) -> crate::pose::FeatureMap {
    let s = 16u32;
    let n = (4 * s * s) as usize;
    let depth: Vec<f32> = (0..n)
        .map(|i| if i % s as usize == 0 { 0.0 } else { 2.0 })
        .collect();
    crate::pose::FeatureMap {
        size: s,
        color: vec![[0.5; 3]; n],
        depth,
        normal: vec![[0.0, 0.0, -1.0]; n],
        descriptor: vec![0.0; n],
        dim: 1,
        observed: (0..n).map(|i| seen(i) as u8).collect(),
        depth_error: None,
        sensor_keypoints: Vec::new(),
    }
}

/// The top-up draws distinct observed pixels with depth, as many as asked or as there are,
/// and leaves the keypoints alone when it is 0.
#[test]
fn observed_keypoints_top_up_with_distinct_observed_pixels() {
    use crate::geom::cube::{FRONT, pixel_face};
    let (_, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
    let face = |i: usize| pixel_face(i, 16) == FRONT;
    let map = flat_map(face);
    let usable = (0..map.depth.len())
        .filter(|&i| map.observed[i] == 1 && map.depth[i] > 0.0)
        .count();
    let detect = |observed: usize, random: usize| {
        let p = super::KeypointParams {
            observed_keypoints: observed,
            random_keypoints: random,
            ..Default::default()
        };
        let mut rng = crate::rng::Rng::new(seed);
        p.detect(crate::Compute::Cpu, &map, &mut rng).unwrap()
    };
    assert!(
        detect(0, 0).is_empty(),
        "seed {seed}: the DoG found a flat map's keypoints"
    );
    for want in [1, 40, usable, usable + 50] {
        let k = detect(want, 0);
        assert_eq!(k.len(), want.min(usable), "seed {seed}, {want} asked");
        assert!(
            k.windows(2).all(|w| w[0] < w[1]),
            "seed {seed}: sorted and distinct"
        );
        assert!(
            k.iter()
                .all(|&i| map.observed[i] == 1 && map.depth[i] > 0.0),
            "seed {seed}: a keypoint off the observed pixels with depth"
        );
    }
    // Beside the random pixels outside the observed face, which stay outside it.
    let k = detect(40, 30);
    let inside = k.iter().filter(|&&i| face(i)).count();
    assert_eq!(inside, 40, "seed {seed}");
    assert!(
        k.len() > 40 && k.len() <= 70,
        "seed {seed}: {} keypoints",
        k.len()
    );
    // Nothing observed: nothing to draw.
    let none = flat_map(|_| false);
    let p = super::KeypointParams {
        observed_keypoints: 50,
        random_keypoints: 0,
        ..Default::default()
    };
    let k = p
        .detect(crate::Compute::Cpu, &none, &mut crate::rng::Rng::new(seed))
        .unwrap();
    assert!(k.is_empty(), "seed {seed}");
}

/// One pixel at a time, as `blur.wgsl` computes it.
fn blur_per_pixel(src: &[f32], w: usize, h: usize, sigma: f32, direction: u32) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as i64;
    let taps: Vec<f32> = (-radius..=radius)
        .map(|k| (-((k * k) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm = taps.iter().fold(0f32, |n, t| n + t);
    let (wi, hi) = (w as i64, h as i64);
    (0..src.len())
        .map(|p| {
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            let mut sum = 0f32;
            for (k, wk) in (-radius..=radius).zip(&taps) {
                let (sx, sy) = if direction == 0 {
                    ((x + k).clamp(0, wi - 1), y)
                } else {
                    (x, (y + k).clamp(0, hi - 1))
                };
                sum += wk * src[(sy * wi + sx) as usize];
            }
            sum / norm
        })
        .collect()
}

#[test]
fn row_at_a_time_blur_is_the_per_pixel_one() {
    let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
    // Images narrower and lower than the widest kernel, so that both borders clamp.
    for (w, h, sigma) in [
        (37usize, 23usize, 1.6f32),
        (9, 40, 5.08),
        (5, 3, 12.0),
        (1, 1, 2.0),
    ] {
        let src = rng.vec_f32(w * h, -1.0, 1.0);
        for direction in [0, 1] {
            // The same at every instruction set the CPU has (`crate::simd`).
            let got = crate::simd::at_every_level(|| blur_cpu(&src, w, h, sigma, direction));
            let want = blur_per_pixel(&src, w, h, sigma, direction);
            let same = got
                .iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(
                same,
                "{w}x{h}, sigma {sigma}, direction {direction}, seed {seed}"
            );
        }
    }
}

/// The extremum test with each DoG value taken from the blurred planes where it is read,
/// on every row of every level, skipping the rows without neighbours as it goes (the twin
/// as it was first written): the reference of the twin's planes and rows.
fn dog_extrema_per_read(
    blurred: &[f32],
    width: usize,
    height: usize,
    levels: usize,
    contrast: f32,
    edge: f32,
) -> Vec<f32> {
    let plane = width * height;
    let dog = |k: usize, x: usize, y: usize| {
        blurred[(k + 1) * plane + y * width + x] - blurred[k * plane + y * width + x]
    };
    let mut out = vec![0f32; (levels - 1) * plane];
    if width == 0 {
        return out;
    }
    for (row, line) in out.chunks_mut(width).enumerate() {
        let (k, y) = (row / height, row % height);
        if k >= 1 && k + 2 < levels && y >= 1 && y + 1 < height {
            let at = |dk: usize, x: usize, y: usize| dog(k + dk - 1, x, y);
            super::extrema_of_row(at, y, contrast, edge, line);
        }
    }
    out
}

/// The twin is the test with every DoG value taken where it is read, to the bit: blobs of
/// both signs, sizes with and without interior rows, contrasts that pass few and many.
#[test]
fn dog_computed_once_is_the_test_per_read() {
    let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
    for (w, h) in [(40usize, 31usize), (3, 3), (7, 2), (1, 9)] {
        let mut img = rng.vec_f32(w * h, 0.0, 0.2);
        for _ in 0..6 {
            let (cx, cy, r) = (
                rng.range(0.0, w as f64),
                rng.range(0.0, h as f64),
                rng.range(1.0, 4.0),
            );
            let sign = if rng.below(2) == 0 { 1.0 } else { -1.0 };
            for (i, v) in img.iter_mut().enumerate() {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                *v +=
                    (sign * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * r * r)).exp()) as f32;
            }
        }
        let blurred = scale_space_cpu(&img, w, h);
        for contrast in [0.0, 0.005, 0.05] {
            let got = dog_extrema_cpu(&blurred, w, h, LEVELS, contrast, 10.0);
            let want = dog_extrema_per_read(&blurred, w, h, LEVELS, contrast, 10.0);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&got),
                bits(&want),
                "{w}x{h}, contrast {contrast}, seed {seed}"
            );
            if w * h > 1000 && contrast == 0.005 {
                assert!(got.iter().any(|v| *v > 0.0), "seed {seed}: no extremum");
            }
        }
    }
}
