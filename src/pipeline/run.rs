//! One alignment, stage by stage (DESIGN.md §1): the clouds' geometric matches (taken at once
//! where they leave no doubt), then per recurrent step warp, complete, match and collect the
//! hypotheses, then refine them and choose. [`super::Aligner::align_with_clouds`] runs the
//! stages in order; each stage times itself into [`Timings`].

use std::time::Instant;

use super::agreement::{agreement, agreement_both_ways, observed_agreement};
use super::alignment::{
    AlignOptions, Alignment, DISTINCT_DEG, Hypothesis, MODES, StepMaps, StepResult, Timings,
};
use super::features::{describe_completion, feature_map};
use super::hypotheses::{
    MAX_REFINED, Pool, REPEAT_DEG, distinct, distinct_in_order, set_confidences, set_probabilities,
};
use super::model::{ConfidenceKind, Model, UpCheck};
use super::refine::{self, Cloud, Refined, Target};
use super::{gravity, select};
use crate::error::Result;
use crate::geom::Pose;
use crate::geom::cube::CubeMap;
use crate::gpu::Compute;
use crate::net::candle::LayerMemo;
use crate::net::complete::{Completion, NetInput, Planes};
use crate::pose::{FeatureMap, PoseEstimate, estimate_modes};
use crate::scan::Scan;
use crate::warp::warp_scan;

/// The state of one alignment between its stages.
pub(super) struct Run<'r> {
    options: &'r AlignOptions,
    model: &'r Model,
    compute: Compute<'r>,
    a: &'r Scan,
    b: &'r Scan,
    /// The clouds the refinement and the geometric hypotheses work on.
    clouds: (&'r Cloud, &'r Cloud),
    /// B's cloud with its search tree, built once for every refinement of the pair.
    target: Option<Target<'r>>,
    pub timings: Timings,
    pool: Pool,
    steps: Vec<StepResult>,
    maps: Vec<StepMaps>,
    /// The maps hypotheses are scored against: the step-0 completions (the observed faces
    /// without completion), completed alone so that no hypothesis has been copied into them.
    judge: Option<(FeatureMap, FeatureMap)>,
    /// Each scan's last forward pass: its own stream's encoder is the same in every step.
    memos: (LayerMemo, LayerMemo),
    /// Whether the observed faces alone have been matched (once, beside the first step).
    observed_done: bool,
}

/// The clouds' geometric matches, and the first one refined at once.
pub(super) struct Geometric {
    modes: Vec<Pose>,
    /// What the geometric exit decides on (measured on every pair, so that the exit's
    /// threshold is fitted on exactly this).
    pub first_refined: Option<Refined>,
}

/// One step's completions (none without completion).
type Completions = (Option<Completion>, Option<Completion>);

impl<'r> Run<'r> {
    pub fn new(
        options: &'r AlignOptions,
        model: &'r Model,
        compute: Compute<'r>,
        (a, b): (&'r Scan, &'r Scan),
        clouds: (&'r Cloud, &'r Cloud),
    ) -> Run<'r> {
        let soft = model.params.up_check == UpCheck::Weigh;
        let mut timings = Timings::default();
        let t = Instant::now();
        let target = options.refine.as_ref().map(|_| Target::new(clouds.1));
        timings.refinement += t.elapsed().as_secs_f64();
        Run {
            options,
            model,
            compute,
            a,
            b,
            clouds,
            target,
            timings,
            pool: Pool::new(options.up_tolerance_deg, soft),
            steps: Vec::new(),
            maps: Vec::new(),
            judge: None,
            memos: Default::default(),
            observed_done: false,
        }
    }

    /// Recurrent steps to run (one without completion: nothing changes between steps).
    pub fn step_count(&self) -> usize {
        if self.options.completion {
            self.options.steps_for(self.model)
        } else {
            1
        }
    }

    /// The clouds' geometric matches (features of the local geometry matched and fitted
    /// robustly), the first refined from where the RANSAC left it.
    pub fn geometric(&mut self) -> Result<Geometric> {
        let t = Instant::now();
        let modes = match &self.options.geometric {
            Some(p) => {
                crate::pose::geometric::estimate(&self.clouds.0.points, &self.clouds.1.points, p)?
                    .into_iter()
                    .map(|g| g.pose)
                    .collect()
            }
            None => Vec::new(),
        };
        self.timings.geometric += t.elapsed().as_secs_f64();
        let first_refined = match (&self.options.refine, &self.target, modes.first()) {
            (Some(opts), Some(target), Some(first)) => {
                let t = Instant::now();
                let r = refine::refine(self.clouds.0, target, first, opts)?;
                self.timings.refinement += t.elapsed().as_secs_f64();
                Some(r)
            }
            _ => None,
        };
        Ok(Geometric {
            modes,
            first_refined,
        })
    }

    /// The geometric match as the answer, without the steps, where the model's exit takes it
    /// (and no step's maps are wanted).
    pub fn geometric_exit(&mut self, geometric: &Geometric, start: Instant) -> Option<Alignment> {
        let exit = self.model.params.geometric_exit?;
        let r = geometric.first_refined.as_ref()?;
        if self.options.keep_maps || !r.kept || r.inliers_after < exit.inliers {
            return None;
        }
        let t = Instant::now();
        let kind = self.model.params.descriptors;
        let (fa, fb) = (
            feature_map(self.a, None, kind),
            feature_map(self.b, None, kind),
        );
        let (ab, ba) = agreement_both_ways(self.a, self.b, &fa, &fb, &r.pose);
        let mut h = Hypothesis::new(
            r.pose,
            select::score(&ab, &ba),
            "geometric mode 0+icp".into(),
        );
        h.evidence = select::evidence(&ab, &ba, r.inliers_after, true, 0.0);
        h.confidence = r.inliers_after;
        h.probability = Some(exit.probability);
        h.refinement = Some(r.clone());
        self.timings.scoring += t.elapsed().as_secs_f64();
        Some(Alignment {
            pose: r.pose,
            confidence: h.confidence,
            probability: h.probability,
            refinement: Some(r.clone()),
            hypotheses: vec![h.clone()],
            fallback: false,
            selected: false,
            confidence_kind: ConfidenceKind::GeometricInliers,
            candidates: vec![h],
            steps: Vec::new(),
            ups: None,
            geometric_match: geometric.first_refined.clone(),
            seconds: start.elapsed().as_secs_f64(),
            timings: std::mem::take(&mut self.timings),
            maps: Vec::new(),
        })
    }

    /// Warps each scan into the other's cube map by `current` (from step 1 on) and completes
    /// both; reads the ups from the step-0 completions.
    pub fn complete(&mut self, step: usize, current: Option<Pose>) -> Result<Completions> {
        if !self.options.completion {
            return Ok((None, None));
        }
        let (a, b, s) = (self.a, self.b, self.model.face_size());
        let t = Instant::now();
        let warped = match current {
            Some(pose) if step > 0 => Some((
                warp_scan(self.compute, b, &pose.inverse(), s)?,
                warp_scan(self.compute, a, &pose, s)?,
            )),
            _ => None,
        };
        self.timings.warp += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let completer = &self.model.completer;
        let complete = |scan: &Scan, w: Option<&crate::warp::Warped>, memo| {
            let input = NetInput {
                own: Planes::of_scan(scan),
                warped: w.map(Planes::of_warped),
            };
            completer.complete_reusing(&input, Some(memo))
        };
        let (memo_a, memo_b) = &mut self.memos;
        let (ca, cb) = rayon::join(
            || complete(a, warped.as_ref().map(|w| &w.0), memo_a),
            || complete(b, warped.as_ref().map(|w| &w.1), memo_b),
        );
        let (mut ca, mut cb) = (ca?, cb?);
        if let Some(d) = &self.model.describer {
            ca = describe_completion(d, a, ca)?;
            cb = describe_completion(d, b, cb)?;
        }
        self.timings.completion += t.elapsed().as_secs_f64();
        if step == 0 && self.options.up_tolerance_deg.is_some() {
            self.pool.ups = gravity::Ups::of(a, &ca, b, &cb);
        }
        Ok((Some(ca), Some(cb)))
    }

    /// The matcher's input for both scans from their completions.
    pub fn feature_maps(&mut self, (ca, cb): &Completions) -> (FeatureMap, FeatureMap) {
        let kind = self.model.params.descriptors;
        let fa = feature_map(self.a, ca.as_ref(), kind);
        let fb = feature_map(self.b, cb.as_ref(), kind);
        if self.judge.is_none() {
            self.judge = Some((fa.clone(), fb.clone()));
        }
        (fa, fb)
    }

    /// The matcher's modes for this step's maps, and (beside the first step that completes)
    /// those of the observed faces alone.
    pub fn match_maps(
        &mut self,
        step: usize,
        (fa, fb): &(FeatureMap, FeatureMap),
    ) -> Result<(Vec<PoseEstimate>, Vec<PoseEstimate>)> {
        let (compute, matcher) = (self.compute, &self.model.params.matcher);
        let t = Instant::now();
        let modes = || estimate_modes(compute, fa, fb, matcher, step, MODES);
        let found = if !self.observed_done && self.options.completion {
            self.observed_done = true;
            // The observed faces' matching needs nothing of this step's: side by side, each
            // fills the other's one-thread stretches (the fits between power iterations).
            let kind = self.model.params.descriptors;
            let (a, b) = (self.a, self.b);
            let observed = || {
                let (oa, ob) = (feature_map(a, None, kind), feature_map(b, None, kind));
                estimate_modes(compute, &oa, &ob, matcher, 0, MODES)
            };
            let (m, e) = rayon::join(modes, observed);
            (m?, e?)
        } else {
            (modes()?, Vec::new())
        };
        self.timings.matching += t.elapsed().as_secs_f64();
        Ok(found)
    }

    /// Scores the step's modes (and the observed faces' ones) into the pool, records the
    /// step, and returns the best pose so far: what the next step warps with.
    pub fn collect(
        &mut self,
        step: usize,
        (modes, observed): (Vec<PoseEstimate>, Vec<PoseEstimate>),
        maps: (FeatureMap, FeatureMap),
        completions: Completions,
        t_step: Instant,
    ) -> Option<Pose> {
        let t = Instant::now();
        let (a, b) = (self.a, self.b);
        let (ja, jb) = self.judge.as_ref().expect("set by feature_maps");
        let mut first_score = 0.0;
        let found = modes
            .iter()
            .enumerate()
            .map(|(k, e)| (Some(k), e, format!("step {step} mode {k}")));
        let seen = observed
            .iter()
            .enumerate()
            .map(|(k, e)| (None, e, format!("observed mode {k}")));
        for (mode, e, source) in found.chain(seen) {
            if e.failure.is_some() {
                continue;
            }
            let score = self
                .pool
                .offer(e.pose, source, |p| agreement(a, b, ja, jb, p));
            if let (Some(0), Some(s)) = (mode, score) {
                first_score = s;
            }
        }
        self.timings.scoring += t.elapsed().as_secs_f64();
        self.steps.push(StepResult {
            step,
            pose: modes[0].pose,
            confidence: modes[0].confidence,
            score: first_score,
            seconds: t_step.elapsed().as_secs_f64(),
            failure: modes[0].failure.clone(),
        });
        if self.options.keep_maps {
            let (fa, fb) = maps;
            let (ca, cb) = completions;
            let unknown = vec![255u8; fa.pixels()];
            self.maps.push(StepMaps {
                semantic_a: ca.map_or(unknown.clone(), |c| c.semantic),
                semantic_b: cb.map_or(unknown, |c| c.semantic),
                a: fa,
                b: fb,
            });
        }
        self.pool.best()
    }

    /// The sources that need no step: the identity and the clouds' geometric matches; then,
    /// where the up check set every hypothesis aside, it steps aside.
    pub fn collect_stepless(&mut self, geometric: &Geometric) {
        let t = Instant::now();
        let (a, b) = (self.a, self.b);
        let (ja, jb) = self.judge.as_ref().expect("at least one step ran");
        let identity = self
            .options
            .identity_hypothesis
            .then(|| (Pose::identity(), "identity".to_string()));
        let modes = geometric
            .modes
            .iter()
            .enumerate()
            .map(|(k, pose)| (*pose, format!("geometric mode {k}")));
        let score = |p: &Pose| agreement(a, b, ja, jb, p);
        for (pose, source) in identity.into_iter().chain(modes) {
            self.pool.offer(pose, source, score);
        }
        self.pool.or_set_aside(score);
        self.timings.scoring += t.elapsed().as_secs_f64();
    }

    /// Refines every hypothesis that is not a near-repeat of a better-scored one (before
    /// refinement the scores of nearly right poses are low: observed surfaces agree only
    /// within centimetres), scores them again with their evidence, and orders them: by the
    /// model's fitted selection, else by score. Returns every refined one in that order and
    /// the selection's share of the first (`None` without a selection).
    fn refine_and_order(&mut self) -> Result<(Vec<Hypothesis>, Option<f64>)> {
        let hypotheses = std::mem::take(&mut self.pool.hypotheses);
        let (Some(opts), Some(target)) = (&self.options.refine, &self.target) else {
            return Ok((
                distinct(hypotheses, DISTINCT_DEG, self.options.top.max(1)),
                None,
            ));
        };
        let mut kept = distinct(hypotheses, REPEAT_DEG, MAX_REFINED);
        if kept.is_empty() {
            return Ok((kept, None));
        }
        let t = Instant::now();
        // Each hypothesis alone, so in parallel with the same answers as one by one.
        use rayon::prelude::*;
        let (source, pool) = (self.clouds.0, &self.pool);
        kept.par_iter_mut().try_for_each(|h| -> Result<()> {
            let mut r = refine::refine(source, target, &h.pose, opts)?;
            // An ICP answer that turns the ups apart is not kept either.
            r.kept &= pool.admit(&r.pose).is_some();
            if r.kept {
                h.pose = r.pose;
                h.source += "+icp";
            }
            h.refinement = Some(r);
            Ok(())
        })?;
        self.timings.refinement += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (a, b) = (self.a, self.b);
        let (ja, jb) = self.judge.as_ref().expect("at least one step ran");
        for h in &mut kept {
            let (ab, ba) = agreement_both_ways(a, b, ja, jb, &h.pose);
            h.score = select::score(&ab, &ba);
            let inliers = h.refinement.as_ref().map_or(0.0, |r| r.inliers_after);
            let refined = h.refinement.as_ref().is_some_and(|r| r.kept);
            let tilt = self.pool.ups.as_ref().map_or(0.0, |u| u.tilt_deg(&h.pose));
            h.evidence = select::evidence(&ab, &ba, inliers, refined, tilt);
        }
        self.timings.scoring += t.elapsed().as_secs_f64();
        kept.sort_by(|x, y| y.score.total_cmp(&x.score));
        let Some(s) = &self.model.params.selection else {
            return Ok((kept, None));
        };
        // Most preferred first (equals in the score's order).
        let logits: Vec<f64> = kept.iter().map(|h| s.logit(&h.evidence)).collect();
        let mut ranked: Vec<(f64, Hypothesis)> = select::Selection::shares(&logits)
            .into_iter()
            .zip(kept)
            .collect();
        ranked.sort_by(|x, y| y.0.total_cmp(&x.0));
        let share = ranked.first().map(|r| r.0);
        let ordered = ranked
            .into_iter()
            .map(|(share, mut h)| {
                h.confidence = share;
                h
            })
            .collect();
        Ok((ordered, share))
    }

    /// Refines and chooses: the answer, with the top hypotheses' confidences and
    /// probabilities.
    pub fn choose(mut self, geometric: Geometric, start: Instant) -> Result<Alignment> {
        let (candidates, chosen_share) = self.refine_and_order()?;
        let top = self.options.top.max(1);
        // Without refinement the pool was cut to the top already, and is not kept as candidates.
        let (mut kept, candidates) = match self.options.refine {
            Some(_) => (
                distinct_in_order(&candidates, DISTINCT_DEG, top),
                candidates,
            ),
            None => (candidates, Vec::new()),
        };
        let (a, b) = (self.a, self.b);
        let (ja, jb) = self.judge.as_ref().expect("at least one step ran");
        let kind = self.model.params.confidence;
        if chosen_share.is_none() {
            set_confidences(&mut kept, kind, |p| {
                let (ab, ba) = agreement_both_ways(a, b, ja, jb, p);
                observed_agreement(&ab, &ba)
            });
        }
        let pool: Vec<Pose> = if candidates.is_empty() {
            &kept
        } else {
            &candidates
        }
        .iter()
        .map(|h| h.pose)
        .collect();
        set_probabilities(&mut kept, &pool, &self.model.params);
        let calibration = self.model.params.calibration;
        let best = kept.first();
        // No hypothesis probably right: the identity is the answer, the hypotheses stay.
        let fallback = self
            .model
            .params
            .fallback
            .filter(|f| self.options.fallback && f.applies(best.and_then(|h| h.probability)));
        let (pose, confidence, probability, refinement) = match (fallback, best) {
            (Some(f), _) => (Pose::identity(), 0.0, Some(f.probability), None),
            (None, Some(h)) => (h.pose, h.confidence, h.probability, h.refinement.clone()),
            (None, None) => (
                Pose::identity(),
                0.0,
                calibration.map(|c| c.probability(0.0)),
                None,
            ),
        };
        Ok(Alignment {
            pose,
            confidence,
            probability,
            refinement,
            fallback: fallback.is_some(),
            hypotheses: kept,
            selected: chosen_share.is_some(),
            confidence_kind: kind,
            candidates,
            steps: self.steps,
            ups: self.pool.ups.map(|u| [u.a.into(), u.b.into()]),
            geometric_match: geometric.first_refined,
            seconds: start.elapsed().as_secs_f64(),
            timings: self.timings,
            maps: self.maps,
        })
    }
}
