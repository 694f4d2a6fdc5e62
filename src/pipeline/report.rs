//! An answer as a person or a program reads it: the ground-truth errors where the scans carry
//! poses, and the JSON that `relpose align --json` writes (and Python's `to_dict()` gives).

use serde::Serialize;
use serde_json::Value;

use super::Alignment;
use crate::geom::{Pose, rotation_error_deg, translation_error};
use crate::scan::Scan;

/// How an answer fares against the ground truth both scans carry.
#[derive(Clone, Debug, Serialize)]
pub struct TruthErrors {
    /// The ground-truth pose A→B, from the scans' camera-to-world poses.
    pub pose: Pose,
    /// The answer's rotation error, degrees.
    pub rot_err: f64,
    /// The answer's translation error at A's observed centroid, metres.
    pub trans_err: f64,
}

impl TruthErrors {
    /// The errors of `answer`, when both scans carry a camera-to-world pose.
    pub fn of(answer: &Pose, a: &Scan, b: &Scan) -> Option<TruthErrors> {
        let (ma, mb) = (a.camera_to_world?, b.camera_to_world?);
        let truth = Pose::between_cameras(&ma, &mb);
        let centroid = a.observed_centroid();
        Some(TruthErrors {
            pose: truth,
            rot_err: rotation_error_deg(answer, &truth),
            trans_err: translation_error(answer, &truth, &centroid),
        })
    }
}

/// The keys of [`alignment_json`], in README's order (a test holds README's list, the JSON's
/// keys and these the same).
pub const JSON_KEYS: &[&str] = &[
    "a",
    "b",
    "pose",
    "confidence",
    "probability",
    "hypotheses",
    "fallback",
    "selected",
    "confidence_kind",
    "steps",
    "ups",
    "refinement",
    "geometric_match",
    "seconds",
    "timings",
    "ground_truth",
];

/// What `relpose align --json` writes: the scans as the user named them (`a`, `b`), the
/// alignment's fields, and `ground_truth` (the pose and the errors against it) where both
/// scans carry a pose, else null.
pub fn alignment_json(r: &Alignment, names: [&str; 2], truth: Option<&TruthErrors>) -> Value {
    let mut o = serde_json::Map::new();
    o.insert("a".into(), names[0].into());
    o.insert("b".into(), names[1].into());
    if let Ok(Value::Object(fields)) = serde_json::to_value(r) {
        o.extend(fields);
    }
    o.insert(
        "ground_truth".into(),
        truth
            .and_then(|t| serde_json::to_value(t).ok())
            .unwrap_or(Value::Null),
    );
    Value::Object(o)
}
