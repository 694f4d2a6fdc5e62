//! The recurrent pipeline: feature maps from scans and completions, the agreement score, the
//! ICP refinement, the aligner's answer on rendered rooms, batch runs with resume and bad
//! pairs, and the commands around them.

mod common;

use candle_core::Device;
use common::{gpu, json_lines, relpose, relpose_ok, rng, scratch, tiny_net_config};
use nalgebra::Vector3;
use relpose::geom::cube::CubeMap;
use relpose::net::ModelSpec;
use relpose::net::candle::CandleNet;
use relpose::net::complete::{Completer, Completion};
use relpose::pipeline::batch::{self, Outcome, read_results};
use relpose::pipeline::calibrate::Calibration;
use relpose::pipeline::refine::{Cloud, Refinement, Target, refine};
use relpose::pipeline::spec::ScanSpec;
use relpose::pipeline::{Aligner, ConfidenceKind, Descriptors, agreement, feature_map};
use relpose::pose::Matcher;
use relpose::rng::Rng;
use relpose::synth::camera::sample_cameras;
use relpose::synth::{Room, View, render_cpu};
use relpose::{Compute, Pose, Scan};

fn two_views(rng: &mut Rng, size: u32) -> (View, View, Pose) {
    let room = Room::generate(rng.next_u64());
    let cams = sample_cameras(&room, 2, rng);
    let (a, b) = (
        render_cpu(&room, size, &cams[0]),
        render_cpu(&room, size, &cams[1]),
    );
    (a, b, Pose::between_cameras(&cams[0], &cams[1]))
}

/// Two views from nearby cameras (the second turned up to 60° about the room's up axis and
/// moved up to 0.3 m), so that what A observes is mostly in B's four faces and not hidden:
/// where that is so, a perfect completion of B can vouch for the true pose.
fn nearby_views(rng: &mut Rng, size: u32) -> (View, View, Pose) {
    let room = Room::generate(rng.next_u64());
    let a = sample_cameras(&room, 1, rng)[0];
    let step = Pose::from_axis_angle(
        Vector3::y(),
        rng.range(-60.0, 60.0).to_radians(),
        Vector3::new(rng.range(-0.3, 0.3), 0.0, rng.range(-0.3, 0.3)),
    );
    // Turn and move in the room frame, about the camera's own position.
    let b = Pose::new(step.r * a.r, a.t + step.t);
    (
        render_cpu(&room, size, &a),
        render_cpu(&room, size, &b),
        Pose::between_cameras(&a, &b),
    )
}

/// A rendered view as a perfect completion (descriptors: colour).
fn perfect_completion(v: &View) -> Completion {
    Completion {
        size: v.size,
        color: v
            .color
            .iter()
            .map(|c| c.map(|x| x as f32 / 255.0))
            .collect(),
        normal: v.normal.clone(),
        depth: v.depth.clone(),
        semantic: v.semantic.clone(),
        descriptor: v
            .color
            .iter()
            .flat_map(|c| c.map(|x| x as f32 / 255.0))
            .collect(),
        descriptor_dim: 3,
        depth_error: None,
    }
}

#[test]
fn feature_maps_keep_observed_pixels_and_fill_the_rest_from_the_completion() {
    let mut rng = rng("pipeline_feature_map");
    let (va, _, _) = two_views(&mut rng, 16);
    let scan = Scan::from_view(&va, None, "a".into());
    let mut c = perfect_completion(&va);
    // A completion that is wrong everywhere: observed pixels must not take its values.
    for d in &mut c.depth {
        *d += 1.0;
    }
    for (kind, dim) in [
        (Descriptors::Learned, 3),
        (Descriptors::ColorSemantic, 18),
        (Descriptors::Both, 21),
    ] {
        let m = feature_map(&scan, Some(&c), kind);
        assert_eq!(m.dim, dim);
        assert_eq!(m.descriptor.len(), m.pixels() * dim);
        for i in 0..m.pixels() {
            if scan.mask[i] == 1 {
                assert_eq!(m.depth[i], scan.depth[i]);
                assert_eq!(m.observed[i], 1);
            } else {
                assert_eq!(m.depth[i], c.depth[i]);
                assert_eq!(m.observed[i], 0);
            }
        }
    }
    let bare = feature_map(&scan, None, Descriptors::Learned);
    assert_eq!(
        bare.dim, 18,
        "without a completion, colour + semantics stand in"
    );
    assert!(
        (0..bare.pixels()).all(|i| (bare.depth[i] > 0.0) == (scan.mask[i] == 1)),
        "without a completion only observed pixels have depth"
    );
}

/// A describer sees the panorama the matcher sees: observed pixels as observed, the rest as
/// completed; the completion keeps everything but its descriptors.
#[test]
fn a_describer_describes_the_scan_with_its_completion() {
    use relpose::net::complete::{NetInput, Planes};
    use relpose::pipeline::describe_completion;
    let mut rng = rng("describe_completion");
    let net = tiny_completer_net(&mut rng);
    let describer = Completer::candle(&net);
    let s = tiny_net_config().face;
    let (va, _, _) = two_views(&mut rng, s);
    let scan = Scan::from_view(&va, None, "a".into());
    let mut c = perfect_completion(&va);
    // Wrong on the observed pixels, so that a describer given the completion alone differs.
    for (i, col) in c.color.iter_mut().enumerate() {
        if scan.mask[i] == 1 {
            *col = [1.0 - col[0], 0.5, rng.range(0.0, 1.0) as f32];
        }
    }
    let described = describe_completion(&describer, &scan, c.clone()).unwrap();
    assert_eq!(described.color, c.color);
    assert_eq!(described.depth, c.depth);
    assert_eq!(described.semantic, c.semantic);
    assert_eq!(described.descriptor_dim, tiny_net_config().descriptor_dim);
    let seen = |i: usize| scan.mask[i] == 1;
    let color: Vec<[f32; 3]> = (0..c.color.len())
        .map(|i| if seen(i) { scan.color[i] } else { c.color[i] })
        .collect();
    let normal: Vec<[f32; 3]> = (0..c.color.len())
        .map(|i| if seen(i) { scan.normal[i] } else { c.normal[i] })
        .collect();
    let depth: Vec<f32> = (0..c.color.len())
        .map(|i| if seen(i) { scan.depth[i] } else { c.depth[i] })
        .collect();
    let want = |color: &[[f32; 3]]| {
        describer
            .complete(&NetInput::alone(Planes {
                color,
                normal: &normal,
                depth: &depth,
            }))
            .unwrap()
            .descriptor
    };
    assert_eq!(described.descriptor, want(&color));
    assert_ne!(described.descriptor, want(&c.color));
}

#[test]
fn the_true_pose_agrees_better_than_wrong_ones() {
    let mut rng = rng("pipeline_agreement");
    let mut wins = 0;
    let trials = 6;
    for _ in 0..trials {
        let (va, vb, truth) = nearby_views(&mut rng, 32);
        let (a, b) = (
            Scan::from_view(&va, None, "a".into()),
            Scan::from_view(&vb, None, "b".into()),
        );
        let ma = feature_map(
            &a,
            Some(&perfect_completion(&va)),
            Descriptors::ColorSemantic,
        );
        let mb = feature_map(
            &b,
            Some(&perfect_completion(&vb)),
            Descriptors::ColorSemantic,
        );
        let right = agreement(&a, &b, &ma, &mb, &truth);
        assert!((0.0..=1.0).contains(&right));
        let wrong = (0..4)
            .map(|k| {
                let turn = Pose::from_axis_angle(
                    Vector3::y(),
                    (0.5 + k as f64) * std::f64::consts::FRAC_PI_2,
                    Vector3::new(rng.range(-1.0, 1.0), 0.0, rng.range(-1.0, 1.0)),
                );
                agreement(&a, &b, &ma, &mb, &turn.compose(&truth))
            })
            .fold(0.0f64, f64::max);
        eprintln!("agreement: truth {right:.3}, best wrong {wrong:.3}");
        // Over 180 such pairs the truth scored 0.57 or more, the best wrong pose at most 0.67x
        // the truth's.
        assert!(
            right > 0.4,
            "perfect completions agree with the truth: {right}"
        );
        wins += (right > wrong) as usize;
    }
    assert_eq!(wins, trials);
}

#[test]
fn icp_recovers_a_small_error_and_leaves_disjoint_clouds_alone() {
    let mut rng = rng("pipeline_icp");
    let room = Room::generate(rng.next_u64());
    let cam = sample_cameras(&room, 1, &mut rng)[0];
    let view = render_cpu(&room, 64, &cam);
    // Pose A -> B with B = A: the truth is the identity; start a few degrees and cm off. The
    // whole cube map, not one face: a face that sees only a wall and the floor lets
    // point-to-plane ICP slide along both (seen: 12.7 cm), which no refinement can fix.
    let mut scan = Scan::from_view(&view, None, "v".into());
    scan.depth = view.depth.clone();
    scan.normal = view.normal.clone();
    scan.color = view
        .color
        .iter()
        .map(|c| c.map(|x| x as f32 / 255.0))
        .collect();
    scan.mask = view.depth.iter().map(|d| (*d > 0.0) as u8).collect();
    let cloud = Cloud::from_scan(&scan);
    assert!(cloud.len() > 1000);
    let target = Target::new(&cloud);
    let start = Pose::from_axis_angle(
        Vector3::new(rng.normal(), rng.normal(), rng.normal()),
        rng.range(2.0, 4.0).to_radians(),
        Vector3::new(
            rng.range(-0.05, 0.05),
            rng.range(-0.05, 0.05),
            rng.range(-0.05, 0.05),
        ),
    );
    let r = refine(&cloud, &target, &start, &Refinement::default()).unwrap();
    let err = relpose::geom::rotation_error_deg(&r.pose, &Pose::identity());
    eprintln!(
        "icp: {:.2}° -> {err:.3}°, inliers {:.2} -> {:.2}",
        relpose::geom::rotation_error_deg(&start, &Pose::identity()),
        r.inliers_before,
        r.inliers_after
    );
    assert!(r.kept && err < 0.3 && r.pose.t.norm() < 0.02, "{r:?}");
    assert!(r.inliers_after > 0.95);
    // Far apart: no partners, nothing kept.
    let far = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(50.0, 0.0, 0.0));
    let r = refine(&cloud, &target, &far, &Refinement::default()).unwrap();
    assert!(!r.kept && r.pose == far && r.inliers_after == 0.0);
}

#[test]
fn frame_clouds_have_camera_facing_normals_and_bounded_size() {
    let frame = relpose::scan::load_7scenes("assets/sample/frame-000010".as_ref()).unwrap();
    let c = Cloud::from_frame(&frame, 5000);
    assert!(c.len() > 1000 && c.len() <= 5000 * 2, "{} points", c.len());
    for (p, n) in c.points.iter().zip(&c.normals) {
        assert!((n.norm() - 1.0).abs() < 1e-6);
        assert!(n.dot(p) <= 0.0, "normals face the camera");
    }
}

fn tiny_completer_net(rng: &mut Rng) -> CandleNet {
    let spec = ModelSpec::new(tiny_net_config()).unwrap();
    CandleNet::init(spec, &Device::Cpu, rng.next_u64()).unwrap()
}

/// A tiny random completion network and two 32-pixel views of one room as the scans "a" and
/// "b", with the pose between them: what the aligner's tests run on.
fn tiny_net_and_pair(rng: &mut Rng) -> (CandleNet, Scan, Scan, Pose) {
    let net = tiny_completer_net(rng);
    let (va, vb, truth) = two_views(rng, 32);
    let a = Scan::from_view(&va, None, "a".into());
    let b = Scan::from_view(&vb, None, "b".into());
    (net, a, b, truth)
}

/// `net` on the CPU with `matcher` and nothing else fitted, its kernels where `compute` says.
fn aligner(net: &CandleNet, matcher: Matcher, compute: Compute) -> Aligner {
    use relpose::pipeline::{Model, PipelineParams};
    Aligner::new(
        Model::new(Completer::candle(net), PipelineParams::of_matcher(matcher)),
        compute,
    )
}

/// A model runs the recurrent steps its parameters were fitted with (the method's 3 where they
/// say none) unless the alignment asks for others; the steps a longer run shares with a shorter
/// one are the same, since a step depends only on those before it. Steps out of range are an
/// error, not a silent clamp.
#[test]
fn a_model_runs_its_fitted_steps_unless_asked_for_others() {
    let mut rng = rng("pipeline_model_steps");
    let (net, a, b, _) = tiny_net_and_pair(&mut rng);
    let mut al = aligner(&net, Matcher::default(), Compute::Cpu);
    assert_eq!(al.options.steps, None);
    assert_eq!(al.model.steps(), relpose::pipeline::STEPS);
    assert_eq!(al.align(&a, &b).unwrap().steps.len(), 3);
    al.model.params.steps = Some(2);
    let two = al.align(&a, &b).unwrap();
    assert_eq!(two.steps.len(), 2);
    al.options.steps = Some(3);
    let three = al.align(&a, &b).unwrap();
    assert_eq!(three.steps.len(), 3);
    for (x, y) in two.steps.iter().zip(&three.steps) {
        assert_eq!((x.pose, x.confidence), (y.pose, y.confidence));
    }
    al.options.steps = Some(1);
    assert_eq!(al.align(&a, &b).unwrap().steps.len(), 1);
    for bad in [0, 17] {
        al.options.steps = Some(bad);
        let e = al.align(&a, &b).unwrap_err().to_string();
        assert!(e.contains(&format!("{bad} recurrent steps")), "{e}");
        // The same from parameters made in code, which no file check has seen.
        al.options.steps = None;
        al.model.params.steps = Some(bad);
        let e = al.align(&a, &b).unwrap_err().to_string();
        assert!(e.contains(&format!("{bad} recurrent steps")), "{e}");
    }
}

#[test]
fn the_aligner_runs_every_step_and_returns_distinct_scored_hypotheses() {
    let mut rng = rng("pipeline_aligner");
    let (net, a, b, truth) = tiny_net_and_pair(&mut rng);
    for compute in [Compute::Cpu, Compute::Gpu(gpu())] {
        let mut al = aligner(&net, Matcher::default(), compute);
        al.options.keep_maps = true;
        let r = al.align(&a, &b).unwrap();
        assert_eq!(r.steps.len(), 3);
        assert_eq!(r.maps.len(), 3);
        assert!((0.0..=1.0).contains(&r.confidence));
        assert!(!r.hypotheses.is_empty() && r.hypotheses.len() <= 3);
        assert_eq!(r.hypotheses[0].pose, r.pose);
        let runner_up = r.hypotheses.get(1).map_or(0.0, |h| h.score);
        assert_eq!(r.confidence, (r.hypotheses[0].score - runner_up).max(0.0));
        for (i, x) in r.hypotheses.iter().enumerate() {
            for y in &r.hypotheses[i + 1..] {
                assert!(relpose::geom::rotation_error_deg(&x.pose, &y.pose) > 10.0);
                assert!(x.score >= y.score);
            }
        }
        let t = &r.timings;
        assert!(t.completion > 0.0 && t.matching > 0.0);
        eprintln!(
            "tiny random net: rotation error {:.1}°",
            relpose::geom::rotation_error_deg(&r.pose, &truth)
        );
        // The observed agreement as the confidence: the same answer, and its confidence is
        // the agreement of the points it lays on the other scan's observed surfaces over their
        // count (both directions), whatever the margin was.
        al.model.params.confidence = ConfidenceKind::ObservedAgreement;
        let o = al.align(&a, &b).unwrap();
        assert_eq!(o.pose, r.pose);
        assert_eq!(o.confidence_kind, ConfidenceKind::ObservedAgreement);
        let e = &o.hypotheses[0].evidence;
        let (agreement, hits) = (e[0], e[14]);
        let ratio = if hits > 0.0 { agreement / hits } else { 0.0 };
        assert!(
            (o.confidence - ratio).abs() < 1e-12,
            "{} {ratio}",
            o.confidence
        );
        assert!((0.0..=1.0).contains(&o.confidence));
        al.model.params.confidence = ConfidenceKind::Margin;
        // Without completion there is one step and no network time.
        al.options.completion = false;
        let r = al.align(&a, &b).unwrap();
        assert_eq!(r.steps.len(), 1);
        assert_eq!(r.timings.completion, 0.0);
    }
    // A scan at another face size than the network's is an error, not a panic.
    let (v64, _, _) = two_views(&mut rng, 16);
    let small = Scan::from_view(&v64, None, "sixteen".into());
    let al = aligner(&net, Matcher::default(), Compute::Cpu);
    let e = al.align(&small, &b).unwrap_err().to_string();
    assert!(e.contains("sixteen") && e.contains("face size"), "{e}");
    // An up tolerance that is no angle is an error, not a silent switch.
    let mut al = al;
    for t in [f64::NAN, 0.0, -5.0, 181.0, f64::INFINITY] {
        al.options.up_tolerance_deg = Some(t);
        let e = al.align(&a, &b).unwrap_err().to_string();
        assert!(e.contains("up tolerance"), "{t}: {e}");
    }
}

#[test]
fn scan_names_parse_into_their_forms() {
    let base = std::path::Path::new("/data");
    let s = ScanSpec::parse("frames/frame-000010", base).unwrap();
    assert!(
        matches!(s, ScanSpec::Frame(relpose::scan::FrameSource::SevenScenes(p)) if p == base.join("frames/frame-000010"))
    );
    let s = ScanSpec::parse("tum=seq,index=4", base).unwrap();
    assert!(
        matches!(s, ScanSpec::Frame(relpose::scan::FrameSource::Tum { index: 4, ref dir, .. }) if *dir == base.join("seq"))
    );
    let s = ScanSpec::parse(
        "color=c.png,depth=d.png,intrinsics=500:500:320:240,scale=5000",
        base,
    )
    .unwrap();
    assert!(matches!(
        s,
        ScanSpec::Frame(relpose::scan::FrameSource::Generic { depth_scale, .. }) if depth_scale == 5000.0
    ));
    // A lens's five coefficients, OpenCV's order.
    let s = ScanSpec::parse("tum=seq,index=2,dist=0.26:-0.95:-0.005:0.003:1.16", base).unwrap();
    assert!(matches!(
        s,
        ScanSpec::Frame(relpose::scan::FrameSource::Tum { distortion: Some(d), .. }) if d.k2 == -0.95 && d.k3 == 1.16
    ));
    let s = ScanSpec::parse(
        "color=c.png,depth=d.png,intrinsics=500:500:320:240,dist=0.1:0:0:0:0",
        base,
    )
    .unwrap();
    assert!(matches!(
        s,
        ScanSpec::Frame(relpose::scan::FrameSource::Generic { distortion: Some(d), .. }) if d.k1 == 0.1
    ));
    for (bad, named) in [
        ("tum=seq,dist=0.1:0:0:0", "five coefficients"),
        ("tum=seq,dist=0.1:0:zero:0:0", "p1 `zero` is not a number"),
        ("tum=seq,dist=0.1:0:0:0:inf", "k3 is inf"),
    ] {
        let e = ScanSpec::parse(bad, base).unwrap_err().to_string();
        assert!(e.contains(named) && e.contains(bad), "`{bad}`: {e}");
    }
    for bad in [
        "",
        "color=c.png,depth=d.png",
        "color=c.png,depth=d.png,intrinsics=1:2:3",
        "color=c.png,depth=d.png,intrinsics=0:1:2:3",
        "color=c.png,depth=d.png,intrinsics=1:1:1:1,scale=-1",
        "tum=seq,index=x",
        "tum=seq,colour=x",
        "tum=seq,tum=other",
    ] {
        assert!(ScanSpec::parse(bad, base).is_err(), "`{bad}` parsed");
    }
}

fn fake_outcome(seed: u64) -> Outcome {
    Outcome {
        pose: Pose::from_axis_angle(Vector3::y(), 0.01 * seed as f64, Vector3::zeros()),
        confidence: 0.5,
        seconds: 0.1,
        centroid_a: Vector3::new(0.0, 0.0, 2.0),
        inliers: Some(0.25),
        probability: Some(0.75),
        fallback: false,
        candidates: Vec::new(),
        top: Vec::new(),
        pool: Vec::new(),
        geometric_match: None,
    }
}

/// The identity as a pair list's bare 4x4 pose.
const IDENTITY: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";

/// A fresh folder with a pair list of `text`: the list's path and where its results go.
/// A batch with the default options and no notes, as these tests run it.
fn run(
    list: &std::path::Path,
    out: &std::path::Path,
    align: impl FnMut(&batch::PairLine, &std::path::Path) -> relpose::Result<Outcome>,
    progress: impl FnMut(usize, usize),
) -> relpose::Result<batch::Summary> {
    batch::run(
        list,
        out,
        &batch::BatchOptions::default(),
        align,
        |_| {},
        progress,
    )
}

/// A folder (removed when it goes) holding the pair list `text`, the list and the results' path.
fn batch_files(
    name: &str,
    text: &str,
) -> (common::Scratch, std::path::PathBuf, std::path::PathBuf) {
    let dir = scratch(name);
    let list = dir.join("pairs.jsonl");
    std::fs::write(&list, text).unwrap();
    let out = dir.join("results.jsonl");
    (dir, list, out)
}

/// Results carry the top hypotheses with their probabilities and (with ground truth) their
/// errors, and the least error in the pool; the table counts both per bucket: how often one of
/// the top three was right, and how often the pool held a right one.
#[test]
fn batch_results_carry_the_top_and_the_pool_and_the_table_counts_them() {
    use relpose::pipeline::Hypothesis;
    let (_dir, list, out) = batch_files(
        "batch_top",
        &format!(
            "{{\"a\": \"x1\", \"b\": \"y1\", \"pose\": {IDENTITY}, \"bucket\": \"[0.5,1]\"}}\n\
             {{\"a\": \"x2\", \"b\": \"y2\", \"pose\": {IDENTITY}, \"bucket\": \"[0.5,1]\"}}\n"
        ),
    );
    let turn = |deg: f64| Pose::from_axis_angle(Vector3::y(), deg.to_radians(), Vector3::zeros());
    let align = |p: &relpose::pipeline::batch::PairLine, _: &std::path::Path| {
        // Pair 1 answers 40° off with the right pose second; pair 2 has no right one at all,
        // though its pool (not its top) holds a pose 7° off.
        let (answer, second, pool) = if p.line == 1 {
            (40.0, 2.0, 2.0)
        } else {
            (50.0, 90.0, 7.0)
        };
        let mut o = fake_outcome(0);
        o.pose = turn(answer);
        o.top = [answer, second]
            .iter()
            .enumerate()
            .map(|(k, d)| Hypothesis {
                probability: Some(0.5 / (k + 1) as f64),
                ..Hypothesis::new(turn(*d), 0.1, format!("step 0 mode {k}"))
            })
            .collect();
        o.pool = vec![turn(answer), turn(second), turn(pool)];
        // The geometric match: wrong for pair 1 (at a share of 0.3), right for pair 2 (0.6).
        o.geometric_match = Some(relpose::pipeline::refine::Refined {
            pose: turn(if p.line == 1 { answer } else { pool }),
            inliers_before: 0.1,
            inliers_after: 0.3 * p.line as f64,
            kept: true,
            iterations: 5,
        });
        Ok(o)
    };
    run(&list, &out, align, |_, _| {}).unwrap();
    let got = json_lines(&out);
    let top = got[0]["top"].as_array().unwrap();
    assert_eq!(top.len(), 2);
    assert!((top[1]["rot_err"].as_f64().unwrap() - 2.0).abs() < 1e-6);
    assert_eq!(top[1]["probability"].as_f64(), Some(0.25));
    assert!((got[1]["pool_rot_err"].as_f64().unwrap() - 7.0).abs() < 1e-6);
    assert!((got[1]["geometric_match"]["rot_err"].as_f64().unwrap() - 7.0).abs() < 1e-6);
    assert_eq!(got[1]["geometric_match"]["inliers"].as_f64(), Some(0.6));
    // The exit is fitted on those matches: above the wrong one's share, taking the right one.
    let exit = relpose::pipeline::probability::fit_geometric_exit(&out)
        .unwrap()
        .unwrap();
    assert_eq!((exit.inliers, exit.pairs), (0.31, 1));
    assert!((exit.probability - 2.0 / 3.0).abs() < 1e-12);
    let r = read_results(&out).unwrap();
    let rows = relpose::eval::rows(
        "ours",
        &r.pairs.into_iter().map(|p| p.1).collect::<Vec<_>>(),
    );
    let high = &rows[0];
    assert_eq!(high.rot_lt_10, 0.0);
    assert_eq!(high.top3_lt_10, Some(50.0));
    assert_eq!(high.pool_lt_10, Some(100.0));
    let text = relpose::eval::print_table(&rows);
    assert!(text.contains("top3") && text.contains("pool"), "{text}");
}

#[test]
fn batch_reports_bad_pairs_resumes_and_redoes_a_torn_line() {
    let identity = IDENTITY;
    let (_dir, list, out) = batch_files(
        "batch_resume",
        &format!(
            "{{\"a\": \"x1\", \"b\": \"y1\", \"id\": \"one\", \"bucket\": \"[0.5,1]\", \"pose\": {{\"matrix\": {identity}}}}}\n\
             # a comment\n\
             {{\"a\": \"x2\", \"b\": \"missing\"}}\n\
             not json\n\
             {{\"a\": \"x3\", \"b\": \"y3\", \"pose\": {identity}}}\n\
             {{\"a\": \"x4\", \"b\": \"y4\", \"pose\": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}\n"
        ),
    );
    let calls = std::cell::RefCell::new(Vec::new());
    let align = |p: &relpose::pipeline::batch::PairLine, base: &std::path::Path| {
        assert_eq!(base, list.parent().unwrap());
        calls.borrow_mut().push(p.line);
        if p.b == "missing" {
            Err(relpose::Error::io(
                base.join("missing"),
                std::io::ErrorKind::NotFound.into(),
            ))
        } else {
            Ok(fake_outcome(p.line as u64))
        }
    };
    let s = run(&list, &out, align, |_, _| {}).unwrap();
    assert_eq!((s.pairs, s.aligned, s.failed, s.skipped), (5, 2, 3, 0));
    assert_eq!(
        *calls.borrow(),
        vec![1, 3, 5],
        "lines 4 and 6 fail before aligning"
    );
    let got = json_lines(&out);
    assert_eq!(got.len(), 5);
    assert_eq!(got[0]["id"], "one");
    assert!(got[0]["rot_err"].as_f64().unwrap() < 1.0);
    assert!(got[0]["estimate"]["matrix"].is_array());
    assert!(got[1]["error"].as_str().unwrap().contains("missing"));
    assert!(got[2]["error"].as_str().unwrap().contains("line 4"));
    assert!(
        got[3]["trans_err"].is_number(),
        "a bare 4x4 pose is ground truth too"
    );
    assert!(
        got[4]["error"].as_str().unwrap().contains("rotation"),
        "{}",
        got[4]
    );
    // The table reads what has ground truth.
    let r = read_results(&out).unwrap();
    assert_eq!((r.pairs.len(), r.no_truth, r.failed), (2, 0, 3));
    assert_eq!(r.pairs[0].1.bucket, Some(relpose::geom::Bucket::High));
    assert_eq!(r.pairs[0].0, None, "batch lines name no method");
    // Rerun: finished pairs are skipped, failed ones tried again and appended; the table
    // counts each pair once, by its last line.
    calls.borrow_mut().clear();
    let s = run(&list, &out, align, |_, _| {}).unwrap();
    assert_eq!((s.skipped, s.aligned, s.failed), (2, 0, 3));
    assert_eq!(*calls.borrow(), vec![3]);
    assert_eq!(json_lines(&out).len(), 8, "appended, never rewritten");
    let r = read_results(&out).unwrap();
    assert_eq!((r.pairs.len(), r.failed, r.superseded), (2, 3, 3));
    // A torn last line (killed mid-write) is cut off in place and its pair done again.
    let mut text = std::fs::read_to_string(&out).unwrap();
    let keep: Vec<&str> = text.lines().filter(|l| !l.contains("error")).collect();
    let torn = &keep[1][..keep[1].len() / 2];
    text = format!("{}\n{torn}", keep[0]);
    std::fs::write(&out, &text).unwrap();
    calls.borrow_mut().clear();
    let s = run(&list, &out, align, |_, _| {}).unwrap();
    assert_eq!(s.skipped, 1);
    assert_eq!(*calls.borrow(), vec![3, 5]);
    let got = json_lines(&out);
    assert_eq!(got.len(), 5);
    let mut done: Vec<u64> = got.iter().map(|v| v["line"].as_u64().unwrap()).collect();
    done.sort();
    assert_eq!(done, vec![1, 3, 4, 5, 6], "every pair once");
}

#[test]
fn batch_of_a_list_that_is_not_one_is_an_error_naming_it() {
    let dir = scratch("batch_bad_list");
    for (name, content) in [("empty.jsonl", ""), ("comments.jsonl", "# nothing\n\n")] {
        let p = dir.join(name);
        std::fs::write(&p, content).unwrap();
        let e = run(
            &p,
            &dir.join("o.jsonl"),
            |_, _| Ok(fake_outcome(0)),
            |_, _| {},
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(name), "{e}");
    }
    let e = run(
        &dir,
        &dir.join("o.jsonl"),
        |_, _| Ok(fake_outcome(0)),
        |_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("is a directory"), "{e}");
}

/// The sample pair overlaps by 95%: the clouds' geometric match leaves no doubt, so the
/// sensor model's fitted exit takes it without the recurrent steps, within 1° and 2 cm of the
/// frames' ground truth; `--no-geometric` runs the steps and gets it as well. Each answer's top
/// hypotheses carry probabilities.
#[test]
fn the_sample_pair_is_taken_from_its_geometric_match() {
    let dir = scratch("align_geometric");
    let json = dir.join("a.json");
    let pair = ["assets/sample/frame-000010", "assets/sample/frame-000050"];
    let truth = {
        let camera = |name: &str| {
            let text = std::fs::read_to_string(format!("{name}.pose.txt")).unwrap();
            let n: Vec<f64> = text
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            let m: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| n[4 * r + c]));
            Pose::from_matrix4(&m).unwrap()
        };
        Pose::between_cameras(&camera(pair[0]), &camera(pair[1]))
    };
    for extra in [&[][..], &["--no-geometric"][..]] {
        let mut args = vec![
            "align",
            pair[0],
            pair[1],
            "--json",
            json.to_str().unwrap(),
            "--verbose",
        ];
        args.extend_from_slice(extra);
        let out = relpose_ok(&args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let m: [[f64; 4]; 4] = serde_json::from_value(v["pose"]["matrix"].clone()).unwrap();
        let pose = Pose::from_matrix4(&m).unwrap();
        let centroid = Vector3::new(0.0, 0.0, 2.0);
        assert!(
            relpose::geom::rotation_error_deg(&pose, &truth) < 1.0,
            "{extra:?}: {stdout}"
        );
        assert!(
            relpose::geom::translation_error(&pose, &truth, &centroid) < 0.02,
            "{extra:?}"
        );
        let top = v["hypotheses"].as_array().unwrap();
        assert!(!top.is_empty() && top.iter().all(|h| h["probability"].as_f64().is_some()));
        assert_eq!(top[0]["probability"], v["probability"]);
        if extra.is_empty() {
            assert_eq!(v["confidence_kind"], "geometric-inliers", "{stdout}");
            assert!(v["steps"].as_array().unwrap().is_empty());
            assert_eq!(top[0]["source"], "geometric mode 0+icp");
            let exit = relpose::pipeline::shipped::sensor_params()
                .unwrap()
                .geometric_exit
                .unwrap();
            assert_eq!(v["probability"].as_f64(), Some(exit.probability));
            assert!(v["confidence"].as_f64().unwrap() >= exit.inliers);
            assert!(
                stdout.contains("taken without the recurrent steps"),
                "{stdout}"
            );
        } else {
            assert_eq!(v["confidence_kind"], "margin");
            // The sensor model's steps (fitted on real validation frames), not the method's 3.
            let steps = relpose::pipeline::shipped::sensor_params().unwrap().steps;
            assert_eq!(steps, Some(2));
            assert_eq!(v["steps"].as_array().unwrap().len(), 2);
            assert!(
                top.iter()
                    .all(|h| !h["source"].as_str().unwrap().contains("geometric"))
            );
        }
    }
}

/// `--fallback` with parameters whose fallback takes every answer below a probability of 1:
/// the pose is the identity, `fallback` true, the probability the fallback's, while the best
/// hypothesis (within 1° of the truth) stays first in the top-k and is the answer without the
/// flag. A batch records it, and `calibrate --fallback` fits on that best hypothesis, not on
/// the identity the estimate became: falling back helps nowhere there, so it fits none.
#[test]
fn the_fallback_answers_the_identity_and_keeps_the_hypotheses() {
    let dir = scratch("fallback");
    let mut params = relpose::pipeline::shipped::sensor_params().unwrap();
    let fallback = relpose::pipeline::Fallback {
        below: 1.0,
        probability: 0.125,
        pairs: 3,
    };
    params.fallback = Some(fallback);
    let p = dir.join("sensor.json");
    std::fs::write(&p, serde_json::to_string(&params).unwrap()).unwrap();
    let json = dir.join("a.json");
    let pair = ["assets/sample/frame-000010", "assets/sample/frame-000050"];
    let common = [
        "align",
        pair[0],
        pair[1],
        "--no-geometric-exit",
        "--sensor-params",
        p.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ];
    let read = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
    };
    let pose_of = |v: &serde_json::Value| {
        let m: [[f64; 4]; 4] = serde_json::from_value(v["matrix"].clone()).unwrap();
        Pose::from_matrix4(&m).unwrap()
    };
    let out = relpose_ok(&[&common[..], &["--fallback"]].concat());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v = read();
    assert_eq!(v["fallback"], true, "{stdout}");
    assert_eq!(
        pose_of(&v["pose"]).to_matrix4(),
        Pose::identity().to_matrix4()
    );
    assert_eq!(v["probability"].as_f64(), Some(fallback.probability));
    assert_eq!(v["confidence"].as_f64(), Some(0.0));
    assert!(v["refinement"].is_null());
    assert!(
        stdout.contains("no hypothesis is probably right"),
        "{stdout}"
    );
    let truth_err = v["ground_truth"]["rot_err"].as_f64().unwrap();
    let best = pose_of(&v["hypotheses"][0]["pose"]);
    let truth = pose_of(&v["ground_truth"]["pose"]);
    assert!(relpose::geom::rotation_error_deg(&best, &truth) < 1.0);
    assert!(
        (truth_err - relpose::geom::rotation_error_deg(&Pose::identity(), &truth)).abs() < 1e-9
    );
    assert!(v["hypotheses"][0]["probability"].as_f64().unwrap() < 1.0);
    // Without the flag the best hypothesis is the answer.
    relpose_ok(&common);
    let w = read();
    assert_eq!(w["fallback"], false);
    assert!(relpose::geom::rotation_error_deg(&pose_of(&w["pose"]), &best) < 1e-3);
    // A batch line says so; the fit reads its top hypothesis.
    let list = dir.join("pairs.jsonl");
    let matrix = serde_json::to_string(&truth.to_matrix4()).unwrap();
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let abs = |p: &str| {
        sample
            .join(&p["assets/sample/".len()..])
            .display()
            .to_string()
    };
    std::fs::write(
        &list,
        format!(
            "{{\"a\": \"{}\", \"b\": \"{}\", \"pose\": {matrix}}}\n",
            abs(pair[0]),
            abs(pair[1])
        ),
    )
    .unwrap();
    let results = dir.join("results.jsonl");
    relpose_ok(&[
        "batch",
        list.to_str().unwrap(),
        "--out",
        results.to_str().unwrap(),
        "--no-geometric-exit",
        "--sensor-params",
        p.to_str().unwrap(),
        "--fallback",
    ]);
    let line = &json_lines(&results)[0];
    assert_eq!(line["fallback"], true, "{line}");
    assert_eq!(
        pose_of(&line["estimate"]).to_matrix4(),
        Pose::identity().to_matrix4()
    );
    assert!(line["top"][0]["rot_err"].as_f64().unwrap() < 1.0, "{line}");
    let fitted = dir.join("fitted.json");
    let out = relpose_ok(&[
        "calibrate",
        "--fallback",
        results.to_str().unwrap(),
        "--params",
        p.to_str().unwrap(),
        "--out",
        fitted.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("fallback: none"), "{stdout}");
    let refit = relpose::pipeline::PipelineParams::read(&fitted).unwrap();
    assert_eq!(refit.fallback, None);
    assert_eq!(refit.probability, params.probability);
}

#[test]
fn align_command_on_the_sample_pair_prints_the_pose_and_writes_its_files() {
    let dir = scratch("align_cli");
    let (json, ply, png) = (dir.join("a.json"), dir.join("a.ply"), dir.join("steps.png"));
    let out = relpose(&[
        "align",
        "assets/sample/frame-000010",
        "assets/sample/frame-000050",
        "--json",
        json.to_str().unwrap(),
        "--ply",
        ply.to_str().unwrap(),
        "--ply-png",
        "--png",
        png.to_str().unwrap(),
        "--verbose",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for words in [
        "pose A -> B",
        "quaternion",
        "confidence",
        "step 1",
        "up check: A's up",
        "ground truth",
    ] {
        assert!(stdout.contains(words), "`{words}` missing:\n{stdout}");
    }
    // The sensor model's two recurrent steps (its parameters' `steps`), not the method's 3.
    assert!(!stdout.contains("step 2"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for key in ["pose", "confidence", "hypotheses", "steps", "seconds"] {
        assert!(v.get(key).is_some(), "{key} missing");
    }
    // Kinect frames: the sensor model aligns them, and its confidence is the margin, in words
    // and in the file.
    assert_eq!(v["confidence_kind"], "margin");
    assert!(
        stdout.contains("than under the best distinct alternative"),
        "{stdout}"
    );
    let m: [[f64; 4]; 4] = serde_json::from_value(v["pose"]["matrix"].clone()).unwrap();
    Pose::from_matrix4(&m).unwrap();
    // The up check read both frames' ups, which the ground truth carries onto each other
    // (these frames look down by about 30°), and every hypothesis keeps them together.
    let [ua, ub]: [[f64; 3]; 2] = serde_json::from_value(v["ups"].clone()).expect("ups");
    let (ua, ub) = (Vector3::from(ua), Vector3::from(ub));
    let camera = |name: &str| {
        let text = std::fs::read_to_string(format!("assets/sample/{name}.pose.txt")).unwrap();
        let n: Vec<f64> = text
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        let m: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| n[4 * r + c]));
        Pose::from_matrix4(&m).unwrap()
    };
    let truth = Pose::between_cameras(&camera("frame-000010"), &camera("frame-000050"));
    assert!(degrees_between(&(truth.r * ua), &ub) < 6.0);
    assert!(
        degrees_between(&ub, &-Vector3::y()) > 15.0,
        "the camera's up is not the room's"
    );
    for h in v["hypotheses"].as_array().unwrap() {
        let m: [[f64; 4]; 4] = serde_json::from_value(h["pose"]["matrix"].clone()).unwrap();
        let r = Pose::from_matrix4(&m).unwrap().r;
        let tol = relpose::pipeline::UP_TOLERANCE_DEG;
        assert!(degrees_between(&(r * ua), &ub) <= tol + 1e-6, "{h}");
    }
    let ply_bytes = std::fs::read(&ply).unwrap();
    let header_end = ply_bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = String::from_utf8_lossy(&ply_bytes[..header_end]);
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(count > 1000, "{header}");
    // x, y, z as f32 and three colour bytes per point.
    assert_eq!(ply_bytes.len() - header_end, 15 * count);
    // The steps picture: a label column (150 px) beside the panoramas (4 faces of 64 px,
    // twice), its rows and colours named in words: light text pixels in the column.
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.width(), 150 + 2 * 4 * 64 + 8);
    let text_pixels = (0..img.height())
        .flat_map(|y| (0..150).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|c| *c > 180))
        .count();
    assert!(
        text_pixels > 500,
        "no labels: {text_pixels} light pixels in the label column"
    );
    // --ply draws the clouds beside it: from above and from the front.
    let views = image::open(dir.join("a.png")).unwrap().to_rgb8();
    assert_eq!(views.width() % 2, 0);
    assert!(
        views.pixels().any(|p| p.0[0] as i32 > p.0[2] as i32 + 60),
        "no orange (A) in the overlay"
    );
    assert!(
        views.pixels().any(|p| p.0[2] as i32 > p.0[0] as i32 + 60),
        "no blue (B) in the overlay"
    );
    // The steps' picture may not be where --ply draws.
    let out = relpose(&[
        "align",
        "assets/sample/frame-000010",
        "assets/sample/frame-000050",
        "--ply",
        ply.to_str().unwrap(),
        "--ply-png",
        "--png",
        dir.join("a.png").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--ply-png's picture") && err.contains("same file"),
        "{err}"
    );
    // An up tolerance that is no angle is refused before anything runs.
    for bad in ["0", "nan", "200"] {
        let out = relpose(&[
            "align",
            "assets/sample/frame-000010",
            "assets/sample/frame-000050",
            &format!("--up-tolerance={bad}"),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--up-tolerance"),
            "{err}"
        );
    }
    // Without the up check there are no ups.
    let out = relpose(&[
        "align",
        "assets/sample/frame-000010",
        "assets/sample/frame-000050",
        "--no-up",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["ups"].is_null());
    // A bad side names its file.
    let out = relpose(&["align", "assets/sample/frame-000010", "assets/sample/nope"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nope"), "{err}");
}

#[test]
fn batch_and_table_commands_on_the_sample_pair() {
    let dir = scratch("batch_cli");
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let pose_a = relpose::scan::load_7scenes(&sample.join("frame-000010")).unwrap();
    let pose_b = relpose::scan::load_7scenes(&sample.join("frame-000050")).unwrap();
    let truth = Pose::between_cameras(
        &pose_a.camera_to_world.unwrap(),
        &pose_b.camera_to_world.unwrap(),
    );
    let list = dir.join("pairs.jsonl");
    let good = serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050"),
        "pose": truth, "bucket": "[0.1,0.5)", "id": "sample"});
    std::fs::write(
        &list,
        format!(
            "{good}\n{}\n",
            serde_json::json!({"a": sample.join("frame-000010"), "b": "no-such-frame"})
        ),
    )
    .unwrap();
    let out = dir.join("results.jsonl");
    let run = relpose(&[
        "batch",
        list.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        run.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let got = json_lines(&out);
    assert_eq!(got.len(), 2);
    assert_eq!(got[0]["id"], "sample");
    assert!(got[0]["rot_err"].is_number() && got[0]["confidence"].is_number());
    assert!(got[1]["error"].as_str().unwrap().contains("no-such-frame"));
    let json = dir.join("table.json");
    let table = relpose(&[
        "eval",
        "table",
        out.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(
        table.status.success() && text.contains("[0.1,0.5)") && text.contains("1 failed"),
        "{text}"
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows["rows"][1]["pairs"], 1);
}

#[test]
fn parameter_files_are_validated_when_read() {
    let dir = scratch("params");
    let good = relpose::pipeline::shipped::params().unwrap();
    let text = serde_json::to_value(&good).unwrap();
    for (path, value) in [
        ("/matcher/spectral/power/check_every", serde_json::json!(0)),
        (
            "/matcher/fit/alternations",
            serde_json::json!(1_000_000_000u64),
        ),
        ("/matcher/consistency/steps", serde_json::json!([])),
        ("/matcher/keypoints/max_keypoints", serde_json::json!(0)),
        ("/matcher/spectral/delta", serde_json::json!(-1.0)),
    ] {
        let mut v = text.clone();
        *v.pointer_mut(path).unwrap() = value;
        let file = dir.join("bad.json");
        std::fs::write(&file, v.to_string()).unwrap();
        let e = relpose::pipeline::PipelineParams::read(&file)
            .unwrap_err()
            .to_string();
        let key = path.rsplit('/').next().unwrap();
        assert!(e.contains("bad.json") && e.contains(key), "{path}: {e}");
    }
    // A misspelt or misplaced key is refused, not silently replaced by a default: here the
    // flat layout of the matcher that predates its named parts.
    let mut v = text.clone();
    v["matcher"]["fit"]["delta"] = serde_json::json!(50.0);
    let file = dir.join("misplaced.json");
    std::fs::write(&file, v.to_string()).unwrap();
    let e = relpose::pipeline::PipelineParams::read(&file)
        .unwrap_err()
        .to_string();
    assert!(e.contains("misplaced.json") && e.contains("delta"), "{e}");
    // A matcher built in code is checked too before it runs.
    let mut m = good.matcher.clone();
    m.spectral.power.check_every = 0;
    let (va, vb, _) = two_views(&mut Rng::new(1), 16);
    let map = |v: &View| {
        feature_map(
            &Scan::from_view(v, None, "v".into()),
            None,
            Descriptors::ColorSemantic,
        )
    };
    let e = relpose::pose::estimate(Compute::Cpu, &map(&va), &map(&vb), &m, 0).unwrap_err();
    assert!(e.to_string().contains("check_every"), "{e}");
    // The CLI says which file.
    let mut v = text.clone();
    *v.pointer_mut("/matcher/spectral/power/check_every")
        .unwrap() = serde_json::json!(0);
    let file = dir.join("zero.json");
    std::fs::write(&file, v.to_string()).unwrap();
    let out = relpose(&[
        "align",
        "assets/sample/frame-000010",
        "assets/sample/frame-000050",
        "--params",
        file.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("zero.json"), "{err}");
}

#[test]
fn a_batch_killed_mid_run_loses_at_most_the_pair_in_flight() {
    let dir = scratch("batch_kill");
    let sample = std::fs::canonicalize("assets/sample").unwrap();
    let list = dir.join("pairs.jsonl");
    let pairs = 4;
    let text: String = (0..pairs)
        .map(|k| {
            format!(
                "{}\n",
                serde_json::json!({"a": sample.join("frame-000010"), "b": sample.join("frame-000050"), "id": k})
            )
        })
        .collect();
    std::fs::write(&list, text).unwrap();
    let out = dir.join("results.jsonl");
    let args = [
        "batch",
        list.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "1",
        "--no-refine",
    ];
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill it as soon as the first pair is written (SIGKILL: no clean-up runs).
    let start = std::time::Instant::now();
    loop {
        let written = std::fs::read_to_string(&out).unwrap_or_default();
        if written.lines().count() >= 1 || start.elapsed().as_secs() > 300 {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("batch ended before the kill: {status}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = std::fs::read_to_string(&out).unwrap().lines().count();
    assert!(
        (1..pairs).contains(&before),
        "{before} pairs written before the kill"
    );
    let rerun = relpose(&args);
    assert!(
        rerun.status.success(),
        "{}",
        String::from_utf8_lossy(&rerun.stderr)
    );
    let got = json_lines(&out);
    let mut ids: Vec<u64> = got.iter().map(|v| v["id"].as_u64().unwrap()).collect();
    ids.sort();
    assert_eq!(
        ids,
        (0..pairs as u64).collect::<Vec<_>>(),
        "every pair exactly once"
    );
    assert!(got.iter().all(|v| v.get("estimate").is_some()));
}

/// `relpose pairs` on a folder of the two sample frames and a copy of one: three pairs, the
/// copy at full overlap with the identity, paths relative to the list that batch can follow.
#[test]
fn pairs_of_a_frame_folder_are_sorted_into_buckets_with_their_ground_truth() {
    let dir = scratch("frame_pairs");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for f in std::fs::read_dir("assets/sample").unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, frames.join(f.file_name().unwrap())).unwrap();
    }
    for ext in ["color.jpg", "depth.png", "pose.txt"] {
        std::fs::copy(
            frames.join(format!("frame-000010.{ext}")),
            frames.join(format!("frame-000011.{ext}")),
        )
        .unwrap();
    }
    let found = folder_pairs(&frames, None).unwrap();
    assert_eq!((found.pairs.len(), found.frames, found.left_out), (3, 3, 0));
    let copy = found
        .pairs
        .iter()
        .find(|p| p.b.name == "frame-000011")
        .unwrap();
    assert!(
        copy.overlap > 0.99 && copy.bucket == relpose::geom::Bucket::High,
        "{}",
        copy.overlap
    );
    assert!(relpose::geom::rotation_error_deg(&copy.pose, &relpose::Pose::identity()) < 1e-6);
    // Two frames of three: the first and the last.
    let thinned =
        relpose::pipeline::pairs::frame_pairs(&frames, 10, 0, 2, Default::default(), |_, _| {})
            .unwrap();
    assert_eq!(pair_names(&thinned), [("frame-000010", "frame-000050")]);
    // The list lives in another folder; its paths lead back to the frames.
    let list = dir.join("lists").join("pairs.jsonl");
    std::fs::create_dir_all(list.parent().unwrap()).unwrap();
    let out = relpose(&[
        "pairs",
        frames.to_str().unwrap(),
        "--per-bucket",
        "1",
        "--out",
        list.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&list).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // At most one per bucket; the copy's pair and the real pair fall in different buckets or
    // the same, but never more than one each.
    let mut buckets: Vec<&str> = lines
        .iter()
        .map(|l| l["bucket"].as_str().unwrap())
        .collect();
    buckets.sort();
    buckets.dedup();
    assert_eq!(buckets.len(), lines.len());
    for l in &lines {
        for side in ["a", "b"] {
            let stem = list.parent().unwrap().join(l[side].as_str().unwrap());
            assert!(
                stem.with_file_name(format!(
                    "{}.depth.png",
                    stem.file_name().unwrap().to_string_lossy()
                ))
                .exists(),
                "{stem:?}"
            );
        }
        relpose::pipeline::batch::pose_from_json(&l["pose"]).unwrap();
    }
    // A folder with one frame, and a frame without its pose, are errors that say so.
    let lonely = dir.join("lonely");
    std::fs::create_dir_all(&lonely).unwrap();
    for ext in ["color.jpg", "depth.png", "pose.txt"] {
        std::fs::copy(
            frames.join(format!("frame-000010.{ext}")),
            lonely.join(format!("frame-000010.{ext}")),
        )
        .unwrap();
    }
    std::fs::copy(
        frames.join("camera-intrinsics.txt"),
        lonely.join("camera-intrinsics.txt"),
    )
    .unwrap();
    let e = folder_pairs(&lonely, None).unwrap_err().to_string();
    assert!(e.contains("lonely") && e.contains("a pair needs 2"), "{e}");
    std::fs::remove_file(frames.join("frame-000050.pose.txt")).unwrap();
    let e = folder_pairs(&frames, None).unwrap_err().to_string();
    assert!(e.contains("frame-000050"), "{e}");
}

/// The frames' names of each pair, in the list's order.
fn pair_names(found: &relpose::pipeline::pairs::FolderPairs) -> Vec<(&str, &str)> {
    found
        .pairs
        .iter()
        .map(|p| (p.a.name.as_str(), p.b.name.as_str()))
        .collect()
}

/// Up to 10 pairs per bucket of a folder's frames (all of them, up to the default count).
fn folder_pairs(
    dir: &std::path::Path,
    intrinsics: Option<relpose::geom::Intrinsics>,
) -> relpose::Result<relpose::pipeline::pairs::FolderPairs> {
    use relpose::pipeline::pairs::{DEFAULT_FRAMES, frame_pairs};
    let camera = relpose::pipeline::pairs::TumCamera {
        intrinsics,
        distortion: None,
    };
    frame_pairs(dir, 10, 0, DEFAULT_FRAMES, camera, |_, _| {})
}

/// `relpose pairs` on a TUM sequence made of the sample frames: the same pose and overlap as
/// the sample's 7-Scenes folder gives, a copied frame at full overlap, a frame that the ground
/// truth does not cover left out and counted, and entries that batch loads.
#[test]
fn pairs_of_a_tum_sequence_agree_with_the_same_frames_in_7_scenes_layout() {
    let dir = scratch("tum_pairs");
    let seq = dir.join("seq");
    std::fs::create_dir_all(seq.join("rgb")).unwrap();
    std::fs::create_dir_all(seq.join("depth")).unwrap();
    let (mut rgb, mut depth, mut truth) = (String::new(), String::new(), String::new());
    // (time, sample frame, depth image's delay, ground truth); the third is a copy of the
    // first, the fourth has no ground truth, the fifth no depth image within 20 ms.
    let entries = [
        (1.0, "frame-000010", 0.005, true),
        (2.0, "frame-000050", 0.005, true),
        (3.0, "frame-000010", 0.005, true),
        (9.0, "frame-000050", 0.005, false),
        (12.0, "frame-000050", 0.5, true),
    ];
    for (t, frame, delay, posed) in entries {
        let sample = std::path::Path::new("assets/sample");
        image::open(sample.join(format!("{frame}.color.jpg")))
            .unwrap()
            .save(seq.join(format!("rgb/{t:.3}.png")))
            .unwrap();
        // TUM stores 5000 units per metre where 7-Scenes stores millimetres (65535: none).
        let mm = image::open(sample.join(format!("{frame}.depth.png")))
            .unwrap()
            .into_luma16();
        image::ImageBuffer::from_fn(mm.width(), mm.height(), |x, y| {
            let v = mm.get_pixel(x, y)[0];
            image::Luma([if v == 65535 { 0 } else { v * 5 }])
        })
        .save(seq.join(format!("depth/{t:.3}.png")))
        .unwrap();
        rgb.push_str(&format!("{t:.3} rgb/{t:.3}.png\n"));
        depth.push_str(&format!("{:.3} depth/{t:.3}.png\n", t + delay));
        if posed {
            let m: Vec<f64> = std::fs::read_to_string(sample.join(format!("{frame}.pose.txt")))
                .unwrap()
                .split_whitespace()
                .map(|w| w.parse().unwrap())
                .collect();
            let r = nalgebra::Matrix3::from_fn(|i, j| m[4 * i + j]);
            let q = nalgebra::UnitQuaternion::from_matrix(&r);
            truth.push_str(&format!(
                "{:.3} {} {} {} {} {} {} {}\n",
                t + 0.001,
                m[3],
                m[7],
                m[11],
                q.i,
                q.j,
                q.k,
                q.w
            ));
        }
    }
    std::fs::write(seq.join("rgb.txt"), format!("# colour\n{rgb}")).unwrap();
    std::fs::write(seq.join("depth.txt"), depth).unwrap();
    std::fs::write(seq.join("groundtruth.txt"), truth).unwrap();
    let k = relpose::geom::Intrinsics {
        fx: 585.0,
        fy: 585.0,
        cx: 320.0,
        cy: 240.0,
    };
    let seven = folder_pairs(std::path::Path::new("assets/sample"), None).unwrap();
    let tum = folder_pairs(&seq, Some(k)).unwrap();
    assert_eq!((seven.pairs.len(), seven.frames), (1, 2));
    assert_eq!((tum.pairs.len(), tum.frames, tum.left_out), (3, 3, 2));
    let same = tum
        .pairs
        .iter()
        .find(|p| (p.a.name.as_str(), p.b.name.as_str()) == ("1.000", "2.000"))
        .unwrap();
    let want = &seven.pairs[0];
    assert!(
        (same.overlap - want.overlap).abs() < 1e-3,
        "{} vs {}",
        same.overlap,
        want.overlap
    );
    assert!(relpose::geom::rotation_error_deg(&same.pose, &want.pose) < 1e-3);
    assert!((same.pose.t - want.pose.t).norm() < 1e-6);
    let copy = tum
        .pairs
        .iter()
        .find(|p| (p.a.name.as_str(), p.b.name.as_str()) == ("1.000", "3.000"))
        .unwrap();
    assert!(copy.overlap > 0.99, "{}", copy.overlap);
    assert!(relpose::geom::rotation_error_deg(&copy.pose, &relpose::Pose::identity()) < 1e-4);
    // Through the command line: entries that batch can load, named relative to the list.
    let list = dir.join("lists").join("pairs.jsonl");
    std::fs::create_dir_all(list.parent().unwrap()).unwrap();
    let out = relpose_ok(&[
        "pairs",
        seq.to_str().unwrap(),
        "--intrinsics",
        "585,585,320,240",
        "--out",
        list.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("2 frames left out"), "{stdout}");
    let lines = json_lines(&list);
    assert_eq!(lines.len(), 3);
    for l in &lines {
        for side in ["a", "b"] {
            let spec = l[side].as_str().unwrap();
            assert!(
                spec.starts_with("tum=../seq,index=")
                    && spec.ends_with(",intrinsics=585:585:320:240"),
                "{spec}"
            );
            match ScanSpec::parse(spec, list.parent().unwrap()).unwrap() {
                ScanSpec::Frame(source) => {
                    assert!(source.load().unwrap().camera_to_world.is_some(), "{spec}")
                }
                other => panic!("{spec} read as {other:?}"),
            }
        }
    }
    // A lens: the list's scans carry its coefficients (colons for the intrinsics too) and
    // load undistorted; a coefficient that is not a number is named.
    relpose_ok(&[
        "pairs",
        seq.to_str().unwrap(),
        "--intrinsics",
        "585:585:320:240",
        "--dist",
        "0.01:0:0:0:0",
        "--out",
        list.to_str().unwrap(),
    ]);
    for l in json_lines(&list) {
        let spec = l["a"].as_str().unwrap();
        assert!(
            spec.ends_with(",intrinsics=585:585:320:240,dist=0.01:0:0:0:0"),
            "{spec}"
        );
        match ScanSpec::parse(spec, list.parent().unwrap()).unwrap() {
            ScanSpec::Frame(source) => assert!(source.load().is_ok(), "{spec}"),
            other => panic!("{spec} read as {other:?}"),
        }
    }
    let out = relpose(&[
        "pairs",
        seq.to_str().unwrap(),
        "--dist",
        "0:x:0:0:0",
        "--out",
        list.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("k2 `x` is not a number"),
        "{err}"
    );
    // Two frames wanted: the first and the last of those with a depth image and a pose.
    let thinned = relpose::pipeline::pairs::frame_pairs(
        &seq,
        10,
        0,
        2,
        relpose::pipeline::pairs::TumCamera {
            intrinsics: Some(k),
            distortion: None,
        },
        |_, _| {},
    )
    .unwrap();
    assert_eq!(pair_names(&thinned), [("1.000", "3.000")]);
    // A folder that a scan string cannot name is refused before anything is read.
    let comma = dir.join("a,b");
    std::fs::create_dir_all(&comma).unwrap();
    std::fs::write(comma.join("rgb.txt"), "").unwrap();
    let out = relpose(&[
        "pairs",
        comma.to_str().unwrap(),
        "--out",
        list.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("rename it"), "{err}");
    // A pose without a rotation (a zero quaternion) names the file and the time.
    let good = std::fs::read_to_string(seq.join("groundtruth.txt")).unwrap();
    let zeroed: String = good
        .lines()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            format!("{} {} {} {} 0 0 0 0\n", w[0], w[1], w[2], w[3])
        })
        .collect();
    std::fs::write(seq.join("groundtruth.txt"), zeroed).unwrap();
    let e = folder_pairs(&seq, Some(k)).unwrap_err().to_string();
    assert!(
        e.contains("groundtruth.txt") && e.contains("pose at") && e.contains("no direction"),
        "{e}"
    );
    std::fs::write(seq.join("groundtruth.txt"), good).unwrap();
    // Without ground truth there are no pairs.
    std::fs::rename(seq.join("groundtruth.txt"), seq.join("truth.txt")).unwrap();
    let e = folder_pairs(&seq, Some(k)).unwrap_err().to_string();
    assert!(
        e.contains("groundtruth.txt") && e.contains("missing"),
        "{e}"
    );
    // A 7-Scenes folder has its own intrinsics.
    let e = folder_pairs(std::path::Path::new("assets/sample"), Some(k))
        .unwrap_err()
        .to_string();
    assert!(e.contains("camera-intrinsics.txt"), "{e}");
}

/// A view from a camera tilted by `tilt_deg` about its own x axis, with the room's up in its
/// camera frame.
fn tilted_view(rng: &mut Rng, size: u32, tilt_deg: f64) -> (View, Vector3<f64>) {
    let room = Room::generate(rng.next_u64());
    let upright = sample_cameras(&room, 1, rng)[0];
    let tilt = Pose::from_axis_angle(Vector3::x(), tilt_deg.to_radians(), Vector3::zeros());
    let camera = Pose::new(upright.r * tilt.r, upright.t);
    (
        render_cpu(&room, size, &camera),
        camera.r.transpose() * Vector3::y(),
    )
}

fn degrees_between(x: &Vector3<f64>, y: &Vector3<f64>) -> f64 {
    x.normalize()
        .dot(&y.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// A scan's up is read from its surfaces, not from the camera: from a coarse up off by the
/// camera's tilt (what a network trained on upright cameras would give: the camera's own up),
/// the observed floors and walls take it back to the room's.
#[test]
fn a_scans_up_is_read_from_its_surfaces_not_from_the_camera() {
    use relpose::pipeline::gravity::{coarse_up, refine_up, scan_up};
    let (mut rng, seed) = Rng::for_test("pipeline_up_level");
    for tilt in [0.0, 20.0, -30.0] {
        let (v, truth) = tilted_view(&mut rng, 32, tilt);
        let scan = Scan::from_view(&v, None, "tilted".into());
        let c = perfect_completion(&v);
        let coarse = coarse_up(&scan, &c).expect("the room has a floor");
        assert!(degrees_between(&coarse, &truth) < 5.0, "seed {seed}");
        let up = scan_up(&scan, &c).expect("an up");
        assert!(
            degrees_between(&up, &truth) < 3.0,
            "seed {seed}, tilt {tilt}"
        );
        let camera_up = -Vector3::y();
        assert!((degrees_between(&camera_up, &truth) - tilt.abs()).abs() < 8.0);
        let refined = refine_up(&scan, camera_up).expect("an up");
        assert!(
            degrees_between(&refined, &truth) < 3.0,
            "seed {seed}, tilt {tilt}: {:.1}° off",
            degrees_between(&refined, &truth)
        );
    }
    // A scan without observed normals gives none.
    let (v, _) = tilted_view(&mut rng, 32, 0.0);
    let mut scan = Scan::from_view(&v, None, "bare".into());
    let c = perfect_completion(&v);
    scan.normal.iter_mut().for_each(|n| *n = [0.0; 3]);
    assert!(scan_up(&scan, &c).is_none());
}

/// The identity is a hypothesis like the matcher's answers, scored the same way: with a
/// matcher that can find nothing (too few keypoints) and no geometric matches it is the only
/// answer, and a confident one for a scan aligned with itself; turned off, nothing is left.
#[test]
fn the_identity_is_kept_as_a_hypothesis_unless_turned_off() {
    let mut rng = rng("pipeline_identity");
    let net = tiny_completer_net(&mut rng);
    let (va, _, _) = two_views(&mut rng, 32);
    let a = Scan::from_view(&va, None, "a".into());
    let mut blind = Matcher::default();
    blind.keypoints.max_keypoints = 1;
    blind.keypoints.random_keypoints = 0;
    let mut al = aligner(&net, blind, Compute::Cpu);
    al.options.refine = None;
    al.options.geometric = None;
    let r = al.align(&a, &a).unwrap();
    assert!(r.steps.iter().all(|s| s.failure.is_some()));
    assert_eq!(r.hypotheses.len(), 1);
    assert_eq!(r.hypotheses[0].source, "identity");
    assert!(r.confidence > 0.5, "{}", r.confidence);
    al.options.identity_hypothesis = false;
    let r = al.align(&a, &a).unwrap();
    assert!(r.hypotheses.is_empty() && r.confidence == 0.0);
}

/// A real frame's keypoints come from its own image at the sensor's resolution: far more than
/// the face's DoG finds in the window, each a face-1 pixel with depth, once; and the matcher
/// takes them in place of the face's DoG.
#[test]
fn real_frames_carry_keypoints_found_at_the_sensors_resolution() {
    let frame =
        relpose::scan::load_7scenes(std::path::Path::new("assets/sample/frame-000010")).unwrap();
    let scan = Scan::from_frame(&frame, 64, Compute::Cpu).unwrap();
    let (s, w) = (64usize, 256usize);
    assert!(scan.keypoints.len() >= 50, "{}", scan.keypoints.len());
    let mut unique = scan.keypoints.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), scan.keypoints.len());
    for &k in &scan.keypoints {
        let k = k as usize;
        assert!((k % w) / s == 1 && scan.depth[k] > 0.0 && scan.mask[k] == 1);
    }
    let map = feature_map(&scan, None, Descriptors::ColorSemantic);
    let m = relpose::pose::KeypointParams {
        random_keypoints: 0,
        ..Default::default()
    };
    let keys = m.detect(Compute::Cpu, &map, &mut Rng::new(1)).unwrap();
    let mut want: Vec<usize> = scan
        .keypoints
        .iter()
        .take(m.max_keypoints)
        .map(|&k| k as usize)
        .collect();
    want.sort_unstable();
    assert_eq!(keys, want);
    // The face's own DoG, at 64 px, finds a handful in the same window.
    let mut plain = map.clone();
    plain.sensor_keypoints.clear();
    let face = m.detect(Compute::Cpu, &plain, &mut Rng::new(1)).unwrap();
    assert!(
        face.len() * 5 < keys.len(),
        "{} vs {}",
        face.len(),
        keys.len()
    );
    // A synthetic view of the whole face has none: its face DoG is at full resolution.
    let (va, _, _) = two_views(&mut rng("sensor_keys"), 16);
    assert!(Scan::from_view(&va, None, "v".into()).keypoints.is_empty());
}

/// A sensor frame of the given depth (0 = no reading) and one flat grey, 160 x 120 at focal 100.
fn flat_grey_frame(depth: impl Fn(usize, usize) -> f32) -> relpose::scan::Frame {
    let (width, height) = (160, 120);
    relpose::scan::Frame {
        width,
        height,
        intrinsics: relpose::geom::Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 79.5,
            cy: 59.5,
        },
        depth: (0..width * height)
            .map(|i| depth(i % width, i / width))
            .collect(),
        color: vec![[128, 128, 128]; width * height],
        camera_to_world: None,
        source: "flat grey".into(),
    }
}

/// Keypoints come from the depth too: a box in front of a wall, in one flat grey, has no
/// colour keypoints but depth keypoints on the box's outline; a slanted wall full of holes in
/// the same grey has none (the holes are filled before the DoG, so they do not fire).
#[test]
fn sensor_keypoints_come_from_depth_as_well_as_colour() {
    let (s, w) = (64usize, 256usize);
    let boxed = flat_grey_frame(|u, v| {
        if (60..100).contains(&u) && (40..75).contains(&v) {
            1.5
        } else {
            2.5
        }
    });
    let scan = Scan::from_frame(&boxed, 64, Compute::Cpu).unwrap();
    assert!(scan.keypoints.len() >= 4, "{:?}", scan.keypoints);
    for &k in &scan.keypoints {
        let (x, y) = ((k as usize % w) as i64, (k as usize / w) as i64);
        assert_eq!(x as usize / s, 1);
        // Within 3 face pixels of the box's outline: both depths are near.
        let near: Vec<f32> = (-3i64..=3)
            .flat_map(|dy| (-3i64..=3).map(move |dx| (x + dx, y + dy)))
            .filter(|&(u, v)| (0..w as i64).contains(&u) && (0..s as i64).contains(&v))
            .map(|(u, v)| scan.depth[v as usize * w + u as usize])
            .filter(|&d| d > 0.0)
            .collect();
        assert!(
            near.iter().any(|&d| d < 2.0) && near.iter().any(|&d| d > 2.0),
            "keypoint {k} is not on the box's outline"
        );
    }
    let mut rng = rng("depth_holes");
    let holes: Vec<bool> = (0..160 * 120).map(|_| rng.f64() < 0.1).collect();
    let holed = flat_grey_frame(|u, v| {
        let blob = (u as i64 - 40).pow(2) + (v as i64 - 60).pow(2) < 64;
        if holes[v * 160 + u] || blob {
            0.0
        } else {
            2.0 + 0.01 * u as f32
        }
    });
    let scan = Scan::from_frame(&holed, 64, Compute::Cpu).unwrap();
    assert!(scan.keypoints.is_empty(), "{:?}", scan.keypoints);
}

/// Pairs where a scan sees only a window of its front face go to the window model: its
/// network, matcher and descriptors; pairs of whole faces keep the first.
#[test]
fn sensor_windows_are_aligned_with_the_window_model() {
    use relpose::pipeline::{Model, PipelineParams, Window, observed_share};
    let mut rng = rng("window_model");
    let net = tiny_completer_net(&mut rng);
    let other = tiny_completer_net(&mut rng);
    let (va, _, _) = two_views(&mut rng, 32);
    let whole = Scan::from_view(&va, None, "whole".into());
    // A window of the middle half of the face's width and height: a quarter of its pixels.
    let mut window = whole.clone();
    let (s, w) = (32usize, 128usize);
    for y in 0..s {
        for x in 0..s {
            if !(8..24).contains(&x) || !(8..24).contains(&y) {
                let i = y * w + s + x;
                window.mask[i] = 0;
                window.depth[i] = 0.0;
            }
        }
    }
    assert_eq!(observed_share(&whole), 1.0);
    assert_eq!(observed_share(&window), 0.25);
    let mut blind = Matcher::default();
    blind.keypoints.max_keypoints = 1;
    blind.keypoints.random_keypoints = 0;
    let mut al = aligner(&net, Matcher::default(), Compute::Cpu);
    al.options.refine = None;
    let mut window_params = PipelineParams::of_matcher(blind);
    window_params.descriptors = Descriptors::Learned;
    // A curve of its own, far from the first model's, to tell which one answered.
    window_params.calibration = Some(Calibration {
        offset: -3.0,
        slope: 0.1,
        pairs: 1,
    });
    al.window = Some(Window {
        model: Model::new(Completer::candle(&other), window_params),
        below_share: 0.8,
    });
    al.model.params.calibration = Some(Calibration {
        offset: 3.0,
        slope: 0.1,
        pairs: 1,
    });
    let window_model = &al.window.as_ref().unwrap().model;
    for (a, b, windowed) in [
        (&whole, &whole, false),
        (&window, &whole, true),
        (&whole, &window, true),
    ] {
        let chosen = al.model_for(a, b);
        assert_eq!(std::ptr::eq(chosen, window_model), windowed);
        let expected = if windowed { window_model } else { &al.model };
        assert_eq!(chosen.params, expected.params);
        assert_eq!(
            chosen.params.descriptors,
            if windowed {
                Descriptors::Learned
            } else {
                Descriptors::default()
            }
        );
    }
    // The window's matcher is the one that runs: it finds too few keypoints to match.
    let r = al.align(&window, &whole).unwrap();
    assert!(r.steps.iter().all(|s| s.failure.is_some()));
    let p = window_model
        .params
        .calibration
        .unwrap()
        .probability(r.confidence);
    assert_eq!(r.probability, Some(p));
    let r = al.align(&whole, &whole).unwrap();
    assert!(r.steps.iter().all(|s| s.failure.is_none()));
    let p = al
        .model
        .params
        .calibration
        .unwrap()
        .probability(r.confidence);
    assert_eq!(r.probability, Some(p));
    assert!(
        p > 0.9
            && window_model
                .params
                .calibration
                .unwrap()
                .probability(r.confidence)
                < 0.1
    );
}

/// `Aligner::shipped` is the aligner `relpose align` uses by default: the whole-face model with
/// its own parameters, and the sensor model with the sensor parameters for windows.
#[test]
fn shipped_models_build_the_default_aligner() {
    use relpose::pipeline::shipped;
    let aligner = Aligner::shipped(Some(gpu())).unwrap();
    let (params, sensor) = (
        shipped::params().unwrap(),
        shipped::sensor_params().unwrap(),
    );
    assert_eq!(aligner.model.params, params);
    assert_eq!(aligner.face_size(), 64);
    let window = aligner
        .window
        .as_ref()
        .expect("the sensor model for windows");
    assert_eq!(window.below_share, shipped::SENSOR_BELOW_SHARE);
    assert_eq!(window.model.params, sensor);
    // Both answer by the agreement score: the fitted choice for whole faces is an option
    // (assets/model/README.md, "Choosing among the refined hypotheses").
    assert!(aligner.model.params.selection.is_none() && params.selection.is_none());
    assert!(window.model.params.selection.is_none() && sensor.selection.is_none());
}

/// The optional whole-face parameters with a fitted choice read back whole: the shipped
/// matcher, a choice over this build's evidence and a calibration of its shares.
#[test]
fn the_whole_face_choice_file_reads_with_its_calibration() {
    use relpose::pipeline::{PipelineParams, select::EVIDENCE, shipped};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets/model/pipeline-small64-select.json");
    let p = PipelineParams::read(&path).unwrap();
    let shipped = shipped::params().unwrap();
    assert_eq!(p.matcher, shipped.matcher);
    assert_eq!(p.descriptors, shipped.descriptors);
    let s = p.selection.expect("a fitted choice");
    // Fitted before the ups' tilt joined the evidence: it reads the 19 values before it.
    assert_eq!(
        s.features,
        EVIDENCE[..19]
            .iter()
            .map(|e| e.to_string())
            .collect::<Vec<_>>()
    );
    assert_eq!(s.pairs, 300);
    let c = p.calibration.expect("a calibration of the choice's shares");
    assert!(c.pairs == 300 && c.probability(0.5) > c.probability(0.1));
}

/// `relpose calibrate` fits the curve to (confidence, rot_err < 10°) of the `ours` lines, skips
/// other methods and failed pairs, names the file of a line without ground truth, and writes
/// parameters that `--params` reads back with the calibration in them.
#[test]
fn calibrate_fits_results_into_parameters() {
    use relpose::pipeline::{PipelineParams, calibrate::read_samples};
    let dir = scratch("calibrate");
    let results = dir.join("results.jsonl");
    let mut lines = String::new();
    let mut rng = rng("calibrate");
    for i in 0..60 {
        let c = rng.range(0.0, 0.5);
        let right = rng.range(0.0, 0.6) < c;
        let err = if right { 2.0 } else { 95.0 };
        lines += &format!(
            "{{\"method\": \"ours\", \"confidence\": {c}, \"rot_err\": {err}, \"line\": {i}}}\n"
        );
    }
    lines += "{\"method\": \"identity\", \"confidence\": 0.0, \"rot_err\": 3.0}\n";
    lines += "{\"a\": \"x\", \"b\": \"y\", \"error\": \"missing file\"}\n";
    std::fs::write(&results, &lines).unwrap();
    assert_eq!(read_samples(&results).unwrap().len(), 60);
    let out = dir.join("params.json");
    relpose_ok(&[
        "calibrate",
        results.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let p = PipelineParams::read(&out).unwrap();
    let c = p.calibration.expect("a calibration");
    assert_eq!(c.pairs, 60);
    assert!(c.slope > 0.0 && c.probability(0.45) > c.probability(0.05));
    // The rest is the shipped whole-face model's parameters.
    assert_eq!(
        p.matcher,
        relpose::pipeline::shipped::params().unwrap().matcher
    );
    // A fallback fitted on the earlier probabilities is left out, and that is said.
    let mut with_fallback = p.clone();
    with_fallback.fallback = Some(relpose::pipeline::Fallback {
        below: 0.2,
        probability: 0.05,
        pairs: 9,
    });
    let given = dir.join("given.json");
    std::fs::write(&given, serde_json::to_string(&with_fallback).unwrap()).unwrap();
    let again = dir.join("again.json");
    let said = relpose_ok(&[
        "calibrate",
        results.to_str().unwrap(),
        "--params",
        given.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&said.stdout).contains("fallback, fitted on the earlier"));
    assert_eq!(PipelineParams::read(&again).unwrap().fallback, None);

    // A line without ground truth is an error that names the file.
    std::fs::write(&results, "{\"method\": \"ours\", \"confidence\": 0.2}\n").unwrap();
    let e = read_samples(&results).unwrap_err().to_string();
    assert!(e.contains("results.jsonl") && e.contains("rot_err"), "{e}");
    // A calibration that trusts lower confidences more is refused when read.
    let bad = std::fs::read_to_string(&out)
        .unwrap()
        .replace(&format!("\"slope\": {}", c.slope), "\"slope\": -1.0");
    std::fs::write(&out, bad).unwrap();
    assert!(PipelineParams::read(&out).is_err());
}

/// The observed-agreement confidence pools both directions: agreement over hits, 0 without hits.
#[test]
fn the_observed_agreement_is_agreement_over_hits_of_both_directions() {
    use relpose::pipeline::{observed_agreement, select::OneWay};
    let one = |hits, agreement| OneWay {
        observed_hits: hits,
        observed_agreement: agreement,
        ..OneWay::default()
    };
    // Pooled, not the mean of the two ratios (that would be 0.375).
    assert_eq!(observed_agreement(&one(0.5, 0.375), &one(0.25, 0.0)), 0.5);
    assert_eq!(observed_agreement(&one(0.25, 0.0), &one(0.5, 0.375)), 0.5);
    // Hits in one direction only.
    assert_eq!(observed_agreement(&one(0.5, 0.125), &one(0.0, 0.0)), 0.25);
    // Nothing lands on an observed surface: nothing corroborates the answer.
    assert_eq!(observed_agreement(&one(0.0, 0.0), &one(0.0, 0.0)), 0.0);
    assert_eq!(observed_agreement(&one(0.5, 0.5), &one(0.5, 0.5)), 1.0);
}

/// A parameter file names its confidence kind; older files mean the margin, unknown kinds are
/// an error that names the file.
#[test]
fn the_confidence_kind_is_read_from_parameter_files() {
    use relpose::pipeline::{PipelineParams, shipped};
    let dir = scratch("confidence_kind");
    // The whole-face model's file asks for the observed agreement, the sensor model's for
    // the margin (it says nothing).
    assert_eq!(
        shipped::params().unwrap().confidence,
        ConfidenceKind::ObservedAgreement
    );
    assert_eq!(
        shipped::sensor_params().unwrap().confidence,
        ConfidenceKind::Margin
    );
    let mut v = serde_json::to_value(shipped::params().unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("confidence");
    let file = dir.join("older.json");
    std::fs::write(&file, v.to_string()).unwrap();
    assert_eq!(
        PipelineParams::read(&file).unwrap().confidence,
        ConfidenceKind::Margin
    );
    v["confidence"] = serde_json::json!("gut-feeling");
    let file = dir.join("unknown.json");
    std::fs::write(&file, v.to_string()).unwrap();
    let e = PipelineParams::read(&file).unwrap_err().to_string();
    assert!(
        e.contains("unknown.json") && e.contains("gut-feeling"),
        "{e}"
    );
    // Not a name at all: the message still says what the names are.
    v["confidence"] = serde_json::Value::Null;
    std::fs::write(&file, v.to_string()).unwrap();
    let e = PipelineParams::read(&file).unwrap_err().to_string();
    assert!(e.contains("unknown.json") && e.contains("a string"), "{e}");
    // Written back, a margin file stays as it was read.
    let margin = PipelineParams::read(&dir.join("older.json")).unwrap();
    let text = serde_json::to_string(&margin).unwrap();
    assert!(!text.contains("confidence\""), "{text}");
}

/// Both shipped parameter files give probabilities: the whole-face model's a curve in its
/// confidence (synthetic val pairs), the sensor model's a model over each hypothesis's evidence
/// and the geometric exit, both fitted on the real validation pairs of tum-rpy-val.
#[test]
fn shipped_parameters_are_calibrated() {
    use relpose::pipeline::shipped;
    let c = shipped::params()
        .unwrap()
        .calibration
        .expect("shipped calibration");
    assert!(c.pairs >= 100 && c.slope > 0.0);
    let sensor = shipped::sensor_params().unwrap();
    assert!(
        sensor.calibration.is_none(),
        "the evidence model takes the curve's place"
    );
    let m = sensor.probability.expect("the sensor model's probability");
    assert_eq!(m.pairs, 150);
    assert_eq!(m.features, relpose::pipeline::probability::feature_names());
    let exit = sensor.geometric_exit.expect("the geometric exit");
    assert!(
        exit.inliers > 0.5 && exit.inliers <= 1.0 && exit.probability > 0.9,
        "{exit:?}"
    );
    // The fallback is fitted too (and off unless asked for).
    let f = sensor.fallback.expect("the sensor model's fallback");
    assert!(
        f.below > 0.0 && f.below < 0.5 && f.pairs > 0 && f.probability < 0.1,
        "{f:?}"
    );
    assert!(!relpose::pipeline::AlignOptions::default().fallback);
    assert_eq!(sensor.up_check, relpose::pipeline::UpCheck::Veto);
}

#[test]
fn probability_split_counts_each_side() {
    use relpose::eval::PairResult;
    use relpose::eval::table::probability_split;
    let r = |rot: f64, probability: Option<f64>| PairResult {
        bucket: None,
        rot_err_deg: rot,
        trans_err_m: 0.0,
        seconds: 0.0,
        confidence: 0.0,
        probability,
        top_rot_err: None,
        pool_rot_err: None,
    };
    assert!(probability_split(&[r(1.0, None)], 0.5).is_none());
    let line = probability_split(
        &[r(1.0, Some(0.7)), r(3.0, Some(0.5)), r(90.0, Some(0.2))],
        0.5,
    )
    .unwrap();
    assert!(
        line.contains("0.5: 2 pairs, mean rotation error 2.00°, 100% under 10°"),
        "{line}"
    );
    assert!(
        line.contains("below: 1 pairs, mean rotation error 90.00°, 0% under 10°"),
        "{line}"
    );
}

/// After the refinement every candidate carries its evidence; a fitted selection, not the
/// agreement score, then decides which one is the answer, and its share is the confidence.
#[test]
fn a_fitted_selection_chooses_among_the_refined_hypotheses() {
    use relpose::pipeline::select::{EVIDENCE, Selection};
    let mut rng = rng("pipeline_selection");
    let (net, a, b, _) = tiny_net_and_pair(&mut rng);
    let mut al = aligner(&net, Matcher::default(), Compute::Cpu);
    // A random network's floor can be anywhere, and the up check would then set most
    // hypotheses aside: this test is about choosing among several.
    al.options.up_tolerance_deg = None;
    let r = al.align(&a, &b).unwrap();
    assert!(r.candidates.len() >= r.hypotheses.len() && r.candidates.len() >= 2);
    assert!(
        r.candidates
            .iter()
            .all(|h| h.evidence.len() == EVIDENCE.len())
    );
    assert!(r.candidates.windows(2).all(|w| w[0].score >= w[1].score));
    assert_eq!(r.candidates[0].pose, r.pose);
    assert!(!r.selected);
    // A selection that weighs one piece of evidence alone picks the candidate with the most of
    // it (the fewest, with a negative weight), however it scores, and its confidence is its
    // share of the softmax with "none is right".
    let j = EVIDENCE.iter().position(|n| *n == "outside_mean").unwrap();
    let xs: Vec<f64> = r.candidates.iter().map(|h| h.evidence[j]).collect();
    let weighing = |w: f64| {
        let mut weights = vec![0.0; EVIDENCE.len()];
        weights[j] = w;
        Selection {
            features: EVIDENCE.iter().map(|s| s.to_string()).collect(),
            mean: vec![0.0; EVIDENCE.len()],
            scale: vec![1.0; EVIDENCE.len()],
            weights,
            bias: 0.0,
            pairs: 1,
        }
    };
    for w in [30.0, -30.0] {
        al.model.params.selection = Some(weighing(w));
        let chosen = al.align(&a, &b).unwrap();
        assert!(chosen.selected);
        assert_eq!(chosen.candidates[0].source, chosen.hypotheses[0].source);
        // The first candidate with the largest w x (ties keep the score's order).
        let best = (0..xs.len())
            .rev()
            .max_by(|&p, &q| (w * xs[p]).total_cmp(&(w * xs[q])))
            .unwrap();
        assert_eq!(chosen.pose, r.candidates[best].pose, "weight {w}");
        let logits: Vec<f64> = xs.iter().map(|x| w * x).collect();
        let top = logits.iter().copied().fold(0.0f64, f64::max);
        let total: f64 = logits.iter().map(|l| (l - top).exp()).sum::<f64>() + (-top).exp();
        let share = (logits[best] - top).exp() / total;
        assert!(
            (chosen.confidence - share).abs() < 1e-9,
            "{} {share}",
            chosen.confidence
        );
    }
}

#[test]
fn select_fits_results_into_parameters() {
    use relpose::pipeline::PipelineParams;
    use relpose::pipeline::select::EVIDENCE;
    let dir = scratch("select");
    let results = dir.join("results.jsonl");
    let mut rng = rng("select");
    let marked = EVIDENCE.iter().position(|n| *n == "inliers").unwrap();
    let mut lines = String::new();
    for _ in 0..80 {
        let right = (rng.range(0.0, 3.0) as usize).min(2);
        let candidates: Vec<serde_json::Value> = (0..3)
            .map(|k| {
                let mut x: Vec<f64> = (0..EVIDENCE.len()).map(|_| rng.range(0.0, 1.0)).collect();
                if k == right {
                    x[marked] += 1.0;
                }
                let e = if k == right { 2.0 } else { 120.0 };
                serde_json::json!({"source": "step 0 mode 0", "error_deg": e, "evidence": x})
            })
            .collect();
        lines += &serde_json::json!({"method": "ours", "rot_err": 50.0, "candidates": candidates})
            .to_string();
        lines.push('\n');
    }
    lines += "{\"method\": \"identity\", \"rot_err\": 3.0}\n";
    std::fs::write(&results, &lines).unwrap();
    let out = dir.join("params.json");
    relpose_ok(&[
        "select",
        results.to_str().unwrap(),
        "--sensor",
        "--out",
        out.to_str().unwrap(),
    ]);
    let p = PipelineParams::read(&out).unwrap();
    let s = p.selection.expect("a selection");
    assert_eq!(s.pairs, 80);
    assert!(s.bias.is_finite());
    let top = (0..EVIDENCE.len())
        .max_by(|&i, &j| s.weights[i].total_cmp(&s.weights[j]))
        .unwrap();
    assert_eq!(top, marked, "{:?}", s.weights);
    // The confidence changes meaning, so the calibration goes; the rest is the sensor model's.
    assert!(p.calibration.is_none());
    assert_eq!(
        p.matcher,
        relpose::pipeline::shipped::sensor_params().unwrap().matcher
    );
    // Results without candidates are an error that names the file.
    std::fs::write(&results, "{\"method\": \"ours\", \"rot_err\": 5.0}\n").unwrap();
    let e = relpose::pipeline::select::read_candidates(&results)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("results.jsonl") && e.contains("candidates"),
        "{e}"
    );
    // A selection over other evidence than this build's is refused when read.
    let bad = std::fs::read_to_string(&out)
        .unwrap()
        .replace("\"refined\"", "\"refined_twice\"");
    std::fs::write(&out, bad).unwrap();
    let e = PipelineParams::read(&out).unwrap_err().to_string();
    assert!(e.contains("params.json") && e.contains("features"), "{e}");
}

/// `batch --candidates` records every refined candidate, with its pose and its rotation error
/// where the pair has ground truth: what `relpose select` reads (and refuses without ground truth).
#[test]
fn batch_candidates_are_what_select_reads() {
    use relpose::pipeline::Hypothesis;
    use relpose::pipeline::select::{EVIDENCE, read_candidates};
    let dir = scratch("batch_candidates");
    let list = dir.join("pairs.jsonl");
    let out = dir.join("results.jsonl");
    std::fs::write(
        &list,
        "{\"a\": \"x1\", \"b\": \"y1\", \"pose\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}\n\
         {\"a\": \"x2\", \"b\": \"y2\"}\n",
    )
    .unwrap();
    let turned = Pose::from_axis_angle(Vector3::y(), 0.5, Vector3::zeros());
    let align = |p: &relpose::pipeline::batch::PairLine, _: &std::path::Path| {
        let mut o = fake_outcome(p.line as u64);
        o.candidates = [Pose::identity(), turned]
            .into_iter()
            .enumerate()
            .map(|(k, pose)| Hypothesis {
                evidence: vec![k as f64; EVIDENCE.len()],
                ..Hypothesis::new(pose, 0.1 * k as f64, format!("step 0 mode {k}"))
            })
            .collect();
        Ok(o)
    };
    run(&list, &out, align, |_, _| {}).unwrap();
    let got = json_lines(&out);
    let c = got[0]["candidates"].as_array().unwrap();
    assert_eq!(c.len(), 2);
    assert_eq!(c[1]["source"], "step 0 mode 1");
    assert!(c[0]["error_deg"].as_f64().unwrap() < 1e-6);
    assert!((c[1]["error_deg"].as_f64().unwrap() - 0.5f64.to_degrees()).abs() < 1e-6);
    assert_eq!(c[1]["evidence"].as_array().unwrap().len(), EVIDENCE.len());
    // Each candidate's own pose, as the answer's is written.
    let pose: Pose = serde_json::from_value(c[1]["pose"].clone()).unwrap();
    assert!(relpose::geom::rotation_error_deg(&pose, &turned) < 1e-9);
    assert!(got[1]["candidates"][0].get("error_deg").is_none());
    let e = read_candidates(&out).unwrap_err().to_string();
    assert!(e.contains("line 2") && e.contains("ground truth"), "{e}");
    let first = dir.join("first.jsonl");
    std::fs::write(&first, format!("{}\n", got[0])).unwrap();
    let pairs = read_candidates(&first).unwrap();
    assert_eq!(pairs.len(), 1);
    assert_eq!(pairs[0][1].0, vec![1.0; EVIDENCE.len()]);
}

/// The one entry point holds the answer: the sample pair through the library call (frames, and
/// scan names), `relpose align` and `relpose batch` is the same pose, within 1° and 2 cm of the
/// frames' ground truth.
#[test]
fn the_sample_pair_is_right_through_the_library_the_cli_and_batch() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/sample");
    let (pa, pb) = (root.join("frame-000010"), root.join("frame-000050"));
    let (fa, fb) = (
        relpose::scan::load_7scenes(&pa).unwrap(),
        relpose::scan::load_7scenes(&pb).unwrap(),
    );
    let truth = Pose::between_cameras(&fa.camera_to_world.unwrap(), &fb.camera_to_world.unwrap());
    let aligner = Aligner::shipped(Some(gpu())).unwrap();
    let by_frames = aligner.align_frames(&fa, &fb).unwrap();
    let by_names = aligner
        .align_specs(pa.to_str().unwrap(), pb.to_str().unwrap())
        .unwrap();
    assert_eq!(by_frames.pose, by_names.pose);
    let rot = relpose::geom::rotation_error_deg(&by_frames.pose, &truth);
    let trans = (by_frames.pose.t - truth.t).norm();
    assert!(rot < 1.0 && trans < 0.02, "{rot}° {trans} m");

    let dir = scratch("entry_point");
    let json = dir.join("align.json");
    relpose_ok(&[
        "align",
        pa.to_str().unwrap(),
        pb.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let cli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let cli: Pose = serde_json::from_value(cli["pose"].clone()).unwrap();
    assert_eq!(cli, by_frames.pose);

    let list = dir.join("pairs.jsonl");
    std::fs::write(
        &list,
        format!("{}\n", serde_json::json!({"a": pa, "b": pb})),
    )
    .unwrap();
    let out = dir.join("results.jsonl");
    relpose_ok(&[
        "batch",
        list.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let batch: Pose = serde_json::from_value(json_lines(&out)[0]["estimate"].clone()).unwrap();
    assert_eq!(batch, by_frames.pose);
}

/// `eval align` writes batch's results lines and goes on past a pair that fails: the bad
/// pair's line names its error, the others are scored, and the table's reader counts them as
/// it counts batch's.
#[test]
fn eval_align_reports_a_bad_pair_and_goes_on() {
    use relpose::eval::align::{IDENTITY, SyntheticPair, methods, run_method};
    let mut rng = rng("eval_align_bad_pair");
    let (net, a, b, truth) = tiny_net_and_pair(&mut rng);
    let mut blind = b.clone();
    blind.source = "blind view".into();
    blind.mask.iter_mut().for_each(|m| *m = 0);
    let pair = |a: &Scan, b: &Scan| SyntheticPair {
        bucket: relpose::geom::Bucket::High,
        a: a.clone(),
        b: b.clone(),
        truth,
        fields: serde_json::Map::new(),
    };
    let pairs = [pair(&a, &b), pair(&a, &blind), pair(&b, &a)];
    let mut al = aligner(&net, Matcher::default(), Compute::Cpu);
    al.options.steps = Some(1);
    let all = methods(&al.options, false);
    let ours = all.iter().find(|m| m.name == "ours").unwrap();
    let mut seen = Vec::new();
    let run = run_method(&mut al, ours, &pairs, |done| seen.push(done)).unwrap();
    assert_eq!(seen, [1, 2, 3]);
    assert_eq!((run.failed, run.results.len(), run.lines.len()), (1, 2, 3));
    let error = run.lines[1]["error"].as_str().unwrap();
    assert!(
        error.contains("blind view") && error.contains("no observed pixel"),
        "{error}"
    );
    for k in [0, 2] {
        let line = &run.lines[k];
        assert_eq!(line["method"], "ours");
        assert!(line["estimate"].is_object() && line["top"].is_array());
        assert!(line["candidates"].is_array());
        let r = &run.results[k / 2];
        assert_eq!(line["rot_err"].as_f64(), Some(r.rot_err_deg));
    }
    // The options set for the method are put back.
    assert_eq!(al.options.steps, Some(1));
    let text: String = run.lines.iter().map(|l| format!("{l}\n")).collect();
    let dir = scratch("eval_align_bad_pair");
    std::fs::write(dir.join("r.jsonl"), &text).unwrap();
    let read = read_results(&dir.join("r.jsonl")).unwrap();
    assert_eq!((read.pairs.len(), read.failed), (2, 1));
    assert_eq!(read.pairs[1].1.rot_err_deg, run.results[1].rot_err_deg);
    // The identity is scored as the identity, without aligning.
    let identity = all.iter().find(|m| m.name == IDENTITY).unwrap();
    let run = run_method(&mut al, identity, &pairs, |_| {}).unwrap();
    assert_eq!(run.failed, 0);
    let want = relpose::geom::rotation_error_deg(&Pose::identity(), &truth);
    assert!(run.results.iter().all(|r| r.rot_err_deg == want));
}

/// Flags that would do nothing are refused and say why: `--config` without the weights it
/// describes, the sensor model's parameters where one model aligns every pair; `--top` takes
/// 1 to 12.
#[test]
fn flags_that_would_do_nothing_are_refused() {
    let pair = [
        "align",
        "assets/sample/frame-000010",
        "assets/sample/frame-000050",
    ];
    for (extra, words) in [
        (&["--config", "small"][..], "--config"),
        (
            &[
                "--params",
                "assets/model/pipeline-small64.json",
                "--sensor-params",
                "assets/model/pipeline-sensor64.json",
            ][..],
            "--sensor-params",
        ),
        (
            &[
                "--one-model",
                "--sensor-params",
                "assets/model/pipeline-sensor64.json",
            ][..],
            "--sensor-params",
        ),
        (&["--top", "0"][..], "--top"),
        (&["--top", "13"][..], "--top"),
    ] {
        let mut args = pair.to_vec();
        args.extend_from_slice(extra);
        let out = relpose(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{extra:?} was accepted");
        assert!(
            err.contains(words) && !err.contains("panicked"),
            "{extra:?}: {err}"
        );
    }
}
