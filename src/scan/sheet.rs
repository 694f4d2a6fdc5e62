//! A contact sheet of what the system sees of a scan: colour, depth, normals and mask panoramas
//! stacked top to bottom, each `s x 4s`, scaled up by an integer factor.

use image::{Rgb, RgbImage};

use super::Scan;

const GAP: u32 = 4;

/// Depth to a colour ramp (near = yellow, far = blue); unknown = black.
fn depth_color(d: f32, near: f32, far: f32) -> [u8; 3] {
    if d <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((d - near) / (far - near).max(1e-6)).clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32| (a + (b - a) * t).round() as u8;
    [lerp(250.0, 40.0), lerp(230.0, 60.0), lerp(60.0, 180.0)]
}

pub fn contact_sheet(scan: &Scan, scale: u32) -> RgbImage {
    let (s, w) = (scan.size, scan.width());
    let scale = scale.max(1);
    let valid: Vec<f32> = scan.depth.iter().copied().filter(|d| *d > 0.0).collect();
    let near = valid.iter().copied().fold(f32::MAX, f32::min);
    let far = valid.iter().copied().fold(0.0, f32::max);
    let rows: [Box<dyn Fn(usize) -> [u8; 3]>; 4] = [
        Box::new(|i| scan.color[i].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)),
        Box::new(|i| depth_color(scan.depth[i], near, far)),
        Box::new(|i| {
            let n = scan.normal[i];
            if n == [0.0; 3] {
                [0, 0, 0]
            } else {
                n.map(|c| ((c * 0.5 + 0.5) * 255.0).round() as u8)
            }
        }),
        Box::new(|i| if scan.mask[i] == 1 { [255; 3] } else { [0; 3] }),
    ];
    let mut img = RgbImage::from_pixel(w * scale, (4 * s + 3 * GAP) * scale, Rgb([48, 48, 48]));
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
