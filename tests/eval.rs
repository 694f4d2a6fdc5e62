//! The evaluation table, the oracle benchmark on rendered views, the module's failure modes,
//! the tuner, and the eval / tune commands.

mod common;

use relpose::eval::oracle::{OracleInput, feature_map, load_pairs, observed_centroid};
use relpose::eval::{PairResult, rows};
use relpose::geom::rotation_error_deg;
use relpose::pose::tune::minimise;
use relpose::pose::{Matcher, estimate};
use relpose::synth::dataset;
use relpose::synth::observe::Observation;
use relpose::synth::pairs::sample_pairs;
use relpose::{Compute, Pose};

#[test]
fn table_rows_follow_the_protocol_and_json_format() {
    let r = |bucket, rot, trans| PairResult {
        bucket,
        rot_err_deg: rot,
        trans_err_m: trans,
        seconds: 0.5,
        confidence: 1.0,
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
    dataset::generate(gpu, &root, 2, 32, 21, |_, _| {}).unwrap();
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
    dataset::generate(gpu, &root, 1, 16, 2, |_, _| {}).unwrap();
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
    for name in ["oracle-complete", "oracle-observed", "plain-complete"] {
        assert!(stdout.contains(name), "{stdout}");
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["rows"].as_array().unwrap().len(), 12);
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
