//! `relpose eval descriptors`, `eval completion`, `eval oracle` and `relpose complete`: the network and the matcher measured apart from the pipeline.

use super::*;

pub(crate) fn eval_descriptors(
    pairs: &std::path::Path,
    data: &std::path::Path,
    (weights, config, ground_truth, describer): (&Option<PathBuf>, &str, bool, &Option<PathBuf>),
    (per_bucket, per_class, seed): (usize, usize, u64),
    json: &Option<PathBuf>,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::eval::descriptors::print_recall;
    relpose::files::Guard::new()
        .file("the pair list", Some(pairs))
        .file("--weights", weights.as_deref())
        .file("--describer", describer.as_deref())
        .output("--json", json.as_deref())
        .check()?;
    let (net, weights_name) = load_net_or_shipped(config, weights)?;
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, Some(per_bucket))?;
    let chosen = relpose::eval::oracle::select(&set, Some(per_bucket));
    check_face_sizes(
        net.spec.config.face,
        &weights_name,
        loaded.first().map(|p| p.1.size),
        data,
    )?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    let describer_net = match describer {
        Some(w) => Some(load_net(config, w)?),
        None => None,
    };
    let describer = match &describer_net {
        Some(n) => Some(self::completer(n, gpu.as_ref(), device)?),
        None => None,
    };
    eprintln!(
        "completing with {}; scans observed as {:?} (from the pair list)",
        completer.describe(),
        set.observation
    );
    let scans = relpose::eval::align::synthetic_pairs(&set, data, Some(per_bucket))?;
    let bar = progress_bar(scans.len(), "pairs");
    let rows = relpose::eval::descriptors::recall(
        &completer,
        describer.as_ref(),
        &scans,
        &loaded,
        &chosen,
        ground_truth,
        (per_class, seed),
        |done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    let given = match ground_truth {
        true => "given its whole ground-truth panorama",
        false => "completed alone (observed pixels kept)",
    };
    println!(
        "{} pairs; each view {given}, {} weights",
        scans.len(),
        weights_name.display()
    );
    print!("{}", print_recall(&rows));
    if let Some(path) = json {
        relpose::files::write_json(path, &rows, "recall rows")?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_completion(
    weights: &std::path::Path,
    data: &std::path::Path,
    config: &str,
    split: relpose::synth::dataset::Split,
    views: usize,
    observe: relpose::synth::observe::Observation,
    json: &Option<PathBuf>,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::eval::completion::{ANGLE_BINS, evaluate};
    relpose::files::Guard::new()
        .file("--weights", Some(weights))
        .output("--json", json.as_deref())
        .check()?;
    let net = load_net(config, weights)?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    eprintln!("completing with {}", completer.describe());
    let loaded = relpose::eval::completion::evaluation_views(data, split, views)?;
    check_face_sizes(
        net.spec.config.face,
        weights,
        loaded.first().map(|v| v.size),
        data,
    )?;
    let bar = progress_bar(loaded.len(), "views");
    let (model, baseline) = evaluate(&completer, &loaded, observe, |i| bar.set_position(i as u64))?;
    bar.finish_and_clear();
    println!(
        "{} views of the {split:?} split observed as {observe:?} ({} skipped: the sensor saw nothing), {} unobserved pixels",
        model.views,
        loaded.len() - model.views,
        model.pixels
    );
    println!(
        "{:<16} {:>10} {:>12} {:>13}",
        "method", "depth L1 m", "normal deg", "semantic acc"
    );
    for (name, e) in [("model", &model), ("nearest-column", &baseline)] {
        println!(
            "{name:<16} {:>10.3} {:>12.1} {:>12.1}%",
            e.depth_l1(),
            e.normal_mean_deg(),
            e.semantic_accuracy()
        );
    }
    println!("depth L1 by angular distance from the observed face:");
    for b in 0..ANGLE_BINS {
        let (n, dm, _) = model.per_angle[b];
        let (_, db, _) = baseline.per_angle[b];
        let d = n.max(1) as f64;
        println!(
            "  {:>3}-{:<3} deg  model {:.3}  nearest-column {:.3}",
            15 * b,
            15 * (b + 1),
            dm / d,
            db / d
        );
    }
    let gain = 100.0 * (1.0 - model.depth_l1() / baseline.depth_l1());
    println!("unobserved depth L1: model {gain:.1}% below the baseline");
    if let Some(path) = json {
        let row = |name: &str, e: &relpose::eval::completion::CompletionErrors| serde_json::json!({"method": name, "depth_l1": e.depth_l1(), "normal_deg": e.normal_mean_deg(), "semantic_acc": e.semantic_accuracy()});
        let per_angle: Vec<_> = (0..ANGLE_BINS)
            .map(|b| {
                let d = model.per_angle[b].0.max(1) as f64;
                serde_json::json!({"degrees_from_observed": [15 * b, 15 * (b + 1)], "pixels": model.per_angle[b].0,
                    "model_depth_l1": model.per_angle[b].1 / d, "nearest_column_depth_l1": baseline.per_angle[b].1 / d,
                    "model_normal_deg": model.per_angle[b].2 / d, "nearest_column_normal_deg": baseline.per_angle[b].2 / d})
            })
            .collect();
        let v = serde_json::json!({"rows": [row("model", &model), row("nearest-column", &baseline)], "per_angle": per_angle, "views": loaded.len()});
        relpose::files::write_json(path, &v, "completion rows")?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

pub(crate) fn complete(
    frame: &FrameArgs,
    weights: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    scale: u32,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::net::complete::{NetInput, Planes};
    let source = frame.source()?;
    let mut guard = relpose::files::Guard::new().file("--weights", Some(weights));
    for input in source.inputs() {
        guard = guard.input("the frame", input);
    }
    guard.output("--out", Some(out)).check()?;
    let net = load_net(config, weights)?;
    let (w, h) = sheet::stack_sides(net.spec.config.face, 5, scale);
    sheet::check_picture(w, h + sheet::SCALE_BAR_HEIGHT as u64)?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    let frame = source.load()?;
    let scan = Scan::from_frame(&frame, net.spec.config.face, Compute::Cpu)?;
    let c = completer.complete(&NetInput::alone(Planes::of_scan(&scan)))?;
    let (near, far) = sheet::depth_range(&c.depth);
    let img = sheet::stack(
        c.size,
        &[
            &|i| relpose::scan::rgb8(scan.color[i]),
            &|i| c.color[i].map(|v| (v * 255.0).round() as u8),
            &|i| sheet::depth_color(c.depth[i], near, far),
            &|i| sheet::normal_color(c.normal[i]),
            &|i| sheet::semantic_color(c.semantic[i]),
        ],
        scale,
    );
    relpose::files::write_png_rgb(out, &sheet::with_depth_scale(&img, near, far))?;
    println!(
        "wrote {} (rows: input colour, completed colour, depth with its scale below, normal, semantic), completed with {}",
        out.display(),
        completer.describe()
    );
    Ok(())
}

/// `eval oracle`: the pose module on oracle inputs (and, with a descriptor-stage network, on
/// ground-truth cube maps with its descriptors), the rows in `methods` or all of them.
pub(crate) fn eval_oracle(
    (pairs, data, per_bucket): (&std::path::Path, &std::path::Path, Option<usize>),
    (mode, params, descriptor_net): (
        relpose::pose::MatchMode,
        &Option<PathBuf>,
        Option<&std::path::Path>,
    ),
    methods: Option<&[String]>,
    json: &Option<PathBuf>,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::eval::oracle::{OracleInput, learned_feature_map, load_pairs, run, run_maps};
    use relpose::pipeline::Descriptors;
    relpose::files::Guard::new()
        .file("the pair list", Some(pairs))
        .file("--params", params.as_deref())
        .file("--descriptor-net", descriptor_net)
        .output("--json", json.as_deref())
        .check()?;
    let mut known: Vec<&str> = OracleInput::ALL.iter().map(|i| i.name()).collect();
    if descriptor_net.is_some() {
        known.extend(["learned-complete", "both-complete"]);
    }
    if let Some(bad) = methods
        .unwrap_or_default()
        .iter()
        .find(|m| !known.contains(&m.as_str()))
    {
        return Err(Error::BadInput(format!(
            "--methods: no row `{bad}` (rows: {})",
            known.join(", ")
        )));
    }
    let wanted = |name: &str| methods.is_none_or(|m| m.iter().any(|x| x == name));
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = load_pairs(data, &set, per_bucket)?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let mut all_rows = Vec::new();
    for input in OracleInput::ALL.into_iter().filter(|i| wanted(i.name())) {
        let mut matcher = relpose::eval::oracle::matcher_for(input, params.as_deref())?;
        matcher.fit.mode = mode;
        let bar = progress_bar(loaded.len(), &format!("pairs ({})", input.name()));
        let results = run(compute, &loaded, input, &matcher, |i| {
            bar.set_position(i as u64)
        })?;
        bar.finish_and_clear();
        let rows = relpose::eval::rows(input.name(), &results);
        print!("{}", relpose::eval::print_table(&rows));
        all_rows.extend(rows);
    }
    let learned_rows: Vec<(&str, Descriptors)> = [
        ("learned-complete", Descriptors::Learned),
        ("both-complete", Descriptors::Both),
    ]
    .into_iter()
    .filter(|(name, _)| wanted(name))
    .collect();
    if let (Some(weights), false) = (descriptor_net, learned_rows.is_empty()) {
        let mut matcher = relpose::eval::oracle::learned_matcher(params.as_deref())?;
        matcher.fit.mode = mode;
        // Each view's descriptors once, for both rows.
        let learned =
            relpose::eval::oracle::describe_ground_truth(&load_net("small", weights)?, &loaded)?;
        for (name, kind) in learned_rows {
            let bar = progress_bar(loaded.len(), &format!("pairs ({name})"));
            let map = |i: usize| {
                let ((_, a, b, _), (la, lb)) = (&loaded[i], &learned[i]);
                Ok((
                    learned_feature_map(a, la, kind),
                    learned_feature_map(b, lb, kind),
                ))
            };
            let results = run_maps(compute, &loaded, map, &matcher, |i| {
                bar.set_position(i as u64)
            })?;
            bar.finish_and_clear();
            let rows = relpose::eval::rows(name, &results);
            print!("{}", relpose::eval::print_table(&rows));
            all_rows.extend(rows);
        }
    }
    if let Some(path) = json {
        relpose::eval::write_json(path, &all_rows)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
