//! What an alignment is asked to do ([`AlignOptions`]) and what it answers ([`Alignment`]: the
//! pose, its confidence and probability, the top hypotheses, each step, the timings).

use serde::Serialize;

use super::ConfidenceKind;
use super::refine::{Refined, Refinement};
use crate::geom::Pose;
use crate::pose::FeatureMap;
use crate::pose::geometric::GeometricParams;

/// What the alignment does beyond the models' parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AlignOptions {
    /// Recurrent steps (1 = step 0 only, "ours-nr"); `None` = the aligning model's
    /// ([`super::Model::steps`]: its parameters' `steps`, else the method's [`STEPS`]).
    pub steps: Option<usize>,
    /// Complete the scans; false matches the observed faces only ("ours-nc").
    pub completion: bool,
    /// Keep the identity (the scans did not move) as a hypothesis, scored and refined like
    /// the matcher's answers: frames of one sequence are often close.
    pub identity_hypothesis: bool,
    /// Hypotheses returned, best first, each more than [`DISTINCT_DEG`] of rotation from the
    /// others (the top-k).
    pub top: usize,
    /// ICP on the observed points at the end; `None` = off.
    pub refine: Option<Refinement>,
    /// Geometric hypotheses from the clouds' local geometry ([`crate::pose::geometric`]),
    /// scored and refined beside the others; `None` = off ("ours-no-geometric").
    pub geometric: Option<GeometricParams>,
    /// Keep each step's feature maps in the answer (for pictures).
    pub keep_maps: bool,
    /// With each scan's up read from it (`gravity`), hypotheses that turn A's up more than
    /// this (degrees) from B's are set aside and the rest are levelled onto it; `None` = off.
    pub up_tolerance_deg: Option<f64>,
    /// Answer the identity where no hypothesis is probably right, as the model's fitted
    /// [`super::Fallback`] says; off by default (always the best hypothesis): on the real test
    /// frames it replaced right answers whose probability was under 0.05 (docs/results.md).
    pub fallback: bool,
}

/// The shipped tolerance of the up check (degrees; chosen on val pairs, assets/model/README.md).
pub const UP_TOLERANCE_DEG: f64 = 20.0;
/// Least rotation (degrees) between two returned hypotheses.
pub const DISTINCT_DEG: f64 = 10.0;
/// The matcher's modes kept per step (and of the observed faces' match).
pub const MODES: usize = 2;
/// The method's recurrent steps (DESIGN.md §4): a model's unless its parameters fit another.
pub const STEPS: usize = 3;
/// Hypotheses returned by default.
pub const TOP: usize = 3;

impl Default for AlignOptions {
    fn default() -> Self {
        AlignOptions {
            steps: None,
            completion: true,
            identity_hypothesis: true,
            top: TOP,
            refine: Some(Refinement::default()),
            geometric: Some(GeometricParams::default()),
            keep_maps: false,
            up_tolerance_deg: Some(UP_TOLERANCE_DEG),
            fallback: false,
        }
    }
}

impl AlignOptions {
    /// The recurrent steps an alignment by `model` runs: these options' own, else the model's.
    pub fn steps_for(&self, model: &super::Model) -> usize {
        self.steps.unwrap_or(model.steps())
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
    /// What the final scoring and the refinement measured of it ([`super::select::EVIDENCE`]), once
    /// refined; empty before.
    #[serde(skip)]
    pub evidence: Vec<f64>,
    /// Its confidence, of the kind the answer's is ([`Alignment::confidence`]): for the
    /// answer, the answer's; 0 until the hypotheses are ranked.
    pub confidence: f64,
    /// The calibrated chance that it is within [`super::calibrate::SUCCESS_DEG`] of the truth, where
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

/// The answer of [`super::Aligner::align`].
#[derive(Clone, Debug, Serialize)]
pub struct Alignment {
    /// Maps points of A's camera frame into B's: `p_B = R p_A + t`.
    pub pose: Pose,
    /// In [0, 1]: what `confidence_kind` says (by default the best hypothesis's score minus
    /// the best distinct alternative's, its score when there is none); with a fitted
    /// [`super::select::Selection`], the chosen hypothesis's share of the preference among the refined
    /// ones.
    pub confidence: f64,
    /// The chance that the rotation error is under [`super::calibrate::SUCCESS_DEG`], from the
    /// confidence through the calibration fitted on validation pairs for the model that
    /// aligned the pair; `None` when that model has none.
    pub probability: Option<f64>,
    /// Distinct hypotheses, best first (the first is `pose`, unless the answer fell back).
    pub hypotheses: Vec<Hypothesis>,
    /// Whether no hypothesis was probably right, so the answer is the identity (the model's
    /// [`super::Fallback`]): `probability` is then the identity's, fitted on validation
    /// pairs, `confidence` 0, and `hypotheses` are still the best by their probabilities.
    pub fallback: bool,
    /// Whether a fitted [`super::select::Selection`] ordered them (else the agreement score did).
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
    /// when both ran: what the geometric exit ([`super::GeometricExit`]) decides on.
    pub geometric_match: Option<Refined>,
    /// Seconds the whole alignment took.
    pub seconds: f64,
    /// Those seconds by stage.
    pub timings: Timings,
    #[serde(skip)]
    /// The maps of each step, for pictures (kept only when asked for).
    pub maps: Vec<StepMaps>,
}
