//! Reading synthetic dataset files (DESIGN.md §5), beside the loaders of real frames: a room
//! folder's manifest and its views; `crate::synth::dataset` writes them.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::view::View;
use crate::error::{Error, Result};
use crate::files::{read_exr, read_image, read_text_limited};
use crate::geom::cube::pixel_point;
use crate::geom::{Intrinsics, Pose};
use crate::limits::{MAX_MANIFEST_BYTES, MAX_VIEWS_PER_ROOM};

pub(crate) const FORMAT_VERSION: u32 = 1;
/// Views rendered per room.
pub const VIEWS_PER_ROOM: usize = 25;
pub(crate) const MANIFEST: &str = "manifest.json";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
/// Which part of a dataset a room belongs to.
pub enum Split {
    /// Rooms trained on.
    Train,
    /// Rooms parameters are fitted on.
    Val,
    /// Rooms results are reported on.
    Test,
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Split, String> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            _ => Err(format!("split `{s}`: expected train, val or test")),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// One view of a room.
pub struct ViewEntry {
    /// File stem of the view's files, e.g. `view_07`.
    pub name: String,
    /// Camera-to-room pose (room frame: y up, floor at y = 0).
    pub camera_to_room: Pose,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// What a room folder holds: `manifest.json`.
pub struct Manifest {
    /// Its format's version.
    pub format_version: u32,
    /// Face size s of its views.
    pub face_size: u32,
    /// Per-face pinhole: focal s/2, principal point s/2, pixel u covering [u, u+1).
    pub face_intrinsics: Intrinsics,
    /// The seed of the dataset it belongs to.
    pub dataset_seed: u64,
    /// The room's index in it.
    pub room_index: usize,
    /// The room's split.
    pub split: Split,
    /// The room itself, as `crate::synth::Room` writes it (`crate::synth::dataset::room_of`
    /// reads it and checks its numbers); loading views does not need it.
    pub room: serde_json::Value,
    /// Its views.
    pub views: Vec<ViewEntry>,
}

/// A name that is one file or folder stem: letters, digits, `_` and `-` only, so that joined to
/// a folder it stays inside it.
pub(crate) fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 255
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

pub(crate) fn room_dir(root: &Path, index: usize) -> PathBuf {
    root.join(format!("room_{index:05}"))
}

/// Reads and checks a room folder's `manifest.json`.
pub fn read_manifest(room_dir: &Path) -> Result<Manifest> {
    let path = room_dir.join(MANIFEST);
    parse_manifest(&read_text_limited(&path, MAX_MANIFEST_BYTES)?, &path)
}

/// A manifest from its text, checked: the format version, a face size within the limits and
/// the face intrinsics it implies, 1 to `MAX_VIEWS_PER_ROOM` views whose names are plain file
/// stems in the room's folder (nothing outside the dataset is ever read).
/// `path` names the file in messages.
pub fn parse_manifest(text: &str, path: &Path) -> Result<Manifest> {
    let m: Manifest = crate::files::parse_json(text)
        .map_err(|e| Error::bad_file(path, format!("not a room manifest: {e}")))?;
    if m.format_version != FORMAT_VERSION {
        return Err(Error::bad_file(
            path,
            format!(
                "format version {} (this relpose reads {FORMAT_VERSION})",
                m.format_version
            ),
        ));
    }
    let bad = |p: String| Err(Error::bad_file(path, p));
    let s = m.face_size;
    if let Some(p) = crate::scan::face_size_problem(s) {
        return bad(p);
    }
    let half = s as f64 / 2.0;
    let k = m.face_intrinsics;
    if [k.fx, k.fy, k.cx, k.cy].iter().any(|v| *v != half) {
        return bad(format!(
            "face_intrinsics {k:?}: a {s}-pixel face has fx = fy = cx = cy = {half}"
        ));
    }
    if m.views.is_empty() || m.views.len() > MAX_VIEWS_PER_ROOM {
        return bad(format!(
            "lists {} views; a room has 1 to {MAX_VIEWS_PER_ROOM}",
            m.views.len()
        ));
    }
    if let Some(v) = m.views.iter().find(|v| !is_plain_name(&v.name)) {
        return bad(format!(
            "view name `{}` is not a plain file stem (letters, digits, `_`, `-`)",
            v.name
        ));
    }
    Ok(m)
}

/// The complete rooms of one split with their manifests, in order; an error names the
/// dataset when the split has none.
pub fn rooms_in_split(root: &Path, split: Split) -> Result<Vec<(PathBuf, Manifest)>> {
    let mut out = Vec::new();
    for dir in list_rooms(root)? {
        let m = read_manifest(&dir)?;
        if m.split == split {
            out.push((dir, m));
        }
    }
    if out.is_empty() {
        return Err(Error::bad_file(
            root,
            format!("no rooms in the {split:?} split"),
        ));
    }
    Ok(out)
}

/// The complete room folders of a dataset, in order.
pub fn list_rooms(root: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(root).map_err(|e| Error::io(root, e))?;
    let mut rooms: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.join(MANIFEST).exists()
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("room_"))
        })
        .collect();
    rooms.sort();
    if rooms.is_empty() {
        return Err(Error::bad_file(
            root,
            "no room folders with a manifest.json: not a relpose dataset",
        ));
    }
    Ok(rooms)
}

/// The rendered depth of one view (its `depth.exr`, channel Z), checked: the manifest's size,
/// every value 0 (no surface) or a depth within the limits.
pub(crate) fn read_view_depth(
    room_dir: &Path,
    manifest: &Manifest,
    index: usize,
) -> Result<Vec<f32>> {
    let entry = view_entry(room_dir, manifest, index)?;
    let path = room_dir.join(format!("{}.depth.exr", entry.name));
    let s = manifest.face_size as usize;
    let exr = read_exr(&path)?;
    if (exr.width, exr.height) != (4 * s, s) {
        return Err(Error::bad_file(
            &path,
            format!(
                "is {}x{}, the manifest says {}x{s}",
                exr.width,
                exr.height,
                4 * s
            ),
        ));
    }
    let depth = exr
        .get("Z")
        .ok_or_else(|| Error::bad_file(&path, "has no channel Z"))?;
    let max_depth = crate::limits::MAX_DEPTH_M as f32;
    if let Some(i) = depth.iter().position(|d| !(0.0..=max_depth).contains(d)) {
        return Err(Error::bad_file(
            &path,
            format!(
                "depth at pixel ({}, {}) is {}; a view's depth is 0 to {max_depth} m",
                i % (4 * s),
                i / (4 * s),
                depth[i]
            ),
        ));
    }
    Ok(depth.to_vec())
}

fn view_entry<'m>(room_dir: &Path, manifest: &'m Manifest, index: usize) -> Result<&'m ViewEntry> {
    manifest.views.get(index).ok_or_else(|| {
        Error::bad_file(
            room_dir.join(MANIFEST),
            format!(
                "has {} views; view {index} does not exist",
                manifest.views.len()
            ),
        )
    })
}

/// Reads one view of a room back; `classes` maps instance ids to classes (from the manifest).
pub fn read_view(room_dir: &Path, manifest: &Manifest, index: usize) -> Result<View> {
    let entry = view_entry(room_dir, manifest, index)?;
    let s = manifest.face_size;
    let (w, h) = (4 * s as usize, s as usize);
    let file = |kind: &str| room_dir.join(format!("{}.{kind}", entry.name));
    let check = |path: &Path, got: (usize, usize)| {
        if got != (w, h) {
            return Err(Error::bad_file(
                path,
                format!("is {}x{}, the manifest says {w}x{h}", got.0, got.1),
            ));
        }
        Ok(())
    };
    let image_at = |kind: &str| -> Result<(PathBuf, image::DynamicImage)> {
        let path = file(kind);
        let img = read_image(&path)?;
        check(&path, (img.width() as usize, img.height() as usize))?;
        Ok((path, img))
    };
    let color = image_at("color.png")?.1.to_rgb8();
    let semantic = match image_at("semantic.png")? {
        (_, image::DynamicImage::ImageLuma8(g)) => g,
        (path, _) => return Err(Error::bad_file(path, "semantic image must be 8-bit grey")),
    };
    let instance = match image_at("instance.png")? {
        (_, image::DynamicImage::ImageLuma16(g)) => g,
        (path, _) => return Err(Error::bad_file(path, "instance image must be 16-bit grey")),
    };
    let channels = |kind: &str, names: &[&str]| -> Result<Vec<Vec<f32>>> {
        let path = file(kind);
        let exr = read_exr(&path)?;
        check(&path, (exr.width, exr.height))?;
        names
            .iter()
            .map(|n| {
                exr.get(n)
                    .map(<[f32]>::to_vec)
                    .ok_or_else(|| Error::bad_file(&path, format!("has no channel {n}")))
            })
            .collect()
    };
    let depth = read_view_depth(room_dir, manifest, index)?;
    let n = channels("normal.exr", &["X", "Y", "Z"])?;
    // Channel-major: X of every pixel, then Y, then Z.
    if let Some(i) = n.iter().flatten().position(|v| !v.is_finite()) {
        let p = i % (w * h);
        return Err(Error::bad_file(
            file("normal.exr"),
            format!("normal at pixel ({}, {}) is not finite", p % w, p / w),
        ));
    }
    let count = w * h;
    let surface = (0..count)
        .map(|i| {
            if depth[i] <= 0.0 {
                return [0.0; 3];
            }
            let p = pixel_point((i % w) as u32, (i / w) as u32, depth[i], s);
            let q = entry
                .camera_to_room
                .apply_point(&nalgebra::Vector3::new(p.x as f64, p.y as f64, p.z as f64));
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    Ok(View {
        size: s,
        color: color.pixels().map(|p| p.0).collect(),
        depth,
        normal: (0..count).map(|i| [n[0][i], n[1][i], n[2][i]]).collect(),
        surface,
        instance: instance.into_raw().into_iter().map(u32::from).collect(),
        semantic: semantic.into_raw(),
    })
}
