//! Pose error metrics of the paper's protocol (DESIGN.md §6).

use nalgebra::Vector3;

use super::Pose;

/// `acos(clamp((trace(R R*^T) - 1) / 2))` in degrees.
pub fn rotation_error_deg(estimate: &Pose, truth: &Pose) -> f64 {
    let c = ((estimate.r * truth.r.transpose()).trace() - 1.0) / 2.0;
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// `||t - t* + (R - R*) c||` with `c` the centroid of scan A's observed points: the distance by
/// which the estimate misplaces scan A's centre, which does not depend on where A's camera is.
pub fn translation_error(estimate: &Pose, truth: &Pose, centroid_a: &Vector3<f64>) -> f64 {
    (estimate.t - truth.t + (estimate.r - truth.r) * centroid_a).norm()
}

/// The mean of camera-frame points (the origin when there are none): the centroid `c` of the
/// translation error.
pub fn centroid(points: &[glam::Vec3]) -> Vector3<f64> {
    let sum = points.iter().fold(Vector3::zeros(), |acc, p| {
        acc + Vector3::new(p.x as f64, p.y as f64, p.z as f64)
    });
    sum / points.len().max(1) as f64
}
