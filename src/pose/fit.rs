//! The robust fit of DESIGN.md §4.5: IRLS on the 3x3 weighted fit, alternated with spectral
//! steps in the method's mode, and the ablations that leave one part out.

use glam::Vec3;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::spectral::SpectralWeights;
use super::{Candidate, Matcher, Sigmas};
use crate::error::{Error, Result};
use crate::geom::{HornInput, Pose, fit_rigid};
use crate::gpu::Compute;

/// The matching ablations of the paper's appendix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum MatchMode {
    /// One weighted fit of all candidates, weighted by descriptor affinity.
    ClosedForm,
    /// Iteratively reweighted fits from the affinity weights, no spectral step.
    IrlsOnly,
    /// One spectral step, then one fit weighted by it.
    SpectralOnly,
    /// Spectral steps and IRLS alternated (the method).
    Both,
}

/// How the pose is fitted to weighted candidates, and what counts as explained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustFit {
    /// Which parts of the module run (the appendix's ablations).
    pub mode: MatchMode,
    /// Spectral step + IRLS rounds, this many times (mode `both`).
    pub alternations: usize,
    /// IRLS rounds after each spectral step.
    pub irls_rounds: usize,
    /// IRLS weights are a_c / (eps^2 + r(c)).
    pub eps: f64,
    /// Weight of the normal term in the fit.
    pub mu: f64,
    /// A candidate with residual below this counts as an inlier for the confidence.
    pub inlier_residual: f64,
    /// Candidates with a residual above this under one answer seed the next mode
    /// (`super::estimate_modes`).
    pub mode_residual: f64,
}

/// Upper bound on the alternation and IRLS counts from a parameter file.
pub use crate::limits::MAX_ALTERNATIONS;

impl Default for RobustFit {
    fn default() -> Self {
        RobustFit {
            mode: MatchMode::Both,
            alternations: 5,
            irls_rounds: 5,
            eps: 0.1,
            mu: 0.3,
            inlier_residual: 0.02,
            mode_residual: 0.1,
        }
    }
}

impl RobustFit {
    pub(super) fn check(&self) -> std::result::Result<(), String> {
        use super::{check_count, check_positive};
        check_count("fit.alternations", self.alternations, 1, MAX_ALTERNATIONS)?;
        check_count("fit.irls_rounds", self.irls_rounds, 1, MAX_ALTERNATIONS)?;
        for (name, v) in [
            ("fit.eps", self.eps),
            ("fit.mu", self.mu),
            ("fit.inlier_residual", self.inlier_residual),
            ("fit.mode_residual", self.mode_residual),
        ] {
            check_positive(name, v)?;
        }
        Ok(())
    }
}

/// The robust part of the module on given candidates.
#[derive(Clone, Debug)]
pub struct Solved {
    /// The fitted pose from A to B.
    pub pose: Pose,
    /// Each candidate's residual under that pose, metres.
    pub residuals: Vec<f64>,
    /// The final weight of each candidate (robust weights; the prior for closed form).
    pub weights: Vec<f64>,
    /// Weighted share of inlier candidates, in [0, 1].
    pub confidence: f64,
    /// The last spectral step's leading eigenvalue per candidate.
    pub spectral_score: f64,
}

fn to_f64(v: [f32; 3]) -> Vector3<f64> {
    let v = Vec3::from(v);
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// Fits the pose to candidate correspondences with prior weights, in the matcher's mode.
/// A degenerate fit is an [`Error::Degenerate`].
pub fn solve(
    compute: Compute,
    cands: &[Candidate],
    prior: &[f64],
    m: &Matcher,
    g: &Sigmas,
) -> Result<Solved> {
    check_sizes(cands, prior)?;
    let spectral = consistency_for(compute, cands, m, g)?;
    solve_with(cands, prior, m, spectral.as_ref())
}

/// The consistency matrix of `cands` where the matcher's mode has spectral steps.
pub(super) fn consistency_for<'a>(
    compute: Compute<'a>,
    cands: &[Candidate],
    m: &Matcher,
    g: &Sigmas,
) -> Result<Option<SpectralWeights<'a>>> {
    Ok(match m.fit.mode {
        MatchMode::SpectralOnly | MatchMode::Both => Some(SpectralWeights::new(
            compute,
            cands,
            g,
            m.consistency.min_separation,
        )?),
        MatchMode::ClosedForm | MatchMode::IrlsOnly => None,
    })
}

fn check_sizes(cands: &[Candidate], prior: &[f64]) -> Result<()> {
    if cands.len() != prior.len() {
        return Err(Error::BadInput(format!(
            "{} candidates, {} prior weights",
            cands.len(),
            prior.len()
        )));
    }
    if cands.len() < 3 {
        return Err(Error::Degenerate(format!(
            "{} candidates; a rigid fit needs 3",
            cands.len()
        )));
    }
    Ok(())
}

/// [`solve`] with the consistency matrix of `cands` given (`None` in the modes without a
/// spectral step).
pub(super) fn solve_with(
    cands: &[Candidate],
    prior: &[f64],
    m: &Matcher,
    spectral: Option<&SpectralWeights>,
) -> Result<Solved> {
    check_sizes(cands, prior)?;
    let f = &m.fit;
    let p1: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(c.p1)).collect();
    let p2: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(c.p2)).collect();
    let n1: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(c.n1)).collect();
    let n2: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(c.n2)).collect();
    let fit = |weights: &[f64]| {
        fit_rigid(&HornInput {
            p1: &p1,
            p2: &p2,
            n1: &n1,
            n2: &n2,
            weights,
            mu: f.mu,
        })
    };
    let residuals = |pose: &Pose| -> Vec<f64> {
        (0..p1.len())
            .map(|i| {
                (pose.apply_point(&p1[i]) - p2[i]).norm_squared()
                    + (pose.apply_normal(&n1[i]) - n2[i]).norm_squared()
            })
            .collect()
    };
    let irls = |base: &[f64], r0: &[f64]| -> Result<(Pose, Vec<f64>)> {
        let mut r = r0.to_vec();
        let mut pose = Pose::identity();
        for _ in 0..f.irls_rounds.max(1) {
            let weights: Vec<f64> = base
                .iter()
                .zip(&r)
                .map(|(a, r)| a / (f.eps * f.eps + r))
                .collect();
            pose = fit(&weights)?;
            r = residuals(&pose);
        }
        Ok((pose, r))
    };
    let n = cands.len();
    let spectral = |r: &[f64]| match spectral {
        Some(s) => s.weights(r, &m.spectral, prior),
        None => Err(Error::BadInput(format!(
            "mode {:?} needs the consistency matrix",
            f.mode
        ))),
    };
    let (pose, residuals, weights, spectral_score) = match f.mode {
        MatchMode::ClosedForm => {
            let pose = fit(prior)?;
            (pose, residuals(&pose), prior.to_vec(), 0.0)
        }
        MatchMode::IrlsOnly => {
            let (pose, r) = irls(prior, &vec![0.0; n])?;
            (pose, r, prior.to_vec(), 0.0)
        }
        MatchMode::SpectralOnly => {
            let (a_c, score) = spectral(&vec![0.0; n])?;
            let pose = fit(&a_c)?;
            (pose, residuals(&pose), a_c, score)
        }
        MatchMode::Both => {
            let mut r = vec![0.0; n];
            let (mut pose, mut a_c, mut score) = (Pose::identity(), prior.to_vec(), 0.0);
            for _ in 0..f.alternations.max(1) {
                (a_c, score) = spectral(&r)?;
                (pose, r) = irls(&a_c, &r)?;
            }
            (pose, r, a_c, score)
        }
    };
    let total: f64 = weights.iter().sum();
    let inliers: f64 = weights
        .iter()
        .zip(&residuals)
        .filter(|(_, r)| **r < f.inlier_residual)
        .map(|(w, _)| w)
        .sum();
    Ok(Solved {
        pose,
        // abs: a sum of weights that are all -0.0 would print as -0.000.
        confidence: if total > 0.0 {
            (inliers / total).abs()
        } else {
            0.0
        },
        residuals,
        weights,
        spectral_score,
    })
}
