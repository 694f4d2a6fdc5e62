//! The frame loaders (7-Scenes, TUM, generic) on folders whose files are cut from the input:
//! parts separated by `|||`, written as the loader's files, then loaded. Small valid images are
//! mixed in by a selector byte so that the loaders get past decoding.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use relpose::geom::Intrinsics;
use relpose::scan::{load_7scenes, load_generic, load_tum};

/// A valid 16x16 colour PNG and 16-bit depth PNG, made once.
fn valid() -> &'static (Vec<u8>, Vec<u8>) {
    static V: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    V.get_or_init(|| {
        let mut c = Vec::new();
        image::RgbImage::from_pixel(16, 16, image::Rgb([80, 90, 100]))
            .write_to(&mut std::io::Cursor::new(&mut c), image::ImageFormat::Png)
            .unwrap();
        let mut d = Vec::new();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(16, 16, image::Luma([1500]))
            .write_to(&mut std::io::Cursor::new(&mut d), image::ImageFormat::Png)
            .unwrap();
        (c, d)
    })
}

fn dir() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("relpose-fuzz-frames-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let mut parts: Vec<&[u8]> = Vec::new();
    let mut start = 0;
    let mut i = 0;
    while i + 3 <= rest.len() {
        if &rest[i..i + 3] == b"|||" {
            parts.push(&rest[start..i]);
            i += 3;
            start = i;
        } else {
            i += 1;
        }
    }
    parts.push(&rest[start..]);
    let part = |k: usize| parts.get(k).copied().unwrap_or(&[]);
    let (color, depth) = valid();
    let d = dir();
    let _ = std::fs::remove_dir_all(d);
    std::fs::create_dir_all(d.join("rgb")).unwrap();
    let write = |name: &str, bytes: &[u8]| std::fs::write(d.join(name), bytes).unwrap();
    // Bit 2 and 3: keep the images valid, so the text files are what is fuzzed.
    let color_bytes = if pick & 4 != 0 {
        color.as_slice()
    } else {
        part(1)
    };
    let depth_bytes = if pick & 8 != 0 {
        depth.as_slice()
    } else {
        part(2)
    };
    match pick % 4 {
        0 => {
            write("camera-intrinsics.txt", part(0));
            write("frame-000000.color.png", color_bytes);
            write("frame-000000.depth.png", depth_bytes);
            write("frame-000000.pose.txt", part(3));
            let _ = load_7scenes(&d.join("frame-000000"));
        }
        1 => {
            write("rgb.txt", part(0));
            write("depth.txt", part(3));
            write("groundtruth.txt", part(4));
            write("rgb/a.png", color_bytes);
            write("rgb/b.png", depth_bytes);
            let k = Intrinsics {
                fx: 14.0,
                fy: 14.0,
                cx: 8.0,
                cy: 8.0,
            };
            let _ = load_tum(d, (pick as usize >> 4) % 3, k);
        }
        _ => {
            let text = String::from_utf8_lossy(part(0));
            let v: Vec<f64> = text
                .split(',')
                .filter_map(|w| w.trim().parse().ok())
                .collect();
            let k = match v.as_slice() {
                [fx, fy, cx, cy, ..] => Intrinsics {
                    fx: *fx,
                    fy: *fy,
                    cx: *cx,
                    cy: *cy,
                },
                _ => Intrinsics {
                    fx: 14.0,
                    fy: 14.0,
                    cx: 8.0,
                    cy: 8.0,
                },
            };
            let scale = v.get(4).copied().unwrap_or(1000.0);
            write("c.png", color_bytes);
            let depth_name = if pick & 16 != 0 { "d.exr" } else { "d.png" };
            write(depth_name, depth_bytes);
            let _ = load_generic(&d.join("c.png"), &d.join(depth_name), k, scale);
        }
    }
});
