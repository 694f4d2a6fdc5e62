//! Cube-map geometry (DESIGN.md §3).
//!
//! Four side faces, no floor or ceiling, each a 90°x90° pinhole view of `s x s` pixels with
//! focal length `s/2` and principal point `s/2`, where pixel `u` covers `[u, u+1)` (its centre
//! is `u + 0.5`). The panorama is `s` rows by `4s` columns, faces left to right:
//!
//! | face | looks along | image right is |
//! |------|-------------|----------------|
//! | 0    | -x (left)   | +z             |
//! | 1    | +z (the scan's own view) | +x |
//! | 2    | +x (right)  | -z             |
//! | 3    | -z (back)   | -x             |
//!
//! Face k is the camera frame turned about its y axis (down) by `(k - 1) * 90°`, so y is down on
//! every face and the right edge of face 3 continues into the left edge of face 0.
//! `shaders/include/cube.wgsl` mirrors these functions for the kernels.

use glam::{Mat3, Vec3};

/// One face of the cube map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CubeFace(pub u32);

/// The four side faces, in panorama order.
pub const FACES: [CubeFace; 4] = [CubeFace(0), CubeFace(1), CubeFace(2), CubeFace(3)];

impl CubeFace {
    /// Rotation whose columns are the face's x, y, z axes in the camera frame:
    /// `camera_dir = rotation() * face_dir`.
    pub fn rotation(self) -> Mat3 {
        let (sin, cos) = match self.0 {
            0 => (-1.0, 0.0),
            1 => (0.0, 1.0),
            2 => (1.0, 0.0),
            3 => (0.0, -1.0),
            k => panic!("cube face {k} does not exist (0..4)"),
        };
        Mat3::from_cols(Vec3::new(cos, 0.0, -sin), Vec3::Y, Vec3::new(sin, 0.0, cos))
    }

    /// The face's optical axis in the camera frame.
    pub fn axis(self) -> Vec3 {
        self.rotation().z_axis
    }
}

/// Ray through the continuous face coordinate (u, v), in the camera frame, scaled so that its
/// component along the face's axis is 1: `point = depth * ray` for z-depth `depth`.
pub fn face_ray(face: CubeFace, u: f32, v: f32, s: u32) -> Vec3 {
    let half = s as f32 * 0.5;
    face.rotation() * Vec3::new((u - half) / half, (v - half) / half, 1.0)
}

/// The face the scan observes: its own camera's view.
pub(crate) const FRONT: CubeFace = CubeFace(1);

/// The face of panorama pixel `index` (row-major, `4s` columns).
pub(crate) fn pixel_face(index: usize, s: u32) -> CubeFace {
    CubeFace((index as u32 % (4 * s)) / s)
}

/// The camera-frame points of the panorama pixels that `keep` picks, at their depths.
pub(crate) fn points_where(depth: &[f32], s: u32, keep: impl Fn(usize) -> bool) -> Vec<Vec3> {
    let w = 4 * s;
    (0..depth.len())
        .filter(|&i| keep(i))
        .map(|i| pixel_point(i as u32 % w, i as u32 / w, depth[i], s))
        .collect()
}

/// What every panorama of the crate is: faces of `size` pixels and a z-depth per pixel (0 =
/// none). The scan, its warp into another cube map, the network's completion, the matcher's
/// feature map and a rendered view implement it, so that their pixel geometry is written once.
pub trait CubeMap {
    /// Face size s.
    fn size(&self) -> u32;
    /// Depth per pixel, metres (0 = none).
    fn depth(&self) -> &[f32];

    /// Pixels of the panorama, `4 s^2`.
    fn pixels(&self) -> usize {
        (4 * self.size() * self.size()) as usize
    }

    /// The face of pixel `i`.
    fn face_of(&self, i: usize) -> CubeFace {
        pixel_face(i, self.size())
    }

    /// The camera-frame point of pixel `i` at its depth.
    fn point(&self, i: usize) -> Vec3 {
        let s = self.size();
        pixel_point(i as u32 % (4 * s), i as u32 / (4 * s), self.depth()[i], s)
    }

    /// The camera-frame points of the pixels that `keep` picks.
    fn points_where(&self, keep: impl Fn(usize) -> bool) -> Vec<Vec3>
    where
        Self: Sized,
    {
        points_where(self.depth(), self.size(), keep)
    }
}

/// Ray through the centre of panorama pixel (column, row); column in `0..4s`.
pub fn pixel_ray(column: u32, row: u32, s: u32) -> Vec3 {
    let face = CubeFace(column / s);
    face_ray(face, (column % s) as f32 + 0.5, row as f32 + 0.5, s)
}

/// The 3D point seen at panorama pixel (column, row) with z-depth `depth` along its face's axis.
pub fn pixel_point(column: u32, row: u32, depth: f32, s: u32) -> Vec3 {
    pixel_ray(column, row, s) * depth
}

/// Where a point of the camera frame lands on the cube map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubeHit {
    /// The face it lands on.
    pub face: CubeFace,
    /// Continuous face coordinates in `[0, s]` (pixel index = floor).
    pub u: f32,
    /// Continuous row coordinate in `[0, s]`.
    pub v: f32,
    /// z-depth along the face's axis.
    pub depth: f32,
}

impl CubeHit {
    /// Panorama pixel (column, row), clamped into the face.
    pub fn pixel(&self, s: u32) -> (u32, u32) {
        let clamp = |x: f32| (x.floor().max(0.0) as u32).min(s - 1);
        (self.face.0 * s + clamp(self.u), clamp(self.v))
    }
}

/// Project a camera-frame point onto the cube map. The face is the one whose axis the point is
/// most aligned with; a point exactly on a seam goes to the face on the seam's left in the
/// panorama (0 at 0|1, 1 at 1|2, 2 at 2|3, and 3 at the wrap 3|0);
/// `None` when the point is at the origin or above/below the faces (no floor or ceiling).
pub fn project(p: Vec3, s: u32) -> Option<CubeHit> {
    if !p.is_finite() {
        return None;
    }
    let face = if p.x.abs() > p.z.abs() {
        if p.x < 0.0 { CubeFace(0) } else { CubeFace(2) }
    } else if p.z >= 0.0 {
        if p.x < 0.0 && p.x.abs() == p.z {
            CubeFace(0)
        } else {
            CubeFace(1)
        }
    } else if p.x > 0.0 && p.x.abs() == p.z.abs() {
        CubeFace(2)
    } else {
        CubeFace(3)
    };
    let q = face.rotation().transpose() * p;
    if q.z <= 0.0 || q.y.abs() > q.z {
        return None;
    }
    let half = s as f32 * 0.5;
    Some(CubeHit {
        face,
        u: half + half * q.x / q.z,
        v: half + half * q.y / q.z,
        depth: q.z,
    })
}
