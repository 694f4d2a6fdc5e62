//! Training the completion network on synthetic rooms (DESIGN.md §4, "Losses and training"):
//! L1 on colour, normal and depth, 0.1 x cross-entropy on semantics, 0.01 x the contrastive
//! descriptor loss, over pixels with ground-truth depth. Each batch holds pairs of views of one
//! room; a pair sample sees the other view warped into its cube map by the ground-truth pose
//! perturbed (rotation angle ~ N(0, 18°), translation N(0, 0.1 m) per axis), an alone sample
//! sees nothing there. Adam (lr 2e-4, betas 0.5 / 0.999, optionally a tenth of that after a
//! given step; `adam.rs`) keeps named moments, so that a checkpoint is one safetensors file
//! (weights, moments, step, generator state) written atomically, and resuming from it
//! continues exactly.

mod loss;
mod run;
mod sample;
#[cfg(test)]
mod tests;
mod trainer;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::gpu::Compute;
use crate::net::adam::{Adam, AdamVar};
use crate::net::candle::{CandleNet, net_err};
use crate::net::complete::{NetInput, Planes, planes};
use crate::net::spec::{DEPTH_UNIT_M, ModelSpec, NetConfig};
use crate::rng::Rng;
use crate::scan::Scan;
use crate::synth::View;
use crate::synth::dataset::{Manifest, Split, read_view, rooms_in_split};
use crate::synth::observe::Observation;
use crate::warp::warp_scan;

pub use loss::LOSS_TERMS;
use loss::*;
pub use run::{RunEvent, RunOptions, run};
pub use sample::*;
pub use trainer::Trainer;

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
/// Everything a training run depends on; written to `options.json` beside its checkpoints.
pub struct TrainOptions {
    /// The network trained.
    pub config: NetConfig,
    /// Pairs per batch (each pair is two samples).
    pub pairs_per_batch: usize,
    /// Total optimisation steps.
    pub steps: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Adam's first-moment decay.
    pub beta1: f64,
    /// Adam's second-moment decay.
    pub beta2: f64,
    /// Seeds the initialisation and every draw of the run.
    pub seed: u64,
    /// Share of samples that see the other view warped in.
    pub pair_fraction: f64,
    /// Standard deviation of the warp's rotation noise, degrees.
    pub rotation_noise_deg: f64,
    /// Standard deviation of the warp's translation noise per axis, metres.
    pub translation_noise_m: f64,
    /// Weight of the semantic cross-entropy.
    pub semantic_weight: f64,
    /// Weight of the contrastive descriptor loss.
    pub descriptor_weight: f64,
    /// Hinge margin of the descriptor loss's negatives.
    pub descriptor_margin: f64,
    /// Pixels sampled per pair for the descriptor loss.
    pub descriptor_samples: usize,
    /// Negatives per positive: 0 = one random pixel of B (the original loss); k > 0 = the
    /// hardest (nearest in descriptor space) of k random pixels of B at least
    /// `HARD_NEGATIVE_MIN_M` from the true partner.
    #[serde(default)]
    pub hard_negatives: usize,
    /// The descriptor loss's form: a hinge on the squared distance (the original), a hinge on
    /// the distance, or the softmax over the true partner and the hard negatives.
    #[serde(default)]
    pub descriptor_hinge: Hinge,
    /// Temperature of the `Softmax` loss on squared descriptor distances.
    #[serde(default = "default_descriptor_temperature")]
    pub descriptor_temperature: f64,
    /// Write a checkpoint and the weights every this many steps.
    pub checkpoint_every: usize,
    /// Steps after this one use `lr * lr_drop_factor` (none: constant lr).
    #[serde(default)]
    pub lr_drop_at: Option<usize>,
    #[serde(default = "default_lr_drop_factor")]
    /// What `lr_drop_at` multiplies the rate by.
    pub lr_drop_factor: f64,
    /// What each sample observes of its view (and of the other view warped in).
    #[serde(default)]
    pub observation: Observation,
    /// What the run trains: the completion network, or the descriptor network.
    #[serde(default)]
    pub stage: Stage,
    /// Weights of a descriptor-stage network: the completion's descriptors are pulled towards
    /// its descriptors of the ground-truth panorama (squared L2 over pixels with depth).
    #[serde(default)]
    pub teacher: Option<PathBuf>,
    /// Weight of that pull in the total.
    #[serde(default)]
    pub pull_weight: f64,
    /// Weight of the confidence head's L1 loss on the completion's own depth error (needs a
    /// network configuration with `confidence`).
    #[serde(default)]
    pub confidence_weight: f64,
    /// Share of the descriptor loss's positives drawn from pixels that A's sample observed and
    /// whose partner B's sample did not (the completed partners that a scan without overlap
    /// must be matched through); the rest are drawn from all of A's pixels, as before.
    #[serde(default)]
    pub observed_to_completed: f64,
    /// The negatives of those observed-to-completed positives are drawn from B's observed
    /// pixels (at least `HARD_NEGATIVE_MIN_M` from the partner) instead of all of B's.
    #[serde(default)]
    pub observed_negatives: bool,
}

/// What a run trains (DESIGN.md §4, the descriptor stage): the paper first trains a descriptor
/// network on ground-truth complete panoramas with the contrastive loss alone, then pulls the
/// completion's descriptor head towards it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// The completion network: every loss, on what each sample observes.
    #[default]
    Completion,
    /// The descriptor network: the same network given the whole ground-truth panorama,
    /// trained on the descriptor loss alone (the other weights do not apply).
    Descriptor,
}

/// The descriptor loss's hinge on a negative: `relu(margin - d²)` (the original) has no
/// gradient when descriptors collapse onto one value, which is where it left the shipped model
/// (its loss sat at the margin); `relu(margin - d)` pushes apart with unit strength at any scale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Hinge {
    #[default]
    /// `relu(margin - d²)`.
    Squared,
    /// `relu(margin - d)`.
    Distance,
    /// No hinge: the cross-entropy of the true partner among itself and all `hard_negatives`
    /// negatives, logits `-d² / descriptor_temperature` (InfoNCE). It trains the ranking
    /// against many pixels that `eval descriptors` measures, where a hinge stops pushing once
    /// the nearest negative is past the margin; it replaces the positive's pull as well.
    Softmax,
}

fn default_descriptor_temperature() -> f64 {
    0.25
}

/// The softmax's temperatures: its loss and gradients scale as 1 / temperature, so below about
/// 0.01 one step throws the weights out (at 1e-30 the first loss is 1e30).
const MIN_TEMPERATURE: f64 = 0.01;
const MAX_TEMPERATURE: f64 = 100.0;

fn default_lr_drop_factor() -> f64 {
    0.1
}

/// Most descriptor-loss pixels per pair and negatives per pixel: both multiply the loss's
/// gathered descriptors, held with their gradients.
pub(crate) const MAX_DESCRIPTOR_SAMPLES: usize = 4096;
pub(crate) const MAX_HARD_NEGATIVES: usize = 64;

/// Most view pairs per batch: each pair is two samples held in memory with their gradients.
pub use crate::limits::MAX_PAIRS_PER_BATCH;

impl TrainOptions {
    /// Counts in range, rates finite: a run that would do nothing, or exhaust memory, is an
    /// error before it starts.
    pub fn check(&self) -> Result<()> {
        let bad = |what: String| Err(Error::BadInput(format!("training options: {what}")));
        if !(1..=MAX_PAIRS_PER_BATCH).contains(&self.pairs_per_batch) {
            return bad(format!(
                "pairs_per_batch is {}; expected 1 to {MAX_PAIRS_PER_BATCH}",
                self.pairs_per_batch
            ));
        }
        if self.steps == 0 {
            return bad("steps is 0: nothing to train".into());
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every is 0; expected at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("lr is {}; expected a finite rate > 0", self.lr));
        }
        for (name, v) in [
            ("descriptor_weight", self.descriptor_weight),
            ("descriptor_margin", self.descriptor_margin),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} is {v}; expected a finite value >= 0"));
            }
        }
        if !(1..=MAX_DESCRIPTOR_SAMPLES).contains(&self.descriptor_samples) {
            return bad(format!(
                "descriptor_samples is {}; expected 1 to {MAX_DESCRIPTOR_SAMPLES}",
                self.descriptor_samples
            ));
        }
        for (name, v) in [
            ("pull_weight", self.pull_weight),
            ("confidence_weight", self.confidence_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} is {v}; expected a finite value >= 0"));
            }
        }
        if self.pull_weight > 0.0 && self.teacher.is_none() {
            return bad("pull_weight needs a teacher (a descriptor-stage network)".into());
        }
        if self.teacher.is_some() && self.stage == Stage::Descriptor {
            return bad("the descriptor stage trains the teacher; it has none".into());
        }
        if self.confidence_weight > 0.0 && !self.config.confidence {
            return bad("confidence_weight needs a network with a confidence head".into());
        }
        if !(0.0..=1.0).contains(&self.observed_to_completed) {
            return bad(format!(
                "observed_to_completed is {}; expected a share in [0, 1]",
                self.observed_to_completed
            ));
        }
        if self.observed_negatives && self.observed_to_completed == 0.0 {
            return bad(
                "observed_negatives applies to observed-to-completed positives; observed_to_completed is 0".into(),
            );
        }
        if self.hard_negatives > MAX_HARD_NEGATIVES {
            return bad(format!(
                "hard_negatives is {}; expected at most {MAX_HARD_NEGATIVES}",
                self.hard_negatives
            ));
        }
        if self.descriptor_hinge == Hinge::Softmax {
            let t = self.descriptor_temperature;
            // The range holds neither NaN nor the infinities.
            if !(MIN_TEMPERATURE..=MAX_TEMPERATURE).contains(&t) {
                return bad(format!(
                    "descriptor_temperature is {t:?}; expected {MIN_TEMPERATURE} to {MAX_TEMPERATURE}"
                ));
            }
            if self.hard_negatives == 0 {
                return bad("the softmax descriptor loss needs hard_negatives > 0 (its negatives per positive)".into());
            }
        }
        Ok(())
    }

    /// The paper's settings (DESIGN.md §4) for `config`.
    pub fn new(config: NetConfig) -> Self {
        TrainOptions {
            config,
            pairs_per_batch: 2,
            steps: 2000,
            lr: 2e-4,
            beta1: 0.5,
            beta2: 0.999,
            seed: 0,
            pair_fraction: 0.5,
            rotation_noise_deg: 18.0,
            translation_noise_m: 0.1,
            semantic_weight: 0.1,
            descriptor_weight: 0.01,
            descriptor_margin: 0.5,
            descriptor_samples: 256,
            hard_negatives: 0,
            descriptor_hinge: Hinge::Squared,
            descriptor_temperature: default_descriptor_temperature(),
            checkpoint_every: 100,
            lr_drop_at: None,
            lr_drop_factor: default_lr_drop_factor(),
            observation: Observation::Full,
            stage: Stage::Completion,
            teacher: None,
            pull_weight: 0.0,
            confidence_weight: 0.0,
            observed_to_completed: 0.0,
            observed_negatives: false,
        }
    }
}
