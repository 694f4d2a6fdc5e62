//! The relpose command line. Poses everywhere map points of scan A's camera frame (OpenCV:
//! x right, y down, z forward, metres) into scan B's: p_B = R p_A + t.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use relpose::geom::Intrinsics;
use relpose::geom::distortion::Distortion;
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
    /// Fit the confidence's calibration (the chance that the rotation error is under 10°) to
    /// the results of validation pairs and write the pipeline parameters with it
    Calibrate {
        /// Results with ground truth of the pipeline these parameters run: `eval align
        /// --results` on val pairs (lines of method `ours`) or `relpose batch` output
        results: PathBuf,
        /// Fit the probability on everything measured of each top hypothesis (its margin,
        /// rank, agreeing candidates and evidence; results of `relpose batch --candidates`)
        /// instead of a curve in the confidence alone, and the inlier share from which the
        /// geometric match is taken without the steps
        #[arg(long)]
        from_evidence: bool,
        #[command(flatten)]
        refit: RefitArgs,
    },
    /// Fit the choice among refined hypotheses (a softmax over their evidence) to validation
    /// results and write it into the parameters that gave them; calibrate again afterwards
    Select {
        /// Results with ground truth of validation pairs run with these parameters' matcher:
        /// `eval align --results` or `relpose batch --candidates` output
        #[arg(required = true)]
        results: Vec<PathBuf>,
        #[command(flatten)]
        refit: RefitArgs,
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
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 10)]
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
        /// Tune through the real pipeline (completions by the network of --weights, default the
        /// shipped one) instead of on --input's oracle maps; writes pipeline parameters
        #[arg(long)]
        pipeline: bool,
        /// Network weights for --pipeline; default: the shipped small model
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Descriptors for --pipeline (default: --start's, or the shipped parameters') or for
        /// --descriptor-net (default: learned)
        #[arg(long, value_enum)]
        descriptors: Option<relpose::pipeline::Descriptors>,
        /// For --pipeline: a descriptor-stage network that describes each completed panorama
        #[arg(long, requires = "pipeline")]
        describer: Option<PathBuf>,
        /// Tune on ground-truth cube maps with the descriptors this network gives each whole
        /// ground-truth panorama (a descriptor-stage network), as `eval oracle --descriptor-net`
        /// matches them, instead of --input's; without --start, from the shipped matcher
        #[arg(long, conflicts_with_all = ["pipeline", "input"])]
        descriptor_net: Option<PathBuf>,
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
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<u32>::new().range(1..), default_value_t = 2)]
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
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 40)]
        validate_views: usize,
        /// Steps after this one use a tenth of the learning rate
        #[arg(long)]
        lr_drop_at: Option<usize>,
        /// Continue from OUT/checkpoint.safetensors
        #[arg(long)]
        resume: bool,
        /// Start from these weights instead of a random initialisation (fine-tuning)
        #[arg(long, conflicts_with = "resume")]
        init: Option<PathBuf>,
        /// What each sample observes: the whole face (full), a Kinect window with its noise
        /// (kinect), or drawn sensors with the whole face now and then (sensor)
        #[arg(long, value_enum, default_value_t = relpose::synth::observe::Observation::Full)]
        observe: relpose::synth::observe::Observation,
        #[command(flatten)]
        descriptor: DescriptorLossArgs,
    },
    /// Align two scans: the pose that maps points of A's camera frame into B's, with a
    /// confidence. A and B: a 7-Scenes frame (DIR/frame-000010), a synthetic view
    /// (DATA/room_00012/view_03), `tum=DIR[,index=N][,intrinsics=fx:fy:cx:cy]`, or
    /// `color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy[,scale=1000]`
    Align {
        /// Scan A
        a: String,
        /// Scan B
        b: String,
        #[command(flatten)]
        pipeline: PipelineArgs,
        /// Write the answer as JSON (pose as in pair files, confidence, hypotheses, steps, seconds)
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write both scans' observed points in B's frame (A tinted orange, B blue) as PLY, and
        /// the same clouds drawn from above and from the front beside it (X.ply -> X.png)
        #[arg(long)]
        ply: Option<PathBuf>,
        /// Write each step's completed panoramas of A and B (colour, depth, semantics) as PNG
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Align every pair of a JSON Lines list ({"a": SCAN, "b": SCAN, "pose": ..., "id": ...,
    /// "bucket": ...}, paths relative to the list) into a JSON Lines results file; rerun with the
    /// same --out to continue. Exit code 2 when some pair failed
    Batch {
        /// The pair list
        pairs: PathBuf,
        /// Results (appended per pair; finished pairs are skipped on a rerun)
        #[arg(long)]
        out: PathBuf,
        /// Also write each pair's refined candidates with their evidence (and rotation errors,
        /// with ground truth), for `relpose select`
        #[arg(long)]
        candidates: bool,
        #[command(flatten)]
        pipeline: PipelineArgs,
    },
    /// Pairs of a folder of posed real frames (7-Scenes layout: frame-XXXXXX.color.{jpg,png},
    /// .depth.png, .pose.txt camera-to-world, camera-intrinsics.txt; or a TUM RGB-D sequence:
    /// rgb.txt, depth.txt, groundtruth.txt), sorted into the overlap buckets, as a `relpose
    /// batch` list with the ground-truth pose and bucket
    Pairs {
        /// The folder of frames
        dir: PathBuf,
        /// Pairs wanted in each overlap bucket (as many as exist, up to this)
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 20)]
        per_bucket: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames used at most, evenly spaced through the folder (every two are compared)
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..=relpose::limits::MAX_PAIR_FRAMES as u64), default_value_t = relpose::pipeline::pairs::DEFAULT_FRAMES)]
        frames: usize,
        /// A TUM sequence's camera, fx:fy:cx:cy in pixels (default: TUM's 525:525:319.5:239.5)
        #[arg(long, value_parser = parse_intrinsics)]
        intrinsics: Option<Intrinsics>,
        /// A TUM sequence's lens distortion, OpenCV's k1:k2:p1:p2:k3 (default: none); the
        /// frames are undistorted when read, and the list's scans carry it (`dist=`)
        #[arg(long, value_parser = parse_distortion)]
        dist: Option<Distortion>,
        /// The JSON Lines pair list
        #[arg(long)]
        out: PathBuf,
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

/// The parameters that `calibrate` and `select` fit into, and where the result goes.
#[derive(Args)]
struct RefitArgs {
    /// The pipeline parameters that gave the results (default: the shipped ones)
    #[arg(long)]
    params: Option<PathBuf>,
    /// The sensor model's parameters instead (`assets/model/pipeline-sensor64.json`), for
    /// results of pairs it aligned
    #[arg(long, conflicts_with = "params")]
    sensor: bool,
    /// Where to write the parameters with what was fitted (JSON)
    #[arg(long)]
    out: PathBuf,
}

impl RefitArgs {
    /// The file given, or the shipped sensor or whole-face parameters.
    fn params(&self) -> Result<relpose::pipeline::PipelineParams> {
        use relpose::pipeline::{PipelineParams, shipped};
        match (&self.params, self.sensor) {
            (Some(path), _) => PipelineParams::read(path),
            (None, true) => shipped::sensor_params(),
            (None, false) => shipped::params(),
        }
    }
}

#[derive(Args)]
struct SynthGenerate {
    /// Number of rooms (25 views each)
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    rooms: Option<usize>,
    /// Cube-map face size s in pixels (even, 8-1024)
    #[arg(long, default_value_t = 64)]
    size: u32,
    /// Dataset seed: the same seed gives the same files
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How each room's contents relate across its walls: independent (the default, what the
    /// shipped models were trained on) or tied (sofa or bed against one wall, the television
    /// facing it, windows on the side walls)
    #[arg(long, value_enum, default_value_t = relpose::synth::Layout::Independent)]
    layout: relpose::synth::Layout,
    /// Output folder (one subfolder per room)
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The alignment's network, parameters and switches (shipped defaults).
#[derive(Args, Clone)]
struct PipelineArgs {
    /// Network weights (safetensors from `relpose train`); default: the shipped small model
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Network configuration of --weights and --describer (default: small)
    #[arg(long)]
    config: Option<String>,
    /// Pipeline parameters (JSON from `relpose tune --pipeline`); default: the shipped ones.
    /// --weights or --params align every pair with one model
    #[arg(long)]
    params: Option<PathBuf>,
    /// Descriptors to match (default: the parameter file's)
    #[arg(long, value_enum)]
    descriptors: Option<relpose::pipeline::Descriptors>,
    /// A descriptor-stage network (`train --stage descriptor`, same config) that describes
    /// each completed panorama in place of the completion's own descriptor channels
    #[arg(long)]
    describer: Option<PathBuf>,
    /// Recurrent steps (1 = no recurrence)
    #[arg(long, default_value_t = 3)]
    steps: usize,
    /// Hypotheses returned, best first, each more than 10° of rotation from the others
    #[arg(long, default_value_t = relpose::pipeline::TOP, value_parser = top_count)]
    top: usize,
    /// Skip the final ICP on the observed points
    #[arg(long)]
    no_refine: bool,
    /// Do not keep "the scans did not move" (the identity) as a hypothesis
    #[arg(long)]
    no_identity: bool,
    /// The up check's tolerance, degrees: with each scan's up read from its completion and
    /// observed surfaces, hypotheses that turn A's up further than this from B's are set aside
    /// and the rest are levelled onto it
    #[arg(long, default_value_t = relpose::pipeline::UP_TOLERANCE_DEG, conflicts_with = "no_up", value_parser = up_tolerance)]
    up_tolerance: f64,
    /// No up check
    #[arg(long)]
    no_up: bool,
    /// No geometric hypotheses (the clouds' local-geometry features matched and fitted
    /// robustly, beside the steps' matches): the `ours-no-geometric` ablation
    #[arg(long)]
    no_geometric: bool,
    /// Take no answer from the geometric match alone (the parameters' geometric exit): every
    /// pair goes through the steps, as fitting the probability and the exit needs
    #[arg(long)]
    no_geometric_exit: bool,
    /// The sensor model's pipeline parameters (JSON, as `relpose select --sensor` or
    /// `relpose calibrate --sensor` write them); default: the shipped ones
    #[arg(long, conflicts_with = "one_model")]
    sensor_params: Option<PathBuf>,
    /// Align every pair with one model: without it (and without --weights and --params),
    /// pairs where a scan sees only a sensor's window of its front face go to the shipped
    /// sensor model and its parameters
    #[arg(long)]
    one_model: bool,
    /// Where kernels run: auto = the GPU adapter if one opens (the network runs on candle when
    /// that adapter is a CPU one, e.g. lavapipe)
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    device: DeviceChoice,
}

#[derive(Subcommand)]
enum EvalCommand {
    /// The paper's table from `relpose batch` results that carry ground truth (lines that
    /// name a "method", as `eval align --results` and the peers' scripts write, are tabled
    /// per method)
    Table {
        /// Results (JSON Lines from `relpose batch`)
        results: PathBuf,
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
    /// The whole pipeline on synthetic pairs: ours (3 steps + refinement), ours-nr (step 0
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

#[derive(Subcommand)]
enum SynthCommand {
    /// Draw test pairs per overlap bucket ([0.5,1], [0.1,0.5), [0,0.1)) with ground-truth poses
    Pairs {
        /// Dataset folder made by `relpose synth`
        dir: PathBuf,
        /// Pairs wanted in each overlap bucket
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 100)]
        per_bucket: usize,
        /// Which rooms to draw from: train, val or test
        #[arg(long, default_value = "test")]
        split: relpose::synth::dataset::Split,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// What each view's scan observes: the whole face, a Kinect window with its noise, or
        /// drawn sensors; overlaps are of the observed points, and `eval align` observes the
        /// same way
        #[arg(long, value_enum, default_value_t = relpose::synth::observe::Observation::Full)]
        observe: relpose::synth::observe::Observation,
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
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..), default_value_t = 6)]
        views: usize,
        /// Integer up-scaling
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<u32>::new().range(1..), default_value_t = 1)]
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
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<u32>::new().range(1..))]
        scale: Option<u32>,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
}

use relpose::pipeline::build::DeviceChoice;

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
    /// fx:fy:cx:cy in pixels (required for --color/--depth; default for --tum: 525:525:319.5:239.5)
    #[arg(long, value_parser = parse_intrinsics)]
    intrinsics: Option<Intrinsics>,
    /// Lens distortion, OpenCV's k1:k2:p1:p2:k3, undone when the frame is read (--tum, --color)
    #[arg(long, value_parser = parse_distortion, conflicts_with = "frame")]
    dist: Option<Distortion>,
    /// Stored depth units per metre for --depth (1000 = millimetres)
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f64,
}

fn parse_distortion(s: &str) -> std::result::Result<Distortion, String> {
    Distortion::parse(s)
}

/// fx:fy:cx:cy, as scan specs write them (commas, the old separator here, are read too).
fn parse_intrinsics(s: &str) -> std::result::Result<Intrinsics, String> {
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
    fn source(&self) -> Result<FrameSource> {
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
    relpose::scan::check_face_size(size)?;
    relpose::files::check_out(out)?;
    let scale = scale.unwrap_or((1024 / (4 * size)).max(1));
    let (w, h) = sheet::stack_sides(size, 4, scale);
    sheet::check_picture(w, h + sheet::SCALE_BAR_HEIGHT as u64)?;
    let frame = frame.source()?.load()?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let scan = Scan::from_frame(&frame, size, compute)?;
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
        "observed: {:.1}% of face 1, depth {near:.2}-{far:.2} m (2nd-98th percentile), normals on {:.1}% of it",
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
            let skipped = dataset::generate(
                &gpu,
                out,
                rooms,
                generate.size,
                generate.seed,
                generate.layout,
                |done, _| bar.set_position(done as u64),
            )?;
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
            observe,
            out,
        }) => {
            relpose::files::check_out(out)?;
            let bar = progress_bar(0, "rooms");
            let set =
                pairs::sample_pairs(dir, *per_bucket, *split, *seed, *observe, |done, total| {
                    bar.set_length(total as u64);
                    bar.set_position(done as u64);
                })?;
            bar.finish_and_clear();
            relpose::files::write_json(out, &set, "pair list")?;
            for name in relpose::geom::Bucket::ALL {
                let n = set.count(name);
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
            relpose::files::check_out(out)?;
            relpose::files::write_png_rgb(out, &preview::preview(dir, *views, *scale)?)?;
            println!(
                "wrote {} (per view, top to bottom: colour, depth, normal, semantic)",
                out.display()
            );
            Ok(())
        }
    }
}

/// Matcher parameters from a file: a bare matcher, or the matcher of pipeline parameters.
fn read_matcher(path: &std::path::Path) -> Result<relpose::pose::Matcher> {
    Ok(relpose::pipeline::PipelineParams::read(path)?.matcher)
}

/// The matcher that learned descriptors on ground truth are matched with (`eval oracle
/// --descriptor-net`, and where `tune --descriptor-net` starts): the given parameters', or
/// the shipped pipeline's (learned descriptors have no oracle g1 of their own).
fn learned_matcher(params: &Option<PathBuf>) -> Result<relpose::pose::Matcher> {
    match params {
        Some(p) => read_matcher(p),
        None => Ok(relpose::pipeline::shipped::params()?.matcher),
    }
}

/// Each pair's two views as a descriptor-stage network describes their whole ground-truth
/// panoramas.
fn describe_ground_truth(
    weights: &std::path::Path,
    loaded: &[(
        relpose::geom::Bucket,
        relpose::synth::View,
        relpose::synth::View,
        relpose::Pose,
    )],
) -> Result<
    Vec<(
        relpose::net::complete::Completion,
        relpose::net::complete::Completion,
    )>,
> {
    use relpose::net::complete::Completer;
    use relpose::net::train::ground_truth_input;
    let net = load_net("small", weights)?;
    let completer = Completer::candle(&net);
    let describe = |v| completer.complete_named(&ground_truth_input(v)?);
    loaded
        .iter()
        .map(|(_, a, b, _)| Ok((describe(a)?, describe(b)?)))
        .collect()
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
            for g in &mut m.consistency.steps {
                g.feat = input.default_feat_sigma();
            }
            Ok(m)
        }
    }
}

/// Weights and data made at different face sizes cannot meet: say which and where.
fn check_face_sizes(
    face: u32,
    weights: &std::path::Path,
    data_face: Option<u32>,
    data: &std::path::Path,
) -> Result<()> {
    match data_face {
        Some(s) if s != face => Err(Error::BadInput(format!(
            "weights {} complete {face}-pixel faces, but {} has {s}-pixel faces",
            weights.display(),
            data.display()
        ))),
        _ => Ok(()),
    }
}

fn load_net(config: &str, weights: &std::path::Path) -> Result<relpose::net::candle::CandleNet> {
    let spec = relpose::net::ModelSpec::new(relpose::net::NetConfig::by_name(config)?)?;
    relpose::net::candle::CandleNet::load(spec, weights, &candle_core::Device::Cpu)
}

/// `--weights` if given (in configuration `config`), else the shipped model; with its name.
fn load_net_or_shipped(
    config: &str,
    weights: &Option<PathBuf>,
) -> Result<(relpose::net::candle::CandleNet, PathBuf)> {
    use relpose::pipeline::shipped;
    Ok(match weights {
        Some(w) => (load_net(config, w)?, w.clone()),
        None => (shipped::net()?, PathBuf::from(shipped::WEIGHTS_NAME)),
    })
}

/// The completion network on the device asked for (`gpu` is what [`open_gpu`] opened for it).
fn completer(
    net: &relpose::net::candle::CandleNet,
    gpu: Option<&Gpu>,
    device: DeviceChoice,
) -> Result<relpose::net::complete::Completer> {
    relpose::pipeline::build::completer(net, gpu, device)
}

fn eval_descriptors(
    pairs: &std::path::Path,
    data: &std::path::Path,
    (weights, config, ground_truth, describer): (&Option<PathBuf>, &str, bool, &Option<PathBuf>),
    (per_bucket, per_class, seed): (usize, usize, u64),
    json: &Option<PathBuf>,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::eval::descriptors::{Tally, print_recall, score_pair};
    use relpose::eval::oracle::learned_feature_map;
    use relpose::net::complete::{NetInput, Planes};
    use relpose::net::train::ground_truth_input;
    use relpose::pipeline::{Descriptors, feature_map};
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
    let scans = pair_scans(&set, &chosen, &loaded)?;
    let kinds = [
        ("plain", Descriptors::ColorSemantic),
        ("learned", Descriptors::Learned),
        ("both", Descriptors::Both),
    ];
    let mut tallies = vec![Tally::default(); kinds.len()];
    let bar = progress_bar(scans.len(), "pairs");
    for (i, ((_, sa, sb, _), (_, va, vb, _))) in scans.iter().zip(&loaded).enumerate() {
        let maps: Vec<_> = if ground_truth {
            let complete = |v| completer.complete_named(&ground_truth_input(v)?);
            let (ca, cb) = (complete(va)?, complete(vb)?);
            kinds
                .iter()
                .map(|&(_, k)| {
                    (
                        learned_feature_map(va, &ca, k),
                        learned_feature_map(vb, &cb, k),
                    )
                })
                .collect()
        } else {
            let complete = |s: &Scan| {
                let c = completer.complete(&NetInput::alone(Planes::of_scan(s)))?;
                match &describer {
                    Some(d) => relpose::pipeline::describe_completion(d, s, c),
                    None => Ok(c),
                }
            };
            let (ca, cb) = (complete(sa)?, complete(sb)?);
            kinds
                .iter()
                .map(|&(_, k)| (feature_map(sa, Some(&ca), k), feature_map(sb, Some(&cb), k)))
                .collect()
        };
        let mut rng = relpose::rng::Rng::new(seed ^ (chosen[i] as u64).wrapping_mul(0x9E37_79B9));
        score_pair((va, vb), (sa, sb), &maps, per_class, &mut rng, &mut tallies);
        bar.set_position(i as u64 + 1);
    }
    bar.finish_and_clear();
    let rows: Vec<_> = kinds
        .iter()
        .zip(&tallies)
        .flat_map(|((name, _), t)| t.rows(name))
        .collect();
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
fn eval_completion(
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

fn complete(
    frame: &FrameArgs,
    weights: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    scale: u32,
    device: DeviceChoice,
) -> Result<()> {
    use relpose::net::complete::{NetInput, Planes};
    relpose::files::check_out(out)?;
    let net = load_net(config, weights)?;
    let (w, h) = sheet::stack_sides(net.spec.config.face, 5, scale);
    sheet::check_picture(w, h + sheet::SCALE_BAR_HEIGHT as u64)?;
    let gpu = open_gpu(device)?;
    let completer = completer(&net, gpu.as_ref(), device)?;
    let frame = frame.source()?.load()?;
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

fn eval(command: &EvalCommand) -> Result<()> {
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

/// `eval oracle`: the pose module on oracle inputs (and, with a descriptor-stage network, on
/// ground-truth cube maps with its descriptors), the rows in `methods` or all of them.
fn eval_oracle(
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
        let mut matcher = matcher_for(input, params)?;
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
        let mut matcher = learned_matcher(params)?;
        matcher.fit.mode = mode;
        // Each view's descriptors once, for both rows.
        let learned = describe_ground_truth(weights, &loaded)?;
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

#[allow(clippy::too_many_arguments)]
fn tune(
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
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, Some(per_bucket))?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let mut matcher = match described {
        Some(_) => learned_matcher(start)?,
        None => matcher_for(input, start)?,
    };
    let maps: Vec<_> = match described {
        None => loaded
            .iter()
            .map(|(_, a, b, t)| {
                (
                    relpose::eval::oracle::feature_map(a, input),
                    relpose::eval::oracle::feature_map(b, input),
                    *t,
                )
            })
            .collect(),
        Some((weights, kind)) => {
            use relpose::eval::oracle::learned_feature_map;
            describe_ground_truth(weights, &loaded)?
                .iter()
                .zip(&loaded)
                .map(|((la, lb), (_, a, b, t))| {
                    (
                        learned_feature_map(a, la, kind),
                        learned_feature_map(b, lb, kind),
                        *t,
                    )
                })
                .collect()
        }
    };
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
    (resume, init): (bool, Option<PathBuf>),
    observation: relpose::synth::observe::Observation,
    descriptor: &DescriptorLossArgs,
) -> Result<()> {
    use relpose::net::train::{RunEvent, RunOptions, TrainOptions, run};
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

/// The descriptor loss's settings for `relpose train` (DESIGN.md §4); the defaults are the
/// shipped model's.
#[derive(clap::Args, Debug)]
struct DescriptorLossArgs {
    /// Weight of the contrastive descriptor loss in the total
    #[arg(long, default_value_t = 0.01)]
    descriptor_weight: f64,
    /// Hinge margin on the squared descriptor distance to a negative
    #[arg(long, default_value_t = 0.5)]
    descriptor_margin: f64,
    /// Pixels of A sampled per pair for the descriptor loss
    #[arg(long, default_value_t = 256)]
    descriptor_samples: usize,
    /// Share of those drawn from pixels A observed whose partner B did not observe (the
    /// completed partners a pair without overlap is matched through)
    #[arg(long, default_value_t = 0.0)]
    observed_to_completed: f64,
    /// Draw the negatives of those positives from B's observed pixels, where an observed
    /// pixel's nearest descriptor mostly lies when its partner was completed
    #[arg(long)]
    observed_negatives: bool,
    /// Negatives per positive: 0 = one random pixel of B; k = the hardest of k random pixels
    /// of B at least 0.3 m from the true partner
    #[arg(long, default_value_t = 0)]
    hard_negatives: usize,
    /// The negatives' hinge: on the squared distance (the original), on the distance, which
    /// still pushes apart descriptors that have collapsed together, or softmax: no hinge, the
    /// cross-entropy of the true partner among itself and all --hard-negatives negatives
    /// (InfoNCE), which ranks it against many pixels at once
    #[arg(long, value_enum, default_value_t = relpose::net::train::Hinge::Squared)]
    descriptor_hinge: relpose::net::train::Hinge,
    /// Temperature of the softmax loss on squared descriptor distances (0.01 to 100)
    #[arg(long, default_value_t = 0.25)]
    descriptor_temperature: f64,
    /// What to train: the completion network, or the descriptor network (the same network
    /// given whole ground-truth panoramas, on the descriptor loss alone) that a completion run
    /// can then pull towards with --teacher
    #[arg(long, value_enum, default_value_t = relpose::net::train::Stage::Completion)]
    stage: relpose::net::train::Stage,
    /// Weights of a descriptor-stage network: pull the completion's descriptors towards its
    /// descriptors of the ground-truth panorama
    #[arg(long)]
    teacher: Option<PathBuf>,
    /// Weight of that pull (squared L2 per pixel) in the total
    #[arg(long, default_value_t = 0.0)]
    pull_weight: f64,
    /// Add a confidence head (the completion's own depth error per pixel) with this weight on
    /// its L1 loss; 0 = no head
    #[arg(long, default_value_t = 0.0)]
    confidence_weight: f64,
    /// Give the descriptor head skips from the own colour encoder (full-resolution features);
    /// --init from weights without them starts that head fresh
    #[arg(long)]
    descriptor_skips: bool,
}

/// `--top`: 1 to 12 hypotheses.
fn top_count(text: &str) -> std::result::Result<usize, String> {
    match text.parse::<usize>() {
        Ok(k) if (1..=12).contains(&k) => Ok(k),
        _ => Err(format!("`{text}`: expected a count from 1 to 12")),
    }
}

/// `--up-tolerance`: an angle in (0, 180] degrees.
fn up_tolerance(text: &str) -> std::result::Result<f64, String> {
    let t: f64 = text.parse().map_err(|e| format!("{e}"))?;
    match relpose::pipeline::gravity::tolerance_problem(t) {
        None => Ok(t),
        Some(p) => Err(format!("{p} (--no-up turns the check off)")),
    }
}

impl PipelineArgs {
    /// What the flags ask for, as the library's builder.
    fn builder(&self) -> relpose::pipeline::AlignerBuilder {
        let mut options = relpose::AlignOptions {
            steps: self.steps,
            top: self.top,
            ..Default::default()
        };
        if self.no_refine {
            options.refine = None;
        }
        options.identity_hypothesis = !self.no_identity;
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
    fn load(&self) -> Result<relpose::Aligner> {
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

fn fmt_row(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:>10.6}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn angle_deg(p: &relpose::Pose) -> f64 {
    relpose::geom::rotation_error_deg(p, &relpose::Pose::identity())
}

fn observed_centroid(scan: &Scan) -> nalgebra::Vector3<f64> {
    relpose::geom::metrics::centroid(&scan.observed_points())
}

/// Where `align --ply X.ply` draws its clouds: X.png beside it.
fn overlay_path(ply: &std::path::Path) -> PathBuf {
    ply.with_extension("png")
}

fn align(
    a: &str,
    b: &str,
    args: &PipelineArgs,
    (json, ply, png): (&Option<PathBuf>, &Option<PathBuf>, &Option<PathBuf>),
) -> Result<()> {
    if let (Some(ply), Some(png)) = (ply, png) {
        if overlay_path(ply) == *png {
            return Err(Error::BadInput(format!(
                "--png {} is where --ply draws its clouds; name the steps' picture differently",
                png.display()
            )));
        }
    }
    for out in [json, ply, png].into_iter().flatten() {
        relpose::files::check_out(out)?;
    }
    let mut aligner = args.load()?;
    aligner.options.keep_maps = png.is_some();
    let (la, lb) = aligner.load_specs(a, b, std::path::Path::new(""))?;
    let r = aligner.align_loaded(&la, &lb)?;
    let (ca, cb) = (la.cloud(), lb.cloud());
    let p = r.pose;
    println!("A = {}", la.scan.source.display());
    println!("B = {}", lb.scan.source.display());
    if aligner.window.is_some() {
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
    println!(
        "The pose maps points of A's camera frame into B's (OpenCV axes: x right, y down, z forward; metres): p_B = R p_A + t"
    );
    println!("matrix (4x4, row-major):");
    for row in p.to_matrix4() {
        println!("  {}", fmt_row(&row));
    }
    let q = p.quaternion();
    println!(
        "quaternion (w, x, y, z): {:.6} {:.6} {:.6} {:.6}",
        q[0], q[1], q[2], q[3]
    );
    println!(
        "translation (m): {:.4} {:.4} {:.4}  (|t| = {:.3} m, rotation {:.2}°)",
        p.t.x,
        p.t.y,
        p.t.z,
        p.t.norm(),
        angle_deg(&p)
    );
    if r.selected {
        println!(
            "confidence: {:.3} (0-1: the chance that this is the right one of the refined hypotheses, by the selection fitted on validation pairs)",
            r.confidence
        );
    } else {
        let what = match r.confidence_kind {
            relpose::pipeline::ConfidenceKind::Margin => {
                "how much better each scan's observed points agree with the other's completion under this pose than under the best distinct alternative"
            }
            relpose::pipeline::ConfidenceKind::ObservedAgreement => {
                "how well each scan's observed points agree with the other's observed surfaces where this pose lays them there"
            }
            relpose::pipeline::ConfidenceKind::GeometricInliers => {
                "the share of A's points with a partner in B within 3 cm: the clouds' geometric match left no doubt, so it was taken without the recurrent steps"
            }
        };
        println!("confidence: {:.3} (0-1: {what})", r.confidence);
    }
    if let Some(p) = r.probability {
        println!("probability of a rotation error under 10°: {p:.2} (fitted on validation pairs)");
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
    // Camera-to-world (or camera-to-room) poses, where the sources have ground truth.
    if let (Some(ma), Some(mb)) = (la.scan.camera_to_world, lb.scan.camera_to_world) {
        let truth = relpose::Pose::between_cameras(&ma, &mb);
        println!(
            "ground truth from the scans' poses: rotation error {:.2}°, translation error {:.3} m",
            relpose::geom::rotation_error_deg(&p, &truth),
            relpose::geom::translation_error(&p, &truth, &observed_centroid(&la.scan))
        );
    }
    let t = &r.timings;
    println!(
        "time: {:.2} s (completion {:.2}, warp {:.2}, matching {:.2}, geometric {:.2}, scoring {:.2}, refinement {:.2})",
        r.seconds, t.completion, t.warp, t.matching, t.geometric, t.scoring, t.refinement
    );
    if let Some(path) = json {
        relpose::files::write_json(path, &r, "alignment")?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = ply {
        relpose::pipeline::show::write_ply(path, &ca, &cb, &p)?;
        println!(
            "wrote {} ({} points of A in B's frame, tinted orange; {} of B, tinted blue)",
            path.display(),
            ca.len(),
            cb.len()
        );
        let views = overlay_path(path);
        relpose::files::write_png_rgb(
            &views,
            &relpose::pipeline::show::overlay_image(&ca, &cb, &p)?,
        )?;
        println!(
            "wrote {} (the same clouds from above and from the front)",
            views.display()
        );
    }
    if let Some(path) = png {
        relpose::files::write_png_rgb(path, &relpose::pipeline::show::steps_image(&r, 2)?)?;
        println!(
            "wrote {} (per step: A's colour, depth, semantics, then B's)",
            path.display()
        );
    }
    Ok(())
}

/// Exit code of a batch in which some pair failed.
const SOME_PAIRS_FAILED: u8 = 2;

fn batch(
    pairs: &std::path::Path,
    out: &std::path::Path,
    candidates: bool,
    args: &PipelineArgs,
) -> Result<ExitCode> {
    use relpose::pipeline::batch::Outcome;
    // Read the list first: a bad list fails before the network loads.
    let list = relpose::pipeline::batch::read_pairs(pairs)?;
    let aligner = args.load()?;
    let bar = progress_bar(0, "pairs");
    let summary = relpose::pipeline::batch::run_pairs(
        pairs,
        &list,
        out,
        |p, base| {
            let (la, lb) = aligner.load_specs(&p.a, &p.b, base)?;
            let r = aligner.align_loaded(&la, &lb)?;
            Ok(Outcome::of(r, observed_centroid(&la.scan), candidates))
        },
        |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
    println!(
        "{} pairs: {} aligned, {} failed, {} done before; wrote {}",
        summary.pairs,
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

fn eval_table(results: &std::path::Path, method: &str, json: &Option<PathBuf>) -> Result<()> {
    let r = relpose::pipeline::batch::read_results(results)?;
    if r.pairs.is_empty() {
        return Err(Error::bad_file(
            results,
            format!(
                "no result carries ground truth (rot_err, trans_err); {} without, {} failed",
                r.no_truth, r.failed
            ),
        ));
    }
    let by_method = relpose::eval::by_method(r.pairs, method);
    let rows: Vec<_> = by_method
        .iter()
        .flat_map(|(m, v)| relpose::eval::rows(m, v))
        .collect();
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
    if let Some(path) = json {
        relpose::eval::write_json(path, &rows)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn eval_merge(
    files: &[PathBuf],
    markdown: bool,
    summary: bool,
    json: &Option<PathBuf>,
) -> Result<()> {
    let mut tables = Vec::new();
    for f in files {
        // A results file's lines without a method are named after the file.
        let method = relpose::eval::table::method_of_file(f);
        tables.push((f.clone(), relpose::eval::read_rows(f, &method)?));
    }
    let (rows, notes) = relpose::eval::merge(&tables);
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
        relpose::eval::write_json(path, &rows)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn eval_export(
    list: &std::path::Path,
    data: Option<&std::path::Path>,
    per_bucket: Option<usize>,
    size: u32,
    out: &std::path::Path,
) -> Result<()> {
    use relpose::eval::peers::{ExportPair, export, frame_points, scan_points};
    use std::collections::HashMap;
    relpose::scan::check_face_size(size)?;
    let mut known: HashMap<String, (Vec<relpose::eval::peers::Point>, nalgebra::Vector3<f64>)> =
        HashMap::new();
    let mut pairs = Vec::new();
    let base = list
        .parent()
        .map_or(PathBuf::from("."), std::path::Path::to_path_buf);
    match data {
        Some(data) => {
            let set = relpose::synth::pairs::PairSet::read(list)?;
            let loaded = relpose::eval::oracle::load_pairs(data, &set, per_bucket)?;
            let chosen = relpose::eval::oracle::select(&set, per_bucket);
            for (i, (bucket, a, b, truth)) in
                pair_scans(&set, &chosen, &loaded)?.into_iter().enumerate()
            {
                let p = &set.pairs[chosen[i]];
                let (na, nb) = (
                    a.source.display().to_string(),
                    b.source.display().to_string(),
                );
                for (name, scan) in [(&na, &a), (&nb, &b)] {
                    known
                        .entry(name.clone())
                        .or_insert_with(|| (scan_points(scan), observed_centroid(scan)));
                }
                pairs.push(ExportPair {
                    id: i.into(),
                    a: na,
                    b: nb,
                    truth: Some(truth),
                    bucket: Some(bucket.name().to_string()),
                    overlap: Some(p.overlap as f64),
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
            Ok((points, observed_centroid(&loaded.scan)))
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

/// `relpose pairs`: a batch list of a folder's frame pairs, with a count per bucket.
fn frame_pairs(
    dir: &std::path::Path,
    per_bucket: usize,
    seed: u64,
    frames: usize,
    camera: relpose::pipeline::pairs::TumCamera,
    out: &std::path::Path,
) -> Result<()> {
    use relpose::pipeline::pairs;
    relpose::files::check_out(out)?;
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
    println!("{} frames", found.frames);
    for name in relpose::geom::Bucket::ALL {
        let n = found.pairs.iter().filter(|p| p.bucket == name).count();
        let note = if n < per_bucket {
            " (the folder has no more)"
        } else {
            ""
        };
        println!("{:<10} {n} pairs{note}", name.name());
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// What the cameras of loaded synthetic pairs observe, as scans named `ROOM/view N` (with
/// the bucket and the ground truth); `chosen` are the pairs' indices in `set`.
fn pair_scans(
    set: &relpose::synth::pairs::PairSet,
    chosen: &[usize],
    loaded: &[(
        relpose::geom::Bucket,
        relpose::synth::View,
        relpose::synth::View,
        relpose::Pose,
    )],
) -> Result<Vec<(relpose::geom::Bucket, Scan, Scan, relpose::Pose)>> {
    chosen
        .iter()
        .zip(loaded)
        .map(|(&i, (k, a, b, t))| {
            let p = &set.pairs[i];
            let name = |v: usize| PathBuf::from(format!("{}/view {v}", p.room));
            let observe = |view, index| {
                set.observation
                    .observe_view(view, &p.room, index, name(index))
            };
            Ok((*k, observe(a, p.a)?, observe(b, p.b)?, *t))
        })
        .collect()
}

/// `eval align`'s methods: the name, and how the options differ from ours.
fn eval_methods(
    base: &relpose::AlignOptions,
    ablations: bool,
) -> Vec<(
    String,
    relpose::AlignOptions,
    Option<relpose::pose::MatchMode>,
)> {
    use relpose::pose::MatchMode;
    let mut v = vec![
        ("ours".to_string(), base.clone(), None),
        (
            "ours-nr".to_string(),
            relpose::AlignOptions {
                steps: 1,
                ..base.clone()
            },
            None,
        ),
        (
            "ours-nc".to_string(),
            relpose::AlignOptions {
                completion: false,
                ..base.clone()
            },
            None,
        ),
    ];
    if ablations {
        v.push((
            "ours-no-up".to_string(),
            relpose::AlignOptions {
                up_tolerance_deg: None,
                ..base.clone()
            },
            None,
        ));
        v.push((
            "ours-no-geometric".to_string(),
            relpose::AlignOptions {
                geometric: None,
                ..base.clone()
            },
            None,
        ));
        for (name, mode) in [
            ("ours-closed-form", MatchMode::ClosedForm),
            ("ours-irls-only", MatchMode::IrlsOnly),
            ("ours-spectral-only", MatchMode::SpectralOnly),
        ] {
            v.push((name.to_string(), base.clone(), Some(mode)));
        }
    }
    v
}

#[allow(clippy::too_many_arguments)]
fn eval_align(
    pairs: &std::path::Path,
    data: &std::path::Path,
    per_bucket: Option<usize>,
    json: &Option<PathBuf>,
    results: &Option<PathBuf>,
    ablations: bool,
    methods: &Option<Vec<String>>,
    args: &PipelineArgs,
) -> Result<()> {
    use relpose::eval::PairResult;
    use relpose::geom::{rotation_error_deg, translation_error};
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, per_bucket)?;
    let chosen = relpose::eval::oracle::select(&set, per_bucket);
    let mut aligner = args.load()?;
    check_face_sizes(
        aligner.face_size(),
        &args.builder().weights_name(),
        loaded.first().map(|p| p.1.size),
        data,
    )?;
    eprintln!(
        "relpose: scans observed as {:?} (from the pair list)",
        set.observation
    );
    let scans = pair_scans(&set, &chosen, &loaded)?;
    let base = aligner.options.clone();
    let base_matcher = aligner.model.params.matcher.clone();
    let base_window_matcher = aligner
        .window
        .as_ref()
        .map(|w| w.model.params.matcher.clone());
    let mut all_rows = Vec::new();
    let mut lines = String::new();
    let mut wanted = eval_methods(&base, ablations);
    wanted.push(("identity".into(), base.clone(), None));
    if let Some(m) = methods {
        if let Some(bad) = m.iter().find(|n| !wanted.iter().any(|(w, _, _)| w == *n)) {
            return Err(Error::BadInput(format!("--methods: no method `{bad}`")));
        }
        wanted.retain(|(w, _, _)| m.contains(w));
    }
    for (name, options, mode) in wanted {
        aligner.options = options;
        aligner.model.params.matcher = base_matcher.clone();
        if let (Some(w), Some(m)) = (&mut aligner.window, &base_window_matcher) {
            w.model.params.matcher = m.clone();
        }
        if let Some(mode) = mode {
            aligner.model.params.matcher.fit.mode = mode;
            if let Some(w) = &mut aligner.window {
                w.model.params.matcher.fit.mode = mode;
            }
        }
        let bar = progress_bar(scans.len(), &format!("pairs ({name})"));
        let mut out = Vec::new();
        let mut stages = relpose::pipeline::Timings::default();
        for (i, (bucket, a, b, truth)) in scans.iter().enumerate() {
            let r = if name == "identity" {
                None
            } else {
                let r = aligner.align(a, b)?;
                stages.add(&r.timings);
                Some(r)
            };
            let pose = r.as_ref().map_or(relpose::Pose::identity(), |r| r.pose);
            let hypotheses = r.as_ref().map_or(&[][..], |r| &r.hypotheses[..]);
            let result = PairResult {
                bucket: Some(*bucket),
                rot_err_deg: rotation_error_deg(&pose, truth),
                trans_err_m: translation_error(&pose, truth, &observed_centroid(a)),
                seconds: r.as_ref().map_or(0.0, |r| r.seconds),
                confidence: r.as_ref().map_or(0.0, |r| r.confidence),
                probability: r.as_ref().and_then(|r| r.probability),
                top_rot_err: None,
                pool_rot_err: None,
            };
            // Per hypothesis (best first): its score, its refined inlier share and its
            // rotation error, for studies of the selection and the confidence.
            let scores: Vec<f64> = hypotheses.iter().map(|h| h.score).collect();
            let inliers: Vec<f64> = hypotheses
                .iter()
                .map(|h| h.refinement.as_ref().map_or(0.0, |f| f.inliers_after))
                .collect();
            let errors: Vec<f64> = hypotheses
                .iter()
                .map(|h| rotation_error_deg(&h.pose, truth))
                .collect();
            let p = &set.pairs[chosen[i]];
            let mut line = serde_json::json!({"method": name, "room": p.room, "a": p.a,
                "b": p.b, "bucket": bucket.name(), "overlap": p.overlap,
                "rot_err": result.rot_err_deg, "trans_err": result.trans_err_m,
                "confidence": result.confidence, "probability": result.probability,
                "scores": scores, "inliers": inliers, "errors_deg": errors,
                "seconds": result.seconds});
            // Every refined candidate with its evidence, for `relpose select` (which reads the
            // `ours` lines only: the ablations leave them out, a quarter of the file each).
            if name == "ours" {
                line["candidates"] = relpose::pipeline::select::candidates_json(
                    r.as_ref().map_or(&[][..], |r| &r.candidates[..]),
                    Some(truth),
                );
            }
            lines += &line.to_string();
            lines.push('\n');
            out.push(result);
            bar.set_position(i as u64 + 1);
        }
        bar.finish_and_clear();
        let rows = relpose::eval::rows(&name, &out);
        print!("{}", relpose::eval::print_table(&rows));
        if name != "identity" {
            print_confidence_split(&out);
            if let Some(line) = relpose::eval::table::probability_split(&out, 0.5) {
                println!("{line}");
            }
            let n = out.len().max(1) as f64;
            println!(
                "seconds per pair by stage: completion {:.3}, warp {:.3}, matching {:.3}, scoring {:.3}, refinement {:.3}",
                stages.completion / n,
                stages.warp / n,
                stages.matching / n,
                stages.scoring / n,
                stages.refinement / n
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
fn print_confidence_split(results: &[relpose::eval::PairResult]) {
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

/// One fitted step of `tune`: its losses and the g's it ended with.
fn print_trace(step: usize, trace: &relpose::pose::tune::TuneTrace, m: &relpose::pose::Matcher) {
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

fn tune_pipeline(
    pairs: &std::path::Path,
    data: &std::path::Path,
    args: &PipelineArgs,
    per_bucket: usize,
    (iterations, layers): (usize, usize),
    out: &std::path::Path,
) -> Result<()> {
    let set = relpose::synth::pairs::PairSet::read(pairs)?;
    let loaded = relpose::eval::oracle::load_pairs(data, &set, Some(per_bucket))?;
    let mut aligner = args.load()?;
    let chosen = relpose::eval::oracle::select(&set, Some(per_bucket));
    let scans: Vec<(Scan, Scan, relpose::Pose)> = pair_scans(&set, &chosen, &loaded)?
        .into_iter()
        .map(|(_, a, b, t)| (a, b, t))
        .collect();
    relpose::pipeline::tune::tune(&mut aligner, &scans, layers, iterations, print_trace)?;
    // A new matcher changes what the confidence means: calibrate again (`relpose calibrate`).
    let params = relpose::pipeline::PipelineParams {
        calibration: None,
        probability: None,
        selection: None,
        ..aligner.model.params.clone()
    };
    relpose::files::write_json(out, &params, "pipeline parameters")?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `relpose calibrate`: the calibration fitted to the results' (confidence, right answer)
/// pairs, written into the parameters that gave them.
fn calibrate(results: &std::path::Path, refit: &RefitArgs) -> Result<()> {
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
    relpose::files::write_json(out, &p, "pipeline parameters")?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `relpose calibrate --from-evidence`: the probability model fitted to the top hypotheses of
/// the results' pairs, written into the parameters that gave them, with an out-of-fold check
/// of what it says of the answers.
fn calibrate_from_evidence(results: &std::path::Path, refit: &RefitArgs) -> Result<()> {
    use relpose::pipeline::calibrate::SUCCESS_DEG;
    use relpose::pipeline::probability::{
        Probability, feature_names, out_of_fold, read_pair_samples,
    };
    let mut p = refit.params()?;
    let defaults = relpose::AlignOptions::default();
    let pairs = read_pair_samples(results, relpose::pipeline::DISTINCT_DEG, defaults.top)?;
    let samples: Vec<(Vec<f64>, bool)> = pairs.iter().flatten().cloned().collect();
    let m = Probability::fit(&samples, pairs.len())
        .map_err(|e| relpose::Error::bad_file(results, e.to_string()))?;
    let right = samples.iter().filter(|s| s.1).count();
    println!(
        "{} pairs, {} top hypotheses, {right} of them under {SUCCESS_DEG}°; weights:",
        pairs.len(),
        samples.len()
    );
    for (name, w) in feature_names().iter().zip(&m.weights) {
        println!("  {name:<28} {w:+.3}");
    }
    let folds = 5;
    let held =
        out_of_fold(&pairs, folds).map_err(|e| relpose::Error::bad_file(results, e.to_string()))?;
    let sure: Vec<bool> = held
        .iter()
        .filter(|(q, _)| *q >= 0.5)
        .map(|(_, ok)| *ok)
        .collect();
    let answers_right = held.iter().filter(|(_, ok)| *ok).count();
    let sure_right = sure.iter().filter(|ok| **ok).count();
    println!(
        "out of fold ({folds} folds): {} of {} answers at probability >= 0.5, {sure_right} of them right; {sure_right} of the {answers_right} right answers among them",
        sure.len(),
        held.len(),
    );
    p.probability = Some(m);
    // The model takes the curve's place.
    p.calibration = None;
    p.geometric_exit = relpose::pipeline::probability::fit_geometric_exit(results)?;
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

/// `relpose select`: the choice among refined hypotheses fitted to the results' candidates,
/// written into the parameters that gave them, without their calibration (the confidence
/// becomes the selection's share).
fn select(results: &[PathBuf], refit: &RefitArgs) -> Result<()> {
    use relpose::pipeline::calibrate::SUCCESS_DEG;
    use relpose::pipeline::select::{Candidate, EVIDENCE, Selection, read_candidates};
    let mut p = refit.params()?;
    let out = &refit.out;
    let mut pairs = Vec::new();
    for r in results {
        pairs.extend(read_candidates(r)?);
    }
    let s = Selection::fit(&pairs)?;
    let right = |h: &[Candidate], k: usize| h.get(k).is_some_and(|c| c.1 < SUCCESS_DEG);
    let preferred = |h: &[Candidate]| s.preferred(h.iter().map(|c| &c.0[..]));
    let before = pairs.iter().filter(|h| right(h, 0)).count();
    let after = pairs
        .iter()
        .filter(|h| preferred(h).is_some_and(|k| right(h, k)))
        .count();
    let reachable = pairs
        .iter()
        .filter(|h| h.iter().any(|c| c.1 < SUCCESS_DEG))
        .count();
    println!(
        "{} pairs, {reachable} with a candidate under {SUCCESS_DEG}°: right first choices {before} before, {after} with the selection (on the pairs it was fitted on)",
        pairs.len()
    );
    for (name, w) in EVIDENCE.iter().zip(&s.weights) {
        println!("  {name:<28} {w:+.3}");
    }
    p.selection = Some(s);
    p.calibration = None;
    relpose::files::write_json(out, &p, "pipeline parameters")?;
    println!(
        "wrote {} (without a calibration: run `eval align --results` with it, then `relpose calibrate`)",
        out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so `relpose ... | head` panicked on the first write after the
    // reader left; a command-line tool ends quietly there, as cat and grep do.
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    relpose::net::keep_freed_memory();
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
        Command::Align {
            a,
            b,
            pipeline,
            json,
            ply,
            png,
        } => align(a, b, pipeline, (json, ply, png)),
        Command::Batch {
            pairs,
            out,
            candidates,
            pipeline,
        } => match batch(pairs, out, *candidates, pipeline) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
        Command::Pairs {
            dir,
            per_bucket,
            seed,
            frames,
            intrinsics,
            dist,
            out,
        } => frame_pairs(
            dir,
            *per_bucket,
            *seed,
            *frames,
            relpose::pipeline::pairs::TumCamera {
                intrinsics: *intrinsics,
                distortion: *dist,
            },
            out,
        ),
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
            init,
            observe,
            descriptor,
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
            (*resume, init.clone()),
            *observe,
            descriptor,
        ),
        Command::Tune {
            pairs,
            data,
            start,
            per_bucket,
            iterations,
            layers,
            out,
            device,
            pipeline: true,
            weights,
            descriptors,
            describer,
            ..
        } => tune_pipeline(
            pairs,
            data,
            &PipelineArgs {
                weights: weights.clone(),
                config: None,
                params: start.clone(),
                descriptors: *descriptors,
                describer: describer.clone(),
                steps: 3,
                top: relpose::pipeline::TOP,
                no_refine: true,
                no_identity: false,
                up_tolerance: relpose::pipeline::UP_TOLERANCE_DEG,
                no_up: false,
                no_geometric: false,
                no_geometric_exit: false,
                sensor_params: None,
                one_model: true,
                device: *device,
            },
            *per_bucket,
            (*iterations, *layers),
            out,
        ),
        Command::Select { results, refit } => select(results, refit),
        Command::Calibrate {
            results,
            from_evidence: true,
            refit,
        } => calibrate_from_evidence(results, refit),
        Command::Calibrate { results, refit, .. } => calibrate(results, refit),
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
            descriptors,
            descriptor_net,
            ..
        } => tune(
            pairs,
            data,
            (
                *input,
                descriptor_net.as_ref().map(|w| {
                    (
                        w,
                        descriptors.unwrap_or(relpose::pipeline::Descriptors::Learned),
                    )
                }),
            ),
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
