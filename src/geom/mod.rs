//! Geometry conventions, written once (DESIGN.md §3).
//!
//! - Camera frame: OpenCV. x right, y down, z forward, metres.
//! - [`Pose`] maps a point of scan A's camera frame into scan B's: `p_B = R p_A + t`.
//! - Cube map: 4 side faces of `s x s` pixels, see [`cube`].

pub mod bucket;
pub mod cube;
pub mod distortion;
pub mod fpfh;
pub(crate) mod horn;
pub mod metrics;
pub mod nearest;
pub mod overlap;
mod pose;

pub use bucket::Bucket;
pub use cube::{CubeFace, FACES};
pub use horn::{HornInput, fit_rigid, least_turn};
pub use metrics::{rotation_error_deg, translation_error};
pub use pose::Pose;

/// Pinhole intrinsics in the OpenCV convention: pixel (i, j) has its centre at (i, j).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}
