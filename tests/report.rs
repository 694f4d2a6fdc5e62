//! What people open to compare and check: merged tables, figures, the scans exported for the
//! peers, depth scale bars and the cloud overlay.

mod common;

use nalgebra::Vector3;
use relpose::eval::{PairResult, by_method, merge, print_markdown, rows};
use relpose::geom::Pose;
use relpose::pipeline::refine::Cloud;
use relpose::synth::dataset;

fn result(bucket: usize, rot: f64, confidence: f64) -> PairResult {
    PairResult {
        bucket: Some(relpose::geom::Bucket::ALL[bucket]),
        rot_err_deg: rot,
        trans_err_m: rot / 100.0,
        seconds: 0.25,
        confidence,
        probability: None,
        top_rot_err: None,
        pool_rot_err: None,
    }
}

/// A results line as `eval align --results` or peers.py writes it (`method` may be absent).
fn line(method: Option<&str>, r: &PairResult) -> String {
    let mut v = serde_json::json!({
        "bucket": r.bucket.map(relpose::geom::Bucket::name),
        "rot_err": r.rot_err_deg, "trans_err": r.trans_err_m,
        "seconds": r.seconds, "confidence": r.confidence,
    });
    if let Some(m) = method {
        v["method"] = m.into();
    }
    if let Some(p) = r.probability {
        v["probability"] = p.into();
    }
    v.to_string() + "\n"
}

fn png(path: &std::path::Path) -> image::RgbImage {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

#[test]
fn results_are_tabled_per_method_and_merged_by_bucket() {
    let mut rng = common::rng("merge");
    let dir = common::scratch("report_merge");
    // Fresh errors each run: the tables must follow them, not a fixed expectation.
    let draw = |rng: &mut relpose::rng::Rng, k: usize| -> Vec<PairResult> {
        (0..k)
            .map(|i| result(i % 3, rng.range(0.0, 180.0), rng.range(0.0, 1.0)))
            .collect()
    };
    let (ours, peer, identity) = (draw(&mut rng, 9), draw(&mut rng, 7), draw(&mut rng, 6));
    // One results file with two named methods, and one whose lines name none.
    let named = dir.join("named.jsonl");
    let text: String = ours
        .iter()
        .map(|r| line(Some("ours"), r))
        .chain(peer.iter().map(|r| line(Some("peer"), r)))
        .collect();
    std::fs::write(&named, text).unwrap();
    let plain = dir.join("plain-run.jsonl");
    std::fs::write(
        &plain,
        identity.iter().map(|r| line(None, r)).collect::<String>(),
    )
    .unwrap();
    // A rows file that repeats `peer`: the first file's is kept, and a note says so.
    let rows_file = dir.join("rows.json");
    relpose::eval::write_json(&rows_file, &rows("peer", &identity)).unwrap();

    let grouped = by_method(
        relpose::pipeline::batch::read_results(&named)
            .unwrap()
            .pairs,
        "unused",
    );
    assert_eq!(
        grouped
            .iter()
            .map(|(m, v)| (m.as_str(), v.len()))
            .collect::<Vec<_>>(),
        vec![("ours", 9), ("peer", 7)]
    );

    let json = dir.join("merged.json");
    let out = common::relpose(&[
        "eval",
        "merge",
        named.to_str().unwrap(),
        plain.to_str().unwrap(),
        rows_file.to_str().unwrap(),
        "--markdown",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("left out") && stderr.contains("`peer`"),
        "{stderr}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let merged: Vec<relpose::eval::Row> = serde_json::from_value(v["rows"].clone()).unwrap();
    // Three methods (ours, peer, plain-run) x (three buckets + all), by bucket first.
    assert_eq!(merged.len(), 12);
    let order: Vec<(&str, &str)> = merged
        .iter()
        .take(3)
        .map(|r| (r.bucket.as_str(), r.method.as_str()))
        .collect();
    assert_eq!(
        order,
        vec![
            ("[0.5,1]", "ours"),
            ("[0.5,1]", "peer"),
            ("[0.5,1]", "plain-run")
        ]
    );
    let want = rows("ours", &ours);
    let got = merged
        .iter()
        .find(|r| r.method == "ours" && r.bucket == "all")
        .unwrap();
    assert!((got.rot_mean - want[3].rot_mean).abs() < 1e-9 && got.pairs == 9);
    assert_eq!(stdout.lines().count(), 2 + 12, "{stdout}");
    assert!(stdout.contains("| [0,0.1) | plain-run |"), "{stdout}");
    // --summary: a line per method, a column per bucket.
    let out = common::relpose(&[
        "eval",
        "merge",
        named.to_str().unwrap(),
        plain.to_str().unwrap(),
        "--markdown",
        "--summary",
    ]);
    let summary = String::from_utf8_lossy(&out.stdout);
    assert_eq!(summary.lines().count(), 2 + 3, "{summary}");
    let want = rows("peer", &peer);
    // Two decimals under 1°, one above.
    let deg = |v: f64| {
        if v < 1.0 {
            format!("{v:.2}")
        } else {
            format!("{v:.1}")
        }
    };
    let cell = format!(
        "| peer | {}° ({}), {:.0}%",
        deg(want[0].rot_mean),
        deg(want[0].rot_median),
        want[0].rot_lt_10
    );
    assert!(summary.contains(&cell), "{cell} missing:\n{summary}");
    // The library call gives the same rows.
    let (again, notes) = merge(&[
        (
            named.clone(),
            relpose::eval::read_rows(&named, "x").unwrap(),
        ),
        (
            rows_file.clone(),
            relpose::eval::read_rows(&rows_file, "x").unwrap(),
        ),
    ]);
    assert_eq!(notes.len(), 1);
    assert_eq!(print_markdown(&again).lines().count(), 2 + 8);
    // A table file that lies is refused with its name.
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&rows_file).unwrap()).unwrap();
    v["rows"][0]["rot_lt_3"] = 150.0.into();
    std::fs::write(&rows_file, v.to_string()).unwrap();
    let out = common::relpose(&["eval", "merge", rows_file.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("rows.json") && err.contains("0-100"),
        "{err}"
    );
}

#[test]
fn plot_draws_every_figure_its_inputs_allow() {
    let mut rng = common::rng("plot");
    let dir = common::scratch("report_plot");
    let results = dir.join("results.jsonl");
    let text: String = (0..30)
        .map(|i| {
            let mut r = result(i % 3, rng.range(0.0, 180.0), rng.range(0.0, 1.0));
            // relpose's lines carry a probability (the reliability figure's), the peer's none.
            if i % 2 == 0 {
                r.probability = Some(rng.range(0.0, 1.0));
            }
            line(Some(if i % 2 == 0 { "ours" } else { "peer" }), &r)
        })
        .collect();
    std::fs::write(&results, text).unwrap();
    let completion = dir.join("completion.json");
    let bins: Vec<serde_json::Value> = (0..4)
        .map(|k| {
            serde_json::json!({"degrees_from_observed": [15 * k, 15 * (k + 1)],
                "model_depth_l1": 0.1 * k as f64 + 0.1, "nearest_column_depth_l1": 0.2 * k as f64 + 0.1,
                "model_normal_deg": 10.0, "nearest_column_normal_deg": 20.0 + k as f64, "pixels": 100})
        })
        .collect();
    std::fs::write(
        &completion,
        serde_json::json!({"per_angle": bins, "rows": [], "views": 1}).to_string(),
    )
    .unwrap();
    let out_dir = dir.join("figures");
    common::relpose_ok(&[
        "eval",
        "plot",
        results.to_str().unwrap(),
        completion.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    for name in [
        "rotation-error.png",
        "confidence.png",
        "reliability.png",
        "completion-by-angle.png",
    ] {
        let img = png(&out_dir.join(name));
        // Drawn, not blank: several colours, the first method's red among them.
        let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        assert!(colours.len() > 20, "{name}: {} colours", colours.len());
        // The first method is drawn in red (its points half-transparent on white).
        assert!(
            img.pixels().any(|p| p.0[0] > 180
                && (p.0[1] as i32) < p.0[0] as i32 - 80
                && (p.0[2] as i32) < p.0[0] as i32 - 80),
            "{name}: no mark of the first method"
        );
    }
    // A rows file has no per-pair errors: refused, pointing at what to pass instead.
    let rows_file = dir.join("rows.json");
    relpose::eval::write_json(&rows_file, &rows("x", &[result(0, 1.0, 0.5)])).unwrap();
    let out = common::relpose(&[
        "eval",
        "plot",
        rows_file.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("results file"),
        "{err}"
    );
}

/// The points of a binary PLY that `files::write_ply` wrote.
fn read_ply(path: &std::path::Path) -> Vec<[f32; 3]> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = String::from_utf8_lossy(&bytes[..end]);
    assert!(header.contains("binary_little_endian"), "{header}");
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(bytes.len() - end, 15 * n);
    bytes[end..]
        .chunks_exact(15)
        .map(|c| {
            std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect()
}

fn mean(points: &[[f32; 3]]) -> Vector3<f64> {
    points.iter().fold(Vector3::zeros(), |a, p| {
        a + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }) / points.len() as f64
}

#[test]
fn export_writes_each_scan_as_relpose_observes_it() {
    let dir = common::scratch("report_export");
    let (data, pairs) = common::synth_pairs(&dir, 16, 5, 2);
    let d = data.to_str().unwrap();
    let p = pairs.to_str().unwrap();
    let run = common::relpose;
    let out_dir = dir.join("export");
    common::relpose_ok(&[
        "eval",
        "export",
        p,
        "--data",
        d,
        "--size",
        "16",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let set = relpose::synth::pairs::PairSet::read(&pairs).unwrap();
    let index = std::fs::read_to_string(out_dir.join("pairs.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = index
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), set.pairs.len());
    let m = dataset::read_manifest(&data.join("room_00000")).unwrap();
    for (l, pair) in lines.iter().zip(&set.pairs) {
        // A's cloud is its observed face: one point per observed pixel, the centroid the
        // index carries.
        let a = read_ply(&out_dir.join(l["a"].as_str().unwrap()));
        let view = dataset::read_view(&data.join("room_00000"), &m, pair.a).unwrap();
        let scan = relpose::Scan::from_view(&view, None, "a".into());
        assert_eq!(a.len(), scan.mask.iter().filter(|m| **m == 1).count());
        let c: Vec<f64> = serde_json::from_value(l["centroid_a"].clone()).unwrap();
        assert!((mean(&a) - Vector3::new(c[0], c[1], c[2])).norm() < 1e-4);
        let truth = relpose::pipeline::batch::pose_from_json(&l["pose"]).unwrap();
        assert!(relpose::geom::rotation_error_deg(&truth, &pair.pose) < 1e-3);
        assert!((truth.t - pair.pose.t).norm() < 1e-9);
        assert_eq!(l["bucket"].as_str(), Some(pair.bucket.name()));
    }
    // A batch list of real frames: every pixel with a reading, at the frame's resolution.
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let list = dir.join("real.jsonl");
    std::fs::write(
        &list,
        serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050"), "id": "s"})
            .to_string()
            + "\n",
    )
    .unwrap();
    let real = dir.join("real");
    common::relpose_ok(&[
        "eval",
        "export",
        list.to_str().unwrap(),
        "--out",
        real.to_str().unwrap(),
    ]);
    let l: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(real.join("pairs.jsonl"))
            .unwrap()
            .trim(),
    )
    .unwrap();
    let frame = relpose::scan::load_7scenes(&sample.join("frame-000010")).unwrap();
    let a = read_ply(&real.join(l["a"].as_str().unwrap()));
    assert_eq!(a.len(), frame.depth.iter().filter(|d| **d > 0.0).count());
    assert!(l.get("pose").is_none(), "the list gave no ground truth");
    // --per-bucket is for synthetic lists.
    let out = run(&[
        "eval",
        "export",
        list.to_str().unwrap(),
        "--per-bucket",
        "1",
        "--out",
        real.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
}

#[test]
fn depth_scale_bar_shows_the_ramp_and_labels() {
    let img = image::RgbImage::from_pixel(300, 40, image::Rgb([10, 10, 10]));
    let out = relpose::scan::sheet::with_depth_scale(&img, 1.0, 4.0);
    assert_eq!(
        (out.width(), out.height()),
        (300, 40 + relpose::scan::sheet::SCALE_BAR_HEIGHT)
    );
    let bar: Vec<[u8; 3]> = (0..300).map(|x| out.get_pixel(x, 40 + 8).0).collect();
    let near = relpose::scan::sheet::depth_color(1.0, 1.0, 4.0);
    let far = relpose::scan::sheet::depth_color(4.0, 1.0, 4.0);
    let close = |a: [u8; 3], b: [u8; 3]| a.iter().zip(b).all(|(x, y)| x.abs_diff(y) <= 8);
    assert!(bar.iter().any(|c| close(*c, near)) && bar.iter().any(|c| close(*c, far)));
    // Tick labels: light text pixels under the ramp.
    let labels = (0..300)
        .flat_map(|x| (40 + 18..out.height()).map(move |y| (x, y)))
        .filter(|(x, y)| out.get_pixel(*x, *y).0[0] > 150)
        .count();
    assert!(labels > 30, "{labels} label pixels");
    // The robust range ignores a few extreme pixels.
    let mut depth = vec![2.0f32; 1000];
    depth[0] = 500.0;
    depth[1] = 0.001;
    let (lo, hi) = relpose::scan::sheet::depth_range(&depth);
    assert!(lo >= 1.99 && hi <= 2.01 + 1e-3, "{lo}..{hi}");
}

#[test]
fn overlay_draws_both_scans_in_their_tints_in_b_frame() {
    let mut rng = common::rng("overlay");
    let wall = |x0: f64, rng: &mut relpose::rng::Rng| {
        let mut c = Cloud::default();
        for _ in 0..2000 {
            c.points.push(Vector3::new(
                x0 + rng.range(-0.5, 0.5),
                rng.range(-1.0, 1.0),
                3.0 + rng.range(-0.2, 0.2),
            ));
            c.normals.push(Vector3::z());
            c.colors.push([128; 3]);
        }
        c
    };
    let (a, b) = (wall(-1.5, &mut rng), wall(1.5, &mut rng));
    let orange = |p: &image::Rgb<u8>| p.0[0] as i32 > p.0[2] as i32 + 80;
    let blue = |p: &image::Rgb<u8>| p.0[2] as i32 > p.0[0] as i32 + 80;
    let img = relpose::pipeline::show::overlay_image(&a, &b, &Pose::identity()).unwrap();
    let half = img.width() / 2;
    // In the top-down view A (left) is orange and B (right) blue; the middle, where the
    // cameras are marked, is left out.
    let side = |f: &dyn Fn(&image::Rgb<u8>) -> bool, left: bool| {
        img.enumerate_pixels()
            .filter(|(x, _, p)| {
                let in_side = if left {
                    *x < half * 2 / 5
                } else {
                    *x > half * 3 / 5 && *x < half
                };
                in_side && f(p)
            })
            .count()
    };
    assert!(side(&orange, true) > 500 && side(&orange, false) < 50);
    assert!(side(&blue, false) > 500 && side(&blue, true) < 50);
    // Moved onto B, A's points fall where B's are: the two tints' centres meet.
    let centre = |img: &image::RgbImage, f: &dyn Fn(&image::Rgb<u8>) -> bool| {
        let v: Vec<f64> = img
            .enumerate_pixels()
            .filter(|(x, _, p)| *x < img.width() / 2 && f(p))
            .map(|(x, _, _)| x as f64)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let apart = centre(&img, &blue) - centre(&img, &orange);
    let onto = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(3.0, 0.0, 0.0));
    let moved = relpose::pipeline::show::overlay_image(&a, &b, &onto).unwrap();
    let together = (centre(&moved, &blue) - centre(&moved, &orange)).abs();
    // (The camera marks, one of each tint, pull the centres a little apart.)
    assert!(
        apart > 100.0 && together < apart / 10.0,
        "{apart} px apart, then {together}"
    );
    // Nothing to draw is an error, not a blank picture.
    assert!(
        relpose::pipeline::show::overlay_image(
            &Cloud::default(),
            &Cloud::default(),
            &Pose::identity()
        )
        .is_err()
    );
}
