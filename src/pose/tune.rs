//! Fitting the matcher's g's (DESIGN.md §4.6): finite-difference gradient descent with a
//! backtracking line search, in log space so that the g's stay positive, one recurrent step
//! (layer) after the other.

/// The parameters of one layer as a vector, and back.
pub fn to_vec(g: &super::Sigmas) -> Vec<f64> {
    [g.feat, g.dist, g.normal, g.direction]
        .iter()
        .map(|v| (*v as f64).ln())
        .collect()
}

/// Back from [`to_vec`]'s vector.
pub fn from_vec(v: &[f64]) -> super::Sigmas {
    super::Sigmas {
        feat: v[0].exp() as f32,
        dist: v[1].exp() as f32,
        normal: v[2].exp() as f32,
        direction: v[3].exp() as f32,
    }
}

/// One optimisation's trace.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TuneTrace {
    /// The loss after each step.
    pub losses: Vec<f64>,
}

/// Minimises `loss` over `x` (log-parameters): central finite differences of step `h`, then a
/// backtracking (Armijo) line search from step `step0`, for `iterations` rounds. Returns the
/// best point found and the losses after each round (the first is the start).
pub fn minimise(
    mut loss: impl FnMut(&[f64]) -> f64,
    x0: &[f64],
    iterations: usize,
    h: f64,
    step0: f64,
) -> (Vec<f64>, TuneTrace) {
    let mut x = x0.to_vec();
    let mut fx = loss(&x);
    let mut trace = TuneTrace { losses: vec![fx] };
    for _ in 0..iterations {
        let grad: Vec<f64> = (0..x.len())
            .map(|i| {
                let mut up = x.clone();
                let mut down = x.clone();
                up[i] += h;
                down[i] -= h;
                (loss(&up) - loss(&down)) / (2.0 * h)
            })
            .collect();
        let g2: f64 = grad.iter().map(|g| g * g).sum();
        if g2 == 0.0 || !g2.is_finite() {
            break;
        }
        let mut step = step0;
        let mut improved = false;
        while step > 1e-4 {
            let cand: Vec<f64> = x
                .iter()
                .zip(&grad)
                .map(|(xi, gi)| xi - step * gi / g2.sqrt())
                .collect();
            let fc = loss(&cand);
            if fc <= fx - 1e-4 * step * g2.sqrt() {
                x = cand;
                fx = fc;
                improved = true;
                break;
            }
            step *= 0.5;
        }
        trace.losses.push(fx);
        if !improved {
            break;
        }
    }
    (x, trace)
}

/// The loss of an erroring match: as far as a pose can be (||R - R*||^2 <= 8).
const FAILED_LOSS: f64 = 8.0;

/// Mean of ||R - R*||_F^2 + ||t - t*||^2 of `matcher` at `step` over maps with ground truth.
pub(crate) fn pose_loss(
    compute: crate::gpu::Compute,
    maps: &[(super::FeatureMap, super::FeatureMap, crate::geom::Pose)],
    matcher: &super::Matcher,
    step: usize,
) -> f64 {
    let total: f64 = maps
        .iter()
        .map(
            |(a, b, truth)| match super::estimate(compute, a, b, matcher, step) {
                Ok(e) => (e.pose.r - truth.r).norm_squared() + (e.pose.t - truth.t).norm_squared(),
                Err(_) => FAILED_LOSS,
            },
        )
        .sum();
    total / maps.len().max(1) as f64
}

/// Fits the g's of recurrent steps `0..layers` one after the other on `pose_loss`, each
/// starting from the one before; later steps copy the last one fitted. `maps_for(step,
/// matcher)` gives the maps the matcher sees at that step with the parameters fitted so far;
/// `report` is told each step's trace.
pub fn fit_layers(
    compute: crate::gpu::Compute,
    matcher: &mut super::Matcher,
    layers: usize,
    iterations: usize,
    mut maps_for: impl FnMut(
        usize,
        &super::Matcher,
    ) -> crate::error::Result<
        Vec<(super::FeatureMap, super::FeatureMap, crate::geom::Pose)>,
    >,
    mut report: impl FnMut(usize, &TuneTrace, &super::Matcher),
) -> crate::error::Result<Vec<TuneTrace>> {
    let mut traces = Vec::new();
    for step in 0..layers.min(matcher.consistency.steps.len()) {
        let maps = maps_for(step, matcher)?;
        let base = matcher.clone();
        let (best, trace) = minimise(
            |x| {
                let mut m = base.clone();
                m.consistency.steps[step] = from_vec(x);
                pose_loss(compute, &maps, &m, step)
            },
            &to_vec(&base.consistency.steps[step]),
            iterations,
            0.05,
            0.5,
        );
        let g = from_vec(&best);
        for later in step..matcher.consistency.steps.len() {
            matcher.consistency.steps[later] = g;
        }
        report(step, &trace, matcher);
        traces.push(trace);
    }
    Ok(traces)
}
