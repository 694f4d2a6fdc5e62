//! relpose: the rigid pose between two RGB-D scans of a room, even when they barely overlap,
//! by scene completion and spectral matching (Yang et al., CVPR 2019), on the GPU via wgpu.
//!
//! Pose convention: a [`Pose`] maps points of scan A's camera frame (OpenCV: x right, y down,
//! z forward, metres) into scan B's: `p_B = R p_A + t`.

pub mod error;
pub mod eval;
pub mod geom;
pub mod gpu;
pub mod net;
pub mod pose;
pub mod rng;

pub mod files;
pub mod limits;
pub mod pipeline;
pub mod scan;
pub mod synth;
pub mod warp;

pub use error::{Error, Result};
pub use geom::Pose;
pub use gpu::{Compute, Gpu};
pub use pipeline::{AlignOptions, Aligner, Alignment};
pub use scan::{Frame, Scan};
