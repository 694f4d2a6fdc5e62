//! Frame loaders: 7-Scenes-style folders, TUM RGB-D sequences, and a generic colour + depth pair.

use std::path::{Path, PathBuf};

use super::Frame;
use crate::error::{Error, Result};
use crate::files::{
    decode_image, is_relative_inside, present, read_bytes_limited, read_image, read_text_limited,
};
use crate::geom::distortion::Distortion;
use crate::geom::{Intrinsics, Pose};
use crate::limits::{MAX_IMAGE_FILE_BYTES, MAX_LIST_BYTES, MAX_TEXT_BYTES};

/// Intrinsics TUM recommends for sequences without calibration of their own.
pub const TUM_DEFAULT_INTRINSICS: Intrinsics = Intrinsics {
    fx: 525.0,
    fy: 525.0,
    cx: 319.5,
    cy: 239.5,
};

/// Where a frame comes from; `load` reads it.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameSource {
    /// `DIR/frame-NNNNNN` (or any of its `.color.jpg`, `.depth.png`, `.pose.txt` files).
    SevenScenes(PathBuf),
    /// The `index`-th entry of a TUM sequence's rgb.txt.
    Tum {
        /// The sequence folder (with rgb.txt and depth.txt).
        dir: PathBuf,
        /// Which entry of rgb.txt.
        index: usize,
        /// The camera's intrinsics.
        intrinsics: Intrinsics,
        /// The colour camera's lens distortion, undone on loading; `None` for a pinhole.
        distortion: Option<Distortion>,
    },
    /// A colour image and a depth image (16-bit PNG in 1/scale metres, or EXR in metres * 1/scale).
    Generic {
        /// The colour image.
        color: PathBuf,
        /// The depth image.
        depth: PathBuf,
        /// The camera's intrinsics.
        intrinsics: Intrinsics,
        /// Depth units per metre (1000 for millimetres).
        depth_scale: f64,
        /// The lens distortion, undone on loading; `None` for a pinhole.
        distortion: Option<Distortion>,
    },
}

impl FrameSource {
    /// What loading this frame reads, for keeping outputs off it ([`crate::files::Guard`]).
    pub fn inputs(&self) -> Vec<crate::files::Input> {
        use crate::files::{FRAME_FILES, Input};
        match self {
            FrameSource::SevenScenes(path) => {
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let stem = name.split('.').next().unwrap_or_default().to_string();
                let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
                vec![
                    Input::File(dir.join("camera-intrinsics.txt")),
                    Input::Frame { dir, stem },
                ]
            }
            FrameSource::Tum { dir, .. } => vec![Input::Folder {
                dir: dir.clone(),
                extensions: FRAME_FILES,
            }],
            FrameSource::Generic { color, depth, .. } => {
                vec![Input::File(color.clone()), Input::File(depth.clone())]
            }
        }
    }

    /// Reads the frame, checking what it reads.
    /// A distortion is undone ([`Frame::undistorted`]).
    pub fn load(&self) -> Result<Frame> {
        let (frame, distortion) = match self {
            FrameSource::SevenScenes(p) => (load_7scenes(p)?, None),
            FrameSource::Tum {
                dir,
                index,
                intrinsics,
                distortion,
            } => (load_tum(dir, *index, *intrinsics)?, distortion.as_ref()),
            FrameSource::Generic {
                color,
                depth,
                intrinsics,
                depth_scale,
                distortion,
            } => (
                load_generic(color, depth, *intrinsics, *depth_scale)?,
                distortion.as_ref(),
            ),
        };
        match distortion {
            Some(d) => frame.undistorted(d),
            None => Ok(frame),
        }
    }
}

/// Whitespace-separated finite numbers of a small text file.
fn read_numbers(path: &Path) -> Result<Vec<f64>> {
    read_text_limited(path, MAX_TEXT_BYTES)?
        .split_whitespace()
        .map(|w| match w.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(Error::bad_file(
                path,
                format!("`{w}` is not a finite number"),
            )),
        })
        .collect()
}

/// Intrinsics from a 3x3 K (row-major): no skew beyond rounding, third row `0 0 1`.
fn read_intrinsics_matrix(path: &Path) -> Result<Intrinsics> {
    let k = read_numbers(path)?;
    if k.len() != 9 {
        return Err(Error::bad_file(
            path,
            format!(
                "expected a 3x3 intrinsics matrix K (9 numbers), found {}",
                k.len()
            ),
        ));
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 || k[1].abs() > 1e-3 * k[0].abs() {
        return Err(Error::bad_file(
            path,
            format!(
                "K must be [fx 0 cx; 0 fy cy; 0 0 1] (no skew), found [{} {} {}; {} {} {}; {} {} {}]",
                k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]
            ),
        ));
    }
    Ok(Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    })
}

fn read_matrix4(path: &Path) -> Result<Pose> {
    let v = read_numbers(path)?;
    if v.len() != 16 {
        return Err(Error::bad_file(
            path,
            format!("expected a 4x4 matrix (16 numbers), found {}", v.len()),
        ));
    }
    let m: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| v[4 * i + j]));
    Pose::from_matrix4(&m).map_err(|e| Error::bad_file(path, e.to_string()))
}

fn read_color(path: &Path) -> Result<(usize, usize, Vec<[u8; 3]>)> {
    let img = read_image(path)?;
    if matches!(
        img,
        image::DynamicImage::ImageLuma16(_) | image::DynamicImage::ImageLumaA16(_)
    ) {
        return Err(Error::bad_file(
            path,
            "is 16-bit grey, which is how depth is stored; a colour image is expected",
        ));
    }
    let img = img.to_rgb8();
    let (w, h) = img.dimensions();
    Ok((w as usize, h as usize, img.pixels().map(|p| p.0).collect()))
}

/// Depth in metres from a 16-bit PNG (value / scale; 0 and 65535 = no reading) or an EXR
/// (channel Z, Y, R or depth, or its only channel; value / scale; 0 = no reading). Readings
/// outside the plausible range become holes (see [`Frame::drop_implausible_depth`]).
fn read_depth(path: &Path, scale: f64) -> Result<(usize, usize, Vec<f32>)> {
    let is_exr = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"));
    decode_depth(
        &read_bytes_limited(path, MAX_IMAGE_FILE_BYTES)?,
        is_exr,
        scale,
        path,
    )
}

/// `read_depth` on a file's bytes; `path` names it in messages.
pub fn decode_depth(
    bytes: &[u8],
    is_exr: bool,
    scale: f64,
    path: &Path,
) -> Result<(usize, usize, Vec<f32>)> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::BadInput(format!(
            "depth scale {scale} must be positive"
        )));
    }
    if is_exr {
        let exr = crate::files::decode_exr(bytes, path)?;
        let values = ["Z", "depth", "Y", "R"]
            .iter()
            .find_map(|n| exr.get(n))
            .or_else(|| (exr.channels.len() == 1).then(|| exr.channels[0].1.as_slice()))
            .ok_or_else(|| {
                let names: Vec<&str> = exr.channels.iter().map(|(n, _)| n.as_str()).collect();
                Error::bad_file(
                    path,
                    format!("no depth channel (Z, depth, Y or R) among {names:?}"),
                )
            })?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::bad_file(
                path,
                format!(
                    "depth at pixel ({}, {}) is {}; EXR depth must be finite (0 = no reading)",
                    i % exr.width,
                    i / exr.width,
                    values[i]
                ),
            ));
        }
        let depth = values.iter().map(|v| (*v as f64 / scale) as f32).collect();
        return Ok((exr.width, exr.height, depth));
    }
    let img = decode_image(bytes, path)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    match img {
        image::DynamicImage::ImageLuma16(buf) => Ok((
            w,
            h,
            buf.into_raw()
                .into_iter()
                .map(|v| {
                    if v == 0 || v == u16::MAX {
                        0.0
                    } else {
                        (v as f64 / scale) as f32
                    }
                })
                .collect(),
        )),
        image::DynamicImage::ImageLuma8(_) | image::DynamicImage::ImageLumaA8(_) => {
            Err(Error::bad_file(
                path,
                "8-bit depth image; expected 16-bit single-channel depth (PNG) or float depth (EXR)",
            ))
        }
        other => Err(Error::bad_file(
            path,
            format!(
                "depth image has {:?} pixels; expected 16-bit single-channel depth (PNG) or float depth (EXR)",
                other.color()
            ),
        )),
    }
}

/// Assembles and validates a frame from a colour and a depth file on the same pixel grid.
fn assemble(
    color_path: &Path,
    depth_path: &Path,
    intrinsics: Intrinsics,
    intrinsics_from: Option<&Path>,
    depth_scale: f64,
    camera_to_world: Option<Pose>,
) -> Result<Frame> {
    let (dw, dh, depth) = read_depth(depth_path, depth_scale)?;
    let (cw, ch, color) = read_color(color_path)?;
    if (cw, ch) != (dw, dh) {
        return Err(Error::bad_file(
            color_path,
            format!(
                "colour is {cw}x{ch} but depth {} is {dw}x{dh}",
                depth_path.display()
            ),
        ));
    }
    crate::scan::check_intrinsics(&intrinsics, dw, dh).map_err(|p| match intrinsics_from {
        Some(file) => Error::bad_file(file, p),
        None => Error::BadInput(p),
    })?;
    let mut frame = Frame {
        width: dw,
        height: dh,
        intrinsics,
        depth,
        color,
        camera_to_world,
        source: depth_path.to_path_buf(),
    };
    frame.drop_implausible_depth();
    frame.validate()?;
    Ok(frame)
}

/// A colour file and a depth file with given intrinsics; depth in metres = stored value / scale.
pub fn load_generic(
    color: &Path,
    depth: &Path,
    intrinsics: Intrinsics,
    depth_scale: f64,
) -> Result<Frame> {
    assemble(color, depth, intrinsics, None, depth_scale, None)
}

/// The suffixes of a 7-Scenes frame's files after its stem (`frame-000010` + one of them).
pub const SEVEN_SCENES_FILES: [&str; 4] = [".color.jpg", ".color.png", ".depth.png", ".pose.txt"];

/// A frame of a 7-Scenes-style folder: `frame-NNNNNN.color.{jpg,png}`, `frame-NNNNNN.depth.png`
/// (16-bit, millimetres), optional `frame-NNNNNN.pose.txt` (4x4 camera-to-world, row-major),
/// and `camera-intrinsics.txt` (3x3 K) in the same folder. `path` is the frame's prefix or any
/// of its files.
pub fn load_7scenes(path: &Path) -> Result<Frame> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = SEVEN_SCENES_FILES
        .iter()
        .find_map(|suffix| name.strip_suffix(suffix))
        .unwrap_or(&name)
        .to_string();
    if path.is_dir() {
        return Err(Error::bad_file(
            path,
            "is a directory; name a frame in it, as DIR/frame-000010 (or one of its files)",
        ));
    }
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let file = |suffix: &str| dir.join(format!("{stem}{suffix}"));
    let depth = file(".depth.png");
    if !present(&depth) {
        return Err(Error::io(&depth, std::io::ErrorKind::NotFound.into()));
    }
    let color = [file(".color.jpg"), file(".color.png")]
        .into_iter()
        .find(|p| present(p))
        .ok_or_else(|| Error::io(file(".color.jpg"), std::io::ErrorKind::NotFound.into()))?;
    let k_path = dir.join("camera-intrinsics.txt");
    let intrinsics = read_intrinsics_matrix(&k_path)?;
    let pose_path = file(".pose.txt");
    let pose = if present(&pose_path) {
        Some(read_matrix4(&pose_path)?)
    } else {
        None
    };
    assemble(&color, &depth, intrinsics, Some(&k_path), 1000.0, pose)
}

/// `timestamp value...` lines of a TUM list file, comments (#) skipped.
fn read_tum_list(path: &Path) -> Result<Vec<(f64, Vec<String>)>> {
    read_text_limited(path, MAX_LIST_BYTES)?
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(n, l)| {
            let mut words = l.split_whitespace();
            let t = words
                .next()
                .and_then(|w| w.parse::<f64>().ok())
                .filter(|t| t.is_finite())
                .ok_or_else(|| Error::bad_file(path, format!("line {}: no timestamp", n + 1)))?;
            Ok((t, words.map(str::to_string).collect()))
        })
        .collect()
}

/// How far apart in time (seconds) a TUM colour image and the depth image or ground-truth pose
/// that goes with it may be (TUM's own association tool uses the same).
pub const TUM_MAX_DT: f64 = 0.02;

/// One entry of a TUM sequence's rgb.txt, as [`load_tum`] would pair it.
#[derive(Clone, Debug, PartialEq)]
pub struct TumEntry {
    /// The colour image, as rgb.txt names it.
    pub color: String,
    /// Whether depth.txt lists a depth image within [`TUM_MAX_DT`].
    pub depth: bool,
    /// Whether groundtruth.txt (where there is one) has a pose within [`TUM_MAX_DT`].
    pub pose: bool,
}

/// The entries of a TUM sequence's rgb.txt in its order (entry `k` is what [`load_tum`] loads
/// at index `k`), with what each has beside it.
pub fn tum_entries(dir: &Path) -> Result<Vec<TumEntry>> {
    let rgb = read_tum_list(&dir.join("rgb.txt"))?;
    let depth = read_tum_list(&dir.join("depth.txt"))?;
    let gt_path = dir.join("groundtruth.txt");
    let gt = if present(&gt_path) {
        read_tum_list(&gt_path)?
    } else {
        Vec::new()
    };
    Ok(rgb
        .iter()
        .map(|(t, words)| TumEntry {
            color: words.first().cloned().unwrap_or_default(),
            depth: nearest(&depth, *t, TUM_MAX_DT).is_some(),
            pose: nearest(&gt, *t, TUM_MAX_DT).is_some(),
        })
        .collect())
}

/// The entry of `list` nearest in time to `t`, if within `max_dt` seconds.
fn nearest(list: &[(f64, Vec<String>)], t: f64, max_dt: f64) -> Option<&(f64, Vec<String>)> {
    list.iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .filter(|e| (e.0 - t).abs() <= max_dt)
}

/// The `index`-th colour frame of a TUM RGB-D sequence folder (rgb.txt, depth.txt, optional
/// groundtruth.txt), with the depth image nearest in time (within 20 ms); depth scale 5000.
pub fn load_tum(dir: &Path, index: usize, intrinsics: Intrinsics) -> Result<Frame> {
    let rgb_list = read_tum_list(&dir.join("rgb.txt"))?;
    let depth_list = read_tum_list(&dir.join("depth.txt"))?;
    let (t, rgb) = rgb_list.get(index).ok_or_else(|| {
        Error::bad_file(
            dir.join("rgb.txt"),
            format!(
                "has {} frames; index {index} is past the end",
                rgb_list.len()
            ),
        )
    })?;
    let entry_file = |list: &str, words: &[String]| match words.first() {
        Some(f) if is_relative_inside(f) => Ok(dir.join(f)),
        Some(f) => Err(Error::bad_file(
            dir.join(list),
            format!("entry at {t} names `{f}`, which is not a path inside the sequence folder"),
        )),
        None => Err(Error::bad_file(
            dir.join(list),
            format!("entry at {t} names no file"),
        )),
    };
    let color = entry_file("rgb.txt", rgb)?;
    let (_, depth_words) = nearest(&depth_list, *t, TUM_MAX_DT).ok_or_else(|| {
        Error::bad_file(
            dir.join("depth.txt"),
            format!("no depth image within 20 ms of {t}"),
        )
    })?;
    let depth = entry_file("depth.txt", depth_words)?;
    let gt_path = dir.join("groundtruth.txt");
    let pose = if present(&gt_path) {
        let gt = read_tum_list(&gt_path)?;
        match nearest(&gt, *t, TUM_MAX_DT) {
            Some((_, v)) => {
                let n: Vec<f64> = v
                    .iter()
                    .filter_map(|w| w.parse().ok())
                    .filter(|x: &f64| x.is_finite())
                    .collect();
                if n.len() != 7 || v.len() != 7 {
                    return Err(Error::bad_file(
                        &gt_path,
                        format!("pose at {t}: expected tx ty tz qx qy qz qw"),
                    ));
                }
                Some(
                    Pose::from_quaternion([n[6], n[3], n[4], n[5]], [n[0], n[1], n[2]])
                        .map_err(|e| Error::bad_file(&gt_path, format!("pose at {t}: {e}")))?,
                )
            }
            None => None,
        }
    } else {
        None
    };
    assemble(&color, &depth, intrinsics, None, 5000.0, pose)
}
