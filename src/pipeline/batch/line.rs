//! A results line, as `relpose batch` and `relpose eval align` both write it.

use super::*;

/// One line of a results file, as `relpose batch` and `relpose eval align` both write it: the
/// input's own fields, then `"line"` and the answer or the `"error"` (the module's docs list
/// the fields).
pub struct ResultLine<'a> {
    /// The input's fields as given (a pair list's `a`, `b`, `pose`, `id`, `bucket`, ...; eval
    /// align's `method`, `room`, `overlap`, ...).
    pub fields: &'a Map<String, Value>,
    /// The pair's line in its list (its index in eval align's).
    pub line: usize,
    /// The answer with the pair's ground truth, or why there is none.
    pub outcome: std::result::Result<(&'a Outcome, Option<&'a Pose>), String>,
}

/// What a results line says of an answer.
#[derive(serde::Serialize)]
pub(super) struct Answer {
    pub(super) estimate: Pose,
    pub(super) confidence: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) inliers: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) probability: Option<f64>,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub(super) fallback: bool,
    pub(super) seconds: f64,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub(super) top: Vec<TopHypothesis>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) geometric_match: Option<GeometricMatch>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) candidates: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) rot_err: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) pool_rot_err: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) trans_err: Option<f64>,
    /// A's observed centroid (camera frame), where translation errors are measured: with it
    /// the table scores the identity ("the scans did not move") on the same pairs.
    pub(super) centroid_a: [f64; 3],
}

/// One of the results' `"top"`: a hypothesis's pose, source, confidence and probability, with
/// ground truth its rotation error.
#[derive(serde::Serialize)]
pub(super) struct TopHypothesis {
    pub(super) pose: Pose,
    pub(super) source: String,
    pub(super) confidence: f64,
    pub(super) probability: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) rot_err: Option<f64>,
}

/// The results' `"geometric_match"`.
#[derive(serde::Serialize)]
pub(super) struct GeometricMatch {
    pub(super) pose: Pose,
    pub(super) inliers: f64,
    pub(super) kept: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) rot_err: Option<f64>,
}

impl Answer {
    fn of(r: &Outcome, truth: Option<&Pose>) -> Answer {
        let err = |p: &Pose| truth.map(|t| rotation_error_deg(p, t));
        Answer {
            estimate: r.pose,
            confidence: r.confidence,
            inliers: r.inliers,
            probability: r.probability,
            fallback: r.fallback,
            seconds: r.seconds,
            top: r
                .top
                .iter()
                .map(|h| TopHypothesis {
                    pose: h.pose,
                    source: h.source.clone(),
                    confidence: h.confidence,
                    probability: h.probability,
                    rot_err: err(&h.pose),
                })
                .collect(),
            geometric_match: r.geometric_match.as_ref().map(|g| GeometricMatch {
                pose: g.pose,
                inliers: g.inliers_after,
                kept: g.kept,
                rot_err: err(&g.pose),
            }),
            candidates: (!r.candidates.is_empty())
                .then(|| crate::pipeline::select::candidates_json(&r.candidates, truth)),
            rot_err: err(&r.pose),
            pool_rot_err: truth.and_then(|t| {
                r.pool
                    .iter()
                    .map(|p| rotation_error_deg(p, t))
                    .reduce(f64::min)
            }),
            trans_err: truth.map(|t| translation_error(&r.pose, t, &r.centroid_a)),
            centroid_a: r.centroid_a.into(),
        }
    }
}

impl ResultLine<'_> {
    /// The line as JSON: the input's fields, with what the run adds in place of any field of
    /// the same name.
    pub fn to_value(&self) -> Value {
        let mut o = self.fields.clone();
        o.insert("line".into(), self.line.into());
        match &self.outcome {
            Ok((r, truth)) => {
                if let Ok(Value::Object(answer)) = serde_json::to_value(Answer::of(r, *truth)) {
                    o.extend(answer);
                }
            }
            Err(e) => {
                o.insert("error".into(), e.clone().into());
            }
        }
        Value::Object(o)
    }
}
