//! Training the completion network (tiny net, tiny dataset): the loss falls on a fixed seed,
//! resuming from a checkpoint continues exactly, and the completion metrics and baseline do
//! what they say.

mod common;

use relpose::eval::completion::{CompletionErrors, nearest_column};
use relpose::rng::Rng;
use relpose::synth::Layout;
use relpose::synth::dataset;
use relpose::synth::observe::Observation;
use relpose::train::{TrainOptions, Trainer, make_sample, perturbation};

fn tiny_options(seed: u64) -> TrainOptions {
    let mut o = TrainOptions::new(common::tiny_net_config());
    o.seed = seed;
    o.pairs_per_batch = 1;
    o.descriptor_samples = 64;
    o.lr = 2e-3;
    o
}

/// A run into `out` without validation, from `init` if given.
fn run_opts(
    out: std::path::PathBuf,
    init: Option<std::path::PathBuf>,
) -> relpose::train::RunOptions {
    relpose::train::RunOptions {
        out,
        resume: false,
        init,
        validate_every: 0,
        validate_views: 1,
    }
}

fn tiny_dataset(name: &str) -> common::Scratch {
    let root = common::scratch(name);
    // Enough rooms that the train split is not empty (80% of rooms land there).
    dataset::generate(
        common::gpu(),
        &root,
        6,
        32,
        17,
        Layout::Independent,
        |_, _| {},
    )
    .unwrap();
    root
}

#[test]
fn loss_falls_on_a_fixed_seed() {
    let data = tiny_dataset("train_loss");
    let mut t = Trainer::new(tiny_options(1), &data).unwrap();
    let losses: Vec<f64> = (0..30).map(|_| t.step().unwrap().1).collect();
    let first: f64 = losses[..5].iter().sum::<f64>() / 5.0;
    let last: f64 = losses[25..].iter().sum::<f64>() / 5.0;
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(
        last < 0.8 * first,
        "loss {first:.3} -> {last:.3}: {losses:?}"
    );
}

/// Hard negatives with the hinge on the distance: the descriptor term falls when it dominates
/// the loss, and the run differs from the original loss's on the same seed.
#[test]
fn descriptor_loss_with_hard_negatives_and_the_distance_hinge_trains() {
    use relpose::train::Hinge;
    let data = tiny_dataset("train_descriptor_loss");
    let mut o = tiny_options(5);
    o.descriptor_weight = 10.0;
    o.descriptor_margin = 1.0;
    o.hard_negatives = 4;
    o.descriptor_hinge = Hinge::Distance;
    let mut t = Trainer::new(o.clone(), &data).unwrap();
    let terms: Vec<f64> = (0..30).map(|_| t.step().unwrap().0[4]).collect();
    assert!(
        terms.iter().all(|l| l.is_finite() && *l >= 0.0),
        "{terms:?}"
    );
    let first: f64 = terms[..5].iter().sum::<f64>() / 5.0;
    let last: f64 = terms[25..].iter().sum::<f64>() / 5.0;
    assert!(
        last < 0.8 * first,
        "descriptor term {first:.3} -> {last:.3}: {terms:?}"
    );
    // Positives drawn from observed pixels with completed partners: another loss, finite.
    let mut cross = o.clone();
    cross.observed_to_completed = 1.0;
    let c = Trainer::new(cross, &data).unwrap().step().unwrap().0[4];
    assert!(
        c.is_finite() && c >= 0.0 && c != terms[0],
        "{c} against {}",
        terms[0]
    );
    let mut softmax = o.clone();
    softmax.descriptor_hinge = Hinge::Softmax;
    let s = Trainer::new(softmax, &data).unwrap().step().unwrap().0[4];
    assert!(s.is_finite() && s > 0.0 && s != terms[0], "{s}");
    let mut original = o;
    original.hard_negatives = 0;
    original.descriptor_hinge = Hinge::Squared;
    let a = Trainer::new(original, &data).unwrap().step().unwrap().0[4];
    assert_ne!(a, terms[0]);
}

#[test]
fn the_learning_rate_drops_after_the_given_step_only() {
    let data = tiny_dataset("train_lr_drop");
    let mut drop_opts = tiny_options(4);
    drop_opts.lr_drop_at = Some(2);
    let mut constant = Trainer::new(tiny_options(4), &data).unwrap();
    let mut dropped = Trainer::new(drop_opts, &data).unwrap();
    let a: Vec<f64> = (0..4).map(|_| constant.step().unwrap().1).collect();
    let b: Vec<f64> = (0..4).map(|_| dropped.step().unwrap().1).collect();
    // Step 3 runs on weights from steps 1-2 (same lr), step 4 on step 3's (lower lr).
    assert_eq!(a[..3], b[..3]);
    assert_ne!(a[3], b[3]);
}

#[test]
fn resume_continues_exactly() {
    let data = tiny_dataset("train_resume");
    let dir = common::scratch("train_resume_out");
    let ckpt = dir.join("checkpoint.safetensors");
    let mut straight = Trainer::new(tiny_options(2), &data).unwrap();
    let straight_losses: Vec<f64> = (0..4).map(|_| straight.step().unwrap().1).collect();
    let mut first = Trainer::new(tiny_options(2), &data).unwrap();
    let mut losses: Vec<f64> = (0..2).map(|_| first.step().unwrap().1).collect();
    first.save_checkpoint(&ckpt).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(tiny_options(2), &data, &ckpt).unwrap();
    assert_eq!(resumed.step, 2);
    losses.extend((0..2).map(|_| resumed.step().unwrap().1));
    assert_eq!(
        losses, straight_losses,
        "the resumed run takes the same steps"
    );
    for (name, t) in &straight.net.params {
        let a: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = resumed.net.params[name]
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b, "{name}");
    }
    std::fs::write(&ckpt, b"not a checkpoint").unwrap();
    assert!(Trainer::resume(tiny_options(2), &data, &ckpt).is_err());
}

#[test]
fn samples_baseline_and_metrics() {
    let data = tiny_dataset("train_samples");
    let dir = &dataset::list_rooms(&data).unwrap()[0];
    let m = dataset::read_manifest(dir).unwrap();
    let (a, b) = (
        dataset::read_view(dir, &m, 0).unwrap(),
        dataset::read_view(dir, &m, 1).unwrap(),
    );
    let mut rng = Rng::new(3);
    let alone = make_sample(&a, None, Observation::Full, &mut rng).unwrap();
    assert!(alone.inputs["warp.dm"].iter().all(|v| *v == 0.0));
    let n = a.depth.len();
    // The own mask covers the front face only.
    let mask = &alone.inputs["own.dm"][n..];
    assert!(
        mask.iter()
            .enumerate()
            .all(|(i, v)| *v == ((i % 128) / 32 == 1 && a.depth[i] > 0.0) as u8 as f32)
    );
    let to_a =
        relpose::Pose::between_cameras(&m.views[1].camera_to_room, &m.views[0].camera_to_room);
    let paired = make_sample(&a, Some((&b, &to_a)), Observation::Full, &mut rng).unwrap();
    assert!(
        paired.inputs["warp.dm"][n..].contains(&1.0),
        "the other view lands somewhere"
    );
    let mut rng = Rng::new(3);
    let angles: Vec<f64> = (0..2000)
        .map(|_| {
            relpose::geom::rotation_error_deg(
                &perturbation(&mut rng, 18.0, 0.1),
                &relpose::Pose::identity(),
            )
        })
        .collect();
    let rms = (angles.iter().map(|a| a * a).sum::<f64>() / angles.len() as f64).sqrt();
    assert!((rms - 18.0).abs() < 1.5, "rotation noise rms {rms}");
    // The baseline copies the observed face's edge columns; on the front face it is exact.
    let scan = relpose::Scan::from_view(&a, None, "a".into());
    let (bd, bn, bs) = nearest_column(&scan, &a.semantic);
    for row in 0..32usize {
        assert_eq!(bd[row * 128 + 40], a.depth[row * 128 + 40]);
        assert_eq!(
            bd[row * 128 + 70],
            a.depth[row * 128 + 63],
            "right of the face copies its last column"
        );
        assert_eq!(
            bd[row * 128 + 10],
            a.depth[row * 128 + 32],
            "left copies the first"
        );
    }
    let mut perfect = CompletionErrors::new();
    perfect.add(&a, &scan.mask, &a.depth, &a.normal, &a.semantic);
    assert!(
        perfect.pixels > 0 && perfect.depth_l1() == 0.0 && perfect.semantic_accuracy() == 100.0
    );
    assert!(perfect.normal_mean_deg() < 0.1);
    let mut base = CompletionErrors::new();
    base.add(&a, &scan.mask, &bd, &bn, &bs);
    assert!(base.depth_l1() > 0.0);
}

#[test]
fn train_eval_and_complete_commands() {
    let data = tiny_dataset("train_cli");
    let run = common::relpose;
    let out = common::scratch("train_cli_out");
    // The CLI trains named configurations only; `small` needs 64 px faces.
    let bad = run(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "1",
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("32-pixel faces"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let missing = run(&[
        "eval",
        "completion",
        "--weights",
        out.join("none.safetensors").to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert_eq!(missing.status.code(), Some(1));
    // Two real steps of `small` with validation after each, then evaluation and completion
    // from the weights written.
    let data64 = common::scratch("train_cli_64");
    let rooms = common::rooms_for(3, 1, 1);
    dataset::generate(
        common::gpu(),
        &data64,
        rooms,
        64,
        3,
        Layout::Independent,
        |_, _| {},
    )
    .unwrap();
    let out = common::scratch("train_cli_64_out");
    let ok = run(&[
        "train",
        "--data",
        data64.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "2",
        "--validate-every",
        "1",
        "--validate-views",
        "2",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let log = std::fs::read_to_string(out.join("train.log")).unwrap();
    assert!(log.contains("step 2 loss"), "{log}");
    assert!(
        log.contains("validation step 2 observation Full views 2 depth_l1"),
        "{log}"
    );
    let weights = out.join("weights-f16.safetensors");
    let json = out.join("completion.json");
    let eval = run(&[
        "eval",
        "completion",
        "--weights",
        weights.to_str().unwrap(),
        "--data",
        data64.to_str().unwrap(),
        "--views",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows["rows"][1]["method"], "nearest-column");
    assert!(rows["rows"][0]["depth_l1"].as_f64().unwrap() > 0.0);
}

/// Options that would train nothing or exhaust memory are refused before the run starts, and
/// a run whose loss stops being finite ends with an error naming the step, its last good
/// checkpoint left in place.
#[test]
fn bad_training_options_and_a_diverged_run_are_errors() {
    use relpose::train::{RunOptions, run};
    let data = tiny_dataset("train_bad_options");
    let out = common::scratch("train_bad_options_out");
    let run_opts = RunOptions {
        out: out.clone(),
        resume: false,
        init: None,
        validate_every: 0,
        validate_views: 0,
    };
    for (field, change) in [
        (
            "pairs_per_batch",
            Box::new(|o: &mut TrainOptions| o.pairs_per_batch = 0)
                as Box<dyn Fn(&mut TrainOptions)>,
        ),
        (
            "pairs_per_batch",
            Box::new(|o: &mut TrainOptions| o.pairs_per_batch = 100_000),
        ),
        ("steps", Box::new(|o: &mut TrainOptions| o.steps = 0)),
        (
            "checkpoint_every",
            Box::new(|o: &mut TrainOptions| o.checkpoint_every = 0),
        ),
        ("lr", Box::new(|o: &mut TrainOptions| o.lr = f64::NAN)),
        (
            "descriptor_weight",
            Box::new(|o: &mut TrainOptions| o.descriptor_weight = f64::NAN),
        ),
        (
            "descriptor_margin",
            Box::new(|o: &mut TrainOptions| o.descriptor_margin = -1.0),
        ),
        (
            "descriptor_samples",
            Box::new(|o: &mut TrainOptions| o.descriptor_samples = 0),
        ),
        (
            "hard_negatives",
            Box::new(|o: &mut TrainOptions| o.hard_negatives = 1_000_000),
        ),
        (
            "observed_to_completed",
            Box::new(|o: &mut TrainOptions| o.observed_to_completed = 1.5),
        ),
        (
            "observed_to_completed",
            Box::new(|o: &mut TrainOptions| o.observed_to_completed = f64::NAN),
        ),
    ] {
        let mut o = tiny_options(1);
        change(&mut o);
        let e = run(o, &data, &run_opts, |_| {})
            .err()
            .expect(field)
            .to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
    assert!(!out.join("weights.safetensors").exists());
    // A learning rate this large sends the loss to infinity within a few steps.
    let mut o = tiny_options(2);
    o.lr = 1e30;
    o.steps = 40;
    o.checkpoint_every = 1;
    let e = run(o, &data, &run_opts, |_| {})
        .err()
        .expect("diverges")
        .to_string();
    assert!(e.contains("diverged") && e.contains("at step"), "{e}");
    assert!(e.contains("checkpoint.safetensors"), "{e}");
}

/// The descriptor stage trains on the whole ground-truth panorama with the descriptor loss
/// alone; a completion run then pulls towards that teacher and fits a confidence head to its
/// own depth error, starting from weights without the head. Both terms fall.
#[test]
fn descriptor_stage_teacher_pull_and_confidence_head_train() {
    use relpose::train::{Stage, run};
    let data = tiny_dataset("train_teacher");
    let dir = common::scratch("train_teacher_out");
    let mut teacher_opts = tiny_options(6);
    teacher_opts.stage = Stage::Descriptor;
    teacher_opts.descriptor_margin = 1.0;
    teacher_opts.descriptor_hinge = relpose::train::Hinge::Distance;
    let mut t = Trainer::new(teacher_opts.clone(), &data).unwrap();
    let (parts, total) = t.step().unwrap();
    assert_eq!(
        total, parts[4],
        "the descriptor stage's loss is its descriptor term"
    );
    // The descriptor stage sees every pixel with depth, not the observed face.
    let whole = relpose::train::ground_truth_input(
        &dataset::read_view(
            &dataset::list_rooms(&data).unwrap()[0],
            &dataset::read_manifest(&dataset::list_rooms(&data).unwrap()[0]).unwrap(),
            0,
        )
        .unwrap(),
    )
    .unwrap();
    let n = whole["own.dm"].len() / 2;
    assert!(whole["own.dm"][n..].iter().filter(|m| **m == 1.0).count() > n / 2);
    assert!(whole["warp.dm"].iter().all(|v| *v == 0.0));
    let teacher_dir = dir.join("teacher");
    teacher_opts.steps = 3;
    run(
        teacher_opts,
        &data,
        &run_opts(teacher_dir.clone(), None),
        |_| {},
    )
    .unwrap();
    let teacher = teacher_dir.join("weights.safetensors");

    let mut o = tiny_options(7);
    o.teacher = Some(teacher.clone());
    o.pull_weight = 1.0;
    o.confidence_weight = 1.0;
    o.config.confidence = true;
    o.steps = 1;
    // Fine-tuning from weights without the head: the head keeps its initialisation.
    let student_dir = dir.join("student");
    run(
        o.clone(),
        &data,
        &run_opts(student_dir.clone(), Some(teacher.clone())),
        |_| {},
    )
    .unwrap();
    let loaded = relpose::net::candle::CandleNet::load(
        relpose::net::ModelSpec::new(common::tiny_net_config()).unwrap(),
        &student_dir.join("weights.safetensors"),
        &candle_core::Device::Cpu,
    )
    .unwrap();
    assert!(
        loaded.spec.config.confidence,
        "the head is read from the weights"
    );
    let mut s = Trainer::new(o.clone(), &data).unwrap();
    let parts: Vec<[f64; 7]> = (0..30).map(|_| s.step().unwrap().0).collect();
    let mean = |k: usize, r: std::ops::Range<usize>| {
        parts[r.clone()].iter().map(|p| p[k]).sum::<f64>() / r.len() as f64
    };
    for (k, name) in [(5, "pull"), (6, "confidence")] {
        let (first, last) = (mean(k, 0..5), mean(k, 25..30));
        assert!(
            first > 0.0 && last < 0.8 * first,
            "{name} {first:.4} -> {last:.4}"
        );
    }
    // Without a teacher or a head the terms are zero.
    let mut plain = Trainer::new(tiny_options(7), &data).unwrap();
    let p = plain.step().unwrap().0;
    assert_eq!((p[5], p[6]), (0.0, 0.0));
}

#[test]
fn teacher_and_confidence_options_are_checked() {
    use relpose::train::Stage;
    let mut pull_alone = tiny_options(1);
    pull_alone.pull_weight = 1.0;
    let mut headless = tiny_options(1);
    headless.confidence_weight = 1.0;
    let mut taught_teacher = tiny_options(1);
    taught_teacher.stage = Stage::Descriptor;
    taught_teacher.teacher = Some("t.safetensors".into());
    let mut negative = tiny_options(1);
    negative.config.confidence = true;
    negative.confidence_weight = -1.0;
    let mut softmax_alone = tiny_options(1);
    softmax_alone.descriptor_hinge = relpose::train::Hinge::Softmax;
    let mut frozen = softmax_alone.clone();
    frozen.hard_negatives = 4;
    frozen.descriptor_temperature = 0.0;
    // Finite and positive, but its loss would be 1e30 at the first step.
    let mut scorching = frozen.clone();
    scorching.descriptor_temperature = 1e-30;
    let mut negatives_alone = tiny_options(1);
    negatives_alone.observed_negatives = true;
    for (o, want) in [
        (pull_alone, "teacher"),
        (headless, "confidence head"),
        (taught_teacher, "descriptor stage"),
        (negative, "confidence_weight"),
        (softmax_alone, "hard_negatives > 0"),
        (frozen, "descriptor_temperature"),
        (scorching, "expected 0.01 to 100"),
        (negatives_alone, "observed_to_completed is 0"),
    ] {
        let err = o.check().unwrap_err().to_string();
        assert!(err.contains(want), "{err}");
    }
}

/// Fine-tuning into descriptor skips: the descriptor head's reshaped weights start fresh, every
/// other parameter comes from the file.
#[test]
fn init_into_descriptor_skips_keeps_the_rest() {
    use relpose::train::run;
    let data = tiny_dataset("train_skips");
    let dir = common::scratch("train_skips_out");
    let mut o = tiny_options(3);
    o.steps = 1;
    let first = run(o.clone(), &data, &run_opts(dir.join("a"), None), |_| {}).unwrap();
    o.config.descriptor_skips = true;
    o.lr = 1e-30;
    let init = dir.join("a/weights.safetensors");
    let second = run(o, &data, &run_opts(dir.join("b"), Some(init)), |_| {}).unwrap();
    let values = |t: &candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    for (name, t) in &second.net.params {
        let before = &first.net.params[name];
        if before.dims() == t.dims() {
            let (x, y) = (values(before), values(t));
            let worst = x
                .iter()
                .zip(&y)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(worst < 1e-6, "{name} moved by {worst}");
        } else {
            assert!(name.starts_with("head.f"), "{name} changed shape");
        }
    }
}

/// The fused CPU pass of Adam gives the composed candle ops' bits, over several steps of fresh
/// gradients (some zero, some large), and leaves a parameter without a gradient alone.
#[test]
fn fused_adam_matches_the_composed_update_bit_for_bit() {
    use candle_core::backprop::GradStore;
    use candle_core::{Device, Tensor};
    use relpose::net::adam::Adam;
    use relpose::net::candle::CandleNet;
    use relpose::net::{ModelSpec, NetConfig};

    let mut rng = common::rng("fused_adam_matches_the_composed_update_bit_for_bit");
    let spec = ModelSpec::new(NetConfig::tiny()).unwrap();
    let seed = rng.below(1000) as u64;
    let make = |composed: bool| {
        let mut net = CandleNet::init(spec.clone(), &Device::Cpu, seed).unwrap();
        let mut adam = Adam::new(&mut net, 0.5, 0.999).unwrap();
        adam.composed = composed;
        adam
    };
    let (composed, fused) = (make(true), make(false));
    let skipped = fused.vars[0].name.clone();
    for t in 1..=4 {
        let (mut for_composed, mut for_fused) = (GradStore::default(), GradStore::default());
        for (a, b) in composed.vars.iter().zip(&fused.vars) {
            if a.name == skipped {
                continue;
            }
            let p = a.param.as_tensor();
            let scale = [0.0, 1e-3, 1.0, 50.0][rng.below(4)];
            let g: Vec<f32> = (0..p.elem_count())
                .map(|_| (rng.normal() * scale) as f32)
                .collect();
            let g = Tensor::from_vec(g, p.dims(), &Device::Cpu).unwrap();
            for_composed.insert(p, g.clone());
            for_fused.insert(b.param.as_tensor(), g);
        }
        let lr = 2e-4 * t as f64;
        composed.step(&for_composed, t, lr).unwrap();
        fused.step(&for_fused, t, lr).unwrap();
    }
    let bits = |t: &Tensor| -> Vec<u32> {
        let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    };
    let abs_sum = |t: &Tensor| -> f32 { t.abs().unwrap().sum_all().unwrap().to_scalar().unwrap() };
    let mut moved = 0;
    for (a, b) in composed.vars.iter().zip(&fused.vars) {
        for (x, y) in [(&a.param, &b.param), (&a.m, &b.m), (&a.v, &b.v)] {
            assert_eq!(bits(x.as_tensor()), bits(y.as_tensor()), "{}", a.name);
        }
        moved += (abs_sum(b.m.as_tensor()) > 0.0) as usize;
    }
    assert_eq!(
        abs_sum(fused.vars[0].m.as_tensor()),
        0.0,
        "{skipped} had no gradient"
    );
    assert!(
        moved >= fused.vars.len() / 2,
        "only {moved} parameters moved"
    );
}
