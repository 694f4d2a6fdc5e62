//! The commands and their arguments, as clap parses them.

use super::*;

#[derive(Subcommand)]
pub(crate) enum Command {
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
        /// Fit the identity fallback instead: the threshold on the best hypothesis's
        /// probability below which answering the identity gives the least mean rotation
        /// error (results of `relpose batch` with these parameters, their probabilities)
        #[arg(long, conflicts_with = "from_evidence")]
        fallback: bool,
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
        /// shipped one) instead of on --input's oracle maps; writes pipeline parameters. It fits
        /// one model's matcher, as `relpose align --one-model` runs it with these weights and
        /// --start's parameters (3 steps; what each step sees does not depend on the refinement)
        #[arg(long)]
        pipeline: bool,
        /// Network weights for --pipeline; default: the shipped small model
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Network configuration of --weights (default: small)
        #[arg(long, requires = "weights")]
        config: Option<String>,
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
        /// Write the answer as JSON (everything printed, and more: README lists the keys)
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write both scans' observed points in B's frame (A tinted orange, B blue) as PLY
        #[arg(long)]
        ply: Option<PathBuf>,
        /// With --ply, also draw those clouds from above and from the front as a picture beside
        /// it (X.ply -> X.png)
        #[arg(long, requires = "ply")]
        ply_png: bool,
        /// Write each step's completed panoramas of A and B (colour, depth, semantics) as PNG
        #[arg(long)]
        png: Option<PathBuf>,
        /// Also print what the confidence measures, each step, the hypotheses, the up check,
        /// the refinement and the time per stage
        #[arg(long, short)]
        verbose: bool,
    },
    /// Align every pair of a JSON Lines list ({"a": SCAN, "b": SCAN, "pose": ..., "id": ...,
    /// "bucket": ...}, paths relative to the list) into a JSON Lines results file; rerun with the
    /// same --out to continue. Exit code 2 when some pair failed
    Batch {
        /// The pair list
        pairs: PathBuf,
        /// Results (appended per pair; finished pairs are skipped on a rerun, and one run at a
        /// time writes a file: a second is refused)
        #[arg(long)]
        out: PathBuf,
        /// Only every N-th pair from the K-th (0-based, in the list's order), as one task of a
        /// job array; its results go to OUT with `.shard-K-of-N` before the extension, and
        /// `eval table` reads the shards' files together
        #[arg(long, value_parser = parse_shard)]
        shard: Option<relpose::pipeline::batch::Shard>,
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

#[derive(Subcommand)]
pub(crate) enum SynthCommand {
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
pub(crate) enum ScanCommand {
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
