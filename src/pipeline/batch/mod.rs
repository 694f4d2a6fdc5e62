//! Batch alignment over a JSON Lines pair list (DESIGN.md §6): one pair a line,
//! `{"a": SCAN, "b": SCAN, "pose": GT, "id": ..., "bucket": ...}` with scans named as in
//! [`super::spec`] (paths relative to the list's folder) and the optional ground truth A→B as
//! `{"matrix": 4x4}` or a bare row-major 4x4 list.
//!
//! Results are JSON Lines too: the input's fields, `"line"` (the pair's line in the list),
//! `"estimate"`, `"confidence"`, `"probability"` (the calibrated chance of a rotation error
//! under 10°, when the model has a calibration), `"fallback": true` where no hypothesis was
//! probably right and the estimate is the identity, `"seconds"`, `"inliers"` (the refined answer's
//! inlier share, when refined), `"top"` (the best distinct hypotheses with their probabilities),
//! `"geometric_match"` (the refined geometric match the exit decides on), and with ground truth
//! `"rot_err"` (degrees), `"trans_err"` (metres) and `"pool_rot_err"` (the least rotation error
//! among the refined candidates, each top hypothesis's `"rot_err"` too); with `--candidates`, `"candidates"`: every refined hypothesis's
//! source, pose, evidence and (with ground truth) rotation error, what `relpose select` fits on; or
//! `"error"` with the message; and `"input_hash"` (the hash of the list line) and
//! `"options_hash"` (of the model and options), by which a rerun knows its finished pairs.
//! Lines are only ever appended, one run writing a file at a time ([`run`]).

mod line;
mod run;

pub use line::*;
pub use run::*;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde_json::{Map, Value};

use crate::error::{Error, Result};
use crate::geom::{Pose, rotation_error_deg, translation_error};

use crate::geom::Bucket;
pub use crate::limits::MAX_PAIRS;
use crate::limits::{MAX_LINE_BYTES as MAX_LINE, MAX_LIST_BYTES};

/// One evaluated pair: how an answer fared against the ground truth (what the table counts).
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairResult {
    /// None for a result whose line named no bucket (it counts in "all" only).
    pub bucket: Option<Bucket>,
    /// Rotation error of the estimate, degrees.
    pub rot_err_deg: f64,
    /// Translation error at scan A's observed centroid, metres.
    pub trans_err_m: f64,
    /// Seconds the method took for the pair.
    pub seconds: f64,
    /// The method's confidence in its answer, in [0, 1].
    pub confidence: f64,
    /// The calibrated chance that the rotation error is under 10°, where the method gives one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub probability: Option<f64>,
    /// The least rotation error among the method's best three distinct answers (its top-3),
    /// where it gives them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub top_rot_err: Option<f64>,
    /// The least rotation error among every candidate the answer was chosen from (the pool),
    /// where the method records them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pool_rot_err: Option<f64>,
}

/// One pair of the list.
#[derive(Clone, Debug)]
pub struct PairLine {
    /// 1-based line number in the list.
    pub line: usize,
    /// The input's fields as given.
    pub fields: Map<String, Value>,
    /// Scan A as the line gives it.
    pub a: String,
    /// Scan B as the line gives it.
    pub b: String,
    /// Ground truth A→B.
    pub truth: Option<Pose>,
}

/// A pose from a pair file: `{"matrix": [[4x4]]}` or a bare 4x4 list, row-major.
pub fn pose_from_json(v: &Value) -> std::result::Result<Pose, String> {
    let m = match v {
        Value::Object(o) => o.get("matrix").ok_or("pose has no \"matrix\"")?,
        other => other,
    };
    let m: [[f64; 4]; 4] = serde_json::from_value(m.clone())
        .map_err(|e| format!("pose is not a 4x4 list of numbers: {e}"))?;
    let pose = Pose::from_matrix4(&m).map_err(|e| e.to_string())?;
    // A quaternion beside the matrix (as relpose writes poses) must say the same rotation.
    if let Some(q) = v.get("quaternion_wxyz") {
        let q: [f64; 4] = serde_json::from_value(q.clone())
            .map_err(|e| format!("pose's quaternion_wxyz is not 4 numbers: {e}"))?;
        let of_q = Pose::from_quaternion(q, [0.0; 3])
            .map_err(|e| format!("pose's quaternion_wxyz: {e}"))?;
        let apart = rotation_error_deg(&Pose::new(pose.r, Vector3::zeros()), &of_q);
        if apart.is_nan() || apart > QUATERNION_TOLERANCE_DEG {
            return Err(format!(
                "pose's quaternion_wxyz {q:?} is {apart:.3}° from its matrix's rotation (at most \
                 {QUATERNION_TOLERANCE_DEG}°): one of them is wrong"
            ));
        }
    }
    Ok(pose)
}

/// How far (degrees) a pose's `quaternion_wxyz` may turn from its matrix.
pub const QUATERNION_TOLERANCE_DEG: f64 = 0.05;

/// Parses one list line; `Err` carries the problem (the batch reports it for that pair).
fn parse_line(line: usize, text: &str) -> std::result::Result<PairLine, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let Value::Object(fields) = v else {
        return Err("a pair line must be a JSON object".into());
    };
    let name = |k: &str| match fields.get(k) {
        Some(Value::String(s)) if !s.trim().is_empty() => Ok(s.clone()),
        Some(_) => Err(format!("\"{k}\" must be a non-empty string")),
        None => Err(format!("no \"{k}\"")),
    };
    let (a, b) = (name("a")?, name("b")?);
    match fields.get("bucket") {
        None | Some(Value::Null) => {}
        Some(Value::String(s)) if Bucket::parse(s).is_some() => {}
        Some(other) => {
            return Err(format!(
                "\"bucket\" is {other}; expected one of {:?} or none",
                Bucket::ALL.map(Bucket::name)
            ));
        }
    }
    let truth = match fields.get("pose") {
        None | Some(Value::Null) => None,
        Some(p) => Some(pose_from_json(p)?),
    };
    Ok(PairLine {
        line,
        fields,
        a,
        b,
        truth,
    })
}

/// The list's pairs, each parsed or with its problem, skipping blank lines and `#` comments.
pub fn read_pairs(path: &Path) -> Result<PairList> {
    parse_pairs(
        &crate::files::read_text_limited(path, MAX_LIST_BYTES)?,
        path,
    )
}

/// [`read_pairs`] on the list's text; `path` names it in messages.
pub fn parse_pairs(text: &str, path: &Path) -> Result<PairList> {
    let mut out = Vec::new();
    for (k, l) in text.lines().enumerate() {
        let t = l.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        if out.len() >= MAX_PAIRS {
            return Err(Error::bad_file(
                path,
                format!("more than {MAX_PAIRS} pairs"),
            ));
        }
        let parsed = if t.len() > MAX_LINE {
            Err(format!("line longer than {MAX_LINE} bytes"))
        } else {
            parse_line(k + 1, t)
        };
        out.push((k + 1, parsed));
    }
    if out.is_empty() {
        return Err(Error::bad_file(path, "lists no pairs"));
    }
    Ok(out)
}

/// A list's pairs by line number, each parsed or with its problem.
pub(crate) type PairList = Vec<(usize, std::result::Result<PairLine, String>)>;

/// What aligning one pair gave.
pub struct Outcome {
    /// The pose from A's camera frame to B's.
    pub pose: Pose,
    /// The pipeline's confidence, in [0, 1].
    pub confidence: f64,
    /// Seconds the alignment took.
    pub seconds: f64,
    /// Centroid of A's observed points (camera frame), for the translation error.
    pub centroid_a: Vector3<f64>,
    /// The refined answer's share of A's points with a point of B within the refinement's
    /// inlier distance, when the answer was refined.
    pub inliers: Option<f64>,
    /// The calibrated chance that the rotation error is under 10° (`Alignment::probability`).
    pub probability: Option<f64>,
    /// Whether no hypothesis was probably right and the answer is the identity
    /// (`Alignment::fallback`): the results' `"fallback": true`.
    pub fallback: bool,
    /// The refined candidates to record (`Alignment::candidates`); empty records none.
    pub candidates: Vec<crate::pipeline::Hypothesis>,
    /// The best distinct hypotheses with their probabilities (`Alignment::hypotheses`), the
    /// answer first: the results' `"top"`.
    pub top: Vec<crate::pipeline::Hypothesis>,
    /// Every refined candidate's pose (the pool the answer was chosen from): with ground
    /// truth, the results' `"pool_rot_err"` is the least rotation error among them.
    pub pool: Vec<Pose>,
    /// The refined geometric match (`Alignment::geometric_match`): the results'
    /// `"geometric_match"`, what `relpose calibrate --from-evidence` fits the exit on.
    pub geometric_match: Option<crate::pipeline::refine::Refined>,
}

impl Outcome {
    /// What an alignment gave, with A's observed centroid; `candidates` records its refined
    /// candidates too.
    pub fn of(
        r: crate::pipeline::Alignment,
        centroid_a: Vector3<f64>,
        candidates: bool,
    ) -> Outcome {
        Outcome {
            pose: r.pose,
            confidence: r.confidence,
            seconds: r.seconds,
            centroid_a,
            inliers: r.refinement.as_ref().map(|f| f.inliers_after),
            probability: r.probability,
            fallback: r.fallback,
            pool: r.candidates.iter().map(|h| h.pose).collect(),
            candidates: if candidates { r.candidates } else { Vec::new() },
            top: r.hypotheses,
            geometric_match: r.geometric_match,
        }
    }

    /// The answer "the scans did not move", with no confidence (the table's identity row).
    pub fn identity(centroid_a: Vector3<f64>) -> Outcome {
        Outcome {
            pose: Pose::identity(),
            confidence: 0.0,
            seconds: 0.0,
            centroid_a,
            inliers: None,
            probability: None,
            fallback: false,
            candidates: Vec::new(),
            top: Vec::new(),
            pool: Vec::new(),
            geometric_match: None,
        }
    }

    /// How it fared against `truth`, as the table counts it (what [`read_results`] reads back
    /// from its line).
    pub fn result(&self, bucket: Option<Bucket>, truth: &Pose) -> PairResult {
        let least = |poses: &mut dyn Iterator<Item = &Pose>| {
            poses.map(|p| rotation_error_deg(p, truth)).reduce(f64::min)
        };
        PairResult {
            bucket,
            rot_err_deg: rotation_error_deg(&self.pose, truth),
            trans_err_m: translation_error(&self.pose, truth, &self.centroid_a),
            seconds: self.seconds,
            confidence: self.confidence,
            probability: self.probability,
            top_rot_err: least(&mut self.top.iter().map(|h| &h.pose)),
            pool_rot_err: least(&mut self.pool.iter()),
        }
    }
}

/// A results file's evaluated pairs (lines with `rot_err` and `trans_err`), each with the
/// method its line names (`"method"`, as `eval align --results` and the peers' scripts write;
/// `None` for `relpose batch`'s lines), and how many lines had no ground truth or an error.
/// Where lines share an `"input_hash"` (and method), as a rerun with other options leaves
/// them, the last one counts and the earlier ones are superseded.
pub struct Results {
    /// Each scored pair with the method its line names.
    pub pairs: Vec<(Option<String>, PairResult)>,
    /// Lines without a ground-truth pose.
    pub no_truth: usize,
    /// Lines that record a failure.
    pub failed: usize,
    /// Lines of a pair that a later line answers again (left out).
    pub superseded: usize,
    /// "The scans did not move" scored on the same pairs, for the lines that name no method
    /// and carry their ground truth and A's centroid (`relpose batch`'s): the baseline a user
    /// compares with on their own frames.
    pub identity: Vec<PairResult>,
}

/// The least rotation error among a result line's `"top"` hypotheses (the top-3 the
/// tables count), where it has them with ground truth.
fn top_rot_err(v: &Value) -> Option<f64> {
    v.get("top")?
        .as_array()?
        .iter()
        .take(3)
        .map(|h| h.get("rot_err").and_then(Value::as_f64))
        .collect::<Option<Vec<f64>>>()?
        .into_iter()
        .reduce(f64::min)
}

/// Reads a results file (see [`Results`]), streamed.
pub fn read_results(path: &Path) -> Result<Results> {
    read_results_files(&[path])
}

/// Several results files as one (the shards of a batch, say), streamed in order: a pair
/// answered in more than one counts once, by its last line.
pub fn read_results_files(paths: &[&Path]) -> Result<Results> {
    let mut reading = Reading::default();
    for path in paths {
        crate::files::check_regular_file(path, u64::MAX)?;
        let file = std::fs::File::open(path).map_err(|e| Error::io(*path, e))?;
        let mut reader = std::io::BufReader::new(file);
        let mut buf = Vec::new();
        for number in 1.. {
            let n = crate::files::read_line_capped(&mut reader, RESULT_LINE_BYTES, &mut buf)
                .map_err(|e| Error::io(*path, e))?;
            if n == 0 {
                break;
            }
            if n > RESULT_LINE_BYTES {
                return Err(Error::bad_file(
                    *path,
                    format!("line {number} is longer than {RESULT_LINE_BYTES} bytes"),
                ));
            }
            reading.line(&String::from_utf8_lossy(&buf), number, path)?;
        }
    }
    Ok(reading.finish())
}

/// [`read_results`] on a file's text, for readers that have it already; `path` names it in
/// messages.
pub(crate) fn parse_results(text: &str, path: &Path) -> Result<Results> {
    let mut reading = Reading::default();
    for (k, l) in text.lines().enumerate() {
        reading.line(l, k + 1, path)?;
    }
    Ok(reading.finish())
}

/// The identity's result on a results line's pair, where the line names no method (`own`)
/// and carries its ground truth (`pose`) and A's centroid (`centroid_a`).
fn identity_result(v: &Value, own: bool, bucket: Option<Bucket>) -> Option<PairResult> {
    if !own {
        return None;
    }
    let truth = pose_from_json(v.get("pose")?).ok()?;
    let c: [f64; 3] = serde_json::from_value(v.get("centroid_a")?.clone()).ok()?;
    Some(Outcome::identity(Vector3::from(c)).result(bucket, &truth))
}

/// Longest results line read (one with `--candidates` holds every refined candidate).
pub const RESULT_LINE_BYTES: usize = 16 << 20;

/// What each line read so far says; `latest` keeps, per pair, which one counts.
#[derive(Default)]
struct Reading {
    lines: Vec<Option<Read>>,
    latest: std::collections::HashMap<(Option<String>, String), usize>,
    superseded: usize,
}

/// One line's part in [`Results`].
enum Read {
    /// A scored line, with the identity's result on the same pair where it can be scored.
    Scored(Option<String>, PairResult, Option<PairResult>),
    NoTruth,
    Failed,
}

impl Reading {
    fn line(&mut self, l: &str, number: usize, path: &Path) -> Result<()> {
        if l.trim().is_empty() {
            return Ok(());
        }
        let v: Value = serde_json::from_str(l)
            .map_err(|e| Error::bad_file(path, format!("line {number}: not JSON: {e}")))?;
        let method = match v.get("method") {
            None | Some(Value::Null) => None,
            Some(Value::String(m)) if !m.trim().is_empty() && m.len() <= 64 => Some(m.clone()),
            Some(other) => {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "line {number}: \"method\" is {other}; expected a name of 1-64 characters"
                    ),
                ));
            }
        };
        if let Some(key) = v.get("input_hash").and_then(Value::as_str) {
            let index = self.lines.len();
            if let Some(old) = self.latest.insert((method.clone(), key.to_string()), index) {
                self.lines[old] = None;
                self.superseded += 1;
            }
        }
        let read = if v.get("error").is_some() {
            Read::Failed
        } else {
            let num = |key: &str| v.get(key).and_then(Value::as_f64);
            match (num("rot_err"), num("trans_err")) {
                (Some(rot), Some(trans)) => {
                    if !((0.0..=180.0).contains(&rot) && trans >= 0.0) {
                        return Err(Error::bad_file(
                            path,
                            format!(
                                "line {number}: rot_err {rot} and trans_err {trans} are not \
                                 errors (0-180°, >= 0 m)"
                            ),
                        ));
                    }
                    let bucket = v
                        .get("bucket")
                        .and_then(Value::as_str)
                        .and_then(Bucket::parse);
                    let identity = identity_result(&v, method.is_none(), bucket);
                    Read::Scored(
                        method,
                        PairResult {
                            bucket,
                            rot_err_deg: rot,
                            trans_err_m: trans,
                            seconds: num("seconds").unwrap_or(0.0),
                            confidence: num("confidence").unwrap_or(0.0),
                            probability: num("probability"),
                            top_rot_err: top_rot_err(&v),
                            pool_rot_err: num("pool_rot_err"),
                        },
                        identity,
                    )
                }
                _ => Read::NoTruth,
            }
        };
        self.lines.push(Some(read));
        Ok(())
    }

    fn finish(self) -> Results {
        let mut out = Results {
            pairs: Vec::new(),
            no_truth: 0,
            failed: 0,
            superseded: self.superseded,
            identity: Vec::new(),
        };
        for read in self.lines.into_iter().flatten() {
            match read {
                Read::Scored(m, r, identity) => {
                    out.pairs.push((m, r));
                    out.identity.extend(identity);
                }
                Read::NoTruth => out.no_truth += 1,
                Read::Failed => out.failed += 1,
            }
        }
        out
    }
}
