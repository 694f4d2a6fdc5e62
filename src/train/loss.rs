//! The losses of a batch: depth, normal, colour and semantics on the unobserved pixels, and the descriptor loss.

use super::*;

/// The descriptor loss of one pair's positives: `xa`, `xb` the descriptors of A's pixels and of
/// their partners (dim x n), `xn` those of the k negatives per positive (dim x n·k, each
/// positive's k together).
pub(super) fn descriptor_term(
    xa: &Tensor,
    xb: &Tensor,
    xn: &Tensor,
    opts: &TrainOptions,
) -> Result<Tensor> {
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
pub(super) fn losses(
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
        crate::net::cpu_ops::l1_sum(&p, &target, Some(&valid))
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
