//! The alignment's confidence as a probability. The raw confidence (how much better the answer
//! agrees with the scans than the best distinct alternative) ranks answers well but has no
//! scale of its own: on real frames it rarely passes 0.5 even where the answer is right. A
//! logistic curve in its logarithm, fitted on validation pairs, turns it into the chance that
//! the rotation error is under [`SUCCESS_DEG`].

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// What counts as a right answer for the probability: rotation error under this, degrees.
pub const SUCCESS_DEG: f64 = 10.0;

/// Added to the confidence before the logarithm, so that 0 stays finite.
const FLOOR: f64 = 1e-3;

/// `probability = 1 / (1 + exp(-(offset + slope ln(confidence + 0.001))))`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The curve's offset.
    pub offset: f64,
    /// Its slope in ln(confidence).
    pub slope: f64,
    /// Validation pairs it was fitted on (for the record).
    pub pairs: usize,
}

impl Calibration {
    /// The chance that an answer of this raw confidence is within [`SUCCESS_DEG`].
    pub fn probability(&self, confidence: f64) -> f64 {
        let z = self.offset + self.slope * (confidence.max(0.0) + FLOOR).ln();
        1.0 / (1.0 + (-z).exp())
    }

    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        if !(self.offset.is_finite() && self.slope.is_finite()) {
            return Err("calibration: offset and slope must be finite".into());
        }
        if self.slope < 0.0 {
            return Err("calibration: a negative slope would trust lower confidences more".into());
        }
        Ok(())
    }

    /// Maximum-likelihood fit (Newton's method, with a weak ridge on the slope so that
    /// perfectly separated samples still give a finite curve) to (raw confidence, whether the
    /// answer was right) of validation pairs.
    pub fn fit(samples: &[(f64, bool)]) -> Result<Calibration> {
        let right = samples.iter().filter(|s| s.1).count();
        if right == 0 || right == samples.len() {
            return Err(Error::BadInput(format!(
                "calibration needs right and wrong answers: {right} of {} pairs right",
                samples.len()
            )));
        }
        if samples.iter().any(|s| !s.0.is_finite()) {
            return Err(Error::BadInput(
                "calibration: a confidence is not finite".into(),
            ));
        }
        const RIDGE: f64 = 1e-3;
        let xs: Vec<(f64, f64)> = samples
            .iter()
            .map(|&(c, ok)| ((c.max(0.0) + FLOOR).ln(), ok as u8 as f64))
            .collect();
        let (mut a, mut b) = (0.0f64, 0.0f64);
        for _ in 0..100 {
            let (mut ga, mut gb, mut haa, mut hab, mut hbb) = (0.0, -RIDGE * b, 0.0, 0.0, RIDGE);
            for &(x, y) in &xs {
                let p = 1.0 / (1.0 + (-(a + b * x)).exp());
                let w = p * (1.0 - p);
                ga += y - p;
                gb += (y - p) * x;
                haa += w;
                hab += w * x;
                hbb += w * x * x;
            }
            let det = haa * hbb - hab * hab;
            if det <= 0.0 || !det.is_finite() {
                break;
            }
            let (da, db) = ((hbb * ga - hab * gb) / det, (haa * gb - hab * ga) / det);
            a += da;
            b += db;
            if da.abs() + db.abs() < 1e-10 {
                break;
            }
        }
        let c = Calibration {
            offset: a,
            slope: b,
            pairs: samples.len(),
        };
        c.check().map_err(Error::BadInput)?;
        Ok(c)
    }
}

/// The lines of a results file that the pipeline answered, each with its 0-based index: `eval
/// align --results` lines of method `ours` (other methods are skipped) or `relpose batch`
/// lines (failed pairs are skipped).
pub(crate) fn pipeline_lines(path: &std::path::Path) -> Result<Vec<(usize, serde_json::Value)>> {
    let text = crate::files::read_text_limited(path, crate::limits::MAX_LIST_BYTES)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| Error::bad_file(path, format!("line {}: not JSON: {e}", i + 1)))?;
        if v.get("error").is_some()
            || v.get("method")
                .and_then(|m| m.as_str())
                .is_some_and(|m| m != "ours")
        {
            continue;
        }
        out.push((i, v));
    }
    Ok(out)
}

/// (confidence, right answer) of every scored pair in a results file: `eval align --results`
/// lines (of method `ours`; other methods are skipped) or `relpose batch` output (failed pairs
/// are skipped). Not through `batch::read_results`, which takes a missing confidence as 0 (the
/// peers' lines may have none): a curve fitted to such zeros would be wrong, so a line without
/// one is an error here.
pub fn read_samples(path: &std::path::Path) -> Result<Vec<(f64, bool)>> {
    let mut samples = Vec::new();
    for (i, v) in pipeline_lines(path)? {
        let num = |k: &str| v.get(k).and_then(|x| x.as_f64());
        match (num("confidence"), num("rot_err")) {
            (Some(c), Some(e)) => samples.push((c, e < SUCCESS_DEG)),
            _ => {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "line {}: no \"confidence\" and \"rot_err\" (results with ground truth)",
                        i + 1
                    ),
                ));
            }
        }
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn fit_recovers_a_known_curve() {
        let truth = Calibration {
            offset: 2.0,
            slope: 1.5,
            pairs: 0,
        };
        let mut rng = Rng::new(11);
        let samples: Vec<(f64, bool)> = (0..4000)
            .map(|_| {
                let c = rng.range(0.0, 0.6);
                (c, rng.range(0.0, 1.0) < truth.probability(c))
            })
            .collect();
        let fit = Calibration::fit(&samples).unwrap();
        assert!((fit.offset - 2.0).abs() < 0.3, "{fit:?}");
        assert!((fit.slope - 1.5).abs() < 0.2, "{fit:?}");
        // Monotone, and in (0, 1).
        assert!(fit.probability(0.0) < fit.probability(0.1));
        assert!(fit.probability(0.1) < fit.probability(0.5));
        assert!(fit.probability(0.0) > 0.0 && fit.probability(1.0) < 1.0);
    }

    #[test]
    fn fit_needs_both_outcomes_and_stays_finite_when_separated() {
        assert!(Calibration::fit(&[(0.1, true), (0.2, true)]).is_err());
        assert!(Calibration::fit(&[(0.1, false)]).is_err());
        assert!(Calibration::fit(&[(f64::NAN, false), (0.2, true)]).is_err());
        // Perfectly separated: the ridge keeps the slope finite.
        let fit =
            Calibration::fit(&[(0.01, false), (0.02, false), (0.3, true), (0.4, true)]).unwrap();
        assert!(fit.slope.is_finite() && fit.slope > 0.0);
        assert!(fit.probability(0.4) > 0.5 && fit.probability(0.01) < 0.5);
    }
}
