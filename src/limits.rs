//! Every limit on what relpose reads, stated once (README "Limits" lists them). Each is checked
//! where the value is read, before anything is allocated for it, and a breach is an error that
//! names the file and the field.

// Images (colour and depth frames, dataset views).
/// Sides of an image, in pixels.
pub const MIN_IMAGE_SIDE: u32 = 16;
/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: u32 = 8192;
/// Pixels of one image (2048 x 2048, 2560 x 1600): a frame's resampling keeps 24 bytes per
/// pixel in one GPU buffer, which must stay within the 128 MiB a storage binding may hold on
/// every adapter (wgpu's default limit). Larger frames are refused; downscale them first.
pub(crate) const MAX_IMAGE_PIXELS: u64 = 2048 * 2048;
/// Bytes of one image file (PNG, JPEG, EXR).
pub(crate) const MAX_IMAGE_FILE_BYTES: u64 = 512 << 20;

// Depth and geometry.
/// Depth readings outside this range (metres) are treated as holes, as a sensor reports them.
pub(crate) const MIN_DEPTH_M: f64 = 0.05;
pub(crate) const MAX_DEPTH_M: f64 = 100.0;
/// A frame needs at least this share of its pixels with a depth reading in range.
pub(crate) const MIN_DEPTH_SHARE: f64 = 0.01;
/// Largest translation (metres, per axis) of a pose read from a file.
pub(crate) const MAX_TRANSLATION_M: f64 = 1.0e4;
/// A camera's field of view on either axis, in degrees, that intrinsics must give.
pub(crate) const MIN_FOV_DEG: f64 = 5.0;
pub(crate) const MAX_FOV_DEG: f64 = 170.0;

// Cube maps and pictures.
/// Cube-map face size s (even).
pub const MIN_FACE: u32 = 8;
/// Largest face size accepted.
pub const MAX_FACE: u32 = 1024;
/// Sides of a picture relpose writes (sheets, previews): `--scale` is checked against it.
pub(crate) const MAX_PICTURE_SIDE: u64 = 16384;

// Text and binary files.
/// Small text files: intrinsics, poses, pipeline parameters.
pub(crate) const MAX_TEXT_BYTES: u64 = 1 << 20;
/// A room manifest.
pub(crate) const MAX_MANIFEST_BYTES: u64 = 64 << 20;
/// Pair lists (JSON or JSON Lines), results files and TUM list files.
pub(crate) const MAX_LIST_BYTES: u64 = 1 << 30;
/// One line of a JSON Lines pair list.
pub(crate) const MAX_LINE_BYTES: usize = 1 << 20;
/// A weights file or checkpoint.
pub(crate) const MAX_WEIGHTS_BYTES: u64 = 2 << 30;

// Counts.
/// Pairs in one pair list.
pub const MAX_PAIRS: usize = 10_000_000;
/// Frames `relpose pairs` compares, every two of them (19,900 pairs at most: about a minute
/// on this 2-core machine).
pub const MAX_PAIR_FRAMES: usize = 200;
/// Views listed by one room manifest.
pub(crate) const MAX_VIEWS_PER_ROOM: usize = 10_000;
/// View pairs in one training batch.
pub const MAX_PAIRS_PER_BATCH: usize = 16;
/// Keypoints per scan a matcher may ask for (detected, and random ones).
pub const MAX_KEYPOINTS: usize = 4_000;
/// Candidate correspondences kept for the consistency matrix, the best by descriptor distance
/// (its n x n f32 entries stay within one GPU storage binding; the shipped parameters give at
/// most 2 per keypoint, under 2000).
pub(crate) const MAX_CANDIDATES: usize = 4_096;
/// Power iterations of the spectral step.
pub const MAX_POWER_ITERATIONS: usize = 1_000;
/// Recurrent steps of the pipeline, and sets of g's in a parameter file.
pub(crate) const MAX_STEPS: usize = 16;
/// Alternations of spectral matching and robust fitting, and IRLS rounds.
pub const MAX_ALTERNATIONS: usize = 20;
/// Power iterations of one matching, over all its alternations (about 15 s on this project's
/// 2-core machine with 2000 candidates).
pub(crate) const MAX_POWER_WORK: usize = 5_000;
