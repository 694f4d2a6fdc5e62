//! Pair lists of real frames: every two posed frames of a folder (7-Scenes layout), their
//! overlap on the frames' own points (DESIGN.md §5: the share of one frame's points within
//! 0.08 m of the other's, the larger of the two directions), sorted into the overlap buckets
//! and written as `relpose batch` input with the ground-truth pose.

use std::path::{Component, Path, PathBuf};

use serde_json::json;

use super::refine::Cloud;
use crate::error::{Error, Result};
use crate::geom::Bucket;
use crate::geom::Pose;
use crate::rng::Rng;
use crate::scan::load_7scenes;
use crate::synth::camera::ObservedCloud;

/// Points per frame used for the overlap (an even grid of its valid pixels).
pub(crate) const OVERLAP_POINTS: usize = 5000;

/// One pair of real frames.
#[derive(Clone, Debug)]
pub struct FramePair {
    /// The frames' stems (`DIR/frame-000010`).
    pub a: PathBuf,
    /// The second frame's stem.
    pub b: PathBuf,
    /// Share of one frame's points within 0.08 m of the other's, the larger of the two directions.
    pub overlap: f32,
    /// The overlap bucket.
    pub bucket: Bucket,
    /// Ground truth: A's camera frame into B's.
    pub pose: Pose,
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
                "{} frames (frame-XXXXXX.depth.png with .color.png/.jpg and .pose.txt); a pair needs 2",
                stems.len()
            ),
        ));
    }
    Ok(stems)
}

/// Up to `per_bucket` pairs per overlap bucket of the folder's frames, drawn with `seed` among
/// all pairs, sorted by bucket and names. `progress(done, total)` counts frames loaded.
pub fn frame_pairs(
    dir: &Path,
    per_bucket: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<FramePair>> {
    let stems = frame_stems(dir)?;
    let mut frames = Vec::new();
    for (k, stem) in stems.iter().enumerate() {
        let frame = load_7scenes(stem)?;
        let pose = frame.camera_to_world.ok_or_else(|| {
            Error::bad_file(stem, "has no pose (frame-XXXXXX.pose.txt, camera-to-world)")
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
        frames.push((pose, ObservedCloud::from_points(points)));
        progress(k + 1, stems.len());
    }
    let mut all = Vec::new();
    for a in 0..frames.len() {
        for b in a + 1..frames.len() {
            let overlap = frames[a].1.overlap(&frames[b].1);
            all.push(FramePair {
                a: stems[a].clone(),
                b: stems[b].clone(),
                overlap,
                bucket: Bucket::of(overlap),
                pose: Pose::between_cameras(&frames[a].0, &frames[b].0),
            });
        }
    }
    let mut rng = Rng::new(seed);
    rng.shuffle(&mut all);
    let mut counts = [0usize; 3];
    all.retain(|p| {
        counts[p.bucket.index()] += 1;
        counts[p.bucket.index()] <= per_bucket
    });
    all.sort_by(|p, q| (p.bucket, &p.a, &p.b).cmp(&(q.bucket, &q.a, &q.b)));
    Ok(all)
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

/// The pairs as `relpose batch` lines, with paths relative to the list's folder `list_dir`.
pub fn batch_lines(pairs: &[FramePair], list_dir: &Path) -> Result<String> {
    let mut text = String::new();
    for p in pairs {
        let (a, b) = (relative_to(&p.a, list_dir)?, relative_to(&p.b, list_dir)?);
        let name = |s: &Path| {
            s.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let line = json!({
            "a": a.to_string_lossy(),
            "b": b.to_string_lossy(),
            "pose": p.pose,
            "id": format!("{}~{}", name(&p.a), name(&p.b)),
            "bucket": p.bucket.name(),
            "overlap": p.overlap,
        });
        text.push_str(&line.to_string());
        text.push('\n');
    }
    Ok(text)
}
