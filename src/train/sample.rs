//! A training sample (a view as observed, with the other view warped in) and the descriptor loss's correspondences between two samples.

use super::*;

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
    pub(crate) fn input(&self, name: &str, ground_truth: bool) -> &[f32] {
        match (ground_truth, &self.ground_truth) {
            (true, Some(g)) => &g[name],
            _ => &self.inputs[name],
        }
    }
}

pub use crate::net::complete::ground_truth_input;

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

pub(super) fn stack(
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
pub(super) const CROSS_TRIES: usize = 8;

/// Hard negatives are drawn at least this far (m) from the true partner's surface point.
pub(crate) const HARD_NEGATIVE_MIN_M: f32 = 0.3;

/// The observed-to-completed draws of [`correspondences`]: both scans' observed masks, the
/// share of positives drawn that way, and whether their negatives come from B's observed
/// pixels.
#[derive(Clone, Copy)]
pub(super) struct Cross<'a> {
    pub(super) observed_a: &'a [u8],
    pub(super) observed_b: &'a [u8],
    pub(super) share: f64,
    pub(super) observed_negatives: bool,
}

/// Per-pair descriptor correspondences: pixels of A, their nearest surface point in B (within
/// 0.08 m: positives), and random pixels of B (negatives: one per positive, or `hard` per
/// positive drawn away from the partner, see `TrainOptions::hard_negatives`). With `cross`
/// (A's and B's observed masks and a share), that share of the draws takes a pixel A observed
/// and keeps it only if B did not observe its partner (a few tries, then an ordinary draw).
pub(super) fn correspondences(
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
