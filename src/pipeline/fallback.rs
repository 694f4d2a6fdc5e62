//! Fitting the identity fallback ([`super::Fallback`]) on validation results: the threshold
//! on the best hypothesis's probability below which answering the identity gives the least
//! mean rotation error over the pairs (`relpose calibrate --fallback`).

use super::Fallback;
use super::calibrate::SUCCESS_DEG;
use crate::error::{Error, Result};
use crate::geom::{Pose, rotation_error_deg};

/// One validation pair as the fit sees it: the best hypothesis's probability (`None` where
/// the answer had none), its rotation error and the identity's, degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FallbackSample {
    /// The best hypothesis's probability.
    pub best_probability: Option<f64>,
    /// The best hypothesis's rotation error.
    pub best_error: f64,
    /// The identity's rotation error (the ground truth's rotation angle).
    pub identity_error: f64,
}

/// What the fit found, for `relpose calibrate --fallback` to report.
#[derive(Clone, Debug, PartialEq)]
pub struct FallbackFit {
    /// The fallback, `None` where answering the best hypothesis everywhere is best.
    pub fallback: Option<Fallback>,
    /// Pairs fitted on.
    pub pairs: usize,
    /// Mean rotation error answering the best hypothesis on every pair.
    pub mean_best: f64,
    /// Mean rotation error with the fallback.
    pub mean_fitted: f64,
    /// Right best hypotheses (under [`SUCCESS_DEG`]) the fallback replaces by the identity.
    pub right_lost: usize,
}

/// Thresholds tried: every hundredth of probability.
const STEPS: usize = 100;

/// The threshold in hundredths with the least mean rotation error (the lowest of equals, so
/// that as few pairs as need be fall back), from `samples`.
pub fn fit(samples: &[FallbackSample]) -> Result<FallbackFit> {
    if samples.is_empty() {
        return Err(Error::BadInput("fallback: no pairs to fit on".into()));
    }
    if let Some(s) = samples.iter().find(|s| {
        !(s.best_error.is_finite()
            && s.identity_error.is_finite()
            && s.best_probability.is_none_or(|p| (0.0..=1.0).contains(&p)))
    }) {
        return Err(Error::BadInput(format!(
            "fallback: a pair with errors or a probability out of range: {s:?}"
        )));
    }
    // A threshold's fallback, its record left for the one fitted.
    let at = |below: f64| Fallback {
        below,
        probability: 0.0,
        pairs: 0,
    };
    let mean_at = |f: &Fallback| {
        samples
            .iter()
            .map(|s| {
                if f.applies(s.best_probability) {
                    s.identity_error
                } else {
                    s.best_error
                }
            })
            .sum::<f64>()
            / samples.len() as f64
    };
    let mean_best = samples.iter().map(|s| s.best_error).sum::<f64>() / samples.len() as f64;
    let (mut below, mut least) = (0.0, mean_best);
    for k in 1..=STEPS {
        let t = k as f64 / STEPS as f64;
        let m = mean_at(&at(t));
        if m < least - 1e-9 {
            (below, least) = (t, m);
        }
    }
    // Without a threshold above 0 the answers with no probability still fall back; a fit
    // that helps nowhere leaves the fallback out instead.
    if below == 0.0 {
        return Ok(FallbackFit {
            fallback: None,
            pairs: samples.len(),
            mean_best,
            mean_fitted: mean_best,
            right_lost: 0,
        });
    }
    let chosen = at(below);
    let fell: Vec<&FallbackSample> = samples
        .iter()
        .filter(|s| chosen.applies(s.best_probability))
        .collect();
    let identity_right = fell
        .iter()
        .filter(|s| s.identity_error < SUCCESS_DEG)
        .count();
    Ok(FallbackFit {
        fallback: Some(Fallback {
            below,
            probability: (identity_right as f64 + 1.0) / (fell.len() as f64 + 2.0),
            pairs: fell.len(),
        }),
        pairs: samples.len(),
        mean_best,
        mean_fitted: least,
        right_lost: fell.iter().filter(|s| s.best_error < SUCCESS_DEG).count(),
    })
}

/// The samples of a results file with ground truth (`relpose batch` output, or eval align's
/// `ours` lines): each pair's first `"top"` hypothesis (not the estimate, which an earlier
/// fallback may have made the identity) and its ground truth's rotation.
pub fn read_samples(path: &std::path::Path) -> Result<Vec<FallbackSample>> {
    let mut out = Vec::new();
    for (i, v) in super::calibrate::pipeline_lines(path)? {
        let bad = |what: &str| Error::bad_file(path, format!("line {}: {what}", i + 1));
        let truth: Pose = v
            .get("pose")
            .ok_or_else(|| bad("no ground-truth \"pose\""))
            .and_then(|p| super::batch::pose_from_json(p).map_err(|e| bad(&e)))?;
        let best = v
            .get("top")
            .and_then(|t| t.as_array())
            .and_then(|t| t.first())
            .ok_or_else(|| {
                bad("no \"top\" hypotheses (results of this version's relpose batch)")
            })?;
        let best_error = best
            .get("rot_err")
            .and_then(|x| x.as_f64())
            .ok_or_else(|| bad("a top hypothesis without \"rot_err\" (ground truth)"))?;
        out.push(FallbackSample {
            best_probability: best.get("probability").and_then(|x| x.as_f64()),
            best_error,
            identity_error: rotation_error_deg(&Pose::identity(), &truth),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Drawn pairs whose best hypothesis is right with the chance its probability says, far
    /// off when wrong, while the identity is moderately off: the fit falls back below some
    /// threshold, lowers the mean, and its threshold is the best of a scan of every one.
    #[test]
    fn the_fit_finds_the_threshold_with_the_least_mean_error() {
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        let samples: Vec<FallbackSample> = (0..400)
            .map(|_| {
                let p = rng.range(0.0, 1.0);
                let right = rng.range(0.0, 1.0) < p;
                FallbackSample {
                    best_probability: (rng.below(20) != 0).then_some(p),
                    best_error: if right {
                        rng.range(0.5, 5.0)
                    } else {
                        rng.range(40.0, 180.0)
                    },
                    identity_error: rng.range(5.0, 80.0),
                }
            })
            .collect();
        let fit = fit(&samples).unwrap();
        let f = fit.fallback.expect("falling back helps here");
        assert!(f.below > 0.1 && f.below < 0.9, "seed {seed}: {f:?}");
        assert!(fit.mean_fitted < fit.mean_best, "seed {seed}: {fit:?}");
        let mean_at = |t: f64| {
            samples
                .iter()
                .map(|s| match s.best_probability {
                    Some(p) if p >= t => s.best_error,
                    _ => s.identity_error,
                })
                .sum::<f64>()
                / samples.len() as f64
        };
        assert!(
            (mean_at(f.below) - fit.mean_fitted).abs() < 1e-9,
            "seed {seed}"
        );
        for k in 1..=100 {
            assert!(
                mean_at(k as f64 / 100.0) >= fit.mean_fitted - 1e-9,
                "seed {seed}: {k}"
            );
        }
        let fell: Vec<&FallbackSample> = samples
            .iter()
            .filter(|s| s.best_probability.is_none_or(|p| p < f.below))
            .collect();
        assert_eq!(f.pairs, fell.len(), "seed {seed}");
        let right = fell.iter().filter(|s| s.identity_error < 10.0).count();
        assert_eq!(
            f.probability,
            (right as f64 + 1.0) / (fell.len() as f64 + 2.0),
            "seed {seed}"
        );
        assert_eq!(
            fit.right_lost,
            fell.iter().filter(|s| s.best_error < 10.0).count(),
            "seed {seed}"
        );
        // Where the best hypothesis is always nearer than the identity, no fallback.
        let never: Vec<FallbackSample> = samples
            .iter()
            .map(|s| FallbackSample {
                identity_error: s.best_error + 1.0,
                ..*s
            })
            .collect();
        assert_eq!(fit_none(&never), None, "seed {seed}");
        // Refusals: nothing to fit, a probability out of range, an error that is not finite.
        assert!(super::fit(&[]).is_err());
        let mut bad = samples.clone();
        bad[3].best_probability = Some(1.5);
        assert!(super::fit(&bad).is_err());
        let mut bad = samples.clone();
        bad[7].best_error = f64::NAN;
        assert!(super::fit(&bad).is_err());
    }

    fn fit_none(samples: &[FallbackSample]) -> Option<Fallback> {
        fit(samples).unwrap().fallback
    }

    /// The samples come from each line's first top hypothesis and its ground truth, not from
    /// the estimate (which an earlier fallback made the identity); lines of other methods and
    /// failed pairs are skipped; a line without a top is an error that names the file.
    #[test]
    fn samples_are_read_from_the_top_hypothesis() {
        let dir = std::env::temp_dir().join(format!("relpose-fallback-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let turn = Pose::from_axis_angle(
            nalgebra::Vector3::y(),
            30f64.to_radians(),
            nalgebra::Vector3::zeros(),
        );
        let truth = serde_json::to_string(&turn.to_matrix4()).unwrap();
        let path = dir.join("results.jsonl");
        let line = |extra: &str| {
            format!(
                "{{\"pose\": {truth}, \"estimate\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], \"rot_err\": 30.0{extra}}}\n"
            )
        };
        let text = [
            line(", \"fallback\": true, \"top\": [{\"rot_err\": 2.0, \"probability\": 0.1}, {\"rot_err\": 50.0, \"probability\": 0.05}]"),
            line(", \"top\": [{\"rot_err\": 4.0}]"),
            line(", \"method\": \"o3d-ransac\""),
            "{\"error\": \"unreadable\"}\n".to_string(),
        ]
        .concat();
        std::fs::write(&path, text).unwrap();
        let got = read_samples(&path).unwrap();
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].best_probability, Some(0.1));
        assert_eq!(got[0].best_error, 2.0);
        assert!((got[0].identity_error - 30.0).abs() < 1e-6);
        assert_eq!((got[1].best_probability, got[1].best_error), (None, 4.0));
        std::fs::write(&path, line("")).unwrap();
        let e = read_samples(&path).unwrap_err().to_string();
        assert!(e.contains("results.jsonl") && e.contains("\"top\""), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The answer falls back exactly below the threshold, and where it has no probability.
    #[test]
    fn a_fallback_applies_below_its_threshold_only() {
        let f = Fallback {
            below: 0.3,
            probability: 0.02,
            pairs: 5,
        };
        assert!(f.applies(None));
        assert!(f.applies(Some(0.29)));
        assert!(!f.applies(Some(0.3)));
        assert!(!f.applies(Some(0.9)));
    }
}
