//! Pair lists of real frames: every two posed frames of a folder (a 7-Scenes folder or a TUM
//! RGB-D sequence), their overlap on the frames' own points (DESIGN.md §5: the share of one
//! frame's points within 0.08 m of the other's, the larger of the two directions), sorted into
//! the overlap buckets and written as `relpose batch` input with the ground-truth pose.

use std::path::{Component, Path, PathBuf};

use serde_json::json;

use super::refine::Cloud;
use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::geom::overlap::ObservedCloud;
use crate::geom::{Bucket, Intrinsics};
use crate::rng::Rng;
use crate::scan::{FrameSource, TUM_DEFAULT_INTRINSICS, tum_entries};

/// Points per frame used for the overlap (an even grid of its valid pixels).
pub(crate) const OVERLAP_POINTS: usize = 5000;

/// Frames of a folder used by default: every pair of them is compared, so a 1000-frame
/// sequence is thinned to this many, evenly spaced.
pub const DEFAULT_FRAMES: usize = 50;

/// One frame of a folder: where it is and the name pair ids use.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRef {
    /// The frame (a 7-Scenes stem `DIR/frame-000010`, or a TUM sequence's entry).
    pub source: FrameSource,
    /// `frame-000010`, or the TUM colour image's file stem.
    pub name: String,
}

/// One pair of real frames.
#[derive(Clone, Debug)]
pub struct FramePair {
    /// The first frame.
    pub a: FrameRef,
    /// The second frame.
    pub b: FrameRef,
    /// Share of one frame's points within 0.08 m of the other's, the larger of the two directions.
    pub overlap: f32,
    /// The overlap bucket.
    pub bucket: Bucket,
    /// Ground truth: A's camera frame into B's.
    pub pose: Pose,
}

/// A folder's pairs and what was left out of them.
#[derive(Clone, Debug)]
pub struct FolderPairs {
    /// The pairs, sorted by bucket and names.
    pub pairs: Vec<FramePair>,
    /// Frames the pairs were drawn among.
    pub frames: usize,
    /// Usable frames in the folder, of which `frames` were taken evenly spaced.
    pub available: usize,
    /// Pairs of the compared frames in each bucket (Bucket::ALL order), before the draw.
    pub compared: [usize; 3],
    /// TUM frames left out because depth.txt has no depth image or groundtruth.txt no pose
    /// within 20 ms of them.
    pub left_out: usize,
}

/// The stems of a folder's 7-Scenes frames (`frame-XXXXXX.depth.png` with a colour image and
/// a pose beside it), sorted.
pub(crate) fn frame_stems(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut stems = Vec::new();
    for entry in entries {
        let name = entry.map_err(|e| Error::io(dir, e))?.file_name();
        let name = name.to_string_lossy();
        if let Some(stem) = name.strip_suffix(".depth.png") {
            if stem.starts_with("frame-") {
                stems.push(dir.join(stem));
            }
        }
    }
    stems.sort();
    if stems.len() < 2 {
        return Err(Error::bad_file(
            dir,
            format!(
                "{} frames (frame-XXXXXX.depth.png with .color.png/.jpg and .pose.txt, or a TUM \
                 sequence's rgb.txt); a pair needs 2",
                stems.len()
            ),
        ));
    }
    Ok(stems)
}

/// Whether `dir` is a TUM sequence (it has an rgb.txt) rather than a 7-Scenes folder.
fn is_tum_sequence(dir: &Path) -> bool {
    dir.join("rgb.txt").is_file()
}

/// `count` of `n` indices, evenly spaced from the first to the last (all of them where `n` is
/// not more than `count`).
fn evenly_spaced(n: usize, count: usize) -> Vec<usize> {
    if n <= count {
        return (0..n).collect();
    }
    if count == 1 {
        return vec![0];
    }
    (0..count)
        .map(|i| ((i * (n - 1)) as f64 / (count - 1) as f64).round() as usize)
        .collect()
}

/// The camera of a TUM sequence whose pairs are drawn: its intrinsics (TUM's default where
/// `None`) and its lens distortion (none where `None`). A 7-Scenes folder has its own.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TumCamera {
    /// fx, fy, cx, cy.
    pub intrinsics: Option<Intrinsics>,
    /// OpenCV's k1, k2, p1, p2, k3.
    pub distortion: Option<crate::geom::distortion::Distortion>,
}

/// The frames of `dir`, up to `max_frames` of them evenly spaced: a TUM sequence where the
/// folder has an rgb.txt (with `intrinsics`, TUM's default where `None`; only entries with a
/// depth image and a pose, the others counted), else 7-Scenes frames.
fn folder_frames(
    dir: &Path,
    max_frames: usize,
    camera: TumCamera,
) -> Result<(Vec<FrameRef>, usize, usize)> {
    if !(2..=crate::limits::MAX_PAIR_FRAMES).contains(&max_frames) {
        return Err(Error::BadInput(format!(
            "{max_frames} frames wanted; a pair needs 2, and at most {} are compared",
            crate::limits::MAX_PAIR_FRAMES
        )));
    }
    if is_tum_sequence(dir) {
        let truth = dir.join("groundtruth.txt");
        if !truth.is_file() {
            return Err(Error::bad_file(
                truth,
                "is missing: a TUM sequence's pairs need its ground-truth poses",
            ));
        }
        let entries = tum_entries(dir)?;
        let usable: Vec<usize> = (0..entries.len())
            .filter(|&k| entries[k].depth && entries[k].pose)
            .collect();
        if usable.len() < 2 {
            return Err(Error::bad_file(
                dir,
                format!(
                    "{} of rgb.txt's {} frames have a depth image and a ground-truth pose within \
                     20 ms; a pair needs 2",
                    usable.len(),
                    entries.len()
                ),
            ));
        }
        let intrinsics = camera.intrinsics.unwrap_or(TUM_DEFAULT_INTRINSICS);
        let refs = evenly_spaced(usable.len(), max_frames)
            .into_iter()
            .map(|k| {
                let index = usable[k];
                FrameRef {
                    source: FrameSource::Tum {
                        dir: dir.to_path_buf(),
                        index,
                        intrinsics,
                        distortion: camera.distortion,
                    },
                    name: Path::new(&entries[index].color)
                        .file_stem()
                        .map_or_else(|| format!("{index}"), |s| s.to_string_lossy().into_owned()),
                }
            })
            .collect();
        return Ok((refs, entries.len() - usable.len(), usable.len()));
    }
    if camera.intrinsics.is_some() || camera.distortion.is_some() {
        return Err(Error::bad_file(
            dir,
            "is a 7-Scenes folder (no rgb.txt): its camera comes from camera-intrinsics.txt, \
             not from --intrinsics or --dist",
        ));
    }
    let stems = frame_stems(dir)?;
    let refs = evenly_spaced(stems.len(), max_frames)
        .into_iter()
        .map(|k| FrameRef {
            name: stems[k]
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            source: FrameSource::SevenScenes(stems[k].clone()),
        })
        .collect();
    Ok((refs, 0, stems.len()))
}

/// Up to `per_bucket` pairs per overlap bucket among up to `max_frames` frames of the folder
/// (evenly spaced), drawn with `seed` among all pairs, sorted by bucket and names.
/// `progress(done, total)` counts frames loaded, then frames compared with those after them
/// (`total` is twice the frames). A frame without its pose is an error; TUM
/// entries without a depth image or a pose within 20 ms are left out first (and counted).
pub fn frame_pairs(
    dir: &Path,
    per_bucket: usize,
    seed: u64,
    max_frames: usize,
    camera: TumCamera,
    mut progress: impl FnMut(usize, usize),
) -> Result<FolderPairs> {
    let (refs, left_out, available) = folder_frames(dir, max_frames, camera)?;
    let mut frames = Vec::new();
    for (k, r) in refs.iter().enumerate() {
        let frame = r.source.load()?;
        let pose = frame.camera_to_world.ok_or_else(|| {
            Error::bad_file(
                dir.join(&r.name),
                "has no pose (frame-XXXXXX.pose.txt, camera-to-world)",
            )
        })?;
        let cloud = Cloud::from_frame(&frame, OVERLAP_POINTS);
        let points = cloud
            .points
            .iter()
            .map(|p| {
                let q = pose.apply_point(p);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        frames.push((r, pose, ObservedCloud::from_points(points)));
        progress(k + 1, 2 * refs.len());
    }
    let mut all = Vec::new();
    for a in 0..frames.len() {
        // Each frame against those after it, in parallel (the overlaps are most of the time).
        use rayon::prelude::*;
        let row: Vec<FramePair> = (a + 1..frames.len())
            .into_par_iter()
            .map(|b| {
                let overlap = frames[a].2.overlap(&frames[b].2);
                FramePair {
                    a: frames[a].0.clone(),
                    b: frames[b].0.clone(),
                    overlap,
                    bucket: Bucket::of(overlap),
                    pose: Pose::between_cameras(&frames[a].1, &frames[b].1),
                }
            })
            .collect();
        all.extend(row);
        progress(refs.len() + a + 1, 2 * refs.len());
    }
    let mut rng = Rng::new(seed);
    rng.shuffle(&mut all);
    let mut counts = [0usize; 3];
    all.retain(|p| {
        counts[p.bucket.index()] += 1;
        counts[p.bucket.index()] <= per_bucket
    });
    all.sort_by(|p, q| (p.bucket, &p.a.name, &p.b.name).cmp(&(q.bucket, &q.a.name, &q.b.name)));
    Ok(FolderPairs {
        pairs: all,
        frames: frames.len(),
        available,
        compared: counts,
        left_out,
    })
}

/// `path` relative to folder `base` (both made absolute first), for lists that move with
/// their frames.
pub(crate) fn relative_to(path: &Path, base: &Path) -> Result<PathBuf> {
    let abs = |p: &Path| -> Result<PathBuf> {
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            std::env::current_dir()
                .map_err(|e| Error::io(p, e))?
                .join(p)
        };
        // Lexically, without resolving links: `..` drops the component before it.
        let mut out = PathBuf::new();
        for c in p.components() {
            match c {
                Component::ParentDir => {
                    out.pop();
                }
                Component::CurDir => {}
                other => out.push(other),
            }
        }
        Ok(out)
    };
    let (path, base) = (abs(path)?, abs(base)?);
    let common = path
        .components()
        .zip(base.components())
        .take_while(|(a, b)| a == b)
        .count();
    let mut out = PathBuf::new();
    for _ in common..base.components().count() {
        out.push("..");
    }
    for c in path.components().skip(common) {
        out.push(c);
    }
    Ok(out)
}

/// How a batch list in `list_dir` names the TUM folder `dir`: its path relative to the list,
/// which must not hold `,` or `=` (the separators of `tum=DIR,index=N`).
fn tum_folder_name(dir: &Path, list_dir: &Path) -> Result<String> {
    let rel = relative_to(dir, list_dir)?.to_string_lossy().into_owned();
    if rel.contains([',', '=']) {
        return Err(Error::bad_file(
            dir,
            "a TUM folder whose path has `,` or `=` cannot be named in a pair list \
             (tum=DIR,index=N); rename it",
        ));
    }
    Ok(rel)
}

/// How a batch list names `frame` (`pipeline::spec`'s forms), with paths relative to the list's
/// folder `list_dir`.
fn spec_of(frame: &FrameRef, list_dir: &Path) -> Result<String> {
    match &frame.source {
        FrameSource::SevenScenes(stem) => {
            Ok(relative_to(stem, list_dir)?.to_string_lossy().into_owned())
        }
        FrameSource::Tum {
            dir,
            index,
            intrinsics,
            distortion,
        } => {
            let mut spec = format!("tum={},index={index}", tum_folder_name(dir, list_dir)?);
            if *intrinsics != TUM_DEFAULT_INTRINSICS {
                let Intrinsics { fx, fy, cx, cy } = intrinsics;
                spec.push_str(&format!(",intrinsics={fx}:{fy}:{cx}:{cy}"));
            }
            if let Some(d) = distortion {
                spec.push_str(&format!(",dist={}", d.spec()));
            }
            Ok(spec)
        }
        FrameSource::Generic { color, .. } => Err(Error::bad_file(
            color,
            "a colour + depth pair is not a folder's frame",
        )),
    }
}

/// Checks, before any frame is read, that the frames of `dir` can be named in a list in
/// `list_dir` (a TUM folder's path must not hold `,` or `=`).
pub fn check_nameable(dir: &Path, list_dir: &Path) -> Result<()> {
    if is_tum_sequence(dir) {
        tum_folder_name(dir, list_dir)?;
    }
    Ok(())
}

/// The pairs as `relpose batch` lines, with paths relative to the list's folder `list_dir`.
pub fn batch_lines(pairs: &[FramePair], list_dir: &Path) -> Result<String> {
    let mut text = String::new();
    for p in pairs {
        let line = json!({
            "a": spec_of(&p.a, list_dir)?,
            "b": spec_of(&p.b, list_dir)?,
            "pose": p.pose,
            "id": format!("{}~{}", p.a.name, p.b.name),
            "bucket": p.bucket.name(),
            "overlap": p.overlap,
        });
        text.push_str(&line.to_string());
        text.push('\n');
    }
    Ok(text)
}
