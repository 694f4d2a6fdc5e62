//! Files a person opens to check an alignment: a PLY overlay of both scans in B's frame, and a
//! PNG of each step's completed panoramas.

use std::io::Write;
use std::path::Path;

use super::refine::Cloud;
use super::{Alignment, StepMaps};
use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::scan::sheet::{depth_color, semantic_color, stack};

/// Tints a colour towards `tint` by half, so that the two scans stay apart in a viewer.
fn tinted(c: [u8; 3], tint: [u8; 3]) -> [u8; 3] {
    std::array::from_fn(|k| ((c[k] as u16 + tint[k] as u16) / 2) as u8)
}

/// ASCII PLY of A's points moved into B's frame by `pose` (tinted orange) and B's points
/// (tinted blue), written atomically.
pub fn write_ply(path: &Path, a: &Cloud, b: &Cloud, pose: &Pose) -> Result<()> {
    const ORANGE: [u8; 3] = [255, 140, 0];
    const BLUE: [u8; 3] = [0, 120, 255];
    let mut text = String::new();
    text += "ply\nformat ascii 1.0\n";
    text += "comment relpose: scan A (orange tint) moved into scan B's camera frame by the estimate, and scan B (blue tint)\n";
    text += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        a.len() + b.len()
    );
    text += "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
    let mut out = text.into_bytes();
    for (cloud, tint, pose) in [(a, ORANGE, *pose), (b, BLUE, Pose::identity())] {
        for (p, c) in cloud.points.iter().zip(&cloud.colors) {
            let q = pose.apply_point(p);
            let c = tinted(*c, tint);
            writeln!(
                out,
                "{:.4} {:.4} {:.4} {} {} {}",
                q.x, q.y, q.z, c[0], c[1], c[2]
            )
            .map_err(|e| Error::io(path, e))?;
        }
    }
    crate::files::write_bytes_atomic(path, &out)
}

/// The 2nd and 98th percentiles of the positive depths: a display range that a few extreme
/// completed pixels do not stretch.
fn robust_range(depth: &[f32]) -> (f32, f32) {
    let mut d: Vec<f32> = depth.iter().copied().filter(|v| *v > 0.0).collect();
    if d.is_empty() {
        return (0.0, 1.0);
    }
    d.sort_by(f32::total_cmp);
    let at = |q: f64| d[((d.len() - 1) as f64 * q).round() as usize];
    (at(0.02), at(0.98).max(at(0.02) + 1e-3))
}

fn to_rgb(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Per step, top to bottom: A's colour, depth and semantics as the matcher saw them, then B's.
pub fn steps_image(alignment: &Alignment, scale: u32) -> Result<image::RgbImage> {
    let maps: &[StepMaps] = &alignment.maps;
    if maps.is_empty() {
        return Err(Error::BadInput(
            "the alignment kept no maps (AlignOptions::keep_maps)".into(),
        ));
    }
    let size = maps[0].a.size;
    let images: Vec<image::RgbImage> = maps
        .iter()
        .map(|m| {
            let (an, af) = robust_range(&m.a.depth);
            let (bn, bf) = robust_range(&m.b.depth);
            stack(
                size,
                &[
                    &|i| to_rgb(m.a.color[i]),
                    &|i| depth_color(m.a.depth[i], an, af),
                    &|i| semantic_color(m.semantic_a[i]),
                    &|i| to_rgb(m.b.color[i]),
                    &|i| depth_color(m.b.depth[i], bn, bf),
                    &|i| semantic_color(m.semantic_b[i]),
                ],
                scale,
            )
        })
        .collect();
    Ok(crate::scan::sheet::grid(&images, 1))
}
