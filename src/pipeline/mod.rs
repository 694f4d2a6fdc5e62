//! The recurrent alignment (DESIGN.md §1 and §4, "Recurrent steps"): complete each scan,
//! match the completions, warp each scan into the other's cube map by the current pose,
//! complete again with both, match again; 3 steps in all (a model's parameters may fit fewer:
//! the sensor model runs 2, [`Model::steps`]), then a robust ICP on the clouds.
//!
//! Every step's matcher answers (two modes each, see `crate::pose::estimate_modes`), a
//! match of the observed faces alone, the clouds' geometric matches and the identity are kept
//! as hypotheses. Each is scored by how well it makes each scan's observed points agree with
//! the other scan's step-0 completion (completed alone, so that no hypothesis has been copied
//! into it); the best one is warped with in the next step. After the steps every distinct
//! hypothesis is refined and the model's choice takes one.
//!
//! The way in is [`Aligner`]: [`Aligner::shipped`] and one of [`Aligner::align_frames`],
//! [`Aligner::align_specs`] or [`Aligner::align_loaded`] do what `relpose align` does.

mod agreement;
mod alignment;
pub mod batch;
pub mod build;
pub mod calibrate;
pub mod fallback;
mod features;
pub mod gravity;
mod hypotheses;
mod linear;
mod model;
pub mod pairs;
pub mod probability;
pub mod refine;
pub mod report;
mod run;
pub mod select;
pub mod shipped;
#[cfg(feature = "plot")]
pub mod show;
pub mod spec;
pub mod tune;

use std::path::Path;
use std::time::Instant;

pub use agreement::{agreement, observed_agreement};
pub use alignment::{
    AlignOptions, Alignment, DISTINCT_DEG, Hypothesis, MODES, STEPS, StepMaps, StepResult, TOP,
    Timings, UP_TOLERANCE_DEG,
};
pub use build::AlignerBuilder;
pub(crate) use features::{PLAIN_DIM, join_descriptors, push_plain};
pub use features::{describe_completion, feature_map};
pub(crate) use hypotheses::distinct_in_order;
pub use model::{
    ConfidenceKind, Descriptors, Fallback, GeometricExit, Model, PipelineParams, UpCheck, Window,
};

use crate::error::{Error, Result};
use crate::gpu::{Compute, Gpu};
use crate::scan::{Frame, Scan};
use refine::Cloud;
use spec::{FRAME_CLOUD_POINTS, Loaded, ScanSpec};

/// The share of a scan's front-face pixels that it observed.
pub fn observed_share(scan: &Scan) -> f64 {
    use crate::geom::cube::{FRONT, pixel_face};
    let s = scan.size as usize;
    let seen = (0..scan.mask.len())
        .filter(|&i| pixel_face(i, scan.size) == FRONT && scan.mask[i] == 1)
        .count();
    seen as f64 / (s * s).max(1) as f64
}

/// The recurrent pipeline: its model (and the sensor windows' one), its options and where the
/// matcher's kernels run. It owns all of it, so a host application can keep one in its own
/// state; aligning takes `&self`, so one aligner serves many threads.
pub struct Aligner {
    /// The model that aligns every pair (but those [`Aligner::window`] takes).
    pub model: Model,
    /// A second model for pairs where a scan sees only a sensor's window of its front face;
    /// `None` aligns every pair with the first.
    pub window: Option<Window>,
    /// Steps, hypotheses and refinement.
    pub options: AlignOptions,
    /// Where the matcher's and the warp's kernels run: on this GPU, or (`None`) as their Rust
    /// twins.
    kernels: Option<Gpu>,
}

impl Aligner {
    /// `model` for every pair, with the default options, its kernels where `compute` says.
    pub fn new(model: Model, compute: Compute) -> Aligner {
        Aligner {
            model,
            window: None,
            options: AlignOptions::default(),
            kernels: match compute {
                Compute::Gpu(g) => Some(g.clone()),
                Compute::Cpu => None,
            },
        }
    }

    /// What `relpose align` runs: both shipped models with their fitted parameters (the sensor
    /// model for pairs with a sensor window), the network on `gpu` unless it is a CPU adapter
    /// (lavapipe), where candle is faster, and the matcher's kernels likewise
    /// ([`AlignerBuilder`] chooses otherwise).
    pub fn shipped(gpu: Option<&Gpu>) -> Result<Aligner> {
        AlignerBuilder::default().build(gpu)
    }

    /// Where the matcher's and the warp's kernels run.
    pub fn compute(&self) -> Compute<'_> {
        Compute::of(self.kernels.as_ref())
    }

    /// The face size the models complete (scans are made at it).
    pub fn face_size(&self) -> u32 {
        self.model.face_size()
    }

    /// Whether `a` and `b` go to the window model: there is one, and either scan observes
    /// less than its share of the front face.
    pub fn uses_window(&self, a: &Scan, b: &Scan) -> bool {
        self.window
            .as_ref()
            .is_some_and(|w| observed_share(a).min(observed_share(b)) < w.below_share)
    }

    /// The model that aligns `a` with `b`: the window model's when [`Aligner::uses_window`],
    /// else the aligner's own.
    pub fn model_for(&self, a: &Scan, b: &Scan) -> &Model {
        match &self.window {
            Some(w) if self.uses_window(a, b) => &w.model,
            _ => &self.model,
        }
    }

    /// Aligns two frames as `relpose align` does: each made into a scan at the models' face
    /// size, refined on its full-resolution cloud.
    pub fn align_frames(&self, a: &Frame, b: &Frame) -> Result<Alignment> {
        let scan = |f| Scan::from_frame(f, self.face_size(), self.compute());
        let (sa, sb) = rayon::join(|| scan(a), || scan(b));
        let (ca, cb) = (
            Cloud::from_frame(a, FRAME_CLOUD_POINTS),
            Cloud::from_frame(b, FRAME_CLOUD_POINTS),
        );
        self.align_with_clouds(&sa?, &sb?, Some((&ca, &cb)))
    }

    /// Aligns two scans named as the command line names them (`DIR/frame-000010`, `tum=DIR,
    /// index=N`, `color=…,depth=…,intrinsics=…`, a synthetic view; [`spec`]), relative paths
    /// from the working folder.
    pub fn align_specs(&self, a: &str, b: &str) -> Result<Alignment> {
        let (la, lb) = self.load_specs(a, b, Path::new(""))?;
        self.align_loaded(&la, &lb)
    }

    /// Loads two named scans at the models' face size, relative paths from `base` (what
    /// [`Aligner::align_loaded`] takes; the loaded scans also give the ground truth and the
    /// clouds for pictures).
    pub fn load_specs(&self, a: &str, b: &str, base: &Path) -> Result<(Loaded, Loaded)> {
        let (sa, sb) = (ScanSpec::parse(a, base)?, ScanSpec::parse(b, base)?);
        ScanSpec::load_pair(&sa, &sb, self.face_size(), self.compute())
    }

    /// Aligns a pair of a batch list as `relpose batch` does: its scans named relative to
    /// `base` (the list's folder), the answer with what the results line records
    /// (`candidates`: every refined candidate too).
    pub fn align_pair(
        &self,
        pair: &batch::PairLine,
        base: &Path,
        candidates: bool,
    ) -> Result<batch::Outcome> {
        let (la, lb) = self.load_specs(&pair.a, &pair.b, base)?;
        let r = self.align_loaded(&la, &lb)?;
        Ok(batch::Outcome::of(
            r,
            la.scan.observed_centroid(),
            candidates,
        ))
    }

    /// Aligns two loaded scans, refined on their frames' full-resolution clouds (a synthetic
    /// view's observed pixels).
    pub fn align_loaded(&self, a: &Loaded, b: &Loaded) -> Result<Alignment> {
        let (ca, cb) = (a.cloud(), b.cloud());
        self.align_with_clouds(&a.scan, &b.scan, Some((&ca, &cb)))
    }

    /// The pose mapping A's camera frame into B's, refined on the scans' observed points.
    pub fn align(&self, a: &Scan, b: &Scan) -> Result<Alignment> {
        self.align_with_clouds(a, b, None)
    }

    /// As [`Aligner::align`], refining on the given clouds (e.g. the frames at full resolution,
    /// [`Cloud::from_frame`] with [`FRAME_CLOUD_POINTS`]) instead of the scans' observed pixels.
    pub fn align_with_clouds(
        &self,
        a: &Scan,
        b: &Scan,
        clouds: Option<(&Cloud, &Cloud)>,
    ) -> Result<Alignment> {
        // On a thread of rayon's pool: each parallel step inside (dozens per matching) is then
        // shared with the other workers directly, instead of a caller outside the pool handing
        // it over and sleeping until it is done (two context switches per step).
        let aligned = crate::par::in_pool(|| self.align_inner(a, b, clouds));
        // A problem found deep inside (a non-finite descriptor, a point the warp cannot take)
        // names the scans it came from.
        aligned.map_err(|e| match e {
            Error::BadInput(p) => Error::BadInput(format!(
                "aligning {} with {}: {p}",
                a.source.display(),
                b.source.display()
            )),
            other => other,
        })
    }

    /// DESIGN.md §1: the geometric matches (the answer at once where they leave no doubt);
    /// per step warp, complete, match and collect; then refine and choose.
    fn align_inner(
        &self,
        a: &Scan,
        b: &Scan,
        clouds: Option<(&Cloud, &Cloud)>,
    ) -> Result<Alignment> {
        let start = Instant::now();
        let model = self.model_for(a, b);
        self.check(model, a, b)?;
        let own;
        let clouds = match clouds {
            Some(c) => c,
            None => {
                own = (Cloud::from_scan(a), Cloud::from_scan(b));
                (&own.0, &own.1)
            }
        };
        let mut run = run::Run::new(&self.options, model, self.compute(), (a, b), clouds);
        let geometric = run.geometric()?;
        if let Some(answer) = run.geometric_exit(&geometric, start) {
            return Ok(answer);
        }
        let mut current = None;
        for step in 0..run.step_count() {
            let t_step = Instant::now();
            let completions = run.complete(step, current)?;
            let maps = run.feature_maps(&completions);
            let modes = run.match_maps(step, &maps)?;
            current = run.collect(step, modes, maps, completions, t_step);
        }
        run.collect_stepless(&geometric);
        run.choose(geometric, start)
    }

    /// What must hold before aligning `a` with `b` under `model`.
    fn check(&self, model: &Model, a: &Scan, b: &Scan) -> Result<()> {
        model.params.matcher.validate()?;
        // The model's own steps too: parameters built in code are not read through a file's
        // checks.
        if let Some(problem) = model::steps_problem(self.options.steps_for(model)) {
            return Err(Error::BadInput(problem));
        }
        if let Some(p) = self
            .options
            .up_tolerance_deg
            .and_then(gravity::tolerance_problem)
        {
            return Err(Error::BadInput(format!("{p} (or no up check)")));
        }
        let s = model.face_size();
        for (name, scan) in [("A", a), ("B", b)] {
            if scan.size != s {
                return Err(Error::bad_file(
                    &scan.source,
                    format!(
                        "scan {name} has face size {}, the network completes {s}",
                        scan.size
                    ),
                ));
            }
            if !scan.mask.contains(&1) {
                return Err(Error::bad_file(&scan.source, "no observed pixel"));
            }
        }
        Ok(())
    }

    /// What aligns and where, for messages: each model's network and device, and where the
    /// matcher runs.
    pub fn describe(&self) -> String {
        let window = match &self.window {
            Some(w) => format!(
                "; pairs where a scan sees under {:.0}% of its front face: the sensor model ({})",
                100.0 * w.below_share,
                w.model.completer.describe()
            ),
            None => String::new(),
        };
        let described = match &self.model.describer {
            Some(_) => "; descriptors by a describer network",
            None => "",
        };
        format!(
            "completing with {}{window}{described}, matching on {}",
            self.model.completer.describe(),
            match self.compute() {
                Compute::Gpu(g) => g.info().name.clone(),
                Compute::Cpu => "the CPU".to_string(),
            }
        )
    }
}
