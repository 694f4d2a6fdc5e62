//! Weighted rigid fit of points and normals (Horn / Kabsch), DESIGN.md §4.5:
//! centroids with weights w; `M = Σ w (p2 - c2)(p1 - c1)^T + mu Σ w n2 n1^T`; `M = U S V^T`;
//! `R = U diag(1, 1, det(U V^T)) V^T`; `t = c2 - R c1`.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use super::Pose;
use crate::error::{Error, Result};

/// Correspondences for [`fit_rigid`]: `p1[i]` (scan A) corresponds to `p2[i]` (scan B).
/// `n1`, `n2` may be empty (no normal term) or as long as the points.
pub struct HornInput<'a> {
    /// Points of scan A.
    pub p1: &'a [Vector3<f64>],
    /// Their partners in scan B.
    pub p2: &'a [Vector3<f64>],
    /// Normals of A's points (or empty).
    pub n1: &'a [Vector3<f64>],
    /// Normals of B's points (or empty).
    pub n2: &'a [Vector3<f64>],
    /// A weight per correspondence.
    pub weights: &'a [f64],
    /// Weight of the normal term (0 = points only).
    pub mu: f64,
}

/// The pose minimising `Σ w (|R p1 + t - p2|² + mu |R n1 - n2|²)`, mapping A's points onto B's.
/// Fails (never returns NaN) when fewer than 3 correspondences have positive weight, when the
/// inputs are not finite or of unequal length, or when the rotation is not unique (points on one
/// line without normals that fix the roll about it, or all points equal).
pub fn fit_rigid(input: &HornInput) -> Result<Pose> {
    let n = input.p1.len();
    let with_normals = input.mu > 0.0 && !input.n1.is_empty();
    if input.p2.len() != n || input.weights.len() != n {
        return Err(Error::BadInput(format!(
            "fit_rigid: {} points in A, {} in B, {} weights",
            n,
            input.p2.len(),
            input.weights.len()
        )));
    }
    if with_normals && (input.n1.len() != n || input.n2.len() != n) {
        return Err(Error::BadInput(
            "fit_rigid: normals and points differ in number".into(),
        ));
    }
    let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
    if !input.p1.iter().chain(input.p2).all(finite)
        || !input.weights.iter().all(|w| w.is_finite() && *w >= 0.0)
        || (with_normals && !input.n1.iter().chain(input.n2).all(finite))
    {
        return Err(Error::BadInput(
            "fit_rigid: non-finite point or normal, or a negative weight".into(),
        ));
    }
    let used = input.weights.iter().filter(|w| **w > 0.0).count();
    if used < 3 {
        return Err(Error::Degenerate(format!(
            "{used} correspondences with positive weight; a rigid fit needs 3"
        )));
    }
    let total: f64 = input.weights.iter().sum();
    let mut c1 = Vector3::zeros();
    let mut c2 = Vector3::zeros();
    for i in 0..n {
        c1 += input.weights[i] * input.p1[i];
        c2 += input.weights[i] * input.p2[i];
    }
    c1 /= total;
    c2 /= total;
    let mut m = Matrix3::zeros();
    let mut spread = 0.0;
    for i in 0..n {
        let w = input.weights[i] / total;
        let (d1, d2) = (input.p1[i] - c1, input.p2[i] - c2);
        m += w * d2 * d1.transpose();
        spread += w * (d1.norm_squared() + d2.norm_squared());
        if with_normals {
            m += input.mu * w * input.n2[i] * input.n1[i].transpose();
        }
    }
    let scale = spread + if with_normals { 2.0 * input.mu } else { 0.0 };
    if scale <= 1e-18 {
        return Err(Error::Degenerate(
            "all points coincide and there are no normals".into(),
        ));
    }
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    // The rotation is unique iff M has rank >= 2; compare with the data's own scale.
    if sv[1] <= 1e-9 * scale {
        return Err(Error::Degenerate(format!(
            "rotation is not determined: singular values of M are {:.3e}, {:.3e}, {:.3e} \
             (points on a line or a single point)",
            sv[0], sv[1], sv[2]
        )));
    }
    let d = (u * vt).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt;
    let t = c2 - r * c1;
    Ok(Pose { r, t })
}

/// The least rotation taking unit vector `from` onto unit vector `to` (a half turn about an axis
/// across them where they are opposite).
pub fn least_turn(from: &Vector3<f64>, to: &Vector3<f64>) -> Matrix3<f64> {
    let cross = from.cross(to);
    // atan2 keeps the angle finite where acos of a rounded dot product would not be.
    let angle = cross.norm().atan2(from.dot(to));
    let axis = match cross.try_normalize(1e-12) {
        Some(axis) => axis,
        None if angle < 1.0 => return Matrix3::identity(),
        None => from
            .cross(&Vector3::x())
            .try_normalize(1e-6)
            .unwrap_or_else(|| from.cross(&Vector3::y()).normalize()),
    };
    *Rotation3::from_axis_angle(&Unit::new_unchecked(axis), angle).matrix()
}
