//! `relpose eval`: its subcommands, and the table and merge of results files.

use super::*;

#[derive(Subcommand)]
pub(crate) enum EvalCommand {
    /// The paper's table from `relpose batch` results that carry ground truth (lines that
    /// name a "method", as `eval align --results` and the peers' scripts write, are tabled
    /// per method)
    Table {
        /// Results (JSON Lines from `relpose batch`); several (the shards of one batch, say)
        /// are read as one, a pair answered in more than one counting once, by its last line
        #[arg(required = true)]
        results: Vec<PathBuf>,
        /// Method name in the table for lines that name none
        #[arg(long, default_value = "ours")]
        method: String,
        /// Write the rows as JSON (DESIGN.md §6 format)
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Several runs as one table: rows files (`--json` of eval table / align / oracle) and
    /// results files (JSON Lines; lines without a method take the file's name), by bucket
    Merge {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print Markdown instead of aligned text
        #[arg(long)]
        markdown: bool,
        /// With --markdown: one line per method, a column per bucket (mean (median) rotation
        /// error, share under 10°, mean translation error), and seconds per pair
        #[arg(long, requires = "markdown")]
        summary: bool,
        /// Write the merged rows as JSON
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Figures as PNG into OUT: the cumulative rotation error per bucket for every method
    /// (rotation-error.png) and confidence against error (confidence.png) from results files;
    /// completion error against the angle from the observed face (completion-by-angle.png)
    /// from `eval completion --json` files
    Plot {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Each pair's scans exactly as relpose observes them, for other registration systems
    /// (`benches/peers/`): OUT/clouds/*.ply in each scan's camera frame and OUT/pairs.jsonl
    /// with the ground truth. LIST: pairs from `synth pairs` (with --data) or a `relpose batch`
    /// list (real frames at their full resolution)
    Export {
        list: PathBuf,
        /// The dataset of a `synth pairs` list
        #[arg(long)]
        data: Option<PathBuf>,
        /// Use at most this many pairs per overlap bucket (synthetic lists)
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        per_bucket: Option<usize>,
        /// Face size of the scans (the network's: 64 for the shipped model); it sets which
        /// pixels are "observed" for the translation error's centroid
        #[arg(long, default_value_t = 64)]
        size: u32,
        #[arg(long)]
        out: PathBuf,
    },
    /// The whole pipeline on synthetic pairs: ours (the model's steps + refinement), ours-nr (step 0
    /// only), ours-nc (observed faces only, no completion), identity
    Align {
        /// Pairs from `relpose synth pairs`
        pairs: PathBuf,
        /// The dataset the pairs come from
        #[arg(long)]
        data: PathBuf,
        /// Use at most this many pairs per overlap bucket
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        per_bucket: Option<usize>,
        /// Write the rows as JSON (DESIGN.md §6 format)
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write every pair's result per method as JSON Lines (as `relpose batch` does)
        #[arg(long)]
        results: Option<PathBuf>,
        /// Also run the ablations of ours: without the up check (ours-no-up), without the
        /// geometric hypotheses (ours-no-geometric) and the matcher's (closed form, IRLS only,
        /// spectral only)
        #[arg(long)]
        ablations: bool,
        /// Only these methods (comma-separated: ours, ours-nr, ours-nc, identity)
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        #[command(flatten)]
        pipeline: PipelineArgs,
    },
    /// Descriptor recall without the matcher: for pixels of A with a ground-truth partner in B
    /// (surface points within 0.08 m, any face), is B's pixel with the nearest descriptor within
    /// 1, 5, 20 pixels of the partner; by observed/unobserved on each side, for the plain
    /// (colour + semantic), learned and combined descriptors of each view's own completion
    Descriptors {
        /// Pairs from `relpose synth pairs` (their observation is used)
        pairs: PathBuf,
        /// The dataset the pairs come from
        #[arg(long)]
        data: PathBuf,
        /// Network weights; default: the shipped small model
        #[arg(long)]
        weights: Option<PathBuf>,
        #[arg(long, default_value = "small")]
        config: String,
        /// Use at most this many pairs per overlap bucket
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 20)]
        per_bucket: usize,
        /// Queries per pair of each observed/unobserved class
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..10_000), default_value_t = 50)]
        per_class: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Give the network each view's whole ground-truth panorama (a descriptor-stage
        /// network, `train --stage descriptor`); the plain descriptors are then the ground
        /// truth's colour + semantics
        #[arg(long)]
        ground_truth: bool,
        /// A descriptor-stage network (`train --stage descriptor`) that describes each
        /// completed panorama: the learned rows are then its descriptors of the completion
        #[arg(long, conflicts_with = "ground_truth")]
        describer: Option<PathBuf>,
        /// Write the rows as JSON
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
    /// The completion network on unobserved pixels (depth L1, normal angle, semantic accuracy,
    /// by angular distance from the observed face) beside the copy-nearest-column baseline
    Completion {
        /// Network weights (safetensors from `relpose train`)
        #[arg(long)]
        weights: PathBuf,
        /// Dataset made by `relpose synth`
        #[arg(long)]
        data: PathBuf,
        #[arg(long, default_value = "small")]
        config: String,
        /// Split to evaluate on
        #[arg(long, default_value = "val")]
        split: relpose::synth::dataset::Split,
        /// Views evaluated (the first of each room, then the second, ...)
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 100)]
        views: usize,
        /// What each view's scan observes: the whole face, a Kinect window with its noise, or
        /// drawn sensors (the same per view on every run)
        #[arg(long, value_enum, default_value_t = relpose::synth::observe::Observation::Full)]
        observe: relpose::synth::observe::Observation,
        /// Write the rows as JSON
        #[arg(long)]
        json: Option<PathBuf>,
        /// Where the network runs: auto = WGSL on a real GPU, candle on the CPU otherwise
        /// (also on lavapipe, where candle is faster)
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
    /// The pose module on ground-truth cube maps: with perfect descriptors (oracle-complete,
    /// the method's upper bound), on the observed face only (oracle-observed), and with plain
    /// colour + semantic descriptors on the whole cube map (plain-complete) and on the observed
    /// face only (plain-observed)
    Oracle {
        /// Pairs from `relpose synth pairs`
        pairs: PathBuf,
        /// The dataset the pairs come from
        #[arg(long)]
        data: PathBuf,
        /// Write the rows as JSON (DESIGN.md §6 format)
        #[arg(long)]
        json: Option<PathBuf>,
        /// Use at most this many pairs per overlap bucket
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        per_bucket: Option<usize>,
        /// Matching mode (the appendix's ablations)
        #[arg(long, value_enum, default_value_t = relpose::pose::MatchMode::Both)]
        mode: relpose::pose::MatchMode,
        /// Matcher parameters (JSON from `relpose tune`); default: the reference's, with a g1
        /// suited to each input's descriptors
        #[arg(long)]
        params: Option<PathBuf>,
        /// Also match ground-truth cube maps with the descriptors this network gives each
        /// whole ground-truth panorama (a descriptor-stage network): rows learned-complete and
        /// both-complete, with --params or else the shipped pipeline's step-0 matcher
        #[arg(long)]
        descriptor_net: Option<PathBuf>,
        /// Only these rows, comma-separated (oracle-complete, oracle-observed, plain-complete,
        /// plain-observed, and with --descriptor-net learned-complete, both-complete)
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
}

pub(crate) fn eval(command: &EvalCommand) -> Result<()> {
    match command {
        EvalCommand::Completion {
            weights,
            data,
            config,
            split,
            views,
            observe,
            json,
            device,
        } => eval_completion(
            weights, data, config, *split, *views, *observe, json, *device,
        ),
        EvalCommand::Descriptors {
            pairs,
            data,
            weights,
            config,
            per_bucket,
            per_class,
            seed,
            ground_truth,
            describer,
            json,
            device,
        } => eval_descriptors(
            pairs,
            data,
            (weights, config, *ground_truth, describer),
            (*per_bucket, *per_class, *seed),
            json,
            *device,
        ),
        EvalCommand::Oracle {
            pairs,
            data,
            json,
            per_bucket,
            mode,
            params,
            descriptor_net,
            methods,
            device,
        } => eval_oracle(
            (pairs, data, *per_bucket),
            (*mode, params, descriptor_net.as_deref()),
            methods.as_deref(),
            json,
            *device,
        ),
        EvalCommand::Table {
            results,
            method,
            json,
        } => eval_table(results, method, json),
        EvalCommand::Merge {
            files,
            markdown,
            summary,
            json,
        } => eval_merge(files, *markdown, *summary, json),
        EvalCommand::Plot { files, out } => {
            for f in relpose::eval::plot::plot(files, out)? {
                println!("wrote {}", f.display());
            }
            Ok(())
        }
        EvalCommand::Export {
            list,
            data,
            per_bucket,
            size,
            out,
        } => eval_export(list, data.as_deref(), *per_bucket, *size, out),
        EvalCommand::Align {
            pairs,
            data,
            per_bucket,
            json,
            results,
            ablations,
            methods,
            pipeline,
        } => eval_align(
            pairs,
            data,
            *per_bucket,
            json,
            results,
            *ablations,
            methods,
            pipeline,
        ),
    }
}

pub(crate) fn eval_table(results: &[PathBuf], method: &str, json: &Option<PathBuf>) -> Result<()> {
    let mut guard = relpose::files::Guard::new();
    for (k, path) in results.iter().enumerate() {
        guard = guard.file(format!("results file {}", k + 1), Some(path));
    }
    guard.output("--json", json.as_deref()).check()?;
    let paths: Vec<&std::path::Path> = results.iter().map(PathBuf::as_path).collect();
    let r = relpose::pipeline::batch::read_results_files(&paths)?;
    if r.pairs.is_empty() {
        return Err(Error::bad_file(
            &results[0],
            format!(
                "no result carries ground truth (rot_err, trans_err); {} without, {} failed",
                r.no_truth, r.failed
            ),
        ));
    }
    let mut by_method = relpose::eval::by_method(r.pairs, method);
    // Doing nothing, on the same pairs: what the method has to beat on the user's own frames.
    if !r.identity.is_empty() && !by_method.iter().any(|(m, _)| m == "identity") {
        by_method.push(("identity".into(), r.identity));
    }
    let rows: Vec<_> = by_method
        .iter()
        .flat_map(|(m, v)| relpose::eval::rows(m, v))
        .collect();
    // The file first, then the terminal.
    if let Some(path) = json {
        relpose::eval::write_json(path, &rows)?;
    }
    print!("{}", relpose::eval::print_table(&rows));
    for (m, v) in &by_method {
        if let Some(line) = relpose::eval::table::probability_split(v, 0.5) {
            println!("{m}: {line}");
        }
    }
    if r.no_truth + r.failed > 0 {
        println!(
            "left out: {} pairs without ground truth, {} failed pairs",
            r.no_truth, r.failed
        );
    }
    if r.superseded > 0 {
        println!(
            "{} lines of pairs that a later line answers again (a rerun with other options, or \
             the same pair in several files) left out: each pair counts once, by its last line",
            r.superseded
        );
    }
    if let Some(path) = json {
        println!("wrote {}", path.display());
    }
    Ok(())
}

pub(crate) fn eval_merge(
    files: &[PathBuf],
    markdown: bool,
    summary: bool,
    json: &Option<PathBuf>,
) -> Result<()> {
    let mut guard = relpose::files::Guard::new();
    for (k, path) in files.iter().enumerate() {
        guard = guard.file(format!("file {}", k + 1), Some(path));
    }
    guard.output("--json", json.as_deref()).check()?;
    let mut tables = Vec::new();
    for f in files {
        // A results file's lines without a method are named after the file.
        let method = relpose::eval::table::method_of_file(f);
        tables.push((f.clone(), relpose::eval::read_rows(f, &method)?));
    }
    let (rows, notes) = relpose::eval::merge(&tables);
    // The file first, then the terminal.
    if let Some(path) = json {
        relpose::eval::write_json(path, &rows)?;
    }
    if summary {
        print!("{}", relpose::eval::print_summary_markdown(&rows));
    } else if markdown {
        print!("{}", relpose::eval::print_markdown(&rows));
    } else {
        print!("{}", relpose::eval::print_table(&rows));
    }
    for n in notes {
        eprintln!("relpose: {n}");
    }
    if let Some(path) = json {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
