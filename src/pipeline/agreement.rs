//! The agreement score of a pose (DESIGN.md §4, "Scoring"): how well each scan's observed
//! points, moved by it, agree with the other scan's surfaces.

use nalgebra::Vector3;

use super::select;
use crate::geom::Pose;
use crate::geom::cube::{CubeMap, project};
use crate::pose::FeatureMap;
use crate::scan::Scan;

/// How far (metres) a point may sit from a surface and still agree with it: tight where the
/// surface was observed, loose where it was completed (the completion's depth error is tens of
/// centimetres).
fn tolerance(z: f32, observed: bool) -> f32 {
    if observed {
        0.05 + 0.02 * z
    } else {
        0.15 + 0.1 * z
    }
}

/// Colour distance scale of agreement: observed colours are exact, completed ones blurred.
fn color_sigma(observed: bool) -> f32 {
    if observed { 0.1 } else { 0.2 }
}

/// Points sampled per scan for scoring; enough for a stable share, few enough to be cheap.
const SCORE_POINTS: usize = 1500;

/// How well `from`'s observed points, moved by `pose`, agree with `into`'s surface: per point
/// the product of depth agreement (within [`tolerance`]), colour agreement and normal agreement,
/// and -1 for a point floating in front of a surface `into` observed (which it would have
/// seen); as shares of the points sampled ([`select::OneWay::score`] is the direction's score).
/// Colour and normals are what tell a room from its mirror image under a half turn, which depth
/// alone does not.
fn one_way(from: &Scan, into: &FeatureMap, pose: &Pose) -> select::OneWay {
    let mut w = select::OneWay::default();
    let idx: Vec<usize> = (0..from.depth.len())
        .filter(|&i| from.mask[i] == 1)
        .collect();
    if idx.is_empty() {
        return w;
    }
    let stride = idx.len().div_ceil(SCORE_POINTS);
    let mut count = 0usize;
    for &i in idx.iter().step_by(stride) {
        count += 1;
        let p = from.point(i);
        let q = pose.apply_point(&Vector3::new(p.x as f64, p.y as f64, p.z as f64));
        let q = glam::Vec3::new(q.x as f32, q.y as f32, q.z as f32);
        let Some(hit) = project(q, into.size) else {
            w.outside += 1.0;
            continue;
        };
        let (col, row) = hit.pixel(into.size);
        let k = (row * 4 * into.size + col) as usize;
        let surface = into.depth[k];
        if surface <= 0.0 {
            w.outside += 1.0;
            continue;
        }
        let observed = into.observed[k] == 1;
        let tol = tolerance(surface, observed);
        let d = hit.depth - surface;
        if d < -3.0 * tol {
            if observed {
                w.violations += 1.0;
                continue;
            }
            w.completed_violations += 1.0;
        }
        let geometry = (-0.5 * (d / tol).powi(2)).exp();
        let dc = glam::Vec3::from(from.color[i]) - glam::Vec3::from(into.color[k]);
        let color = (-0.5 * dc.length_squared() / color_sigma(observed).powi(2)).exp();
        let n = from.normal[i];
        let turned = pose.apply_normal(&Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64));
        let m = into.normal[k];
        let facing =
            (turned.x * m[0] as f64 + turned.y * m[1] as f64 + turned.z * m[2] as f64).max(0.0);
        let (hits, agree, geo) = if observed {
            (
                &mut w.observed_hits,
                &mut w.observed_agreement,
                &mut w.observed_geometry,
            )
        } else {
            (
                &mut w.completed_hits,
                &mut w.completed_agreement,
                &mut w.completed_geometry,
            )
        };
        *hits += 1.0;
        *agree += (geometry * color) as f64 * facing;
        *geo += geometry as f64 * facing;
    }
    let n = count as f64;
    for x in [
        &mut w.observed_hits,
        &mut w.observed_agreement,
        &mut w.observed_geometry,
        &mut w.completed_hits,
        &mut w.completed_agreement,
        &mut w.completed_geometry,
        &mut w.violations,
        &mut w.completed_violations,
        &mut w.outside,
    ] {
        *x /= n;
    }
    w
}

/// [`super::ConfidenceKind::ObservedAgreement`] from both directions' [`select::OneWay`] (A's points
/// on B's map, B's on A's): the agreement of the points that land on the other scan's observed
/// surfaces over their count (0 where none does).
pub fn observed_agreement(ab: &select::OneWay, ba: &select::OneWay) -> f64 {
    let hits = ab.observed_hits + ba.observed_hits;
    if hits > 0.0 {
        ((ab.observed_agreement + ba.observed_agreement) / hits).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Both directions of [`one_way`]: A's points against `map_b`, B's against `map_a`.
pub(crate) fn agreement_both_ways(
    a: &Scan,
    b: &Scan,
    map_a: &FeatureMap,
    map_b: &FeatureMap,
    pose: &Pose,
) -> (select::OneWay, select::OneWay) {
    (one_way(a, map_b, pose), one_way(b, map_a, &pose.inverse()))
}

/// The agreement score of a pose: the mean of both directions of `one_way`, against the
/// other scan's map `map_b` (for A's points) and `map_a` (for B's).
pub fn agreement(a: &Scan, b: &Scan, map_a: &FeatureMap, map_b: &FeatureMap, pose: &Pose) -> f64 {
    let (ab, ba) = agreement_both_ways(a, b, map_a, map_b, pose);
    select::score(&ab, &ba)
}
