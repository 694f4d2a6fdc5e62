//! The final refinement: robust point-to-plane ICP of A's observed points onto B's, started
//! from the matched pose, kept only when it raises the share of A's points with a partner in B
//! within [`Refinement::inlier_distance`]. This is what makes high-overlap pairs exact; without
//! overlap it finds no partners and leaves the pose alone.

use nalgebra::{Matrix6, Vector3, Vector6};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::geom::nearest::NearestTree;
use crate::scan::{Frame, Scan};

/// Points with unit normals in one camera frame, and a colour each (for the PLY overlay).
#[derive(Clone, Debug, Default)]
pub struct Cloud {
    /// Points, metres.
    pub points: Vec<Vector3<f64>>,
    /// Unit normals.
    pub normals: Vec<Vector3<f64>>,
    /// Colours.
    pub colors: Vec<[u8; 3]>,
}

impl Cloud {
    /// A scan's observed pixels that have a normal.
    pub fn from_scan(scan: &Scan) -> Cloud {
        use crate::geom::cube::CubeMap;
        let mut c = Cloud::default();
        for i in 0..scan.depth.len() {
            let n = Vector3::from(scan.normal[i].map(|v| v as f64));
            if scan.mask[i] != 1 || n.norm_squared() < 0.5 {
                continue;
            }
            let p = scan.point(i);
            c.points
                .push(Vector3::new(p.x as f64, p.y as f64, p.z as f64));
            c.normals.push(n);
            c.colors.push(crate::scan::rgb8(scan.color[i]));
        }
        c
    }

    /// A frame's pixels on a grid of about `max_points`, normals from the neighbours two
    /// pixels away (skipped across depth jumps), facing the camera.
    pub fn from_frame(frame: &Frame, max_points: usize) -> Cloud {
        let (w, h) = (frame.width, frame.height);
        let point = |u: usize, v: usize| frame.camera_point(u, v);
        let valid = frame.depth.iter().filter(|d| **d > 0.0).count();
        let stride = ((valid as f64 / max_points.max(1) as f64).sqrt().ceil() as usize).max(1);
        let mut c = Cloud::default();
        const GAP: usize = 2;
        for v in (GAP..h.saturating_sub(GAP)).step_by(stride) {
            for u in (GAP..w.saturating_sub(GAP)).step_by(stride) {
                let Some(p) = point(u, v) else { continue };
                let near =
                    |q: Option<Vector3<f64>>| q.filter(|q| (q.z - p.z).abs() < 0.05 + 0.05 * p.z);
                let (Some(l), Some(r), Some(t), Some(b)) = (
                    near(point(u - GAP, v)),
                    near(point(u + GAP, v)),
                    near(point(u, v - GAP)),
                    near(point(u, v + GAP)),
                ) else {
                    continue;
                };
                let n = (r - l).cross(&(b - t));
                if n.norm() < 1e-12 {
                    continue;
                }
                let n = n.normalize();
                c.points.push(p);
                c.normals.push(if n.dot(&p) > 0.0 { -n } else { n });
                c.colors.push(frame.color[v * w + u]);
            }
        }
        c
    }

    /// Points held.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn check(&self, what: &str) -> Result<()> {
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        if self.normals.len() != self.points.len()
            || !self.points.iter().all(finite)
            || !self.normals.iter().all(finite)
        {
            return Err(Error::BadInput(format!(
                "{what} cloud: {} points, {} normals, or a value that is not finite",
                self.points.len(),
                self.normals.len()
            )));
        }
        Ok(())
    }
}

/// ICP settings.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Refinement {
    /// ICP iterations at most.
    pub iterations: usize,
    /// Pairs farther apart than this are ignored; shrinks linearly to `min_distance`.
    pub max_distance: f64,
    /// The pairing distance at the last iteration, metres.
    pub min_distance: f64,
    /// Scale of the Cauchy weight on point-to-plane residuals, metres.
    pub kernel: f64,
    /// A point of A has a partner when B has a point this close (the acceptance share).
    pub inlier_distance: f64,
}

impl Default for Refinement {
    fn default() -> Self {
        Refinement {
            iterations: 30,
            max_distance: 0.2,
            min_distance: 0.04,
            kernel: 0.02,
            inlier_distance: 0.03,
        }
    }
}

/// What the refinement did.
#[derive(Clone, Debug, Serialize)]
pub struct Refined {
    /// The refined pose if kept, else the starting one.
    pub pose: Pose,
    /// Share of A's points with a partner in B within the inlier distance, before and after.
    pub inliers_before: f64,
    /// The same after refinement.
    pub inliers_after: f64,
    /// Whether the refined pose replaced the unrefined one.
    pub kept: bool,
    /// ICP iterations run.
    pub iterations: usize,
}

/// B's cloud with its k-d tree, built once for several starting poses.
pub struct Target<'a> {
    cloud: &'a Cloud,
    tree: NearestTree,
}

impl<'a> Target<'a> {
    /// A target for ICP: `cloud` with a search tree over its points.
    pub fn new(cloud: &'a Cloud) -> Target<'a> {
        Target {
            cloud,
            tree: NearestTree::new(&cloud.points),
        }
    }

    /// Nearest point of B within `max_d2` (squared metres, inclusive): (index, squared
    /// distance). A bounded search stops where nothing can be that close: most queries of a
    /// pose with little overlap have no partner, and an unbounded search would roam the whole
    /// tree for the nearest of far points that are dropped anyway.
    fn nearest_within(&self, q: &Vector3<f64>, max_d2: f64) -> Option<(usize, f64)> {
        self.tree.nearest_within(q, max_d2)
    }

    /// The nearest point of B within `max_d2` to each of `queries`, in parallel (the queries
    /// are independent, so a caller that sums over them in order gets the bits of one thread).
    fn nearest_all(&self, queries: &[Vector3<f64>], max_d2: f64) -> Vec<Option<(usize, f64)>> {
        use rayon::prelude::*;
        queries
            .par_iter()
            .with_min_len(64)
            .map(|q| self.nearest_within(q, max_d2))
            .collect()
    }

    /// Share of (an even subset of at most [`SHARE_POINTS`] of) `src`'s points with a point
    /// of B within `distance` under `pose`.
    fn inlier_share(&self, src: &Cloud, pose: &Pose, distance: f64) -> f64 {
        let d2 = distance * distance;
        let stride = src.len().div_ceil(SHARE_POINTS).max(1);
        let queries = moved(src, stride, pose);
        // Whether a partner exists, not which is nearest: the search stops at the first.
        use rayon::prelude::*;
        let hits = queries
            .par_iter()
            .with_min_len(64)
            .filter(|q| self.tree.any_within(q, d2))
            .count();
        hits as f64 / queries.len().max(1) as f64
    }
}

/// Every `stride`-th point of `src` moved by `pose`.
fn moved(src: &Cloud, stride: usize, pose: &Pose) -> Vec<Vector3<f64>> {
    src.points
        .iter()
        .step_by(stride)
        .map(|p| pose.apply_point(p))
        .collect()
}

/// Source points used per ICP iteration.
const ICP_POINTS: usize = 1500;
/// Source points used for the acceptance share.
const SHARE_POINTS: usize = 4000;

/// The rotation of the small-angle vector `w` (Rodrigues), exactly orthonormal.
fn rotation(w: &Vector3<f64>) -> nalgebra::Matrix3<f64> {
    *nalgebra::Rotation3::new(*w).matrix()
}

/// Point-to-plane ICP of `src` onto `target` from `start`, with Cauchy weights.
pub fn refine(src: &Cloud, target: &Target, start: &Pose, opts: &Refinement) -> Result<Refined> {
    src.check("source")?;
    target.cloud.check("target")?;
    if !(opts.max_distance.is_finite()
        && opts.min_distance > 0.0
        && opts.max_distance >= opts.min_distance
        && opts.kernel > 0.0
        && opts.inlier_distance > 0.0
        && opts.iterations <= 1000)
    {
        return Err(Error::BadInput(format!("refinement settings {opts:?}")));
    }
    let before = if target.cloud.is_empty() {
        0.0
    } else {
        target.inlier_share(src, start, opts.inlier_distance)
    };
    let unchanged = Refined {
        pose: *start,
        inliers_before: before,
        inliers_after: before,
        kept: false,
        iterations: 0,
    };
    if src.len() < 6 || target.cloud.len() < 6 {
        return Ok(unchanged);
    }
    // The iterations use an even subset of the source; the acceptance share uses all of it.
    let stride = src.len().div_ceil(ICP_POINTS);
    let mut pose = *start;
    let mut done = 0;
    for it in 0..opts.iterations {
        let f = it as f64 / (opts.iterations.max(2) - 1) as f64;
        let max_d = opts.max_distance + f * (opts.min_distance - opts.max_distance);
        let (mut jtj, mut jtr) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
        let mut pairs = 0;
        let queries = moved(src, stride, &pose);
        let nearest = target.nearest_all(&queries, max_d * max_d);
        for (&q, &(k, _)) in queries
            .iter()
            .zip(&nearest)
            .filter_map(|(q, n)| n.as_ref().map(|n| (q, n)))
        {
            let (b, n) = (target.cloud.points[k], target.cloud.normals[k]);
            let r = n.dot(&(q - b));
            let w = 1.0 / (1.0 + (r / opts.kernel).powi(2));
            let c = q.cross(&n);
            let j = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
            jtj += w * j * j.transpose();
            jtr += w * r * j;
            pairs += 1;
        }
        done = it + 1;
        if pairs < 6 {
            break;
        }
        // A little damping keeps planar scenes (a floor and one wall) from sliding freely.
        let damped = jtj + Matrix6::identity() * (1e-6 * jtj.trace().max(1e-12));
        let Some(x) = damped.cholesky().map(|c| c.solve(&(-jtr))) else {
            break;
        };
        let step = Pose::new(
            rotation(&Vector3::new(x[0], x[1], x[2])),
            Vector3::new(x[3], x[4], x[5]),
        );
        pose = step.compose(&pose);
        // Converged: the update moves points by well under a millimetre.
        if x.norm() < 1e-5 {
            break;
        }
    }
    let after = target.inlier_share(src, &pose, opts.inlier_distance);
    if after > before {
        Ok(Refined {
            pose,
            inliers_before: before,
            inliers_after: after,
            kept: true,
            iterations: done,
        })
    } else {
        Ok(Refined {
            iterations: done,
            ..unchanged
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bounded search finds what a scan of every point finds: the nearest within the bound
    /// (inclusive), and nothing where no point is that close.
    #[test]
    fn bounded_nearest_equals_brute_force() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        let mut cloud = Cloud::default();
        // Clustered points, so that many queries lie far from all of them.
        for _ in 0..2000 {
            let c = rng.below(4) as f64;
            cloud.points.push(Vector3::new(
                c + rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
                rng.range(0.0, 0.05),
            ));
            cloud.normals.push(Vector3::z());
            cloud.colors.push([0; 3]);
        }
        let target = Target::new(&cloud);
        let queries: Vec<Vector3<f64>> = (0..3000)
            .map(|_| {
                Vector3::new(
                    rng.range(-1.0, 4.0),
                    rng.range(-0.5, 0.5),
                    rng.range(-0.3, 0.3),
                )
            })
            .collect();
        // The exact squared distance of one point is a bound too (inclusive).
        let on_bound = cloud.points[7] + Vector3::new(0.0, 0.0, 0.1);
        for max_d in [0.01, 0.05, 0.2] {
            let max_d2 = max_d * max_d;
            let found = target.nearest_all(&queries, max_d2);
            let mut hits = 0;
            for (q, got) in queries.iter().zip(&found) {
                let best = cloud
                    .points
                    .iter()
                    .map(|p| (p - q).norm_squared())
                    .enumerate()
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .expect("points");
                match got {
                    Some((k, d2)) => {
                        hits += 1;
                        assert!(best.1 <= max_d2, "seed {seed}: found beyond the bound");
                        assert_eq!(*d2, (cloud.points[*k] - q).norm_squared(), "seed {seed}");
                        assert_eq!(*d2, best.1, "seed {seed}: not the nearest");
                    }
                    None => assert!(
                        best.1 > max_d2,
                        "seed {seed}: missed a point within the bound"
                    ),
                }
            }
            assert!(
                hits > 0 && hits < queries.len(),
                "seed {seed}: {hits} hits at {max_d} m"
            );
            let d2 = (on_bound - cloud.points[7]).norm_squared();
            let got = target
                .nearest_within(&on_bound, d2)
                .expect("a point on the bound");
            assert!(got.1 <= d2, "seed {seed}");
        }
    }
}
