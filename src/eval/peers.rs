//! What other registration systems (`benches/peers/`) register: each pair's two scans exactly
//! as relpose observes them, as point clouds in each scan's camera frame, with a JSON Lines
//! index that carries the ground truth and what the translation error needs.
//!
//! `OUT/pairs.jsonl` has one line per pair: `"id"`, `"a"` and `"b"` (PLY files relative to
//! OUT), `"a_source"` and `"b_source"` (the scans' names), `"pose"` (`{"matrix": 4x4}`, A→B,
//! when known), `"bucket"`, `"overlap"` when known, and `"centroid_a"`: the centroid of A's
//! observed points, the `c` of DESIGN.md §6's translation error, so that a peer's numbers are
//! those relpose's tables use.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde_json::{Value, json};

use crate::error::Result;
use crate::geom::Pose;
use crate::scan::{Frame, Scan, rgb8};

/// A coloured point in a scan's camera frame.
pub type Point = ([f32; 3], [u8; 3]);

/// A scan's observed pixels (the observed face, or the sensor window inside it).
pub fn scan_points(scan: &Scan) -> Vec<Point> {
    let colours = (0..scan.mask.len())
        .filter(|&i| scan.mask[i] == 1)
        .map(|i| rgb8(scan.color[i]));
    scan.observed_points()
        .into_iter()
        .zip(colours)
        .map(|(p, c)| ([p.x, p.y, p.z], c))
        .collect()
}

/// Every pixel of a frame with a depth reading, at the frame's own resolution.
pub fn frame_points(frame: &Frame) -> Vec<Point> {
    let mut out = Vec::new();
    for v in 0..frame.height {
        for u in 0..frame.width {
            if let Some(p) = frame.camera_point(u, v) {
                out.push((
                    [p.x as f32, p.y as f32, p.z as f32],
                    frame.color[v * frame.width + u],
                ));
            }
        }
    }
    out
}

/// One pair to export: the scans by name (a name written once, however many pairs use it).
pub struct ExportPair {
    /// The pair's identifier, as the list gives it.
    pub id: Value,
    /// Scan A's name.
    pub a: String,
    /// Scan B's name.
    pub b: String,
    /// The ground-truth pose from A to B, if known.
    pub truth: Option<Pose>,
    /// The overlap bucket's name, if known.
    pub bucket: Option<String>,
    /// The observed overlap, if known.
    pub overlap: Option<f64>,
}

/// Writes the clouds under `out/clouds/` and the index `out/pairs.jsonl`. `load` gives a
/// scan's points and its observed centroid by name; it is called once per name.
pub fn export(
    out: &Path,
    pairs: &[ExportPair],
    mut load: impl FnMut(&str) -> Result<(Vec<Point>, Vector3<f64>)>,
    mut progress: impl FnMut(usize),
) -> Result<usize> {
    let clouds = out.join("clouds");
    crate::files::create_out_dir(&clouds)?;
    let mut written: HashMap<String, (PathBuf, Vector3<f64>)> = HashMap::new();
    let mut lines = String::new();
    for (i, p) in pairs.iter().enumerate() {
        let mut file_of = |name: &str| -> Result<(PathBuf, Vector3<f64>)> {
            if let Some(f) = written.get(name) {
                return Ok(f.clone());
            }
            let (points, centroid) = load(name)?;
            let rel = PathBuf::from("clouds").join(format!("scan-{:05}.ply", written.len()));
            crate::files::write_ply(
                &out.join(&rel),
                &format!(
                    "relpose: {name} as relpose observes it, in its camera frame (OpenCV axes, metres)"
                ),
                &points,
            )?;
            written.insert(name.to_string(), (rel.clone(), centroid));
            Ok((rel, centroid))
        };
        let (fa, ca) = file_of(&p.a)?;
        let (fb, _) = file_of(&p.b)?;
        let mut line = json!({
            "id": p.id, "a": fa, "b": fb, "a_source": p.a, "b_source": p.b,
            "centroid_a": [ca.x, ca.y, ca.z],
        });
        if let Some(t) = &p.truth {
            line["pose"] = serde_json::to_value(t).unwrap_or(Value::Null);
        }
        if let Some(b) = &p.bucket {
            line["bucket"] = b.clone().into();
        }
        if let Some(o) = p.overlap {
            line["overlap"] = o.into();
        }
        lines += &line.to_string();
        lines.push('\n');
        progress(i + 1);
    }
    crate::files::write_bytes_atomic(&out.join("pairs.jsonl"), lines.as_bytes())?;
    Ok(written.len())
}
