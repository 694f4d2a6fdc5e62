//! The relative pose module (DESIGN.md §4, steps 1-6): keypoints, descriptor matching,
//! candidate correspondences, the consistency matrix, spectral matching and IRLS, alternated.
//! Kernels run on the GPU ([`Compute::Gpu`]) or as their CPU twins ([`Compute::Cpu`]); the
//! host solves the 3x3 fits.

pub mod consistency;
pub mod fit;
pub mod geometric;
pub mod keypoints;
pub mod matching;
pub mod spectral;
pub mod tune;

use serde::{Deserialize, Serialize};

pub use consistency::{Candidate, ConsistencyTerms, Sigmas};
pub use fit::{MatchMode, RobustFit, Solved, solve};
pub use keypoints::KeypointParams;
pub use matching::{CandidateFilter, Candidates};
pub use spectral::{PowerIteration, SpectralStep};

use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::geom::cube::CubeMap;
use crate::gpu::Compute;
use crate::rng::Rng;

/// What the matcher sees of one scan: an `s x 4s` cube map (completed or not) with a
/// descriptor per pixel. Pixels with depth 0 are never matched.
#[derive(Clone, Debug)]
pub struct FeatureMap {
    /// Face size s.
    pub size: u32,
    /// RGB in [0, 1]; keypoints are detected on the observed face's colour.
    pub color: Vec<[f32; 3]>,
    /// Depth per pixel, metres (0 = none).
    pub depth: Vec<f32>,
    /// Unit normal per pixel, camera frame.
    pub normal: Vec<[f32; 3]>,
    /// `pixels x dim` values.
    pub descriptor: Vec<f32>,
    /// Channels per pixel of `descriptor`.
    pub dim: usize,
    /// 1 where the scan observed the pixel (as opposed to completed it).
    pub observed: Vec<u8>,
    /// The completion's own estimate of its depth error (metres) per pixel, where its network
    /// has a confidence head; the matcher weights completed candidates by it
    /// ([`CandidateFilter::error_scale_m`]).
    pub depth_error: Option<Vec<f32>>,
    /// Keypoints found on the sensor image ([`crate::Scan::keypoints`]); when there are any
    /// they replace the DoG of the observed face.
    pub sensor_keypoints: Vec<u32>,
}

impl FeatureMap {
    fn validate(&self, which: &str) -> Result<()> {
        let n = self.pixels();
        let bad = |what: String| Err(Error::BadInput(format!("feature map {which}: {what}")));
        if self.dim == 0
            || self.color.len() != n
            || self.depth.len() != n
            || self.normal.len() != n
            || self.observed.len() != n
            || self.descriptor.len() != n * self.dim
            || self.depth_error.as_ref().is_some_and(|e| e.len() != n)
        {
            return bad(format!(
                "arrays do not match face size {} and descriptor dim {}",
                self.size, self.dim
            ));
        }
        if let Some(i) = self.descriptor.iter().position(|v| !v.is_finite()) {
            return bad(format!(
                "descriptor of pixel {} is not finite",
                i / self.dim
            ));
        }
        if self.depth.iter().any(|d| !d.is_finite() || *d < 0.0) {
            return bad("depth must be finite and >= 0".into());
        }
        if let Some(e) = &self.depth_error
            && e.iter().any(|v| !v.is_finite() || *v < 0.0)
        {
            return bad("depth error must be finite and >= 0".into());
        }
        Ok(())
    }

    pub(crate) fn descriptor_of(&self, i: usize) -> &[f32] {
        &self.descriptor[i * self.dim..(i + 1) * self.dim]
    }
}

/// All the module's parameters, one part per stage (Open3D's registration types are the
/// model): which pixels become keypoints, which matches become candidates, the consistency
/// matrix's g's, the spectral step, the robust fit. Validated whenever it is read or run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Matcher {
    /// Which pixels become keypoints.
    pub keypoints: KeypointParams,
    /// Which descriptor matches become candidates.
    pub candidates: CandidateFilter,
    /// The pairwise consistency's g's per step.
    pub consistency: ConsistencyTerms,
    /// The spectral step.
    pub spectral: SpectralStep,
    /// The robust fit.
    pub fit: RobustFit,
    /// Seeds the random keypoints.
    pub seed: u64,
}

/// `Err` naming `name` unless `min <= v <= max`.
pub(crate) fn check_count(
    name: &str,
    v: usize,
    min: usize,
    max: usize,
) -> std::result::Result<(), String> {
    if v < min || v > max {
        return Err(format!("`{name}` is {v}; expected {min} to {max}"));
    }
    Ok(())
}

/// `Err` naming `name` unless `v` is finite and >= 0.
pub(crate) fn check_scale(name: &str, v: f64) -> std::result::Result<(), String> {
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("`{name}` is {v}; it must be finite and >= 0"));
    }
    Ok(())
}

/// `Err` naming `name` unless `v` is finite and > 0 (a scale something is divided by).
pub(crate) fn check_positive(name: &str, v: f64) -> std::result::Result<(), String> {
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("`{name}` is {v}; it must be finite and > 0"));
    }
    Ok(())
}

/// `Err` naming `name` unless `v` is in [0, 1] (a weight or a share).
pub(crate) fn check_unit(name: &str, v: f64) -> std::result::Result<(), String> {
    if !(0.0..=1.0).contains(&v) {
        return Err(format!("`{name}` is {v}; it must be in [0, 1]"));
    }
    Ok(())
}

impl Matcher {
    /// Checks values read from a file: every count positive and bounded, every scale finite
    /// and non-negative, at least one step of g's. The message names the offending key.
    pub fn validate(&self) -> Result<()> {
        self.keypoints
            .check()
            .and_then(|_| self.candidates.check())
            .and_then(|_| self.consistency.check())
            .and_then(|_| self.spectral.check())
            .and_then(|_| self.fit.check())
            .and_then(|_| self.check_work())
            .map_err(|what| Error::BadInput(format!("matcher parameters: {what}")))
    }

    /// Each alternation runs the power iteration to its end: their product bounds the time of
    /// one matching (the default is 5 x 300).
    fn check_work(&self) -> std::result::Result<(), String> {
        let work = self.fit.alternations * self.spectral.power.max_iterations;
        if work > crate::limits::MAX_POWER_WORK {
            return Err(format!(
                "`fit.alternations` x `spectral.power.max_iterations` is {work}; at most {} \
                 power iterations per matching",
                crate::limits::MAX_POWER_WORK
            ));
        }
        Ok(())
    }
}

/// One candidate correspondence with its final weight, for debugging and display.
#[derive(Clone, Debug, Serialize)]
pub struct Correspondence {
    /// Pixel indices in A's and B's panoramas.
    pub pixel_a: usize,
    /// B's pixel index.
    pub pixel_b: usize,
    /// Its descriptor affinity.
    pub affinity: f32,
    /// Its final robust weight.
    pub weight: f64,
    /// Its residual under the estimate, metres.
    pub residual: f64,
}

/// The module's answer.
#[derive(Clone, Debug, Serialize)]
pub struct PoseEstimate {
    /// Maps points of A's camera frame into B's.
    pub pose: Pose,
    /// The weighted inlier fraction: the share of the final weights on candidates whose
    /// residual is below `inlier_residual`; 0 when the module gave up.
    pub confidence: f64,
    /// The last spectral step's leading eigenvalue divided by the number of candidates
    /// (0 without a spectral step).
    pub spectral_score: f64,
    /// The candidates with their weights and residuals.
    pub correspondences: Vec<Correspondence>,
    /// Why the module returned the identity with confidence 0, when it did.
    pub failure: Option<MatchFailure>,
}

/// Why the module gave up on a pair (it then answers the identity with confidence 0).
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
#[serde(rename_all = "kebab-case")]
pub enum MatchFailure {
    /// Too few keypoints in A or B to match.
    #[error("too few keypoints ({a} in A, {b} in B)")]
    TooFewKeypoints {
        /// Keypoints found in A.
        a: usize,
        /// Keypoints found in B.
        b: usize,
    },
    #[error("{0} candidate correspondences survive the affinity pruning")]
    /// Too few candidates survive the affinity pruning.
    TooFewCandidates(usize),
    #[error("the fit is degenerate: {0}")]
    /// The robust fit found no pose.
    DegenerateFit(String),
}

impl PoseEstimate {
    fn failed(why: MatchFailure) -> PoseEstimate {
        PoseEstimate {
            pose: Pose::identity(),
            confidence: 0.0,
            spectral_score: 0.0,
            correspondences: Vec::new(),
            failure: Some(why),
        }
    }
}

/// Estimates the pose mapping A's camera frame into B's at recurrent step `step`.
pub fn estimate(
    compute: Compute,
    a: &FeatureMap,
    b: &FeatureMap,
    m: &Matcher,
    step: usize,
) -> Result<PoseEstimate> {
    let mut modes = estimate_modes(compute, a, b, m, step, 1)?;
    Ok(modes.remove(0))
}

/// Up to `modes` distinct answers (at least one): the first is [`estimate`]'s; each further one
/// solves again on the candidates that the answers before it do not explain (residual above
/// `mode_residual`), which is where a second reading of a symmetric room shows up.
pub(crate) fn estimate_modes(
    compute: Compute,
    a: &FeatureMap,
    b: &FeatureMap,
    m: &Matcher,
    step: usize,
    modes: usize,
) -> Result<Vec<PoseEstimate>> {
    m.validate()?;
    a.validate("A")?;
    b.validate("B")?;
    if a.dim != b.dim || a.size != b.size {
        return Err(Error::BadInput(format!(
            "feature maps differ: size {} vs {}, descriptor dim {} vs {}",
            a.size, b.size, a.dim, b.dim
        )));
    }
    let g = m
        .consistency
        .at(step)
        .ok_or_else(|| Error::BadInput("matcher has no step parameters".into()))?;
    let mut rng = Rng::new(m.seed);
    let (ka, kb) = (
        m.keypoints.detect(compute, a, &mut rng)?,
        m.keypoints.detect(compute, b, &mut rng)?,
    );
    if ka.len() < 3 || kb.len() < 3 {
        return Ok(vec![PoseEstimate::failed(MatchFailure::TooFewKeypoints {
            a: ka.len(),
            b: kb.len(),
        })]);
    }
    let found = m.candidates.candidates(compute, a, &ka, b, &kb, g.feat)?;
    if found.len() < 3 {
        return Ok(vec![PoseEstimate::failed(MatchFailure::TooFewCandidates(
            found.len(),
        ))]);
    }
    let mut out = Vec::new();
    // Indices into `found` still unexplained by the answers so far.
    let mut left: Vec<usize> = (0..found.len()).collect();
    // On the CPU every mode's consistency matrix is part of the first one's.
    let whole = match compute {
        Compute::Cpu => fit::consistency_for(compute, &found.candidates, m, &g)?,
        Compute::Gpu(_) => None,
    };
    while out.len() < modes.max(1) {
        let cands_left: Vec<Candidate> = left.iter().map(|&k| found.candidates[k]).collect();
        let prior_left: Vec<f64> = left.iter().map(|&k| found.prior[k]).collect();
        let solved = match whole.as_ref().and_then(|w| w.restricted(&left)) {
            Some(w) => fit::solve_with(&cands_left, &prior_left, m, Some(&w)),
            None => solve(compute, &cands_left, &prior_left, m, &g),
        };
        let solved = match solved {
            Ok(v) => v,
            Err(Error::Degenerate(why)) if out.is_empty() => {
                return Ok(vec![PoseEstimate::failed(MatchFailure::DegenerateFit(why))]);
            }
            Err(Error::Degenerate(_)) => break,
            Err(e) => return Err(e),
        };
        out.push(PoseEstimate {
            pose: solved.pose,
            confidence: solved.confidence,
            spectral_score: solved.spectral_score,
            correspondences: left
                .iter()
                .zip(solved.weights.iter().zip(&solved.residuals))
                .map(|(&k, (&w, &res))| {
                    let (pa, pb, d) = found.pixels[k];
                    Correspondence {
                        pixel_a: pa,
                        pixel_b: pb,
                        affinity: matching::affinity(d, g.feat),
                        weight: w,
                        residual: res,
                    }
                })
                .collect(),
            failure: None,
        });
        left = left
            .iter()
            .zip(&solved.residuals)
            .filter(|(_, r)| **r > m.fit.mode_residual)
            .map(|(&k, _)| k)
            .collect();
        if left.len() < 3 {
            break;
        }
    }
    Ok(out)
}

impl crate::geom::cube::CubeMap for FeatureMap {
    fn size(&self) -> u32 {
        self.size
    }

    fn depth(&self) -> &[f32] {
        &self.depth
    }
}
