//! `relpose align`, `relpose batch` and `relpose pairs`: aligning scans and making pair lists.

use super::*;

/// Where `align --ply X.ply --ply-png` draws its clouds: X.png beside it.
pub(crate) fn overlay_path(ply: &std::path::Path) -> PathBuf {
    ply.with_extension("png")
}

/// `relpose align`'s output files.
pub(crate) struct AlignOutputs<'a> {
    pub(crate) json: &'a Option<PathBuf>,
    pub(crate) ply: &'a Option<PathBuf>,
    /// Also draw the PLY's clouds as a picture beside it.
    pub(crate) ply_png: bool,
    pub(crate) png: &'a Option<PathBuf>,
}

pub(crate) fn align(
    a: &str,
    b: &str,
    args: &PipelineArgs,
    outputs: AlignOutputs,
    verbose: bool,
) -> Result<()> {
    let AlignOutputs {
        json,
        ply,
        ply_png,
        png,
    } = outputs;
    let overlay = ply.as_deref().filter(|_| ply_png).map(overlay_path);
    let mut guard = args.guard();
    for (name, spec) in [("scan A", a), ("scan B", b)] {
        let spec = relpose::pipeline::spec::ScanSpec::parse(spec, std::path::Path::new(""))?;
        for input in spec.inputs() {
            guard = guard.input(name, input);
        }
    }
    guard
        .output("--json", json.as_deref())
        .output("--ply", ply.as_deref())
        .output("--ply-png's picture of the clouds", overlay.as_deref())
        .output("--png", png.as_deref())
        .check()?;
    let mut aligner = args.load()?;
    aligner.options.keep_maps = png.is_some();
    let (la, lb) = aligner.load_specs(a, b, std::path::Path::new(""))?;
    for (name, loaded) in [(a, &la), (b, &lb)] {
        if let Some(warning) = loaded.frame.as_ref().and_then(|f| f.depth_warning()) {
            eprintln!("relpose: warning: {name}: {warning}");
        }
    }
    let r = aligner.align_loaded(&la, &lb)?;
    let (ca, cb) = (la.cloud(), lb.cloud());
    let p = r.pose;
    let truth = relpose::pipeline::report::TruthErrors::of(&p, &la.scan, &lb.scan);
    // The files first, then the terminal: a reader that leaves early (`| head`) or a full
    // stdout cannot cost them.
    let mut written = Vec::new();
    if let Some(path) = json {
        let value = relpose::pipeline::report::alignment_json(&r, [a, b], truth.as_ref());
        relpose::files::write_json(path, &value, "alignment")?;
        written.push(format!("wrote {}", path.display()));
    }
    if let Some(path) = ply {
        relpose::pipeline::show::write_ply(path, &ca, &cb, &p)?;
        written.push(format!(
            "wrote {} ({} points of A in B's frame, tinted orange; {} of B, tinted blue)",
            path.display(),
            ca.len(),
            cb.len()
        ));
    }
    if let Some(views) = &overlay {
        relpose::files::write_png_rgb(
            views,
            &relpose::pipeline::show::overlay_image(&ca, &cb, &p)?,
        )?;
        written.push(format!(
            "wrote {} (the same clouds from above and from the front)",
            views.display()
        ));
    }
    if let Some(path) = png {
        relpose::files::write_png_rgb(path, &relpose::pipeline::show::steps_image(&r, 2)?)?;
        written.push(format!(
            "wrote {} (per step: A's colour, depth, semantics, then B's)",
            path.display()
        ));
    }
    println!("A = {a}");
    println!("B = {b}");
    if verbose && aligner.window.is_some() {
        use relpose::pipeline::observed_share;
        let (sa, sb) = (observed_share(&la.scan), observed_share(&lb.scan));
        let model = if aligner.uses_window(&la.scan, &lb.scan) {
            "the sensor model"
        } else {
            "the whole-face model"
        };
        println!(
            "A sees {:.0}% of its front face, B {:.0}%: aligned with {model}",
            100.0 * sa,
            100.0 * sb
        );
    }
    println!("pose A -> B (p_B = R p_A + t; OpenCV camera axes, metres):");
    for row in p.to_matrix4() {
        println!("  {}", fmt_row(&row));
    }
    println!(
        "rotation {:.2}°, translation {:.3} m",
        angle_deg(&p),
        p.t.norm()
    );
    match r.probability {
        Some(pr) => println!(
            "confidence {:.3}, probability {pr:.2} that the rotation is right within 10°",
            r.confidence
        ),
        None => println!(
            "confidence {:.3} (no calibration for this model)",
            r.confidence
        ),
    }
    if r.fallback {
        let best = r.hypotheses.first();
        println!(
            "no hypothesis is probably right (the best, {:.1}° of rotation, has probability {}): the answer is the identity (--fallback); without it, that hypothesis",
            best.map_or(0.0, |h| angle_deg(&h.pose)),
            best.and_then(|h| h.probability)
                .map_or("none".to_string(), |p| format!("{p:.2}"))
        );
    }
    if let Some(t) = &truth {
        println!(
            "ground truth (the scans' poses): rotation error {:.2}°, translation error {:.3} m",
            t.rot_err, t.trans_err
        );
    }
    if verbose {
        print_details(&r, args);
    }
    println!("time {:.2} s", r.seconds);
    for line in written {
        println!("{line}");
    }
    Ok(())
}

/// What `align --verbose` adds: the pose's other forms, what the confidence measures, each
/// step, the hypotheses, the up check, the refinement and the time per stage.
fn print_details(r: &relpose::pipeline::Alignment, args: &PipelineArgs) {
    let p = r.pose;
    let q = p.quaternion();
    println!(
        "quaternion (w, x, y, z): {:.6} {:.6} {:.6} {:.6}",
        q[0], q[1], q[2], q[3]
    );
    println!("translation (m): {:.4} {:.4} {:.4}", p.t.x, p.t.y, p.t.z);
    let what = if r.selected {
        "the chance that this is the right one of the refined hypotheses, by the selection fitted on validation pairs"
    } else {
        match r.confidence_kind {
            relpose::pipeline::ConfidenceKind::Margin => {
                "how much better each scan's observed points agree with the other's completion under this pose than under the best distinct alternative"
            }
            relpose::pipeline::ConfidenceKind::ObservedAgreement => {
                "how well each scan's observed points agree with the other's observed surfaces where this pose lays them there"
            }
            relpose::pipeline::ConfidenceKind::GeometricInliers => {
                "the share of A's points with a partner in B within 3 cm: the clouds' geometric match left no doubt, so it was taken without the recurrent steps"
            }
        }
    };
    println!("confidence: {what}");
    if r.probability.is_some() {
        println!("probability: fitted on validation pairs for the model that aligned the pair");
    }
    for st in &r.steps {
        println!(
            "step {}: rotation {:>7.2}°, |t| {:.3} m, matcher confidence {:.3}, score {:.3}, {:.2} s{}",
            st.step,
            angle_deg(&st.pose),
            st.pose.t.norm(),
            st.confidence,
            st.score,
            st.seconds,
            st.failure
                .as_ref()
                .map_or(String::new(), |f| format!(" ({f})"))
        );
    }
    println!(
        "hypotheses (best first{}):",
        if r.selected {
            ", by the fitted selection"
        } else {
            ""
        }
    );
    for (k, h) in r.hypotheses.iter().enumerate() {
        println!(
            "  {}. agreement {:.3}, rotation {:>7.2}°, |t| {:.3} m ({})",
            k + 1,
            h.score,
            angle_deg(&h.pose),
            h.pose.t.norm(),
            h.source
        );
    }
    match &r.ups {
        Some([a, b]) => println!(
            "up check: A's up ({:.3}, {:.3}, {:.3}), B's up ({:.3}, {:.3}, {:.3}), each in its camera frame; hypotheses within {}° of them, levelled",
            a[0], a[1], a[2], b[0], b[1], b[2], args.up_tolerance
        ),
        None if args.no_up => println!("up check: off"),
        None if r.steps.is_empty() => {
            println!("up check: not run (the geometric match was taken without the steps)")
        }
        None => println!(
            "up check: stood aside (no up read from a scan, or no hypothesis within the tolerance)"
        ),
    }
    if let Some(f) = &r.refinement {
        println!(
            "refinement: {} (share of A's points with a partner in B within 3 cm: {:.1}% -> {:.1}%, {} iterations)",
            if f.kept { "kept" } else { "not kept" },
            100.0 * f.inliers_before,
            100.0 * f.inliers_after,
            f.iterations
        );
    }
    let t = &r.timings;
    println!(
        "time by stage: completion {:.2}, warp {:.2}, matching {:.2}, geometric {:.2}, scoring {:.2}, refinement {:.2} s",
        t.completion, t.warp, t.matching, t.geometric, t.scoring, t.refinement
    );
}

/// Exit code of a batch in which some pair failed.
pub(crate) const SOME_PAIRS_FAILED: u8 = 2;

pub(crate) fn batch(
    pairs: &std::path::Path,
    out: &std::path::Path,
    shard: Option<relpose::pipeline::batch::Shard>,
    candidates: bool,
    args: &PipelineArgs,
) -> Result<ExitCode> {
    use relpose::pipeline::batch::BatchOptions;
    let out = match shard {
        Some(s) => s.out_path(out),
        None => out.to_path_buf(),
    };
    args.guard()
        .file("the pair list", Some(pairs))
        .output("--out", Some(&out))
        .check()?;
    let builder = args.builder();
    let options = BatchOptions {
        options_hash: builder.batch_options_hash(candidates)?,
        shard,
    };
    let mut aligner = None;
    let bar = progress_bar(0, "pairs");
    let summary = relpose::pipeline::batch::run(
        pairs,
        &out,
        &options,
        |p, base| {
            // Loaded on the first pair to align: a list with nothing left to do needs no model.
            let aligner = match &mut aligner {
                Some(a) => a,
                None => aligner.insert(args.load()?),
            };
            aligner.align_pair(p, base, candidates)
        },
        |s| {
            for note in &s.notes {
                bar.suspend(|| eprintln!("relpose: {note}"));
            }
        },
        |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
    println!(
        "{} pairs{}: {} aligned, {} failed, {} done before; wrote {}",
        summary.pairs,
        match shard {
            Some(s) => format!(" (shard {}/{})", s.index, s.count),
            None => String::new(),
        },
        summary.aligned,
        summary.failed,
        summary.skipped,
        out.display()
    );
    Ok(if summary.failed > 0 {
        ExitCode::from(SOME_PAIRS_FAILED)
    } else {
        ExitCode::SUCCESS
    })
}

/// `relpose pairs`: a batch list of a folder's frame pairs, with a count per bucket.
pub(crate) fn frame_pairs(
    dir: &std::path::Path,
    per_bucket: usize,
    seed: u64,
    frames: usize,
    camera: relpose::pipeline::pairs::TumCamera,
    out: &std::path::Path,
) -> Result<()> {
    use relpose::pipeline::pairs;
    relpose::files::Guard::new()
        .input(
            "the folder's frames",
            relpose::files::Input::Folder {
                dir: dir.to_path_buf(),
                extensions: relpose::files::FRAME_FILES,
            },
        )
        .output("--out", Some(out))
        .check()?;
    let list_dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    pairs::check_nameable(dir, &list_dir)?;
    let bar = progress_bar(0, "frames read, then compared");
    let found = pairs::frame_pairs(dir, per_bucket, seed, frames, camera, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let text = pairs::batch_lines(&found.pairs, &list_dir)?;
    relpose::files::write_bytes_atomic(out, text.as_bytes())?;
    if found.left_out > 0 {
        println!(
            "{} frames left out: no depth image or no ground-truth pose within 20 ms of them",
            found.left_out
        );
    }
    if found.frames < found.available {
        println!(
            "{} of the folder's {} frames, evenly spaced (--frames {frames}; up to {} compare more)",
            found.frames,
            found.available,
            relpose::limits::MAX_PAIR_FRAMES
        );
    } else {
        println!("{} frames", found.frames);
    }
    for name in relpose::geom::Bucket::ALL {
        let n = found.pairs.iter().filter(|p| p.bucket == name).count();
        let of = found.compared[name.index()];
        let note = if n < per_bucket {
            " (the folder has no more)"
        } else {
            ""
        };
        println!("{:<10} {n} pairs, drawn from {of}{note}", name.name());
    }
    println!("wrote {}", out.display());
    Ok(())
}
