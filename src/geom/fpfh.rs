//! Local geometry of a point cloud: voxel downsampling, normals from each point's
//! neighbourhood, and Fast Point Feature Histograms (Rusu, Blodow, Beetz, ICRA 2009), the
//! features classical registration matches (Open3D's RANSAC and FGR, TEASER++, KISS-Matcher).
//! The geometric hypothesis source (`crate::pose::geometric`) is built on them.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::nearest::NearestTree;

/// Bins per angle of a histogram; three angles make [`FPFH_DIM`] values.
const BINS: usize = 11;
/// Values of one feature: three 11-bin histograms (the normals' twist, their tilt, and the
/// tilt of the line between the points).
pub const FPFH_DIM: usize = 3 * BINS;

/// One point's feature.
pub type Fpfh = [f32; FPFH_DIM];

/// The centroid of the points in each occupied cube of side `voxel`, in the order of the cubes'
/// integer coordinates (so the output does not depend on the input's order beyond rounding).
/// Non-finite points are skipped.
pub fn voxel_down(points: &[Vector3<f64>], voxel: f64) -> Vec<Vector3<f64>> {
    let mut keyed: Vec<([i64; 3], Vector3<f64>)> = points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(|p| (p.map(|v| (v / voxel).floor() as i64).into(), *p))
        .collect();
    keyed.sort_by_key(|a| a.0);
    let mut out = Vec::new();
    let mut k = 0;
    while k < keyed.len() {
        let mut end = k;
        let mut sum = Vector3::zeros();
        while end < keyed.len() && keyed[end].0 == keyed[k].0 {
            sum += keyed[end].1;
            end += 1;
        }
        out.push(sum / (end - k) as f64);
        k = end;
    }
    out
}

/// Each point's normal: the direction of least spread of its `max_nn` nearest neighbours
/// within `radius` (itself included), turned to face the camera at the origin; `None` where
/// fewer than 3 neighbours or a neighbourhood along a line leave it undetermined.
pub fn estimate_normals(
    points: &[Vector3<f64>],
    tree: &NearestTree,
    radius: f64,
    max_nn: usize,
) -> Vec<Option<Vector3<f64>>> {
    points
        .par_iter()
        .with_min_len(64)
        .map_init(Vec::new, |near, p| {
            tree.within(p, radius * radius, max_nn, near);
            if near.len() < 3 {
                return None;
            }
            let mean =
                near.iter().map(|(k, _)| points[*k]).sum::<Vector3<f64>>() / near.len() as f64;
            let mut cov = Matrix3::zeros();
            for (k, _) in near.iter() {
                let d = points[*k] - mean;
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let mut order = [0usize, 1, 2];
            order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
            // A line (two directions without spread) has no normal.
            if eig.eigenvalues[order[1]] <= 1e-12 * eig.eigenvalues[order[2]].max(1e-30) {
                return None;
            }
            let n: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
            let n = n.normalize();
            n.iter()
                .all(|v| v.is_finite())
                .then(|| if n.dot(p) > 0.0 { -n } else { n })
        })
        .collect()
}

/// The three angles of a pair of oriented points in the Darboux frame of the one whose normal
/// is closer to the line between them: the twist of the second normal about the line
/// (-π..π), its tilt across the frame (-1..1) and the tilt of the line against the first
/// normal (-1..1). `None` for coincident points or a normal along the line. (The features
/// take [`pair_terms`]; this is what they bin.)
#[cfg(test)]
fn pair_angles(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 3]> {
    pair_terms(p1, n1, p2, n2).map(|[y, x, tilt, line]| [y.atan2(x), tilt, line])
}

/// [`pair_angles`] with the twist as the two legs it is the angle of (`atan2(y, x)`), so that
/// its bin can be found without the arc tangent: `[y, x, tilt, line tilt]`.
#[inline(always)]
fn pair_terms(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 4]> {
    let mut d = p2 - p1;
    let len = d.norm();
    if len <= 0.0 {
        return None;
    }
    d /= len;
    let (a1, a2) = (n1.dot(&d), n2.dot(&d));
    // The source is the point whose normal makes the smaller angle with the line.
    let (u, other, line_tilt) = if a1.abs() >= a2.abs() {
        (n1, n2, a1)
    } else {
        d = -d;
        (n2, n1, -a2)
    };
    let v = d.cross(u);
    let v_len = v.norm();
    if v_len <= 1e-12 {
        return None;
    }
    let v = v / v_len;
    let w = u.cross(&v);
    Some([w.dot(other), u.dot(other), v.dot(other), line_tilt])
}

/// The bin of a value in `lo..hi` (the last bin takes `hi`).
#[inline(always)]
fn bin(x: f64, lo: f64, hi: f64) -> usize {
    (bin_position(x, lo, hi).floor().max(0.0) as usize).min(BINS - 1)
}

/// Where a value lies in `lo..hi`, in bins (0 to [`BINS`]).
#[inline(always)]
fn bin_position(x: f64, lo: f64, hi: f64) -> f64 {
    (x - lo) / (hi - lo) * BINS as f64
}

/// `bin(y.atan2(x), -π, π)`, the same to the bit, mostly without the arc tangent:
/// [`approx_atan2`] places the angle, and only an angle that lands within a thousandth of a bin
/// (6e-4 rad, fifty times the approximation's error) of a bin's edge, or odd input, takes
/// `atan2` itself. Elsewhere the exact angle lies in the same bin.
#[inline(always)]
fn twist_bin(y: f64, x: f64) -> usize {
    use std::f64::consts::PI;
    if let Some(t) = approx_atan2(y, x) {
        let g = bin_position(t, -PI, PI);
        let floor = g.floor();
        if g - floor > 1e-3 && floor + 1.0 - g > 1e-3 && (0.0..BINS as f64).contains(&floor) {
            return floor as usize;
        }
    }
    bin(y.atan2(x), -PI, PI)
}

/// `y.atan2(x)` within 1.2e-5 rad (Abramowitz and Stegun 4.4.49 on the octant, folded back),
/// or `None` where both are zero or either is not finite.
#[inline(always)]
fn approx_atan2(y: f64, x: f64) -> Option<f64> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ay > ax { (ax, ay) } else { (ay, ax) };
    if !(hi > 0.0 && hi.is_finite() && lo.is_finite()) {
        return None;
    }
    let a = lo / hi;
    let s = a * a;
    let mut t =
        a * (0.999_866 + s * (-0.330_299_5 + s * (0.180_141 + s * (-0.085_133 + s * 0.020_835_1))));
    if ay > ax {
        t = FRAC_PI_2 - t;
    }
    if x < 0.0 {
        t = PI - t;
    }
    Some(if y < 0.0 { -t } else { t })
}

/// Each histogram of `h` scaled to sum to 100 (left alone where it is empty).
#[inline(always)]
fn normalise(h: &mut [f64; FPFH_DIM]) {
    for part in h.chunks_exact_mut(BINS) {
        let sum: f64 = part.iter().sum();
        if sum > 0.0 {
            part.iter_mut().for_each(|v| *v *= 100.0 / sum);
        }
    }
}

/// The Fast Point Feature Histogram of every point, from its `max_nn` nearest neighbours
/// within `radius` (`tree` is built over `points`; `normals` are unit vectors): each point's
/// own histogram of the pair angles with its neighbours (SPFH), plus its neighbours' SPFHs
/// weighted by their inverse distance, each of the three histograms scaled to sum to 100.
/// A rigid motion of the cloud leaves every feature unchanged.
pub fn fpfh(
    points: &[Vector3<f64>],
    normals: &[Vector3<f64>],
    tree: &NearestTree,
    radius: f64,
    max_nn: usize,
) -> Vec<Fpfh> {
    let r2 = radius * radius;
    // Each point's neighbours (itself and coincident points left out: they have no angles).
    let neighbours: Vec<Vec<(usize, f64)>> = points
        .par_iter()
        .enumerate()
        .with_min_len(64)
        .map_init(Vec::new, |near, (i, p)| {
            tree.within(p, r2, max_nn + 1, near);
            near.iter()
                .filter(|(k, d2)| *k != i && *d2 > 0.0)
                .map(|&(k, d2)| (k, d2.sqrt()))
                .take(max_nn)
                .collect()
        })
        .collect();
    let spfh: Vec<[f64; FPFH_DIM]> = neighbours
        .par_iter()
        .enumerate()
        .with_min_len(64)
        .map(|(i, near)| spfh_of(points, normals, i, near))
        .collect();
    neighbours
        .par_iter()
        .enumerate()
        .with_min_len(64)
        .map(|(i, near)| feature_of(&spfh, i, near))
        .collect()
}

crate::simd::simd_dispatch! {
    /// Point `i`'s own histogram of the pair angles with its neighbours `near`, scaled.
    /// (Compiled for AVX-512 and AVX2 too, so that the bins' floors are instructions rather
    /// than calls: `crate::simd`.)
    fn spfh_of(
        points: &[Vector3<f64>],
        normals: &[Vector3<f64>],
        i: usize,
        near: &[(usize, f64)],
    ) -> [f64; FPFH_DIM] {
        let mut h = [0.0; FPFH_DIM];
        for &(k, _) in near {
            if let Some([y, x, tilt, line]) =
                pair_terms(&points[i], &normals[i], &points[k], &normals[k])
            {
                h[twist_bin(y, x)] += 1.0;
                h[BINS + bin(tilt, -1.0, 1.0)] += 1.0;
                h[2 * BINS + bin(line, -1.0, 1.0)] += 1.0;
            }
        }
        normalise(&mut h);
        h
    }
}

crate::simd::simd_dispatch! {
    /// Point `i`'s feature: its neighbours' histograms weighted by their inverse distance,
    /// scaled, plus its own. (Compiled for AVX-512 and AVX2 too: eight divisions at once where
    /// the baseline does two.)
    fn feature_of(spfh: &[[f64; FPFH_DIM]], i: usize, near: &[(usize, f64)]) -> Fpfh {
        let mut h = [0.0; FPFH_DIM];
        for &(k, dist) in near {
            for (v, s) in h.iter_mut().zip(&spfh[k]) {
                *v += s / dist;
            }
        }
        normalise(&mut h);
        let mut out = [0f32; FPFH_DIM];
        for ((o, v), s) in out.iter_mut().zip(&h).zip(&spfh[i]) {
            *o = (v + s) as f32;
        }
        out
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geom::Pose;
    use crate::rng::Rng;

    /// A rigid motion: a turn about a random axis by an angle in `angle` (radians) and a
    /// shift of up to `shift` metres along each axis.
    pub(crate) fn random_motion(rng: &mut Rng, angle: (f64, f64), shift: f64) -> Pose {
        let axis = rng.unit_vector();
        Pose::from_axis_angle(
            Vector3::new(axis.x as f64, axis.y as f64, axis.z as f64),
            rng.range(angle.0, angle.1),
            Vector3::new(
                rng.range(-shift, shift),
                rng.range(-shift, shift),
                rng.range(-shift, shift),
            ),
        )
    }

    /// A bumpy surface seen from about 2 m, on a jittered grid.
    pub(crate) fn bumpy_surface(rng: &mut Rng, step: f64) -> Vec<Vector3<f64>> {
        let bumps: Vec<(f64, f64, f64, f64)> = (0..20)
            .map(|_| {
                (
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-0.3, 0.3),
                    rng.range(0.1, 0.4),
                )
            })
            .collect();
        let mut out = Vec::new();
        let n = (2.0 / step) as i32;
        for i in 0..n {
            for j in 0..n {
                let x = -1.0 + step * (i as f64 + rng.range(0.0, 0.5));
                let y = -1.0 + step * (j as f64 + rng.range(0.0, 0.5));
                let z = 2.0
                    + bumps
                        .iter()
                        .map(|(bx, by, h, s)| {
                            h * (-((x - bx).powi(2) + (y - by).powi(2)) / (s * s)).exp()
                        })
                        .sum::<f64>();
                out.push(Vector3::new(x, y, z));
            }
        }
        out
    }

    #[test]
    fn voxels_average_their_points_in_a_fixed_order() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let mut points: Vec<Vector3<f64>> = (0..500)
            .map(|_| {
                Vector3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(0.0, 3.0),
                )
            })
            .collect();
        points.push(Vector3::new(f64::NAN, 0.0, 1.0));
        let down = voxel_down(&points, 0.5);
        // Every output is the mean of the finite points in one voxel, one per occupied voxel.
        let key = |p: &Vector3<f64>| p.map(|v| (v / 0.5).floor() as i64);
        let mut occupied: Vec<_> = points[..500].iter().map(key).collect();
        occupied.sort_by(|a, b| a.as_slice().cmp(b.as_slice()));
        occupied.dedup();
        assert_eq!(down.len(), occupied.len(), "seed {seed}");
        for (c, k) in down.iter().zip(&occupied) {
            let inside: Vec<_> = points[..500].iter().filter(|p| key(p) == *k).collect();
            let mean = inside.iter().copied().sum::<Vector3<f64>>() / inside.len() as f64;
            assert!((c - mean).norm() < 1e-12, "seed {seed}");
        }
        let mut shuffled = points.clone();
        rng.shuffle(&mut shuffled);
        let again = voxel_down(&shuffled, 0.5);
        for (x, y) in down.iter().zip(&again) {
            assert!((x - y).norm() < 1e-12, "seed {seed}");
        }
    }

    #[test]
    fn normals_of_a_plane_are_its_normal_facing_the_camera() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let n = rng.unit_vector();
        let n = Vector3::new(n.x as f64, n.y as f64, n.z as f64);
        let centre = Vector3::new(0.0, 0.0, 3.0);
        let a = n.cross(&Vector3::new(0.3, 1.0, 0.1)).normalize();
        let b = n.cross(&a);
        let points: Vec<Vector3<f64>> = (0..400)
            .map(|_| centre + a * rng.range(-1.0, 1.0) + b * rng.range(-1.0, 1.0))
            .collect();
        let tree = NearestTree::new(&points);
        let normals = estimate_normals(&points, &tree, 0.3, 30);
        for (p, m) in points.iter().zip(&normals) {
            let m = m.expect("a plane has normals");
            assert!(m.cross(&n).norm() < 1e-6, "seed {seed}: {m} against {n}");
            assert!(
                m.dot(p) < 0.0,
                "seed {seed}: the normal faces away from the camera"
            );
        }
        // A lone point has none.
        let lone = [Vector3::new(0.0, 0.0, 1.0)];
        let lone_tree = NearestTree::new(&lone);
        assert_eq!(estimate_normals(&lone, &lone_tree, 0.3, 30), vec![None]);
    }

    #[test]
    fn features_do_not_change_under_a_rigid_motion() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let points = bumpy_surface(&mut rng, 0.05);
        let motion = random_motion(&mut rng, (0.2, 3.0), 1.0);
        let tree = NearestTree::new(&points);
        let normals: Vec<Vector3<f64>> = estimate_normals(&points, &tree, 0.12, 30)
            .into_iter()
            .map(|n| n.expect("the surface has normals everywhere"))
            .collect();
        let moved: Vec<Vector3<f64>> = points.iter().map(|p| motion.apply_point(p)).collect();
        let moved_normals: Vec<Vector3<f64>> =
            normals.iter().map(|n| motion.apply_normal(n)).collect();
        let moved_tree = NearestTree::new(&moved);
        let f = fpfh(&points, &normals, &tree, 0.25, 100);
        let g = fpfh(&moved, &moved_normals, &moved_tree, 0.25, 100);
        // Rounding can move a pair across a bin edge: compare the features as the matcher does.
        let mut close = 0;
        for (x, y) in f.iter().zip(&g) {
            let d: f32 = x
                .iter()
                .zip(y)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f32>()
                .sqrt();
            let norm: f32 = x.iter().map(|a| a * a).sum::<f32>().sqrt();
            assert!(norm > 10.0, "seed {seed}: an empty feature");
            close += (d < 1e-3 * norm) as usize;
        }
        assert!(
            close * 100 >= 99 * f.len(),
            "seed {seed}: {close} of {}",
            f.len()
        );
        // Each histogram sums to 200 (the point's own, plus its neighbours' at 100).
        for x in &f {
            for part in x.chunks_exact(BINS) {
                let sum: f32 = part.iter().sum();
                assert!((sum - 200.0).abs() < 1e-2, "seed {seed}: {sum}");
            }
        }
        // Different places of a bumpy surface look different.
        let spread = f
            .iter()
            .map(|x| x.iter().zip(&f[0]).map(|(a, b)| (a - b).abs()).sum::<f32>())
            .fold(0f32, f32::max);
        assert!(spread > 50.0, "seed {seed}: every feature alike ({spread})");
    }

    /// The histograms' loops are compiled for several instruction sets: each gives the same
    /// features, to the bit.
    #[test]
    fn features_are_the_same_at_every_level() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let points = bumpy_surface(&mut rng, 0.07);
        let tree = NearestTree::new(&points);
        let normals: Vec<Vector3<f64>> = estimate_normals(&points, &tree, 0.15, 30)
            .into_iter()
            .flatten()
            .collect();
        assert_eq!(normals.len(), points.len(), "seed {seed}");
        let f = crate::simd::at_every_level(|| fpfh(&points, &normals, &tree, 0.25, 40));
        assert!(
            f.iter().all(|x| x.iter().sum::<f32>() > 500.0),
            "seed {seed}"
        );
    }

    /// The polynomial stays within its bound of the arc tangent all round the circle.
    #[test]
    fn approx_atan2_is_within_its_bound() {
        let mut worst = 0f64;
        for k in 0..200_000 {
            let angle = -std::f64::consts::PI + 2.0 * std::f64::consts::PI * k as f64 / 200_000.0;
            for r in [1e-9, 0.3, 1.0, 7.0] {
                let (y, x) = (r * angle.sin(), r * angle.cos());
                let t = approx_atan2(y, x).expect("a finite nonzero leg");
                // -π and π are the same direction.
                let d = (t - y.atan2(x)).abs();
                worst = worst.max(d.min((d - 2.0 * std::f64::consts::PI).abs()));
            }
        }
        assert!(worst < 1.2e-5, "{worst}");
        assert_eq!(approx_atan2(0.0, -0.0), None);
        assert_eq!(approx_atan2(f64::NAN, 1.0), None);
        assert_eq!(approx_atan2(1.0, f64::INFINITY), None);
    }

    /// The twist's bin without the arc tangent is its bin with it: at random, next to every
    /// bin's edge (where the exact one decides) and on the awkward inputs.
    #[test]
    fn twist_bins_equal_those_of_the_arc_tangent() {
        use std::f64::consts::PI;
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let exact = |y: f64, x: f64| bin(y.atan2(x), -PI, PI);
        let mut legs: Vec<(f64, f64)> = (0..100_000)
            .map(|_| (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)))
            .collect();
        for edge in 0..=BINS {
            let at = -PI + 2.0 * PI * edge as f64 / BINS as f64;
            for off in [-1e-3, -6e-4, -1e-9, -1e-15, 0.0, 1e-15, 1e-9, 6e-4, 1e-3] {
                let r = rng.range(0.01, 10.0);
                legs.push((r * (at + off).sin(), r * (at + off).cos()));
            }
        }
        for v in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            1e-300,
        ] {
            for w in [0.0, -0.0, 1.0, -1.0, f64::INFINITY, f64::NAN, -1e-300] {
                legs.push((v, w));
            }
        }
        for (y, x) in legs {
            assert_eq!(twist_bin(y, x), exact(y, x), "seed {seed}: atan2({y}, {x})");
        }
    }

    #[test]
    fn pair_angles_follow_the_darboux_frame() {
        // Two normals at right angles across a unit line: a quarter twist.
        let z = Vector3::new(0.0, 0.0, 1.0);
        let x = Vector3::new(1.0, 0.0, 0.0);
        let angles = pair_angles(&Vector3::zeros(), &x, &Vector3::new(1.0, 0.0, 0.0), &z);
        // n1 = x lies along the line, so p1 is the source: line tilt 1, v = d × u = 0: none.
        assert!(angles.is_none());
        let angles = pair_angles(&Vector3::zeros(), &z, &Vector3::new(1.0, 0.0, 0.0), &z).unwrap();
        assert!((angles[0]).abs() < 1e-12 && angles[1].abs() < 1e-12 && angles[2].abs() < 1e-12);
        assert!(pair_angles(&Vector3::zeros(), &z, &Vector3::zeros(), &z).is_none());
        assert_eq!(
            bin(
                -std::f64::consts::PI,
                -std::f64::consts::PI,
                std::f64::consts::PI
            ),
            0
        );
        assert_eq!(bin(1.0, -1.0, 1.0), BINS - 1);
        assert_eq!(bin(0.0, -1.0, 1.0), 5);
    }
}
