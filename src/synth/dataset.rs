//! Writing dataset files (DESIGN.md §5; `crate::scan::dataset` reads them): one folder per room with, per view, colour, semantic and
//! instance (16-bit) PNGs, depth (f32) and normal (f16) EXRs, and a JSON manifest written last, so that a room folder with a
//! manifest is complete and an interrupted run resumes at the first room without one.
//! Everything is deterministic from the dataset seed: the same seed gives the same bytes.

use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};

use super::camera::sample_cameras;
use super::render::{Renderer, RoomMesh, View};
use super::room::{Layout, Room};
use crate::error::{Error, Result};
use crate::files::{ExrPrecision, write_exr, write_json};
use crate::geom::Intrinsics;
use crate::gpu::Gpu;
use crate::rng::Rng;
pub use crate::scan::dataset::*;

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

fn write_view(dir: &Path, name: &str, view: &View) -> Result<()> {
    let (w, h) = (4 * view.size, view.size);
    let color = RgbImage::from_fn(w, h, |x, y| image::Rgb(view.color[(y * w + x) as usize]));
    crate::files::write_png_rgb(&dir.join(format!("{name}.color.png")), &color)?;
    let semantic = GrayImage::from_fn(w, h, |x, y| {
        image::Luma([view.semantic[(y * w + x) as usize]])
    });
    let sem_path = dir.join(format!("{name}.semantic.png"));
    crate::files::write_png(&sem_path, &semantic)?;
    // The oracle's instance ids; its surface points are depth and pose, rebuilt on reading.
    let inst_path = dir.join(format!("{name}.instance.png"));
    let instance = ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        Luma([view.instance[(y * w + x) as usize].min(65535) as u16])
    });
    crate::files::write_png(&inst_path, &instance)?;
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
        room: serde_json::to_value(&room)
            .map_err(|e| Error::BadInput(format!("the room does not serialise: {e}")))?,
        views,
    };
    write_json(&dir.join(MANIFEST), &manifest, "manifest")
}

/// Whether room `index` is already complete for this seed, layout and face size.
fn room_done(root: &Path, seed: u64, layout: Layout, index: usize, size: u32) -> bool {
    let dir = room_dir(root, index);
    read_manifest(&dir).is_ok_and(|m| {
        m.dataset_seed == seed
            && room_of(&m, &dir.join(MANIFEST)).is_ok_and(|r| r.layout == layout)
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

/// The room a manifest records, checked: finite numbers and a height.
pub fn room_of(m: &Manifest, path: &Path) -> Result<Room> {
    let room: Room = serde_json::from_value(m.room.clone())
        .map_err(|e| Error::bad_file(path, format!("not a room: {e}")))?;
    let bad = |p: String| Err(Error::bad_file(path, p));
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
    Ok(room)
}
