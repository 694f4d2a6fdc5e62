//! GroupNorm fused with LeakyReLU, with its gradient.

use super::*;

/// GroupNorm over (channels of the group, height, width) per sample, affine, then LeakyReLU.
pub(super) struct GroupNormLeaky {
    pub(super) groups: usize,
    pub(super) eps: f64,
    pub(super) slope: f32,
}

/// Partial sums kept apart, so that the f64 sums over a group vectorise instead of waiting on
/// one accumulator per value.
pub(super) const LANES: usize = 8;

/// Σ (x - centre)^p over `v` in f64 (p = 1 or 2), in [`LANES`] partial sums.
#[inline(always)]
pub(super) fn lane_sum(v: &[f32], centre: f64, square: bool) -> f64 {
    #[inline(always)]
    fn term(x: f32, centre: f64, square: bool) -> f64 {
        let d = x as f64 - centre;
        if square { d * d } else { d }
    }
    let mut lanes = [0.0f64; LANES];
    let chunks = v.chunks_exact(LANES);
    let mut tail = 0.0;
    for &x in chunks.remainder() {
        tail += term(x, centre, square);
    }
    for chunk in chunks {
        for l in 0..LANES {
            lanes[l] += term(chunk[l], centre, square);
        }
    }
    lanes.iter().sum::<f64>() + tail
}

crate::simd::simd_dispatch! {
    /// Mean and 1 / standard deviation of one group, in f64. (Compiled for AVX-512 and AVX2 too, chosen
    /// at run time: `crate::simd`.)
    pub(super) fn moments(v: &[f32], eps: f64) -> (f32, f32) {
        let n = v.len() as f64;
        let mean = lane_sum(v, 0.0, false) / n;
        let var = lane_sum(v, mean, true) / n;
        (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
    }
}

/// LeakyReLU's factor for a value: 1 above zero, the slope otherwise. A product with a
/// selected factor (v · 1 is v, to the bit) instead of a branch on the sign, so that the
/// loops over values vectorise.
#[inline(always)]
pub(super) fn leaky_factor(v: f32, slope: f32) -> f32 {
    if v > 0.0 { 1.0 } else { slope }
}

crate::simd::simd_dispatch! {
    /// One channel of GroupNorm + LeakyReLU: `y = leaky(g (x - mean) rstd + b)`. (Compiled
    /// for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    pub(super) fn normalize_leaky(y: &mut [f32], x: &[f32], affine: (f32, f32), moments: (f32, f32), slope: f32) {
        let ((g, b), (mean, rstd)) = (affine, moments);
        for (y, &x) in y.iter_mut().zip(x) {
            let v = g * (x - mean) * rstd + b;
            *y = v * leaky_factor(v, slope);
        }
    }
}

/// Per value of a channel of GroupNorm + LeakyReLU's backward pass: its gradient before the
/// affine map (written to `gx`), and the four addends (gamma's and beta's gradients,
/// Σ g_xhat, Σ g_xhat · xhat).
#[inline(always)]
pub(super) fn value_grad(
    x: f32,
    gy: f32,
    affine: (f32, f32),
    moments: (f32, f32),
    slope: f32,
) -> (f32, [f64; 4]) {
    let ((gam, bet), (mean, rstd)) = (affine, moments);
    let xhat = (x - mean) * rstd;
    let v = gam * xhat + bet;
    let g = gy * leaky_factor(v, slope);
    let g_xhat = g * gam;
    let terms = [
        (g * xhat) as f64,
        g as f64,
        g_xhat as f64,
        (g_xhat * xhat) as f64,
    ];
    (g_xhat, terms)
}

crate::simd::simd_dispatch! {
    /// [`value_grad`] over one channel, its four sums in [`LANES`] partial sums each (the
    /// tail in lane 0). (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    pub(super) fn channel_grad(
        gx: &mut [f32],
        x: &[f32],
        gy: &[f32],
        affine: (f32, f32),
        moments: (f32, f32),
        slope: f32,
    ) -> [[f64; LANES]; 4] {
        let mut lanes = [[0.0f64; LANES]; 4];
        let chunks = gx
            .chunks_exact_mut(LANES)
            .zip(x.chunks_exact(LANES))
            .zip(gy.chunks_exact(LANES));
        for ((gx, x), gy) in chunks {
            for l in 0..LANES {
                let (g, t) = value_grad(x[l], gy[l], affine, moments, slope);
                gx[l] = g;
                for k in 0..4 {
                    lanes[k][l] += t[k];
                }
            }
        }
        let done = x.len() - x.len() % LANES;
        for i in done..x.len() {
            let (g, t) = value_grad(x[i], gy[i], affine, moments, slope);
            gx[i] = g;
            for k in 0..4 {
                lanes[k][0] += t[k];
            }
        }
        lanes
    }
}

impl GroupNormLeaky {
    fn check(&self, c: usize) -> Result<usize> {
        if self.groups == 0 || c % self.groups != 0 {
            bail!(
                "group-norm: {c} channels do not split into {} groups",
                self.groups
            );
        }
        Ok(c / self.groups)
    }
}

impl CustomOp3 for GroupNormLeaky {
    fn name(&self) -> &'static str {
        "group-norm-leaky"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let what = "group-norm";
        let x = f32_slice(s1, l1, what)?;
        let (gamma, beta) = (f32_slice(s2, l2, what)?, f32_slice(s3, l3, what)?);
        let (_, c, h, w) = dims4(l1, what)?;
        let per_group = self.check(c)?;
        if gamma.len() != c || beta.len() != c {
            bail!("{what}: gamma and beta need {c} values");
        }
        let (hw, len) = (h * w, per_group * h * w);
        let mut y = vec![0.0; x.len()];
        y.par_chunks_mut(len)
            .zip(x.par_chunks(len))
            .enumerate()
            .for_each(|(i, (y, x))| {
                let m = moments(x, self.eps);
                let c0 = (i % self.groups) * per_group;
                // A channel at a time, so the inner loop has no division and vectorises.
                for (ch, (y, x)) in (c0..).zip(y.chunks_mut(hw).zip(x.chunks(hw))) {
                    normalize_leaky(y, x, (gamma[ch], beta[ch]), m, self.slope);
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x_t: &Tensor,
        gamma_t: &Tensor,
        beta_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (_, c, h, w) = x_t.dims4()?;
        let per_group = self.check(c)?;
        let (x, gamma, beta, gy) = (
            to_vec(x_t)?,
            to_vec(gamma_t)?,
            to_vec(beta_t)?,
            to_vec(grad)?,
        );
        let (hw, len) = (h * w, per_group * h * w);
        let mut gx = vec![0.0; x.len()];
        // Per group: the gamma and beta gradients of its channels.
        let partial: Vec<(usize, Vec<f64>, Vec<f64>)> = gx
            .par_chunks_mut(len)
            .zip(x.par_chunks(len).zip(gy.par_chunks(len)))
            .enumerate()
            .map(|(i, (gx, (x, gy)))| {
                let (mean, rstd) = moments(x, self.eps);
                let c0 = (i % self.groups) * per_group;
                let (mut g_gamma, mut g_beta) = (vec![0.0f64; per_group], vec![0.0f64; per_group]);
                let (mut sum, mut sum_xhat) = (0.0f64, 0.0f64);
                // First pass: the gradient before the leaky slope and the affine map, a
                // channel at a time (no division per value), its four sums in lanes.
                for (ch, ((gx, x), gy)) in gx
                    .chunks_mut(hw)
                    .zip(x.chunks(hw))
                    .zip(gy.chunks(hw))
                    .enumerate()
                {
                    let affine = (gamma[c0 + ch], beta[c0 + ch]);
                    let lanes = channel_grad(gx, x, gy, affine, (mean, rstd), self.slope);
                    let [g_gam, g_bet, s, s_xhat] = lanes.map(|l| l.iter().sum::<f64>());
                    g_gamma[ch] = g_gam;
                    g_beta[ch] = g_bet;
                    sum += s;
                    sum_xhat += s_xhat;
                }
                let n = len as f64;
                let (mean_g, mean_gx) = ((sum / n) as f32, (sum_xhat / n) as f32);
                for (gx, &x) in gx.iter_mut().zip(x) {
                    let xhat = (x - mean) * rstd;
                    *gx = rstd * (*gx - mean_g - xhat * mean_gx);
                }
                (c0, g_gamma, g_beta)
            })
            .collect();
        let (mut g_gamma, mut g_beta) = (vec![0.0f64; c], vec![0.0f64; c]);
        for (c0, gg, gb) in partial {
            for j in 0..per_group {
                g_gamma[c0 + j] += gg[j];
                g_beta[c0 + j] += gb[j];
            }
        }
        let to_tensor = |v: Vec<f64>, like: &Tensor| {
            Tensor::from_vec(
                v.into_iter().map(|x| x as f32).collect::<Vec<_>>(),
                like.shape(),
                like.device(),
            )
        };
        Ok((
            input_grad(x_t.track_op(), gx, x_t)?,
            Some(to_tensor(g_gamma, gamma_t)?),
            Some(to_tensor(g_beta, beta_t)?),
        ))
    }
}
