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
//! let gpu = relpose::Gpu::from_device(device.clone(), queue.clone()); // or relpose::Gpu::new()?
//! // What `relpose align` runs: both shipped models and their parameters (the sensor model for
//! // sensor frames), the matcher's kernels on the GPU or, on a CPU adapter (lavapipe), their
//! // Rust twins. It owns all of it: keep it in your own state. `AlignerBuilder` chooses otherwise.
//! let aligner = relpose::Aligner::shipped(Some(&gpu))?;
//! let a = relpose::scan::load_7scenes("assets/sample/frame-000010".as_ref())?;
//! let b = relpose::scan::load_7scenes("assets/sample/frame-000050".as_ref())?;
//! let result = aligner.align_frames(&a, &b)?; // result.pose maps A's camera frame into B's
//! // Or by name, as the command line takes them: aligner.align_specs("DIR/frame-000010", "tum=DIR,index=5")
//! # let truth = relpose::Pose::between_cameras(&a.camera_to_world.unwrap(), &b.camera_to_world.unwrap());
//! # assert!(relpose::geom::rotation_error_deg(&result.pose, &truth) < 1.0);
//! # assert!(result.probability.is_some_and(|p| p > 0.5 && p <= 1.0));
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
pub mod gemm;
pub mod kernel_table;
pub mod limits;
pub mod par;
pub mod pipeline;
pub mod scan;
mod scratch;
pub mod simd;
pub mod synth;
#[cfg(feature = "train")]
pub mod train;
pub mod warp;

pub use error::{Error, Result};
pub use geom::Pose;
pub use gpu::{Compute, Gpu};
pub use pipeline::{AlignOptions, Aligner, AlignerBuilder, Alignment};
pub use scan::{Frame, Scan};
