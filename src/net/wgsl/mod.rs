//! WGSL inference of the completion network, built from the same [`ModelSpec`] as the candle
//! model and loaded from its parameters. Convolutions are implicit GEMMs (`shaders/conv_gemm_*`,
//! with the circular width; no im2col buffer), in the tile shape that suits the layer, or for
//! the thin first layers a direct kernel (`shaders/conv_direct_8x256.wgsl`);
//! transposed convolutions the same kernel as a matmul followed by a gather
//! (`shaders/col2im_transposed.wgsl`); then fused GroupNorm + LeakyReLU
//! (`shaders/groupnorm_leaky.wgsl`), or bias (+ tanh) for the heads (`shaders/bias_act.wgsl`).
//! One sample at a time, channels-first; a forward pass is one submission.

use std::collections::HashMap;

use super::candle::{CandleNet, GROUP_NORM_EPS, LEAKY_SLOPE, net_err};
use super::spec::{Layer, LayerKind, ModelSpec};
use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Recording, Uniform, groups};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ConvParams {
    channels: u32,
    height: u32,
    width: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
    out_height: u32,
    out_width: u32,
    out_channels: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

/// The layout `shaders/include/conv.wgsl` must mirror (the `conv_gemm_*` kernels,
/// `conv_direct_8x256.wgsl` and `col2im_transposed.wgsl`).
pub(crate) fn conv_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        ConvParams {
            channels,
            height,
            width,
            kernel,
            stride,
            padding,
            out_height,
            out_width,
            out_channels,
            _pad0,
            _pad1,
            _pad2
        }
    )
}

impl ConvParams {
    /// A convolution from `channels x h x w` to `out_channels x ho x wo`.
    fn new(
        (channels, h, w): (usize, usize, usize),
        (k, stride, padding): (usize, usize, usize),
        (out_channels, ho, wo): (usize, usize, usize),
    ) -> Self {
        let u = |v: usize| v as u32;
        ConvParams {
            channels: u(channels),
            height: u(h),
            width: u(w),
            kernel: u(k),
            stride: u(stride),
            padding: u(padding),
            out_height: u(ho),
            out_width: u(wo),
            out_channels: u(out_channels),
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        }
    }
}

/// Taps (input channels x k x k) up to which a layer of at most 8 output channels runs the direct
/// kernel (`shaders/conv_direct_8x256.wgsl` keeps this many per channel in workgroup memory).
pub const DIRECT_MAX_TAPS: usize = 64;

/// The convolution kernel for `out_channels` x `pixels` outputs of `taps` (input channels x
/// k x k) each, and its tile (channels, pixels): the direct kernel for the thin first layers,
/// implicit GEMMs otherwise, with 8-, 16- and 32-channel tiles for the thin layers and heads (a
/// 64-channel tile would leave most of its threads idle) and 16-pixel tiles for the
/// bottleneck's few pixels.
pub fn conv_kernel(
    out_channels: usize,
    taps: usize,
    pixels: usize,
) -> (crate::gpu::shaders::Kernel, (usize, usize)) {
    use crate::gpu::shaders::kernel;
    if out_channels <= 8 && taps <= DIRECT_MAX_TAPS {
        (kernel::CONV_DIRECT_8X256, (8, 256))
    } else if out_channels <= 8 {
        (kernel::CONV_GEMM_8X256, (8, 256))
    } else if out_channels <= 16 {
        (kernel::CONV_GEMM_16X256, (16, 256))
    } else if pixels <= 32 {
        (kernel::CONV_GEMM_64X16, (64, 16))
    } else if out_channels <= 32 {
        (kernel::CONV_GEMM_32X128, (32, 128))
    } else {
        (kernel::CONV_GEMM_64X64, (64, 64))
    }
}

/// Records `y = conv(x, weight)` (no bias) through the kernel that suits its shape
/// ([`conv_kernel`]): `x` is `channels x h x w`, `weight` `out_channels x (channels k k)`, `y`
/// `out_channels x ho x wo`.
fn record_conv(
    gpu: &Gpu,
    rec: &mut Recording,
    (x, channels, (h, w)): (&GpuBuffer<f32>, usize, (usize, usize)),
    weight: &GpuBuffer<f32>,
    (k, stride, padding): (usize, usize, usize),
    (y, out_channels, (ho, wo)): (&GpuBuffer<f32>, usize, (usize, usize)),
) -> Result<()> {
    // Every caller's product buffer is checked here (the heads' and the transposed
    // convolutions' too), once.
    ops::check_len("convolution input", x, channels * h * w)?;
    ops::check_len(
        "convolution weight",
        weight,
        out_channels * channels * k * k,
    )?;
    ops::check_len("convolution output", y, out_channels * ho * wo)?;
    let (kernel, (tm, tn)) = conv_kernel(out_channels, channels * k * k, ho * wo);
    let p = Uniform::new(
        gpu,
        &ConvParams::new(
            (channels, h, w),
            (k, stride, padding),
            (out_channels, ho, wo),
        ),
    )?;
    rec.dispatch(Dispatch {
        kernel,
        buffers: &[&x.buffer, &weight.buffer, &y.buffer, &p.buffer],
        workgroups: [
            groups(ho * wo, tn as u32),
            groups(out_channels, tm as u32),
            1,
        ],
    });
    Ok(())
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct NormParams {
    channels: u32,
    pixels: u32,
    groups: u32,
    _pad: u32,
    eps: f32,
    slope: f32,
    _pad1: [f32; 2],
}

pub(crate) fn norm_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        NormParams {
            channels,
            pixels,
            groups,
            _pad,
            eps,
            slope,
            _pad1
        }
    )
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BiasParams {
    channels: u32,
    pixels: u32,
    tanh: u32,
    _pad: u32,
}

pub(crate) fn bias_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        BiasParams {
            channels,
            pixels,
            tanh,
            _pad
        }
    )
}

/// A tensor on the GPU: channels x height x width.
pub struct GpuTensor {
    /// The values, channel-major.
    pub data: GpuBuffer<f32>,
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl GpuTensor {
    /// A tensor of zeros.
    pub fn zeros(gpu: &Gpu, channels: usize, height: usize, width: usize) -> Result<GpuTensor> {
        Ok(GpuTensor {
            data: GpuBuffer::zeros(gpu, channels * height * width)?,
            channels,
            height,
            width,
        })
    }
}

/// Layer-level operations, public so that each can be tested against its candle op.
pub mod ops;

/// The network's parameters on the GPU and the spec to run them by.
pub struct WgslNet {
    gpu: Gpu,
    /// The layers it runs.
    pub spec: ModelSpec,
    params: HashMap<String, GpuBuffer<f32>>,
}

impl WgslNet {
    /// Uploads a candle model's parameters (transposed-convolution kernels rearranged once).
    pub fn from_candle(gpu: &Gpu, net: &CandleNet) -> Result<WgslNet> {
        let mut params = HashMap::new();
        let kinds: HashMap<&str, &Layer> = net
            .spec
            .layers
            .iter()
            .map(|l| (l.weights.as_str(), l))
            .collect();
        for (name, shape) in net.spec.parameters() {
            let values: Vec<f32> = net.params[&name]
                .flatten_all()
                .and_then(|t| t.to_vec1())
                .map_err(net_err)?;
            let prefix = name.rsplit_once('.').map(|(p, _)| p).unwrap_or(&name);
            let values = match (kinds.get(prefix), name.ends_with(".weight")) {
                (Some(l), true) if l.kind == LayerKind::ConvTranspose => {
                    ops::transpose_kernel(&values, shape[0], shape[1], shape[2])
                }
                _ => values,
            };
            params.insert(name, GpuBuffer::from_slice(gpu, &values)?);
        }
        Ok(WgslNet {
            gpu: gpu.clone(),
            spec: net.spec.clone(),
            params,
        })
    }

    /// The device it runs on.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    fn param(&self, name: &str) -> Result<&GpuBuffer<f32>> {
        self.params
            .get(name)
            .ok_or_else(|| Error::BadInput(format!("network has no parameter {name}")))
    }

    /// Runs one sample: inputs by name (channels x s x 4s, row-major), returns the output
    /// channels (out_channels x s x 4s).
    pub fn forward(&self, inputs: &HashMap<String, Vec<f32>>) -> Result<Vec<f32>> {
        let gpu = &self.gpu;
        let (h, w) = (
            self.spec.config.face as usize,
            4 * self.spec.config.face as usize,
        );
        let mut tensors: HashMap<String, GpuTensor> = HashMap::new();
        for (name, channels) in &self.spec.inputs {
            let v = inputs
                .get(name)
                .ok_or_else(|| Error::BadInput(format!("network input {name} is missing")))?;
            if v.len() != channels * h * w {
                return Err(Error::BadInput(format!(
                    "network input {name}: {} values for {channels} x {h} x {w}",
                    v.len()
                )));
            }
            tensors.insert(
                name.clone(),
                GpuTensor {
                    data: GpuBuffer::from_slice(gpu, v)?,
                    channels: *channels,
                    height: h,
                    width: w,
                },
            );
        }
        // The whole pass is recorded and submitted once: no wait between layers.
        let mut rec = Recording::default();
        for l in &self.spec.layers {
            let joined;
            let x = if l.inputs.len() == 1 {
                &tensors[&l.inputs[0]]
            } else {
                let first = &tensors[&l.inputs[0]];
                let pixels = first.height * first.width;
                let data = GpuBuffer::<f32>::zeros(gpu, l.in_channels * pixels)?;
                let mut offset = 0;
                for i in &l.inputs {
                    let t = &tensors[i];
                    rec.copy_into(&t.data, &data, offset)?;
                    offset += t.data.len();
                }
                joined = GpuTensor {
                    data,
                    channels: l.in_channels,
                    height: first.height,
                    width: first.width,
                };
                &joined
            };
            let weight = self.param(&format!("{}.weight", l.weights))?;
            let y = match l.kind {
                LayerKind::Head => ops::head(
                    gpu,
                    &mut rec,
                    x,
                    weight,
                    self.param(&format!("{}.bias", l.weights))?,
                    l.out_channels,
                    l.tanh,
                )?,
                LayerKind::Conv | LayerKind::ConvTranspose => {
                    let op = if l.kind == LayerKind::Conv {
                        ops::conv
                    } else {
                        ops::conv_transpose
                    };
                    let raw = op(
                        gpu,
                        &mut rec,
                        x,
                        weight,
                        l.out_channels,
                        l.kernel,
                        l.stride,
                        l.padding,
                    )?;
                    let out = GpuBuffer::<f32>::zeros(gpu, raw.data.len())?;
                    let (g, b) = (
                        self.param(&format!("{}.gamma", l.weights))?,
                        self.param(&format!("{}.beta", l.weights))?,
                    );
                    ops::group_norm_leaky_into(
                        gpu,
                        &mut rec,
                        &raw,
                        g,
                        b,
                        self.spec.config.groups,
                        &out,
                    )?;
                    GpuTensor { data: out, ..raw }
                }
            };
            tensors.insert(l.name.clone(), y);
        }
        gpu.submit(rec)?;
        let mut out = Vec::new();
        for o in &self.spec.outputs {
            out.extend(tensors[o].data.read(gpu)?);
        }
        Ok(out)
    }
}
