//! Fitting the matcher's g's through the real pipeline (DESIGN.md §4.6): step 0's on step-0
//! completions, then step 1's on the step-1 completions that the fitted step 0 leads to, and
//! so on ([`crate::pose::tune::fit_layers`] on the maps of each step).

use super::Aligner;
use crate::error::Result;
use crate::geom::Pose;
use crate::pose::FeatureMap;
use crate::pose::tune::{TuneTrace, fit_layers};
use crate::scan::Scan;

/// The maps the matcher sees at `step` for every pair, with the aligner's parameters for the
/// steps before.
pub(crate) fn maps_at_step(
    aligner: &mut Aligner,
    pairs: &[(Scan, Scan, Pose)],
    step: usize,
) -> Result<Vec<(FeatureMap, FeatureMap, Pose)>> {
    let saved = aligner.options.clone();
    aligner.options.steps = Some(step + 1);
    aligner.options.keep_maps = true;
    aligner.options.refine = None;
    let maps = pairs
        .iter()
        .map(|(a, b, truth)| {
            let m = aligner.align(a, b)?.maps.swap_remove(step);
            Ok((m.a, m.b, *truth))
        })
        .collect();
    aligner.options = saved;
    maps
}

/// Fits steps `0..layers` of the aligner's matcher, `iterations` descent rounds each;
/// `report(step, trace, matcher)` after each step.
pub fn tune(
    aligner: &mut Aligner,
    pairs: &[(Scan, Scan, Pose)],
    layers: usize,
    iterations: usize,
    report: impl FnMut(usize, &TuneTrace, &crate::pose::Matcher),
) -> Result<Vec<TuneTrace>> {
    let mut matcher = aligner.model.params.matcher.clone();
    // The kernels' device apart from the aligner, which the fit changes between rounds.
    let kernels = aligner.kernels.clone();
    let compute = crate::gpu::Compute::of(kernels.as_ref());
    let traces = fit_layers(
        compute,
        &mut matcher,
        layers,
        iterations,
        |step, fitted| {
            aligner.model.params.matcher = fitted.clone();
            maps_at_step(aligner, pairs, step)
        },
        report,
    )?;
    aligner.model.params.matcher = matcher;
    Ok(traces)
}

/// What `relpose tune --pipeline` writes: the whole-face model's parameters with its matcher
/// fitted by [`tune`] on `pairs`, and without what was fitted to the old matcher's answers
/// (calibration, probability, choice: fit them again).
pub fn tune_params(
    aligner: &mut Aligner,
    pairs: &[(Scan, Scan, Pose)],
    layers: usize,
    iterations: usize,
    report: impl FnMut(usize, &TuneTrace, &crate::pose::Matcher),
) -> Result<super::PipelineParams> {
    tune(aligner, pairs, layers, iterations, report)?;
    Ok(super::PipelineParams {
        calibration: None,
        probability: None,
        selection: None,
        ..aligner.model.params.clone()
    })
}
