use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

use crate::error::{Error, Result};
use crate::limits::MAX_TRANSLATION_M;

/// A rigid transform that maps a point of scan A's camera frame into scan B's:
/// `p_B = r * p_A + t`. With camera-to-world matrices `M_A`, `M_B` it is `M_B^-1 M_A`
/// (see [`Pose::between_cameras`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation.
    pub r: Matrix3<f64>,
    /// Translation, metres.
    pub t: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// No motion.
    pub fn identity() -> Self {
        Pose {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// From a rotation and a translation.
    pub fn new(r: Matrix3<f64>, t: Vector3<f64>) -> Self {
        Pose { r, t }
    }

    /// The pose that maps A's camera frame into B's, from their camera-to-world matrices.
    pub fn between_cameras(cam_a_to_world: &Pose, cam_b_to_world: &Pose) -> Pose {
        cam_b_to_world.inverse().compose(cam_a_to_world)
    }

    /// `self ∘ first`: apply `first`, then `self`.
    pub fn compose(&self, first: &Pose) -> Pose {
        Pose {
            r: self.r * first.r,
            t: self.r * first.t + self.t,
        }
    }

    /// The pose that undoes this one.
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// `R p + t`.
    pub fn apply_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }

    /// Normals (directions) rotate and do not translate.
    pub fn apply_normal(&self, n: &Vector3<f64>) -> Vector3<f64> {
        self.r * n
    }

    /// 4x4 homogeneous matrix, row-major: `m[row][col]`.
    pub fn to_matrix4(&self) -> [[f64; 4]; 4] {
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().enumerate().take(3) {
            for (j, v) in row.iter_mut().enumerate().take(3) {
                *v = self.r[(i, j)];
            }
            row[3] = self.t[i];
        }
        m[3][3] = 1.0;
        m
    }

    /// From a row-major 4x4 matrix. Fails unless it is rigid: last row (0,0,0,1), rotation
    /// orthonormal with determinant +1 within `1e-3` (ground-truth files carry ~1e-7 noise);
    /// a rotation off by more than rounding is re-orthonormalised, an exact one kept bit for bit
    /// (so that poses survive JSON round trips unchanged).
    pub fn from_matrix4(m: &[[f64; 4]; 4]) -> Result<Pose> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::BadInput("pose matrix has non-finite entries".into()));
        }
        let last = m[3];
        if last[0].abs() > 1e-6
            || last[1].abs() > 1e-6
            || last[2].abs() > 1e-6
            || (last[3] - 1.0).abs() > 1e-6
        {
            return Err(Error::BadInput(format!(
                "pose matrix last row is {last:?}, expected [0, 0, 0, 1]"
            )));
        }
        check_translation(&[m[0][3], m[1][3], m[2][3]])?;
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        if off > 1e-3 || r.determinant() < 0.0 {
            return Err(Error::BadInput(format!(
                "pose rotation is not a rotation (|R^T R - I| = {off:.2e}, det = {:.3})",
                r.determinant()
            )));
        }
        Ok(Pose {
            r: if off > 1e-12 { orthonormalize(&r) } else { r },
            t: Vector3::new(m[0][3], m[1][3], m[2][3]),
        })
    }

    /// From a unit quaternion (w, x, y, z) and a translation; the quaternion is normalised.
    pub fn from_quaternion(wxyz: [f64; 4], t: [f64; 3]) -> Result<Pose> {
        let q = nalgebra::Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
        let norm = q.norm();
        if !norm.is_finite() || norm < 1e-9 {
            return Err(Error::BadInput(format!(
                "quaternion {wxyz:?} has no direction"
            )));
        }
        check_translation(&t)?;
        let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
        Ok(Pose {
            r: *r.matrix(),
            t: Vector3::from(t),
        })
    }

    /// The rotation as a unit quaternion (w, x, y, z) with w >= 0.
    pub fn quaternion(&self) -> [f64; 4] {
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.r));
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    /// Rotation by `angle` radians about `axis` (normalised here), then translation `t`.
    pub fn from_axis_angle(axis: Vector3<f64>, angle: f64, t: Vector3<f64>) -> Pose {
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        Pose { r: *r.matrix(), t }
    }

    /// As a homogeneous 4x4 matrix.
    pub fn to_matrix4_nalgebra(&self) -> Matrix4<f64> {
        let m = self.to_matrix4();
        Matrix4::from_fn(|i, j| m[i][j])
    }
}

/// Refuses a translation with a component that is not finite or beyond the limit.
fn check_translation(t: &[f64; 3]) -> Result<()> {
    match t
        .iter()
        .find(|v| !v.is_finite() || v.abs() > MAX_TRANSLATION_M)
    {
        Some(v) => Err(Error::BadInput(format!(
            "pose translation {v:e} m is not finite or beyond the {MAX_TRANSLATION_M} m relpose accepts"
        ))),
        None => Ok(()),
    }
}

/// The nearest rotation to `m` (polar decomposition by SVD).
pub(crate) fn orthonormalize(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// Serialised as the 4x4 row-major matrix plus the convention in words, so that a JSON file
/// read by a person says what it holds.
impl serde::Serialize for Pose {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("Pose", 3)?;
        st.serialize_field("matrix", &self.to_matrix4())?;
        st.serialize_field("quaternion_wxyz", &self.quaternion())?;
        st.serialize_field(
            "convention",
            "maps points of scan A's camera frame (OpenCV: x right, y down, z forward, metres) into scan B's: p_B = R p_A + t",
        )?;
        st.end()
    }
}

impl<'de> serde::Deserialize<'de> for Pose {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        struct Raw {
            matrix: [[f64; 4]; 4],
            /// Written beside the matrix for people; when present it must say the same.
            quaternion_wxyz: Option<[f64; 4]>,
        }
        let raw = Raw::deserialize(d)?;
        let pose = Pose::from_matrix4(&raw.matrix).map_err(serde::de::Error::custom)?;
        if let Some(q) = raw.quaternion_wxyz {
            let other = Pose::from_quaternion(q, [0.0; 3]).map_err(serde::de::Error::custom)?;
            let deg = super::rotation_error_deg(&other, &pose);
            if deg > 0.05 {
                return Err(serde::de::Error::custom(format!(
                    "quaternion_wxyz {q:?} is {deg:.2}° from the matrix's rotation"
                )));
            }
        }
        Ok(pose)
    }
}
