//! The completion network in candle, built from the [`ModelSpec`]: the CPU reference of the
//! WGSL plan and the model that training differentiates. Circular padding along the panorama's
//! width is explicit (candle's convolutions only zero-pad).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::cpu_ops;
use super::spec::{Layer, LayerKind, ModelSpec, NetConfig};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// GroupNorm's epsilon.
pub const GROUP_NORM_EPS: f64 = 1e-5;
/// LeakyReLU's slope below zero.
pub const LEAKY_SLOPE: f64 = 0.1;

pub(crate) fn net_err(e: candle_core::Error) -> Error {
    Error::Network(e.to_string())
}

/// The tensors of a safetensors file (weights or checkpoint), read only if it is a regular
/// file within [`MAX_WEIGHTS_BYTES`](crate::limits::MAX_WEIGHTS_BYTES).
pub(crate) fn read_tensors(path: &Path, device: &Device) -> Result<HashMap<String, Tensor>> {
    let bytes = crate::files::read_bytes_limited(path, crate::limits::MAX_WEIGHTS_BYTES)?;
    candle_core::safetensors::load_buffer(&bytes, device)
        .map_err(|e| Error::bad_file(path, format!("not a safetensors file: {e}")))
}

/// A parameter read from `path` as f32, checked: stored as floats, every value finite.
pub(crate) fn checked_parameter(path: &Path, name: &str, t: &Tensor) -> Result<Tensor> {
    if !matches!(
        t.dtype(),
        DType::F16 | DType::BF16 | DType::F32 | DType::F64
    ) {
        return Err(Error::bad_file(
            path,
            format!(
                "tensor {name} is of dtype {:?}; parameters are floats",
                t.dtype()
            ),
        ));
    }
    let t = t.to_dtype(DType::F32).map_err(net_err)?;
    let values: Vec<f32> = t.flatten_all().and_then(|v| v.to_vec1()).map_err(net_err)?;
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(Error::bad_file(
            path,
            format!("tensor {name} holds {v}; every parameter must be finite"),
        ));
    }
    Ok(t)
}

/// Pads the width circularly by `p` on both sides (the panorama wraps around).
pub(crate) fn pad_circular_width(x: &Tensor, p: usize) -> candle_core::Result<Tensor> {
    if p == 0 {
        return Ok(x.clone());
    }
    let w = x.dim(3)?;
    Tensor::cat(&[&x.narrow(3, w - p, p)?, x, &x.narrow(3, 0, p)?], 3)
}

/// k x k convolution: circular padding along the width, zeros along the height.
pub fn conv2d_circular(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    let x = pad_circular_width(x, padding)?.pad_with_zeros(2, padding, padding)?;
    x.conv2d(weight, 0, stride, 1, 1)
}

/// Transposed convolution whose output is exactly `stride` times the input: the rows beyond
/// the padding are cropped (zero padding), the columns beyond it wrap around.
pub fn conv_transpose2d_circular(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    let (b, _, h, w) = x.dims4()?;
    let (_, c_out, k, _) = weight.dims4()?;
    let full = x.conv_transpose2d(weight, 0, 0, stride, 1)?;
    let (h_out, w_out) = ((h - 1) * stride + k - 2 * padding, w * stride);
    let full = full.narrow(2, padding, h_out)?;
    let w_full = full.dim(3)?;
    // Full column c lands on output column (c - padding) mod w_out.
    let mut out = full.narrow(3, padding, w_out.min(w_full - padding))?;
    let right = w_full - padding - w_out;
    let zeros = |n: usize| Tensor::zeros((b, c_out, h_out, n), full.dtype(), full.device());
    if right > 0 {
        let r = Tensor::cat(
            &[
                &full.narrow(3, padding + w_out, right)?,
                &zeros(w_out - right)?,
            ],
            3,
        )?;
        out = (out + r)?;
    }
    if padding > 0 {
        let l = Tensor::cat(&[&zeros(w_out - padding)?, &full.narrow(3, 0, padding)?], 3)?;
        out = (out + l)?;
    }
    Ok(out)
}

/// GroupNorm (per sample, so inference does not depend on the batch) and LeakyReLU(0.1).
pub fn group_norm_leaky(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    groups: usize,
) -> candle_core::Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let g = x.reshape((b, groups, (c / groups) * h * w))?;
    let mean = g.mean_keepdim(2)?;
    let centred = g.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(2)?;
    let normed = centred
        .broadcast_div(&(var + GROUP_NORM_EPS)?.sqrt()?)?
        .reshape((b, c, h, w))?;
    let y = normed
        .broadcast_mul(&gamma.reshape((1, c, 1, 1))?)?
        .broadcast_add(&beta.reshape((1, c, 1, 1))?)?;
    candle_nn::ops::leaky_relu(&y, LEAKY_SLOPE)
}

/// `spec` with its optional parts (confidence head, descriptor skips) as the tensors `loaded`
/// have them; `spec` itself when no variant fits (loading then names what is wrong).
pub(crate) fn optional_parts_of(
    spec: ModelSpec,
    loaded: &HashMap<String, Tensor>,
) -> Result<ModelSpec> {
    let fits = |s: &ModelSpec| {
        s.parameters().iter().all(|(name, shape)| {
            loaded
                .get(name)
                .is_some_and(|t| t.dims() == shape.as_slice())
        })
    };
    // The fullest variant first: a file with a part also fits the variants without it.
    for (confidence, descriptor_skips) in
        [(true, true), (true, false), (false, true), (false, false)]
    {
        let variant = ModelSpec::new(NetConfig {
            confidence,
            descriptor_skips,
            ..spec.config
        })?;
        if fits(&variant) {
            return Ok(variant);
        }
    }
    Ok(spec)
}

/// The network's parameters by name, with the spec that says how to use them. A clone shares
/// the tensors.
#[derive(Clone)]
pub struct CandleNet {
    /// The network's layers and shapes.
    pub spec: ModelSpec,
    /// Parameters by name ([`ModelSpec::parameters`]).
    pub params: HashMap<String, Tensor>,
    /// Where the parameters live.
    pub device: Device,
    /// Use the GEMM-based custom ops of `cpu_ops` (on by default on the CPU; off means
    /// candle's stock ops, the reference, which other devices always use).
    pub cpu_ops: bool,
}

impl CandleNet {
    /// Fresh parameters from `seed`: convolutions Xavier-normal, GroupNorm gamma 1 and beta 0,
    /// head biases 0 but depth's, which starts at one depth unit. Our own generator, so a seed means the same weights everywhere.
    pub fn init(spec: ModelSpec, device: &Device, seed: u64) -> Result<CandleNet> {
        let mut rng = Rng::new(seed);
        let mut params = HashMap::new();
        for (name, shape) in spec.parameters() {
            let n: usize = shape.iter().product();
            let values: Vec<f32> = if name.ends_with(".gamma") {
                vec![1.0; n]
            } else if name == "head.d1.bias" {
                // Depth starts at one unit (3 m) rather than at the camera.
                vec![1.0; n]
            } else if name.ends_with(".beta") || name.ends_with(".bias") {
                vec![0.0; n]
            } else {
                let fan_in = shape[1] * shape[2] * shape[3];
                let fan_out = shape[0] * shape[2] * shape[3];
                let std = (2.0 / (fan_in + fan_out) as f64).sqrt();
                (0..n).map(|_| (rng.normal() * std) as f32).collect()
            };
            params.insert(
                name,
                Tensor::from_vec(values, shape, device).map_err(net_err)?,
            );
        }
        Ok(CandleNet {
            spec,
            params,
            device: device.clone(),
            cpu_ops: device.is_cpu(),
        })
    }

    fn param(&self, name: &str) -> Result<&Tensor> {
        self.params
            .get(name)
            .ok_or_else(|| Error::BadInput(format!("network has no parameter {name}")))
    }

    fn layer(&self, l: &Layer, x: &Tensor) -> Result<Tensor> {
        let w = self.param(&format!("{}.weight", l.weights))?;
        // On the CPU the GEMM-based custom ops (same results, much faster gradients).
        let cpu = self.cpu_ops && self.device.is_cpu();
        let y = match l.kind {
            LayerKind::Conv if cpu => cpu_ops::conv2d(x, w, l.stride, l.padding),
            LayerKind::Conv => conv2d_circular(x, w, l.stride, l.padding),
            LayerKind::ConvTranspose if cpu => cpu_ops::conv_transpose2d(x, w, l.stride, l.padding),
            LayerKind::ConvTranspose => conv_transpose2d_circular(x, w, l.stride, l.padding),
            LayerKind::Head => {
                let b = self.param(&format!("{}.bias", l.weights))?;
                // Inference (nothing needs a gradient): one op for the product, bias and tanh,
                // the same values as the three below.
                if cpu && !(x.track_op() || w.track_op() || b.track_op()) {
                    return cpu_ops::head_inference(x, w, b, l.tanh).map_err(net_err);
                }
                let y = if cpu {
                    cpu_ops::conv2d(x, w, 1, 0)
                } else {
                    x.conv2d(w, 0, 1, 1, 1)
                };
                let y = y.and_then(|y| y.broadcast_add(&b.reshape((1, l.out_channels, 1, 1))?));
                return y
                    .and_then(|y| match (l.tanh, cpu) {
                        (true, true) => cpu_ops::tanh(&y),
                        (true, false) => y.tanh(),
                        (false, _) => Ok(y),
                    })
                    .map_err(net_err);
            }
        }
        .map_err(net_err)?;
        let (g, b) = (
            self.param(&format!("{}.gamma", l.weights))?,
            self.param(&format!("{}.beta", l.weights))?,
        );
        let groups = self.spec.config.groups;
        if cpu {
            cpu_ops::group_norm_leaky(&y, g, b, groups, GROUP_NORM_EPS, LEAKY_SLOPE)
        } else {
            group_norm_leaky(&y, g, b, groups)
        }
        .map_err(net_err)
    }

    /// Runs the network on named inputs (B x C x s x 4s each); returns the output channels
    /// concatenated (B x out_channels x s x 4s).
    pub fn forward(&self, inputs: &HashMap<String, Tensor>) -> Result<Tensor> {
        self.run(inputs, None)
    }

    /// [`CandleNet::forward`], reusing what `memo` kept of an earlier pass: a layer that reads
    /// only inputs equal (to the bit) to that pass's is taken from it instead of run again.
    /// `memo` then holds this pass. The result is the same to the bit as a fresh pass, given
    /// that the parameters did not change in place since (a memo of another network's pass is
    /// recognised and not used).
    pub fn forward_reusing(
        &self,
        inputs: &HashMap<String, Tensor>,
        memo: &mut LayerMemo,
    ) -> Result<Tensor> {
        self.run(inputs, Some(memo))
    }

    fn run(
        &self,
        inputs: &HashMap<String, Tensor>,
        memo: Option<&mut LayerMemo>,
    ) -> Result<Tensor> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (name, channels) in &self.spec.inputs {
            let t = inputs
                .get(name)
                .ok_or_else(|| Error::BadInput(format!("network input {name} is missing")))?;
            if t.dim(1).map_err(net_err)? != *channels {
                return Err(Error::BadInput(format!(
                    "network input {name} must have {channels} channels"
                )));
            }
            tensors.insert(name.clone(), t.clone());
        }
        let plan = match memo {
            Some(memo) => Some((ReusePlan::new(self, &tensors, memo)?, memo)),
            None => None,
        };
        for (j, l) in self.spec.layers.iter().enumerate() {
            let y = match &plan {
                Some((p, memo)) if p.reused[j] => memo.outputs[&l.name].clone(),
                Some((p, _)) if !p.needed[j] => continue,
                _ => {
                    let parts: Vec<&Tensor> = l.inputs.iter().map(|i| &tensors[i]).collect();
                    let x = if parts.len() == 1 {
                        parts[0].clone()
                    } else {
                        Tensor::cat(&parts, 1).map_err(net_err)?
                    };
                    self.layer(l, &x)?
                }
            };
            tensors.insert(l.name.clone(), y);
        }
        if let Some((p, memo)) = plan {
            p.keep(&self.spec, &tensors, memo);
        }
        let outs: Vec<&Tensor> = self.spec.outputs.iter().map(|o| &tensors[o]).collect();
        Tensor::cat(&outs, 1).map_err(net_err)
    }

    /// Writes the parameters as safetensors (f32), atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::files::write_safetensors(path, &self.params)
    }

    /// Writes the parameters as f16 safetensors (half the size; [`CandleNet::load`] reads
    /// them back as f32), atomically.
    pub fn save_f16(&self, path: &Path) -> Result<()> {
        let half: HashMap<String, Tensor> = self
            .params
            .iter()
            .map(|(k, v)| {
                v.to_dtype(DType::F16)
                    .map(|t| (k.clone(), t))
                    .map_err(net_err)
            })
            .collect::<Result<_>>()?;
        crate::files::write_safetensors(path, &half)
    }

    /// Loads parameters for `spec`, checking every name and shape.
    pub fn load(spec: ModelSpec, path: &Path, device: &Device) -> Result<CandleNet> {
        Self::from_tensors(spec, read_tensors(path, device)?, path, device)
    }

    /// Loads parameters from safetensors bytes (e.g. weights built into the binary); `name`
    /// stands for the file in messages.
    pub fn load_bytes(
        spec: ModelSpec,
        bytes: &[u8],
        name: &Path,
        device: &Device,
    ) -> Result<CandleNet> {
        let loaded = candle_core::safetensors::load_buffer(bytes, device)
            .map_err(|e| Error::bad_file(name, format!("not a safetensors file: {e}")))?;
        Self::from_tensors(spec, loaded, name, device)
    }

    fn from_tensors(
        spec: ModelSpec,
        loaded: HashMap<String, Tensor>,
        path: &Path,
        device: &Device,
    ) -> Result<CandleNet> {
        // The weights say which optional parts they have (a confidence head, descriptor
        // skips): the same configuration otherwise, so the name `small` reads them all.
        let spec = optional_parts_of(spec, &loaded)?;
        let mut params = HashMap::new();
        for (name, shape) in spec.parameters() {
            let t = loaded
                .get(&name)
                .ok_or_else(|| Error::bad_file(path, format!("has no tensor {name}")))?;
            if t.dims() != shape.as_slice() {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "tensor {name} is {:?}, the network needs {shape:?}",
                        t.dims()
                    ),
                ));
            }
            params.insert(name.clone(), checked_parameter(path, &name, t)?);
        }
        Ok(CandleNet {
            spec,
            params,
            device: device.clone(),
            cpu_ops: device.is_cpu(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A failure inside candle is a network error, not the user's input.
    #[test]
    fn candle_failures_are_network_errors() {
        let a = Tensor::zeros((2, 3), DType::F32, &Device::Cpu).unwrap();
        let e = net_err(a.matmul(&a).unwrap_err());
        assert!(matches!(e, Error::Network(_)), "{e:?}");
        assert!(e.to_string().starts_with("network: "), "{e}");
    }
}

/// What one scan's last forward pass computed, kept for its next pass
/// ([`CandleNet::forward_reusing`]). The recurrent steps change only the warped stream, so
/// the own scan's encoder runs once per alignment instead of once per step. A layer's output
/// depends on its inputs alone, so a kept output is what running the layer again would give.
#[derive(Clone, Debug, Default)]
pub struct LayerMemo {
    /// The network inputs of the pass, as bits (so -0 and NaN compare as themselves).
    inputs: HashMap<String, Vec<u32>>,
    /// Outputs of the layers that read only some of the inputs and feed a layer that reads
    /// others (the ends of each input's own branch): enough to skip the whole branch.
    outputs: HashMap<String, Tensor>,
    /// Layers the last pass took from the memo instead of running them.
    reused: usize,
    /// The parameters of the network that made it, by tensor id (another network's memo is
    /// not used).
    network: Vec<candle_core::TensorId>,
}

impl LayerMemo {
    /// Layers the last pass took from the memo instead of running them.
    pub fn reused(&self) -> usize {
        self.reused
    }
}

/// Which layers a pass takes from a [`LayerMemo`] and which it runs.
struct ReusePlan {
    /// Per layer: taken from the memo.
    reused: Vec<bool>,
    /// Per layer: run (something not reused reads it).
    needed: Vec<bool>,
    /// The inputs as bits, for the memo.
    bits: HashMap<String, Vec<u32>>,
    /// Inputs equal to the memo's, one bit each.
    unchanged: u64,
    /// Per layer: the inputs it reads.
    deps: Vec<u64>,
    /// The network's parameters by tensor id.
    network: Vec<candle_core::TensorId>,
}

impl ReusePlan {
    fn new(net: &CandleNet, inputs: &HashMap<String, Tensor>, memo: &LayerMemo) -> Result<Self> {
        let spec = &net.spec;
        let network: Vec<candle_core::TensorId> = spec
            .parameters()
            .iter()
            .map(|(name, _)| net.param(name).map(Tensor::id))
            .collect::<Result<_>>()?;
        let same_network = memo.network == network;
        let mut bits = HashMap::new();
        let mut unchanged = 0u64;
        for (i, (name, _)) in spec.inputs.iter().enumerate() {
            let v: Vec<u32> = inputs[name]
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(net_err)?
                .into_iter()
                .map(f32::to_bits)
                .collect();
            if same_network && memo.inputs.get(name) == Some(&v) {
                unchanged |= 1 << i;
            }
            bits.insert(name.clone(), v);
        }
        let deps = spec.input_dependencies();
        let reused: Vec<bool> = spec
            .layers
            .iter()
            .zip(&deps)
            .map(|(l, d)| d & !unchanged == 0 && memo.outputs.contains_key(&l.name))
            .collect();
        // Back from the outputs: a layer runs when a layer that runs (or an output) reads it.
        let index: HashMap<&str, usize> = spec
            .layers
            .iter()
            .enumerate()
            .map(|(j, l)| (l.name.as_str(), j))
            .collect();
        let mut needed = vec![false; spec.layers.len()];
        let mut stack: Vec<usize> = spec
            .outputs
            .iter()
            .filter_map(|o| index.get(o.as_str()).copied())
            .collect();
        while let Some(j) = stack.pop() {
            if reused[j] || needed[j] {
                continue;
            }
            needed[j] = true;
            stack.extend(
                spec.layers[j]
                    .inputs
                    .iter()
                    .filter_map(|i| index.get(i.as_str()).copied()),
            );
        }
        Ok(ReusePlan {
            reused,
            needed,
            bits,
            unchanged,
            deps,
            network,
        })
    }

    /// Puts this pass into `memo`: its inputs and the ends of the input branches.
    fn keep(self, spec: &ModelSpec, tensors: &HashMap<String, Tensor>, memo: &mut LayerMemo) {
        // An end this pass did not need (what reads it was reused) stays as the memo had it
        // where its inputs did not change.
        let mut old = std::mem::take(&mut memo.outputs);
        memo.outputs = spec
            .layers
            .iter()
            .zip(&self.deps)
            .zip(spec.branch_ends(&self.deps))
            .filter(|(_, end)| *end)
            .filter_map(|((l, d), _)| {
                let t = match tensors.get(&l.name) {
                    Some(t) => t.clone(),
                    None if d & !self.unchanged == 0 => old.remove(&l.name)?,
                    None => return None,
                };
                Some((l.name.clone(), t))
            })
            .collect();
        memo.inputs = self.bits;
        memo.reused = self.reused.iter().filter(|r| **r).count();
        memo.network = self.network;
    }
}
