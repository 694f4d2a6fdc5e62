//! Files a person opens to check an alignment: a PLY overlay of both scans in B's frame, and a
//! PNG of each step's completed panoramas.

use std::path::Path;

use nalgebra::Vector3;

use super::refine::Cloud;
use super::{Alignment, StepMaps};
use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::scan::rgb8;
use crate::scan::sheet::{depth_color, depth_range, semantic_color, stack, with_depth_scale};

/// The tints of scan A and scan B in the overlays.
const ORANGE: [u8; 3] = [255, 140, 0];
const BLUE: [u8; 3] = [0, 120, 255];

/// Tints a colour towards `tint` by half, so that the two scans stay apart in a viewer.
fn tinted(c: [u8; 3], tint: [u8; 3]) -> [u8; 3] {
    std::array::from_fn(|k| ((c[k] as u16 + tint[k] as u16) / 2) as u8)
}

/// PLY of A's points moved into B's frame by `pose` (tinted orange) and B's points (tinted
/// blue), written atomically.
pub fn write_ply(path: &Path, a: &Cloud, b: &Cloud, pose: &Pose) -> Result<()> {
    let mut points = Vec::with_capacity(a.len() + b.len());
    for (cloud, tint, pose) in [(a, ORANGE, *pose), (b, BLUE, Pose::identity())] {
        for (p, c) in cloud.points.iter().zip(&cloud.colors) {
            let q = pose.apply_point(p);
            points.push(([q.x as f32, q.y as f32, q.z as f32], tinted(*c, tint)));
        }
    }
    crate::files::write_ply(
        path,
        "relpose: scan A (orange tint) moved into scan B's camera frame by the estimate, and scan B (blue tint)",
        &points,
    )
}

/// Per step, top to bottom: A's colour, depth and semantics as the matcher saw them, then B's;
/// one depth range for every panel, with its scale in metres at the bottom.
pub fn steps_image(alignment: &Alignment, scale: u32) -> Result<image::RgbImage> {
    let maps: &[StepMaps] = &alignment.maps;
    if maps.is_empty() {
        return Err(Error::BadInput(
            "the alignment kept no maps (AlignOptions::keep_maps)".into(),
        ));
    }
    let size = maps[0].a.size;
    let all: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.a.depth.iter().chain(&m.b.depth).copied())
        .collect();
    let (near, far) = depth_range(&all);
    let images: Vec<image::RgbImage> = maps
        .iter()
        .map(|m| {
            stack(
                size,
                &[
                    &|i| rgb8(m.a.color[i]),
                    &|i| depth_color(m.a.depth[i], near, far),
                    &|i| semantic_color(m.semantic_a[i]),
                    &|i| rgb8(m.b.color[i]),
                    &|i| depth_color(m.b.depth[i], near, far),
                    &|i| semantic_color(m.semantic_b[i]),
                ],
                scale,
            )
        })
        .collect();
    let grid = crate::scan::sheet::grid(&images, 1);
    let labelled = label_steps(&grid, maps.len(), size, scale);
    Ok(with_depth_scale(&labelled, near, far))
}

/// Width of the steps picture's label column, pixels.
const LABEL_WIDTH: u32 = 150;
/// Height of its header (the faces' names) and of each line of its legend, pixels.
const LINE: u32 = 22;

/// The steps picture with what a reader needs to read it: a column naming each row (the step,
/// the scan, the channel), a header naming the four faces, and a legend of the colours (A and
/// B, depth, the semantic classes with their names).
fn label_steps(grid: &image::RgbImage, steps: usize, size: u32, scale: u32) -> image::RgbImage {
    use crate::scan::sheet::{BACKGROUND, CLASSES, GAP};
    use plotters::prelude::{
        BitMapBackend, Color, IntoDrawingArea, IntoFont, RGBColor, Rectangle, TextStyle,
    };
    let legend_lines = 4;
    let (w, h) = (
        LABEL_WIDTH + grid.width(),
        LINE + grid.height() + legend_lines * LINE + GAP,
    );
    let mut out = image::RgbImage::from_pixel(w, h, BACKGROUND);
    image::imageops::overlay(&mut out, grid, LABEL_WIDTH as i64, LINE as i64);
    crate::scan::sheet::register_font();
    {
        let root = BitMapBackend::with_buffer(&mut out, (w, h)).into_drawing_area();
        let text = TextStyle::from((crate::scan::sheet::FONT, 13).into_font())
            .color(&RGBColor(230, 230, 230));
        // The header: each face's name over its quarter of the panoramas.
        let face = 4 * size * scale / 4;
        for (k, name) in ["left", "front (observed)", "right", "back"]
            .iter()
            .enumerate()
        {
            let x = (LABEL_WIDTH + GAP + k as u32 * face + 4) as i32;
            let _ = root.draw_text(name, &text, (x, 4));
        }
        // The rows: grid() puts each step's stack of six panoramas under the one before.
        let row = (size + GAP) * scale;
        let step_height = 6 * size * scale + 5 * GAP * scale + 2 * GAP;
        let names = [
            "A colour",
            "A depth",
            "A classes",
            "B colour",
            "B depth",
            "B classes",
        ];
        for step in 0..steps {
            let top = LINE + step as u32 * step_height + GAP;
            for (k, name) in names.iter().enumerate() {
                let y = (top + k as u32 * row + size * scale / 2 - 8) as i32;
                let label = if k == 0 {
                    format!("step {step}: {name}")
                } else {
                    name.to_string()
                };
                let _ = root.draw_text(&label, &text, (6, y));
            }
        }
        // The legend: what the colours mean.
        let y0 = (LINE + grid.height() + GAP) as i32;
        for (k, line) in [
            "each row: a 360° panorama (four faces) of a scan after that step's completion",
            "depth: near yellow to far blue (the scale below); classes:",
        ]
        .iter()
        .enumerate()
        {
            let _ = root.draw_text(line, &text, (6, y0 + k as i32 * LINE as i32));
        }
        let mut x = 6;
        let mut y = y0 + 2 * LINE as i32;
        for (class, name) in CLASSES.iter().enumerate() {
            let width = 18 + 8 * name.len() as i32;
            if x + width > w as i32 {
                x = 6;
                y += LINE as i32;
            }
            let [r, g, b] = crate::scan::sheet::semantic_color(class as u8);
            let _ = root.draw(&Rectangle::new(
                [(x, y + 2), (x + 12, y + 14)],
                RGBColor(r, g, b).filled(),
            ));
            let _ = root.draw_text(name, &text, (x + 16, y));
            x += width + 8;
        }
        let _ = root.present();
    }
    out
}

/// Side of each view of [`overlay_image`], pixels.
const VIEW_SIDE: u32 = 560;

/// What a person checks an alignment by without a 3D viewer: both clouds in B's camera frame
/// (A moved by `pose`, orange; B blue; where both fall, their mix), seen from above (x right,
/// forward up) and from the front (x right, y down), orthographic, with both cameras marked
/// and a 1 m bar. Each pixel's brightness grows with how many points fall in it.
pub fn overlay_image(a: &Cloud, b: &Cloud, pose: &Pose) -> Result<image::RgbImage> {
    use plotters::prelude::{
        BitMapBackend, Circle, Color, IntoDrawingArea, IntoFont, PathElement, RGBColor, TextStyle,
        WHITE,
    };
    let moved: Vec<Vector3<f64>> = a.points.iter().map(|p| pose.apply_point(p)).collect();
    let all: Vec<&Vector3<f64>> = moved.iter().chain(&b.points).collect();
    if all.is_empty() {
        return Err(Error::Degenerate("no points to draw".into()));
    }
    // Views: (name, horizontal axis, vertical axis pointing down the picture).
    type Axis = fn(&Vector3<f64>) -> f64;
    let views: [(&str, Axis, Axis); 2] = [
        ("from above: x right, forward up", |p| p.x, |p| -p.z),
        ("from the front: x right, y down", |p| p.x, |p| p.y),
    ];
    let cameras = [(pose.t, ORANGE), (Vector3::zeros(), BLUE)];
    // Two views side by side under a title row, the legend in a strip under both.
    let (side, title, strip) = (VIEW_SIDE, 26u32, 24u32);
    let (w, h) = (2 * side, side + title + strip);
    let mut out = image::RgbImage::from_pixel(w, h, image::Rgb([24, 24, 24]));
    // Where a point falls in each view: (view, pixel column, pixel row), rows under the title.
    let mut frames = Vec::new();
    for (k, (_, hx, vy)) in views.iter().enumerate() {
        // A robust extent (1st-99th percentiles, cameras included), the same scale on both axes.
        let extent = |f: Axis| {
            let mut v: Vec<f64> = all.iter().map(|p| f(p)).collect();
            v.sort_by(f64::total_cmp);
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            let (mut lo, mut hi) = (at(0.01), at(0.99));
            for (c, _) in &cameras {
                lo = lo.min(f(c));
                hi = hi.max(f(c));
            }
            (lo, hi)
        };
        let ((x0, x1), (y0, y1)) = (extent(*hx), extent(*vy));
        let span = (x1 - x0).max(y1 - y0).max(0.1) * 1.08;
        frames.push((k as u32 * side, 0.5 * (x0 + x1), 0.5 * (y0 + y1), span));
    }
    let to_px = |k: usize, p: &Vector3<f64>| {
        let (_, hx, vy) = views[k];
        let (_, cx, cy, span) = frames[k];
        let u = ((hx(p) - cx) / span + 0.5) * side as f64;
        let v = ((vy(p) - cy) / span + 0.5) * side as f64;
        (u.floor() as i64, v.floor() as i64)
    };
    for (k, &(x_off, ..)) in frames.iter().enumerate() {
        let mut counts = vec![[0u32; 2]; (side * side) as usize];
        for (which, points) in [(0usize, &moved), (1, &b.points)] {
            for p in points.iter() {
                let (u, v) = to_px(k, p);
                // Each point covers 2x2 pixels, so that a sub-sampled cloud reads as surfaces.
                for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (u, v) = (u + du, v + dv);
                    if (0..side as i64).contains(&u) && (0..side as i64).contains(&v) {
                        counts[(v as u32 * side + u as u32) as usize][which] += 1;
                    }
                }
            }
        }
        let peak = counts.iter().map(|c| c[0] + c[1]).max().unwrap_or(1).max(1) as f64;
        for (i, [na, nb]) in counts.iter().enumerate() {
            let n = (na + nb) as f64;
            if n == 0.0 {
                continue;
            }
            let light = 0.45 + 0.55 * (1.0 + n).ln() / (1.0 + peak).ln();
            let c: [u8; 3] = std::array::from_fn(|j| {
                let mix = (*na as f64 * ORANGE[j] as f64 + *nb as f64 * BLUE[j] as f64) / n;
                (mix * light).round().min(255.0) as u8
            });
            out.put_pixel(
                x_off + i as u32 % side,
                title + i as u32 / side,
                image::Rgb(c),
            );
        }
    }
    // Labels, camera marks, the 1 m bars and the legend, drawn over the points.
    crate::scan::sheet::register_font();
    {
        let root = BitMapBackend::with_buffer(&mut out, (w, h)).into_drawing_area();
        let text = TextStyle::from((crate::scan::sheet::FONT, 15).into_font())
            .color(&RGBColor(235, 235, 235));
        for (k, &(x_off, _, _, span)) in frames.iter().enumerate() {
            let x_off = x_off as i32;
            let _ = root.draw_text(views[k].0, &text, (x_off + 8, 5));
            for (c, tint) in cameras {
                let (u, v) = to_px(k, &c);
                let (u, v) = (x_off + u as i32, v as i32 + title as i32);
                let colour = RGBColor(tint[0], tint[1], tint[2]);
                let _ = root.draw(&Circle::new((u, v), 6, colour.stroke_width(2)));
                let _ = root.draw(&Circle::new((u, v), 2, WHITE.filled()));
            }
            let metre = side as f64 / span;
            let (bx, by) = (x_off + 12, (side + title) as i32 - 16);
            let _ = root.draw(&PathElement::new(
                vec![(bx, by), (bx + metre.round() as i32, by)],
                WHITE.stroke_width(3),
            ));
            let _ = root.draw_text("1 m", &text, (bx, by - 20));
        }
        let _ = root.draw_text(
            "orange: A moved into B's frame by the estimate; blue: B; grey where both fall; rings: the cameras",
            &text,
            (8, (side + title) as i32 + 4),
        );
        let _ = root.present();
    }
    Ok(out)
}
