//! The completion network on a dataset's views (DESIGN.md §6): unobserved depth L1, normal
//! angle and semantic accuracy, overall and by angular distance from the observed face, beside
//! the copy-nearest-column baseline. `eval completion` and training's validation use it.

use std::path::Path;

use crate::error::Result;
use crate::geom::cube::pixel_ray;
use crate::net::complete::{Completer, NetInput, Planes};
use crate::scan::Scan;
use crate::synth::View;
use crate::synth::dataset::{Split, read_view, rooms_in_split};
use crate::synth::observe::Observation;

/// The nearest-column baseline: each pixel the scan did not observe copies the observed pixel
/// of its row nearest in (circular) column distance, from the nearest row with an observed
/// pixel when its own has none. Depth and normal are the scan's (as observed, noise and all),
/// the class the ground truth's there. On the whole observed face this copies the face's edge
/// columns.
pub fn nearest_column(scan: &Scan, truth_semantic: &[u8]) -> (Vec<f32>, Vec<[f32; 3]>, Vec<u8>) {
    let w = 4 * scan.size as usize;
    let h = scan.size as usize;
    let rows: Vec<Vec<usize>> = (0..h)
        .map(|r| (0..w).filter(|&c| scan.mask[r * w + c] == 1).collect())
        .collect();
    let with_obs: Vec<usize> = (0..h).filter(|&r| !rows[r].is_empty()).collect();
    let n = scan.depth.len();
    let from = |i: usize| -> usize {
        if scan.mask[i] == 1 || with_obs.is_empty() {
            return i;
        }
        let (row, col) = (i / w, i % w);
        let r = *with_obs
            .iter()
            .min_by_key(|&&r| (r as i64 - row as i64).abs())
            .expect("not empty");
        let dist = |c: usize| {
            let d = (c as i64 - col as i64).rem_euclid(w as i64) as usize;
            d.min(w - d)
        };
        r * w
            + *rows[r]
                .iter()
                .min_by_key(|&&c| dist(c))
                .expect("row has one")
    };
    let source: Vec<usize> = (0..n).map(from).collect();
    (
        source.iter().map(|&k| scan.depth[k]).collect(),
        source.iter().map(|&k| scan.normal[k]).collect(),
        source.iter().map(|&k| truth_semantic[k]).collect(),
    )
}

/// Sums of the completion errors over unobserved pixels, overall and per 15° of angular
/// distance from the observed face (9 bins, 0-135°).
#[derive(Clone, Debug, serde::Serialize)]
pub struct CompletionErrors {
    /// Views added.
    pub views: usize,
    /// Unobserved pixels with ground-truth depth.
    pub pixels: usize,
    /// Sum of their absolute depth errors, metres.
    pub depth_abs: f64,
    /// Sum of their normal angle errors, degrees.
    pub normal_deg: f64,
    /// Unobserved pixels with a class whose predicted class is right.
    pub semantic_right: usize,
    /// Unobserved pixels with a class.
    pub semantic_pixels: usize,
    /// Per [`ANGLE_BINS`] bin of angular distance: (pixels, depth error sum, normal error sum).
    pub per_angle: Vec<(usize, f64, f64)>,
}

/// Bins of 15° of angular distance from the observed face (0-135°).
pub const ANGLE_BINS: usize = 9;

impl Default for CompletionErrors {
    fn default() -> Self {
        Self::new()
    }
}

impl CompletionErrors {
    /// No pixels yet, with the angle bins laid out.
    pub fn new() -> Self {
        CompletionErrors {
            views: 0,
            pixels: 0,
            depth_abs: 0.0,
            normal_deg: 0.0,
            semantic_right: 0,
            semantic_pixels: 0,
            per_angle: vec![(0, 0.0, 0.0); ANGLE_BINS],
        }
    }

    /// Adds one view: predicted (depth, normal, semantic) against the ground truth, over the
    /// pixels that have ground-truth depth and that the scan did not observe (`observed` 1).
    pub fn add(
        &mut self,
        truth: &View,
        observed: &[u8],
        depth: &[f32],
        normal: &[[f32; 3]],
        semantic: &[u8],
    ) {
        let s = truth.size;
        self.views += 1;
        for i in 0..truth.depth.len() {
            let (col, row) = (i as u32 % (4 * s), i as u32 / (4 * s));
            if observed[i] == 1 || truth.depth[i] <= 0.0 {
                continue;
            }
            let ray = pixel_ray(col, row, s);
            let distance = (ray.x.atan2(ray.z).abs().to_degrees() - 45.0).max(0.0);
            let bin = ((distance / 15.0) as usize).min(ANGLE_BINS - 1);
            let d = (depth[i] - truth.depth[i]).abs() as f64;
            // Stored normals are f16, not exactly unit: compare directions.
            let (a, b) = (
                glam::Vec3::from(normal[i]).normalize_or_zero(),
                glam::Vec3::from(truth.normal[i]).normalize_or_zero(),
            );
            let angle = if a == glam::Vec3::ZERO {
                90.0
            } else {
                a.dot(b).clamp(-1.0, 1.0).acos().to_degrees() as f64
            };
            self.pixels += 1;
            self.depth_abs += d;
            self.normal_deg += angle;
            self.per_angle[bin].0 += 1;
            self.per_angle[bin].1 += d;
            self.per_angle[bin].2 += angle;
            if truth.semantic[i] != 255 {
                self.semantic_pixels += 1;
                self.semantic_right += (semantic[i] == truth.semantic[i]) as usize;
            }
        }
    }

    /// Mean absolute depth error over unobserved pixels, metres.
    pub fn depth_l1(&self) -> f64 {
        self.depth_abs / self.pixels.max(1) as f64
    }

    /// Mean normal angle error over unobserved pixels, degrees.
    pub fn normal_mean_deg(&self) -> f64 {
        self.normal_deg / self.pixels.max(1) as f64
    }

    /// Share of unobserved pixels with a class whose class is predicted right, percent.
    pub fn semantic_accuracy(&self) -> f64 {
        100.0 * self.semantic_right as f64 / self.semantic_pixels.max(1) as f64
    }
}

/// Up to `count` views of a split for evaluation: view k of every room, then view k + 1, ...
/// so that they spread over all its rooms.
pub fn evaluation_views(data: &Path, split: Split, count: usize) -> Result<Vec<View>> {
    let rooms = rooms_in_split(data, split)?;
    let mut views = Vec::new();
    for k in 0.. {
        let before = views.len();
        for (dir, m) in rooms.iter().filter(|(_, m)| k < m.views.len()) {
            if views.len() >= count {
                return Ok(views);
            }
            views.push(read_view(dir, m, k)?);
        }
        if views.len() == before {
            break;
        }
    }
    Ok(views)
}

/// Completion errors of the model and of the baseline over views of a dataset, each view
/// observed under `observation` (view k's sensor drawn from seed k, so every model and run sees
/// the same scans).
pub fn evaluate(
    net: &Completer,
    views: &[View],
    observation: Observation,
    mut progress: impl FnMut(usize),
) -> Result<(CompletionErrors, CompletionErrors)> {
    let (mut model, mut baseline) = (CompletionErrors::new(), CompletionErrors::new());
    for (k, v) in views.iter().enumerate() {
        let mut rng = crate::rng::Rng::new(EVALUATION_SEED ^ k as u64);
        // A sensor that sees nothing of the view (all beyond its range, say) skips it.
        let Ok(o) = observation.observe(v, &mut rng, format!("view {k}").into()) else {
            progress(k + 1);
            continue;
        };
        let c = net.complete(&NetInput::alone(Planes::of_scan(&o)))?;
        model.add(v, &o.mask, &c.depth, &c.normal, &c.semantic);
        let (bd, bn, bs) = nearest_column(&o, &v.semantic);
        baseline.add(v, &o.mask, &bd, &bn, &bs);
        progress(k + 1);
    }
    Ok((model, baseline))
}

/// Seeds the sensors drawn for evaluation views.
pub(crate) const EVALUATION_SEED: u64 = 0x0B5E_4E00;
