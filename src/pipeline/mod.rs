//! The recurrent alignment (DESIGN.md §1 and §4, "Recurrent steps"): complete each scan,
//! match the completions, warp each scan into the other's cube map by the current pose,
//! complete again with both, match again; 3 steps in all, then an optional robust ICP on the
//! observed points.
//!
//! Every step's matcher answers (two modes each, see `crate::pose::estimate_modes`), a
//! match of the observed faces alone and the identity are kept as hypotheses. Each is scored by how well it
//! makes each scan's observed points agree with the other scan's step-0 completion (completed
//! alone, so that no hypothesis has been copied into it); the best one is warped with in the
//! next step and is the answer. The score is the confidence.

pub mod batch;
pub mod calibrate;
pub mod gravity;
mod linear;
pub mod pairs;
pub mod probability;
pub mod refine;
pub mod select;
pub mod show;
pub mod spec;
pub mod tune;

use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::geom::cube::{CubeMap, project};
use crate::geom::{Pose, rotation_error_deg};
use crate::gpu::Compute;
use crate::net::candle::LayerMemo;
use crate::net::complete::{Completer, Completion, NetInput, Planes};
use crate::pose::geometric::GeometricParams;
use crate::pose::{FeatureMap, Matcher, estimate_modes};
use crate::scan::Scan;
use crate::warp::warp_scan;
use refine::{Cloud, Refined, Refinement};

/// Which per-pixel descriptor the matcher compares.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum, Default,
)]
#[serde(rename_all = "kebab-case")]
pub enum Descriptors {
    /// The completion's learned descriptor channels.
    Learned,
    /// Colour and the one-hot semantic class (halved), 18 values.
    #[default]
    ColorSemantic,
    /// Both, concatenated.
    Both,
}

/// What an answer's confidence measures (a parameter file's `confidence`). The calibration
/// that turns it into a probability is fitted to the same kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "kebab-case", try_from = "String")]
pub enum ConfidenceKind {
    /// How much better the answer's agreement score is than the best distinct alternative's
    /// (its score when there is none): low where the room reads almost as well another way.
    #[default]
    Margin,
    /// Where the answer lays each scan's observed points on the other scan's observed
    /// surfaces, how well they agree there (depth, colour and normal; both directions, their
    /// agreement over their count; 0 where none lands there). A wrong reading of a room lays
    /// one wall on another of the same paint at the right depth, but the pictures, doors and
    /// furniture on them do not agree, and nothing observed corroborates an answer that lays
    /// no observed point on the other's observed surfaces.
    ObservedAgreement,
    /// The answer was the geometric match taken without the steps ([`GeometricExit`]): its
    /// refined share of A's points with a partner in B. Only an answer says this; a parameter
    /// file cannot ask for it.
    GeometricInliers,
}

/// Where the clouds' geometric match leaves no doubt, it is the answer at once, without the
/// recurrent steps (a real pair with much overlap then takes a fraction of the time): when the
/// ICP, started from it, keeps an answer with at least this share of A's points within the
/// refinement's inlier distance of B's. Fitted on validation pairs, where every answer taken
/// this way was right; `probability` is that record's (right + 1) / (taken + 2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometricExit {
    /// The least refined inlier share that takes the geometric answer.
    pub inliers: f64,
    /// The chance such an answer is within [`calibrate::SUCCESS_DEG`].
    pub probability: f64,
    /// Validation pairs whose answer was taken this way (for the record).
    pub pairs: usize,
}

impl GeometricExit {
    fn check(&self) -> std::result::Result<(), String> {
        if !(self.inliers > 0.0 && self.inliers <= 1.0) {
            return Err(format!(
                "geometric_exit: inliers {} must be in (0, 1]",
                self.inliers
            ));
        }
        if !(0.0..=1.0).contains(&self.probability) {
            return Err(format!(
                "geometric_exit: probability {} must be in [0, 1]",
                self.probability
            ));
        }
        Ok(())
    }
}

impl ConfidenceKind {
    fn is_margin(&self) -> bool {
        *self == ConfidenceKind::Margin
    }
}

/// Read from its name, so that a wrong value (a number, null, another spelling) gets a message
/// that says which names there are.
impl TryFrom<String> for ConfidenceKind {
    type Error = String;
    fn try_from(name: String) -> std::result::Result<Self, String> {
        match name.as_str() {
            "margin" => Ok(ConfidenceKind::Margin),
            "observed-agreement" => Ok(ConfidenceKind::ObservedAgreement),
            _ => Err(format!(
                "unknown confidence kind `{name}`: `margin` or `observed-agreement`"
            )),
        }
    }
}

/// What the up check does with a hypothesis that turns A's up from B's by more than the
/// tolerance (a parameter file's `up_check`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum UpCheck {
    /// Sets it aside while any hypothesis is within the tolerance.
    #[default]
    Veto,
    /// Keeps it, unlevelled, for the choice to weigh its tilt (the evidence `tilt`): where the
    /// ups are misread (a camera rolled or pitched far), a veto would discard the right answer.
    Weigh,
}

impl UpCheck {
    fn is_veto(&self) -> bool {
        *self == UpCheck::Veto
    }
}

/// What the alignment does beyond the matcher's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct AlignOptions {
    /// Recurrent steps (1 = step 0 only, "ours-nr").
    pub steps: usize,
    /// Complete the scans; false matches the observed faces only ("ours-nc").
    pub completion: bool,
    /// Which descriptors the matcher uses.
    pub descriptors: Descriptors,
    /// Matcher modes kept per step.
    pub modes: usize,
    /// Also match the observed faces alone and keep that answer as a hypothesis.
    pub observed_hypothesis: bool,
    /// Keep the identity (the scans did not move) as a hypothesis, scored and refined like
    /// the matcher's answers: frames of one sequence are often close.
    #[serde(default = "yes")]
    pub identity_hypothesis: bool,
    /// Hypotheses returned (distinct by at least `distinct_deg`).
    pub hypotheses: usize,
    /// Least rotation between two returned hypotheses, degrees.
    pub distinct_deg: f64,
    /// ICP on the observed points at the end; `None` = off.
    pub refine: Option<Refinement>,
    /// Geometric hypotheses from the clouds' local geometry ([`crate::pose::geometric`]),
    /// scored and refined beside the others; `None` = off ("ours-no-geometric").
    #[serde(default = "default_geometric")]
    pub geometric: Option<GeometricParams>,
    /// Keep each step's feature maps in the answer (for pictures).
    pub keep_maps: bool,
    /// With each scan's up read from it (`gravity`), hypotheses that turn A's up more than
    /// this (degrees) from B's are set aside and the rest are levelled onto it; `None` = off.
    #[serde(default = "default_up_tolerance")]
    pub up_tolerance_deg: Option<f64>,
}

/// The shipped tolerance of the up check (degrees; chosen on val pairs, assets/model/README.md).
pub const UP_TOLERANCE_DEG: f64 = 20.0;

fn default_geometric() -> Option<GeometricParams> {
    Some(GeometricParams::default())
}

fn default_up_tolerance() -> Option<f64> {
    Some(UP_TOLERANCE_DEG)
}

impl Default for AlignOptions {
    fn default() -> Self {
        AlignOptions {
            steps: 3,
            completion: true,
            descriptors: Descriptors::default(),
            modes: 2,
            observed_hypothesis: true,
            identity_hypothesis: true,
            hypotheses: 3,
            distinct_deg: 10.0,
            refine: Some(Refinement::default()),
            geometric: default_geometric(),
            keep_maps: false,
            up_tolerance_deg: default_up_tolerance(),
        }
    }
}

/// A candidate answer with its agreement score.
#[derive(Clone, Debug, Serialize)]
pub struct Hypothesis {
    /// Maps points of A's camera frame into B's.
    pub pose: Pose,
    /// Agreement of each scan's observed points with the other's step-0 completion, in [0, 1].
    pub score: f64,
    /// Where it came from: "step K mode M", "observed mode M", "identity", with "+icp" when
    /// refined.
    pub source: String,
    /// What the refinement did to it, when it ran.
    #[serde(skip)]
    pub refinement: Option<Refined>,
    /// What the final scoring and the refinement measured of it ([`select::EVIDENCE`]), once
    /// refined; empty before.
    #[serde(skip)]
    pub evidence: Vec<f64>,
    /// Its confidence, of the kind the answer's is ([`Alignment::confidence`]): for the
    /// answer, the answer's; 0 until the hypotheses are ranked.
    pub confidence: f64,
    /// The calibrated chance that it is within [`calibrate::SUCCESS_DEG`] of the truth, where
    /// the model has a calibration.
    pub probability: Option<f64>,
}

impl Hypothesis {
    /// A hypothesis not yet refined or ranked.
    pub fn new(pose: Pose, score: f64, source: String) -> Hypothesis {
        Hypothesis {
            pose,
            score,
            source,
            refinement: None,
            evidence: Vec::new(),
            confidence: 0.0,
            probability: None,
        }
    }
}

/// One recurrent step's answer.
#[derive(Clone, Debug, Serialize)]
pub struct StepResult {
    /// Its index (0 = the first step).
    pub step: usize,
    /// The matcher's first mode at this step.
    pub pose: Pose,
    /// The matcher's own confidence (weighted inlier share of its candidates).
    pub confidence: f64,
    /// The agreement score of that pose.
    pub score: f64,
    /// Seconds the step took.
    pub seconds: f64,
    /// Why the matcher gave up at this step, if it did.
    pub failure: Option<crate::pose::MatchFailure>,
}

/// Seconds spent per stage of one alignment.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    /// Running the network.
    pub completion: f64,
    /// Warping each scan into the other's cube map.
    pub warp: f64,
    /// Keypoints, matching and the robust fit.
    pub matching: f64,
    /// Scoring hypotheses.
    pub scoring: f64,
    /// The geometric hypotheses (features of both clouds, their matching and the RANSAC).
    pub geometric: f64,
    /// The final ICP refinement.
    pub refinement: f64,
}

impl Timings {
    /// Adds another alignment's times (for totals over many pairs).
    pub fn add(&mut self, other: &Timings) {
        self.completion += other.completion;
        self.warp += other.warp;
        self.matching += other.matching;
        self.scoring += other.scoring;
        self.geometric += other.geometric;
        self.refinement += other.refinement;
    }
}

/// The maps the matcher saw at one step, for pictures.
#[derive(Clone, Debug)]
pub struct StepMaps {
    /// What the matcher saw of A.
    pub a: FeatureMap,
    /// What the matcher saw of B.
    pub b: FeatureMap,
    /// A's class per pixel.
    pub semantic_a: Vec<u8>,
    /// B's class per pixel.
    pub semantic_b: Vec<u8>,
}

/// The answer of [`Aligner::align`].
#[derive(Clone, Debug, Serialize)]
pub struct Alignment {
    /// Maps points of A's camera frame into B's: `p_B = R p_A + t`.
    pub pose: Pose,
    /// In [0, 1]: what `confidence_kind` says (by default the best hypothesis's score minus
    /// the best distinct alternative's, its score when there is none); with a fitted
    /// [`select::Selection`], the chosen hypothesis's share of the preference among the refined
    /// ones.
    pub confidence: f64,
    /// The chance that the rotation error is under [`calibrate::SUCCESS_DEG`], from the
    /// confidence through the calibration fitted on validation pairs for the model that
    /// aligned the pair; `None` when that model has none.
    pub probability: Option<f64>,
    /// Distinct hypotheses, best first (the first is `pose`).
    pub hypotheses: Vec<Hypothesis>,
    /// Whether a fitted [`select::Selection`] ordered them (else the agreement score did).
    pub selected: bool,
    /// What `confidence` measures, without a fitted selection.
    pub confidence_kind: ConfidenceKind,
    /// Every refined hypothesis with its evidence, in the order of preference, before the
    /// near-repeats are dropped (what `relpose select` fits on); empty without refinement.
    #[serde(skip)]
    pub candidates: Vec<Hypothesis>,
    /// Every recurrent step's answer.
    pub steps: Vec<StepResult>,
    /// Each scan's up as the up check read it (A's, then B's; unit vectors, each in its own
    /// camera frame); `None` where the check was off, found no up or stepped aside.
    pub ups: Option<[[f64; 3]; 2]>,
    /// The refinement of the chosen pose, when it ran.
    pub refinement: Option<Refined>,
    /// The clouds' first geometric match refined by the ICP from where the RANSAC left it,
    /// when both ran: what the geometric exit ([`GeometricExit`]) decides on.
    pub geometric_match: Option<Refined>,
    /// Seconds the whole alignment took.
    pub seconds: f64,
    /// Those seconds by stage.
    pub timings: Timings,
    #[serde(skip)]
    /// The maps of each step, for pictures (kept only when asked for).
    pub maps: Vec<StepMaps>,
}

/// The recurrent pipeline: a completion network, the matcher's parameters (per step) and where
/// the kernels run.
pub struct Aligner<'a> {
    /// Runs the completion network.
    pub completer: Completer<'a>,
    /// The pose module's parameters.
    pub matcher: Matcher,
    /// Where the kernels run.
    pub compute: Compute<'a>,
    /// Steps, descriptors and hypotheses.
    pub options: AlignOptions,
    /// A second network and matcher for pairs where a scan sees only a sensor's window of its
    /// front face; `None` aligns every pair with the first.
    pub window: Option<WindowModel<'a>>,
    /// Turns the confidence into [`Alignment::probability`] for pairs the first model aligns.
    pub calibration: Option<calibrate::Calibration>,
    /// Where fitted, gives the probabilities instead, from everything measured of each
    /// hypothesis, for pairs the first model aligns.
    pub probability: Option<probability::Probability>,
    /// A descriptor-stage network that describes each completed panorama in place of the
    /// completion's own descriptor channels ([`describe_completion`]); `None` keeps them.
    pub describer: Option<Completer<'a>>,
    /// Chooses among the refined hypotheses for pairs the first model aligns; `None` takes
    /// the best agreement score.
    pub selection: Option<select::Selection>,
    /// What the confidence of pairs the first model aligns measures.
    pub confidence: ConfidenceKind,
    /// What the up check does beyond its tolerance, for pairs the first model aligns.
    pub up_check: UpCheck,
    /// Takes the geometric match at once where it leaves no doubt, for pairs the first model
    /// aligns; `None` never does.
    pub geometric_exit: Option<GeometricExit>,
}

/// The network and matcher for sensor windows: a model trained on whole faces completes a
/// Kinect frame's window (about a fifth of the face) badly, so such pairs get their own.
pub struct WindowModel<'a> {
    /// Runs the window model's network (the same face size as the aligner's).
    pub completer: Completer<'a>,
    /// The matcher's parameters fitted for it.
    pub matcher: Matcher,
    /// The descriptors its matcher compares.
    pub descriptors: Descriptors,
    /// A pair uses this model when either scan observes less than this share of its front
    /// face's pixels.
    pub below_share: f64,
    /// Turns the confidence into [`Alignment::probability`] for the pairs this model aligns.
    pub calibration: Option<calibrate::Calibration>,
    /// Where fitted, gives the probabilities instead, for the pairs this model aligns.
    pub probability: Option<probability::Probability>,
    /// Chooses among the refined hypotheses for the pairs this model aligns.
    pub selection: Option<select::Selection>,
    /// What the confidence of the pairs this model aligns measures.
    pub confidence: ConfidenceKind,
    /// What the up check does beyond its tolerance, for the pairs this model aligns.
    pub up_check: UpCheck,
    /// Takes the geometric match at once where it leaves no doubt, for the pairs this model
    /// aligns.
    pub geometric_exit: Option<GeometricExit>,
}

/// What [`Aligner::model_for`] picked for a pair.
pub struct ModelFor<'s, 'a> {
    /// Runs the network.
    pub completer: &'s Completer<'a>,
    /// The matcher's parameters.
    pub matcher: &'s Matcher,
    /// The descriptors it compares.
    pub descriptors: Descriptors,
    /// Turns the confidence into a probability.
    pub calibration: Option<calibrate::Calibration>,
    /// Gives the probabilities from each hypothesis's evidence instead, where fitted.
    pub probability: Option<&'s probability::Probability>,
    /// Chooses among the refined hypotheses.
    pub selection: Option<&'s select::Selection>,
    /// What the confidence measures.
    pub confidence: ConfidenceKind,
    /// What the up check does beyond its tolerance.
    pub up_check: UpCheck,
    /// Takes the geometric match at once where it leaves no doubt.
    pub geometric_exit: Option<GeometricExit>,
}

/// The share of a scan's front-face pixels that it observed.
pub fn observed_share(scan: &Scan) -> f64 {
    use crate::geom::cube::{FRONT, pixel_face};
    let s = scan.size as usize;
    let seen = (0..scan.mask.len())
        .filter(|&i| pixel_face(i, scan.size) == FRONT && scan.mask[i] == 1)
        .count();
    seen as f64 / (s * s).max(1) as f64
}

impl<'a> Aligner<'a> {
    /// With the default options (3 steps, refinement on).
    pub fn new(completer: Completer<'a>, matcher: Matcher, compute: Compute<'a>) -> Aligner<'a> {
        Aligner {
            completer,
            matcher,
            compute,
            options: AlignOptions::default(),
            window: None,
            calibration: None,
            probability: None,
            describer: None,
            selection: None,
            confidence: ConfidenceKind::Margin,
            up_check: UpCheck::Veto,
            geometric_exit: None,
        }
    }

    /// With a parameter file's matcher, descriptors and calibration, and the default options
    /// otherwise.
    pub fn from_params(
        completer: Completer<'a>,
        params: &PipelineParams,
        compute: Compute<'a>,
    ) -> Aligner<'a> {
        let mut a = Aligner::new(completer, params.matcher.clone(), compute);
        a.options.descriptors = params.descriptors;
        a.calibration = params.calibration;
        a.probability = params.probability.clone();
        a.selection = params.selection.clone();
        a.confidence = params.confidence;
        a.up_check = params.up_check;
        a.geometric_exit = params.geometric_exit;
        a
    }

    /// Whether `a` and `b` go to the window model: there is one, and either scan observes
    /// less than its share of the front face.
    pub fn uses_window(&self, a: &Scan, b: &Scan) -> bool {
        self.window
            .as_ref()
            .is_some_and(|w| observed_share(a).min(observed_share(b)) < w.below_share)
    }

    /// The network, matcher, descriptors, calibration and selection that align `a` with `b`:
    /// the window model's when [`Aligner::uses_window`], else the aligner's own.
    pub fn model_for(&self, a: &Scan, b: &Scan) -> ModelFor<'_, 'a> {
        match &self.window {
            Some(w) if self.uses_window(a, b) => ModelFor {
                completer: &w.completer,
                matcher: &w.matcher,
                descriptors: w.descriptors,
                calibration: w.calibration,
                probability: w.probability.as_ref(),
                selection: w.selection.as_ref(),
                confidence: w.confidence,
                up_check: w.up_check,
                geometric_exit: w.geometric_exit,
            },
            _ => ModelFor {
                completer: &self.completer,
                matcher: &self.matcher,
                descriptors: self.options.descriptors,
                calibration: self.calibration,
                probability: self.probability.as_ref(),
                selection: self.selection.as_ref(),
                confidence: self.confidence,
                up_check: self.up_check,
                geometric_exit: self.geometric_exit,
            },
        }
    }

    /// The pose mapping A's camera frame into B's, refined on the scans' observed points.
    pub fn align(&self, a: &Scan, b: &Scan) -> Result<Alignment> {
        self.align_with_clouds(a, b, None)
    }

    /// As [`Aligner::align`], refining on the given clouds (e.g. the frames at full resolution)
    /// instead of the scans' observed pixels.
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

    fn align_inner(
        &self,
        a: &Scan,
        b: &Scan,
        clouds: Option<(&Cloud, &Cloud)>,
    ) -> Result<Alignment> {
        let start = Instant::now();
        let o = &self.options;
        let ModelFor {
            completer,
            matcher,
            descriptors,
            calibration,
            probability,
            selection,
            confidence: confidence_kind,
            up_check,
            geometric_exit,
        } = self.model_for(a, b);
        matcher.validate()?;
        // Where the model's up check weighs the tilt, nothing is set aside.
        let soft_up = up_check == UpCheck::Weigh;
        if o.steps == 0 || o.steps > crate::limits::MAX_STEPS {
            return Err(Error::BadInput(format!(
                "{} recurrent steps; expected 1 to {}",
                o.steps,
                crate::limits::MAX_STEPS
            )));
        }
        if let Some(p) = o.up_tolerance_deg.and_then(gravity::tolerance_problem) {
            return Err(Error::BadInput(format!("{p} (or no up check)")));
        }
        let s = completer.face_size();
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
        let mut timings = Timings::default();
        // The clouds the refinement and the geometric hypotheses work on: the given ones (a
        // frame's full resolution), else the scans' observed pixels.
        let own;
        let clouds = match clouds {
            Some(c) => c,
            None => {
                own = (Cloud::from_scan(a), Cloud::from_scan(b));
                (&own.0, &own.1)
            }
        };
        let t = Instant::now();
        let geometric = match &o.geometric {
            Some(p) => crate::pose::geometric::estimate(&clouds.0.points, &clouds.1.points, p)?,
            None => Vec::new(),
        };
        timings.geometric += t.elapsed().as_secs_f64();
        // The geometric match refined at once: what the exit decides on (measured on every pair,
        // so that the exit's threshold is fitted on exactly this).
        // B's cloud with its search tree, built once for every refinement of the pair.
        let t = Instant::now();
        let target = o.refine.as_ref().map(|_| refine::Target::new(clouds.1));
        timings.refinement += t.elapsed().as_secs_f64();
        let geometric_match = match (&o.refine, &target, geometric.first()) {
            (Some(opts), Some(target), Some(first)) => {
                let t = Instant::now();
                let r = refine::refine(clouds.0, target, &first.pose, opts)?;
                timings.refinement += t.elapsed().as_secs_f64();
                Some(r)
            }
            _ => None,
        };
        if let (Some(exit), Some(r), false) = (geometric_exit, &geometric_match, o.keep_maps)
            && r.kept
            && r.inliers_after >= exit.inliers
        {
            let t = Instant::now();
            let (fa, fb) = (
                feature_map(a, None, descriptors),
                feature_map(b, None, descriptors),
            );
            let (ab, ba) = agreement_both_ways(a, b, &fa, &fb, &r.pose);
            let mut h = Hypothesis::new(
                r.pose,
                select::score(&ab, &ba),
                "geometric mode 0+icp".into(),
            );
            h.evidence = select::evidence(&ab, &ba, r.inliers_after, true, 0.0);
            h.confidence = r.inliers_after;
            h.probability = Some(exit.probability);
            h.refinement = Some(r.clone());
            timings.scoring += t.elapsed().as_secs_f64();
            return Ok(Alignment {
                pose: r.pose,
                confidence: h.confidence,
                probability: h.probability,
                refinement: Some(r.clone()),
                hypotheses: vec![h.clone()],
                selected: false,
                confidence_kind: ConfidenceKind::GeometricInliers,
                candidates: vec![h],
                steps: Vec::new(),
                ups: None,
                geometric_match,
                seconds: start.elapsed().as_secs_f64(),
                timings,
                maps: Vec::new(),
            });
        }
        let mut hypotheses: Vec<Hypothesis> = Vec::new();
        let mut steps = Vec::new();
        let mut maps = Vec::new();
        // Maps the hypotheses are scored against: the step-0 completions (observed faces
        // without completion).
        let mut judge: Option<(FeatureMap, FeatureMap)> = None;
        let mut current: Option<Pose> = None;
        // Both scans' ups, from the step-0 completions; hypotheses beyond the tolerance wait
        // here (pose, source) in case none is within it.
        let mut ups: Option<gravity::Ups> = None;
        let mut tilted: Vec<(Pose, String)> = Vec::new();
        let mut observed_done = !o.observed_hypothesis;
        let step_count = if o.completion { o.steps } else { 1 };
        // Each scan's last forward pass: its own stream's encoder is the same in every step.
        let mut memos = (LayerMemo::default(), LayerMemo::default());
        for step in 0..step_count {
            let t_step = Instant::now();
            let (ca, cb) = if o.completion {
                let t = Instant::now();
                let warped = match current {
                    Some(pose) if step > 0 => Some((
                        warp_scan(self.compute, b, &pose.inverse(), s)?,
                        warp_scan(self.compute, a, &pose, s)?,
                    )),
                    _ => None,
                };
                timings.warp += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let complete = |scan: &Scan, w: Option<&crate::warp::Warped>, memo| {
                    let input = NetInput {
                        own: Planes::of_scan(scan),
                        warped: w.map(Planes::of_warped),
                    };
                    completer.complete_reusing(&input, Some(memo))
                };
                let (memo_a, memo_b) = &mut memos;
                let (ca, cb) = rayon::join(
                    || complete(a, warped.as_ref().map(|w| &w.0), memo_a),
                    || complete(b, warped.as_ref().map(|w| &w.1), memo_b),
                );
                let (mut ca, mut cb) = (ca?, cb?);
                if let Some(d) = &self.describer {
                    ca = describe_completion(d, a, ca)?;
                    cb = describe_completion(d, b, cb)?;
                }
                timings.completion += t.elapsed().as_secs_f64();
                if step == 0 && o.up_tolerance_deg.is_some() {
                    ups = gravity::Ups::of(a, &ca, b, &cb);
                }
                (Some(ca), Some(cb))
            } else {
                (None, None)
            };
            let fa = feature_map(a, ca.as_ref(), descriptors);
            let fb = feature_map(b, cb.as_ref(), descriptors);
            if judge.is_none() {
                judge = Some((fa.clone(), fb.clone()));
            }
            let (ja, jb) = judge.as_ref().expect("set above");
            let t = Instant::now();
            let modes = || estimate_modes(self.compute, &fa, &fb, matcher, step, o.modes);
            let (modes, extra) = if !observed_done && o.completion {
                observed_done = true;
                // The observed faces' matching needs nothing of this step's: side by side, each
                // fills the other's one-thread stretches (the fits between power iterations).
                let observed = || {
                    let (oa, ob) = (
                        feature_map(a, None, descriptors),
                        feature_map(b, None, descriptors),
                    );
                    estimate_modes(self.compute, &oa, &ob, matcher, 0, o.modes)
                };
                let (m, e) = rayon::join(modes, observed);
                (m?, e?)
            } else {
                (modes()?, Vec::new())
            };
            timings.matching += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut first_score = 0.0;
            let found = modes
                .iter()
                .enumerate()
                .filter(|(_, e)| e.failure.is_none())
                .map(|(k, e)| (Some(k), e.pose, format!("step {step} mode {k}")));
            let observed = extra
                .iter()
                .enumerate()
                .filter(|(_, e)| e.failure.is_none())
                .map(|(k, e)| (None, e.pose, format!("observed mode {k}")));
            for (mode, pose, source) in found.chain(observed) {
                let Some(pose) = up_checked(ups.as_ref(), o.up_tolerance_deg, soft_up, &pose)
                else {
                    tilted.push((pose, source));
                    continue;
                };
                let score = agreement(a, b, ja, jb, &pose);
                if mode == Some(0) {
                    first_score = score;
                }
                hypotheses.push(Hypothesis::new(pose, score, source));
            }
            timings.scoring += t.elapsed().as_secs_f64();
            current = best(&hypotheses).map(|h| h.pose);
            steps.push(StepResult {
                step,
                pose: modes[0].pose,
                confidence: modes[0].confidence,
                score: first_score,
                seconds: t_step.elapsed().as_secs_f64(),
                failure: modes[0].failure.clone(),
            });
            if o.keep_maps {
                let unknown = vec![255u8; fa.pixels()];
                maps.push(StepMaps {
                    semantic_a: ca.as_ref().map_or(unknown.clone(), |c| c.semantic.clone()),
                    semantic_b: cb.as_ref().map_or(unknown, |c| c.semantic.clone()),
                    a: fa,
                    b: fb,
                });
            }
        }
        let (ja, jb) = judge.expect("at least one step ran");
        let t = Instant::now();
        // The sources that need no step: the identity and the clouds' geometric matches.
        let identity = o
            .identity_hypothesis
            .then(|| (Pose::identity(), "identity".to_string()));
        let geometric = geometric
            .iter()
            .enumerate()
            .map(|(k, g)| (g.pose, format!("geometric mode {k}")));
        for (pose, source) in identity.into_iter().chain(geometric) {
            match up_checked(ups.as_ref(), o.up_tolerance_deg, soft_up, &pose) {
                Some(pose) => hypotheses.push(Hypothesis::new(
                    pose,
                    agreement(a, b, &ja, &jb, &pose),
                    source,
                )),
                None => tilted.push((pose, source)),
            }
        }
        // Where every hypothesis turns the ups apart, the up check has nothing to choose from
        // and steps aside.
        if hypotheses.is_empty() {
            for (pose, source) in tilted {
                hypotheses.push(Hypothesis::new(
                    pose,
                    agreement(a, b, &ja, &jb, &pose),
                    source,
                ));
            }
            ups = None;
        }
        timings.scoring += t.elapsed().as_secs_f64();
        // Refine every answer that is not a near-repeat of a better-scored one: before
        // refinement the scores of nearly right poses are low (observed surfaces agree only
        // within centimetres).
        let mut candidates: Vec<Hypothesis> = Vec::new();
        let mut chosen_share = None;
        let mut kept = if o.refine.is_some() {
            distinct(hypotheses, REPEAT_DEG, MAX_REFINED)
        } else {
            distinct(hypotheses, o.distinct_deg, o.hypotheses.max(1))
        };
        if let (Some(opts), Some(target), false) = (&o.refine, &target, kept.is_empty()) {
            let t = Instant::now();
            // Each hypothesis alone, so in parallel with the same answers as one by one.
            use rayon::prelude::*;
            kept.par_iter_mut().try_for_each(|h| -> Result<()> {
                let mut r = refine::refine(clouds.0, target, &h.pose, opts)?;
                // An ICP answer that turns the ups apart is not kept either.
                r.kept &= up_checked(ups.as_ref(), o.up_tolerance_deg, soft_up, &r.pose).is_some();
                if r.kept {
                    h.pose = r.pose;
                    h.source += "+icp";
                }
                h.refinement = Some(r);
                Ok(())
            })?;
            timings.refinement += t.elapsed().as_secs_f64();
            let t = Instant::now();
            for h in &mut kept {
                let (ab, ba) = agreement_both_ways(a, b, &ja, &jb, &h.pose);
                h.score = select::score(&ab, &ba);
                let inliers = h.refinement.as_ref().map_or(0.0, |r| r.inliers_after);
                let refined = h.refinement.as_ref().is_some_and(|r| r.kept);
                let tilt = ups.as_ref().map_or(0.0, |u| u.tilt_deg(&h.pose));
                h.evidence = select::evidence(&ab, &ba, inliers, refined, tilt);
            }
            timings.scoring += t.elapsed().as_secs_f64();
            kept.sort_by(|x, y| y.score.total_cmp(&x.score));
            candidates = match selection {
                Some(s) => {
                    // Most preferred first (equals in the score's order).
                    let logits: Vec<f64> = kept.iter().map(|h| s.logit(&h.evidence)).collect();
                    let mut ranked: Vec<(f64, Hypothesis)> = select::Selection::shares(&logits)
                        .into_iter()
                        .zip(kept)
                        .collect();
                    ranked.sort_by(|x, y| y.0.total_cmp(&x.0));
                    chosen_share = ranked.first().map(|r| r.0);
                    ranked
                        .into_iter()
                        .map(|(share, mut h)| {
                            h.confidence = share;
                            h
                        })
                        .collect()
                }
                None => kept,
            };
            kept = distinct_in_order(&candidates, o.distinct_deg, o.hypotheses.max(1));
        }
        // Confidence, by default how much better a hypothesis agrees than the best distinct
        // alternative: a room that reads as well under another pose (a symmetric one) is not a
        // sure answer. A fitted selection says how sure it is itself (each one's share).
        if chosen_share.is_none() {
            let scores: Vec<f64> = kept.iter().map(|h| h.score).collect();
            for (k, h) in kept.iter_mut().enumerate() {
                h.confidence = match confidence_kind {
                    ConfidenceKind::ObservedAgreement => {
                        let (ab, ba) = agreement_both_ways(a, b, &ja, &jb, &h.pose);
                        observed_agreement(&ab, &ba)
                    }
                    // A parameter file cannot ask for the geometric answer's kind.
                    ConfidenceKind::Margin | ConfidenceKind::GeometricInliers => {
                        let other = (0..scores.len())
                            .filter(|&j| j != k)
                            .map(|j| scores[j])
                            .reduce(f64::max);
                        other.map_or(h.score, |o| (h.score - o).max(0.0))
                    }
                };
            }
        }
        let pool: Vec<Pose> = if candidates.is_empty() {
            &kept
        } else {
            &candidates
        }
        .iter()
        .map(|h| h.pose)
        .collect();
        let chances: Vec<Option<f64>> = (0..kept.len())
            .map(|k| match probability {
                Some(m) => Some(m.of(&probability::features(&kept, k, &pool))),
                None => calibration.map(|c| c.probability(kept[k].confidence)),
            })
            .collect();
        for (h, p) in kept.iter_mut().zip(chances) {
            h.probability = p;
        }
        let (pose, confidence) = kept
            .first()
            .map_or((Pose::identity(), 0.0), |h| (h.pose, h.confidence));
        Ok(Alignment {
            pose,
            confidence,
            probability: match kept.first() {
                Some(h) => h.probability,
                None => calibration.map(|c| c.probability(0.0)),
            },
            refinement: kept.first().and_then(|h| h.refinement.clone()),
            hypotheses: kept,
            selected: chosen_share.is_some(),
            confidence_kind,
            candidates,
            steps,
            ups: ups.map(|u| [u.a.into(), u.b.into()]),
            geometric_match,
            seconds: start.elapsed().as_secs_f64(),
            timings,
            maps,
        })
    }
}

fn yes() -> bool {
    true
}

/// The pose levelled onto the scans' ups where it turns them apart by at most the tolerance,
/// `None` beyond it; the pose itself without ups or a tolerance.
fn upright(ups: Option<&gravity::Ups>, tolerance: Option<f64>, pose: &Pose) -> Option<Pose> {
    match (ups, tolerance) {
        (Some(u), Some(t)) => (u.tilt_deg(pose) <= t).then(|| u.level(pose)),
        _ => Some(*pose),
    }
}

/// [`upright`], except that a pose beyond the tolerance is kept as it is where the choice
/// among the hypotheses weighs the tilt itself (`soft`): then the up check only levels.
fn up_checked(
    ups: Option<&gravity::Ups>,
    tolerance: Option<f64>,
    soft: bool,
    pose: &Pose,
) -> Option<Pose> {
    upright(ups, tolerance, pose).or(soft.then_some(*pose))
}

/// Hypotheses closer than this (degrees) are refined once.
const REPEAT_DEG: f64 = 2.0;
/// Most hypotheses refined per alignment.
const MAX_REFINED: usize = 12;

fn best(h: &[Hypothesis]) -> Option<&Hypothesis> {
    h.iter().max_by(|x, y| x.score.total_cmp(&y.score))
}

/// The best-scored hypotheses, greedily, each more than `min_deg` of rotation from those kept.
fn distinct(mut h: Vec<Hypothesis>, min_deg: f64, count: usize) -> Vec<Hypothesis> {
    h.sort_by(|x, y| y.score.total_cmp(&x.score));
    distinct_in_order(&h, min_deg, count)
}

/// The first hypotheses of `h` in its order, greedily, each more than `min_deg` of rotation
/// from those kept.
pub(crate) fn distinct_in_order(h: &[Hypothesis], min_deg: f64, count: usize) -> Vec<Hypothesis> {
    let mut out: Vec<Hypothesis> = Vec::new();
    for x in h {
        if out.len() == count {
            break;
        }
        if out
            .iter()
            .all(|k| rotation_error_deg(&x.pose, &k.pose) > min_deg)
        {
            out.push(x.clone());
        }
    }
    out
}

/// Length of the plain descriptor: colour (3) and the class one-hot (15).
pub(crate) const PLAIN_DIM: usize = 18;

/// Appends one pixel's plain descriptor: its colour (0-1) and its class one-hot at 0.5.
/// Camera-frame normals are left out: they turn with the unknown relative rotation.
pub(crate) fn push_plain(out: &mut Vec<f32>, color: [f32; 3], class: u8) {
    out.extend(color);
    out.extend((0..15u8).map(|k| if class == k { 0.5 } else { 0.0 }));
}

/// The per-pixel descriptors of `kind` from the plain ones (`PLAIN_DIM` per pixel) and the
/// learned ones (`learned_dim` per pixel): one, the other, or both with the plain first.
pub(crate) fn join_descriptors(
    kind: Descriptors,
    plain: Vec<f32>,
    learned: &[f32],
    learned_dim: usize,
) -> (Vec<f32>, usize) {
    match kind {
        Descriptors::ColorSemantic => (plain, PLAIN_DIM),
        Descriptors::Learned => (learned.to_vec(), learned_dim),
        Descriptors::Both if learned_dim == 0 => (plain, PLAIN_DIM),
        Descriptors::Both => {
            // Pixel by pixel into a vector of the final size (a flat_map's collect cannot
            // know its length and grows the vector step by step).
            let mut both = Vec::with_capacity(plain.len() + learned.len());
            for (p, l) in plain
                .chunks_exact(PLAIN_DIM)
                .zip(learned.chunks_exact(learned_dim))
            {
                both.extend_from_slice(p);
                both.extend_from_slice(l);
            }
            (both, PLAIN_DIM + learned_dim)
        }
    }
}

/// A scan's panorama with its unobserved pixels from a completion (zero without one).
struct Merged {
    color: Vec<[f32; 3]>,
    normal: Vec<[f32; 3]>,
    depth: Vec<f32>,
}

fn merged(scan: &Scan, completion: Option<&Completion>) -> Merged {
    let n = scan.depth.len();
    let seen = |i: usize| scan.mask[i] == 1;
    let pick = |i: usize, own: [f32; 3], done: Option<[f32; 3]>| match (seen(i), done) {
        (false, Some(d)) => d,
        (true, _) => own,
        (false, None) => [0.0; 3],
    };
    Merged {
        color: (0..n)
            .map(|i| pick(i, scan.color[i], completion.map(|c| c.color[i])))
            .collect(),
        normal: (0..n)
            .map(|i| pick(i, scan.normal[i], completion.map(|c| c.normal[i])))
            .collect(),
        depth: (0..n)
            .map(|i| match (seen(i), completion) {
                (true, _) => scan.depth[i],
                (false, Some(c)) => c.depth[i],
                (false, None) => 0.0,
            })
            .collect(),
    }
}

/// The completion with its learned descriptors replaced by those a descriptor-stage network
/// (`train --stage descriptor`, trained on whole ground-truth panoramas) gives the completed
/// panorama: the scan's observed pixels and the completion elsewhere, every pixel as if seen.
pub fn describe_completion(
    describer: &Completer,
    scan: &Scan,
    mut completion: Completion,
) -> Result<Completion> {
    let m = merged(scan, Some(&completion));
    let described = describer.complete(&NetInput::alone(Planes {
        color: &m.color,
        normal: &m.normal,
        depth: &m.depth,
    }))?;
    completion.descriptor = described.descriptor;
    completion.descriptor_dim = described.descriptor_dim;
    Ok(completion)
}

/// The matcher's input for a scan and (optionally) its completion: observed pixels as
/// observed, the rest from the completion; descriptors as chosen. Without a completion only
/// the observed pixels have depth and semantics are unknown.
pub fn feature_map(scan: &Scan, completion: Option<&Completion>, kind: Descriptors) -> FeatureMap {
    let n = scan.depth.len();
    let Merged {
        color,
        normal,
        depth,
    } = merged(scan, completion);
    let semantic = |i: usize| completion.map_or(scan.semantic[i], |c| c.semantic[i]);
    let mut plain = Vec::with_capacity(n * PLAIN_DIM);
    for (i, c) in color.iter().enumerate() {
        push_plain(&mut plain, *c, semantic(i));
    }
    // Without a completion there are no learned channels: colour + semantics stand in.
    let (descriptor, dim) = match completion {
        None => (plain, PLAIN_DIM),
        Some(c) => join_descriptors(kind, plain, &c.descriptor, c.descriptor_dim),
    };
    FeatureMap {
        size: scan.size,
        color,
        depth,
        normal,
        descriptor,
        dim,
        observed: scan.mask.clone(),
        depth_error: completion.and_then(|c| c.depth_error.clone()),
        sensor_keypoints: scan.keypoints.clone(),
    }
}

/// How far (metres) a point may sit from a surface and still agree with it: tight where the
/// surface was observed, loose where it was completed (the completion's depth error is tens of
/// centimetres).
fn tolerance(z: f32, observed: bool) -> f32 {
    if observed {
        0.05 + 0.02 * z
    } else {
        0.15 + 0.1 * z
    }
}

/// Colour distance scale of agreement: observed colours are exact, completed ones blurred.
fn color_sigma(observed: bool) -> f32 {
    if observed { 0.1 } else { 0.2 }
}

/// Points sampled per scan for scoring; enough for a stable share, few enough to be cheap.
const SCORE_POINTS: usize = 1500;

/// How well `from`'s observed points, moved by `pose`, agree with `into`'s surface: per point
/// the product of depth agreement (within [`tolerance`]), colour agreement and normal agreement,
/// and -1 for a point floating in front of a surface `into` observed (which it would have
/// seen); as shares of the points sampled ([`select::OneWay::score`] is the direction's score).
/// Colour and normals are what tell a room from its mirror image under a half turn, which depth
/// alone does not.
fn one_way(from: &Scan, into: &FeatureMap, pose: &Pose) -> select::OneWay {
    let mut w = select::OneWay::default();
    let idx: Vec<usize> = (0..from.depth.len())
        .filter(|&i| from.mask[i] == 1)
        .collect();
    if idx.is_empty() {
        return w;
    }
    let stride = idx.len().div_ceil(SCORE_POINTS);
    let mut count = 0usize;
    for &i in idx.iter().step_by(stride) {
        count += 1;
        let p = from.point(i);
        let q = pose.apply_point(&Vector3::new(p.x as f64, p.y as f64, p.z as f64));
        let q = glam::Vec3::new(q.x as f32, q.y as f32, q.z as f32);
        let Some(hit) = project(q, into.size) else {
            w.outside += 1.0;
            continue;
        };
        let (col, row) = hit.pixel(into.size);
        let k = (row * 4 * into.size + col) as usize;
        let surface = into.depth[k];
        if surface <= 0.0 {
            w.outside += 1.0;
            continue;
        }
        let observed = into.observed[k] == 1;
        let tol = tolerance(surface, observed);
        let d = hit.depth - surface;
        if d < -3.0 * tol {
            if observed {
                w.violations += 1.0;
                continue;
            }
            w.completed_violations += 1.0;
        }
        let geometry = (-0.5 * (d / tol).powi(2)).exp();
        let dc = glam::Vec3::from(from.color[i]) - glam::Vec3::from(into.color[k]);
        let color = (-0.5 * dc.length_squared() / color_sigma(observed).powi(2)).exp();
        let n = from.normal[i];
        let turned = pose.apply_normal(&Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64));
        let m = into.normal[k];
        let facing =
            (turned.x * m[0] as f64 + turned.y * m[1] as f64 + turned.z * m[2] as f64).max(0.0);
        let (hits, agree, geo) = if observed {
            (
                &mut w.observed_hits,
                &mut w.observed_agreement,
                &mut w.observed_geometry,
            )
        } else {
            (
                &mut w.completed_hits,
                &mut w.completed_agreement,
                &mut w.completed_geometry,
            )
        };
        *hits += 1.0;
        *agree += (geometry * color) as f64 * facing;
        *geo += geometry as f64 * facing;
    }
    let n = count as f64;
    for x in [
        &mut w.observed_hits,
        &mut w.observed_agreement,
        &mut w.observed_geometry,
        &mut w.completed_hits,
        &mut w.completed_agreement,
        &mut w.completed_geometry,
        &mut w.violations,
        &mut w.completed_violations,
        &mut w.outside,
    ] {
        *x /= n;
    }
    w
}

/// [`ConfidenceKind::ObservedAgreement`] from both directions' [`select::OneWay`] (A's points
/// on B's map, B's on A's): the agreement of the points that land on the other scan's observed
/// surfaces over their count (0 where none does).
pub fn observed_agreement(ab: &select::OneWay, ba: &select::OneWay) -> f64 {
    let hits = ab.observed_hits + ba.observed_hits;
    if hits > 0.0 {
        ((ab.observed_agreement + ba.observed_agreement) / hits).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Both directions of [`one_way`]: A's points against `map_b`, B's against `map_a`.
fn agreement_both_ways(
    a: &Scan,
    b: &Scan,
    map_a: &FeatureMap,
    map_b: &FeatureMap,
    pose: &Pose,
) -> (select::OneWay, select::OneWay) {
    (one_way(a, map_b, pose), one_way(b, map_a, &pose.inverse()))
}

/// The agreement score of a pose: the mean of both directions of `one_way`, against the
/// other scan's map `map_b` (for A's points) and `map_a` (for B's).
pub fn agreement(a: &Scan, b: &Scan, map_a: &FeatureMap, map_b: &FeatureMap, pose: &Pose) -> f64 {
    let (ab, ba) = agreement_both_ways(a, b, map_a, map_b, pose);
    select::score(&ab, &ba)
}

/// The pipeline's fitted parameters as one file: the descriptor choice and the matcher's
/// parameters per recurrent step (`relpose tune --pipeline` writes it).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PipelineParams {
    /// Which descriptors the matcher uses.
    pub descriptors: Descriptors,
    /// The matcher's parameters.
    pub matcher: Matcher,
    /// The confidence's calibration (`relpose calibrate`), when fitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<calibrate::Calibration>,
    /// The probability from each hypothesis's evidence (`relpose calibrate --from-evidence`),
    /// when fitted; it takes the calibration's place.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probability: Option<probability::Probability>,
    /// The choice among refined hypotheses (`relpose select`), when fitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<select::Selection>,
    /// What the confidence measures (without a choice); files without it mean the margin.
    #[serde(default, skip_serializing_if = "ConfidenceKind::is_margin")]
    pub confidence: ConfidenceKind,
    /// What the up check does beyond its tolerance; files without it veto.
    #[serde(default, skip_serializing_if = "UpCheck::is_veto")]
    pub up_check: UpCheck,
    /// Takes the geometric match at once where it leaves no doubt (fitted on validation
    /// pairs); files without it never do.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometric_exit: Option<GeometricExit>,
}

impl PipelineParams {
    /// Reads a parameter file: this struct, or a bare matcher (from `relpose tune` on oracle
    /// inputs), which keeps the default descriptors.
    pub fn read(path: &std::path::Path) -> Result<PipelineParams> {
        let text = crate::files::read_text_limited(path, crate::limits::MAX_TEXT_BYTES)?;
        Self::parse(&text, path)
    }

    /// Parses parameters read from `path` (named in errors).
    pub fn parse(text: &str, path: &std::path::Path) -> Result<PipelineParams> {
        let p = match crate::files::parse_json::<PipelineParams>(text) {
            Ok(p) => p,
            Err(first) => match crate::files::parse_json::<Matcher>(text) {
                Ok(matcher) => PipelineParams {
                    descriptors: Descriptors::default(),
                    matcher,
                    calibration: None,
                    probability: None,
                    selection: None,
                    confidence: ConfidenceKind::Margin,
                    up_check: UpCheck::Veto,
                    geometric_exit: None,
                },
                Err(_) => {
                    return Err(Error::bad_file(
                        path,
                        format!("not pipeline parameters: {first}"),
                    ));
                }
            },
        };
        p.matcher
            .validate()
            .map_err(|e| Error::bad_file(path, e.to_string()))?;
        if let Some(c) = &p.calibration {
            c.check().map_err(|e| Error::bad_file(path, e))?;
        }
        if let Some(s) = &p.selection {
            s.check().map_err(|e| Error::bad_file(path, e))?;
        }
        if let Some(m) = &p.probability {
            m.check().map_err(|e| Error::bad_file(path, e))?;
        }
        if let Some(g) = &p.geometric_exit {
            g.check().map_err(|e| Error::bad_file(path, e))?;
        }
        Ok(p)
    }
}

/// What ships in `assets/model/`, built into the library so that the commands need no flag.
pub mod shipped {
    use std::path::Path;

    use super::PipelineParams;
    use crate::error::Result;
    use crate::net::candle::CandleNet;
    use crate::net::{ModelSpec, NetConfig};

    /// The `small` completion network (f16 safetensors).
    pub(crate) const WEIGHTS: &[u8] = include_bytes!("../../assets/model/small64-f16.safetensors");
    /// The shipped weights' path in the repository (for messages and results).
    pub const WEIGHTS_NAME: &str = "assets/model/small64-f16.safetensors";
    /// The fitted pipeline parameters for it.
    pub(crate) const PARAMS: &str = include_str!("../../assets/model/pipeline-small64.json");
    pub(crate) const PARAMS_NAME: &str = "assets/model/pipeline-small64.json";

    /// The `small` network fine-tuned on sensor windows, for scans that see only part of
    /// their front face.
    pub(crate) const SENSOR_WEIGHTS: &[u8] =
        include_bytes!("../../assets/model/small64-sensor-f16.safetensors");
    /// The sensor model's path in the repository.
    pub const SENSOR_WEIGHTS_NAME: &str = "assets/model/small64-sensor-f16.safetensors";
    /// The pipeline parameters fitted for the sensor model on sensor windows.
    pub(crate) const SENSOR_PARAMS: &str =
        include_str!("../../assets/model/pipeline-sensor64.json");
    pub(crate) const SENSOR_PARAMS_NAME: &str = "assets/model/pipeline-sensor64.json";
    /// A pair goes to the sensor model when either scan observes less than this share of its
    /// front face. The whole-face model only ever saw the whole face (share 1); a Kinect frame
    /// covers about 0.2 of it, a 90° 4:3 sensor 0.75.
    pub const SENSOR_BELOW_SHARE: f64 = 0.8;

    fn load(weights: &'static [u8], name: &str) -> Result<CandleNet> {
        let spec = ModelSpec::new(NetConfig::small())?;
        CandleNet::load_bytes(spec, weights, Path::new(name), &candle_core::Device::Cpu)
    }

    /// The shipped network on the CPU.
    pub fn net() -> Result<CandleNet> {
        load(WEIGHTS, WEIGHTS_NAME)
    }

    /// The shipped pipeline parameters.
    pub fn params() -> Result<PipelineParams> {
        PipelineParams::parse(PARAMS, Path::new(PARAMS_NAME))
    }

    /// The shipped sensor model on the CPU.
    pub fn sensor_net() -> Result<CandleNet> {
        load(SENSOR_WEIGHTS, SENSOR_WEIGHTS_NAME)
    }

    /// The pipeline parameters fitted for the sensor model.
    pub fn sensor_params() -> Result<PipelineParams> {
        PipelineParams::parse(SENSOR_PARAMS, Path::new(SENSOR_PARAMS_NAME))
    }

    /// The shipped models and parameters, loaded once, from which [`Models::aligner`] builds
    /// the aligner that `relpose align` uses by default.
    pub struct Models {
        /// The whole-face model ([`net`]).
        pub net: CandleNet,
        /// The sensor-window model ([`sensor_net`]).
        pub sensor_net: CandleNet,
        /// The whole-face model's fitted parameters ([`params`]).
        pub params: PipelineParams,
    }

    impl Models {
        /// Loads both shipped models and the parameters (embedded in the library: no files).
        pub fn load() -> Result<Models> {
            Ok(Models {
                net: net()?,
                sensor_net: sensor_net()?,
                params: params()?,
            })
        }

        /// The default aligner: the whole-face model with its fitted matcher and descriptors,
        /// the sensor model for pairs with a sensor window ([`window_model`]), each completing
        /// on `gpu` or with candle ([`crate::net::complete::Completer::auto`]), and the matcher's
        /// kernels on `gpu` unless it is a CPU adapter ([`crate::Compute::preferred`]).
        pub fn aligner<'a>(&'a self, gpu: Option<&'a crate::Gpu>) -> Result<super::Aligner<'a>> {
            use crate::net::complete::Completer;
            let mut aligner = super::Aligner::from_params(
                Completer::auto(&self.net, gpu)?,
                &self.params,
                crate::Compute::preferred(gpu),
            );
            aligner.window = Some(window_model(Completer::auto(&self.sensor_net, gpu)?)?);
            Ok(aligner)
        }
    }

    /// What the shipped pipeline does with sensor windows: `completer` runs the sensor model
    /// ([`sensor_net`]), matched with [`sensor_params`], for pairs where a scan observes less
    /// than [`SENSOR_BELOW_SHARE`] of its front face. Set it as [`super::Aligner::window`].
    pub fn window_model(completer: super::Completer<'_>) -> Result<super::WindowModel<'_>> {
        Ok(window_model_with(completer, sensor_params()?))
    }

    /// [`window_model`] with other parameters for the sensor model (refitted ones).
    pub fn window_model_with(
        completer: super::Completer<'_>,
        params: PipelineParams,
    ) -> super::WindowModel<'_> {
        super::WindowModel {
            completer,
            matcher: params.matcher,
            descriptors: params.descriptors,
            below_share: SENSOR_BELOW_SHARE,
            calibration: params.calibration,
            probability: params.probability,
            selection: params.selection,
            confidence: params.confidence,
            up_check: params.up_check,
            geometric_exit: params.geometric_exit,
        }
    }
}
