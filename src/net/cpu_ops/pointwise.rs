//! The L1 loss, the tanh and the inference-only head (a 1x1 convolution with its bias and
//! activation in one pass).

use super::*;

pub(super) struct L1 {
    pub(super) target: Vec<f32>,
    pub(super) mask: Option<Vec<f32>>,
}

impl L1 {
    /// Each element's |x − target| term and its mask value, one (sample, channel) plane at a
    /// time so that no element costs a division.
    fn terms<'a>(
        &'a self,
        x: &'a [f32],
        l: &Layout,
    ) -> Result<impl Iterator<Item = ((&'a f32, &'a f32), f32)> + 'a> {
        let (_, c, h, w) = dims4(l, "l1")?;
        let hw = h * w;
        Ok(x.chunks(hw)
            .zip(self.target.chunks(hw))
            .enumerate()
            .flat_map(move |(plane, (x, t))| {
                let mask = self.mask.as_ref().map(|m| &m[(plane / c) * hw..][..hw]);
                x.iter()
                    .zip(t)
                    .enumerate()
                    .map(move |(i, xt)| (xt, mask.map_or(1.0, |m| m[i])))
            }))
    }
}

impl CustomOp1 for L1 {
    fn name(&self) -> &'static str {
        "l1-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "l1")?;
        let sum: f64 = self
            .terms(x, l)?
            .map(|((x, t), weight)| ((x - t).abs() * weight) as f64)
            .sum();
        Ok((CpuStorage::F32(vec![sum as f32]), Shape::from(())))
    }

    fn bwd(&self, x_t: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = grad
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?[0];
        let x = to_vec(x_t)?;
        let gx: Vec<f32> = self
            .terms(&x, x_t.layout())?
            .map(|((x, t), weight)| {
                let sign = if x - t >= 0.0 { 1.0 } else { -1.0 };
                (g * weight) * sign
            })
            .collect();
        input_grad(true, gx, x_t)
    }
}

/// A head for inference: its 1 x 1 convolution (weight (out, in, 1, 1)), bias (out) and
/// optional tanh in one op, each output plane finished while it is in cache. The same values
/// to the bit as [`conv2d`], candle's `broadcast_add` and [`tanh`] one after another (which
/// the training keeps, for their gradients: this op has none), without their two temporaries.
pub fn head_inference(x: &Tensor, weight: &Tensor, bias: &Tensor, tanh: bool) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        HeadInference { tanh },
    )
}

struct HeadInference {
    tanh: bool,
}

impl CustomOp3 for HeadInference {
    fn name(&self) -> &'static str {
        "head-inference"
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
        let what = "head";
        let bias = f32_slice(s3, l3, what)?;
        let (_, _, k, k2) = dims4(l2, what)?;
        if k != 1 || k2 != 1 || bias.len() != l2.dims()[0] {
            bail!(
                "{what}: weight {:?} with {} biases; expected (out, in, 1, 1) and out biases",
                l2.dims(),
                bias.len()
            );
        }
        // The product as the convolution op computes it (a 1 x 1 window: one sgemm).
        let conv = Conv {
            stride: 1,
            padding: 0,
        };
        let (CpuStorage::F32(mut y), shape) = conv.cpu_fwd(s1, l1, s2, l2)? else {
            bail!("{what}: the product is not f32");
        };
        let plane = shape.dims()[2] * shape.dims()[3];
        y.par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(i, p)| add_bias_tanh(p, bias[i % bias.len()], self.tanh));
        Ok((CpuStorage::F32(y), shape))
    }
}

/// tanh (CPU tensors, f32) as [`tanh_f32`] computes it, its gradient `grad · (1 - y²)` as
/// candle's tanh has it.
pub fn tanh(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Tanh)
}

struct Tanh;

impl CustomOp1 for Tanh {
    fn name(&self) -> &'static str {
        "tanh"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "tanh")?;
        let mut y = vec![0.0; x.len()];
        const CHUNK: usize = 1 << 14;
        y.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(y, x)| tanh_all(y, x));
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some((grad * (1.0 - res.sqr()?)?)?))
    }
}
