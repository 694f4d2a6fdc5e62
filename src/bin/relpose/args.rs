//! Arguments shared by several commands: the pipeline's, a frame's, what calibrate and select refit, the synthetic dataset's, the descriptor loss's.

use super::*;

/// The parameters that `calibrate` and `select` fit into, and where the result goes.
#[derive(Args)]
pub(crate) struct RefitArgs {
    /// The pipeline parameters that gave the results (default: the shipped ones)
    #[arg(long)]
    pub(crate) params: Option<PathBuf>,
    /// The sensor model's parameters instead (`assets/model/pipeline-sensor64.json`), for
    /// results of pairs it aligned
    #[arg(long, conflicts_with = "params")]
    pub(crate) sensor: bool,
    /// Where to write the parameters with what was fitted (JSON)
    #[arg(long)]
    pub(crate) out: PathBuf,
}

impl RefitArgs {
    /// Refuses an `--out` that lands on the results read or on `--params`.
    pub(crate) fn check_out(&self, results: &[&std::path::Path]) -> Result<()> {
        let mut guard = relpose::files::Guard::new().file("--params", self.params.as_deref());
        for r in results {
            guard = guard.file("the results", Some(r));
        }
        guard.output("--out", Some(&self.out)).check()
    }

    /// The file given, or the shipped sensor or whole-face parameters.
    pub(crate) fn params(&self) -> Result<relpose::pipeline::PipelineParams> {
        use relpose::pipeline::{PipelineParams, shipped};
        match (&self.params, self.sensor) {
            (Some(path), _) => PipelineParams::read(path),
            (None, true) => shipped::sensor_params(),
            (None, false) => shipped::params(),
        }
    }
}

#[derive(Args)]
pub(crate) struct SynthGenerate {
    /// Number of rooms (25 views each)
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub(crate) rooms: Option<usize>,
    /// Cube-map face size s in pixels (even, 8-1024)
    #[arg(long, default_value_t = 64)]
    pub(crate) size: u32,
    /// Dataset seed: the same seed gives the same files
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// How each room's contents relate across its walls: independent (the default, what the
    /// shipped models were trained on) or tied (sofa or bed against one wall, the television
    /// facing it, windows on the side walls)
    #[arg(long, value_enum, default_value_t = relpose::synth::Layout::Independent)]
    pub(crate) layout: relpose::synth::Layout,
    /// Output folder (one subfolder per room)
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

/// The alignment's network, parameters and switches (shipped defaults).
#[derive(Args, Clone)]
pub(crate) struct PipelineArgs {
    /// Network weights (safetensors from `relpose train`); default: the shipped small model
    #[arg(long)]
    pub(crate) weights: Option<PathBuf>,
    /// Network configuration of --weights and --describer (default: small)
    #[arg(long)]
    pub(crate) config: Option<String>,
    /// Pipeline parameters (JSON from `relpose tune --pipeline`); default: the shipped ones.
    /// --weights or --params align every pair with one model
    #[arg(long)]
    pub(crate) params: Option<PathBuf>,
    /// Descriptors to match (default: the parameter file's)
    #[arg(long, value_enum)]
    pub(crate) descriptors: Option<relpose::pipeline::Descriptors>,
    /// A descriptor-stage network (`train --stage descriptor`, same config) that describes
    /// each completed panorama in place of the completion's own descriptor channels
    #[arg(long)]
    pub(crate) describer: Option<PathBuf>,
    /// Recurrent steps (1 = no recurrence); default: the aligning model's (the method's 3;
    /// the sensor model, which aligns real frames, 2: fitted on tum-rpy-val)
    #[arg(long)]
    pub(crate) steps: Option<usize>,
    /// Hypotheses returned, best first, each more than 10° of rotation from the others
    #[arg(long, default_value_t = relpose::pipeline::TOP, value_parser = top_count)]
    pub(crate) top: usize,
    /// Skip the final ICP on the observed points
    #[arg(long)]
    pub(crate) no_refine: bool,
    /// Do not keep "the scans did not move" (the identity) as a hypothesis
    #[arg(long)]
    pub(crate) no_identity: bool,
    /// Answer the identity where no hypothesis is probably right (the parameters' fitted
    /// fallback: the best hypothesis's probability under its threshold), as a pose graph over
    /// one sequence may prefer; the hypotheses stay in the top-k
    #[arg(long)]
    pub(crate) fallback: bool,
    /// The up check's tolerance, degrees: with each scan's up read from its completion and
    /// observed surfaces, hypotheses that turn A's up further than this from B's are set aside
    /// and the rest are levelled onto it
    #[arg(long, default_value_t = relpose::pipeline::UP_TOLERANCE_DEG, conflicts_with = "no_up", value_parser = up_tolerance)]
    pub(crate) up_tolerance: f64,
    /// No up check
    #[arg(long)]
    pub(crate) no_up: bool,
    /// No geometric hypotheses (the clouds' local-geometry features matched and fitted
    /// robustly, beside the steps' matches): the `ours-no-geometric` ablation
    #[arg(long)]
    pub(crate) no_geometric: bool,
    /// Take no answer from the geometric match alone (the parameters' geometric exit): every
    /// pair goes through the steps, as fitting the probability and the exit needs
    #[arg(long)]
    pub(crate) no_geometric_exit: bool,
    /// The sensor model's pipeline parameters (JSON, as `relpose select --sensor` or
    /// `relpose calibrate --sensor` write them); default: the shipped ones
    #[arg(long, conflicts_with = "one_model")]
    pub(crate) sensor_params: Option<PathBuf>,
    /// Align every pair with one model: without it (and without --weights and --params),
    /// pairs where a scan sees only a sensor's window of its front face go to the shipped
    /// sensor model and its parameters
    #[arg(long)]
    pub(crate) one_model: bool,
    /// Where kernels run: auto = the GPU adapter if one opens (the network runs on candle when
    /// that adapter is a CPU one, e.g. lavapipe)
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    pub(crate) device: DeviceChoice,
}

/// One RGB-D frame, named as `align` names scans (a 7-Scenes frame, `tum=DIR,index=N`,
/// `color=C,depth=D,intrinsics=fx:fy:cx:cy`), or with the flags below.
#[derive(Args)]
pub(crate) struct FrameArgs {
    /// The frame, in any scan form `align` takes: DIR/frame-NNNNNN (or one of its files),
    /// `tum=DIR[,index=N][,intrinsics=fx:fy:cx:cy][,dist=...]`, or
    /// `color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy[,scale=1000][,dist=...]`
    pub(crate) frame: Option<String>,
    /// TUM RGB-D sequence folder (rgb.txt, depth.txt, optional groundtruth.txt)
    #[arg(long, conflicts_with_all = ["frame", "color"])]
    pub(crate) tum: Option<PathBuf>,
    /// Entry of rgb.txt to load, with --tum
    #[arg(long, default_value_t = 0, requires = "tum")]
    pub(crate) index: usize,
    /// Colour image (generic input, with --depth and --intrinsics)
    #[arg(long, requires_all = ["depth", "intrinsics"], conflicts_with = "frame")]
    pub(crate) color: Option<PathBuf>,
    /// Depth image: 16-bit PNG or float EXR, metres = value / --depth-scale
    #[arg(long, requires = "color")]
    pub(crate) depth: Option<PathBuf>,
    /// fx:fy:cx:cy in pixels (required for --color/--depth; default for --tum: 525:525:319.5:239.5)
    #[arg(long, value_parser = parse_intrinsics)]
    pub(crate) intrinsics: Option<Intrinsics>,
    /// Lens distortion, OpenCV's k1:k2:p1:p2:k3, undone when the frame is read (--tum, --color)
    #[arg(long, value_parser = parse_distortion, conflicts_with = "frame")]
    pub(crate) dist: Option<Distortion>,
    /// Stored depth units per metre for --depth (1000 = millimetres)
    #[arg(long, default_value_t = 1000.0)]
    pub(crate) depth_scale: f64,
}

pub(crate) fn parse_distortion(s: &str) -> std::result::Result<Distortion, String> {
    Distortion::parse(s)
}

/// fx:fy:cx:cy, as scan specs write them (commas, the old separator here, are read too, with
/// a note).
pub(crate) fn parse_intrinsics(s: &str) -> std::result::Result<Intrinsics, String> {
    if s.contains(',') {
        eprintln!(
            "relpose: note: intrinsics `{s}`: write fx:fy:cx:cy, as scan names do (commas, the \
             old separator of --intrinsics, will go)"
        );
    }
    let v: Vec<f64> = s
        .split([':', ','])
        .map(|w| {
            w.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{w}` is not a number"))
        })
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [fx, fy, cx, cy] if fx > 0.0 && fy > 0.0 => Ok(Intrinsics { fx, fy, cx, cy }),
        _ => Err("expected fx:fy:cx:cy with fx, fy > 0".into()),
    }
}

impl FrameArgs {
    pub(crate) fn source(&self) -> Result<FrameSource> {
        if let Some(dir) = &self.tum {
            return Ok(FrameSource::Tum {
                dir: dir.clone(),
                index: self.index,
                intrinsics: self.intrinsics.unwrap_or(TUM_DEFAULT_INTRINSICS),
                distortion: self.dist,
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
                distortion: self.dist,
            });
        }
        use relpose::pipeline::spec::ScanSpec;
        match &self.frame {
            Some(f) => match ScanSpec::parse(f, std::path::Path::new(""))? {
                ScanSpec::Frame(source) => Ok(source),
                ScanSpec::Synthetic { .. } => Err(Error::BadInput(format!(
                    "`{f}` is a synthetic view, not a frame; `relpose synth preview` shows a \
                     dataset's views"
                ))),
            },
            None => Err(Error::BadInput(
                "no frame given: name one as `align` does (DIR/frame-000010, tum=DIR,index=N, \
                 color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy)"
                    .into(),
            )),
        }
    }
}

/// The descriptor loss's settings for `relpose train` (DESIGN.md §4); the defaults are the
/// shipped model's.
#[derive(clap::Args, Debug)]
pub(crate) struct DescriptorLossArgs {
    /// Weight of the contrastive descriptor loss in the total
    #[arg(long, default_value_t = 0.01)]
    pub(crate) descriptor_weight: f64,
    /// Hinge margin on the squared descriptor distance to a negative
    #[arg(long, default_value_t = 0.5)]
    pub(crate) descriptor_margin: f64,
    /// Pixels of A sampled per pair for the descriptor loss
    #[arg(long, default_value_t = 256)]
    pub(crate) descriptor_samples: usize,
    /// Share of those drawn from pixels A observed whose partner B did not observe (the
    /// completed partners a pair without overlap is matched through)
    #[arg(long, default_value_t = 0.0)]
    pub(crate) observed_to_completed: f64,
    /// Draw the negatives of those positives from B's observed pixels, where an observed
    /// pixel's nearest descriptor mostly lies when its partner was completed
    #[arg(long)]
    pub(crate) observed_negatives: bool,
    /// Negatives per positive: 0 = one random pixel of B; k = the hardest of k random pixels
    /// of B at least 0.3 m from the true partner
    #[arg(long, default_value_t = 0)]
    pub(crate) hard_negatives: usize,
    /// The negatives' hinge: on the squared distance (the original), on the distance, which
    /// still pushes apart descriptors that have collapsed together, or softmax: no hinge, the
    /// cross-entropy of the true partner among itself and all --hard-negatives negatives
    /// (InfoNCE), which ranks it against many pixels at once
    #[arg(long, value_enum, default_value_t = relpose::train::Hinge::Squared)]
    pub(crate) descriptor_hinge: relpose::train::Hinge,
    /// Temperature of the softmax loss on squared descriptor distances (0.01 to 100)
    #[arg(long, default_value_t = 0.25)]
    pub(crate) descriptor_temperature: f64,
    /// What to train: the completion network, or the descriptor network (the same network
    /// given whole ground-truth panoramas, on the descriptor loss alone) that a completion run
    /// can then pull towards with --teacher
    #[arg(long, value_enum, default_value_t = relpose::train::Stage::Completion)]
    pub(crate) stage: relpose::train::Stage,
    /// Weights of a descriptor-stage network: pull the completion's descriptors towards its
    /// descriptors of the ground-truth panorama
    #[arg(long)]
    pub(crate) teacher: Option<PathBuf>,
    /// Weight of that pull (squared L2 per pixel) in the total
    #[arg(long, default_value_t = 0.0)]
    pub(crate) pull_weight: f64,
    /// Add a confidence head (the completion's own depth error per pixel) with this weight on
    /// its L1 loss; 0 = no head
    #[arg(long, default_value_t = 0.0)]
    pub(crate) confidence_weight: f64,
    /// Give the descriptor head skips from the own colour encoder (full-resolution features);
    /// --init from weights without them starts that head fresh
    #[arg(long)]
    pub(crate) descriptor_skips: bool,
}

/// `--top`: 1 to 12 hypotheses.
pub(crate) fn top_count(text: &str) -> std::result::Result<usize, String> {
    match text.parse::<usize>() {
        Ok(k) if (1..=12).contains(&k) => Ok(k),
        _ => Err(format!("`{text}`: expected a count from 1 to 12")),
    }
}

/// `--up-tolerance`: an angle in (0, 180] degrees.
pub(crate) fn up_tolerance(text: &str) -> std::result::Result<f64, String> {
    let t: f64 = text.parse().map_err(|e| format!("{e}"))?;
    match relpose::pipeline::gravity::tolerance_problem(t) {
        None => Ok(t),
        Some(p) => Err(format!("{p} (--no-up turns the check off)")),
    }
}

/// `--shard K/N`.
pub(crate) fn parse_shard(
    text: &str,
) -> std::result::Result<relpose::pipeline::batch::Shard, String> {
    relpose::pipeline::batch::Shard::parse(text)
}

impl PipelineArgs {
    /// The model files the flags name, as inputs no output may overwrite.
    pub(crate) fn guard(&self) -> relpose::files::Guard {
        relpose::files::Guard::new()
            .file("--weights", self.weights.as_deref())
            .file("--params", self.params.as_deref())
            .file("--sensor-params", self.sensor_params.as_deref())
            .file("--describer", self.describer.as_deref())
    }

    /// What the flags ask for, as the library's builder.
    pub(crate) fn builder(&self) -> relpose::pipeline::AlignerBuilder {
        let mut options = relpose::AlignOptions {
            steps: self.steps,
            top: self.top,
            ..Default::default()
        };
        if self.no_refine {
            options.refine = None;
        }
        options.identity_hypothesis = !self.no_identity;
        options.fallback = self.fallback;
        if self.no_geometric {
            options.geometric = None;
        }
        options.up_tolerance_deg = (!self.no_up).then_some(self.up_tolerance);
        relpose::pipeline::AlignerBuilder {
            weights: self.weights.clone(),
            config: self.config.clone(),
            params: self.params.clone(),
            sensor_params: self.sensor_params.clone(),
            one_model: self.one_model,
            descriptors: self.descriptors,
            describer: self.describer.clone(),
            geometric_exit: !self.no_geometric_exit,
            device: self.device,
            options,
        }
    }

    /// The aligner the flags ask for, said on stderr.
    pub(crate) fn load(&self) -> Result<relpose::Aligner> {
        let builder = self.builder();
        let gpu = open_gpu(self.device)?;
        let aligner = builder.build(gpu.as_ref())?;
        eprintln!(
            "relpose: {} ({}{})",
            aligner.describe(),
            builder.weights_name().display(),
            if builder.is_one_model() && !self.one_model {
                "; one model for every pair: --weights and --params replace the shipped pair of models"
            } else {
                ""
            }
        );
        Ok(aligner)
    }
}
