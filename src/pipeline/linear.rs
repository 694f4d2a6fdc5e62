//! A linear score over standardised features: the shape of both fitted models over a
//! hypothesis's evidence, the choice ([`super::select::Selection`]) and the probability
//! ([`super::probability::Probability`]).

/// Each feature's mean and spread (standard deviation, plus 1e-6 so that a constant feature
/// divides safely) over `rows` of `n` values.
pub(crate) fn mean_and_scale(rows: &[&[f64]], n: usize) -> (Vec<f64>, Vec<f64>) {
    let count = rows.len().max(1) as f64;
    let mean: Vec<f64> = (0..n)
        .map(|j| rows.iter().map(|x| x[j]).sum::<f64>() / count)
        .collect();
    let scale = (0..n)
        .map(|j| {
            let var = rows.iter().map(|x| (x[j] - mean[j]).powi(2)).sum::<f64>() / count;
            var.sqrt() + 1e-6
        })
        .collect();
    (mean, scale)
}

/// `bias + Σ weight (x - mean) / scale`.
pub(crate) fn score(bias: f64, x: &[f64], mean: &[f64], scale: &[f64], weights: &[f64]) -> f64 {
    bias + x
        .iter()
        .zip(mean)
        .zip(scale)
        .zip(weights)
        .map(|(((x, m), s), w)| w * (x - m) / s)
        .sum::<f64>()
}

/// What is wrong with a model's numbers (`what` names it): `n` means, scales and weights,
/// finite means, weights and bias, positive scales.
pub(crate) fn check(
    what: &str,
    n: usize,
    mean: &[f64],
    scale: &[f64],
    weights: &[f64],
    bias: f64,
) -> Result<(), String> {
    if mean.len() != n || scale.len() != n || weights.len() != n {
        return Err(format!(
            "{what}: mean, scale and weights need {n} values each"
        ));
    }
    if mean.iter().chain(weights).any(|x| !x.is_finite()) || !bias.is_finite() {
        return Err(format!("{what}: a mean, weight or the bias is not finite"));
    }
    if scale.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(format!("{what}: every scale must be positive"));
    }
    Ok(())
}
