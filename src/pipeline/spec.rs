//! Naming a scan on the command line or in a batch file, and loading it.
//!
//! Forms (one string each, so that either side of a pair can be any of them):
//! - `DIR/frame-000010` (or any of its files): a 7-Scenes-style frame;
//! - `DATA/room_00012/view_03`: a view of a `relpose synth` dataset (its observed face);
//! - `tum=DIR[,index=N][,intrinsics=fx:fy:cx:cy][,dist=k1:k2:p1:p2:k3]`: a TUM RGB-D
//!   sequence's N-th frame;
//! - `color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy[,scale=1000][,dist=k1:k2:p1:p2:k3]`: a
//!   generic colour + depth pair (depth: 16-bit PNG or float EXR; metres = value / scale).
//!
//! `dist=` gives OpenCV's five distortion coefficients of the camera (TUM freiburg1's colour
//! images are not undistorted); the frame is undistorted on loading.
//!
//! Relative paths are resolved against a base folder (a batch file's folder).

use std::path::{Path, PathBuf};

use super::refine::Cloud;
use crate::error::{Error, Result};
use crate::geom::Intrinsics;
use crate::geom::distortion::Distortion;
use crate::gpu::Compute;
use crate::scan::dataset::{read_manifest, read_view};
use crate::scan::{Frame, FrameSource, Scan, TUM_DEFAULT_INTRINSICS};

/// Points at most in a frame's refinement cloud (a 640x480 frame has 307,200 pixels).
pub const FRAME_CLOUD_POINTS: usize = 20_000;

/// Where a scan comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanSpec {
    /// A sensor frame.
    Frame(FrameSource),
    /// A view of a synthetic dataset: the room folder and the view's file stem.
    Synthetic {
        /// The room folder.
        room: PathBuf,
        /// The view's file stem (`view_03`).
        view: String,
    },
}

/// A loaded scan with what else its source gives.
pub struct Loaded {
    /// The scan.
    pub scan: Scan,
    /// The frame at full resolution, for real frames.
    pub frame: Option<Frame>,
}

impl Loaded {
    /// The refinement cloud: the frame at (sub-sampled) full resolution, else the scan's
    /// observed pixels.
    pub fn cloud(&self) -> Cloud {
        match &self.frame {
            Some(f) => Cloud::from_frame(f, FRAME_CLOUD_POINTS),
            None => Cloud::from_scan(&self.scan),
        }
    }
}

fn parse_intrinsics(s: &str, what: &str) -> Result<Intrinsics> {
    let v: Vec<f64> = s
        .split(':')
        .map(|w| w.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::BadInput(format!("{what}: intrinsics `{s}` are not numbers")))?;
    match v[..] {
        [fx, fy, cx, cy]
            if fx > 0.0
                && fy > 0.0
                && fx.is_finite()
                && fy.is_finite()
                && cx.is_finite()
                && cy.is_finite() =>
        {
            Ok(Intrinsics { fx, fy, cx, cy })
        }
        _ => Err(Error::BadInput(format!(
            "{what}: intrinsics `{s}`: expected fx:fy:cx:cy with fx, fy > 0"
        ))),
    }
}

impl ScanSpec {
    /// Parses one of the forms in the module's doc; relative paths are joined to `base`.
    pub fn parse(text: &str, base: &Path) -> Result<ScanSpec> {
        let text = text.trim();
        if text.is_empty() {
            return Err(Error::BadInput("empty scan name".into()));
        }
        let join = |p: &str| base.join(p);
        if text.starts_with("tum=") || text.starts_with("color=") {
            let mut keys = std::collections::BTreeMap::new();
            for part in text.split(',') {
                let (k, v) = part.split_once('=').ok_or_else(|| {
                    Error::BadInput(format!("scan `{text}`: `{part}` is not key=value"))
                })?;
                if keys.insert(k.trim(), v.trim()).is_some() {
                    return Err(Error::BadInput(format!("scan `{text}`: `{k}` given twice")));
                }
            }
            let allowed: &[&str] = if keys.contains_key("tum") {
                &["tum", "index", "intrinsics", "dist"]
            } else {
                &["color", "depth", "intrinsics", "scale", "dist"]
            };
            if let Some(k) = keys.keys().find(|k| !allowed.contains(k)) {
                return Err(Error::BadInput(format!(
                    "scan `{text}`: unknown key `{k}` (expected {})",
                    allowed.join(", ")
                )));
            }
            let intrinsics = keys
                .get("intrinsics")
                .map(|s| parse_intrinsics(s, text))
                .transpose()?;
            let distortion = keys
                .get("dist")
                .map(|d| {
                    Distortion::parse(d).map_err(|e| Error::BadInput(format!("scan `{text}`: {e}")))
                })
                .transpose()?;
            if let Some(dir) = keys.get("tum") {
                let index = match keys.get("index") {
                    Some(i) => i.parse::<usize>().map_err(|_| {
                        Error::BadInput(format!("scan `{text}`: index `{i}` is not a count"))
                    })?,
                    None => 0,
                };
                return Ok(ScanSpec::Frame(FrameSource::Tum {
                    dir: join(dir),
                    index,
                    intrinsics: intrinsics.unwrap_or(TUM_DEFAULT_INTRINSICS),
                    distortion,
                }));
            }
            let (Some(color), Some(depth), Some(intrinsics)) =
                (keys.get("color"), keys.get("depth"), intrinsics)
            else {
                return Err(Error::BadInput(format!(
                    "scan `{text}`: a colour + depth scan needs color=, depth= and intrinsics="
                )));
            };
            let scale = match keys.get("scale") {
                Some(s) => s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        Error::BadInput(format!("scan `{text}`: scale `{s}` must be > 0"))
                    })?,
                None => 1000.0,
            };
            return Ok(ScanSpec::Frame(FrameSource::Generic {
                color: join(color),
                depth: join(depth),
                intrinsics,
                depth_scale: scale,
                distortion,
            }));
        }
        let path = join(text);
        if let (Some(room), Some(view)) = (path.parent(), path.file_name()) {
            if room.join("manifest.json").is_file() {
                return Ok(ScanSpec::Synthetic {
                    room: room.to_path_buf(),
                    view: view.to_string_lossy().into_owned(),
                });
            }
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        let frame_file = crate::scan::SEVEN_SCENES_FILES
            .iter()
            .any(|suffix| name.ends_with(suffix));
        let image = [".png", ".jpg", ".jpeg", ".exr"]
            .iter()
            .any(|ext| name.ends_with(ext));
        if image && !frame_file {
            return Err(Error::BadInput(format!(
                "scan `{text}` is an image, not a scan; name one of: a 7-Scenes frame \
                 (DIR/frame-000010, beside its .color.jpg, .depth.png and \
                 camera-intrinsics.txt), a TUM frame (tum=DIR,index=N), or a colour + depth \
                 pair (color={text},depth=DEPTH.png,intrinsics=fx:fy:cx:cy,scale=1000)"
            )));
        }
        Ok(ScanSpec::Frame(FrameSource::SevenScenes(path)))
    }

    /// What loading this scan reads, for keeping outputs off it ([`crate::files::Guard`]).
    pub fn inputs(&self) -> Vec<crate::files::Input> {
        use crate::files::Input;
        match self {
            ScanSpec::Synthetic { room, view } => vec![
                Input::File(room.join("manifest.json")),
                Input::Frame {
                    dir: room.clone(),
                    stem: view.clone(),
                },
            ],
            ScanSpec::Frame(frame) => frame.inputs(),
        }
    }

    /// Loads the scans of a pair side by side (decoding a frame's images and resampling it
    /// are mostly one thread's work), with A's problem first where both have one.
    pub fn load_pair(
        a: &ScanSpec,
        b: &ScanSpec,
        size: u32,
        compute: Compute,
    ) -> Result<(Loaded, Loaded)> {
        // rayon::join runs both on the pool's threads, from wherever it is called.
        let (la, lb) = rayon::join(|| a.load(size, compute), || b.load(size, compute));
        Ok((la?, lb?))
    }

    /// Loads the scan at face size `size` (the network's).
    pub fn load(&self, size: u32, compute: Compute) -> Result<Loaded> {
        match self {
            ScanSpec::Synthetic { room, view } => {
                let manifest = read_manifest(room)?;
                let index = manifest
                    .views
                    .iter()
                    .position(|v| &v.name == view)
                    .ok_or_else(|| {
                        Error::bad_file(
                            room.join("manifest.json"),
                            format!("lists no view `{view}`"),
                        )
                    })?;
                if manifest.face_size != size {
                    return Err(Error::bad_file(
                        room.join("manifest.json"),
                        format!(
                            "views have face size {}, the network completes {size}",
                            manifest.face_size
                        ),
                    ));
                }
                let v = read_view(room, &manifest, index)?;
                let pose = manifest.views[index].camera_to_room;
                Ok(Loaded {
                    scan: Scan::from_view(&v, Some(pose), room.join(view)),
                    frame: None,
                })
            }
            ScanSpec::Frame(f) => {
                let frame = f.load()?;
                let scan = Scan::from_frame(&frame, size, compute)?;
                Ok(Loaded {
                    scan,
                    frame: Some(frame),
                })
            }
        }
    }
}
