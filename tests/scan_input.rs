//! Loading real and synthetic frames, resampling them into scans, and every kind of bad input
//! returning a typed error that names the file.

mod common;

use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use relpose::geom::Intrinsics;
use relpose::scan::{FrameSource, TUM_DEFAULT_INTRINSICS, load_7scenes, load_generic, load_tum};
use relpose::{Compute, Error, Pose, Scan};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sample() -> PathBuf {
    root().join("assets/sample/frame-000010")
}

fn write_depth16(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> u16) {
    ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| Luma([f(x, y)]))
        .save(path)
        .unwrap();
}

fn write_color(path: &Path, w: u32, h: u32) {
    RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, 90]))
        .save(path)
        .unwrap();
}

const K: Intrinsics = Intrinsics {
    fx: 60.0,
    fy: 60.0,
    cx: 31.5,
    cy: 23.5,
};

#[test]
fn shipped_sample_loads_with_intrinsics_pose_and_plausible_depth() {
    for path in [
        sample(),
        root().join("assets/sample/frame-000010.color.jpg"),
        root().join("assets/sample/frame-000010.depth.png"),
    ] {
        let f = load_7scenes(&path).unwrap();
        assert_eq!((f.width, f.height), (640, 480));
        assert_eq!(
            f.intrinsics,
            Intrinsics {
                fx: 585.0,
                fy: 585.0,
                cx: 320.0,
                cy: 240.0
            }
        );
        let pose = f.camera_to_world.expect("pose.txt is read");
        assert!((pose.t.x - -0.34473303).abs() < 1e-6);
        let valid: Vec<f32> = f.depth.iter().copied().filter(|d| *d > 0.0).collect();
        assert!(valid.len() > f.depth.len() / 2);
        assert!(valid.iter().all(|d| (0.2..10.0).contains(d)));
    }
}

#[test]
fn gpu_and_cpu_scans_of_a_real_frame_agree() {
    let frame = load_7scenes(&sample()).unwrap();
    for size in [32u32, 64] {
        let g = Scan::from_frame(&frame, size, Compute::Gpu(common::gpu())).unwrap();
        let c = Scan::from_frame(&frame, size, Compute::Cpu).unwrap();
        let observed = g.mask.iter().filter(|m| **m == 1).count() as f64 / (size * size) as f64;
        // A 585 px focal 640 x 480 sensor covers 1.09 x 0.82 of the face's 2 x 2 tangent square
        // (22%; whole pixels round it up to 25% at s = 32), less the sensor's holes.
        assert!((0.18..0.26).contains(&observed), "observed {observed}");
        // Bounded on the observed pixels (either side's), not diluted by the empty faces.
        let seen: Vec<usize> = (0..g.depth.len())
            .filter(|&i| g.mask[i] == 1 || c.mask[i] == 1)
            .collect();
        let differ = seen.iter().filter(|&&i| g.depth[i] != c.depth[i]).count();
        assert!(
            differ <= 1 + seen.len() / 10_000,
            "{differ} of {} depths differ",
            seen.len()
        );
        let normals_off = seen
            .iter()
            .filter(|&&i| (0..3).any(|k| (g.normal[i][k] - c.normal[i][k]).abs() > 1e-3))
            .count();
        assert!(
            normals_off <= 1 + seen.len() / 10_000,
            "{normals_off} of {} normals differ",
            seen.len()
        );
        // Most observed pixels get a normal, and every normal faces the camera.
        let w = g.width();
        let mut known = 0;
        for i in (0..g.depth.len()).filter(|&i| g.mask[i] == 1) {
            let n = glam::Vec3::from(g.normal[i]);
            if n != glam::Vec3::ZERO {
                known += 1;
                let p =
                    relpose::geom::cube::pixel_point(i as u32 % w, i as u32 / w, g.depth[i], size);
                assert!(n.dot(p) < 0.0 && (n.length() - 1.0).abs() < 1e-4);
            }
        }
        let observed_pixels = g.mask.iter().filter(|m| **m == 1).count();
        assert!(
            known * 10 >= observed_pixels * 8,
            "normals on {known} of {observed_pixels} observed pixels"
        );
        assert!(g.semantic.iter().all(|s| *s == 255));
    }
}

#[test]
fn all_7scenes_dev_frames_load() {
    let dir = root().join("../shared/data/7scenes-dev");
    if !dir.exists() {
        // CI lays shared/ beside the clone; elsewhere the folder is optional.
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is missing in CI",
            dir.display()
        );
        eprintln!("skipping: {} not present", dir.display());
        return;
    }
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".depth.png"))
        .collect();
    frames.sort();
    assert_eq!(frames.len(), 25);
    let poses: Vec<Pose> = frames
        .iter()
        .map(|p| {
            let f = load_7scenes(p).unwrap();
            Scan::from_frame(&f, 32, Compute::Cpu).unwrap();
            f.camera_to_world.unwrap()
        })
        .collect();
    // The relative pose of (a, b) is inverse(pose_b) * pose_a, as the data's README says.
    let rel = Pose::between_cameras(&poses[0], &poses[1]);
    let direct = poses[1].inverse().to_matrix4_nalgebra() * poses[0].to_matrix4_nalgebra();
    assert!((rel.to_matrix4_nalgebra() - direct).abs().max() < 1e-12);
}

#[test]
fn tum_sequence_associates_by_time_and_reads_ground_truth() {
    let dir = common::scratch("tum");
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    write_color(&dir.join("rgb/1.000.png"), 64, 48);
    write_color(&dir.join("rgb/2.000.png"), 64, 48);
    write_depth16(&dir.join("depth/1.010.png"), 64, 48, |_, _| 10_000); // 2 m at scale 5000
    write_depth16(&dir.join("depth/2.005.png"), 64, 48, |x, _| {
        5_000 + x as u16
    });
    std::fs::write(
        dir.join("rgb.txt"),
        "# colour images\n1.000 rgb/1.000.png\n2.000 rgb/2.000.png\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("depth.txt"),
        "# depth\n1.010 depth/1.010.png\n2.005 depth/2.005.png\n",
    )
    .unwrap();
    // 90° about z at time 2.0 (qx qy qz qw).
    let h = std::f64::consts::FRAC_1_SQRT_2;
    std::fs::write(
        dir.join("groundtruth.txt"),
        format!("# tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 1\n2.001 1 2 3 0 0 {h} {h}\n"),
    )
    .unwrap();
    // TUM's default intrinsics are for 640x480: on these 64x48 images the principal point is
    // off the image, which is refused.
    let off = load_tum(&dir, 0, TUM_DEFAULT_INTRINSICS)
        .unwrap_err()
        .to_string();
    assert!(off.contains("principal point"), "{off}");
    let f0 = load_tum(&dir, 0, K).unwrap();
    assert!(f0.depth.iter().all(|d| (*d - 2.0).abs() < 1e-6));
    assert_eq!(f0.camera_to_world.unwrap(), Pose::identity());
    let f1 = FrameSource::Tum {
        dir: dir.clone(),
        index: 1,
        intrinsics: K,
        distortion: None,
    }
    .load()
    .unwrap();
    assert!((f1.depth[3] - 5003.0 / 5000.0).abs() < 1e-6);
    let p = f1.camera_to_world.unwrap();
    assert!((p.t - nalgebra::Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    assert!((p.apply_normal(&nalgebra::Vector3::x()) - nalgebra::Vector3::y()).norm() < 1e-9);
    let err = load_tum(&dir, 2, K).unwrap_err().to_string();
    assert!(err.contains("rgb.txt") && err.contains("index 2"), "{err}");
}

#[test]
fn generic_frames_take_png_or_exr_depth() {
    let dir = common::scratch("generic");
    write_color(&dir.join("c.png"), 64, 48);
    write_depth16(&dir.join("d.png"), 64, 48, |x, y| 1000 + (x + y) as u16);
    let f = load_generic(&dir.join("c.png"), &dir.join("d.png"), K, 1000.0).unwrap();
    assert!((f.depth[64 + 2] - 1.003).abs() < 1e-6);
    let values: Vec<f32> = (0..64 * 48).map(|i| 1.5 + (i % 7) as f32 * 0.01).collect();
    relpose::files::write_exr(
        &dir.join("d.exr"),
        64,
        48,
        &[("Z", &values)],
        relpose::files::ExrPrecision::F32,
    )
    .unwrap();
    let f = load_generic(&dir.join("c.png"), &dir.join("d.exr"), K, 1.0).unwrap();
    assert_eq!(f.depth, values);
    let scan = Scan::from_frame(&f, 16, Compute::Cpu).unwrap();
    assert!(scan.mask.contains(&1));
}

/// The error must be of the expected kind and name the offending file.
fn assert_names(result: relpose::Result<relpose::Frame>, file: &Path, words: &str) {
    let err = result.expect_err("bad input must fail");
    let text = err.to_string();
    assert!(
        text.contains(&file.display().to_string()),
        "`{text}` does not name {}",
        file.display()
    );
    assert!(
        text.to_lowercase().contains(words),
        "`{text}` does not say `{words}`"
    );
    assert!(
        matches!(err, Error::Io { .. } | Error::BadFile { .. }),
        "{err:?}"
    );
}

#[test]
fn bad_inputs_are_typed_errors_naming_the_file() {
    let dir = common::scratch("bad");
    let p = |n: &str| dir.join(n);
    write_color(&p("c.png"), 64, 48);
    write_depth16(&p("d.png"), 64, 48, |_, _| 1500);
    let generic = |c: &str, d: &str| load_generic(&p(c), &p(d), K, 1000.0);

    assert_names(
        generic("missing.png", "d.png"),
        &p("missing.png"),
        "no such file",
    );
    assert_names(
        generic("c.png", "missing.png"),
        &p("missing.png"),
        "no such file",
    );

    std::fs::write(p("garbage.png"), b"\x89PNG\r\n\x1a\n this is not a png").unwrap();
    assert_names(generic("c.png", "garbage.png"), &p("garbage.png"), "image");
    assert_names(generic("garbage.png", "d.png"), &p("garbage.png"), "image");

    GrayImage::from_pixel(64, 48, Luma([100]))
        .save(p("d8.png"))
        .unwrap();
    assert_names(generic("c.png", "d8.png"), &p("d8.png"), "8-bit");

    write_color(&p("c_big.png"), 80, 48);
    assert_names(generic("c_big.png", "d.png"), &p("c_big.png"), "80x48");

    write_depth16(&p("zero.png"), 64, 48, |_, _| 0);
    assert_names(
        generic("c.png", "zero.png"),
        &p("zero.png"),
        "only 0 of 3072 pixels",
    );

    let mut nan = vec![1.0f32; 64 * 48];
    nan[64 * 5 + 7] = f32::NAN;
    relpose::files::write_exr(
        &p("nan.exr"),
        64,
        48,
        &[("Z", &nan)],
        relpose::files::ExrPrecision::F32,
    )
    .unwrap();
    assert_names(generic("c.png", "nan.exr"), &p("nan.exr"), "(7, 5)");

    write_depth16(&p("wide.png"), 20_000, 1, |_, _| 1000);
    assert_names(generic("c.png", "wide.png"), &p("wide.png"), "20000x1");
    write_depth16(&p("tiny.png"), 4, 4, |_, _| 1000);
    assert_names(generic("c.png", "tiny.png"), &p("tiny.png"), "4x4");

    // 7-Scenes folders: missing intrinsics, broken pose.
    let seven = common::scratch("bad7");
    std::fs::copy(
        root().join("assets/sample/frame-000010.color.jpg"),
        seven.join("frame-000001.color.jpg"),
    )
    .unwrap();
    std::fs::copy(
        root().join("assets/sample/frame-000010.depth.png"),
        seven.join("frame-000001.depth.png"),
    )
    .unwrap();
    let frame = seven.join("frame-000001");
    assert_names(
        load_7scenes(&frame),
        &seven.join("camera-intrinsics.txt"),
        "no such file",
    );
    std::fs::copy(
        root().join("assets/sample/camera-intrinsics.txt"),
        seven.join("camera-intrinsics.txt"),
    )
    .unwrap();
    std::fs::write(
        seven.join("frame-000001.pose.txt"),
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n",
    )
    .unwrap();
    assert_names(
        load_7scenes(&frame),
        &seven.join("frame-000001.pose.txt"),
        "16 numbers",
    );
    std::fs::write(
        seven.join("frame-000001.pose.txt"),
        "2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",
    )
    .unwrap();
    assert_names(
        load_7scenes(&frame),
        &seven.join("frame-000001.pose.txt"),
        "not a rotation",
    );
    std::fs::remove_file(seven.join("frame-000001.pose.txt")).unwrap();
    assert!(load_7scenes(&frame).unwrap().camera_to_world.is_none());
}

#[test]
fn bad_face_sizes_and_frames_are_rejected() {
    let frame = load_7scenes(&sample()).unwrap();
    for size in [0, 6, 33, 2048] {
        assert!(
            matches!(
                Scan::from_frame(&frame, size, Compute::Cpu),
                Err(Error::BadInput(_))
            ),
            "size {size}"
        );
    }
    let mut broken = frame.clone();
    broken.depth.pop();
    assert!(Scan::from_frame(&broken, 32, Compute::Cpu).is_err());
    let mut blind = frame.clone();
    blind.intrinsics.fx = -1.0;
    assert!(Scan::from_frame(&blind, 32, Compute::Cpu).is_err());
}

#[test]
fn cli_scan_show_writes_a_sheet_and_reports_bad_input_without_panicking() {
    let dir = common::scratch("cli");
    let out = dir.join("view.png");
    let run = common::relpose;
    let sample = sample();
    let ok = run(&[
        "scan",
        "show",
        sample.to_str().unwrap(),
        "--size",
        "32",
        "--out",
        out.to_str().unwrap(),
        "--scale",
        "2",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let sheet = image::open(&out).unwrap();
    assert_eq!(
        (sheet.width(), sheet.height()),
        (
            2 * 4 * 32,
            2 * (4 * 32 + 3 * 4) + relpose::scan::sheet::SCALE_BAR_HEIGHT
        ),
        "four panoramas and the depth scale under them"
    );
    let missing = dir.join("nothing-here");
    let bad = run(&[
        "scan",
        "show",
        missing.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("nothing-here") && !stderr.contains("panicked"),
        "{stderr}"
    );
    for cmd in [
        &["--help"][..],
        &["info", "--help"],
        &["scan", "--help"],
        &["scan", "show", "--help"],
    ] {
        assert!(run(cmd).status.success(), "{cmd:?}");
    }
}
