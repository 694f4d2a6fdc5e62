//! Contact sheets: panoramas (`s x 4s` each) stacked top to bottom, scaled up by an integer
//! factor, and the colour maps they use. `scan show` and `synth preview` both build on it.

use image::{Rgb, RgbImage};

use super::Scan;
use crate::error::{Error, Result};
use crate::limits::MAX_PICTURE_SIDE;

const GAP: u32 = 4;
const BACKGROUND: Rgb<u8> = Rgb([48, 48, 48]);

/// Depth to a colour ramp (near = yellow, far = blue); unknown (<= 0) = black.
pub fn depth_color(d: f32, near: f32, far: f32) -> [u8; 3] {
    if d <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((d - near) / (far - near).max(1e-6)).clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32| (a + (b - a) * t).round() as u8;
    [lerp(250.0, 40.0), lerp(230.0, 60.0), lerp(60.0, 180.0)]
}

/// A normal as RGB `(n + 1) / 2`; unknown (0, 0, 0) = black.
pub fn normal_color(n: [f32; 3]) -> [u8; 3] {
    if n == [0.0; 3] {
        [0, 0, 0]
    } else {
        n.map(|c| ((c * 0.5 + 0.5) * 255.0).round() as u8)
    }
}

/// One distinct colour per semantic class (DESIGN.md §3 order); 255 (unknown) = black.
pub fn semantic_color(class: u8) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 15] = [
        [230, 230, 230],
        [150, 150, 160],
        [140, 90, 50],
        [120, 200, 255],
        [220, 60, 60],
        [255, 160, 0],
        [120, 70, 160],
        [60, 180, 75],
        [240, 50, 230],
        [30, 30, 90],
        [200, 200, 60],
        [0, 130, 130],
        [250, 190, 212],
        [255, 255, 120],
        [170, 110, 40],
    ];
    PALETTE.get(class as usize).copied().unwrap_or([0, 0, 0])
}

/// The near and far ends of the positive values of `depth`.
pub fn depth_range(depth: &[f32]) -> (f32, f32) {
    depth
        .iter()
        .filter(|d| **d > 0.0)
        .fold((f32::MAX, 0.0f32), |(a, b), d| (a.min(*d), b.max(*d)))
}

/// The sides of what [`stack`] draws for `rows` panoramas of face size `size` at `scale`.
pub fn stack_sides(size: u32, rows: u32, scale: u32) -> (u64, u64) {
    let (s, n, scale) = (size as u64, rows.max(1) as u64, scale.max(1) as u64);
    (4 * s * scale, (n * s + (n - 1) * GAP as u64) * scale)
}

/// Refuses a picture larger than [`MAX_PICTURE_SIDE`] on either side, before it is drawn.
pub fn check_picture(width: u64, height: u64) -> Result<()> {
    if width > MAX_PICTURE_SIDE || height > MAX_PICTURE_SIDE {
        return Err(Error::BadInput(format!(
            "the picture would be {width}x{height} pixels; at most {MAX_PICTURE_SIDE} a side \
             (lower --scale, or show fewer views)"
        )));
    }
    Ok(())
}

/// Panoramas of face size `size`, one per row function (pixel index -> RGB), top to bottom.
pub fn stack(size: u32, rows: &[&dyn Fn(usize) -> [u8; 3]], scale: u32) -> RgbImage {
    let (s, w, scale) = (size, 4 * size, scale.max(1));
    let n = rows.len() as u32;
    let mut img = RgbImage::from_pixel(w * scale, (n * s + (n - 1) * GAP) * scale, BACKGROUND);
    for (k, row_fn) in rows.iter().enumerate() {
        let y0 = k as u32 * (s + GAP);
        for y in 0..s {
            for x in 0..w {
                let c = Rgb(row_fn((y * w + x) as usize));
                for dy in 0..scale {
                    for dx in 0..scale {
                        img.put_pixel(x * scale + dx, (y0 + y) * scale + dy, c);
                    }
                }
            }
        }
    }
    img
}

/// Images laid out in a grid of `columns`, left to right then top to bottom.
pub fn grid(images: &[RgbImage], columns: usize) -> RgbImage {
    let columns = columns.max(1);
    let (cw, ch) = images
        .iter()
        .fold((1, 1), |(w, h), i| (w.max(i.width()), h.max(i.height())));
    let rows = images.len().div_ceil(columns) as u32;
    let cols = columns.min(images.len().max(1)) as u32;
    let mut out = RgbImage::from_pixel(cols * (cw + 2 * GAP), rows * (ch + 2 * GAP), BACKGROUND);
    for (i, img) in images.iter().enumerate() {
        let (x, y) = (
            (i % columns) as u32 * (cw + 2 * GAP) + GAP,
            (i / columns) as u32 * (ch + 2 * GAP) + GAP,
        );
        image::imageops::overlay(&mut out, img, x as i64, y as i64);
    }
    out
}

/// What the system sees of a scan: colour, depth, normals and mask.
pub fn contact_sheet(scan: &Scan, scale: u32) -> RgbImage {
    let (near, far) = depth_range(&scan.depth);
    stack(
        scan.size,
        &[
            &|i| scan.color[i].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8),
            &|i| depth_color(scan.depth[i], near, far),
            &|i| normal_color(scan.normal[i]),
            &|i| if scan.mask[i] == 1 { [255; 3] } else { [0; 3] },
        ],
        scale,
    )
}
