//! The relative pose module (DESIGN.md §4, steps 1-6): keypoints, descriptor matching,
//! candidate correspondences, the consistency matrix, spectral matching and IRLS, alternated.
//! Kernels run on the GPU ([`Compute::Gpu`]) or as their CPU twins ([`Compute::Cpu`]); the
//! host solves the 3x3 fits.

pub mod consistency;
pub mod keypoints;
pub mod matching;
pub mod spectral;
pub mod tune;

use glam::Vec3;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use consistency::{Candidate, Sigmas};
pub use spectral::PowerIteration;

use crate::error::{Error, Result};
use crate::geom::cube::pixel_point;
use crate::geom::{HornInput, Pose, fit_rigid};
use crate::gpu::GpuBuffer;
use crate::rng::Rng;
use crate::scan::Compute;

/// What the matcher sees of one scan: an `s x 4s` cube map (completed or not) with a
/// descriptor per pixel. Pixels with depth 0 are never matched.
#[derive(Clone, Debug)]
pub struct FeatureMap {
    pub size: u32,
    /// RGB in [0, 1]; keypoints are detected on the observed face's colour.
    pub color: Vec<[f32; 3]>,
    pub depth: Vec<f32>,
    pub normal: Vec<[f32; 3]>,
    /// `pixels x dim` values.
    pub descriptor: Vec<f32>,
    pub dim: usize,
    /// 1 where the scan observed the pixel (as opposed to completed it).
    pub observed: Vec<u8>,
}

impl FeatureMap {
    pub fn pixels(&self) -> usize {
        (4 * self.size * self.size) as usize
    }

    fn validate(&self, which: &str) -> Result<()> {
        let n = self.pixels();
        let bad = |what: String| Err(Error::BadInput(format!("feature map {which}: {what}")));
        if self.dim == 0
            || self.color.len() != n
            || self.depth.len() != n
            || self.normal.len() != n
            || self.observed.len() != n
            || self.descriptor.len() != n * self.dim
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
        Ok(())
    }

    fn point(&self, i: usize) -> Vec3 {
        let w = 4 * self.size as usize;
        pixel_point((i % w) as u32, (i / w) as u32, self.depth[i], self.size)
    }

    fn descriptor_of(&self, i: usize) -> &[f32] {
        &self.descriptor[i * self.dim..(i + 1) * self.dim]
    }
}

/// The matching ablations of the paper's appendix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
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

/// All the module's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Matcher {
    /// The g's, one set per recurrent step.
    pub steps: Vec<Sigmas>,
    pub delta: f32,
    pub alternations: usize,
    pub irls_rounds: usize,
    /// IRLS weights are a_c / (eps^2 + r(c)).
    pub eps: f64,
    /// Weight of the normal term in the fit.
    pub mu: f64,
    /// Candidates at or below this affinity are dropped.
    pub min_affinity: f32,
    /// At most this many candidates per point (the best by affinity).
    pub top_per_point: usize,
    pub contrast_threshold: f32,
    pub max_keypoints: usize,
    /// Random pixels outside the observed face added as keypoints.
    pub random_keypoints: usize,
    /// Non-max suppression box half-size between the two peaks, as a fraction of s (15/160).
    pub suppression: f32,
    /// Weight of candidates with a point outside the observed regions.
    pub unobserved_weight: f64,
    /// Pairs of candidates whose points are closer than this (metres) do not constrain each other.
    pub min_separation: f32,
    /// A candidate with residual below this counts as an inlier for the confidence.
    pub inlier_residual: f64,
    /// Candidates with a residual above this under one answer seed the next mode
    /// ([`estimate_modes`]).
    #[serde(default = "default_mode_residual")]
    pub mode_residual: f64,
    pub power: PowerIteration,
    pub mode: MatchMode,
    pub seed: u64,
}

impl Default for Matcher {
    /// The reference's values for SUNCG (DESIGN.md §4.6; its sigma_feat was in units of the
    /// descriptor / 100 and divided by 5, hence 0.17 here) and the method's constants.
    #[allow(clippy::approx_constant)] // 0.318 is the reference's fitted value, not 1/pi
    fn default() -> Self {
        let step = |a1: f32, a2: f32, d: f32, f: f32| Sigmas {
            feat: f * 20.0,
            dist: d,
            normal: a1,
            direction: a2,
        };
        Matcher {
            steps: vec![
                step(1.297, 0.318, 0.0355, 0.00872),
                step(0.266, 0.273, 0.0402, 0.00908),
                step(0.241, 0.219, 0.0416, 0.00957),
            ],
            delta: 50.0,
            alternations: 5,
            irls_rounds: 5,
            eps: 0.1,
            mu: 0.3,
            min_affinity: 1e-2,
            top_per_point: 5,
            contrast_threshold: 0.02,
            max_keypoints: 200,
            random_keypoints: 100,
            suppression: 15.0 / 160.0,
            unobserved_weight: 0.5,
            min_separation: 0.12,
            inlier_residual: 0.02,
            mode_residual: default_mode_residual(),
            power: PowerIteration::default(),
            mode: MatchMode::Both,
            seed: 0,
        }
    }
}

fn default_mode_residual() -> f64 {
    0.1
}

/// Upper bounds on the matcher's counts: a parameter file cannot make one alignment run for
/// hours or allocate without bound.
pub const MAX_ALTERNATIONS: usize = 100;
pub const MAX_KEYPOINTS: usize = 20_000;
pub const MAX_POWER_ITERATIONS: usize = 100_000;

impl Matcher {
    /// Checks values read from a file: every count positive and bounded, every scale finite
    /// and positive, at least one step of g's.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::BadInput(format!("matcher parameters: {what}")));
        if self.steps.is_empty() {
            return bad("`steps` is empty; give at least one set of g's".into());
        }
        for (k, g) in self.steps.iter().enumerate() {
            for (name, v) in [
                ("feat", g.feat),
                ("dist", g.dist),
                ("normal", g.normal),
                ("direction", g.direction),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return bad(format!(
                        "steps[{k}].{name} is {v}; it must be finite and > 0"
                    ));
                }
            }
        }
        let counts = [
            ("alternations", self.alternations, MAX_ALTERNATIONS),
            ("irls_rounds", self.irls_rounds, MAX_ALTERNATIONS),
            ("top_per_point", self.top_per_point, 1000),
            ("max_keypoints", self.max_keypoints, MAX_KEYPOINTS),
            ("random_keypoints", self.random_keypoints, MAX_KEYPOINTS),
            (
                "power.max_iterations",
                self.power.max_iterations,
                MAX_POWER_ITERATIONS,
            ),
            (
                "power.check_every",
                self.power.check_every,
                MAX_POWER_ITERATIONS,
            ),
        ];
        for (name, v, max) in counts {
            let min = usize::from(name != "random_keypoints");
            if v < min || v > max {
                return bad(format!("`{name}` is {v}; expected {min} to {max}"));
            }
        }
        let scales = [
            ("delta", self.delta as f64),
            ("eps", self.eps),
            ("mu", self.mu),
            ("min_affinity", self.min_affinity as f64),
            ("contrast_threshold", self.contrast_threshold as f64),
            ("suppression", self.suppression as f64),
            ("unobserved_weight", self.unobserved_weight),
            ("min_separation", self.min_separation as f64),
            ("inlier_residual", self.inlier_residual),
            ("mode_residual", self.mode_residual),
            ("power.tolerance", self.power.tolerance as f64),
        ];
        for (name, v) in scales {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("`{name}` is {v}; it must be finite and >= 0"));
            }
        }
        Ok(())
    }
}

/// One candidate correspondence with its final weight, for debugging and display.
#[derive(Clone, Debug, Serialize)]
pub struct Correspondence {
    /// Pixel indices in A's and B's panoramas.
    pub pixel_a: usize,
    pub pixel_b: usize,
    pub affinity: f32,
    pub weight: f64,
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
    pub correspondences: Vec<Correspondence>,
    /// Why the module returned the identity with confidence 0, when it did.
    pub failure: Option<MatchFailure>,
}

/// Why the module gave up on a pair (it then answers the identity with confidence 0).
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
#[serde(rename_all = "kebab-case")]
pub enum MatchFailure {
    #[error("too few keypoints ({a} in A, {b} in B)")]
    TooFewKeypoints { a: usize, b: usize },
    #[error("{0} candidate correspondences survive the affinity pruning")]
    TooFewCandidates(usize),
    #[error("the fit is degenerate: {0}")]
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

/// Keypoints of a map: DoG extrema on the observed face with depth, then random pixels with
/// depth outside the observed face. Returns pixel indices.
fn keypoints(compute: Compute, map: &FeatureMap, m: &Matcher, rng: &mut Rng) -> Result<Vec<usize>> {
    let s = map.size as usize;
    let w = 4 * s;
    let grey: Vec<f32> = (0..s * s)
        .map(|i| {
            let c = map.color[(i / s) * w + s + i % s];
            (c[0] + c[1] + c[2]) / 3.0
        })
        .collect();
    let mut out: Vec<usize> =
        keypoints::dog_keypoints(compute, &grey, s, s, m.contrast_threshold, m.max_keypoints)?
            .into_iter()
            .map(|(x, y)| y * w + s + x)
            .filter(|&i| map.depth[i] > 0.0)
            .collect();
    let outside: Vec<usize> = (0..map.pixels())
        .filter(|&i| map.depth[i] > 0.0 && (i % w) / s != 1)
        .collect();
    if !outside.is_empty() {
        for _ in 0..m.random_keypoints {
            out.push(outside[rng.below(outside.len())]);
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// Top-2 matches of `from`'s keypoints into `into`, as (pixel in from, pixel in into, |df|^2).
fn match_into(
    compute: Compute,
    from: &FeatureMap,
    keys: &[usize],
    into: &FeatureMap,
    m: &Matcher,
) -> Result<Vec<(usize, usize, f32)>> {
    let queries: Vec<f32> = keys
        .iter()
        .flat_map(|&k| from.descriptor_of(k).iter().copied())
        .collect();
    let weights: Vec<f32> = into.depth.iter().map(|d| (*d > 0.0) as u8 as f32).collect();
    let map = matching::DescriptorMap {
        descriptors: &into.descriptor,
        weights: &weights,
        dim: into.dim,
        width: 4 * into.size as usize,
    };
    let suppression = (m.suppression * into.size as f32).round().max(1.0);
    let peaks = matching::top_two(compute, &queries, &map, suppression)?;
    Ok(keys
        .iter()
        .zip(peaks)
        .flat_map(|(&k, p)| p.into_iter().map(move |(i, d)| (k, i as usize, d)))
        .collect())
}

fn to_f64(v: Vec3) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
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
pub fn estimate_modes(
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
    let g = *m
        .steps
        .get(step.min(m.steps.len().saturating_sub(1)))
        .ok_or_else(|| Error::BadInput("matcher has no step parameters".into()))?;
    let mut rng = Rng::new(m.seed);
    let (ka, kb) = (
        keypoints(compute, a, m, &mut rng)?,
        keypoints(compute, b, m, &mut rng)?,
    );
    if ka.len() < 3 || kb.len() < 3 {
        return Ok(vec![PoseEstimate::failed(MatchFailure::TooFewKeypoints {
            a: ka.len(),
            b: kb.len(),
        })]);
    }
    // Candidates from both directions, keyed by (pixel in A, pixel in B).
    let mut raw: Vec<(usize, usize, f32)> = match_into(compute, a, &ka, b, m)?;
    raw.extend(
        match_into(compute, b, &kb, a, m)?
            .into_iter()
            .map(|(pb, pa, d)| (pa, pb, d)),
    );
    raw.sort_by_key(|x| (x.0, x.1));
    raw.dedup_by(|x, y| x.0 == y.0 && x.1 == y.1);
    let affinity = |d: f32| (-d / (2.0 * g.feat * g.feat)).exp();
    raw.retain(|c| affinity(c.2) > m.min_affinity);
    // At most `top_per_point` candidates per point of A and per point of B.
    raw.sort_by(|x, y| x.2.total_cmp(&y.2).then((x.0, x.1).cmp(&(y.0, y.1))));
    let mut per_a = std::collections::HashMap::new();
    let mut per_b = std::collections::HashMap::new();
    raw.retain(|c| {
        let (na, nb) = (
            per_a.entry(c.0).or_insert(0usize),
            per_b.entry(c.1).or_insert(0usize),
        );
        let keep = *na < m.top_per_point && *nb < m.top_per_point;
        if keep {
            *na += 1;
            *nb += 1;
        }
        keep
    });
    if raw.len() < 3 {
        return Ok(vec![PoseEstimate::failed(MatchFailure::TooFewCandidates(
            raw.len(),
        ))]);
    }
    let cands: Vec<Candidate> = raw
        .iter()
        .map(|&(pa, pb, d)| Candidate {
            p1: a.point(pa).to_array(),
            source: pa as u32,
            n1: a.normal[pa],
            target_pixel: pb as u32,
            p2: b.point(pb).to_array(),
            feat: d,
            n2: b.normal[pb],
            _pad: 0.0,
        })
        .collect();
    let prior: Vec<f64> = raw
        .iter()
        .map(|&(pa, pb, d)| {
            affinity(d) as f64
                * if a.observed[pa] == 1 && b.observed[pb] == 1 {
                    1.0
                } else {
                    m.unobserved_weight
                }
        })
        .collect();
    let mut out = Vec::new();
    // Indices into `raw` still unexplained by the answers so far.
    let mut left: Vec<usize> = (0..raw.len()).collect();
    while out.len() < modes.max(1) {
        let cands_left: Vec<Candidate> = left.iter().map(|&k| cands[k]).collect();
        let prior_left: Vec<f64> = left.iter().map(|&k| prior[k]).collect();
        let solved = match solve(compute, &cands_left, &prior_left, m, &g) {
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
                    let (pa, pb, d) = raw[k];
                    Correspondence {
                        pixel_a: pa,
                        pixel_b: pb,
                        affinity: affinity(d),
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
            .filter(|(_, r)| **r > m.mode_residual)
            .map(|(&k, _)| k)
            .collect();
        if left.len() < 3 {
            break;
        }
    }
    Ok(out)
}

/// The robust part of the module on given candidates.
#[derive(Clone, Debug)]
pub struct Solved {
    pub pose: Pose,
    pub residuals: Vec<f64>,
    /// The final weight of each candidate (robust weights; the prior for closed form).
    pub weights: Vec<f64>,
    pub confidence: f64,
    pub spectral_score: f64,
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
    let p1: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(Vec3::from(c.p1))).collect();
    let p2: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(Vec3::from(c.p2))).collect();
    let n1: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(Vec3::from(c.n1))).collect();
    let n2: Vec<Vector3<f64>> = cands.iter().map(|c| to_f64(Vec3::from(c.n2))).collect();
    let fit = |weights: &[f64]| {
        fit_rigid(&HornInput {
            p1: &p1,
            p2: &p2,
            n1: &n1,
            n2: &n2,
            weights,
            mu: m.mu,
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
        for _ in 0..m.irls_rounds.max(1) {
            let weights: Vec<f64> = base
                .iter()
                .zip(&r)
                .map(|(a, r)| a / (m.eps * m.eps + r))
                .collect();
            pose = fit(&weights)?;
            r = residuals(&pose);
        }
        Ok((pose, r))
    };
    let n = cands.len();
    let spectral = match m.mode {
        MatchMode::SpectralOnly | MatchMode::Both => {
            Some(Spectral::new(compute, cands, g, m.min_separation)?)
        }
        MatchMode::ClosedForm | MatchMode::IrlsOnly => None,
    };
    let spectral = |r: &[f64]| {
        spectral
            .as_ref()
            .expect("built for spectral modes")
            .weights(r, m, prior)
    };
    let run = || -> Result<(Pose, Vec<f64>, Vec<f64>, f64)> {
        Ok(match m.mode {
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
                for _ in 0..m.alternations.max(1) {
                    (a_c, score) = spectral(&r)?;
                    (pose, r) = irls(&a_c, &r)?;
                }
                (pose, r, a_c, score)
            }
        })
    };
    let (pose, residuals, weights, spectral_score) = run()?;
    let total: f64 = weights.iter().sum();
    let inliers: f64 = weights
        .iter()
        .zip(&residuals)
        .filter(|(_, r)| **r < m.inlier_residual)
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

/// The consistency matrix of one problem, on the GPU or the CPU, and the spectral weights
/// a_c = prior_c x_c (W x)_c of DESIGN.md §4.4.
enum Spectral<'a> {
    Cpu {
        w: Vec<f32>,
    },
    Gpu {
        gpu: &'a crate::gpu::Gpu,
        w: GpuBuffer<f32>,
        n: usize,
    },
}

impl<'a> Spectral<'a> {
    fn new(compute: Compute<'a>, cands: &[Candidate], g: &Sigmas, min_sep: f32) -> Result<Self> {
        Ok(match compute {
            Compute::Cpu => Spectral::Cpu {
                w: consistency::consistency_cpu(cands, g, min_sep),
            },
            Compute::Gpu(gpu) => {
                let c = GpuBuffer::from_slice(gpu, cands)?;
                let w = GpuBuffer::<f32>::zeros(gpu, cands.len() * cands.len())?;
                consistency::consistency_gpu_into(gpu, &c, g, min_sep, &w)?;
                Spectral::Gpu {
                    gpu,
                    w,
                    n: cands.len(),
                }
            }
        })
    }

    fn weights(&self, r: &[f64], m: &Matcher, prior: &[f64]) -> Result<(Vec<f64>, f64)> {
        let r32: Vec<f32> = r.iter().map(|v| *v as f32).collect();
        let (eigen, wx) = match self {
            Spectral::Cpu { w } => {
                let e = spectral::power_iteration_cpu(w, &r32, m.delta, &m.power);
                let wx = spectral::matvec_cpu(w, &r32, &e.vector, None);
                (e, wx)
            }
            Spectral::Gpu { gpu, w, n } => {
                let s = spectral::SpectralGpu::new(gpu, w, *n)?;
                let e = s.power_iteration(&r32, m.delta, &m.power)?;
                let wx = s.matvec(&r32, &e.vector, None)?;
                (e, wx)
            }
        };
        let a: Vec<f64> = eigen
            .vector
            .iter()
            .zip(&wx)
            .zip(prior)
            .map(|((x, y), p)| (x.max(0.0) as f64) * (y.max(0.0) as f64) * p)
            .collect();
        Ok((a, eigen.value as f64 / r.len() as f64))
    }
}
