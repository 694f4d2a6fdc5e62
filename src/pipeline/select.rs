//! Choosing among the refined hypotheses. The agreement score alone often prefers a wrong
//! pose: on sensor windows (a fifth of the face observed) the match of the observed pixels
//! alone lands on a small overlap that the ICP then fits well, and a wrong pose can put the
//! observed points onto plausible completed surfaces. A logistic choice over what the scoring
//! and the refinement measured of each hypothesis (its evidence), fitted on validation pairs
//! (`relpose select`), picks the right one among them more often, and says how likely the one
//! it picked is right: beside the hypotheses it weighs a fixed alternative, "none is right",
//! which is what it learns from pairs where none was.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

use super::calibrate::SUCCESS_DEG;

/// What one scan's observed points, moved by a pose, say about it: shares of the points
/// sampled.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OneWay {
    /// Landing on a surface the other scan observed.
    pub observed_hits: f64,
    /// Their agreement (depth × colour × normal), summed over the points and divided by all.
    pub observed_agreement: f64,
    /// The same without colour (depth × normal).
    pub observed_geometry: f64,
    /// Landing on a completed surface.
    pub completed_hits: f64,
    /// Their agreement with it.
    pub completed_agreement: f64,
    /// The same without colour.
    pub completed_geometry: f64,
    /// Floating in front of an observed surface (which the other scan would have seen).
    pub violations: f64,
    /// Floating in front of a completed surface.
    pub completed_violations: f64,
    /// Landing where the other map has no surface.
    pub outside: f64,
}

impl OneWay {
    /// The agreement score of this direction, in [0, 1]: agreement, less one per violation.
    pub fn score(&self) -> f64 {
        (self.observed_agreement + self.completed_agreement - self.violations).clamp(0.0, 1.0)
    }
}

/// The names of a hypothesis's evidence, in order: the mean and the smaller of both
/// directions for each [`OneWay`] share, then the refined inlier share, the agreement score and
/// whether the ICP kept its answer, then how far it turns the scans' ups apart (the up check's
/// tilt in degrees over 90; 0 where no up was read). Where a hypothesis came from (a step's match, the observed
/// faces' match, the identity) is left out on purpose: how often each source is right depends
/// on the scans (on synthetic Kinect windows the observed faces' match is the least reliable,
/// on real frames it is often the right one), so a preference for a source learned on one kind
/// of scan misleads on another.
pub const EVIDENCE: [&str; 20] = [
    "observed_agreement_mean",
    "observed_agreement_min",
    "observed_geometry_mean",
    "observed_geometry_min",
    "completed_agreement_mean",
    "completed_agreement_min",
    "completed_geometry_mean",
    "completed_geometry_min",
    "violations_mean",
    "violations_min",
    "completed_violations_mean",
    "completed_violations_min",
    "outside_mean",
    "outside_min",
    "observed_hits_mean",
    "observed_hits_min",
    "inliers",
    "score",
    "refined",
    "tilt",
];

/// The agreement score of a pose from both directions of its scoring: their mean.
pub fn score(ab: &OneWay, ba: &OneWay) -> f64 {
    0.5 * (ab.score() + ba.score())
}

/// A hypothesis's evidence ([`EVIDENCE`]) from both directions of its scoring (its agreement
/// score among them), its refinement's inlier share, whether the ICP kept its answer and its
/// tilt of the ups (degrees).
pub fn evidence(ab: &OneWay, ba: &OneWay, inliers: f64, refined: bool, tilt_deg: f64) -> Vec<f64> {
    let mut v = Vec::with_capacity(EVIDENCE.len());
    let shares = |o: &OneWay| {
        [
            o.observed_agreement,
            o.observed_geometry,
            o.completed_agreement,
            o.completed_geometry,
            o.violations,
            o.completed_violations,
            o.outside,
            o.observed_hits,
        ]
    };
    for (x, y) in shares(ab).into_iter().zip(shares(ba)) {
        v.push(0.5 * (x + y));
        v.push(x.min(y));
    }
    v.push(inliers);
    v.push(score(ab, ba));
    v.push(if refined { 1.0 } else { 0.0 });
    v.push(tilt_deg / 90.0);
    debug_assert_eq!(v.len(), EVIDENCE.len());
    v
}

/// One refined candidate of a validation pair: its evidence and its rotation error (degrees).
pub type Candidate = (Vec<f64>, f64);

/// A linear preference over standardised evidence: the hypothesis with the largest logit
/// `bias + Σ weight (x - mean) / scale` is chosen. Its share of the softmax over the
/// hypotheses and "none is right" (logit 0) is its confidence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// The evidence it reads, by name (must be this build's [`EVIDENCE`]).
    pub features: Vec<String>,
    /// Each feature's mean over the hypotheses it was fitted on.
    pub mean: Vec<f64>,
    /// Each feature's spread there (positive).
    pub scale: Vec<f64>,
    /// The weights.
    pub weights: Vec<f64>,
    /// The logit's offset against "none is right".
    pub bias: f64,
    /// Validation pairs it was fitted on (for the record).
    pub pairs: usize,
}

/// The ridge on the weights (over the pairs' mean log-likelihood): a few hundred pairs fit 19
/// weights, and the cross-checks in `assets/model/README.md` chose this strength.
const RIDGE: f64 = 10.0;
/// Gradient steps of the fit (full batch, deterministic).
const FIT_STEPS: usize = 3000;
const FIT_RATE: f64 = 0.1;

impl Selection {
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        // A prefix, so that a choice fitted before later evidence was added reads what it read.
        let n = self.features.len();
        if n == 0
            || n > EVIDENCE.len()
            || self
                .features
                .iter()
                .map(String::as_str)
                .ne(EVIDENCE[..n].iter().copied())
        {
            return Err(format!(
                "selection: features must be this build's evidence {EVIDENCE:?}, or its first ones"
            ));
        }
        super::linear::check(
            "selection",
            n,
            &self.mean,
            &self.scale,
            &self.weights,
            self.bias,
        )
    }

    /// The preference for a hypothesis of this evidence (larger is better).
    pub fn logit(&self, evidence: &[f64]) -> f64 {
        super::linear::score(self.bias, evidence, &self.mean, &self.scale, &self.weights)
    }

    /// Which of these candidates' evidence it prefers: the first of the largest logits, as
    /// the pipeline's ranking takes it; `None` for no candidate.
    pub fn preferred<'e>(&self, evidence: impl IntoIterator<Item = &'e [f64]>) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (k, x) in evidence.into_iter().enumerate() {
            let l = self.logit(x);
            if best.is_none_or(|(_, b)| l > b) {
                best = Some((k, l));
            }
        }
        best.map(|(k, _)| k)
    }

    /// Each hypothesis's share of the softmax over the logits and "none is right" (logit 0):
    /// the chance that it is the right one.
    pub fn shares(logits: &[f64]) -> Vec<f64> {
        let top = logits.iter().copied().fold(0.0f64, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - top).exp()).collect();
        let sum: f64 = e.iter().sum::<f64>() + (-top).exp();
        e.iter().map(|x| x / sum).collect()
    }

    /// Fits the weights to validation pairs, each its hypotheses' evidence with their rotation
    /// errors: maximum likelihood, under the softmax with "none is right", of the right
    /// hypotheses (under [`SUCCESS_DEG`], shared equally when there are several) or of "none"
    /// where there is no right one, with a ridge on the weights (not the bias).
    pub fn fit(pairs: &[Vec<Candidate>]) -> Result<Selection> {
        let n = EVIDENCE.len();
        let all: Vec<&Vec<f64>> = pairs.iter().flatten().map(|(x, _)| x).collect();
        if let Some(bad) = all
            .iter()
            .find(|x| x.len() != n || x.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::BadInput(format!(
                "selection: evidence of {} values (finite, {n} expected)",
                bad.len()
            )));
        }
        let rows: Vec<&[f64]> = all.iter().map(|x| x.as_slice()).collect();
        let (mean, scale) = super::linear::mean_and_scale(&rows, n);
        if !pairs.iter().flatten().any(|(_, e)| *e < SUCCESS_DEG) {
            return Err(Error::BadInput(format!(
                "selection needs pairs with a hypothesis under {SUCCESS_DEG}°: none of {}",
                pairs.len()
            )));
        }
        // Per pair: standardised evidence, and the target share of each hypothesis (the rest,
        // if any, is "none is right").
        let usable: Vec<(Vec<Vec<f64>>, Vec<f64>)> = pairs
            .iter()
            .filter(|h| !h.is_empty())
            .map(|h| {
                let right = h.iter().filter(|(_, e)| *e < SUCCESS_DEG).count().max(1) as f64;
                let z = h
                    .iter()
                    .map(|(x, _)| (0..n).map(|j| (x[j] - mean[j]) / scale[j]).collect())
                    .collect();
                let t = h
                    .iter()
                    .map(|(_, e)| if *e < SUCCESS_DEG { 1.0 / right } else { 0.0 })
                    .collect();
                (z, t)
            })
            .collect();
        let m = usable.len() as f64;
        let (mut w, mut bias) = (vec![0.0f64; n], 0.0f64);
        for _ in 0..FIT_STEPS {
            let mut grad: Vec<f64> = w.iter().map(|x| RIDGE * x / m).collect();
            let mut grad_bias = 0.0;
            for (z, t) in &usable {
                let logits: Vec<f64> = z
                    .iter()
                    .map(|x: &Vec<f64>| bias + x.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>())
                    .collect();
                let p = Selection::shares(&logits);
                for (k, x) in z.iter().enumerate() {
                    let r = (t[k] - p[k]) / m;
                    grad_bias -= r;
                    for j in 0..n {
                        grad[j] -= x[j] * r;
                    }
                }
            }
            for j in 0..n {
                w[j] -= FIT_RATE * grad[j];
            }
            bias -= FIT_RATE * grad_bias;
        }
        let s = Selection {
            features: EVIDENCE.iter().map(|s| s.to_string()).collect(),
            mean,
            scale,
            weights: w,
            bias,
            pairs: usable.len(),
        };
        s.check().map_err(Error::BadInput)?;
        Ok(s)
    }
}

/// The candidates of one alignment as results record them: source, agreement score, evidence
/// and, with the ground truth, the rotation error (`"error_deg"`).
pub fn candidates_json(
    candidates: &[super::Hypothesis],
    truth: Option<&crate::geom::Pose>,
) -> serde_json::Value {
    candidates
        .iter()
        .map(|h| {
            let mut c = serde_json::json!({"source": h.source, "score": h.score,
                "evidence": h.evidence, "pose": h.pose});
            if let Some(t) = truth {
                c["error_deg"] = crate::geom::rotation_error_deg(&h.pose, t).into();
            }
            c
        })
        .collect()
}

/// Every pair's candidates (evidence, rotation error) from results with ground truth: `eval
/// align --results` (lines of method `ours`; other methods are skipped) or `relpose batch
/// --candidates` output (failed pairs are skipped).
pub fn read_candidates(path: &std::path::Path) -> Result<Vec<Vec<Candidate>>> {
    let mut pairs = Vec::new();
    for (i, v) in super::calibrate::pipeline_lines(path)? {
        let bad = |what: &str| Error::bad_file(path, format!("line {}: {what}", i + 1));
        let list = v
            .get("candidates")
            .and_then(|c| c.as_array())
            .ok_or_else(|| {
                bad("no \"candidates\" (`eval align --results` or `batch --candidates`, refined)")
            })?;
        let mut pair = Vec::with_capacity(list.len());
        for c in list {
            let e = c.get("error_deg").and_then(|x| x.as_f64());
            let x: Option<Vec<f64>> = c
                .get("evidence")
                .and_then(|x| x.as_array())
                .and_then(|a| a.iter().map(|v| v.as_f64()).collect());
            match (x, e) {
                (Some(x), Some(e)) if x.len() == EVIDENCE.len() => pair.push((x, e)),
                _ => {
                    return Err(bad(&format!(
                        "a candidate without \"error_deg\" (ground truth) and {} \"evidence\" values",
                        EVIDENCE.len()
                    )));
                }
            }
        }
        pairs.push(pair);
    }
    Ok(pairs)
}

/// What `relpose select` fits and reports: the choice fitted to the candidates of every
/// results file, and how it does on the pairs it was fitted on.
pub struct ChoiceFit {
    /// The fitted choice.
    pub selection: Selection,
    /// Pairs with candidates.
    pub pairs: usize,
    /// Pairs with a candidate under [`super::calibrate::SUCCESS_DEG`].
    pub reachable: usize,
    /// Pairs whose best-scored candidate is right.
    pub before: usize,
    /// Pairs whose candidate the choice prefers is right.
    pub after: usize,
}

/// Fits the choice to the candidates of `results` (`eval align --results` or `relpose batch
/// --candidates` output).
pub fn fit_choice(results: &[std::path::PathBuf]) -> Result<ChoiceFit> {
    use super::calibrate::SUCCESS_DEG;
    let mut pairs = Vec::new();
    for r in results {
        pairs.extend(read_candidates(r)?);
    }
    let selection = Selection::fit(&pairs)?;
    let right = |h: &[Candidate], k: usize| h.get(k).is_some_and(|c| c.1 < SUCCESS_DEG);
    let count = |f: &dyn Fn(&[Candidate]) -> bool| pairs.iter().filter(|h| f(h)).count();
    Ok(ChoiceFit {
        pairs: pairs.len(),
        reachable: count(&|h| h.iter().any(|c| c.1 < SUCCESS_DEG)),
        before: count(&|h| right(h, 0)),
        after: count(&|h| {
            selection
                .preferred(h.iter().map(|c| &c.0[..]))
                .is_some_and(|k| right(h, k))
        }),
        selection,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Pairs whose right hypothesis is marked by a large value of one feature and noise in
    /// the rest.
    fn marked(feature: usize, pairs: usize, seed: u64) -> Vec<Vec<Candidate>> {
        let mut rng = Rng::new(seed);
        (0..pairs)
            .map(|_| {
                let right = (rng.range(0.0, 4.0) as usize).min(3);
                (0..4)
                    .map(|k| {
                        let mut x: Vec<f64> =
                            (0..EVIDENCE.len()).map(|_| rng.range(0.0, 1.0)).collect();
                        if k == right {
                            x[feature] += 0.8;
                        }
                        (x, if k == right { 1.0 } else { 90.0 })
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn the_fit_learns_which_evidence_marks_the_right_hypothesis() {
        for feature in [2, 16, 18] {
            let s = Selection::fit(&marked(feature, 200, feature as u64)).unwrap();
            let top = (0..EVIDENCE.len())
                .max_by(|&i, &j| s.weights[i].total_cmp(&s.weights[j]))
                .unwrap();
            assert_eq!(top, feature, "{:?}", s.weights);
            // On fresh pairs it picks the right one far above chance (1 in 4).
            let test = marked(feature, 200, 100 + feature as u64);
            let hits = test
                .iter()
                .filter(|h| {
                    let best = s.preferred(h.iter().map(|c| &c.0[..])).unwrap();
                    h[best].1 < SUCCESS_DEG
                })
                .count();
            assert!(hits > 150, "{hits} of 200");
        }
    }

    #[test]
    fn the_fit_refuses_what_it_cannot_learn_from() {
        let wrong: Vec<Vec<Candidate>> = vec![vec![(vec![0.0; EVIDENCE.len()], 50.0); 3]; 4];
        assert!(Selection::fit(&wrong).is_err());
        let short = vec![vec![(vec![0.0; 3], 1.0)]];
        assert!(Selection::fit(&short).is_err());
        let mut nan = marked(0, 10, 1);
        nan[0][0].0[0] = f64::NAN;
        assert!(Selection::fit(&nan).is_err());
    }

    #[test]
    fn the_chosen_share_is_the_chance_that_it_is_right() {
        // Half the pairs have no right hypothesis (nothing marked): there the share of the
        // preferred one must be low, where one is marked high.
        let mut pairs = marked(5, 300, 9);
        for h in pairs.iter_mut().skip(150) {
            for c in h.iter_mut() {
                c.0[5] = c.0[6];
                c.1 = 90.0;
            }
        }
        let s = Selection::fit(&pairs).unwrap();
        let chosen_share = |h: &Vec<Candidate>| {
            let logits: Vec<f64> = h.iter().map(|c| s.logit(&c.0)).collect();
            Selection::shares(&logits).into_iter().fold(0.0, f64::max)
        };
        let mean = |p: &[Vec<Candidate>]| p.iter().map(chosen_share).sum::<f64>() / p.len() as f64;
        let (with, without) = (mean(&pairs[..150]), mean(&pairs[150..]));
        assert!(with > 0.5 && without < 0.35, "{with} {without}");
    }

    #[test]
    fn a_selection_must_read_this_builds_evidence() {
        let s = Selection::fit(&marked(0, 50, 3)).unwrap();
        assert!(s.check().is_ok());
        let mut renamed = s.clone();
        renamed.features[0] = "colour".into();
        assert!(renamed.check().is_err());
        let mut short = s.clone();
        short.weights.pop();
        assert!(short.check().is_err());
        let mut flat = s.clone();
        flat.scale[3] = 0.0;
        assert!(flat.check().is_err());
        // The first of equal logits is preferred, as the pipeline's stable ranking takes it.
        let mut one = s.clone();
        one.weights = vec![0.0; EVIDENCE.len()];
        one.weights[0] = 1.0;
        one.mean = vec![0.0; EVIDENCE.len()];
        one.scale = vec![1.0; EVIDENCE.len()];
        let ev = |x: f64| {
            let mut v = vec![0.0; EVIDENCE.len()];
            v[0] = x;
            v
        };
        let (low, high) = (ev(0.1), ev(0.7));
        let list = [&low[..], &high[..], &high[..], &low[..]];
        assert_eq!(one.preferred(list), Some(1));
        assert_eq!(one.preferred(std::iter::empty::<&[f64]>()), None);
        // "None is right" takes the rest of the softmax.
        let shares = Selection::shares(&[1.0, 2.0, 3.0]);
        let e = [1f64.exp(), 2f64.exp(), 3f64.exp(), 1.0];
        let total: f64 = e.iter().sum();
        for k in 0..3 {
            assert!((shares[k] - e[k] / total).abs() < 1e-12);
        }
        assert!((Selection::shares(&[-800.0])[0]).abs() < 1e-12);
        assert!((Selection::shares(&[800.0])[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn evidence_names_its_values() {
        let ab = OneWay {
            observed_agreement: 0.4,
            violations: 0.1,
            ..Default::default()
        };
        let ba = OneWay {
            observed_agreement: 0.2,
            ..Default::default()
        };
        let v = evidence(&ab, &ba, 0.3, true, 45.0);
        let at = |name: &str| v[EVIDENCE.iter().position(|n| *n == name).unwrap()];
        assert!((at("observed_agreement_mean") - 0.3).abs() < 1e-12);
        assert_eq!(at("observed_agreement_min"), 0.2);
        assert!((at("violations_mean") - 0.05).abs() < 1e-12);
        assert_eq!(at("violations_min"), 0.0);
        assert_eq!(at("inliers"), 0.3);
        // (0.4 - 0.1 + 0.2) / 2: agreement less violations, per direction, then the mean.
        assert!((at("score") - 0.25).abs() < 1e-12);
        assert_eq!(at("refined"), 1.0);
        assert_eq!(at("tilt"), 0.5);
        assert_eq!(evidence(&ab, &ba, 0.0, false, 0.0)[18], 0.0);
        assert_eq!(v.len(), EVIDENCE.len());
        assert!((ab.score() - 0.3).abs() < 1e-12);
    }
}
