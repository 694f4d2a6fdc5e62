//! A model of the pipeline: the network that completes the scans and everything fitted for it
//! (the matcher's parameters, the descriptors, the calibration, the choice among hypotheses,
//! what the confidence measures, the up check, the geometric exit), and its parameter file.

use serde::Serialize;

use super::{calibrate, probability, select};
use crate::error::{Error, Result};
use crate::net::complete::Completer;
use crate::pose::Matcher;

/// Which per-pixel descriptor the matcher compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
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

/// Where no hypothesis is probably right, the answer is the identity ("the scans did not
/// move"): for two frames of one sequence, which is what most users bring, a wrong hypothesis
/// lies on average farther from the truth than the identity does (on tum-rpy-val without
/// overlap 94° against 58°). Fitted on validation pairs (`relpose calibrate --fallback`): the
/// threshold on the best hypothesis's probability that gives the least mean rotation error.
/// The hypotheses stay in the answer's top-k, with their own probabilities. It applies only
/// where [`super::AlignOptions::fallback`] asks for it (`--fallback`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fallback {
    /// The answer is the identity where the best hypothesis's probability is below this.
    pub below: f64,
    /// The chance that the identity is then within [`calibrate::SUCCESS_DEG`]: the record of
    /// the validation pairs that fell back, (right + 1) / (fell back + 2).
    pub probability: f64,
    /// Validation pairs that fell back (for the record).
    pub pairs: usize,
}

impl Fallback {
    fn check(&self) -> std::result::Result<(), String> {
        for (name, v) in [("below", self.below), ("probability", self.probability)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("fallback: {name} {v} must be in [0, 1]"));
            }
        }
        Ok(())
    }

    /// Whether an answer whose best hypothesis has this probability (`None`: no hypothesis,
    /// or none with a probability) falls back to the identity.
    pub fn applies(&self, best: Option<f64>) -> bool {
        best.is_none_or(|p| p < self.below)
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
    /// The identity where no hypothesis is probably right (fitted on validation pairs);
    /// files without it always answer the best hypothesis.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fallback: Option<Fallback>,
    /// Recurrent steps this model runs unless an alignment asks for others (fitted on
    /// validation pairs: where a further step changes no answer that counts, it is only
    /// time); files without it run the method's [`super::STEPS`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
}

impl PipelineParams {
    /// A matcher's parameters with nothing else fitted: the default descriptors, no
    /// calibration, probability, selection or exit, the margin as confidence, the up check's
    /// veto.
    pub fn of_matcher(matcher: Matcher) -> PipelineParams {
        PipelineParams {
            descriptors: Descriptors::default(),
            matcher,
            calibration: None,
            probability: None,
            selection: None,
            confidence: ConfidenceKind::Margin,
            up_check: UpCheck::Veto,
            geometric_exit: None,
            fallback: None,
            steps: None,
        }
    }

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
                Ok(matcher) => PipelineParams::of_matcher(matcher),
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
        if let Some(f) = &p.fallback {
            f.check().map_err(|e| Error::bad_file(path, e))?;
        }
        if let Some(problem) = p.steps.and_then(steps_problem) {
            return Err(Error::bad_file(path, format!("steps: {problem}")));
        }
        Ok(p)
    }
}

/// One model of the pipeline: the network and what was fitted for it. The whole-face model
/// and the sensor-window model are both one of these ([`super::Aligner::window`]).
pub struct Model {
    /// Runs the completion network.
    pub completer: Completer,
    /// The matcher's parameters and everything else fitted for this network.
    pub params: PipelineParams,
    /// A descriptor-stage network that describes each completed panorama in place of the
    /// completion's own descriptor channels ([`super::describe_completion`]); `None` keeps them.
    pub describer: Option<Completer>,
}

impl Model {
    /// `completer` with its fitted parameters and no describer.
    pub fn new(completer: Completer, params: PipelineParams) -> Model {
        Model {
            completer,
            params,
            describer: None,
        }
    }

    /// The face size its network completes.
    pub fn face_size(&self) -> u32 {
        self.completer.face_size()
    }

    /// The recurrent steps it runs unless an alignment asks for others.
    pub fn steps(&self) -> usize {
        self.params.steps.unwrap_or(super::STEPS)
    }
}

/// What is wrong with `steps` recurrent steps, if anything.
pub(super) fn steps_problem(steps: usize) -> Option<String> {
    (steps == 0 || steps > crate::limits::MAX_STEPS).then(|| {
        format!(
            "{steps} recurrent steps; expected 1 to {}",
            crate::limits::MAX_STEPS
        )
    })
}

/// The model for sensor windows: a model trained on whole faces completes a Kinect frame's
/// window (about a fifth of the face) badly, so such pairs get their own.
pub struct Window {
    /// The network (the same face size as the aligner's) and what was fitted for it.
    pub model: Model,
    /// A pair uses this model when either scan observes less than this share of its front
    /// face's pixels.
    pub below_share: f64,
}
