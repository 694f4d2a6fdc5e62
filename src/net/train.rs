//! Training the completion network on synthetic rooms (DESIGN.md §4, "Losses and training"):
//! L1 on colour, normal and depth, 0.1 x cross-entropy on semantics, 0.01 x the contrastive
//! descriptor loss, over pixels with ground-truth depth. Each batch holds pairs of views of one
//! room; a pair sample sees the other view warped into its cube map by the ground-truth pose
//! perturbed (rotation angle ~ N(0, 18°), translation N(0, 0.1 m) per axis), an alone sample
//! sees nothing there. Adam (lr 2e-4, betas 0.5 / 0.999, optionally a tenth of that after a
//! given step; `adam.rs`) keeps named moments, so that a checkpoint is one safetensors file
//! (weights, moments, step, generator state) written atomically, and resuming from it
//! continues exactly.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::adam::{Adam, AdamVar};
use super::candle::{CandleNet, net_err};
use super::complete::{NetInput, Planes, planes};
use super::spec::{DEPTH_UNIT_M, ModelSpec, NetConfig};
use crate::error::{Error, Result};
use crate::geom::Pose;
use crate::gpu::Compute;
use crate::rng::Rng;
use crate::scan::Scan;
use crate::synth::View;
use crate::synth::dataset::{Manifest, Split, read_view, rooms_in_split};
use crate::synth::observe::Observation;
use crate::warp::warp_scan;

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

/// The network's inputs and targets for one view, channels-first.
pub struct Sample {
    /// The network's input planes by name.
    pub inputs: HashMap<String, Vec<f32>>,
    /// Ground-truth RGB planes.
    pub rgb: Vec<f32>,
    /// Ground-truth normal planes (camera frame).
    pub normal: Vec<f32>,
    /// Ground-truth depth, metres (0 = none).
    pub depth: Vec<f32>,
    /// Class index per pixel, 255 = none.
    pub semantic: Vec<u32>,
    /// 1 where there is ground-truth depth (the pixels the losses count).
    pub valid: Vec<f32>,
    /// The whole ground-truth panorama as network input: the descriptor stage's input, and
    /// the teacher's when a completion run has one (set by the trainer).
    pub ground_truth: Option<HashMap<String, Vec<f32>>>,
    /// 1 where the sample's own scan observed the pixel.
    pub observed: Vec<u8>,
}

impl Sample {
    /// One input plane: of the ground truth when asked and there is one, else as observed.
    fn input(&self, name: &str, ground_truth: bool) -> &[f32] {
        match (ground_truth, &self.ground_truth) {
            (true, Some(g)) => &g[name],
            _ => &self.inputs[name],
        }
    }
}

pub use super::complete::ground_truth_input;

/// Descriptor-loss correspondences of one pair: the two samples' batch indices, pixels of A,
/// their positives in B and random negatives in B.
pub(crate) struct PairCorrespondences {
    pub sample_a: usize,
    pub sample_b: usize,
    pub pixels_a: Vec<u32>,
    pub pixels_b: Vec<u32>,
    pub negatives: Vec<u32>,
}

/// One training sample: `view` as `observation` sees it, and optionally `other`'s observation
/// warped in by `other_to_view`. A drawn sensor that sees nothing falls back to the whole face.
pub fn make_sample(
    view: &View,
    other: Option<(&View, &Pose)>,
    observation: Observation,
    rng: &mut Rng,
) -> Result<Sample> {
    let mut observe = |v: &View| {
        let source = PathBuf::from("synthetic view");
        observation
            .observe(v, rng, source.clone())
            .unwrap_or_else(|_| Scan::from_view(v, None, source))
    };
    let own = observe(view);
    let warped = match other {
        None => None,
        Some((o, pose)) => Some(warp_scan(Compute::Cpu, &observe(o), pose, view.size)?),
    };
    let inputs = NetInput {
        own: Planes::of_scan(&own),
        warped: warped.as_ref().map(Planes::of_warped),
    }
    .named()?;
    Ok(Sample {
        inputs,
        rgb: planes(
            &view
                .color
                .iter()
                .map(|c| c.map(|v| v as f32 / 255.0))
                .collect::<Vec<_>>(),
        ),
        normal: planes(&view.normal),
        depth: view.depth.clone(),
        semantic: view.semantic.iter().map(|&c| c as u32).collect(),
        valid: view.depth.iter().map(|d| (*d > 0.0) as u8 as f32).collect(),
        ground_truth: None,
        observed: own.mask.clone(),
    })
}

/// A rotation by an angle ~ N(0, sigma) about a random axis and a translation ~ N(0, sigma_t).
pub fn perturbation(rng: &mut Rng, rotation_deg: f64, translation_m: f64) -> Pose {
    let axis = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal());
    let t = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * translation_m;
    Pose::from_axis_angle(axis, (rng.normal() * rotation_deg).to_radians(), t)
}

fn stack(
    samples: &[Sample],
    get: impl Fn(&Sample) -> &[f32],
    channels: usize,
    hw: (usize, usize),
    device: &Device,
) -> Result<Tensor> {
    let data: Vec<f32> = samples
        .iter()
        .flat_map(|s| get(s).iter().copied())
        .collect();
    Tensor::from_vec(data, (samples.len(), channels, hw.0, hw.1), device).map_err(net_err)
}

/// Draws of an observed pixel of A per observed-to-completed positive before an ordinary draw.
const CROSS_TRIES: usize = 8;

/// Hard negatives are drawn at least this far (m) from the true partner's surface point.
pub(crate) const HARD_NEGATIVE_MIN_M: f32 = 0.3;

/// The observed-to-completed draws of [`correspondences`]: both scans' observed masks, the
/// share of positives drawn that way, and whether their negatives come from B's observed
/// pixels.
#[derive(Clone, Copy)]
struct Cross<'a> {
    observed_a: &'a [u8],
    observed_b: &'a [u8],
    share: f64,
    observed_negatives: bool,
}

/// Per-pair descriptor correspondences: pixels of A, their nearest surface point in B (within
/// 0.08 m: positives), and random pixels of B (negatives: one per positive, or `hard` per
/// positive drawn away from the partner, see `TrainOptions::hard_negatives`). With `cross`
/// (A's and B's observed masks and a share), that share of the draws takes a pixel A observed
/// and keeps it only if B did not observe its partner (a few tries, then an ordinary draw).
fn correspondences(
    a: &View,
    b: &View,
    count: usize,
    hard: usize,
    cross: Option<Cross>,
    rng: &mut Rng,
) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    let pts_b: Vec<[f32; 3]> = b.surface.clone();
    let valid_b: Vec<usize> = (0..b.depth.len()).filter(|&i| b.depth[i] > 0.0).collect();
    let cloud: Vec<[f32; 3]> = valid_b.iter().map(|&i| pts_b[i]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&cloud);
    let valid_a: Vec<usize> = (0..a.depth.len()).filter(|&i| a.depth[i] > 0.0).collect();
    let (mut ia, mut ib, mut neg) = (Vec::new(), Vec::new(), Vec::new());
    if valid_a.is_empty() || valid_b.is_empty() {
        return (ia, ib, neg);
    }
    let observed = |valid: &[usize], mask: &[u8]| -> Vec<usize> {
        valid.iter().copied().filter(|&i| mask[i] == 1).collect()
    };
    let observed_a = match &cross {
        Some(c) => observed(&valid_a, c.observed_a),
        None => Vec::new(),
    };
    // B's observed pixels: the negatives of observed-to-completed positives with
    // `observed_negatives`.
    let observed_b = match &cross {
        Some(c) if c.observed_negatives => observed(&valid_b, c.observed_b),
        _ => Vec::new(),
    };
    let partner_of = |i: usize| {
        let nn = tree.nearest_one::<SquaredEuclidean>(&a.surface[i]);
        (nn.distance <= 0.08 * 0.08).then(|| valid_b[nn.item as usize])
    };
    for _ in 0..count {
        let mut drawn = None;
        if let Some(c) = &cross
            && !observed_a.is_empty()
            && rng.f64() < c.share
        {
            for _ in 0..CROSS_TRIES {
                let i = observed_a[rng.below(observed_a.len())];
                if let Some(j) = partner_of(i).filter(|&j| c.observed_b[j] == 0) {
                    drawn = Some((i, Some(j)));
                    break;
                }
            }
        }
        // Observed-to-completed positives compete with B's observed pixels, where such a
        // query's nearest descriptor mostly lies: their negatives come from there.
        let pool = match drawn {
            Some(_) if !observed_b.is_empty() => &observed_b,
            _ => &valid_b,
        };
        let (i, partner) = drawn.unwrap_or_else(|| {
            let i = valid_a[rng.below(valid_a.len())];
            (i, partner_of(i))
        });
        if let Some(partner) = partner {
            ia.push(i as u32);
            ib.push(partner as u32);
            if hard == 0 {
                neg.push(pool[rng.below(pool.len())] as u32);
                continue;
            }
            let far = |j: usize| {
                let (p, q) = (pts_b[j], pts_b[partner]);
                let d2: f32 = (0..3).map(|k| (p[k] - q[k]) * (p[k] - q[k])).sum();
                d2 >= HARD_NEGATIVE_MIN_M * HARD_NEGATIVE_MIN_M
            };
            for _ in 0..hard {
                // A few tries for a far pixel; a room too small for one keeps the last draw.
                let mut j = pool[rng.below(pool.len())];
                for _ in 0..8 {
                    if far(j) {
                        break;
                    }
                    j = pool[rng.below(pool.len())];
                }
                neg.push(j as u32);
            }
        }
    }
    (ia, ib, neg)
}

/// The descriptor loss of one pair's positives: `xa`, `xb` the descriptors of A's pixels and of
/// their partners (dim x n), `xn` those of the k negatives per positive (dim x n·k, each
/// positive's k together).
fn descriptor_term(xa: &Tensor, xb: &Tensor, xn: &Tensor, opts: &TrainOptions) -> Result<Tensor> {
    let e = net_err;
    let (dim, n) = xa.dims2().map_err(e)?;
    // Squared distance of each positive pair.
    let dpos = (xa - xb).map_err(e)?.sqr().map_err(e)?.sum(0).map_err(e)?;
    // Squared distances to each positive's k negatives (k = 1: the one).
    let k = xn.dims2().map_err(e)?.1 / n;
    let dneg = xn
        .reshape((dim, n, k))
        .map_err(e)?
        .broadcast_sub(&xa.unsqueeze(2).map_err(e)?)
        .map_err(e)?
        .sqr()
        .map_err(e)?
        .sum(0)
        .map_err(e)?;
    Ok(match opts.descriptor_hinge {
        Hinge::Softmax => {
            let logits = Tensor::cat(&[&dpos.unsqueeze(1).map_err(e)?, &dneg], 1)
                .map_err(e)?
                .affine(-1.0 / opts.descriptor_temperature, 0.0)
                .map_err(e)?;
            candle_nn::ops::log_softmax(&logits, 1)
                .map_err(e)?
                .narrow(1, 0, 1)
                .map_err(e)?
                .mean_all()
                .map_err(e)?
                .neg()
                .map_err(e)?
        }
        hinge => {
            let pos = dpos.mean_all().map_err(e)?;
            // The hardest of the k negatives.
            let dneg = dneg.min(1).map_err(e)?;
            let dneg = match hinge {
                // The small offset keeps the root's gradient finite where a negative
                // coincides.
                Hinge::Distance => dneg.affine(1.0, 1e-6).map_err(e)?.sqrt().map_err(e)?,
                _ => dneg,
            };
            let hinge = dneg
                .affine(-1.0, opts.descriptor_margin)
                .map_err(e)?
                .relu()
                .map_err(e)?
                .mean_all()
                .map_err(e)?;
            (pos + hinge).map_err(e)?
        }
    })
}

/// The loss terms a step reports, in this order.
pub const LOSS_TERMS: [&str; 7] = [
    "rgb",
    "normal",
    "depth",
    "semantic",
    "descriptor",
    "pull",
    "confidence",
];

/// The losses of one batch: the total as a tensor and each of [`LOSS_TERMS`]. `teacher` holds
/// the teacher's descriptors of each sample's ground truth (B x dim x s x 4s), if any.
fn losses(
    pred: &Tensor,
    teacher: Option<&Tensor>,
    batch: &[Sample],
    corr: &[PairCorrespondences],
    opts: &TrainOptions,
    device: &Device,
) -> Result<(Tensor, [f64; 7])> {
    let (b, _, h, w) = pred.dims4().map_err(net_err)?;
    let hw = (h, w);
    let e = net_err;
    let valid = stack(batch, |s| &s.valid, 1, hw, device)?;
    let count = valid
        .sum_all()
        .map_err(e)?
        .to_scalar::<f32>()
        .map_err(e)?
        .max(1.0) as f64;
    // One fused op (the composed sub, abs, mask and sum give the same gradient).
    let l1 = |lo: usize, n: usize, target: Tensor| -> Result<Tensor> {
        let p = pred.narrow(1, lo, n).map_err(e)?;
        super::cpu_ops::l1_sum(&p, &target, Some(&valid))
            .map_err(e)?
            .affine(1.0 / (count * n as f64), 0.0)
            .map_err(e)
    };
    let l_rgb = l1(0, 3, stack(batch, |s| &s.rgb, 3, hw, device)?)?;
    let l_n = l1(3, 3, stack(batch, |s| &s.normal, 3, hw, device)?)?;
    // Depth in the network's unit; the loss stays in metres.
    let depth: Vec<f32> = batch
        .iter()
        .flat_map(|s| s.depth.iter().map(|d| d / DEPTH_UNIT_M))
        .collect();
    let depth = Tensor::from_vec(depth, (b, 1, h, w), device).map_err(e)?;
    let l_d = l1(6, 1, depth.clone())?
        .affine(DEPTH_UNIT_M as f64, 0.0)
        .map_err(e)?;
    // The confidence head learns the depth head's own error (in depth units), which it must
    // not change: the target is detached.
    let l_c = match opts.config.confidence_channel() {
        Some(k) => {
            let error = (pred.narrow(1, 6, 1).map_err(e)? - &depth)
                .map_err(e)?
                .abs()
                .map_err(e)?
                .detach();
            l1(k, 1, error)?
        }
        None => Tensor::zeros((), DType::F32, device).map_err(e)?,
    };
    let classes = opts.config.classes;
    let logits = pred
        .narrow(1, 7, classes)
        .map_err(e)?
        .permute((0, 2, 3, 1))
        .map_err(e)?
        .reshape((b * h * w, classes))
        .map_err(e)?;
    let sem: Vec<u32> = batch
        .iter()
        .flat_map(|s| s.semantic.iter().map(|&c| if c == 255 { 0 } else { c }))
        .collect();
    let sem_w: Vec<f32> = batch
        .iter()
        .flat_map(|s| s.semantic.iter().map(|&c| (c != 255) as u8 as f32))
        .collect();
    let sem_n = sem_w.iter().sum::<f32>().max(1.0) as f64;
    let target = Tensor::from_vec(sem, (b * h * w, 1), device).map_err(e)?;
    let weight = Tensor::from_vec(sem_w, (b * h * w, 1), device).map_err(e)?;
    let logp = candle_nn::ops::log_softmax(&logits, 1).map_err(e)?;
    let l_s = logp
        .gather(&target, 1)
        .map_err(e)?
        .broadcast_mul(&weight)
        .map_err(e)?
        .sum_all()
        .map_err(e)?
        .affine(-1.0 / sem_n, 0.0)
        .map_err(e)?;
    let dim = opts.config.descriptor_dim;
    let f = pred
        .narrow(1, opts.config.descriptor_channel(), dim)
        .map_err(e)?;
    let mut l_f = Tensor::zeros((), DType::F32, device).map_err(e)?;
    for PairCorrespondences {
        sample_a: ia,
        sample_b: ib,
        pixels_a: pa,
        pixels_b: pb,
        negatives: neg,
    } in corr
    {
        if pa.is_empty() {
            continue;
        }
        let fa = f.get(*ia).map_err(e)?.reshape((dim, h * w)).map_err(e)?;
        let fb = f.get(*ib).map_err(e)?.reshape((dim, h * w)).map_err(e)?;
        let idx = |v: &Vec<u32>| Tensor::from_vec(v.clone(), v.len(), device).map_err(e);
        let (xa, xb) = (
            fa.index_select(&idx(pa)?, 1).map_err(e)?,
            fb.index_select(&idx(pb)?, 1).map_err(e)?,
        );
        let xn = fb.index_select(&idx(neg)?, 1).map_err(e)?;
        let term = descriptor_term(&xa, &xb, &xn, opts)?;
        l_f = (l_f + term.affine(1.0 / corr.len() as f64, 0.0).map_err(e)?).map_err(e)?;
    }
    // Squared L2 to the teacher's descriptors, per pixel with depth.
    let l_p = match teacher {
        Some(t) => (&f - t)
            .map_err(e)?
            .sqr()
            .map_err(e)?
            .sum_keepdim(1)
            .map_err(e)?
            .broadcast_mul(&valid)
            .map_err(e)?
            .sum_all()
            .map_err(e)?
            .affine(1.0 / count, 0.0)
            .map_err(e)?,
        None => Tensor::zeros((), DType::F32, device).map_err(e)?,
    };
    let total = match opts.stage {
        Stage::Descriptor => l_f.clone(),
        Stage::Completion => {
            let mut total = ((&l_rgb + &l_n).map_err(e)? + &l_d).map_err(e)?;
            for (term, weight) in [
                (&l_s, opts.semantic_weight),
                (&l_f, opts.descriptor_weight),
                (&l_p, opts.pull_weight),
                (&l_c, opts.confidence_weight),
            ] {
                total = (total + term.affine(weight, 0.0).map_err(e)?).map_err(e)?;
            }
            total
        }
    };
    let scalar = |t: &Tensor| t.to_scalar::<f32>().map(|v| v as f64).map_err(e);
    Ok((
        total,
        [
            scalar(&l_rgb)?,
            scalar(&l_n)?,
            scalar(&l_d)?,
            scalar(&l_s)?,
            scalar(&l_f)?,
            scalar(&l_p)?,
            scalar(&l_c)?,
        ],
    ))
}

/// A training run's state.
pub struct Trainer {
    /// The run's options.
    pub opts: TrainOptions,
    /// The network being trained.
    pub net: CandleNet,
    adam: Adam,
    /// Steps taken.
    pub step: usize,
    rng: Rng,
    rooms: Vec<(PathBuf, Manifest)>,
    device: Device,
    /// The descriptor-stage network a completion run pulls towards.
    teacher: Option<CandleNet>,
}

impl Trainer {
    /// A fresh run on the train split of `data`, from `opts.seed`'s initialisation.
    pub fn new(opts: TrainOptions, data: &Path) -> Result<Trainer> {
        let device = Device::Cpu;
        let spec = ModelSpec::new(opts.config)?;
        let mut net = CandleNet::init(spec, &device, opts.seed)?;
        let rooms = rooms_in_split(data, Split::Train)?;
        for (dir, m) in &rooms {
            let problem = if m.face_size != opts.config.face {
                format!(
                    "has {}-pixel faces; the network's configuration is for {}",
                    m.face_size, opts.config.face
                )
            } else if m.views.len() < 2 {
                format!(
                    "lists {} view; training pairs two views of a room",
                    m.views.len()
                )
            } else {
                continue;
            };
            return Err(Error::bad_file(dir.join("manifest.json"), problem));
        }
        let teacher = match &opts.teacher {
            Some(path) => {
                // The teacher's own optional parts are read from its file.
                let config = NetConfig {
                    confidence: false,
                    descriptor_skips: false,
                    ..opts.config
                };
                Some(CandleNet::load(ModelSpec::new(config)?, path, &device)?)
            }
            None => None,
        };
        // The parameters become Adam's variables.
        let adam = Adam::new(&mut net, opts.beta1, opts.beta2)?;
        Ok(Trainer {
            rng: Rng::new(opts.seed ^ 0x7A11),
            opts,
            adam,
            net,
            step: 0,
            rooms,
            device,
            teacher,
        })
    }

    fn batch(&mut self) -> Result<(Vec<Sample>, Vec<PairCorrespondences>)> {
        let mut samples = Vec::new();
        let mut corr = Vec::new();
        for _ in 0..self.opts.pairs_per_batch {
            let (dir, m) = &self.rooms[self.rng.below(self.rooms.len())];
            let a = self.rng.below(m.views.len());
            let b = (a + 1 + self.rng.below(m.views.len() - 1)) % m.views.len();
            let (va, vb) = (read_view(dir, m, a)?, read_view(dir, m, b)?);
            let (ma, mb) = (m.views[a].camera_to_room, m.views[b].camera_to_room);
            for (own, other, to_own) in [
                (&va, &vb, Pose::between_cameras(&mb, &ma)),
                (&vb, &va, Pose::between_cameras(&ma, &mb)),
            ] {
                let paired = self.rng.f64() < self.opts.pair_fraction;
                let noisy = perturbation(
                    &mut self.rng,
                    self.opts.rotation_noise_deg,
                    self.opts.translation_noise_m,
                )
                .compose(&to_own);
                let mut sample = make_sample(
                    own,
                    paired.then_some((other, &noisy)),
                    self.opts.observation,
                    &mut self.rng,
                )?;
                if self.opts.stage == Stage::Descriptor || self.teacher.is_some() {
                    sample.ground_truth = Some(ground_truth_input(own)?);
                }
                samples.push(sample);
            }
            let n = samples.len();
            let share = self.opts.observed_to_completed;
            let cross = (share > 0.0).then(|| Cross {
                observed_a: &samples[n - 2].observed[..],
                observed_b: &samples[n - 1].observed[..],
                share,
                observed_negatives: self.opts.observed_negatives,
            });
            let (pa, pb, neg) = correspondences(
                &va,
                &vb,
                self.opts.descriptor_samples,
                self.opts.hard_negatives,
                cross,
                &mut self.rng,
            );
            corr.push(PairCorrespondences {
                sample_a: samples.len() - 2,
                sample_b: samples.len() - 1,
                pixels_a: pa,
                pixels_b: pb,
                negatives: neg,
            });
        }
        Ok((samples, corr))
    }

    /// One optimisation step; returns the loss terms ([`LOSS_TERMS`]) and the total.
    pub fn step(&mut self) -> Result<([f64; 7], f64)> {
        let (samples, corr) = self.batch()?;
        let hw = (
            self.opts.config.face as usize,
            4 * self.opts.config.face as usize,
        );
        let stacked = |ground_truth: bool| -> Result<HashMap<String, Tensor>> {
            let mut inputs = HashMap::new();
            for (name, channels) in self.net.spec.inputs.clone() {
                let plane = stack(
                    &samples,
                    |s| s.input(&name, ground_truth),
                    channels,
                    hw,
                    &self.device,
                )?;
                inputs.insert(name.clone(), plane);
            }
            Ok(inputs)
        };
        let pred = self
            .net
            .forward(&stacked(self.opts.stage == Stage::Descriptor)?)?;
        let teacher = match &self.teacher {
            Some(t) => {
                let c = t.spec.config;
                Some(
                    t.forward(&stacked(true)?)?
                        .narrow(1, c.descriptor_channel(), c.descriptor_dim)
                        .map_err(net_err)?
                        .detach(),
                )
            }
            None => None,
        };
        let (total, parts) = losses(
            &pred,
            teacher.as_ref(),
            &samples,
            &corr,
            &self.opts,
            &self.device,
        )?;
        let grads = total.backward().map_err(net_err)?;
        self.step += 1;
        let lr = match self.opts.lr_drop_at {
            Some(at) if self.step > at => self.opts.lr * self.opts.lr_drop_factor,
            _ => self.opts.lr,
        };
        self.adam.step(&grads, self.step, lr)?;
        let total = total.to_scalar::<f32>().map_err(net_err)? as f64;
        Ok((parts, total))
    }

    /// Writes weights, Adam moments, step and generator state into one file, atomically.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for AdamVar { name, param, m, v } in &self.adam.vars {
            all.insert(name.clone(), param.as_tensor().clone());
            all.insert(format!("adam.m.{name}"), m.as_tensor().clone());
            all.insert(format!("adam.v.{name}"), v.as_tensor().clone());
        }
        let state = self.rng.state();
        let meta = vec![self.step as u32, state as u32, (state >> 32) as u32];
        all.insert(
            "meta.step_rng".into(),
            Tensor::from_vec(meta, 3, &self.device).map_err(net_err)?,
        );
        crate::files::write_atomic(path, |tmp| {
            candle_core::safetensors::save(&all, tmp)
                .map_err(|e| Error::bad_file(path, e.to_string()))
        })
    }

    /// Continues from a checkpoint written by [`Trainer::save_checkpoint`].
    pub fn resume(opts: TrainOptions, data: &Path, path: &Path) -> Result<Trainer> {
        let mut t = Trainer::new(opts, data)?;
        let loaded = super::candle::read_tensors(path, &t.device)?;
        let get = |k: &str| {
            loaded
                .get(k)
                .ok_or_else(|| Error::bad_file(path, format!("checkpoint has no tensor {k}")))
        };
        for AdamVar { name, param, m, v } in &t.adam.vars {
            for (var, key) in [
                (param, name.clone()),
                (m, format!("adam.m.{name}")),
                (v, format!("adam.v.{name}")),
            ] {
                let src = get(&key)?;
                if src.dims() != var.as_tensor().dims() {
                    return Err(Error::bad_file(
                        path,
                        format!(
                            "tensor {key} has shape {:?}, expected {:?}",
                            src.dims(),
                            var.as_tensor().dims()
                        ),
                    ));
                }
                let value = super::candle::checked_parameter(path, &key, src)?;
                var.set(&value).map_err(net_err)?;
            }
        }
        let meta = get("meta.step_rng")?;
        let meta: Vec<u32> = match (meta.dtype(), meta.dims()) {
            (DType::U32, [3]) => meta.to_vec1().map_err(net_err)?,
            (dtype, dims) => {
                return Err(Error::bad_file(
                    path,
                    format!("meta.step_rng is {dtype:?} {dims:?}; a checkpoint has 3 u32 values"),
                ));
            }
        };
        t.step = meta[0] as usize;
        t.rng = Rng::from_state(meta[1] as u64 | (meta[2] as u64) << 32);
        Ok(t)
    }

    /// Replaces the parameters by those of a weights file of the same network (f32 or f16),
    /// keeping Adam's moments at zero: the start of a fine-tuning run. Optional parts the file's
    /// network lacks keep their initialisation where this one gains them: a confidence head,
    /// and the descriptor head when it gains skips (its shapes change).
    pub(crate) fn load_weights(&mut self, path: &Path) -> Result<()> {
        let loaded = super::candle::read_tensors(path, &self.device)?;
        // The file's own network: this one with the optional parts the file has (this one
        // itself when no variant fits, so that every parameter is then required); and the
        // network without optional parts, whose parameters the file must always have.
        let in_file =
            super::candle::optional_parts_of(self.net.spec.clone(), &loaded)?.parameters();
        let base = ModelSpec::new(NetConfig {
            confidence: false,
            descriptor_skips: false,
            ..self.opts.config
        })?
        .parameters();
        let has = |params: &[(String, Vec<usize>)], name: &str, shape: &[usize]| {
            params
                .iter()
                .any(|(n, s)| n == name && s.as_slice() == shape)
        };
        for AdamVar { name, param: p, .. } in &self.adam.vars {
            // A parameter of an optional part this network gains over the file's (a
            // confidence head, reshaped descriptor skips) keeps its initialisation.
            let shape = p.as_tensor().dims();
            if !has(&in_file, name, shape) && !has(&base, name, shape) {
                continue;
            }
            let src = loaded
                .get(name)
                .ok_or_else(|| Error::bad_file(path, format!("has no tensor {name}")))?;
            if src.dims() != p.as_tensor().dims() {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "tensor {name} has shape {:?}, expected {:?}",
                        src.dims(),
                        p.as_tensor().dims()
                    ),
                ));
            }
            p.set(&super::candle::checked_parameter(path, name, src)?)
                .map_err(net_err)?;
        }
        Ok(())
    }

    /// The trained weights alone (what ships), as safetensors.
    pub(crate) fn save_weights(&self, path: &Path) -> Result<()> {
        self.net.save(path)
    }
}

/// Where and how [`run`] trains.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Checkpoints, weights, `options.json` and `train.log` go here.
    pub out: PathBuf,
    /// Continue from `out/checkpoint.safetensors`.
    pub resume: bool,
    /// Start a new run from these weights instead of a random initialisation (fine-tuning).
    pub init: Option<PathBuf>,
    /// Validate on the val split every this many steps (0 = never).
    pub validate_every: usize,
    /// Views of the val split used for validation.
    pub validate_views: usize,
}

/// What [`run`] reports as it goes.
pub enum RunEvent {
    /// The run begins.
    Started {
        /// The network's parameter count.
        parameters: usize,
        /// The step it starts from (above 0 when resumed).
        first_step: usize,
    },
    /// A step was taken.
    Step {
        /// Steps taken so far.
        step: usize,
        /// That step's total loss.
        loss: f64,
        /// Samples per second since the run began.
        rate: f64,
    },
    /// A line for the person watching (validation results, a fallback taken).
    Note(String),
}

/// A whole training run: every step logged to `train.log`, checkpoints and weights (f32 and
/// f16) written atomically every `checkpoint_every` steps and at the end, validation against
/// the nearest-column baseline every `validate_every` steps.
pub fn run(
    opts: TrainOptions,
    data: &Path,
    run: &RunOptions,
    mut report: impl FnMut(RunEvent),
) -> Result<Trainer> {
    use super::complete::Completer;
    use crate::eval::completion::{evaluate, evaluation_views};
    use std::io::Write;
    opts.check()?;
    let out = &run.out;
    crate::files::create_out_dir(out)?;
    let checkpoint = out.join("checkpoint.safetensors");
    let mut trainer = if run.resume {
        Trainer::resume(opts.clone(), data, &checkpoint)?
    } else {
        let mut t = Trainer::new(opts.clone(), data)?;
        if let Some(init) = &run.init {
            t.load_weights(init)?;
        }
        t
    };
    crate::files::write_json(&out.join("options.json"), &opts, "training options")?;
    report(RunEvent::Started {
        parameters: trainer.net.spec.parameter_count(),
        first_step: trainer.step,
    });
    let log_path = out.join("train.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| Error::io(&log_path, e))?;
    let val_views = match run.validate_every {
        0 => Vec::new(),
        _ => match evaluation_views(data, Split::Val, run.validate_views) {
            Ok(v) => v,
            Err(e) => {
                report(RunEvent::Note(format!("{e}; training without validation")));
                Vec::new()
            }
        },
    };
    // Completion errors say nothing of a descriptor-stage network.
    let validate_every = if val_views.is_empty() || opts.stage == Stage::Descriptor {
        0
    } else {
        run.validate_every
    };
    let start = std::time::Instant::now();
    let first = trainer.step;
    let samples = 2.0 * opts.pairs_per_batch as f64;
    while trainer.step < opts.steps {
        let (parts, total) = trainer.step()?;
        // A diverged run stops before it overwrites the last good checkpoint.
        if !total.is_finite() {
            return Err(Error::BadInput(format!(
                "training diverged: the loss is {total} at step {}; {} holds the last good state",
                trainer.step,
                checkpoint.display()
            )));
        }
        let rate = samples * (trainer.step - first) as f64 / start.elapsed().as_secs_f64();
        report(RunEvent::Step {
            step: trainer.step,
            loss: total,
            rate,
        });
        let terms: String = LOSS_TERMS
            .iter()
            .zip(parts)
            .map(|(name, v)| format!(" {name} {v:.5}"))
            .collect();
        let _ = writeln!(
            log,
            "step {} loss {total:.5}{terms} samples/s {rate:.2}",
            trainer.step
        );
        if trainer.step % opts.checkpoint_every == 0 || trainer.step == opts.steps {
            trainer.save_checkpoint(&checkpoint)?;
            trainer.save_weights(&out.join("weights.safetensors"))?;
            trainer.net.save_f16(&out.join("weights-f16.safetensors"))?;
        }
        if validate_every > 0 && (trainer.step % validate_every == 0 || trainer.step == opts.steps)
        {
            // The whole face always; a sensor window too when training sees windows.
            let mut observations = vec![Observation::Full];
            if opts.observation != Observation::Full {
                observations.push(Observation::Kinect);
            }
            for observation in observations {
                let (model, baseline) = evaluate(
                    &Completer::candle(&trainer.net),
                    &val_views,
                    observation,
                    |_| {},
                )?;
                let line = format!(
                    "validation step {} observation {observation:?} views {} depth_l1 {:.4} (nearest-column {:.4}, {:.1}% below) normal_deg {:.2} ({:.2}) semantic_acc {:.1} ({:.1})",
                    trainer.step,
                    model.views,
                    model.depth_l1(),
                    baseline.depth_l1(),
                    100.0 * (1.0 - model.depth_l1() / baseline.depth_l1()),
                    model.normal_mean_deg(),
                    baseline.normal_mean_deg(),
                    model.semantic_accuracy(),
                    baseline.semantic_accuracy()
                );
                let _ = writeln!(log, "{line}");
                report(RunEvent::Note(line));
            }
        }
    }
    Ok(trainer)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every form of the descriptor loss against the same loss written out in plain Rust, on
    /// fresh random descriptors.
    #[test]
    fn the_descriptor_term_is_each_hinge_and_the_softmax_written_out() {
        let (dim, n, k) = (5, 7, 3);
        let (mut rng, seed) = Rng::for_test(concat!(module_path!(), ":", line!()));
        eprintln!("RELPOSE_TEST_SEED={seed}");
        let mut draw =
            |len: usize| -> Vec<f32> { (0..len).map(|_| (rng.f64() * 2.0 - 1.0) as f32).collect() };
        let (a, b, neg) = (draw(dim * n), draw(dim * n), draw(dim * n * k));
        let t = |v: &[f32], cols: usize| {
            Tensor::from_vec(v.to_vec(), (dim, cols), &Device::Cpu).unwrap()
        };
        let d2 = |x: &[f32], i: usize, y: &[f32], j: usize, cols_y: usize| -> f64 {
            (0..dim)
                .map(|c| (x[c * n + i] - y[c * cols_y + j]) as f64)
                .map(|d| d * d)
                .sum()
        };
        let mut opts = TrainOptions::new(NetConfig::small());
        opts.descriptor_margin = 0.8;
        opts.descriptor_temperature = 0.3;
        for hinge in [Hinge::Squared, Hinge::Distance, Hinge::Softmax] {
            opts.descriptor_hinge = hinge;
            let got = descriptor_term(&t(&a, n), &t(&b, n), &t(&neg, n * k), &opts)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64;
            let mut want = 0.0;
            for p in 0..n {
                let pos = d2(&a, p, &b, p, n);
                let negs: Vec<f64> = (0..k).map(|j| d2(&a, p, &neg, p * k + j, n * k)).collect();
                want += match hinge {
                    Hinge::Softmax => {
                        let t = opts.descriptor_temperature;
                        let sum: f64 = std::iter::once(pos)
                            .chain(negs.iter().copied())
                            .map(|d| (-d / t).exp())
                            .sum();
                        pos / t + sum.ln()
                    }
                    _ => {
                        let hardest = negs.iter().copied().fold(f64::INFINITY, f64::min);
                        let d = if hinge == Hinge::Distance {
                            (hardest + 1e-6).sqrt()
                        } else {
                            hardest
                        };
                        pos + (opts.descriptor_margin - d).max(0.0)
                    }
                } / n as f64;
            }
            assert!(
                (got - want).abs() < 1e-4 * want.abs().max(1.0),
                "{hinge:?}: {got} against {want}"
            );
        }
    }

    /// Two views of one row of `n` surface points 0.2 m apart, B's shifted by `shift` pixels.
    fn views(n: usize, shift: usize) -> (View, View) {
        let view = |offset: usize| View {
            size: 1,
            color: vec![[0; 3]; n],
            depth: vec![1.0; n],
            normal: vec![[0.0, 0.0, -1.0]; n],
            surface: (0..n)
                .map(|i| [((i + offset) % n) as f32 * 0.2, 0.0, 0.0])
                .collect(),
            instance: vec![1; n],
            semantic: vec![1; n],
        };
        (view(0), view(shift))
    }

    #[test]
    fn observed_to_completed_draws_take_observed_pixels_with_completed_partners() {
        let n = 400;
        let (a, b) = views(n, 7);
        let mut rng = Rng::new(3);
        let mask_a: Vec<u8> = (0..n).map(|_| (rng.f64() < 0.3) as u8).collect();
        let mask_b: Vec<u8> = (0..n).map(|_| (rng.f64() < 0.5) as u8).collect();
        let cross = |i: u32, j: u32| mask_a[i as usize] == 1 && mask_b[j as usize] == 0;
        // The partner is the same surface point: pixel i of A is pixel i - 7 of B.
        let partner = |i: u32| ((i as usize + n - 7) % n) as u32;
        // Draws with observed-to-completed positives at `share`.
        let draw = |count: usize,
                    hard: usize,
                    mask_b: &[u8],
                    share: f64,
                    negatives: bool,
                    rng: &mut Rng| {
            let cross = Cross {
                observed_a: &mask_a,
                observed_b: mask_b,
                share,
                observed_negatives: negatives,
            };
            correspondences(&a, &b, count, hard, Some(cross), rng)
        };
        let (ia, ib, neg) = draw(300, 2, &mask_b, 1.0, false, &mut rng);
        assert_eq!((ia.len(), ib.len(), neg.len()), (300, 300, 600));
        assert!(
            ia.iter()
                .zip(&ib)
                .all(|(&i, &j)| j == partner(i) && cross(i, j))
        );
        // Random negatives fall on B's observed half about half the time; with
        // observed_negatives always (but for the few draws that found no observed-to-completed
        // pair in CROSS_TRIES and fell back to an ordinary one), and still far from the partner.
        let observed_share = |neg: &[u32]| {
            neg.iter().filter(|&&j| mask_b[j as usize] == 1).count() as f64 / neg.len() as f64
        };
        assert!(
            (0.35..0.65).contains(&observed_share(&neg)),
            "{}",
            observed_share(&neg)
        );
        let (ia, ib, neg) = draw(300, 2, &mask_b, 1.0, true, &mut rng);
        assert!(observed_share(&neg) > 0.95, "{}", observed_share(&neg));
        let fell_back = ia.iter().zip(&ib).filter(|(i, j)| !cross(**i, **j)).count();
        assert!(fell_back < 15, "{fell_back}");
        let far =
            |j: u32, p: u32| (b.surface[j as usize][0] - b.surface[p as usize][0]).abs() >= 0.3;
        assert!(
            neg.chunks(2)
                .zip(&ib)
                .all(|(ks, &p)| ks.iter().all(|&j| far(j, p)))
        );
        // About half of the draws at share 0.5; ordinary draws are cross about 0.3 x 0.5.
        let (ia, ib, _) = draw(2000, 0, &mask_b, 0.5, false, &mut rng);
        let share = ia.iter().zip(&ib).filter(|(i, j)| cross(**i, **j)).count() as f64 / 2000.0;
        assert!((0.5..0.7).contains(&share), "cross share {share}");
        let (ia, ib, _) = correspondences(&a, &b, 2000, 0, None, &mut rng);
        let share = ia.iter().zip(&ib).filter(|(i, j)| cross(**i, **j)).count() as f64 / 2000.0;
        assert!(
            (0.08..0.25).contains(&share),
            "ordinary cross share {share}"
        );
        // Where B observed everything, the draws fall back to ordinary ones.
        let all = vec![1u8; n];
        let (ia, ib, _) = draw(100, 0, &all, 1.0, true, &mut rng);
        assert_eq!(ia.len(), 100);
        assert!(ia.iter().zip(&ib).all(|(&i, &j)| j == partner(i)));
        assert!(ia.iter().any(|&i| mask_a[i as usize] == 0));
    }
}
