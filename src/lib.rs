//! relpose: the rigid pose between two RGB-D scans of a room, even when they barely overlap,
//! by scene completion and spectral matching (Yang et al., CVPR 2019), on the GPU via wgpu.
//!
//! Pose convention: a [`Pose`] maps points of scan A's camera frame (OpenCV: x right, y down,
//! z forward, metres) into scan B's: `p_B = R p_A + t`.
//!
//! # Example
//!
//! Align the two shipped sample frames with the shipped model on a device the host
//! application made (this is README's example; a test keeps the two the same):
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! # let instance =
//! #     wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
//! # let adapter =
//! #     pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))?;
//! # let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
//! #     required_limits: adapter.limits(),
//! #     ..Default::default()
//! # }))?;
//! # std::env::set_current_dir(env!("CARGO_MANIFEST_DIR"))?;
//! use relpose::pipeline::shipped;
//! let gpu = relpose::Gpu::from_device(device.clone(), queue.clone()); // or relpose::Gpu::new()?
//! // Both shipped models and their parameters, aligning as `relpose align` does: the sensor model
//! // for sensor frames, the matcher's kernels on the GPU or, on a CPU adapter (lavapipe), their
//! // Rust twins. `Aligner::new` builds one from your own model and parameters.
//! let models = shipped::Models::load()?;
//! let aligner = models.aligner(Some(&gpu))?;
//! let frame_a = relpose::scan::load_7scenes("assets/sample/frame-000010".as_ref())?;
//! let frame_b = relpose::scan::load_7scenes("assets/sample/frame-000050".as_ref())?;
//! let a = relpose::Scan::from_frame(&frame_a, 64, relpose::Compute::Gpu(&gpu))?;
//! let b = relpose::Scan::from_frame(&frame_b, 64, relpose::Compute::Gpu(&gpu))?;
//! let result = aligner.align(&a, &b)?;   // result.pose maps A's camera frame into B's
//! # assert!(result.pose.r.iter().all(|v| v.is_finite()));
//! # assert!(result.probability.is_some_and(|p| p > 0.0 && p < 1.0));
//! # Ok(())
//! # }
//! ```

// Everything public is documented; CI (clippy -D warnings) holds it there.
#![warn(missing_docs)]

pub mod error;
pub mod eval;
pub mod geom;
pub mod gpu;
pub mod net;
pub mod pose;
pub mod rng;

pub mod files;
pub mod limits;
pub mod par;
pub mod pipeline;
pub mod scan;
mod scratch;
pub mod simd;
pub mod synth;
pub mod warp;

pub use error::{Error, Result};
pub use geom::Pose;
pub use gpu::{Compute, Gpu};
pub use pipeline::{AlignOptions, Aligner, Alignment};
pub use scan::{Frame, Scan};
