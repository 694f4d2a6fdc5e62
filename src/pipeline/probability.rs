//! The chance that a hypothesis is right, from everything the pipeline measured of it: a
//! logistic model over its margin over the other top hypotheses, its rank, how many other
//! refined candidates (from other sources: the steps, the observed faces, the geometry, the
//! identity) landed on the same pose, and its evidence ([`super::select::EVIDENCE`]). Fitted
//! on validation pairs (`relpose calibrate --from-evidence`) over the top hypotheses of each
//! (right or not), so the top-k carry probabilities a pose graph can weigh, not just the
//! answer. One number alone (the margin through [`super::calibrate::Calibration`]) ranks
//! answers but cannot tell a right answer that another reading nearly matches from a wrong one.

use serde::{Deserialize, Serialize};

use super::Hypothesis;
use super::calibrate::SUCCESS_DEG;
use super::select::EVIDENCE;
use crate::error::{Error, Result};
use crate::geom::{Pose, rotation_error_deg};

/// Candidates within this many degrees of a hypothesis agree with it.
pub const AGREE_DEG: f64 = 5.0;

/// What the model reads before the evidence.
const HEAD: [&str; 3] = ["margin", "rank", "agreeing"];

/// The names of what the model reads of a hypothesis, in order.
pub fn feature_names() -> Vec<String> {
    HEAD.iter()
        .chain(EVIDENCE.iter())
        .map(|s| s.to_string())
        .collect()
}

/// What the model reads of `top[k]` (the top hypotheses, best first), with `pool` the poses
/// of every refined candidate (the top among them): its score less the best other top score
/// (its score alone when it is the only one), its rank, how many other candidates lie within
/// [`AGREE_DEG`] of it, and its evidence (zeros where it was not refined).
pub fn features(top: &[Hypothesis], k: usize, pool: &[Pose]) -> Vec<f64> {
    let h = &top[k];
    let other = (0..top.len())
        .filter(|&j| j != k)
        .map(|j| top[j].score)
        .reduce(f64::max);
    let margin = other.map_or(h.score, |o| h.score - o);
    let near = pool
        .iter()
        .filter(|p| rotation_error_deg(p, &h.pose) <= AGREE_DEG)
        .count();
    let mut x = vec![margin, k as f64, near.saturating_sub(1) as f64];
    if h.evidence.len() == EVIDENCE.len() {
        x.extend_from_slice(&h.evidence);
    } else {
        x.extend(std::iter::repeat_n(0.0, EVIDENCE.len()));
    }
    x
}

/// A logistic model over standardised features: `1 / (1 + exp(-(bias + Σ w (x - mean) / scale)))`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Probability {
    /// What it reads, by name ([`feature_names`] of this build).
    pub features: Vec<String>,
    /// Each feature's mean over the hypotheses it was fitted on.
    pub mean: Vec<f64>,
    /// Each feature's spread there (positive).
    pub scale: Vec<f64>,
    /// The weights.
    pub weights: Vec<f64>,
    /// The offset.
    pub bias: f64,
    /// Validation pairs it was fitted on (for the record).
    pub pairs: usize,
}

/// The ridge on the weights (of standardised features), against a few hundred hypotheses.
const RIDGE: f64 = 1.0;

impl Probability {
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let names = feature_names();
        if self.features != names {
            return Err(format!(
                "probability: features must be exactly {names:?} (this build's)"
            ));
        }
        super::linear::check(
            "probability",
            names.len(),
            &self.mean,
            &self.scale,
            &self.weights,
            self.bias,
        )
    }

    /// The chance that a hypothesis with these features is within [`SUCCESS_DEG`].
    pub fn of(&self, x: &[f64]) -> f64 {
        let z = super::linear::score(self.bias, x, &self.mean, &self.scale, &self.weights);
        1.0 / (1.0 + (-z).exp())
    }

    /// Maximum-likelihood fit (Newton's method, ridge on the weights) to (features, right) of
    /// the top hypotheses of `pairs` validation pairs.
    pub fn fit(samples: &[(Vec<f64>, bool)], pairs: usize) -> Result<Probability> {
        let n = feature_names().len();
        if let Some((x, _)) = samples
            .iter()
            .find(|(x, _)| x.len() != n || x.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::BadInput(format!(
                "probability: features of {} values (finite, {n} expected)",
                x.len()
            )));
        }
        let right = samples.iter().filter(|s| s.1).count();
        if right == 0 || right == samples.len() {
            return Err(Error::BadInput(format!(
                "probability needs right and wrong hypotheses: {right} of {} right",
                samples.len()
            )));
        }
        let rows: Vec<&[f64]> = samples.iter().map(|(x, _)| x.as_slice()).collect();
        let (mean, scale) = super::linear::mean_and_scale(&rows, n);
        // Standardised, with a leading 1 for the bias.
        let z: Vec<(Vec<f64>, f64)> = samples
            .iter()
            .map(|(x, ok)| {
                let mut v = vec![1.0];
                v.extend((0..n).map(|j| (x[j] - mean[j]) / scale[j]));
                (v, if *ok { 1.0 } else { 0.0 })
            })
            .collect();
        let m = n + 1;
        let mut w = nalgebra::DVector::<f64>::zeros(m);
        for _ in 0..50 {
            let mut grad = nalgebra::DVector::<f64>::zeros(m);
            let mut hess = nalgebra::DMatrix::<f64>::zeros(m, m);
            for (x, y) in &z {
                let x = nalgebra::DVector::from_column_slice(x);
                let p = 1.0 / (1.0 + (-x.dot(&w)).exp());
                grad += &x * (y - p);
                hess += &x * x.transpose() * (p * (1.0 - p));
            }
            for j in 1..m {
                grad[j] -= RIDGE * w[j];
                hess[(j, j)] += RIDGE;
            }
            let Some(step) = hess.lu().solve(&grad) else {
                break;
            };
            w += &step;
            if step.norm() < 1e-10 {
                break;
            }
        }
        let p = Probability {
            features: feature_names(),
            mean,
            scale,
            weights: w.iter().skip(1).copied().collect(),
            bias: w[0],
            pairs,
        };
        p.check().map_err(Error::BadInput)?;
        Ok(p)
    }
}

/// One validation pair's top hypotheses as the model reads them: (features, right) each.
pub type PairSamples = Vec<(Vec<f64>, bool)>;

/// The top hypotheses' features of every pair of a results file with candidates (`relpose
/// batch --candidates` with ground truth), as the pipeline would have ranked them: the
/// candidates in their recorded order (the pipeline's preference), the first `count` more
/// than `distinct_deg` apart.
pub fn read_pair_samples(
    path: &std::path::Path,
    distinct_deg: f64,
    count: usize,
) -> Result<Vec<PairSamples>> {
    let mut out = Vec::new();
    for (i, v) in super::calibrate::pipeline_lines(path)? {
        let bad = |what: &str| Error::bad_file(path, format!("line {}: {what}", i + 1));
        let list = v
            .get("candidates")
            .and_then(|c| c.as_array())
            .ok_or_else(|| bad("no \"candidates\" (`relpose batch --candidates`)"))?;
        let mut pool = Vec::with_capacity(list.len());
        for c in list {
            let pose = c
                .get("pose")
                .ok_or_else(|| bad("a candidate without a pose"))
                .and_then(|p| super::batch::pose_from_json(p).map_err(|e| bad(&e)))?;
            let number = |k: &str| c.get(k).and_then(|x| x.as_f64());
            let evidence: Option<Vec<f64>> = c
                .get("evidence")
                .and_then(|x| x.as_array())
                .and_then(|a| a.iter().map(|v| v.as_f64()).collect());
            let (Some(score), Some(error), Some(evidence)) =
                (number("score"), number("error_deg"), evidence)
            else {
                return Err(bad(
                    "a candidate without \"score\", \"evidence\" and \"error_deg\" (ground truth)",
                ));
            };
            let h = Hypothesis {
                evidence,
                ..Hypothesis::new(pose, score, String::new())
            };
            pool.push((h, error));
        }
        let hypotheses: Vec<Hypothesis> = pool.iter().map(|(h, _)| h.clone()).collect();
        let poses: Vec<Pose> = hypotheses.iter().map(|h| h.pose).collect();
        let top = super::distinct_in_order(&hypotheses, distinct_deg, count);
        let samples = (0..top.len())
            .map(|k| {
                let error = pool
                    .iter()
                    .find(|(h, _)| h.pose == top[k].pose)
                    .map_or(180.0, |(_, e)| *e);
                (features(&top, k, &poses), error < SUCCESS_DEG)
            })
            .collect();
        out.push(samples);
    }
    Ok(out)
}

/// The geometric exit ([`super::GeometricExit`]) fitted to validation results (`relpose
/// batch` with ground truth, run without an exit or with one the fit will not lower): over
/// the pairs whose refined geometric match (`"geometric_match"`, kept by the ICP) has an
/// inlier share above that of every wrong one, the least such share (a hundredth above the
/// highest wrong one); its probability is their record's (right + 1) / (taken + 2). `None`
/// where no pair would be taken.
pub fn fit_geometric_exit(path: &std::path::Path) -> Result<Option<super::GeometricExit>> {
    let mut samples: Vec<(f64, bool)> = Vec::new();
    for (_, v) in super::calibrate::pipeline_lines(path)? {
        let Some(m) = v.get("geometric_match") else {
            continue;
        };
        let number = |k: &str| m.get(k).and_then(|x| x.as_f64());
        let kept = m.get("kept").and_then(|x| x.as_bool()) == Some(true);
        if let (true, Some(share), Some(error)) = (kept, number("inliers"), number("rot_err")) {
            samples.push((share, error < SUCCESS_DEG));
        }
    }
    let worst_wrong = samples
        .iter()
        .filter(|s| !s.1)
        .map(|s| s.0)
        .fold(0.0f64, f64::max);
    let inliers = ((worst_wrong * 100.0).ceil() + 1.0) / 100.0;
    let taken: Vec<bool> = samples
        .iter()
        .filter(|s| s.0 >= inliers)
        .map(|s| s.1)
        .collect();
    if taken.is_empty() || inliers > 1.0 {
        return Ok(None);
    }
    let right = taken.iter().filter(|ok| **ok).count();
    Ok(Some(super::GeometricExit {
        inliers,
        probability: (right as f64 + 1.0) / (taken.len() as f64 + 2.0),
        pairs: taken.len(),
    }))
}

/// Out-of-fold check of a fit on `pairs` (every `folds`-th pair a fold, so that a list sorted by
/// bucket spreads each bucket over the folds): for each pair, its
/// answer's (first top hypothesis's) probability from a model fitted on the other folds, and
/// whether the answer was right.
pub fn out_of_fold(pairs: &[PairSamples], folds: usize) -> Result<Vec<(f64, bool)>> {
    let folds = folds.clamp(2, pairs.len().max(2));
    let mut out = Vec::with_capacity(pairs.len());
    for f in 0..folds {
        let held = |i: usize| i % folds == f;
        let train: Vec<(Vec<f64>, bool)> = (0..pairs.len())
            .filter(|&i| !held(i))
            .flat_map(|i| pairs[i].iter().cloned())
            .collect();
        let model = Probability::fit(&train, pairs.len())?;
        for (i, p) in pairs.iter().enumerate() {
            if held(i) && !p.is_empty() {
                out.push((model.of(&p[0].0), p[0].1));
            }
        }
    }
    Ok(out)
}

/// What `relpose calibrate --from-evidence` fits and reports.
pub struct EvidenceFit {
    /// The probability model.
    pub model: Probability,
    /// The geometric exit fitted on the same results (`None`: no pair's match would be taken).
    pub exit: Option<super::GeometricExit>,
    /// Pairs, and top hypotheses among them, and how many of those were right.
    pub pairs: usize,
    /// Top hypotheses fitted on.
    pub hypotheses: usize,
    /// Of them, those under [`super::calibrate::SUCCESS_DEG`].
    pub right: usize,
    /// Out of fold ([`FOLDS`] folds): each pair's answer's probability and whether it was right.
    pub held_out: Vec<(f64, bool)>,
}

/// Folds of the out-of-fold check.
pub const FOLDS: usize = 5;

/// Fits the probability model and the geometric exit to the results of validation pairs
/// (`relpose batch --candidates` output), with an out-of-fold check.
pub fn fit_from_results(results: &std::path::Path) -> Result<EvidenceFit> {
    let pairs = read_pair_samples(results, super::DISTINCT_DEG, super::TOP)?;
    let samples: Vec<(Vec<f64>, bool)> = pairs.iter().flatten().cloned().collect();
    let bad = |e: crate::Error| crate::Error::bad_file(results, e.to_string());
    let model = Probability::fit(&samples, pairs.len()).map_err(bad)?;
    let held_out = out_of_fold(&pairs, FOLDS).map_err(bad)?;
    Ok(EvidenceFit {
        model,
        exit: fit_geometric_exit(results)?,
        pairs: pairs.len(),
        hypotheses: samples.len(),
        right: samples.iter().filter(|s| s.1).count(),
        held_out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use nalgebra::Vector3;

    #[test]
    fn features_read_the_margin_the_rank_and_the_agreeing_candidates() {
        let turn =
            |deg: f64| Pose::from_axis_angle(Vector3::y(), deg.to_radians(), Vector3::zeros());
        let mut top = vec![
            Hypothesis::new(turn(0.0), 0.5, "a".into()),
            Hypothesis::new(turn(30.0), 0.2, "b".into()),
        ];
        top[0].evidence = vec![0.25; EVIDENCE.len()];
        let pool = [turn(0.0), turn(2.0), turn(4.0), turn(30.0), turn(90.0)];
        let x = features(&top, 0, &pool);
        assert_eq!(x.len(), feature_names().len());
        assert!((x[0] - 0.3).abs() < 1e-12);
        assert_eq!((x[1], x[2]), (0.0, 2.0));
        assert!(x[3..].iter().all(|v| *v == 0.25));
        let y = features(&top, 1, &pool);
        assert!((y[0] + 0.3).abs() < 1e-12);
        assert_eq!((y[1], y[2]), (1.0, 0.0));
        assert!(y[3..].iter().all(|v| *v == 0.0), "no evidence: zeros");
        assert_eq!(features(&top[..1], 0, &pool)[0], 0.5);
    }

    #[test]
    fn the_fit_recovers_which_feature_tells_and_is_calibrated() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let n = feature_names().len();
        // Right with a chance that rises with feature 2 (agreeing), nothing else matters.
        let sample = |rng: &mut Rng| {
            let x: Vec<f64> = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
            let p = 1.0 / (1.0 + (-(0.5 + 3.0 * x[2])).exp());
            let ok = rng.range(0.0, 1.0) < p;
            (x, ok)
        };
        let train: Vec<(Vec<f64>, bool)> = (0..3000).map(|_| sample(&mut rng)).collect();
        let m = Probability::fit(&train, 3000).unwrap();
        assert!(m.check().is_ok());
        let top = (0..n)
            .max_by(|&i, &j| m.weights[i].abs().total_cmp(&m.weights[j].abs()))
            .unwrap();
        assert_eq!(top, 2, "seed {seed}: {:?}", m.weights);
        // Fresh samples: of those the model puts at 0.7-0.9, 70-90% are right.
        let test: Vec<(Vec<f64>, bool)> = (0..6000).map(|_| sample(&mut rng)).collect();
        let band: Vec<bool> = test
            .iter()
            .filter(|(x, _)| (0.7..0.9).contains(&m.of(x)))
            .map(|(_, ok)| *ok)
            .collect();
        let share = band.iter().filter(|ok| **ok).count() as f64 / band.len() as f64;
        assert!(
            band.len() > 300 && (0.72..0.88).contains(&share),
            "seed {seed}: {share}"
        );
        // Refusals: one outcome only, wrong lengths, non-finite values.
        assert!(Probability::fit(&[(vec![0.0; n], true)], 1).is_err());
        assert!(Probability::fit(&[(vec![0.0; 3], true), (vec![0.0; 3], false)], 1).is_err());
        let mut nan = train.clone();
        nan[5].0[1] = f64::NAN;
        assert!(Probability::fit(&nan, 1).is_err());
        let mut renamed = m.clone();
        renamed.features[0] = "confidence".into();
        assert!(renamed.check().is_err());
        // Out of fold: one probability per pair.
        let pairs: Vec<PairSamples> = train.chunks(3).map(|c| c.to_vec()).collect();
        let oof = out_of_fold(&pairs, 5).unwrap();
        assert_eq!(oof.len(), pairs.len());
    }
}
