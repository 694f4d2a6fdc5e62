//! The evaluation table, the oracle benchmark on rendered views, the module's failure modes,
//! the tuner, and the eval / tune commands.

mod common;

use relpose::eval::oracle::{OracleInput, feature_map, load_pairs, observed_centroid};
use relpose::eval::{PairResult, rows};
use relpose::geom::rotation_error_deg;
use relpose::pose::tune::minimise;
use relpose::pose::{Matcher, estimate};
use relpose::synth::Layout;
use relpose::synth::dataset;
use relpose::synth::observe::Observation;
use relpose::synth::pairs::sample_pairs;
use relpose::{Compute, Pose};

#[test]
fn table_rows_follow_the_protocol_and_json_format() {
    let r = |bucket: usize, rot, trans| PairResult {
        bucket: Some(relpose::geom::Bucket::ALL[bucket]),
        rot_err_deg: rot,
        trans_err_m: trans,
        seconds: 0.5,
        confidence: 1.0,
        probability: None,
        top_rot_err: None,
        pool_rot_err: None,
    };
    let results = vec![
        r(0, 1.0, 0.05),
        r(0, 5.0, 0.2),
        r(0, 50.0, 1.0),
        r(2, 2.0, 0.3),
    ];
    let rows = rows("test", &results);
    assert_eq!(rows.len(), 4);
    let first = &rows[0];
    assert_eq!((first.bucket.as_str(), first.pairs), ("[0.5,1]", 3));
    assert!(
        (first.rot_lt_3 - 100.0 / 3.0).abs() < 1e-9 && (first.rot_lt_10 - 200.0 / 3.0).abs() < 1e-9
    );
    assert!((first.rot_mean - 56.0 / 3.0).abs() < 1e-9 && first.rot_median == 5.0);
    assert!((first.trans_lt_0_25 - 200.0 / 3.0).abs() < 1e-9 && first.trans_median == 0.2);
    assert_eq!(rows[1].pairs, 0);
    assert_eq!(
        (rows[3].bucket.as_str(), rows[3].pairs, rows[3].rot_median),
        ("all", 4, 3.5)
    );
    let dir = common::scratch("table");
    let path = dir.join("t.json");
    relpose::eval::write_json(&path, &rows).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let row = &v["rows"][0];
    for key in [
        "method",
        "bucket",
        "pairs",
        "rot_lt_3",
        "rot_lt_10",
        "rot_lt_45",
        "rot_mean",
        "rot_median",
        "trans_lt_0.1",
        "trans_lt_0.25",
        "trans_lt_0.5",
        "trans_mean",
        "trans_median",
        "seconds_per_pair",
    ] {
        assert!(!row[key].is_null(), "missing {key}");
    }
    assert!(relpose::eval::print_table(&rows).contains("[0,0.1)"));
}

#[test]
fn oracle_module_recovers_rendered_pairs_on_gpu_and_cpu() {
    let gpu = common::gpu();
    let root = common::scratch("eval_oracle");
    dataset::generate(gpu, &root, 2, 32, 21, Layout::Independent, |_, _| {}).unwrap();
    let split = dataset::read_manifest(&root.join("room_00000"))
        .unwrap()
        .split;
    let set = sample_pairs(&root, 2, split, 3, Observation::Full, |_, _| {}).unwrap();
    let loaded = load_pairs(&root, &set, Some(2)).unwrap();
    assert!(!loaded.is_empty());
    let mut m = Matcher::default();
    for g in &mut m.consistency.steps {
        g.feat = OracleInput::OracleComplete.default_feat_sigma();
        g.dist = 0.08; // s = 32: points are twice as far apart as at 64
    }
    for (bucket, a, b, truth) in &loaded {
        let (fa, fb) = (
            feature_map(a, OracleInput::OracleComplete),
            feature_map(b, OracleInput::OracleComplete),
        );
        for compute in [Compute::Gpu(gpu), Compute::Cpu] {
            let e = estimate(compute, &fa, &fb, &m, 0).unwrap();
            let err = rotation_error_deg(&e.pose, truth);
            assert!(
                err < 3.0,
                "bucket {bucket}: {err}° ({compute:?}) {:?}",
                e.failure
            );
            assert!(e.confidence > 0.2 && e.failure.is_none() && !e.correspondences.is_empty());
        }
        let c = observed_centroid(a);
        assert!(c.z > 0.0, "A's observed points are in front of it");
        // The observed-only maps have depth on face 1 only.
        let obs = feature_map(a, OracleInput::OracleObserved);
        let w = 4 * obs.size as usize;
        assert!(
            obs.depth
                .iter()
                .enumerate()
                .all(|(i, d)| *d == 0.0 || (i % w) / obs.size as usize == 1)
        );
        assert_eq!(feature_map(a, OracleInput::PlainComplete).dim, 18);
    }
}

#[test]
fn module_failures_are_zero_confidence_or_typed_errors() {
    let gpu = common::gpu();
    let root = common::scratch("eval_fail");
    dataset::generate(gpu, &root, 1, 16, 2, Layout::Independent, |_, _| {}).unwrap();
    let m = dataset::read_manifest(&root.join("room_00000")).unwrap();
    let view = dataset::read_view(&root.join("room_00000"), &m, 0).unwrap();
    let mut flat = feature_map(&view, OracleInput::OracleObserved);
    flat.color.iter_mut().for_each(|c| *c = [0.5; 3]);
    // A flat observed face has no DoG keypoints and nothing outside it to sample.
    let e = estimate(Compute::Cpu, &flat, &flat, &Matcher::default(), 0).unwrap();
    assert_eq!((e.pose, e.confidence), (Pose::identity(), 0.0));
    assert!(matches!(
        e.failure,
        Some(relpose::pose::MatchFailure::TooFewKeypoints { .. })
    ));
    let mut nan = feature_map(&view, OracleInput::OracleComplete);
    nan.descriptor[5] = f32::NAN;
    let ok = feature_map(&view, OracleInput::OracleComplete);
    assert!(matches!(
        estimate(Compute::Cpu, &nan, &ok, &Matcher::default(), 0),
        Err(relpose::Error::BadInput(_))
    ));
    let plain = feature_map(&view, OracleInput::PlainComplete);
    assert!(
        estimate(Compute::Cpu, &ok, &plain, &Matcher::default(), 0).is_err(),
        "descriptor dims differ"
    );
    let mut short = ok.clone();
    short.depth.pop();
    assert!(estimate(Compute::Cpu, &short, &ok, &Matcher::default(), 0).is_err());
}

#[test]
fn tuner_descends_with_backtracking() {
    // A shifted quadratic bowl in log space: the minimum is at (1, -2, 0.5, 0).
    let target = [1.0, -2.0, 0.5, 0.0];
    let loss = |x: &[f64]| {
        x.iter()
            .zip(&target)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
    };
    let (best, trace) = minimise(loss, &[0.0; 4], 40, 1e-3, 1.0);
    assert!(
        trace.losses.windows(2).all(|w| w[1] <= w[0]),
        "{:?}",
        trace.losses
    );
    assert!(loss(&best) < 1e-3, "{best:?}");
}

#[test]
fn eval_and_tune_commands_run_and_write_json() {
    let root = common::scratch("eval_cli");
    let (data, pairs) = common::synth_pairs(&root, 16, 9, 1);
    let run = common::relpose;
    let d = data.to_str().unwrap();
    let json = root.join("rows.json");
    let out = run(&[
        "eval",
        "oracle",
        pairs.to_str().unwrap(),
        "--data",
        d,
        "--json",
        json.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    for name in [
        "oracle-complete",
        "oracle-observed",
        "plain-complete",
        "plain-observed",
    ] {
        assert!(stdout.contains(name), "{stdout}");
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["rows"].as_array().unwrap().len(), 16);
    let tuned = root.join("tuned.json");
    let out = run(&[
        "tune",
        pairs.to_str().unwrap(),
        "--data",
        d,
        "--per-bucket",
        "1",
        "--iterations",
        "1",
        "--out",
        tuned.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: Matcher = serde_json::from_slice(&std::fs::read(&tuned).unwrap()).unwrap();
    assert_eq!(m.consistency.steps.len(), 3);
    let again = run(&[
        "eval",
        "oracle",
        pairs.to_str().unwrap(),
        "--data",
        d,
        "--params",
        tuned.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(again.status.success());
    let bad = run(&[
        "eval",
        "oracle",
        root.join("missing.json").to_str().unwrap(),
        "--data",
        d,
    ]);
    assert_eq!(bad.status.code(), Some(1));
}

/// The recall metric against what it must give: the room-frame surface point as descriptor
/// finds every partner at once (rank 1), random descriptors almost never; each query's partner
/// is within the partner radius and its class follows the masks.
#[test]
fn descriptor_recall_is_exact_for_surface_points_and_chance_for_noise() {
    use relpose::eval::descriptors::{CLASSES, PARTNER_MAX_M, Tally, queries};
    let root = common::scratch("recall");
    let (data, pairs) = common::synth_pairs(&root, 32, 11, 2);
    let set = relpose::synth::pairs::PairSet::read(&pairs).unwrap();
    let loaded = load_pairs(&data, &set, None).unwrap();
    let mut rng = common::rng("descriptor_recall");
    let (mut perfect, mut noise) = (Tally::default(), Tally::default());
    let mut total = 0;
    for (_, va, vb, _) in &loaded {
        let scan = |v| relpose::Scan::from_view(v, None, "view".into());
        let (sa, sb) = (scan(va), scan(vb));
        let q = queries(va, vb, &sa.mask, &sb.mask, 15, &mut rng);
        let mut counts = [0; 4];
        for x in &q {
            let (p, r) = (va.surface[x.a], vb.surface[x.b]);
            let d2: f32 = (0..3).map(|k| (p[k] - r[k]).powi(2)).sum();
            assert!(d2.sqrt() <= PARTNER_MAX_M, "{x:?}");
            let class = 2 * (sa.mask[x.a] != 1) as usize + (sb.mask[x.b] != 1) as usize;
            assert_eq!(x.class, class, "{x:?}");
            counts[class] += 1;
        }
        assert!(counts.iter().all(|&c| c <= 15), "{counts:?}");
        total += q.len();
        let (fa, fb) = (
            feature_map(va, OracleInput::OracleComplete),
            feature_map(vb, OracleInput::OracleComplete),
        );
        perfect.add(&fa, &fb, &q);
        let randomise = |mut f: relpose::pose::FeatureMap, rng: &mut relpose::rng::Rng| {
            f.descriptor = rng.vec_f32(f.descriptor.len(), -1.0, 1.0);
            f
        };
        let (ra, rb) = (randomise(fa, &mut rng), randomise(fb, &mut rng));
        noise.add(&ra, &rb, &q);
    }
    assert!(total >= 20, "only {total} queries");
    let (p, n) = (perfect.rows("perfect"), noise.rows("noise"));
    assert_eq!(p.len(), CLASSES.len() + 1);
    let all = |rows: &[relpose::eval::descriptors::RecallRow]| rows.last().unwrap().clone();
    assert_eq!(all(&p).queries, total);
    assert!(all(&p).recall_1px >= 99.0, "{:?}", all(&p));
    assert_eq!(all(&p).recall_5px, 100.0, "{:?}", all(&p));
    assert_eq!(all(&p).median_rank, 1.0);
    assert!(all(&n).recall_1px < 10.0, "{:?}", all(&n));
    assert!(all(&n).median_rank > 10.0, "{:?}", all(&n));
    // Perfect descriptors find the partner itself: on B's observed face exactly when the
    // partner is there.
    for r in p.iter().filter(|r| r.queries > 0 && r.class != "all") {
        let partner_observed = r.class.ends_with("-obs");
        let want = if partner_observed {
            95.0..=100.0
        } else {
            0.0..=5.0
        };
        assert!(want.contains(&r.nearest_observed), "{r:?}");
    }
    for r in p.iter().chain(&n) {
        assert!(r.recall_1px <= r.recall_5px && r.recall_5px <= r.recall_20px || r.queries == 0);
    }
}

#[test]
fn pixel_distance_is_the_angle_in_mean_pixel_angles() {
    use relpose::eval::descriptors::pixel_distance;
    let s = 32u32;
    let at = |col: u32, row: u32| (row * 4 * s + col) as usize;
    assert_eq!(pixel_distance(at(40, 9), at(40, 9), s), 0.0);
    // Neighbours at a face's centre are 4/pi of 90°/s apart, at the seam 3 | 0 about 0.64.
    let centre = pixel_distance(at(s + 15, 16), at(s + 16, 16), s);
    assert!(
        (centre - 4.0 / std::f64::consts::PI).abs() < 0.01,
        "{centre}"
    );
    let seam = pixel_distance(at(4 * s - 1, 16), at(0, 16), s);
    assert!((0.55..0.75).contains(&seam), "{seam}");
    // Opposite faces' centres are 180° apart: 2s pixels.
    let far = pixel_distance(at(s + 16, 16), at(3 * s + 16, 16), s);
    assert!((far - 2.0 * s as f64).abs() < 1.5, "{far}");
}

#[test]
fn eval_descriptors_command_writes_every_kind_and_class() {
    let root = common::scratch("eval_descriptors_cli");
    let (data, pairs) = common::synth_pairs(&root, 64, 4, 1);
    let json = root.join("recall.json");
    let out = common::relpose_ok(&[
        "eval",
        "descriptors",
        pairs.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--per-class",
        "5",
        "--device",
        "cpu",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("obs-unobs"), "{stdout}");
    let rows: Vec<relpose::eval::descriptors::RecallRow> =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(rows.len(), 15);
    for kind in ["plain", "learned", "both"] {
        let all = rows
            .iter()
            .find(|r| r.descriptors == kind && r.class == "all")
            .unwrap();
        assert!(all.queries > 0, "{all:?}");
        assert!((0.0..=100.0).contains(&all.recall_20px), "{all:?}");
    }
    let zero = common::relpose(&[
        "eval",
        "descriptors",
        pairs.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--per-class",
        "0",
    ]);
    assert_eq!(zero.status.code(), Some(2));
}

/// A network's descriptors on ground-truth cube maps: learned alone keeps them as given, both
/// puts them after the plain 18 channels, and the geometry is the ground truth's. Surface
/// points as the "learned" descriptors find every partner, as the oracle's do.
#[test]
fn learned_descriptors_on_ground_truth_maps() {
    use relpose::eval::descriptors::{Tally, queries};
    use relpose::eval::oracle::{OracleInput, feature_map, learned_feature_map, load_pairs};
    use relpose::net::complete::Completion;
    use relpose::pipeline::Descriptors;
    let root = common::scratch("learned_gt_maps");
    let (data, pairs) = common::synth_pairs(&root, 32, 5, 1);
    let set = relpose::synth::pairs::PairSet::read(&pairs).unwrap();
    let loaded = load_pairs(&data, &set, Some(2)).unwrap();
    let surface = |v: &relpose::synth::View| Completion {
        size: v.size,
        color: vec![[0.0; 3]; v.depth.len()],
        normal: vec![[0.0; 3]; v.depth.len()],
        depth: vec![0.0; v.depth.len()],
        semantic: vec![0; v.depth.len()],
        descriptor: v.surface.iter().flatten().copied().collect(),
        descriptor_dim: 3,
        depth_error: None,
    };
    let mut rng = common::rng("learned_gt_maps");
    let mut tally = Tally::default();
    for (_, va, vb, _) in &loaded {
        let (ca, cb) = (surface(va), surface(vb));
        let plain = feature_map(va, OracleInput::PlainComplete);
        let learned = learned_feature_map(va, &ca, Descriptors::Learned);
        let both = learned_feature_map(va, &ca, Descriptors::Both);
        assert_eq!((learned.dim, both.dim), (3, plain.dim + 3));
        assert_eq!(learned.depth, va.depth, "the ground truth's geometry");
        assert_eq!(learned.descriptor, ca.descriptor);
        let n = va.depth.len();
        let i = n / 3;
        assert_eq!(
            &both.descriptor[i * 21..i * 21 + 18],
            &plain.descriptor[i * 18..i * 18 + 18]
        );
        assert_eq!(
            &both.descriptor[i * 21 + 18..i * 21 + 21],
            &ca.descriptor[i * 3..i * 3 + 3]
        );
        let scan = |v| relpose::Scan::from_view(v, None, "view".into());
        let (sa, sb) = (scan(va), scan(vb));
        let q = queries(va, vb, &sa.mask, &sb.mask, 10, &mut rng);
        tally.add(
            &learned,
            &learned_feature_map(vb, &cb, Descriptors::Learned),
            &q,
        );
    }
    let all = tally.rows("learned").last().unwrap().clone();
    assert!(all.queries > 0 && all.recall_5px == 100.0, "{all:?}");
}

/// `eval descriptors --ground-truth` and `eval oracle --descriptor-net` run a network on whole
/// ground-truth panoramas and say so.
#[test]
fn ground_truth_descriptor_commands_run() {
    let root = common::scratch("eval_gt_descriptors_cli");
    let (data, pairs) = common::synth_pairs(&root, 64, 4, 1);
    let (p, d) = (pairs.to_str().unwrap(), data.to_str().unwrap());
    let out = common::relpose_ok(&[
        "eval",
        "descriptors",
        p,
        "--data",
        d,
        "--per-class",
        "5",
        "--ground-truth",
        "--device",
        "cpu",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("whole ground-truth panorama"), "{stdout}");
    let json = root.join("rows.json");
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/model/small64-f16.safetensors"
    );
    let oracle = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "oracle",
            p,
            "--data",
            d,
            "--per-bucket",
            "1",
            "--descriptor-net",
            weights,
            "--device",
            "cpu",
            "--json",
            json.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        common::relpose(&args)
    };
    let out = oracle(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let methods: std::collections::BTreeSet<String> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["method"].as_str().unwrap().to_string())
        .collect();
    for m in ["plain-complete", "learned-complete", "both-complete"] {
        assert!(methods.contains(m), "{methods:?}");
    }
    // `--methods` keeps those rows alone, and names the rows when one does not exist.
    assert!(oracle(&["--methods", "learned-complete"]).status.success());
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!(
        v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["method"] == "learned-complete")
    );
    let bad = oracle(&["--methods", "learned"]);
    assert_eq!(bad.status.code(), Some(1));
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        e.contains("`learned`") && e.contains("both-complete"),
        "{e}"
    );
    // `tune --descriptor-net` fits on those maps: its starting loss is not plain-complete's
    // from the same start.
    let start_loss = |extra: &[&str]| {
        let tuned = root.join("tuned.json");
        let mut args = vec![
            "tune",
            p,
            "--data",
            d,
            "--per-bucket",
            "1",
            "--iterations",
            "0",
            "--layers",
            "1",
            "--device",
            "cpu",
            "--out",
            tuned.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let out = common::relpose_ok(&args);
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        let m: relpose::pose::Matcher =
            serde_json::from_slice(&std::fs::read(&tuned).unwrap()).unwrap();
        assert_eq!(m.consistency.steps.len(), 3);
        stdout
            .lines()
            .find_map(|l| l.strip_prefix("step 0: loss "))
            .unwrap_or_else(|| panic!("{stdout}"))
            .to_string()
    };
    let plain = start_loss(&["--input", "plain-complete"]);
    let learned = start_loss(&["--descriptor-net", weights]);
    assert_ne!(plain, learned);
    let refused = common::relpose(&[
        "tune",
        p,
        "--data",
        d,
        "--out",
        "x.json",
        "--pipeline",
        "--descriptor-net",
        weights,
    ]);
    assert_eq!(refused.status.code(), Some(2));
}

/// `eval align --results`: a line per pair and method; the `ours` lines carry every refined
/// candidate with its evidence and error (what `relpose select` fits on), the other methods'
/// lines leave them out.
#[test]
fn eval_align_results_carry_candidates_on_ours_lines_only() {
    let root = common::scratch("eval_align_results");
    let (data, pairs) = common::synth_pairs(&root, 64, 4, 1);
    let results = root.join("results.jsonl");
    common::relpose_ok(&[
        "eval",
        "align",
        pairs.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--per-bucket",
        "1",
        "--methods",
        "ours,ours-nc",
        "--results",
        results.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    let lines = common::json_lines(&results);
    let of = |m: &str| lines.iter().filter(|l| l["method"] == m).count();
    assert!(of("ours") > 0 && of("ours") == of("ours-nc"), "{lines:?}");
    for l in &lines {
        let evidence = relpose::pipeline::select::EVIDENCE.len();
        match l["method"].as_str().unwrap() {
            "ours" => {
                let cs = l["candidates"]
                    .as_array()
                    .expect("ours lines carry candidates");
                assert!(!cs.is_empty());
                for c in cs {
                    assert_eq!(c["evidence"].as_array().unwrap().len(), evidence);
                    assert!(c["error_deg"].as_f64().unwrap() >= 0.0);
                }
            }
            _ => assert!(l.get("candidates").is_none(), "{l}"),
        }
        let (c, p) = (&l["confidence"], &l["probability"]);
        assert!((0.0..=1.0).contains(&c.as_f64().unwrap()), "{l}");
        assert!(
            p.is_null() || (0.0..=1.0).contains(&p.as_f64().unwrap()),
            "{l}"
        );
    }
    // What select reads from them: one candidate list per `ours` line.
    let read = relpose::pipeline::select::read_candidates(&results).unwrap();
    assert_eq!(read.len(), of("ours"));
}
