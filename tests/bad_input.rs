//! Hostile input, one case per root cause: every file relpose reads is refused with a typed
//! error that names it and the problem, before anything large is allocated, without blocking
//! on what is not a regular file, and nothing is ever written over what is not one. The corpus
//! is made here from the shipped sample frame and a tiny rendered dataset; no blob is committed.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor};
use relpose::net::ModelSpec;
use relpose::net::candle::CandleNet;
use relpose::scan::load_7scenes;
use relpose::synth::Layout;
use relpose::synth::dataset::{self, parse_manifest, read_manifest, read_view};
use relpose::synth::pairs::PairSet;
use relpose::train::{TrainOptions, Trainer};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The error's text names `file` and says `words` (case-insensitive).
fn assert_says<T>(result: relpose::Result<T>, file: &Path, words: &str) {
    let Err(e) = result else {
        panic!(
            "bad input was accepted (expected an error naming {})",
            file.display()
        );
    };
    let text = e.to_string();
    assert!(
        text.contains(&file.display().to_string()),
        "`{text}` does not name {}",
        file.display()
    );
    assert!(
        text.to_lowercase().contains(&words.to_lowercase()),
        "`{text}` does not say `{words}`"
    );
}

/// A copy of the shipped sample frame 10 in its own folder; returns the folder (removed when
/// it goes) and the frame's prefix.
fn sample_copy(name: &str) -> (common::Scratch, PathBuf) {
    let dir = common::scratch(name);
    for suffix in ["color.jpg", "depth.png", "pose.txt"] {
        std::fs::copy(
            root().join(format!("assets/sample/frame-000010.{suffix}")),
            dir.join(format!("frame-000010.{suffix}")),
        )
        .unwrap();
    }
    std::fs::copy(
        root().join("assets/sample/camera-intrinsics.txt"),
        dir.join("camera-intrinsics.txt"),
    )
    .unwrap();
    let frame = dir.join("frame-000010");
    (dir, frame)
}

fn sibling(frame: &Path, suffix: &str) -> PathBuf {
    frame.with_file_name(format!("frame-000010{suffix}"))
}

fn write_depth16(path: &Path, w: u32, h: u32, value: u16) {
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(w, h, image::Luma([value]))
        .save(path)
        .unwrap();
}

#[test]
fn torn_and_implausible_frames_are_refused_naming_the_file() {
    let (_dir, frame) = sample_copy("bad_frames");
    let k = frame.with_file_name("camera-intrinsics.txt");
    let color = sibling(&frame, ".color.jpg");
    let depth = sibling(&frame, ".depth.png");
    let pose = sibling(&frame, ".pose.txt");
    assert!(load_7scenes(&frame).is_ok());

    // A JPEG cut to 2 KB decodes as grey blocks unless its missing end is noticed.
    let jpeg = std::fs::read(&color).unwrap();
    std::fs::write(&color, &jpeg[..2048]).unwrap();
    assert_says(load_7scenes(&frame), &color, "truncated");
    std::fs::write(&color, &jpeg).unwrap();

    for (text, words) in [
        ("585 0 320\n0 585 240\n1 2 3\n", "0 0 1"),
        ("585 9 320\n0 585 240\n0 0 1\n", "skew"),
        ("1e-300 0 320\n0 1e-300 240\n0 0 1\n", "field of view"),
        ("585 0 320\n0 585 240\n0 0 nan\n", "finite"),
        ("585 0 9000\n0 585 240\n0 0 1\n", "principal point"),
        ("585 0 320 0 585\n", "9 numbers"),
    ] {
        std::fs::write(&k, text).unwrap();
        assert_says(load_7scenes(&frame), &k, words);
    }
    std::fs::copy(root().join("assets/sample/camera-intrinsics.txt"), &k).unwrap();

    std::fs::write(&pose, "1 0 0 1e300\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    assert_says(load_7scenes(&frame), &pose, "translation");
    std::fs::write(&pose, "1 0 0 inf\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    assert_says(load_7scenes(&frame), &pose, "finite");
    std::fs::remove_file(&pose).unwrap();

    // Every pixel 1 mm: nothing a room sensor reads.
    write_depth16(&depth, 640, 480, 1);
    assert_says(load_7scenes(&frame), &depth, "depth scale");
    // Too many pixels for the GPU's buffers, checked from the header.
    write_depth16(&depth, 2500, 2500, 1000);
    assert_says(load_7scenes(&frame), &depth, "pixels");

    write_depth16(&depth, 640, 480, 1000);
    assert!(load_7scenes(&frame).is_ok());

    // A depth image given as the colour image.
    std::fs::remove_file(&color).unwrap();
    let color_png = sibling(&frame, ".color.png");
    write_depth16(&color_png, 640, 480, 1000);
    assert_says(load_7scenes(&frame), &color_png, "16-bit grey");

    // A folder given as a frame.
    let dir = frame.parent().unwrap();
    assert_says(load_7scenes(dir), dir, "is a directory");
}

#[test]
fn tum_lists_that_leave_the_sequence_or_place_the_camera_far_away_are_refused() {
    let dir = common::scratch("bad_tum");
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 100, 110]))
        .save(dir.join("rgb/1.png"))
        .unwrap();
    write_depth16(&dir.join("d.png"), 64, 48, 10_000);
    std::fs::write(dir.join("depth.txt"), "1.0 d.png\n").unwrap();
    let k = relpose::geom::Intrinsics {
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
    };
    let rgb = dir.join("rgb.txt");
    for entry in ["/etc/passwd", "../outside.png"] {
        std::fs::write(&rgb, format!("1.0 {entry}\n")).unwrap();
        assert_says(
            relpose::scan::load_tum(&dir, 0, k),
            &rgb,
            "not a path inside",
        );
    }
    std::fs::write(&rgb, "1.0 rgb/1.png\n").unwrap();
    assert!(relpose::scan::load_tum(&dir, 0, k).is_ok());
    let gt = dir.join("groundtruth.txt");
    std::fs::write(&gt, "1.0 1e300 0 0 0 0 0 1\n").unwrap();
    assert_says(relpose::scan::load_tum(&dir, 0, k), &gt, "translation");
}

#[test]
fn float_depth_that_is_infinite_huge_or_claims_a_huge_size_is_refused() {
    let dir = common::scratch("bad_exr");
    let color = dir.join("c.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 100, 110]))
        .save(&color)
        .unwrap();
    let k = relpose::geom::Intrinsics {
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
    };
    let write = |name: &str, w: usize, h: usize, values: &[f32]| {
        let path = dir.join(name);
        relpose::files::write_exr(
            &path,
            w,
            h,
            &[("Z", values)],
            relpose::files::ExrPrecision::F32,
        )
        .unwrap();
        path
    };
    let generic = |depth: &Path| relpose::scan::load_generic(&color, depth, k, 1.0);

    let mut inf = vec![2.0f32; 64 * 48];
    inf[64 * 3 + 5] = f32::INFINITY;
    let p = write("inf.exr", 64, 48, &inf);
    assert_says(generic(&p), &p, "(5, 3)");
    let p = write("huge.exr", 64, 48, &vec![3e38f32; 64 * 48]);
    assert_says(generic(&p), &p, "depth scale");

    // A 64x48 file whose header claims 40000 x 40000: refused from the header, in no time
    // and without the gigabytes decoding it would take.
    let p = write("claims.exr", 64, 48, &vec![2.0f32; 64 * 48]);
    let mut bytes = std::fs::read(&p).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("an EXR header has a data window")
        + key.len()
        + 4;
    bytes[at + 8..at + 12].copy_from_slice(&39_999i32.to_le_bytes());
    bytes[at + 12..at + 16].copy_from_slice(&39_999i32.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let started = std::time::Instant::now();
    assert_says(generic(&p), &p, "40000x40000");
    // Refused from the header, not after decoding 1.6 billion pixels (minutes): a bound no
    // busy machine comes near.
    assert!(started.elapsed().as_secs_f64() < 120.0);
}

#[cfg(unix)]
#[test]
fn fifos_links_that_loop_and_device_nodes_are_neither_read_nor_replaced() {
    let (_dir, frame) = sample_copy("bad_special");
    let depth = sibling(&frame, ".depth.png");
    std::fs::remove_file(&depth).unwrap();
    let fifo = |p: &Path| {
        let ok = std::process::Command::new("mkfifo")
            .arg(p)
            .status()
            .unwrap()
            .success();
        assert!(ok, "mkfifo {}", p.display());
    };
    // Opening a FIFO for reading blocks until a writer comes: it must not be opened at all.
    fifo(&depth);
    assert_says(load_7scenes(&frame), &depth, "not a regular file");
    std::fs::remove_file(&depth).unwrap();
    std::os::unix::fs::symlink(&depth, &depth).unwrap();
    assert_says(load_7scenes(&frame), &depth, "symbolic links");

    // An --out that is a FIFO or a device is left alone.
    let out = frame.with_file_name("out.fifo");
    fifo(&out);
    let written = relpose::files::write_bytes_atomic(&out, b"png");
    assert_says(written, &out, "not a regular file");
    use std::os::unix::fs::FileTypeExt;
    assert!(
        std::fs::symlink_metadata(&out)
            .unwrap()
            .file_type()
            .is_fifo()
    );
    let null = Path::new("/dev/null");
    assert_says(
        relpose::files::write_bytes_atomic(null, b"x"),
        null,
        "not a regular file",
    );
    let folder = frame.parent().unwrap();
    assert_says(
        relpose::files::write_bytes_atomic(folder, b"x"),
        folder,
        "not a regular file",
    );
}

fn tiny_spec() -> ModelSpec {
    ModelSpec::new(common::tiny_net_config()).unwrap()
}

/// Writes `net`'s parameters with `change` applied to each, as safetensors.
fn write_changed(net: &CandleNet, path: &Path, change: impl Fn(&Tensor) -> Tensor) {
    let changed: std::collections::HashMap<String, Tensor> = net
        .params
        .iter()
        .map(|(k, t)| (k.clone(), change(t)))
        .collect();
    candle_core::safetensors::save(&changed, path).unwrap();
}

#[test]
fn weights_that_are_not_finite_floats_are_refused() {
    let dir = common::scratch("bad_weights");
    let net = CandleNet::init(tiny_spec(), &Device::Cpu, 1).unwrap();
    let path = dir.join("w.safetensors");
    net.save(&path).unwrap();
    assert!(CandleNet::load(tiny_spec(), &path, &Device::Cpu).is_ok());
    for (what, words, change) in [
        (
            "NaN",
            "NaN",
            Box::new(|t: &Tensor| (t * f64::NAN).unwrap()) as Box<dyn Fn(&Tensor) -> Tensor>,
        ),
        (
            "Inf",
            "inf",
            Box::new(|t: &Tensor| (t.ones_like().unwrap() * f64::INFINITY).unwrap()),
        ),
        (
            "u8",
            "dtype",
            Box::new(|t: &Tensor| t.to_dtype(DType::U8).unwrap()),
        ),
    ] {
        write_changed(&net, &path, change);
        let loaded = CandleNet::load(tiny_spec(), &path, &Device::Cpu);
        assert!(loaded.is_err(), "{what} weights were accepted");
        assert_says(loaded, &path, words);
    }
    std::fs::write(&path, b"\x08\0\0\0\0\0\0\0{}garbage").unwrap();
    assert_says(
        CandleNet::load(tiny_spec(), &path, &Device::Cpu),
        &path,
        "safetensors",
    );
}

/// A dataset of 32-px rooms with one room of the train split (rendered once per test binary).
fn tiny_dataset() -> &'static Path {
    static DATA: OnceLock<PathBuf> = OnceLock::new();
    DATA.get_or_init(|| {
        let root = common::scratch("bad_dataset");
        let rooms = common::rooms_for(23, 1, 0);
        dataset::generate(
            common::gpu(),
            &root,
            rooms,
            32,
            23,
            Layout::Independent,
            |_, _| {},
        )
        .unwrap();
        root.keep()
    })
}

/// A copy of the tiny dataset that a test may spoil.
fn dataset_copy(name: &str) -> common::Scratch {
    let copy = common::scratch(name);
    let ok = std::process::Command::new("cp")
        .arg("-r")
        .arg(format!("{}/.", tiny_dataset().display()))
        .arg(&copy)
        .status()
        .unwrap()
        .success();
    assert!(ok);
    copy
}

fn train_room(data: &Path) -> PathBuf {
    dataset::rooms_in_split(data, dataset::Split::Train).unwrap()[0]
        .0
        .clone()
}

fn tiny_options() -> TrainOptions {
    let mut o = TrainOptions::new(common::tiny_net_config());
    o.pairs_per_batch = 1;
    o.descriptor_samples = 16;
    o
}

#[test]
fn checkpoints_with_broken_meta_or_moments_are_refused() {
    let data = dataset_copy("bad_ckpt_data");
    let dir = common::scratch("bad_ckpt");
    let ckpt = dir.join("checkpoint.safetensors");
    let mut t = Trainer::new(tiny_options(), &data).unwrap();
    t.step().unwrap();
    t.save_checkpoint(&ckpt).unwrap();
    assert!(Trainer::resume(tiny_options(), &data, &ckpt).is_ok());
    let tensors = candle_core::safetensors::load(&ckpt, &Device::Cpu).unwrap();
    let spoil = |key: &str, with: Tensor| {
        let mut all = tensors.clone();
        all.insert(key.to_string(), with);
        candle_core::safetensors::save(&all, &ckpt).unwrap();
    };
    for meta in [vec![], vec![1u32]] {
        spoil(
            "meta.step_rng",
            Tensor::new(meta.as_slice(), &Device::Cpu).unwrap(),
        );
        assert_says(
            Trainer::resume(tiny_options(), &data, &ckpt),
            &ckpt,
            "meta.step_rng",
        );
    }
    let moment = tensors
        .keys()
        .find(|k| k.starts_with("adam.m."))
        .unwrap()
        .clone();
    spoil(&moment, (&tensors[&moment] * f64::NAN).unwrap());
    assert_says(
        Trainer::resume(tiny_options(), &data, &ckpt),
        &ckpt,
        "finite",
    );
}

#[test]
fn manifests_that_lie_or_point_outside_the_dataset_are_refused() {
    let data = dataset_copy("bad_manifest");
    let room = train_room(&data);
    let path = room.join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let parse = |v: &serde_json::Value| parse_manifest(&v.to_string(), &path);
    assert!(parse(&json).is_ok());
    let changed = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = json.clone();
        f(&mut v);
        v
    };
    for (what, words, v) in [
        (
            "negative intrinsics",
            "face_intrinsics",
            changed(&|v| v["face_intrinsics"]["fx"] = (-16.0).into()),
        ),
        (
            "face size 0",
            "face size 0",
            changed(&|v| v["face_size"] = 0.into()),
        ),
        (
            "absolute view",
            "plain file stem",
            changed(&|v| v["views"][0]["name"] = "/etc/passwd".into()),
        ),
        (
            "escaping view",
            "plain file stem",
            changed(&|v| v["views"][0]["name"] = "../../x".into()),
        ),
        (
            "no views",
            "1 to",
            changed(&|v| v["views"] = serde_json::json!([])),
        ),
        (
            "quaternion against matrix",
            "quaternion",
            changed(&|v| {
                v["views"][0]["camera_to_room"]["quaternion_wxyz"] =
                    serde_json::json!([0.0, 1.0, 0.0, 0.0])
            }),
        ),
        (
            "far translation",
            "translation",
            changed(&|v| v["views"][0]["camera_to_room"]["matrix"][0][3] = 1e300.into()),
        ),
    ] {
        let r = parse(&v);
        assert!(r.is_err(), "{what} was accepted");
        assert_says(r, &path, words);
    }

    // Training pairs two views of a room: one view is an error, not a division by zero.
    let one = changed(&|v| {
        let first = v["views"][0].clone();
        v["views"] = serde_json::json!([first]);
    });
    std::fs::write(&path, one.to_string()).unwrap();
    assert_says(Trainer::new(tiny_options(), &data), &path, "two views");
    std::fs::write(&path, &text).unwrap();

    // A rendered depth with an Inf in it.
    let m = read_manifest(&room).unwrap();
    let exr = room.join(format!("{}.depth.exr", m.views[1].name));
    let mut depth = vec![1.5f32; 4 * 32 * 32];
    depth[7] = f32::INFINITY;
    relpose::files::write_exr(
        &exr,
        128,
        32,
        &[("Z", &depth)],
        relpose::files::ExrPrecision::F32,
    )
    .unwrap();
    assert_says(read_view(&room, &m, 1), &exr, "(7, 0)");
}

#[test]
fn pair_lists_that_are_empty_or_inconsistent_are_refused() {
    let path = Path::new("pairs.json");
    let pair = serde_json::json!({
        "room": "room_00000", "a": 0, "b": 3, "overlap": 0.3, "bucket": "[0.1,0.5)",
        "pose": {"matrix": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]}
    });
    let list = serde_json::json!({
        "format_version": 1, "face_size": 64, "split": "test", "seed": 0, "pairs": [pair]
    });
    assert!(PairSet::parse(&list.to_string(), path).is_ok());
    let changed = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = list.clone();
        f(&mut v);
        v.to_string()
    };
    for (what, words, text) in [
        (
            "version 99",
            "format version 99",
            changed(&|v| v["format_version"] = 99.into()),
        ),
        (
            "face size 0",
            "face size 0",
            changed(&|v| v["face_size"] = 0.into()),
        ),
        (
            "no pairs",
            "1 to",
            changed(&|v| v["pairs"] = serde_json::json!([])),
        ),
        (
            "a == b",
            "itself",
            changed(&|v| v["pairs"][0]["b"] = 0.into()),
        ),
        (
            "unknown bucket",
            "bucket",
            changed(&|v| v["pairs"][0]["bucket"] = "[2,3]".into()),
        ),
        (
            "overlap 7",
            "overlap",
            changed(&|v| v["pairs"][0]["overlap"] = 7.0.into()),
        ),
        (
            "escaping room",
            "plain folder",
            changed(&|v| v["pairs"][0]["room"] = "../../etc".into()),
        ),
    ] {
        let r = PairSet::parse(&text, path);
        assert!(r.is_err(), "{what} was accepted");
        assert_says(r, path, words);
    }

    // A batch list line with an unknown bucket is that pair's error, not a silent bucket.
    let dir = common::scratch("bad_batch_list");
    let batch = dir.join("pairs.jsonl");
    std::fs::write(
        &batch,
        "{\"a\": \"x\", \"b\": \"y\", \"bucket\": \"[7,8]\"}\n{\"a\": \"x\", \"b\": \"y\"}\n",
    )
    .unwrap();
    let lines = relpose::pipeline::batch::read_pairs(&batch).unwrap();
    assert!(lines[0].1.as_ref().unwrap_err().contains("bucket"));
    assert!(lines[1].1.is_ok());

    // Results written over the list itself, or over a file that holds something else, would
    // destroy it: both are refused and the file is left as it was.
    use relpose::pipeline::batch::{Outcome, PairLine};
    let never =
        |_: &PairLine, _: &Path| -> relpose::Result<Outcome> { panic!("nothing may be aligned") };
    let before = std::fs::read(&batch).unwrap();
    let options = relpose::pipeline::batch::BatchOptions::default();
    let r = relpose::pipeline::batch::run(&batch, &batch, &options, never, |_| {}, |_, _| {});
    assert_says(r, &batch, "would overwrite the pair list");
    let notes = dir.join("notes.txt");
    std::fs::write(&notes, "my notes\nmore notes\n").unwrap();
    let r = relpose::pipeline::batch::run(&batch, &notes, &options, never, |_| {}, |_, _| {});
    assert_says(r, &notes, "not a results file");
    assert_eq!(std::fs::read(&batch).unwrap(), before);
    assert_eq!(
        std::fs::read_to_string(&notes).unwrap(),
        "my notes\nmore notes\n"
    );
}

#[test]
fn matcher_parameters_out_of_range_are_refused() {
    use relpose::pipeline::PipelineParams;
    let path = root().join("assets/model/pipeline-small64.json");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(PipelineParams::parse(&text, &path).is_ok());
    for (from, to, words) in [
        ("\"check_every\": 10", "\"check_every\": 0", "check_every"),
        (
            "\"alternations\": 5",
            "\"alternations\": 1000000000",
            "alternations",
        ),
        (
            "\"alternations\": 5",
            "\"alternations\": 1e9",
            "`matcher.fit.alternations`: invalid type",
        ),
        ("\"eps\": 0.1", "\"eps\": 0", "fit.eps"),
        (
            "\"unobserved_weight\": 0.5",
            "\"unobserved_weight\": 7",
            "unobserved_weight",
        ),
        (
            "\"max_keypoints\": 200",
            "\"max_keypoints\": 0",
            "max_keypoints",
        ),
        (
            "\"observed_keypoints\": 200",
            "\"observed_keypoints\": 100000000",
            "observed_keypoints",
        ),
        // Each bounded, but together a matching of many minutes.
        (
            "\"alternations\": 5",
            "\"alternations\": 20",
            "power iterations per matching",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let r = PipelineParams::parse(&text.replace(from, to), &path);
        assert!(r.is_err(), "{to} was accepted");
        assert_says(r, &path, words);
    }
}

/// A parameter file's recurrent steps are a whole number from 1 to 16.
#[test]
fn parameter_files_with_steps_out_of_range_are_refused() {
    use relpose::pipeline::PipelineParams;
    let path = root().join("assets/model/pipeline-sensor64.json");
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(PipelineParams::parse(&text, &path).unwrap().steps, Some(2));
    let too_many = "\"steps\": 17";
    for (to, words) in [
        ("\"steps\": 0", "steps: 0 recurrent steps"),
        (too_many, "recurrent steps; expected 1 to 16"),
        ("\"steps\": 2.5", "`steps`: invalid type"),
        ("\"steps\": -1", "`steps`"),
    ] {
        let r = PipelineParams::parse(&text.replace("\"steps\": 2", to), &path);
        assert!(r.is_err(), "{to} was accepted");
        assert_says(r, &path, words);
    }
}

#[test]
fn cli_refuses_pictures_too_large_and_counts_of_zero_before_any_work() {
    let sample = root().join("assets/sample/frame-000010");
    let dir = common::scratch("bad_cli");
    let out = dir.join("sheet.png");
    let run = |args: &[&str]| {
        let o = common::relpose(args);
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    // Refused before the frame is even read.
    for (flag, value, words) in [
        ("--scale", "1000", "--scale"),
        ("--size", "0", "face size 0"),
    ] {
        let started = std::time::Instant::now();
        let (code, err) = run(&[
            "scan",
            "show",
            sample.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            flag,
            value,
        ]);
        assert_eq!(code, Some(1), "{err}");
        assert!(err.contains(words) && !err.contains("panicked"), "{err}");
        // Refused before the frame is read: far under this even on a busy machine.
        assert!(started.elapsed().as_secs_f64() < 120.0);
    }
    let data = tiny_dataset().to_str().unwrap();
    // An output folder where a file is.
    let file = dir.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let (code, err) = run(&[
        "synth",
        "--rooms",
        "1",
        "--size",
        "16",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("not a folder"), "{err}");
    for args in [
        &[
            "synth",
            "preview",
            data,
            "--out",
            out.to_str().unwrap(),
            "--views",
            "0",
        ][..],
        &[
            "eval",
            "completion",
            "--weights",
            "w",
            "--data",
            data,
            "--views",
            "0",
        ],
        &[
            "synth",
            "pairs",
            data,
            "--out",
            out.to_str().unwrap(),
            "--per-bucket",
            "0",
        ],
    ] {
        let (code, err) = run(args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains("0"), "{err}");
    }
    assert!(!out.exists());
    // An empty results file is not an all-NaN table.
    let results = dir.join("results.jsonl");
    std::fs::write(&results, "").unwrap();
    let (code, err) = run(&["eval", "table", results.to_str().unwrap()]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("results.jsonl"), "{err}");
}

#[test]
fn weights_and_data_of_different_face_sizes_say_which_disagree() {
    // The shipped weights complete 64-px faces; the tiny dataset has 32-px ones.
    let weights = root().join("assets/model/small64-f16.safetensors");
    let o = common::relpose(&[
        "eval",
        "completion",
        "--weights",
        weights.to_str().unwrap(),
        "--data",
        tiny_dataset().to_str().unwrap(),
        "--split",
        "train",
        "--views",
        "1",
        "--device",
        "cpu",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("small64-f16.safetensors")
            && err.contains("64-pixel")
            && err.contains("32-pixel"),
        "{err}"
    );
}

#[test]
fn a_pair_list_whose_poses_disagree_with_the_dataset_is_refused() {
    use relpose::synth::observe::Observation;
    let data = tiny_dataset();
    let mut set = relpose::synth::pairs::sample_pairs(
        data,
        1,
        dataset::Split::Train,
        0,
        Observation::Full,
        |_, _| {},
    )
    .unwrap();
    assert!(relpose::eval::oracle::load_pairs(data, &set, None).is_ok());
    let p = &mut set.pairs[0];
    p.pose = relpose::geom::Pose::from_axis_angle(nalgebra::Vector3::y(), 0.2, p.pose.t);
    let manifest = data.join(&p.room).join("manifest.json");
    assert_says(
        relpose::eval::oracle::load_pairs(data, &set, None),
        &manifest,
        "pair list's pose",
    );
}

#[test]
fn a_problem_found_inside_the_pipeline_names_the_scans() {
    use relpose::pipeline::Aligner;
    use relpose::{Compute, Scan};
    let net = CandleNet::init(tiny_spec(), &Device::Cpu, 3).unwrap();
    let frame =
        |n: &str| load_7scenes(&root().join(format!("assets/sample/frame-0000{n}"))).unwrap();
    let mut a = Scan::from_frame(&frame("10"), 32, Compute::Cpu).unwrap();
    let b = Scan::from_frame(&frame("50"), 32, Compute::Cpu).unwrap();
    // What no loader lets through, made by hand: a colour that is not a number.
    let seen = a.mask.iter().position(|m| *m == 1).unwrap();
    a.color[seen] = [f32::NAN; 3];
    let aligner = Aligner::new(
        relpose::pipeline::Model::new(
            relpose::net::complete::Completer::candle(&net),
            relpose::pipeline::PipelineParams::of_matcher(relpose::pose::Matcher::default()),
        ),
        Compute::Cpu,
    );
    let Err(e) = aligner.align(&a, &b) else {
        panic!("a NaN colour was aligned");
    };
    let text = e.to_string();
    assert!(
        text.contains("frame-000010")
            && text.contains("frame-000050")
            && text.contains("not finite"),
        "`{text}` does not name the scans and the problem"
    );
}

#[test]
fn a_reader_that_has_left_ends_the_output_without_a_panic() {
    use std::process::{Command, Stdio};
    // `relpose ... | head`: the pipe's reader is gone before the first line is written.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let table = root().join("assets/results/7scenes-dev/ours.jsonl");
    let out = Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args(["eval", "table", table.to_str().unwrap()])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_ne!(out.status.code(), Some(101), "{err}");
    assert!(err.is_empty(), "{err}");
}

/// Files first, then the terminal (issue 52, "the terminal side"): with stdout's reader gone
/// before anything is printed, align still writes its files and exits 0, and eval table still
/// writes its JSON; stdout on a full device is an error message and exit 1, never a panic;
/// stderr on a full device costs only the messages.
#[cfg(unix)]
#[test]
fn a_closed_or_full_terminal_costs_no_file_and_never_panics() {
    use std::process::{Command, Stdio};
    let dir = common::scratch("terminal_side");
    let bin = env!("CARGO_BIN_EXE_relpose");
    let (json, ply) = (dir.join("o.json"), dir.join("o.ply"));
    let closed = |args: &[&str]| {
        let mut child = Command::new(bin)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        drop(child.stdout.take()); // the reader leaves before the first line
        child.wait().unwrap()
    };
    let pair = ["assets/sample/frame-000010", "assets/sample/frame-000050"];
    let status = closed(&[
        "align",
        pair[0],
        pair[1],
        "--json",
        json.to_str().unwrap(),
        "--ply",
        ply.to_str().unwrap(),
        "--ply-png",
    ]);
    assert_eq!(status.code(), Some(0));
    assert!(json.is_file() && ply.is_file() && dir.join("o.png").is_file());
    // A results file to tabulate: batch's line for the sample pair.
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let list = dir.join("pairs.jsonl");
    let truth = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
    std::fs::write(
        &list,
        format!(
            "{{\"a\": \"{}\", \"b\": \"{}\", \"pose\": {truth}}}\n",
            sample.join("frame-000010").display(),
            sample.join("frame-000050").display()
        ),
    )
    .unwrap();
    let results = dir.join("r.jsonl");
    let status = closed(&[
        "batch",
        list.to_str().unwrap(),
        "--out",
        results.to_str().unwrap(),
    ]);
    assert_eq!(status.code(), Some(0));
    let table = dir.join("t.json");
    let status = closed(&[
        "eval",
        "table",
        results.to_str().unwrap(),
        "--json",
        table.to_str().unwrap(),
    ]);
    assert_eq!(status.code(), Some(0));
    assert!(table.is_file());
    // stdout on a full device: said, exit 1, the file written all the same.
    let full = || {
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap()
    };
    let table2 = dir.join("t2.json");
    let out = Command::new(bin)
        .args([
            "eval",
            "table",
            results.to_str().unwrap(),
            "--json",
            table2.to_str().unwrap(),
        ])
        .stdout(full())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("writing to stdout") && !err.contains("panicked"),
        "{err}"
    );
    assert!(table2.is_file());
    // stderr on a full device: the error is lost, the exit code is not, and nothing panics.
    let out = Command::new(bin)
        .args(["align", "no-such-frame", pair[1]])
        .stderr(full())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
}
