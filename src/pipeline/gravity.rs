//! Each scan's up direction, read from the scan: two scans of one room share the room's up,
//! so a pose that turns A's up far from B's is not a pose of these scans, and a pose close to
//! it is levelled onto it. On real frames many wrong answers tilt one camera far (16 of 30 on
//! the 7scenes-dev pairs, by 46-132°, where the truth tilts it by at most 42°); the synthetic
//! rooms' wrong answers are turns about the vertical.
//!
//! Nothing assumes the camera upright: a coarse up comes from the completion (floor normals
//! point up, ceiling normals down), and the observed surfaces refine it: floors, table tops
//! and ceilings lie along the up, walls across it. On the 7scenes-dev frames (tilted by about
//! 27° from upright) two frames' ups agree with their ground truth to within 6°; a camera
//! tilted by more than about 45° from the room's up is beyond the refinement's first cone.

use nalgebra::{Matrix3, Vector3};

use crate::geom::Pose;
use crate::net::complete::Completion;
use crate::scan::Scan;

/// Class indices (DESIGN.md §3).
const CEILING: u8 = 0;
const FLOOR: u8 = 2;
/// The coarse up's weight in the refinement, as a share of the observed normals: it settles
/// what the surfaces leave open (a single wall orientation leaves the roll).
const PRIOR_SHARE: f64 = 0.02;
/// Observed normals that must take part (along or across the up) for a refined up.
const MIN_NORMALS: usize = 20;
/// The refinement's rounds: a wide cone first (the coarse up may be off by the camera's
/// tilt), then a tight one.
const CONES_DEG: [f64; 6] = [45.0, 45.0, 25.0, 25.0, 25.0, 25.0];

fn vec3(v: [f32; 3]) -> Vector3<f64> {
    Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

/// The coarse up of a scan: the mean floor normal less the mean ceiling normal over the
/// completed panorama (observed pixels with their own normals). `None` without either class.
pub fn coarse_up(scan: &Scan, completion: &Completion) -> Option<Vector3<f64>> {
    let mut sum = Vector3::zeros();
    for i in 0..scan.depth.len() {
        let n = vec3(if scan.mask[i] == 1 {
            scan.normal[i]
        } else {
            completion.normal[i]
        });
        if n.norm_squared() < 0.5 {
            continue;
        }
        match completion.semantic[i] {
            FLOOR => sum += n,
            CEILING => sum -= n,
            _ => {}
        }
    }
    (sum.norm() > 1e-9).then(|| sum.normalize())
}

/// The up refined on the scan's observed normals from `coarse`: normals within the cone of
/// the up (or of its opposite) are floors, table tops and ceilings, those within the cone of
/// its perpendicular plane walls; the up is the direction that the first align with and the
/// second are perpendicular to (the top eigenvector of Σ n nᵀ over the first, less over the
/// second, plus the coarse up's weight). `None` with too few observed normals.
pub fn refine_up(scan: &Scan, coarse: Vector3<f64>) -> Option<Vector3<f64>> {
    let normals: Vec<Vector3<f64>> = (0..scan.depth.len())
        .filter(|&i| scan.mask[i] == 1)
        .map(|i| vec3(scan.normal[i]))
        .filter(|v| v.norm_squared() > 0.5)
        .collect();
    let coarse = coarse.normalize();
    let prior = PRIOR_SHARE * normals.len() as f64 * coarse * coarse.transpose();
    let mut up = coarse;
    for cone in CONES_DEG.map(f64::to_radians) {
        let (along, across) = (cone.cos(), cone.sin());
        let mut m: Matrix3<f64> = prior;
        let mut used = 0;
        for v in &normals {
            let c = v.dot(&up).abs();
            if c >= along {
                m += v * v.transpose();
                used += 1;
            } else if c <= across {
                m -= v * v.transpose();
                used += 1;
            }
        }
        if used < MIN_NORMALS {
            return None;
        }
        let e = m.symmetric_eigen();
        let u: Vector3<f64> = e.eigenvectors.column(e.eigenvalues.imax()).into_owned();
        up = if u.dot(&up) < 0.0 { -u } else { u }.normalize();
    }
    Some(up)
}

/// What is wrong with an up tolerance (degrees), if anything: it must be an angle in (0, 180].
pub fn tolerance_problem(degrees: f64) -> Option<String> {
    (!(degrees.is_finite() && degrees > 0.0 && degrees <= 180.0))
        .then(|| format!("up tolerance {degrees}°: expected more than 0 and at most 180"))
}

/// A scan's up: the coarse one refined (`None` where either step has too little to go on).
pub fn scan_up(scan: &Scan, completion: &Completion) -> Option<Vector3<f64>> {
    refine_up(scan, coarse_up(scan, completion)?)
}

/// Both scans' ups and what levelling a pose needs.
#[derive(Clone, Copy, Debug)]
pub struct Ups {
    /// A's up, its camera frame.
    pub a: Vector3<f64>,
    /// B's up, its camera frame.
    pub b: Vector3<f64>,
    /// The centroid of A's observed points (A's frame): levelling turns about where a pose
    /// puts it.
    pub centroid_a: Vector3<f64>,
}

impl Ups {
    /// Both scans' ups from their completions; `None` where either has none.
    pub fn of(a: &Scan, ca: &Completion, b: &Scan, cb: &Completion) -> Option<Ups> {
        Some(Ups {
            a: scan_up(a, ca)?,
            b: scan_up(b, cb)?,
            centroid_a: a.observed_centroid(),
        })
    }

    /// The angle (degrees) between A's up moved by the pose and B's up.
    pub fn tilt_deg(&self, pose: &Pose) -> f64 {
        (pose.r * self.a)
            .dot(&self.b)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    /// The pose turned by the least rotation that takes A's up onto B's, about where it puts
    /// A's observed centroid.
    pub fn level(&self, pose: &Pose) -> Pose {
        let moved = (pose.r * self.a).normalize();
        let r = crate::geom::least_turn(&moved, &self.b) * pose.r;
        let at = pose.r * self.centroid_a + pose.t;
        Pose::new(r, at - r * self.centroid_a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn unit(rng: &mut Rng) -> Vector3<f64> {
        Vector3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        )
        .normalize()
    }

    /// Levelling takes A's up onto B's by the least turn, about where the pose puts A's
    /// centroid; a pose already level is left as it is.
    #[test]
    fn levelling_is_the_least_turn_onto_the_other_up() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        for _ in 0..200 {
            let ups = Ups {
                a: unit(&mut rng),
                b: unit(&mut rng),
                centroid_a: 3.0 * unit(&mut rng),
            };
            let pose = Pose::from_axis_angle(
                unit(&mut rng),
                rng.range(0.0, 3.1),
                Vector3::new(
                    rng.range(-2.0, 2.0),
                    rng.range(-2.0, 2.0),
                    rng.range(-2.0, 2.0),
                ),
            );
            let tilt = ups.tilt_deg(&pose);
            let level = ups.level(&pose);
            // Angles through acos are good to about 1e-6° near 0.
            assert!(
                ups.tilt_deg(&level) < 1e-4,
                "seed {seed}: {}",
                ups.tilt_deg(&level)
            );
            let turned = crate::geom::rotation_error_deg(&level, &pose);
            assert!(
                (turned - tilt).abs() < 1e-4,
                "seed {seed}: {turned} vs {tilt}"
            );
            let (at, now) = (
                pose.apply_point(&ups.centroid_a),
                level.apply_point(&ups.centroid_a),
            );
            assert!((at - now).norm() < 1e-9, "seed {seed}");
            let again = ups.level(&level);
            let moved = (again.r - level.r).abs().max();
            assert!(moved < 1e-6, "seed {seed}: {moved}");
        }
        // Opposite ups: a half turn, still onto B's up.
        let ups = Ups {
            a: Vector3::y(),
            b: -Vector3::y(),
            centroid_a: Vector3::zeros(),
        };
        let level = ups.level(&Pose::identity());
        assert!((ups.tilt_deg(&Pose::identity()) - 180.0).abs() < 1e-9);
        assert!(ups.tilt_deg(&level) < 1e-4);
    }
}
