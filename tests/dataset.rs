//! Dataset files: determinism to the byte, resuming, round trips, typed errors for malformed
//! files, pair sampling by overlap bucket, and the synth commands.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use relpose::Pose;
use relpose::synth::dataset::{self, Split, list_rooms, read_manifest, read_view};
use relpose::synth::observe::Observation;
use relpose::synth::pairs::{PairSet, sample_pairs};
use relpose::synth::{Layout, Renderer, RoomMesh};

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for room in std::fs::read_dir(root).unwrap() {
        let room = room.unwrap().path();
        for f in std::fs::read_dir(&room).unwrap() {
            let f = f.unwrap().path();
            let key = f.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            out.insert(key, std::fs::read(&f).unwrap());
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_and_resume_continues_exactly() {
    let gpu = common::gpu();
    let (a, b) = (common::scratch("ds_a"), common::scratch("ds_b"));
    dataset::generate(gpu, &a, 2, 16, 7, Layout::Independent, |_, _| {}).unwrap();
    dataset::generate(gpu, &b, 2, 16, 7, Layout::Independent, |_, _| {}).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), 2 * (1 + 25 * 5));
    assert!(fa == fb, "two datasets from one seed differ");
    // Interrupt: room 1 lost its manifest and a view; a rerun redoes it and only it.
    std::fs::remove_file(a.join("room_00001/manifest.json")).unwrap();
    std::fs::remove_file(a.join("room_00001/view_03.depth.exr")).unwrap();
    let mut calls = 0;
    let skipped =
        dataset::generate(gpu, &a, 2, 16, 7, Layout::Independent, |_, _| calls += 1).unwrap();
    assert_eq!(skipped, 1);
    assert_eq!(calls, 1 + 25);
    assert!(files(&a) == fb, "resumed dataset differs");
    // Another seed gives other rooms.
    let c = common::scratch("ds_c");
    dataset::generate(gpu, &c, 1, 16, 8, Layout::Independent, |_, _| {}).unwrap();
    assert_ne!(
        read_manifest(&c.join("room_00000")).unwrap().room,
        read_manifest(&a.join("room_00000")).unwrap().room
    );
    // The same seed with tied layouts is not the same dataset: nothing is skipped.
    let mut calls = 0;
    let skipped = dataset::generate(gpu, &a, 2, 16, 7, Layout::Tied, |_, _| calls += 1).unwrap();
    assert_eq!((skipped, calls), (0, 2 * 25));
    let dir = a.join("room_00000");
    let room = dataset::room_of(&read_manifest(&dir).unwrap(), &dir).unwrap();
    assert_eq!(room.layout, Layout::Tied);
}

#[test]
fn views_read_back_as_rendered() {
    let gpu = common::gpu();
    let root = common::scratch("ds_round");
    dataset::generate(gpu, &root, 1, 16, 3, Layout::Independent, |_, _| {}).unwrap();
    let dir = &list_rooms(&root).unwrap()[0];
    let m = read_manifest(dir).unwrap();
    assert_eq!(
        (m.face_size, m.views.len(), m.face_intrinsics.fx),
        (16, 25, 8.0)
    );
    let renderer = Renderer::new(gpu, 16).unwrap();
    let mesh = RoomMesh::new(gpu, &dataset::room_of(&m, dir).unwrap()).unwrap();
    for k in [0, 24] {
        let stored = read_view(dir, &m, k).unwrap();
        let fresh = renderer
            .render(gpu, &mesh, &m.views[k].camera_to_room)
            .unwrap();
        assert_eq!(stored.color, fresh.color);
        assert_eq!(stored.depth, fresh.depth);
        assert_eq!(stored.normal, fresh.normal);
        assert_eq!(stored.semantic, fresh.semantic);
        assert_eq!(stored.instance, fresh.instance);
        for (s, f) in stored.surface.iter().zip(&fresh.surface) {
            assert!((0..3).all(|c| (s[c] - f[c]).abs() < 2e-3), "{s:?} vs {f:?}");
        }
    }
}

#[test]
fn malformed_dataset_files_are_typed_errors_naming_the_file() {
    let gpu = common::gpu();
    let root = common::scratch("ds_bad");
    dataset::generate(gpu, &root, 1, 16, 5, Layout::Independent, |_, _| {}).unwrap();
    let dir = root.join("room_00000");
    let m = read_manifest(&dir).unwrap();
    let named = |r: relpose::Result<relpose::synth::View>, file: &str| {
        let e = r.unwrap_err().to_string();
        assert!(e.contains(file), "`{e}` does not name {file}");
    };
    std::fs::write(dir.join("view_02.depth.exr"), b"not an exr").unwrap();
    named(read_view(&dir, &m, 2), "view_02.depth.exr");
    std::fs::remove_file(dir.join("view_03.color.png")).unwrap();
    named(read_view(&dir, &m, 3), "view_03.color.png");
    image::RgbImage::new(10, 16)
        .save(dir.join("view_04.color.png"))
        .unwrap();
    named(read_view(&dir, &m, 4), "view_04.color.png");
    image::RgbImage::new(64, 16)
        .save(dir.join("view_05.semantic.png"))
        .unwrap();
    named(read_view(&dir, &m, 5), "view_05.semantic.png");
    named(read_view(&dir, &m, 99), "manifest.json");
    std::fs::write(dir.join("manifest.json"), b"{ \"format_version\": 1 ").unwrap();
    let e = read_manifest(&dir).unwrap_err().to_string();
    assert!(e.contains("manifest.json"), "{e}");
    let empty = common::scratch("ds_empty");
    assert!(
        list_rooms(&empty)
            .unwrap_err()
            .to_string()
            .contains("not a relpose dataset")
    );
}

#[test]
fn pairs_fill_buckets_with_consistent_poses() {
    let gpu = common::gpu();
    let root = common::scratch("ds_pairs");
    dataset::generate(gpu, &root, 3, 16, 11, Layout::Independent, |_, _| {}).unwrap();
    // Few rooms: draw from every split the dataset has.
    let splits: Vec<Split> = list_rooms(&root)
        .unwrap()
        .iter()
        .map(|d| read_manifest(d).unwrap().split)
        .collect();
    let set = sample_pairs(&root, 4, splits[0], 1, Observation::Full, |_, _| {}).unwrap();
    assert!(!set.pairs.is_empty());
    for k in relpose::geom::Bucket::ALL {
        assert!(set.count(k) <= 4);
    }
    for p in &set.pairs {
        let m = read_manifest(&root.join(&p.room)).unwrap();
        let want =
            Pose::between_cameras(&m.views[p.a].camera_to_room, &m.views[p.b].camera_to_room);
        assert!((p.pose.r - want.r).abs().max() < 1e-12 && (p.pose.t - want.t).norm() < 1e-12);
        assert_eq!(p.bucket, relpose::geom::Bucket::of(p.overlap));
        assert!((0.0..=1.0).contains(&p.overlap));
    }
    assert_eq!(
        sample_pairs(&root, 4, splits[0], 1, Observation::Full, |_, _| {}).unwrap(),
        set,
        "seeded sampling is repeatable"
    );
    let path = root.join("pairs.json");
    std::fs::write(&path, serde_json::to_vec(&set).unwrap()).unwrap();
    assert_eq!(
        PairSet::read(&path).unwrap(),
        set,
        "pair files round-trip exactly"
    );
}

/// Pairs drawn under a sensor window: the list says so, and each overlap is that of the
/// windowed points of the two views, observed with their own seeds.
#[test]
fn pairs_under_a_kinect_window_measure_overlap_on_the_window() {
    use relpose::synth::camera::ObservedCloud;
    let gpu = common::gpu();
    let root = common::scratch("ds_pairs_kinect");
    dataset::generate(gpu, &root, 3, 16, 12, Layout::Independent, |_, _| {}).unwrap();
    let split = read_manifest(&list_rooms(&root).unwrap()[0]).unwrap().split;
    let set = sample_pairs(&root, 3, split, 2, Observation::Kinect, |_, _| {}).unwrap();
    assert_eq!(set.observation, Observation::Kinect);
    assert!(!set.pairs.is_empty());
    for p in &set.pairs {
        let dir = root.join(&p.room);
        let m = read_manifest(&dir).unwrap();
        let cloud = |k: usize| {
            let v = dataset::read_view(&dir, &m, k).unwrap();
            let scan = Observation::Kinect
                .observe_view(&v, &p.room, k, "v".into())
                .unwrap();
            let depth: Vec<f32> = (0..v.depth.len())
                .map(|i| if scan.mask[i] == 1 { v.depth[i] } else { 0.0 })
                .collect();
            ObservedCloud::new(&depth, m.face_size, &m.views[k].camera_to_room)
        };
        assert_eq!(
            cloud(p.a).overlap(&cloud(p.b)),
            p.overlap,
            "{}/{}-{}",
            p.room,
            p.a,
            p.b
        );
    }
    let text = serde_json::to_string(&set).unwrap();
    assert!(text.contains("\"observation\":\"kinect\""), "{text}");
}

#[test]
fn synth_commands_generate_pair_and_preview() {
    let root = common::scratch("ds_cli");
    let data = root.join("data");
    let run = common::relpose;
    let d = data.to_str().unwrap();
    let ok = run(&[
        "synth", "--rooms", "2", "--size", "16", "--seed", "4", "--out", d,
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let again = run(&[
        "synth", "--rooms", "2", "--size", "16", "--seed", "4", "--out", d,
    ]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("2 already complete"));
    let sheet = root.join("sheet.png");
    let ok = run(&[
        "synth",
        "preview",
        d,
        "--out",
        sheet.to_str().unwrap(),
        "--views",
        "3",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(image::open(&sheet).unwrap().width() > 64);
    let split = format!(
        "{:?}",
        read_manifest(&data.join("room_00000")).unwrap().split
    )
    .to_lowercase();
    let pairs = root.join("pairs.json");
    let ok = run(&[
        "synth",
        "pairs",
        d,
        "--per-bucket",
        "2",
        "--split",
        &split,
        "--out",
        pairs.to_str().unwrap(),
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(!PairSet::read(&pairs).unwrap().pairs.is_empty());
    let bad = run(&[
        "synth",
        "pairs",
        root.join("nowhere").to_str().unwrap(),
        "--out",
        pairs.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("nowhere"));
    let missing = run(&["synth", "--size", "16"]);
    assert_eq!(missing.status.code(), Some(1));
}

/// The manifest's room is read (and its numbers checked) by what uses the room, not by what
/// loads a view: a room without height is refused by `room_of`, naming the file, while its
/// views still load.
#[test]
fn a_manifest_room_without_height_is_refused_where_the_room_is_used() {
    let gpu = common::gpu();
    let root = common::scratch("ds_room_check");
    dataset::generate(gpu, &root, 1, 16, 5, Layout::Independent, |_, _| {}).unwrap();
    let dir = list_rooms(&root).unwrap()[0].clone();
    let path = dir.join("manifest.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["room"]["height"] = 0.0.into();
    std::fs::write(&path, v.to_string()).unwrap();
    let m = read_manifest(&dir).unwrap();
    assert!(read_view(&dir, &m, 0).is_ok());
    let e = dataset::room_of(&m, &path).unwrap_err().to_string();
    assert!(
        e.contains("manifest.json") && e.contains("no height"),
        "{e}"
    );
}
