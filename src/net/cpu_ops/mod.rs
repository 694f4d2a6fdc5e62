//! Training kernels for candle's CPU device, as custom ops with their own gradients:
//! convolution and transposed convolution with circular width padding as im2col / col2im
//! around a threaded sgemm, and GroupNorm fused with LeakyReLU. Stock candle runs transposed
//! convolutions (and so every convolution's input gradient) as a plain loop and GroupNorm as
//! many small ops (NOTES.md); on the CPU these replace them. No gradient is computed for a
//! tensor that does not need one (the network inputs). The composite candle ops in `candle.rs`
//! remain the reference, checked against these in tests, and the path on other devices.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, bail,
};
use rayon::prelude::*;

mod conv;
mod norm;
mod pointwise;
#[cfg(test)]
mod tests;

pub use crate::gemm::gemm;
pub(crate) use crate::gemm::gemm_uninit;
use conv::{Conv, ConvTranspose};
use norm::GroupNormLeaky;
use pointwise::L1;
pub use pointwise::{head_inference, tanh};

pub(super) fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        bail!("{what}: only f32 is supported")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("{what}: the input must be contiguous"),
    }
}

pub(super) fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// The gradient of an op's input, shaped like it, when the input needs one.
pub(super) fn input_grad(wanted: bool, grad: Vec<f32>, input: &Tensor) -> Result<Option<Tensor>> {
    wanted
        .then(|| Tensor::from_vec(grad, input.shape(), input.device()))
        .transpose()
}

pub(super) fn dims4(l: &Layout, what: &str) -> Result<(usize, usize, usize, usize)> {
    match l.shape().dims() {
        &[a, b, c, d] => Ok((a, b, c, d)),
        d => bail!("{what}: expected 4 dimensions, got {d:?}"),
    }
}

/// [`super::candle::conv2d_circular`] as one GEMM-based op (CPU tensors, f32).
pub fn conv2d(x: &Tensor, weight: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    x.contiguous()?
        .apply_op2(&weight.contiguous()?, Conv { stride, padding })
}

/// [`super::candle::conv_transpose2d_circular`] as one GEMM + col2im op (CPU tensors, f32).
pub fn conv_transpose2d(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    padding: usize,
) -> Result<Tensor> {
    x.contiguous()?
        .apply_op2(&weight.contiguous()?, ConvTranspose { stride, padding })
}

/// [`super::candle::group_norm_leaky`] fused into one op (CPU tensors, f32).
pub fn group_norm_leaky(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    groups: usize,
    eps: f64,
    slope: f64,
) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &gamma.contiguous()?,
        &beta.contiguous()?,
        GroupNormLeaky {
            groups,
            eps,
            slope: slope as f32,
        },
    )
}

/// Σ |x − target| (times `mask`, one value per pixel shared by every channel), as one op whose
/// gradient for x is `(grad · mask) · sign(x − target)` with sign(0) = 1: exactly what
/// candle's sub, abs, broadcast_mul and sum_all give (the reference; a test compares), without
/// their broadcast temporaries. The target gets no gradient: it is data.
pub fn l1_sum(x: &Tensor, target: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    if x.dims() != target.dims() {
        bail!(
            "l1: prediction {:?} and target {:?} differ",
            x.dims(),
            target.dims()
        );
    }
    let (b, _, h, w) = x.dims4()?;
    let mask = match mask {
        Some(m) if m.dims() != [b, 1, h, w] => {
            bail!(
                "l1: the mask is {:?}, expected {:?}",
                m.dims(),
                [b, 1, h, w]
            )
        }
        Some(m) => Some(to_vec(m)?),
        None => None,
    };
    let target = to_vec(&target.detach())?;
    x.contiguous()?.apply_op1(L1 { target, mask })
}

/// tanh of one value, computed in f64 and rounded once to f32: within 1e-14 of the exact value
/// before that rounding, so correctly rounded but for values within that of a midpoint
/// between two floats. Branch-free (the cases are selected), so that loops over it vectorise;
/// glibc's tanhf takes about 20 ns a value here, a sixth of the small net's forward pass.
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = (x as f64).abs();
    let a2 = a * a;
    // Below 1/16: the odd Taylor series; its first omitted term is under 1e-17 of the value.
    let series = a
        * (1.0
            + a2 * (-1.0 / 3.0
                + a2 * (2.0 / 15.0
                    + a2 * (-17.0 / 315.0 + a2 * (62.0 / 2835.0 + a2 * (-1382.0 / 155925.0))))));
    // Above: 1 - 2 / (e^2a + 1), with 2a clamped where the result is 1 in f32 anyway.
    let e = exp_f64((2.0 * a).min(40.0));
    let t = if a < 0.0625 {
        series
    } else {
        1.0 - 2.0 / (e + 1.0)
    };
    let t = t.copysign(x as f64) as f32;
    if x.is_nan() { x } else { t }
}

/// e^y for 0 <= y <= 40, within 4e-16 relative: y = k ln 2 + r with |r| <= ln 2 / 2, e^r by its
/// Taylor series to degree 12, 2^k from the bits. No branch and no float-to-int conversion.
#[inline(always)]
fn exp_f64(y: f64) -> f64 {
    // 1.5 * 2^52: adding it rounds to an integer, whose value is in the low bits.
    const ROUND: f64 = 6755399441055744.0;
    // ln 2 in two parts, the first with trailing zeros so that k * LN2_HI is exact.
    const LN2_HI: f64 = 0.693_147_180_369_123_8;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let shifted = y * std::f64::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 479_001_600.0;
    for d in [
        39_916_800.0,
        3_628_800.0,
        362_880.0,
        40_320.0,
        5_040.0,
        720.0,
        120.0,
        24.0,
        6.0,
        2.0,
        1.0,
        1.0,
    ] {
        p = p * r + 1.0 / d;
    }
    let k_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    p * f64::from_bits(k_bits.wrapping_add(1023) << 52)
}

crate::simd::simd_dispatch! {
    /// [`tanh_f32`] of every value. (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn tanh_all(y: &mut [f32], x: &[f32]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = tanh_f32(x);
        }
    }
}

crate::simd::simd_dispatch! {
    /// `y + bias` of every value, through [`tanh_f32`] when `tanh` is set. (Compiled for AVX-512 and AVX2
    /// too, chosen at run time: `crate::simd`.)
    fn add_bias_tanh(y: &mut [f32], bias: f32, tanh: bool) {
        if tanh {
            for y in y.iter_mut() {
                *y = tanh_f32(*y + bias);
            }
        } else {
            for y in y.iter_mut() {
                *y += bias;
            }
        }
    }
}
