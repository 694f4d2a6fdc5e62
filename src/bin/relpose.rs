//! The relpose command line. Poses everywhere map points of scan A's camera frame (OpenCV:
//! x right, y down, z forward, metres) into scan B's: p_B = R p_A + t.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use relpose::geom::Intrinsics;
use relpose::scan::{FrameSource, TUM_DEFAULT_INTRINSICS, sheet};
use relpose::{Compute, Error, Gpu, Result, Scan};

#[derive(Parser)]
#[command(
    name = "relpose",
    version,
    about = "Relative pose between two RGB-D scans, even without overlap, via scene completion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the GPU adapter relpose would use (RELPOSE_ADAPTER, WGPU_BACKEND choose), its backend and limits
    Info,
    /// Work with single scans
    Scan {
        #[command(subcommand)]
        command: ScanCommand,
    },
    /// Benchmarks that print the paper's table (per overlap bucket) and write it as JSON
    Eval {
        #[command(subcommand)]
        command: EvalCommand,
    },
    /// Fit the pose module's g's on validation pairs (finite differences, backtracking line
    /// search, in log space) and write the matcher's parameters as JSON
    Tune {
        /// Pairs (from `relpose synth pairs`, e.g. with --split val)
        pairs: PathBuf,
        /// The dataset the pairs come from
        #[arg(long)]
        data: PathBuf,
        /// Which inputs to tune on
        #[arg(long, value_enum, default_value_t = relpose::eval::oracle::OracleInput::OracleComplete)]
        input: relpose::eval::oracle::OracleInput,
        /// Start from these parameters (JSON from an earlier tune) instead of the reference's
        #[arg(long)]
        start: Option<PathBuf>,
        /// Pairs used per overlap bucket
        #[arg(long, default_value_t = 10)]
        per_bucket: usize,
        /// Gradient steps per recurrent step
        #[arg(long, default_value_t = 5)]
        iterations: usize,
        /// Fit the first this many recurrent steps (the rest copy the last one fitted)
        #[arg(long, default_value_t = 3)]
        layers: usize,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
    /// Complete one frame into the 360° cube map with a trained network and write the
    /// panoramas: input colour, then completed colour, depth, normal and semantics
    Complete {
        #[command(flatten)]
        frame: FrameArgs,
        /// Network weights (safetensors from `relpose train`)
        #[arg(long)]
        weights: PathBuf,
        #[arg(long, default_value = "small")]
        config: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2)]
        scale: u32,
        /// Where the network runs: auto = WGSL on a real GPU, candle on the CPU otherwise
        /// (also on lavapipe, where candle is faster)
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
    /// Train the completion network on a synthetic dataset (CPU, candle); checkpoints go to
    /// OUT/checkpoint.safetensors, the weights alone to OUT/weights.safetensors (f32) and
    /// OUT/weights-f16.safetensors
    Train {
        /// Dataset made by `relpose synth` (its train split is used)
        #[arg(long)]
        data: PathBuf,
        /// Network configuration: small (64 px faces) or paper (160 px)
        #[arg(long, default_value = "small")]
        config: String,
        #[arg(long)]
        out: PathBuf,
        /// Total optimisation steps
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// View pairs per batch (two samples each)
        #[arg(long, default_value_t = 2)]
        pairs_per_batch: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 100)]
        checkpoint_every: usize,
        /// Validate (completion errors on the val split against the nearest-column baseline,
        /// into train.log) every this many steps; 0 = never
        #[arg(long, default_value_t = 500)]
        validate_every: usize,
        /// Views of the val split used for validation
        #[arg(long, default_value_t = 40)]
        validate_views: usize,
        /// Steps after this one use a tenth of the learning rate
        #[arg(long)]
        lr_drop_at: Option<usize>,
        /// Continue from OUT/checkpoint.safetensors
        #[arg(long)]
        resume: bool,
    },
    /// Synthetic rooms: `relpose synth --rooms N --size S --seed K --out DIR` renders a dataset
    /// (resumable: rerun the same command to continue); `synth pairs` and `synth preview` read one
    #[command(args_conflicts_with_subcommands = true)]
    Synth {
        #[command(subcommand)]
        command: Option<SynthCommand>,
        #[command(flatten)]
        generate: SynthGenerate,
    },
}

#[derive(Args)]
struct SynthGenerate {
    /// Number of rooms (25 views each)
    #[arg(long)]
    rooms: Option<usize>,
    /// Cube-map face size s in pixels (even, 8-1024)
    #[arg(long, default_value_t = 64)]
    size: u32,
    /// Dataset seed: the same seed gives the same files
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (one subfolder per room)
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Subcommand)]
enum EvalCommand {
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
        #[arg(long, default_value_t = 100)]
        views: usize,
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
    /// colour + semantic descriptors (plain-complete)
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
        #[arg(long)]
        per_bucket: Option<usize>,
        /// Matching mode (the appendix's ablations)
        #[arg(long, value_enum, default_value_t = relpose::pose::MatchMode::Both)]
        mode: relpose::pose::MatchMode,
        /// Matcher parameters (JSON from `relpose tune`); default: the reference's, with a g1
        /// suited to each input's descriptors
        #[arg(long)]
        params: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
}

#[derive(Subcommand)]
enum SynthCommand {
    /// Draw test pairs per overlap bucket ([0.5,1], [0.1,0.5), [0,0.1)) with ground-truth poses
    Pairs {
        /// Dataset folder made by `relpose synth`
        dir: PathBuf,
        /// Pairs wanted in each overlap bucket
        #[arg(long, default_value_t = 100)]
        per_bucket: usize,
        /// Which rooms to draw from: train, val or test
        #[arg(long, default_value = "test")]
        split: relpose::synth::dataset::Split,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output JSON
        #[arg(long)]
        out: PathBuf,
    },
    /// Contact sheet of rendered panoramas: colour, depth, normal, semantic per view
    Preview {
        /// Dataset folder made by `relpose synth`
        dir: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Number of views shown (first views of the first rooms)
        #[arg(long, default_value_t = 6)]
        views: usize,
        /// Integer up-scaling
        #[arg(long, default_value_t = 1)]
        scale: u32,
    },
}

#[derive(Subcommand)]
enum ScanCommand {
    /// Render a contact sheet of what relpose sees of one frame: colour, depth, normals and mask
    /// panoramas (s x 4s each, faces left / front / right / back), top to bottom
    Show {
        #[command(flatten)]
        frame: FrameArgs,
        /// Cube-map face size s in pixels (even, 8-1024)
        #[arg(long, default_value_t = 64)]
        size: u32,
        /// Output PNG
        #[arg(long)]
        out: PathBuf,
        /// Integer up-scaling of the sheet (default: enough for a width of about 1024 px)
        #[arg(long)]
        scale: Option<u32>,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum DeviceChoice {
    /// The GPU if an adapter opens, else the CPU
    Auto,
    Gpu,
    Cpu,
}

/// One RGB-D frame: a 7-Scenes-style frame path, `--tum DIR`, or `--color` with `--depth`.
#[derive(Args)]
struct FrameArgs {
    /// 7-Scenes-style frame: DIR/frame-NNNNNN or any of its files (.color.jpg, .depth.png,
    /// .pose.txt); camera-intrinsics.txt must be in DIR
    frame: Option<PathBuf>,
    /// TUM RGB-D sequence folder (rgb.txt, depth.txt, optional groundtruth.txt)
    #[arg(long, conflicts_with_all = ["frame", "color"])]
    tum: Option<PathBuf>,
    /// Entry of rgb.txt to load, with --tum
    #[arg(long, default_value_t = 0, requires = "tum")]
    index: usize,
    /// Colour image (generic input, with --depth and --intrinsics)
    #[arg(long, requires_all = ["depth", "intrinsics"], conflicts_with = "frame")]
    color: Option<PathBuf>,
    /// Depth image: 16-bit PNG or float EXR, metres = value / --depth-scale
    #[arg(long, requires = "color")]
    depth: Option<PathBuf>,
    /// fx,fy,cx,cy in pixels (required for --color/--depth; default for --tum: 525,525,319.5,239.5)
    #[arg(long, value_parser = parse_intrinsics)]
    intrinsics: Option<Intrinsics>,
    /// Stored depth units per metre for --depth (1000 = millimetres)
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f64,
}

fn parse_intrinsics(s: &str) -> std::result::Result<Intrinsics, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|w| {
            w.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{w}` is not a number"))
        })
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [fx, fy, cx, cy] if fx > 0.0 && fy > 0.0 => Ok(Intrinsics { fx, fy, cx, cy }),
        _ => Err("expected fx,fy,cx,cy with fx, fy > 0".into()),
    }
}

impl FrameArgs {
    fn source(&self) -> Result<FrameSource> {
        if let Some(dir) = &self.tum {
            return Ok(FrameSource::Tum {
                dir: dir.clone(),
                index: self.index,
                intrinsics: self.intrinsics.unwrap_or(TUM_DEFAULT_INTRINSICS),
            });
        }
        if let (Some(color), Some(depth), Some(intrinsics)) =
            (&self.color, &self.depth, self.intrinsics)
        {
            return Ok(FrameSource::Generic {
                color: color.clone(),
                depth: depth.clone(),
                intrinsics,
                depth_scale: self.depth_scale,
            });
        }
        match &self.frame {
            Some(f) => Ok(FrameSource::SevenScenes(f.clone())),
            None => Err(Error::BadInput(
                "no frame given: pass a 7-Scenes frame path, --tum DIR, or --color/--depth/--intrinsics".into(),
            )),
        }
    }
}

fn open_gpu(choice: DeviceChoice) -> Result<Option<Gpu>> {
    match choice {
        DeviceChoice::Cpu => Ok(None),
        DeviceChoice::Gpu => Gpu::new().map(Some),
        DeviceChoice::Auto => match Gpu::new() {
            Ok(g) => Ok(Some(g)),
            Err(e) => {
                eprintln!("relpose: {e}; using the CPU");
                Ok(None)
            }
        },
    }
}

fn info() -> Result<()> {
    for (i, a) in Gpu::adapters().iter().enumerate() {
        println!(
            "adapter {i}: {} ({:?}, {:?}, driver {} {})",
            a.name, a.device_type, a.backend, a.driver, a.driver_info
        );
    }
    let gpu = Gpu::new()?;
    let a = gpu.info();
    let l = gpu.limits();
    println!(
        "chosen: {} ({:?} via {:?})",
        a.name, a.device_type, a.backend
    );
    println!(
        "max storage buffer binding: {} MiB",
        l.max_storage_buffer_binding_size >> 20
    );
    println!("max buffer size: {} MiB", l.max_buffer_size >> 20);
    println!(
        "max workgroup storage: {} KiB (kernels keep to 16)",
        l.max_compute_workgroup_storage_size >> 10
    );
    println!(
        "max invocations per workgroup: {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "max workgroups per dimension: {}",
        l.max_compute_workgroups_per_dimension
    );
    println!("features: {:?}", gpu.device.features());
    Ok(())
}

fn scan_show(
    frame: &FrameArgs,
    size: u32,
    out: &std::path::Path,
    scale: Option<u32>,
    device: DeviceChoice,
) -> Result<()> {
    let frame = frame.source()?.load()?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let scan = Scan::from_frame(&frame, size, compute)?;
    let scale = scale.unwrap_or((1024 / scan.width()).max(1));
    relpose::files::write_png_rgb(out, &sheet::contact_sheet(&scan, scale))?;
    let observed = scan.mask.iter().filter(|m| **m == 1).count();
    let face = (size * size) as f64;
    let known_normals = scan.normal.iter().filter(|n| **n != [0.0; 3]).count();
    let (near, far) = sheet::depth_range(&scan.depth);
    println!(
        "{}: {}x{} frame -> face size {size} on {}",
        frame.source.display(),
        frame.width,
        frame.height,
        gpu.as_ref()
            .map_or("the CPU".to_string(), |g| g.info().name.clone())
    );
    println!(
        "observed: {:.1}% of face 1, depth {near:.2}-{far:.2} m, normals on {:.1}% of it",
        100.0 * observed as f64 / face,
        100.0 * known_normals as f64 / observed.max(1) as f64
    );
    if let Some(p) = frame.camera_to_world {
        println!("camera-to-world: {:?}", p.to_matrix4());
    }
    println!(
        "wrote {} (rows: colour, depth, normals, mask)",
        out.display()
    );
    Ok(())
}

fn progress_bar(total: usize, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total as u64);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} ({{per_sec}}, ETA {{eta}}) {{msg}}"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

fn synth(command: &Option<SynthCommand>, generate: &SynthGenerate) -> Result<()> {
    use relpose::synth::camera::BUCKETS;
    use relpose::synth::{dataset, pairs, preview};
    match command {
        None => {
            let (Some(rooms), Some(out)) = (generate.rooms, &generate.out) else {
                return Err(Error::BadInput(
                    "relpose synth needs --rooms N and --out DIR (or a subcommand: pairs, preview)"
                        .into(),
                ));
            };
            let gpu = Gpu::new()?;
            let bar = progress_bar(rooms * dataset::VIEWS_PER_ROOM, "views");
            let start = std::time::Instant::now();
            let skipped =
                dataset::generate(&gpu, out, rooms, generate.size, generate.seed, |done, _| {
                    bar.set_position(done as u64)
                })?;
            bar.finish();
            println!(
                "{rooms} rooms at face size {} in {} ({skipped} already complete) in {:.1} s on {}",
                generate.size,
                out.display(),
                start.elapsed().as_secs_f64(),
                gpu.info().name
            );
            Ok(())
        }
        Some(SynthCommand::Pairs {
            dir,
            per_bucket,
            split,
            seed,
            out,
        }) => {
            let bar = progress_bar(0, "rooms");
            let set = pairs::sample_pairs(dir, *per_bucket, *split, *seed, |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
            let json =
                serde_json::to_vec_pretty(&set).map_err(|e| Error::BadInput(e.to_string()))?;
            relpose::files::write_bytes_atomic(out, &json)?;
            for (k, name) in BUCKETS.iter().enumerate() {
                let n = set.count(k);
                let note = if n < *per_bucket {
                    " (the split has no more)"
                } else {
                    ""
                };
                println!("{name}: {n} pairs{note}");
            }
            println!(
                "wrote {} (poses map points of view a's camera frame into view b's)",
                out.display()
            );
            Ok(())
        }
        Some(SynthCommand::Preview {
            dir,
            out,
            views,
            scale,
        }) => {
            relpose::files::write_png_rgb(out, &preview::preview(dir, *views, *scale)?)?;
            println!(
                "wrote {} (per view, top to bottom: colour, depth, normal, semantic)",
                out.display()
            );
            Ok(())
        }
    }
}

fn read_matcher(path: &std::path::Path) -> Result<relpose::pose::Matcher> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text)
        .map_err(|e| Error::bad_file(path, format!("not matcher parameters: {e}")))
}

/// The matcher for an oracle input: given parameters, or the reference's with g1 for the input.
fn matcher_for(
    input: relpose::eval::oracle::OracleInput,
    params: &Option<PathBuf>,
) -> Result<relpose::pose::Matcher> {
    match params {
        Some(p) => read_matcher(p),
        None => {
            let mut m = relpose::pose::Matcher::default();
            for g in &mut m.steps {
                g.feat = input.default_feat_sigma();
            }
            Ok(m)
        }
    }
}

fn load_net(config: &str, weights: &std::path::Path) -> Result<relpose::net::candle::CandleNet> {
    let spec = relpose::net::ModelSpec::new(relpose::net::NetConfig::by_name(config)?)?;
    relpose::net::candle::CandleNet::load(spec, weights, &candle_core::Device::Cpu)
}

/// The completion network on the device asked for (`gpu` is what [`open_gpu`] opened for it).
fn completer<'a>(
    net: &'a relpose::net::candle::CandleNet,
    gpu: Option<&'a Gpu>,
    device: DeviceChoice,
) -> Result<relpose::net::complete::Completer<'a>> {
    use relpose::net::complete::Completer;
    match (device, gpu) {
        (DeviceChoice::Cpu, _) | (DeviceChoice::Auto, None) => Ok(Completer::Candle(net)),
        (DeviceChoice::Auto, Some(g)) => Completer::auto(net, Some(g)),
        (DeviceChoice::Gpu, Some(g)) => Ok(Completer::Wgsl(
            relpose::net::wgsl::WgslNet::from_candle(g, net)?,
        )),
        (DeviceChoice::Gpu, None) => Err(Error::Gpu("no GPU adapter opened".into())),
    }
}

#[allow(clippy::too_many_arguments)]
fn eval_completion(
    weights: &std::path::Path,
    data: &std::path::Path,
    config: &str,
    split: relpose::synth::dataset::Split,
    views: usize,
    json: &Option<PathBuf>,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::net::complete::{ANGLE_BINS, evaluate};
    let net = load_net(config, weights)?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    eprintln!("completing with {}", completer.describe());
    let loaded = relpose::net::complete::evaluation_views(data, split, views)?;
    let bar = progress_bar(loaded.len(), "views");
    let (model, baseline) = evaluate(&completer, &loaded, |i| bar.set_position(i as u64))?;
    bar.finish_and_clear();
    println!(
        "{} views of the {split:?} split, {} unobserved pixels",
        loaded.len(),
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
        let row = |name: &str, e: &relpose::net::complete::CompletionErrors| serde_json::json!({"method": name, "depth_l1": e.depth_l1(), "normal_deg": e.normal_mean_deg(), "semantic_acc": e.semantic_accuracy()});
        let per_angle: Vec<_> = (0..ANGLE_BINS)
            .map(|b| {
                let d = model.per_angle[b].0.max(1) as f64;
                serde_json::json!({"degrees_from_observed": [15 * b, 15 * (b + 1)], "pixels": model.per_angle[b].0,
                    "model_depth_l1": model.per_angle[b].1 / d, "nearest_column_depth_l1": baseline.per_angle[b].1 / d,
                    "model_normal_deg": model.per_angle[b].2 / d, "nearest_column_normal_deg": baseline.per_angle[b].2 / d})
            })
            .collect();
        let v = serde_json::json!({"rows": [row("model", &model), row("nearest-column", &baseline)], "per_angle": per_angle, "views": loaded.len()});
        relpose::files::write_bytes_atomic(
            path,
            serde_json::to_string_pretty(&v)
                .unwrap_or_default()
                .as_bytes(),
        )?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn complete(
    frame: &FrameArgs,
    weights: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    scale: u32,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::net::complete::scan_inputs;
    let net = load_net(config, weights)?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    let frame = frame.source()?.load()?;
    let scan = Scan::from_frame(&frame, net.spec.config.face, Compute::Cpu)?;
    let c = completer.complete(&scan_inputs(&scan))?;
    let (near, far) = sheet::depth_range(&c.depth);
    let img = sheet::stack(
        c.size,
        &[
            &|i| scan.color[i].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8),
            &|i| c.color[i].map(|v| (v * 255.0).round() as u8),
            &|i| sheet::depth_color(c.depth[i], near, far),
            &|i| sheet::normal_color(c.normal[i]),
            &|i| sheet::semantic_color(c.semantic[i]),
        ],
        scale,
    );
    relpose::files::write_png_rgb(out, &img)?;
    println!(
        "wrote {} (rows: input colour, completed colour, depth, normal, semantic), completed with {}",
        out.display(),
        completer.describe()
    );
    Ok(())
}

fn eval(command: &EvalCommand) -> Result<()> {
    use relpose::eval::oracle::{OracleInput, load_pairs, run};
    let (pairs, data, json, per_bucket, mode, params, device) = match command {
        EvalCommand::Completion {
            weights,
            data,
            config,
            split,
            views,
            json,
            device,
        } => {
            return eval_completion(weights, data, config, *split, *views, json, *device);
        }
        EvalCommand::Oracle {
            pairs,
            data,
            json,
            per_bucket,
            mode,
            params,
            device,
        } => (pairs, data, json, per_bucket, mode, params, device),
    };
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = load_pairs(data, &set, *per_bucket)?;
    let gpu = open_gpu(*device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let mut all_rows = Vec::new();
    for input in OracleInput::ALL {
        let mut matcher = matcher_for(input, params)?;
        matcher.mode = *mode;
        let bar = progress_bar(loaded.len(), &format!("pairs ({})", input.name()));
        let results = run(compute, &loaded, input, &matcher, |i| {
            bar.set_position(i as u64)
        })?;
        bar.finish_and_clear();
        let rows = relpose::eval::rows(input.name(), &results);
        print!("{}", relpose::eval::print_table(&rows));
        all_rows.extend(rows);
    }
    if let Some(path) = json {
        relpose::eval::write_json(path, &all_rows)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn tune(
    pairs: &std::path::Path,
    data: &std::path::Path,
    input: relpose::eval::oracle::OracleInput,
    start: &Option<PathBuf>,
    per_bucket: usize,
    (iterations, layers): (usize, usize),
    out: &std::path::Path,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::pose::tune::{from_vec, minimise, to_vec};
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, Some(per_bucket))?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let mut matcher = matcher_for(input, start)?;
    let maps: Vec<_> = loaded
        .iter()
        .map(|(_, a, b, t)| {
            (
                relpose::eval::oracle::feature_map(a, input),
                relpose::eval::oracle::feature_map(b, input),
                *t,
            )
        })
        .collect();
    // Without a completion network every recurrent step sees the same inputs, so the layers are
    // fitted one after the other, each starting from the one before.
    for step in 0..layers.min(matcher.steps.len()) {
        let loss = |x: &[f64]| {
            let mut m = matcher.clone();
            m.steps[step] = from_vec(x);
            let total: f64 = maps
                .iter()
                .map(
                    |(a, b, truth)| match relpose::pose::estimate(compute, a, b, &m, step) {
                        Ok(e) => {
                            (e.pose.r - truth.r).norm_squared()
                                + (e.pose.t - truth.t).norm_squared()
                        }
                        Err(_) => 8.0,
                    },
                )
                .sum();
            total / maps.len().max(1) as f64
        };
        let (best, trace) = minimise(loss, &to_vec(&matcher.steps[step]), iterations, 0.05, 0.5);
        matcher.steps[step] = from_vec(&best);
        println!(
            "step {step}: loss {}",
            trace
                .losses
                .iter()
                .map(|l| format!("{l:.4}"))
                .collect::<Vec<_>>()
                .join(" -> ")
        );
        println!("  g = {:?}", matcher.steps[step]);
        for later in step + 1..matcher.steps.len() {
            matcher.steps[later] = matcher.steps[step];
        }
    }
    let json = serde_json::to_vec_pretty(&matcher).map_err(|e| Error::BadInput(e.to_string()))?;
    relpose::files::write_bytes_atomic(out, &json)?;
    println!("wrote {}", out.display());
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn train(
    data: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    steps: usize,
    pairs_per_batch: usize,
    seed: u64,
    checkpoint_every: usize,
    (validate_every, validate_views): (usize, usize),
    lr_drop_at: Option<usize>,
    resume: bool,
) -> Result<()> {
    use relpose::net::complete::{evaluate, evaluation_views};
    use relpose::net::train::{TrainOptions, Trainer};
    let mut opts = TrainOptions::new(relpose::net::NetConfig::by_name(config)?);
    opts.steps = steps;
    opts.pairs_per_batch = pairs_per_batch.max(1);
    opts.seed = seed;
    opts.checkpoint_every = checkpoint_every.max(1);
    opts.lr_drop_at = lr_drop_at;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let checkpoint = out.join("checkpoint.safetensors");
    let mut trainer = if resume {
        Trainer::resume(opts.clone(), data, &checkpoint)?
    } else {
        Trainer::new(opts.clone(), data)?
    };
    let options_json =
        serde_json::to_vec_pretty(&opts).map_err(|e| Error::BadInput(e.to_string()))?;
    relpose::files::write_bytes_atomic(&out.join("options.json"), &options_json)?;
    println!(
        "{} parameters; {} steps of {} samples; starting at step {}",
        trainer.net.spec.parameter_count(),
        steps,
        2 * opts.pairs_per_batch,
        trainer.step
    );
    let bar = progress_bar(steps, "steps");
    bar.set_position(trainer.step as u64);
    let log_path = out.join("train.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| Error::io(&log_path, e))?;
    let val_views = match validate_every {
        0 => Vec::new(),
        _ => match evaluation_views(data, relpose::synth::dataset::Split::Val, validate_views) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("relpose: {e}; training without validation");
                Vec::new()
            }
        },
    };
    let validate_every = if val_views.is_empty() {
        0
    } else {
        validate_every
    };
    use std::io::Write;
    let start = std::time::Instant::now();
    let first = trainer.step;
    while trainer.step < steps {
        let (parts, total) = trainer.step()?;
        let rate = 2.0 * opts.pairs_per_batch as f64 * (trainer.step - first) as f64
            / start.elapsed().as_secs_f64();
        bar.set_message(format!("loss {total:.4}, {rate:.2} samples/s"));
        bar.set_position(trainer.step as u64);
        let _ = writeln!(
            log,
            "step {} loss {total:.5} rgb {:.5} normal {:.5} depth {:.5} semantic {:.5} descriptor {:.5} samples/s {rate:.2}",
            trainer.step, parts[0], parts[1], parts[2], parts[3], parts[4]
        );
        if trainer.step % opts.checkpoint_every == 0 || trainer.step == steps {
            trainer.save_checkpoint(&checkpoint)?;
            trainer.save_weights(&out.join("weights.safetensors"))?;
            trainer.net.save_f16(&out.join("weights-f16.safetensors"))?;
        }
        if validate_every > 0 && (trainer.step % validate_every == 0 || trainer.step == steps) {
            let completer = relpose::net::complete::Completer::Candle(&trainer.net);
            let (model, baseline) = evaluate(&completer, &val_views, |_| {})?;
            let line = format!(
                "validation step {} views {} depth_l1 {:.4} (nearest-column {:.4}, {:.1}% below) normal_deg {:.2} ({:.2}) semantic_acc {:.1} ({:.1})",
                trainer.step,
                val_views.len(),
                model.depth_l1(),
                baseline.depth_l1(),
                100.0 * (1.0 - model.depth_l1() / baseline.depth_l1()),
                model.normal_mean_deg(),
                baseline.normal_mean_deg(),
                model.semantic_accuracy(),
                baseline.semantic_accuracy()
            );
            bar.println(&line);
            let _ = writeln!(log, "{line}");
        }
    }
    bar.finish();
    println!(
        "done at step {} in {:.0} s; wrote {}",
        trainer.step,
        start.elapsed().as_secs_f64(),
        out.join("weights.safetensors").display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Info => info(),
        Command::Scan {
            command:
                ScanCommand::Show {
                    frame,
                    size,
                    out,
                    scale,
                    device,
                },
        } => scan_show(frame, *size, out, *scale, *device),
        Command::Synth { command, generate } => synth(command, generate),
        Command::Eval { command } => eval(command),
        Command::Complete {
            frame,
            weights,
            config,
            out,
            scale,
            device,
        } => complete(frame, weights, config, out, *scale, *device),
        Command::Train {
            data,
            config,
            out,
            steps,
            pairs_per_batch,
            seed,
            checkpoint_every,
            validate_every,
            validate_views,
            lr_drop_at,
            resume,
        } => train(
            data,
            config,
            out,
            *steps,
            *pairs_per_batch,
            *seed,
            *checkpoint_every,
            (*validate_every, *validate_views),
            *lr_drop_at,
            *resume,
        ),
        Command::Tune {
            pairs,
            data,
            input,
            start,
            per_bucket,
            iterations,
            layers,
            out,
            device,
        } => tune(
            pairs,
            data,
            *input,
            start,
            *per_bucket,
            (*iterations, *layers),
            out,
            *device,
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
