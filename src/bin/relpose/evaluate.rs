//! `relpose eval align` and `relpose eval export`: the library's evaluation on synthetic pairs, printed, and the pairs written for the peers.

use super::*;

pub(crate) fn eval_export(
    list: &std::path::Path,
    data: Option<&std::path::Path>,
    per_bucket: Option<usize>,
    size: u32,
    out: &std::path::Path,
) -> Result<()> {
    use relpose::eval::peers::{ExportPair, export, frame_points, scan_points};
    use std::collections::HashMap;
    relpose::scan::check_face_size(size)?;
    // OUT/pairs.jsonl is written whole at the end: never over the list it is made from.
    relpose::files::Guard::new()
        .file("the pair list", Some(list))
        .output("--out's pairs.jsonl", Some(&out.join("pairs.jsonl")))
        .check()?;
    let mut known: HashMap<String, (Vec<relpose::eval::peers::Point>, nalgebra::Vector3<f64>)> =
        HashMap::new();
    let mut pairs = Vec::new();
    let base = list
        .parent()
        .map_or(PathBuf::from("."), std::path::Path::to_path_buf);
    match data {
        Some(data) => {
            let set = relpose::synth::pairs::PairSet::read(list)?;
            let scans = relpose::eval::align::synthetic_pairs(&set, data, per_bucket)?;
            for (i, pair) in scans.into_iter().enumerate() {
                let (a, b) = (pair.a, pair.b);
                let (na, nb) = (
                    a.source.display().to_string(),
                    b.source.display().to_string(),
                );
                for (name, scan) in [(&na, &a), (&nb, &b)] {
                    known
                        .entry(name.clone())
                        .or_insert_with(|| (scan_points(scan), scan.observed_centroid()));
                }
                pairs.push(ExportPair {
                    id: i.into(),
                    a: na,
                    b: nb,
                    truth: Some(pair.truth),
                    bucket: Some(pair.bucket.name().to_string()),
                    overlap: pair.fields.get("overlap").and_then(|o| o.as_f64()),
                });
            }
        }
        None => {
            if per_bucket.is_some() {
                return Err(Error::BadInput(
                    "--per-bucket is for synthetic lists (with --data)".into(),
                ));
            }
            for (line, parsed) in relpose::pipeline::batch::read_pairs(list)? {
                let p = parsed.map_err(|e| Error::bad_file(list, format!("line {line}: {e}")))?;
                pairs.push(ExportPair {
                    id: p.fields.get("id").cloned().unwrap_or(line.into()),
                    a: p.a,
                    b: p.b,
                    truth: p.truth,
                    bucket: p
                        .fields
                        .get("bucket")
                        .and_then(|b| b.as_str())
                        .map(str::to_string),
                    overlap: p.fields.get("overlap").and_then(|o| o.as_f64()),
                });
            }
        }
    }
    let bar = progress_bar(pairs.len(), "pairs");
    let scans = export(
        out,
        &pairs,
        |name| {
            if let Some(k) = known.remove(name) {
                return Ok(k);
            }
            let loaded =
                relpose::pipeline::spec::ScanSpec::parse(name, &base)?.load(size, Compute::Cpu)?;
            let points = match &loaded.frame {
                Some(f) => frame_points(f),
                None => scan_points(&loaded.scan),
            };
            Ok((points, loaded.scan.observed_centroid()))
        },
        |i| bar.set_position(i as u64),
    )?;
    bar.finish_and_clear();
    println!(
        "wrote {} pairs and {scans} scans to {}",
        pairs.len(),
        out.display()
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_align(
    pairs: &std::path::Path,
    data: &std::path::Path,
    per_bucket: Option<usize>,
    json: &Option<PathBuf>,
    results: &Option<PathBuf>,
    ablations: bool,
    methods: &Option<Vec<String>>,
    args: &PipelineArgs,
) -> Result<()> {
    use relpose::eval::align::{self as eval, IDENTITY};
    args.guard()
        .file("the pair list", Some(pairs))
        .output("--json", json.as_deref())
        .output("--results", results.as_deref())
        .check()?;
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let scans = eval::synthetic_pairs(&set, data, per_bucket)?;
    let mut aligner = args.load()?;
    check_face_sizes(
        aligner.face_size(),
        &args.builder().weights_name(),
        scans.first().map(|p| p.a.size),
        data,
    )?;
    eprintln!(
        "relpose: scans observed as {:?} (from the pair list)",
        set.observation
    );
    let wanted = eval::chosen(
        eval::methods(&aligner.options, ablations),
        methods.as_deref(),
    )?;
    let mut all_rows = Vec::new();
    let mut lines = String::new();
    for method in &wanted {
        let bar = progress_bar(scans.len(), &format!("pairs ({})", method.name));
        let run = eval::run_method(&mut aligner, method, &scans, |done| {
            bar.set_position(done as u64)
        })?;
        bar.finish_and_clear();
        for line in &run.lines {
            lines += &line.to_string();
            lines.push('\n');
            if let Some(e) = line.get("error").and_then(|e| e.as_str()) {
                eprintln!("relpose: {} pair {}: {e}", method.name, line["line"]);
            }
        }
        let rows = relpose::eval::rows(&method.name, &run.results);
        print!("{}", relpose::eval::print_table(&rows));
        if run.failed > 0 {
            println!("{} pairs failed (left out of the table)", run.failed);
        }
        if method.name != IDENTITY {
            let out = &run.results;
            print_confidence_split(out);
            if let Some(line) = relpose::eval::table::probability_split(out, 0.5) {
                println!("{line}");
            }
            let n = out.len().max(1) as f64;
            let t = &run.stages;
            println!(
                "seconds per pair by stage: completion {:.3}, warp {:.3}, matching {:.3}, geometric {:.3}, scoring {:.3}, refinement {:.3}",
                t.completion / n,
                t.warp / n,
                t.matching / n,
                t.geometric / n,
                t.scoring / n,
                t.refinement / n
            );
        }
        all_rows.extend(rows);
    }
    if let Some(path) = json {
        relpose::eval::write_json(path, &all_rows)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = results {
        relpose::files::write_bytes_atomic(path, lines.as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Does confidence mean something: mean rotation error above and below the median confidence.
pub(crate) fn print_confidence_split(results: &[relpose::eval::PairResult]) {
    let mut c: Vec<f64> = results.iter().map(|r| r.confidence).collect();
    if c.len() < 2 {
        return;
    }
    c.sort_by(f64::total_cmp);
    let median = c[c.len() / 2];
    let mean = |f: &dyn Fn(&&relpose::eval::PairResult) -> bool| {
        let v: Vec<f64> = results.iter().filter(f).map(|r| r.rot_err_deg).collect();
        (v.iter().sum::<f64>() / v.len().max(1) as f64, v.len())
    };
    let (hi, nh) = mean(&|r| r.confidence >= median);
    let (lo, nl) = mean(&|r| r.confidence < median);
    println!(
        "confidence: median {median:.3}; mean rotation error {hi:.2}° on the {nh} pairs at or above it, {lo:.2}° on the {nl} below"
    );
}
