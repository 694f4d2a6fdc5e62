//! `relpose train`, `tune`, `calibrate` and `select`: fitting the network and the pipeline's parameters.

use super::*;

#[allow(clippy::too_many_arguments)]
pub(crate) fn tune(
    pairs: &std::path::Path,
    data: &std::path::Path,
    (input, described): (
        relpose::eval::oracle::OracleInput,
        Option<(&PathBuf, relpose::pipeline::Descriptors)>,
    ),
    start: &Option<PathBuf>,
    per_bucket: usize,
    (iterations, layers): (usize, usize),
    out: &std::path::Path,
    device: DeviceChoice,
) -> Result<()> {
    relpose::files::Guard::new()
        .file("the pair list", Some(pairs))
        .file("--start", start.as_deref())
        .output("--out", Some(out))
        .check()?;
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, Some(per_bucket))?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let mut matcher = match described {
        Some(_) => relpose::eval::oracle::learned_matcher(start.as_deref())?,
        None => relpose::eval::oracle::matcher_for(input, start.as_deref())?,
    };
    let net = match described {
        Some((weights, _)) => Some(load_net("small", weights)?),
        None => None,
    };
    let described = net.as_ref().zip(described.map(|d| d.1));
    let maps = relpose::eval::oracle::tuning_maps(&loaded, input, described)?;
    // Without a completion network every recurrent step sees the same inputs, so the layers are
    // fitted one after the other on the same maps, each starting from the one before.
    relpose::pose::tune::fit_layers(
        compute,
        &mut matcher,
        layers,
        iterations,
        |_, _| Ok(maps.clone()),
        print_trace,
    )?;
    relpose::files::write_json(out, &matcher, "matcher parameters")?;
    println!("wrote {}", out.display());
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn train(
    data: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    steps: usize,
    pairs_per_batch: usize,
    seed: u64,
    checkpoint_every: usize,
    (validate_every, validate_views): (usize, usize),
    lr_drop_at: Option<usize>,
    (resume, init): (bool, Option<PathBuf>),
    observation: relpose::synth::observe::Observation,
    descriptor: &DescriptorLossArgs,
) -> Result<()> {
    use relpose::train::{RunEvent, RunOptions, TrainOptions, run};
    // The run's files in OUT stay clear of what it reads (a resumed run's checkpoint is both,
    // on purpose): `--init OUT/weights.safetensors` would be overwritten at the end.
    let mut guard = relpose::files::Guard::new()
        .file("--init", init.as_deref())
        .file("--teacher", descriptor.teacher.as_deref())
        .input("the dataset", relpose::files::Input::dataset(data));
    for name in [
        "weights.safetensors",
        "weights-f16.safetensors",
        "options.json",
        "train.log",
    ] {
        guard = guard.output(format!("--out's {name}"), Some(&out.join(name)));
    }
    if !resume {
        guard = guard.output(
            "--out's checkpoint.safetensors",
            Some(&out.join("checkpoint.safetensors")),
        );
    }
    guard.check()?;
    let mut opts = TrainOptions::new(relpose::net::NetConfig::by_name(config)?);
    opts.descriptor_weight = descriptor.descriptor_weight;
    opts.descriptor_margin = descriptor.descriptor_margin;
    opts.descriptor_samples = descriptor.descriptor_samples;
    opts.hard_negatives = descriptor.hard_negatives;
    opts.descriptor_hinge = descriptor.descriptor_hinge;
    opts.descriptor_temperature = descriptor.descriptor_temperature;
    opts.stage = descriptor.stage;
    opts.teacher = descriptor.teacher.clone();
    opts.pull_weight = descriptor.pull_weight;
    opts.confidence_weight = descriptor.confidence_weight;
    opts.observed_to_completed = descriptor.observed_to_completed;
    opts.observed_negatives = descriptor.observed_negatives;
    opts.config.confidence = descriptor.confidence_weight > 0.0;
    opts.config.descriptor_skips = descriptor.descriptor_skips;
    opts.steps = steps;
    opts.pairs_per_batch = pairs_per_batch;
    opts.seed = seed;
    opts.checkpoint_every = checkpoint_every;
    opts.lr_drop_at = lr_drop_at;
    opts.observation = observation;
    let samples = 2 * opts.pairs_per_batch;
    let bar = progress_bar(steps, "steps");
    let start = std::time::Instant::now();
    let run_opts = RunOptions {
        out: out.to_path_buf(),
        resume,
        init,
        validate_every,
        validate_views,
    };
    let trainer = run(opts, data, &run_opts, |event| match event {
        RunEvent::Started {
            parameters,
            first_step,
        } => {
            bar.println(format!(
                "{parameters} parameters; {steps} steps of {samples} samples; starting at step {first_step}"
            ));
            bar.set_position(first_step as u64);
        }
        RunEvent::Step { step, loss, rate } => {
            bar.set_message(format!("loss {loss:.4}, {rate:.2} samples/s"));
            bar.set_position(step as u64);
        }
        RunEvent::Note(line) => bar.println(line),
    })?;
    bar.finish();
    println!(
        "done at step {} in {:.0} s; wrote {}",
        trainer.step,
        start.elapsed().as_secs_f64(),
        out.join("weights.safetensors").display()
    );
    Ok(())
}

/// One fitted step of `tune`: its losses and the g's it ended with.
pub(crate) fn print_trace(
    step: usize,
    trace: &relpose::pose::tune::TuneTrace,
    m: &relpose::pose::Matcher,
) {
    println!(
        "step {step}: loss {}",
        trace
            .losses
            .iter()
            .map(|l| format!("{l:.4}"))
            .collect::<Vec<_>>()
            .join(" -> ")
    );
    println!("  g = {:?}", m.consistency.steps[step]);
}

pub(crate) fn tune_pipeline(
    pairs: &std::path::Path,
    data: &std::path::Path,
    args: &PipelineArgs,
    per_bucket: usize,
    (iterations, layers): (usize, usize),
    out: &std::path::Path,
) -> Result<()> {
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let mut aligner = args.load()?;
    eprintln!(
        "relpose: fitting the matcher of one model for every pair, as `relpose align --one-model` runs it ({} steps)",
        aligner.options.steps_for(&aligner.model)
    );
    let scans: Vec<(Scan, Scan, relpose::Pose)> =
        relpose::eval::align::synthetic_pairs(&set, data, Some(per_bucket))?
            .into_iter()
            .map(|p| (p.a, p.b, p.truth))
            .collect();
    // A new matcher changes what the confidence means: calibrate again (`relpose calibrate`).
    let params = relpose::pipeline::tune::tune_params(
        &mut aligner,
        &scans,
        layers,
        iterations,
        print_trace,
    )?;
    relpose::files::write_json(out, &params, "pipeline parameters")?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `relpose calibrate`: the calibration fitted to the results' (confidence, right answer)
/// pairs, written into the parameters that gave them.
pub(crate) fn calibrate(results: &std::path::Path, refit: &RefitArgs) -> Result<()> {
    refit.check_out(&[results])?;
    use relpose::pipeline::calibrate::{Calibration, SUCCESS_DEG};
    let mut p = refit.params()?;
    let out = &refit.out;
    let samples = relpose::pipeline::calibrate::read_samples(results)?;
    let c =
        Calibration::fit(&samples).map_err(|e| relpose::Error::bad_file(results, e.to_string()))?;
    let right = samples.iter().filter(|s| s.1).count();
    println!(
        "{} pairs, {right} under {SUCCESS_DEG}°: probability = 1 / (1 + exp(-({:.3} + {:.3} ln(confidence + 0.001))))",
        samples.len(),
        c.offset,
        c.slope
    );
    for conf in [0.01, 0.05, 0.1, 0.2, 0.3, 0.5] {
        println!(
            "  confidence {conf:.2}: probability {:.2}",
            c.probability(conf)
        );
    }
    p.calibration = Some(c);
    // The curve is what gives the probabilities now, not an earlier evidence model.
    p.probability = None;
    drop_fallback(&mut p);
    relpose::files::write_json(out, &p, "pipeline parameters")?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `relpose calibrate --from-evidence`: the probability model fitted to the top hypotheses of
/// the results' pairs, written into the parameters that gave them, with an out-of-fold check
/// of what it says of the answers.
pub(crate) fn calibrate_from_evidence(results: &std::path::Path, refit: &RefitArgs) -> Result<()> {
    refit.check_out(&[results])?;
    use relpose::pipeline::calibrate::SUCCESS_DEG;
    use relpose::pipeline::probability::{FOLDS, feature_names, fit_from_results};
    let mut p = refit.params()?;
    let fit = fit_from_results(results)?;
    println!(
        "{} pairs, {} top hypotheses, {} of them under {SUCCESS_DEG}°; weights:",
        fit.pairs, fit.hypotheses, fit.right
    );
    for (name, w) in feature_names().iter().zip(&fit.model.weights) {
        println!("  {name:<28} {w:+.3}");
    }
    let sure: Vec<bool> = fit
        .held_out
        .iter()
        .filter(|(q, _)| *q >= 0.5)
        .map(|(_, ok)| *ok)
        .collect();
    let answers_right = fit.held_out.iter().filter(|(_, ok)| *ok).count();
    let sure_right = sure.iter().filter(|ok| **ok).count();
    println!(
        "out of fold ({FOLDS} folds): {} of {} answers at probability >= 0.5, {sure_right} of them right; {sure_right} of the {answers_right} right answers among them",
        sure.len(),
        fit.held_out.len(),
    );
    p.probability = Some(fit.model);
    // The model takes the curve's place.
    p.calibration = None;
    drop_fallback(&mut p);
    p.geometric_exit = fit.exit;
    match &p.geometric_exit {
        Some(g) => println!(
            "geometric exit: the refined geometric match is taken at once from an inlier share of {:.2} ({} val pairs, probability {:.3})",
            g.inliers, g.pairs, g.probability
        ),
        None => println!("geometric exit: none (no val pair's geometric match would be taken)"),
    }
    relpose::files::write_json(&refit.out, &p, "pipeline parameters")?;
    println!("wrote {}", refit.out.display());
    Ok(())
}

/// A fallback's threshold is on the probabilities it was fitted with: new ones leave it out,
/// and say so.
fn drop_fallback(p: &mut relpose::pipeline::PipelineParams) {
    if p.fallback.take().is_some() {
        println!(
            "the identity fallback, fitted on the earlier probabilities, is left out: fit it again on these parameters' results (relpose calibrate --fallback)"
        );
    }
}

/// `relpose calibrate --fallback`: the identity fallback fitted to the results' pairs (their
/// best hypotheses' probabilities, as these parameters gave them), written into the
/// parameters with everything else as it was.
pub(crate) fn calibrate_fallback(results: &std::path::Path, refit: &RefitArgs) -> Result<()> {
    refit.check_out(&[results])?;
    use relpose::pipeline::calibrate::SUCCESS_DEG;
    let mut p = refit.params()?;
    let samples = relpose::pipeline::fallback::read_samples(results)?;
    let fit = relpose::pipeline::fallback::fit(&samples)
        .map_err(|e| relpose::Error::bad_file(results, e.to_string()))?;
    println!(
        "{} pairs: mean rotation error {:.1}° answering the best hypothesis everywhere",
        fit.pairs, fit.mean_best
    );
    match &fit.fallback {
        Some(f) => println!(
            "fallback: the identity where the best hypothesis's probability is under {:.2}: mean {:.1}°; {} pairs fall back, {} of whose best hypotheses were under {SUCCESS_DEG}°; the identity's probability then {:.3}",
            f.below, fit.mean_fitted, f.pairs, fit.right_lost, f.probability
        ),
        None => {
            println!("fallback: none (the identity would raise the mean error at every threshold)")
        }
    }
    p.fallback = fit.fallback;
    relpose::files::write_json(&refit.out, &p, "pipeline parameters")?;
    println!("wrote {}", refit.out.display());
    Ok(())
}

/// `relpose select`: the choice among refined hypotheses fitted to the results' candidates,
/// written into the parameters that gave them, without their calibration (the confidence
/// becomes the selection's share).
pub(crate) fn select(results: &[PathBuf], refit: &RefitArgs) -> Result<()> {
    refit.check_out(&results.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
    use relpose::pipeline::calibrate::SUCCESS_DEG;
    use relpose::pipeline::select::{EVIDENCE, fit_choice};
    let mut p = refit.params()?;
    let out = &refit.out;
    let fit = fit_choice(results)?;
    println!(
        "{} pairs, {} with a candidate under {SUCCESS_DEG}°: right first choices {} before, {} with the selection (on the pairs it was fitted on)",
        fit.pairs, fit.reachable, fit.before, fit.after
    );
    for (name, w) in EVIDENCE.iter().zip(&fit.selection.weights) {
        println!("  {name:<28} {w:+.3}");
    }
    p.selection = Some(fit.selection);
    p.calibration = None;
    relpose::files::write_json(out, &p, "pipeline parameters")?;
    println!(
        "wrote {} (without a calibration: run `eval align --results` with it, then `relpose calibrate`)",
        out.display()
    );
    Ok(())
}
