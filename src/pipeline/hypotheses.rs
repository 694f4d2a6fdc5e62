//! The pool of hypotheses of one alignment (DESIGN.md §1, "Hypotheses"): the up check that
//! admits them, the near-repeats dropped, and the confidence and probability of those returned.

use super::alignment::Hypothesis;
use super::model::{ConfidenceKind, PipelineParams};
use super::{gravity, probability};
use crate::geom::{Pose, rotation_error_deg};

/// The hypotheses of one alignment, with the up check that admits them.
pub(super) struct Pool {
    /// Those admitted, in the order they came.
    pub hypotheses: Vec<Hypothesis>,
    /// Both scans' ups, read from the step-0 completions (`None` until then, or without the
    /// check).
    pub ups: Option<gravity::Ups>,
    /// Those the up check set aside (pose, source), in case none is within its tolerance.
    tilted: Vec<(Pose, String)>,
    tolerance: Option<f64>,
    /// Whether the model weighs the tilt instead of vetoing it ([`super::UpCheck::Weigh`]).
    soft: bool,
}

impl Pool {
    pub fn new(tolerance: Option<f64>, soft: bool) -> Pool {
        Pool {
            hypotheses: Vec::new(),
            ups: None,
            tilted: Vec::new(),
            tolerance,
            soft,
        }
    }

    /// The pose as the up check admits it (levelled onto the ups), `None` where it is set
    /// aside.
    pub fn admit(&self, pose: &Pose) -> Option<Pose> {
        up_checked(self.ups.as_ref(), self.tolerance, self.soft, pose)
    }

    /// Adds `pose` with the score `score` gives it where the up check admits it (and returns
    /// that score), else keeps it aside.
    pub fn offer(
        &mut self,
        pose: Pose,
        source: String,
        score: impl Fn(&Pose) -> f64,
    ) -> Option<f64> {
        match self.admit(&pose) {
            Some(pose) => {
                let s = score(&pose);
                self.hypotheses.push(Hypothesis::new(pose, s, source));
                Some(s)
            }
            None => {
                self.tilted.push((pose, source));
                None
            }
        }
    }

    /// Where every hypothesis turns the ups apart, the up check has nothing to choose from and
    /// steps aside: those it set aside come back, and the ups are dropped.
    pub fn or_set_aside(&mut self, score: impl Fn(&Pose) -> f64) {
        if self.hypotheses.is_empty() {
            for (pose, source) in self.tilted.drain(..) {
                let s = score(&pose);
                self.hypotheses.push(Hypothesis::new(pose, s, source));
            }
            self.ups = None;
        }
    }

    /// The best-scored pose so far.
    pub fn best(&self) -> Option<Pose> {
        self.hypotheses
            .iter()
            .max_by(|x, y| x.score.total_cmp(&y.score))
            .map(|h| h.pose)
    }
}

/// Each returned hypothesis's confidence, where no fitted selection gave them one: by default
/// how much better it agrees than the best distinct alternative (a room that reads as well
/// under another pose, a symmetric one, is not a sure answer); `observed` gives the observed
/// agreement of a pose ([`ConfidenceKind::ObservedAgreement`]).
pub(super) fn set_confidences(
    kept: &mut [Hypothesis],
    kind: ConfidenceKind,
    observed: impl Fn(&Pose) -> f64,
) {
    let scores: Vec<f64> = kept.iter().map(|h| h.score).collect();
    for (k, h) in kept.iter_mut().enumerate() {
        h.confidence = match kind {
            ConfidenceKind::ObservedAgreement => observed(&h.pose),
            // A parameter file cannot ask for the geometric answer's kind.
            ConfidenceKind::Margin | ConfidenceKind::GeometricInliers => {
                let other = (0..scores.len())
                    .filter(|&j| j != k)
                    .map(|j| scores[j])
                    .reduce(f64::max);
                other.map_or(h.score, |o| (h.score - o).max(0.0))
            }
        };
    }
}

/// Each returned hypothesis's probability: from everything measured of it where the model has
/// a fitted probability, else from its confidence through the calibration. `pool` is every
/// refined pose (or, without refinement, those returned).
pub(super) fn set_probabilities(kept: &mut [Hypothesis], pool: &[Pose], params: &PipelineParams) {
    let chances: Vec<Option<f64>> = (0..kept.len())
        .map(|k| match &params.probability {
            Some(m) => Some(m.of(&probability::features(kept, k, pool))),
            None => params
                .calibration
                .map(|c| c.probability(kept[k].confidence)),
        })
        .collect();
    for (h, p) in kept.iter_mut().zip(chances) {
        h.probability = p;
    }
}

/// The pose levelled onto the scans' ups where it turns them apart by at most the tolerance,
/// `None` beyond it; the pose itself without ups or a tolerance.
fn upright(ups: Option<&gravity::Ups>, tolerance: Option<f64>, pose: &Pose) -> Option<Pose> {
    match (ups, tolerance) {
        (Some(u), Some(t)) => (u.tilt_deg(pose) <= t).then(|| u.level(pose)),
        _ => Some(*pose),
    }
}

/// [`upright`], except that a pose beyond the tolerance is kept as it is where the choice
/// among the hypotheses weighs the tilt itself (`soft`): then the up check only levels.
fn up_checked(
    ups: Option<&gravity::Ups>,
    tolerance: Option<f64>,
    soft: bool,
    pose: &Pose,
) -> Option<Pose> {
    upright(ups, tolerance, pose).or(soft.then_some(*pose))
}

/// Hypotheses closer than this (degrees) are refined once.
pub(super) const REPEAT_DEG: f64 = 2.0;
/// Most hypotheses refined per alignment.
pub(super) const MAX_REFINED: usize = 12;

/// The best-scored hypotheses, greedily, each more than `min_deg` of rotation from those kept.
pub(super) fn distinct(mut h: Vec<Hypothesis>, min_deg: f64, count: usize) -> Vec<Hypothesis> {
    h.sort_by(|x, y| y.score.total_cmp(&x.score));
    distinct_in_order(&h, min_deg, count)
}

/// The first hypotheses of `h` in its order, greedily, each more than `min_deg` of rotation
/// from those kept.
pub(crate) fn distinct_in_order(h: &[Hypothesis], min_deg: f64, count: usize) -> Vec<Hypothesis> {
    let mut out: Vec<Hypothesis> = Vec::new();
    for x in h {
        if out.len() == count {
            break;
        }
        if out
            .iter()
            .all(|k| rotation_error_deg(&x.pose, &k.pose) > min_deg)
        {
            out.push(x.clone());
        }
    }
    out
}
