//! Dataset files (DESIGN.md §5): one folder per room with, per view, colour, semantic and
//! instance (16-bit) PNGs, depth (f32) and normal (f16) EXRs, and a JSON manifest written last, so that a room folder with a
//! manifest is complete and an interrupted run resumes at the first room without one.
//! Everything is deterministic from the dataset seed: the same seed gives the same bytes.

use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use serde::{Deserialize, Serialize};

use super::camera::sample_cameras;
use super::render::{Renderer, RoomMesh, View};
use super::room::{Layout, Room};
use crate::error::{Error, Result};
use crate::files::{
    ExrPrecision, read_exr, read_image, read_text_limited, write_atomic, write_exr, write_json,
};
use crate::geom::cube::pixel_point;
use crate::geom::{Intrinsics, Pose};
use crate::gpu::Gpu;
use crate::limits::{MAX_MANIFEST_BYTES, MAX_VIEWS_PER_ROOM};
use crate::rng::Rng;

pub(crate) const FORMAT_VERSION: u32 = 1;
/// Views rendered per room.
pub const VIEWS_PER_ROOM: usize = 25;
const MANIFEST: &str = "manifest.json";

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
    /// The room itself.
    pub room: Room,
    /// Its views.
    pub views: Vec<ViewEntry>,
}

/// The seed of room `index` in a dataset made from `seed`.
pub fn room_seed(seed: u64, index: usize) -> u64 {
    Rng::new(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64()
}

/// Splits by room: 80% train, 10% val, 10% test.
pub fn split_of(room_seed: u64) -> Split {
    let u = Rng::new(room_seed ^ 0x5151_7171).f64();
    if u < 0.8 {
        Split::Train
    } else if u < 0.9 {
        Split::Val
    } else {
        Split::Test
    }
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
/// stems in the room's folder (nothing outside the dataset is ever read), finite room numbers.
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
    let room = &m.room;
    let finite = room.height.is_finite()
        && room.height > 0.0
        && room
            .floor
            .iter()
            .chain(&room.footprints)
            .all(|r| [r.x0, r.z0, r.x1, r.z1].iter().all(|v| v.is_finite()))
        && room
            .parts
            .iter()
            .all(|p| p.min.iter().chain(&p.max).all(|v| v.is_finite()));
    if !finite {
        return bad("the room's geometry has a non-finite number or no height".into());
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

fn write_view(dir: &Path, name: &str, view: &View) -> Result<()> {
    let (w, h) = (4 * view.size, view.size);
    let color = RgbImage::from_fn(w, h, |x, y| image::Rgb(view.color[(y * w + x) as usize]));
    crate::files::write_png_rgb(&dir.join(format!("{name}.color.png")), &color)?;
    let semantic = GrayImage::from_fn(w, h, |x, y| {
        image::Luma([view.semantic[(y * w + x) as usize]])
    });
    let sem_path = dir.join(format!("{name}.semantic.png"));
    write_atomic(&sem_path, |tmp| {
        semantic
            .save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| Error::bad_file(&sem_path, e.to_string()))
    })?;
    // The oracle's instance ids; its surface points are depth and pose, rebuilt on reading.
    let inst_path = dir.join(format!("{name}.instance.png"));
    let instance = ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        Luma([view.instance[(y * w + x) as usize].min(65535) as u16])
    });
    write_atomic(&inst_path, |tmp| {
        instance
            .save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| Error::bad_file(&inst_path, e.to_string()))
    })?;
    let (w, h) = (w as usize, h as usize);
    write_exr(
        &dir.join(format!("{name}.depth.exr")),
        w,
        h,
        &[("Z", &view.depth)],
        ExrPrecision::F32,
    )?;
    let channel = |k: usize| view.normal.iter().map(|p| p[k]).collect::<Vec<f32>>();
    let (nx, ny, nz) = (channel(0), channel(1), channel(2));
    // Rendered normals are half floats already: f16 storage loses nothing.
    write_exr(
        &dir.join(format!("{name}.normal.exr")),
        w,
        h,
        &[("X", &nx), ("Y", &ny), ("Z", &nz)],
        ExrPrecision::F16,
    )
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

/// Renders room `index` of the dataset into its folder (views first, manifest last).
fn generate_room(
    gpu: &Gpu,
    renderer: &Renderer,
    root: &Path,
    seed: u64,
    layout: Layout,
    index: usize,
    mut on_view: impl FnMut(),
) -> Result<()> {
    let rseed = room_seed(seed, index);
    let room = Room::generate_with(rseed, layout);
    let mut rng = Rng::new(rseed ^ 0xCA3E_7A5E);
    let cameras = sample_cameras(&room, VIEWS_PER_ROOM, &mut rng);
    let dir = room_dir(root, index);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let mesh = RoomMesh::new(gpu, &room)?;
    let mut views = Vec::with_capacity(cameras.len());
    for (k, pose) in cameras.iter().enumerate() {
        let name = format!("view_{k:02}");
        write_view(&dir, &name, &renderer.render(gpu, &mesh, pose)?)?;
        views.push(ViewEntry {
            name,
            camera_to_room: *pose,
        });
        on_view();
    }
    let s = renderer.size();
    let half = s as f64 / 2.0;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        face_size: s,
        face_intrinsics: Intrinsics {
            fx: half,
            fy: half,
            cx: half,
            cy: half,
        },
        dataset_seed: seed,
        room_index: index,
        split: split_of(rseed),
        room,
        views,
    };
    write_json(&dir.join(MANIFEST), &manifest, "manifest")
}

/// Whether room `index` is already complete for this seed, layout and face size.
fn room_done(root: &Path, seed: u64, layout: Layout, index: usize, size: u32) -> bool {
    read_manifest(&room_dir(root, index)).is_ok_and(|m| {
        m.dataset_seed == seed
            && m.room.layout == layout
            && m.face_size == size
            && m.views.len() == VIEWS_PER_ROOM
    })
}

/// Generates `rooms` rooms laid out by `layout` at face size `size` into `root`, skipping
/// complete ones (resume). `progress(done_views, total_views)` is called after every view.
/// Returns how many rooms were skipped as already complete.
pub fn generate(
    gpu: &Gpu,
    root: &Path,
    rooms: usize,
    size: u32,
    seed: u64,
    layout: Layout,
    mut progress: impl FnMut(usize, usize),
) -> Result<usize> {
    let renderer = Renderer::new(gpu, size)?;
    crate::files::create_out_dir(root)?;
    let total = rooms * VIEWS_PER_ROOM;
    let mut done = 0;
    let mut skipped = 0;
    for index in 0..rooms {
        if room_done(root, seed, layout, index, size) {
            skipped += 1;
            done += VIEWS_PER_ROOM;
            progress(done, total);
            continue;
        }
        generate_room(gpu, &renderer, root, seed, layout, index, || {
            done += 1;
            progress(done, total);
        })?;
    }
    Ok(skipped)
}
