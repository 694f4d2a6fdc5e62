//! Scans: a raw pinhole RGB-D [`Frame`] as loaded from disk, and the [`Scan`] the method works
//! on, a 4-face cube-map panorama (DESIGN.md §3) with the frame resampled into face 1.

pub mod dataset;
mod load;
pub(crate) mod normals;
pub(crate) mod resample;
pub mod sheet;
mod undistort;
pub mod view;

pub use load::{
    FrameSource, SEVEN_SCENES_FILES, TUM_DEFAULT_INTRINSICS, TUM_MAX_DT, TumEntry, decode_depth,
    load_7scenes, load_generic, load_tum, tum_entries,
};
pub use normals::{depth_jump, normals_cpu, normals_gpu, normals_gpu_into};
pub use resample::{resample_cpu, resample_gpu, resample_gpu_into, taps_for};

use std::path::PathBuf;

use crate::error::{Error, Result};
use crate::geom::{Intrinsics, Pose};
use crate::limits::{MAX_DEPTH_M, MAX_FOV_DEG, MIN_DEPTH_M, MIN_DEPTH_SHARE, MIN_FOV_DEG};

pub use crate::gpu::Compute;

/// A pinhole RGB-D frame: colour and depth registered to the same `width x height` grid and
/// intrinsics.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Metres along the optical axis, row-major; 0 = no reading.
    pub depth: Vec<f32>,
    /// Colour per pixel, row-major.
    pub color: Vec<[u8; 3]>,
    /// Camera-to-world, when the source has ground truth.
    pub camera_to_world: Option<Pose>,
    /// The file the frame came from, for messages.
    pub source: PathBuf,
}

impl Frame {
    /// Checks a frame assembled by hand or by a loader: sizes agree, intrinsics are usable,
    /// depth is 0 or in the plausible range, with enough readings.
    pub fn validate(&self) -> Result<()> {
        let bad = |p: String| Err(Error::bad_file(&self.source, p));
        let n = self.width * self.height;
        if self.depth.len() != n || self.color.len() != n {
            return bad(format!(
                "{}x{} frame with {} depth and {} colour values",
                self.width,
                self.height,
                self.depth.len(),
                self.color.len()
            ));
        }
        check_intrinsics(&self.intrinsics, self.width, self.height)
            .map_err(|p| Error::bad_file(&self.source, p))?;
        let (lo, hi) = (MIN_DEPTH_M as f32, MAX_DEPTH_M as f32);
        if let Some(i) = self
            .depth
            .iter()
            .position(|d| !(*d == 0.0 || (lo..=hi).contains(d)))
        {
            return bad(format!(
                "depth at pixel ({}, {}) is {}; a reading is 0 (none) or {MIN_DEPTH_M} to {MAX_DEPTH_M} m",
                i % self.width,
                i / self.width,
                self.depth[i]
            ));
        }
        let readings = self.depth.iter().filter(|d| **d > 0.0).count();
        if (readings as f64) < MIN_DEPTH_SHARE * n as f64 {
            return bad(format!(
                "only {readings} of {n} pixels have a depth reading from {MIN_DEPTH_M} to {MAX_DEPTH_M} m \
                 (at least {:.0}% needed; is the depth scale right?)",
                100.0 * MIN_DEPTH_SHARE
            ));
        }
        Ok(())
    }

    /// A warning when the median depth reading is implausible for a room (over 10 m or under
    /// 0.2 m), with the scale factor that would make it typical (2.5 m): the usual cause is a
    /// wrong depth scale (TUM's 5000 per metre read as 1000, say).
    pub fn depth_warning(&self) -> Option<String> {
        let mut readings: Vec<f32> = self.depth.iter().copied().filter(|d| *d > 0.0).collect();
        if readings.is_empty() {
            return None;
        }
        let mid = readings.len() / 2;
        let median = *readings.select_nth_unstable_by(mid, f32::total_cmp).1 as f64;
        if (0.2..=10.0).contains(&median) {
            return None;
        }
        let factor = median / 2.5;
        let change = if factor > 1.0 {
            format!("a depth scale {factor:.0} times as large")
        } else {
            format!("a depth scale {:.0} times smaller", 1.0 / factor)
        };
        Some(format!(
            "the median depth is {median:.2} m, implausible for a room (0.2 to 10 m): is the \
             depth scale right? With {change} (`scale=` in a colour + depth scan name) it \
             would be 2.5 m"
        ))
    }

    /// Pixel (u, v) back-projected into the camera frame (OpenCV axes, metres), if it has a
    /// reading.
    pub(crate) fn camera_point(&self, u: usize, v: usize) -> Option<nalgebra::Vector3<f64>> {
        let z = self.depth[v * self.width + u] as f64;
        let k = &self.intrinsics;
        (z > 0.0).then(|| {
            nalgebra::Vector3::new(
                (u as f64 - k.cx) * z / k.fx,
                (v as f64 - k.cy) * z / k.fy,
                z,
            )
        })
    }

    /// Turns readings outside the plausible range (relpose::limits) into holes, as a sensor
    /// reports them; the loaders call it before [`Frame::validate`].
    pub(crate) fn drop_implausible_depth(&mut self) {
        let (lo, hi) = (MIN_DEPTH_M as f32, MAX_DEPTH_M as f32);
        for d in &mut self.depth {
            if d.is_finite() && *d > 0.0 && !(lo..=hi).contains(d) {
                *d = 0.0;
            }
        }
    }
}

/// A colour in [0, 1] as 8-bit RGB (clamped, rounded).
pub fn rgb8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Checks pinhole intrinsics for a `width x height` image: finite, a field of view on both
/// axes within the limits, the principal point on the image. The problem in words otherwise.
pub(crate) fn check_intrinsics(
    k: &Intrinsics,
    width: usize,
    height: usize,
) -> std::result::Result<(), String> {
    let values = [k.fx, k.fy, k.cx, k.cy];
    if values.iter().any(|v| !v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(format!(
            "intrinsics {k:?}: fx and fy must be positive, all four finite"
        ));
    }
    let fov = |f: f64, side: usize| 2.0 * (side as f64 / (2.0 * f)).atan().to_degrees();
    for (axis, f, side) in [("horizontal", k.fx, width), ("vertical", k.fy, height)] {
        let deg = fov(f, side);
        if !(MIN_FOV_DEG..=MAX_FOV_DEG).contains(&deg) {
            return Err(format!(
                "intrinsics {k:?} give a {axis} field of view of {deg:.3}° for {width}x{height} \
                 pixels; relpose accepts {MIN_FOV_DEG}° to {MAX_FOV_DEG}°"
            ));
        }
    }
    if !(0.0..=width as f64).contains(&k.cx) || !(0.0..=height as f64).contains(&k.cy) {
        return Err(format!(
            "intrinsics {k:?}: the principal point is off the {width}x{height} image"
        ));
    }
    Ok(())
}

/// A scan as the method sees it: an `s x 4s` panorama, row-major (row, then column 0..4s).
#[derive(Clone, Debug)]
pub struct Scan {
    /// Face size s.
    pub size: u32,
    /// RGB in [0, 1].
    pub color: Vec<[f32; 3]>,
    /// z-depth along each pixel's face axis, metres; 0 = unknown.
    pub depth: Vec<f32>,
    /// Unit normal in the scan's camera frame, facing the camera; (0, 0, 0) = unknown.
    pub normal: Vec<[f32; 3]>,
    /// Class index (DESIGN.md §3), 255 = unknown.
    pub semantic: Vec<u8>,
    /// 1 where depth was observed.
    pub mask: Vec<u8>,
    /// Keypoints found on the sensor image at its own resolution, as panorama pixels with
    /// depth, strongest first (empty for a synthetic view of the whole face, whose face DoG
    /// is already at full resolution).
    pub keypoints: Vec<u32>,
    /// Where the camera was (ground truth), if the source says.
    pub camera_to_world: Option<Pose>,
    /// The file or view it came from, for messages.
    pub source: PathBuf,
}

/// Most sensor keypoints a scan keeps: what the shipped matchers take (their `max_keypoints`;
/// 300 and 400 were no better on val pairs, assets/model/README.md). The depth image and its
/// DoG are only made while the grey image's keypoints leave room, which on the sample frames
/// they do not (267 and 274 found): a larger budget made both for keypoints no matcher read.
pub(crate) const SENSOR_KEYPOINTS: usize = 200;
/// SIFT's contrast threshold for the sensor image's DoG.
pub(crate) const SENSOR_CONTRAST: f32 = 0.02;

/// Face sizes accepted for scans.
pub use crate::limits::{MAX_FACE, MIN_FACE};

/// An error unless `size` is an even face size in [`MIN_FACE`, `MAX_FACE`].
pub fn check_face_size(size: u32) -> Result<()> {
    face_size_problem(size).map_or(Ok(()), |p| Err(Error::BadInput(p)))
}

/// What is wrong with a face size, if anything (for messages that name a file).
pub(crate) fn face_size_problem(size: u32) -> Option<String> {
    (!(MIN_FACE..=MAX_FACE).contains(&size) || size % 2 != 0)
        .then(|| format!("face size {size}: expected an even number from {MIN_FACE} to {MAX_FACE}"))
}

/// The panorama pixel of face 1 (face size `size`) that the centre of sensor pixel (u, v)
/// falls on, nearest, for a pinhole camera with intrinsics `k` looking along face 1's axis;
/// `None` outside the face.
pub(crate) fn face_pixel(k: &Intrinsics, u: usize, v: usize, size: u32) -> Option<usize> {
    let s = size as usize;
    let half = 0.5 * s as f64;
    let x = (u as f64 + 0.5 - k.cx) / k.fx;
    let y = (v as f64 + 0.5 - k.cy) / k.fy;
    let (fu, fv) = (half * (1.0 + x), half * (1.0 + y));
    if !(0.0..s as f64).contains(&fu) || !(0.0..s as f64).contains(&fv) {
        return None;
    }
    Some(fv as usize * 4 * s + s + fu as usize)
}

/// DoG keypoints of a frame at the sensor's resolution (a Kinect frame covers about 40 x 30
/// pixels of a 64-pixel face, where the face's own DoG finds a handful), mapped to the
/// face-1 pixels they fall on, strongest first: those of its grey image, then, while there
/// is room, those of its depth (a bare wall's furniture corners, where colour finds none).
/// Colour leads because alternating the two was no better on val pairs (assets/model/
/// README.md). Pixels without depth are dropped, repeats kept once.
fn sensor_keypoints(frame: &Frame, size: u32, depth: &[f32], compute: Compute) -> Result<Vec<u32>> {
    let (w, h) = (frame.width, frame.height);
    let dog = |image: &[f32]| {
        crate::pose::keypoints::dog_keypoints(
            compute,
            image,
            w,
            h,
            SENSOR_CONTRAST,
            4 * SENSOR_KEYPOINTS,
        )
    };
    let grey: Vec<f32> = frame
        .color
        .iter()
        .map(|c| (c[0] as f32 + c[1] as f32 + c[2] as f32) / (3.0 * 255.0))
        .collect();
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    let mut take = |found: Vec<(usize, usize)>, out: &mut Vec<u32>| {
        for (u, v) in found {
            if out.len() == SENSOR_KEYPOINTS {
                return;
            }
            let Some(p) = face_pixel(&frame.intrinsics, u, v, size) else {
                continue;
            };
            if depth[p] > 0.0 && seen.insert(p) {
                out.push(p as u32);
            }
        }
    };
    take(dog(&grey)?, &mut out);
    if out.len() < SENSOR_KEYPOINTS {
        let on_depth = dog(&depth_image_for_dog(frame))?
            .into_iter()
            .filter(|&(u, v)| frame.depth[v * w + u] > 0.0)
            .collect();
        take(on_depth, &mut out);
    }
    Ok(out)
}

/// Depth range that [`depth_image_for_dog`] maps onto [0, 1], metres.
const DOG_DEPTH_RANGE: (f32, f32) = (0.4, 5.0);

/// The frame's depth as an image for the DoG: log depth scaled so that the sensor's range
/// spans [0, 1] (a step is then a relative change, the same at 1 m and at 4 m, and the grey
/// image's contrast threshold reads as about 2% of the depth), with the holes filled by
/// normalised convolution so that their rims do not fire.
fn depth_image_for_dog(frame: &Frame) -> Vec<f32> {
    use crate::pose::keypoints::blur_cpu;
    let (w, h) = (frame.width, frame.height);
    let (near, far) = DOG_DEPTH_RANGE;
    let scale = 1.0 / (far / near).ln();
    let mut image: Vec<f32> = frame
        .depth
        .iter()
        .map(|&d| {
            if d > 0.0 {
                ((d.clamp(near, far) / near).ln() * scale).max(0.0)
            } else {
                0.0
            }
        })
        .collect();
    let mut known: Vec<f32> = frame
        .depth
        .iter()
        .map(|&d| (d > 0.0) as u8 as f32)
        .collect();
    // Small holes from nearby readings, larger ones from further; what is still empty gets
    // the mean, which the DoG sees as flat.
    for sigma in [3.0, 12.0] {
        if !known.contains(&0.0) {
            break;
        }
        let blur = |x: &[f32]| blur_cpu(&blur_cpu(x, w, h, sigma, 0), w, h, sigma, 1);
        let weighted: Vec<f32> = image.iter().zip(&known).map(|(v, k)| v * k).collect();
        let (num, den) = (blur(&weighted), blur(&known));
        for i in 0..image.len() {
            if known[i] == 0.0 && den[i] > 1e-3 {
                image[i] = num[i] / den[i];
                known[i] = 1.0;
            }
        }
    }
    let filled = known.iter().filter(|&&k| k > 0.0).count().max(1);
    let mean = image.iter().zip(&known).map(|(v, k)| v * k).sum::<f32>() / filled as f32;
    for (v, k) in image.iter_mut().zip(&known) {
        if *k == 0.0 {
            *v = mean;
        }
    }
    image
}

impl Scan {
    /// Resamples `frame` into face 1 of a panorama of face size `size` and computes normals.
    pub fn from_frame(frame: &Frame, size: u32, compute: Compute) -> Result<Scan> {
        // The sensor keypoints' blurs are many short parallel steps (`crate::par`).
        crate::par::in_pool(|| Scan::from_frame_here(frame, size, compute))
    }

    fn from_frame_here(frame: &Frame, size: u32, compute: Compute) -> Result<Scan> {
        frame.validate()?;
        check_face_size(size)?;
        let (depth, color) = match compute {
            Compute::Gpu(gpu) => resample_gpu(gpu, frame, size)?,
            Compute::Cpu => resample_cpu(frame, size),
        };
        let normal = match compute {
            Compute::Gpu(gpu) => normals_gpu(gpu, &depth, size, depth_jump(size))?,
            Compute::Cpu => normals_cpu(&depth, size, depth_jump(size)),
        };
        let pixels = depth.len();
        let mask: Vec<u8> = depth.iter().map(|d| (*d > 0.0) as u8).collect();
        if !mask.contains(&1) {
            return Err(Error::bad_file(
                &frame.source,
                "no valid depth falls inside the 90° face (check the intrinsics)",
            ));
        }
        let keypoints = sensor_keypoints(frame, size, &depth, compute)?;
        Ok(Scan {
            size,
            color: color.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            depth,
            normal: normal.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            semantic: vec![255; pixels],
            mask,
            keypoints,
            camera_to_world: frame.camera_to_world,
            source: frame.source.clone(),
        })
    }

    /// Pixels per row.
    pub fn width(&self) -> u32 {
        4 * self.size
    }

    /// Observed pixels as 3D points in the scan's camera frame.
    pub fn observed_points(&self) -> Vec<glam::Vec3> {
        use crate::geom::cube::CubeMap;
        self.points_where(|i| self.mask[i] == 1)
    }

    /// The centroid of the observed points (camera frame): where translation errors are
    /// measured.
    pub fn observed_centroid(&self) -> nalgebra::Vector3<f64> {
        crate::geom::metrics::centroid(&self.observed_points())
    }
}

impl crate::geom::cube::CubeMap for crate::scan::Scan {
    fn size(&self) -> u32 {
        self.size
    }

    fn depth(&self) -> &[f32] {
        &self.depth
    }
}
