//! Contact sheets: panoramas (`s x 4s` each) stacked top to bottom, scaled up by an integer
//! factor, and the colour maps they use. `scan show` and `synth preview` both build on it.

use image::{Rgb, RgbImage};

#[cfg(feature = "plot")]
use super::Scan;
use crate::error::{Error, Result};
use crate::limits::MAX_PICTURE_SIDE;

pub(crate) const GAP: u32 = 4;
pub(crate) const BACKGROUND: Rgb<u8> = Rgb([48, 48, 48]);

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

/// The 15 semantic classes of DESIGN.md §3, in order.
pub const CLASSES: [&str; 15] = [
    "ceiling",
    "wall",
    "floor",
    "window",
    "bed",
    "door",
    "cabinet",
    "chair",
    "sofa",
    "television",
    "table",
    "object",
    "computer",
    "lamp",
    "curtain",
];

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

/// The display range of depth panels: the 2nd and 98th percentiles of the positive values,
/// so that a few extreme pixels (a completion has some along the observed window's border) do
/// not make everything else one colour. (0, 1) when nothing is positive.
pub fn depth_range(depth: &[f32]) -> (f32, f32) {
    let mut d: Vec<f32> = depth.iter().copied().filter(|v| *v > 0.0).collect();
    if d.is_empty() {
        return (0.0, 1.0);
    }
    d.sort_by(f32::total_cmp);
    let at = |q: f64| d[((d.len() - 1) as f64 * q).round() as usize];
    (at(0.02), at(0.98).max(at(0.02) + 1e-3))
}

/// The font of every label relpose draws (plots, scale bars), embedded: DejaVu Sans.
#[cfg(feature = "plot")]
pub(crate) const FONT: &str = "sans-serif";

/// Registers [`FONT`] with plotters once.
#[cfg(feature = "plot")]
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font; a failure would leave text out, not panic.
        let _ = plotters::style::register_font(
            FONT,
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// A tick spacing of 1, 2 or 5 times a power of ten that gives about `ticks` ticks over `span`.
#[cfg(feature = "plot")]
fn nice_step(span: f32, ticks: f32) -> f32 {
    let raw = (span / ticks).max(1e-6);
    let p = 10f32.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

/// Height of the bar [`with_depth_scale`] adds.
pub const SCALE_BAR_HEIGHT: u32 = 34;

/// `img` with a depth scale bar under it: [`depth_color`]'s ramp from `near` to `far`, ticks
/// labelled in metres.
#[cfg(feature = "plot")]
pub fn with_depth_scale(img: &RgbImage, near: f32, far: f32) -> RgbImage {
    use plotters::prelude::*;
    register_font();
    let (w, h) = (img.width(), img.height() + SCALE_BAR_HEIGHT);
    let mut out = RgbImage::from_pixel(w, h, BACKGROUND);
    image::imageops::overlay(&mut out, img, 0, 0);
    let margin = 40.min(w / 4) as i32;
    let span = (w as i32 - 2 * margin).max(1);
    let x_of = |d: f32| margin + ((d - near) / (far - near).max(1e-6) * span as f32).round() as i32;
    // Rows of the bar, under the picture.
    let y = img.height() as i32;
    {
        let root = BitMapBackend::with_buffer(&mut out, (w, h)).into_drawing_area();
        for x in 0..span {
            let d = near + (far - near) * x as f32 / span as f32;
            let [r, g, b] = depth_color(d.max(1e-6), near, far);
            let _ = root.draw(&Rectangle::new(
                [(margin + x, y + 3), (margin + x + 1, y + 13)],
                RGBColor(r, g, b).filled(),
            ));
        }
        let step = nice_step(far - near, 5.0);
        let digits = if step < 0.1 {
            2
        } else if step < 1.0 {
            1
        } else {
            0
        };
        let style = TextStyle::from((FONT, 12).into_font())
            .color(&RGBColor(230, 230, 230))
            .pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Top,
            ));
        let mut v = (near / step).ceil() * step;
        while v <= far + 1e-6 {
            let x = x_of(v);
            let _ = root.draw(&PathElement::new(
                vec![(x, y + 13), (x, y + 17)],
                RGBColor(230, 230, 230),
            ));
            let _ = root.draw_text(&format!("{v:.digits$} m"), &style, (x, y + 18));
            v += step;
        }
        let _ = root.present();
    }
    out
}

/// The sides of what [`stack`] draws for `rows` panoramas of face size `size` at `scale`.
pub fn stack_sides(size: u32, rows: u32, scale: u32) -> (u64, u64) {
    let (s, n, scale) = (size as u64, rows.max(1) as u64, scale.max(1) as u64);
    (4 * s * scale, (n * s + (n - 1) * GAP as u64) * scale)
}

/// Refuses a picture larger than `MAX_PICTURE_SIDE` on either side, before it is drawn.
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
pub(crate) fn grid(images: &[RgbImage], columns: usize) -> RgbImage {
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

/// What the system sees of a scan: colour, depth (with its scale), normals and mask.
#[cfg(feature = "plot")]
pub fn contact_sheet(scan: &Scan, scale: u32) -> RgbImage {
    let (near, far) = depth_range(&scan.depth);
    let img = stack(
        scan.size,
        &[
            &|i| super::rgb8(scan.color[i]),
            &|i| depth_color(scan.depth[i], near, far),
            &|i| normal_color(scan.normal[i]),
            &|i| if scan.mask[i] == 1 { [255; 3] } else { [0; 3] },
        ],
        scale,
    );
    with_depth_scale(&img, near, far)
}
