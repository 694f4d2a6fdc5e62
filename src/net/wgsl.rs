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
pub(crate) fn conv_layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!(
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
) -> (&'static str, (usize, usize)) {
    if out_channels <= 8 && taps <= DIRECT_MAX_TAPS {
        ("conv_direct_8x256", (8, 256))
    } else if out_channels <= 8 {
        ("conv_gemm_8x256", (8, 256))
    } else if out_channels <= 16 {
        ("conv_gemm_16x256", (16, 256))
    } else if pixels <= 32 {
        ("conv_gemm_64x16", (64, 16))
    } else if out_channels <= 32 {
        ("conv_gemm_32x128", (32, 128))
    } else {
        ("conv_gemm_64x64", (64, 64))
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

pub(crate) fn norm_layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!(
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

pub(crate) fn bias_layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!(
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
pub mod ops {
    use super::*;

    /// The signature [`conv`] and [`conv_transpose`] share: (gpu, recording, input, weight,
    /// out channels, kernel, stride, padding).
    pub type ConvOp = fn(
        &Gpu,
        &mut Recording,
        &GpuTensor,
        &GpuBuffer<f32>,
        usize,
        usize,
        usize,
        usize,
    ) -> Result<GpuTensor>;

    /// Convolution with circular width padding (no bias).
    #[allow(clippy::too_many_arguments)]
    pub fn conv(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        weight: &GpuBuffer<f32>,
        out_channels: usize,
        k: usize,
        stride: usize,
        padding: usize,
    ) -> Result<GpuTensor> {
        let (ho, wo) = conv_output(x, k, stride, padding);
        let y = GpuTensor::zeros(gpu, out_channels, ho, wo)?;
        conv_into(gpu, rec, x, weight, (k, stride, padding), &y)?;
        Ok(y)
    }

    /// A convolution's output height and width.
    pub fn conv_output(x: &GpuTensor, k: usize, stride: usize, padding: usize) -> (usize, usize) {
        (
            (x.height + 2 * padding - k) / stride + 1,
            (x.width + 2 * padding - k) / stride + 1,
        )
    }

    /// [`conv`] into an output the caller made (tests poison it), of the output's shape.
    pub fn conv_into(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        weight: &GpuBuffer<f32>,
        (k, stride, padding): (usize, usize, usize),
        y: &GpuTensor,
    ) -> Result<()> {
        let (ho, wo) = conv_output(x, k, stride, padding);
        check_shape("conv output", y, (ho, wo))?;
        record_conv(
            gpu,
            rec,
            (&x.data, x.channels, (x.height, x.width)),
            weight,
            (k, stride, padding),
            (&y.data, y.channels, (ho, wo)),
        )
    }

    /// Transposed convolution whose output is `stride` times the input, circular in the width:
    /// matmul with the (out k k x in) weight matrix, then the gather.
    #[allow(clippy::too_many_arguments)]
    pub fn conv_transpose(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        weight_t: &GpuBuffer<f32>,
        out_channels: usize,
        k: usize,
        stride: usize,
        padding: usize,
    ) -> Result<GpuTensor> {
        let (ho, wo) = conv_transpose_output(x, k, stride, padding);
        let cols = GpuBuffer::<f32>::zeros(gpu, out_channels * k * k * x.height * x.width)?;
        let y = GpuTensor::zeros(gpu, out_channels, ho, wo)?;
        conv_transpose_into(gpu, rec, x, weight_t, (k, stride, padding), &cols, &y)?;
        Ok(y)
    }

    /// A transposed convolution's output height and width.
    pub fn conv_transpose_output(
        x: &GpuTensor,
        k: usize,
        stride: usize,
        padding: usize,
    ) -> (usize, usize) {
        ((x.height - 1) * stride + k - 2 * padding, x.width * stride)
    }

    /// [`conv_transpose`] into buffers the caller made (tests poison them): `cols` of
    /// (out k k) x (h w) for the matmul's product, `y` of the output's shape.
    pub fn conv_transpose_into(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        weight_t: &GpuBuffer<f32>,
        (k, stride, padding): (usize, usize, usize),
        cols: &GpuBuffer<f32>,
        y: &GpuTensor,
    ) -> Result<()> {
        let (h, w) = (x.height, x.width);
        let (ho, wo) = conv_transpose_output(x, k, stride, padding);
        let rows = y.channels * k * k;
        check_shape("transposed conv output", y, (ho, wo))?;
        // The (out k k) x in weight matrix times the input: a 1 x 1 convolution.
        record_conv(
            gpu,
            rec,
            (&x.data, x.channels, (h, w)),
            weight_t,
            (1, 1, 0),
            (cols, rows, (h, w)),
        )?;
        let p = Uniform::new(
            gpu,
            &ConvParams::new(
                (x.channels, h, w),
                (k, stride, padding),
                (y.channels, ho, wo),
            ),
        )?;
        rec.dispatch(Dispatch {
            kernel: "col2im_transposed",
            buffers: &[&cols.buffer, &y.data.buffer, &p.buffer],
            workgroups: [groups(ho * wo, 64), groups(y.channels, 4), 1],
        });
        Ok(())
    }

    /// GroupNorm + LeakyReLU(0.1), into `out` (tests poison it).
    pub fn group_norm_leaky_into(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        gamma: &GpuBuffer<f32>,
        beta: &GpuBuffer<f32>,
        group_count: usize,
        out: &GpuBuffer<f32>,
    ) -> Result<()> {
        let pixels = x.height * x.width;
        let p = Uniform::new(
            gpu,
            &NormParams {
                channels: x.channels as u32,
                pixels: pixels as u32,
                groups: group_count as u32,
                _pad: 0,
                eps: GROUP_NORM_EPS as f32,
                slope: LEAKY_SLOPE as f32,
                _pad1: [0.0; 2],
            },
        )?;
        rec.dispatch(Dispatch {
            kernel: "groupnorm_leaky",
            buffers: &[
                &x.data.buffer,
                &gamma.buffer,
                &beta.buffer,
                &out.buffer,
                &p.buffer,
            ],
            workgroups: [group_count as u32, 1, 1],
        });
        Ok(())
    }

    /// A 1 x 1 head: matmul, bias, optional tanh.
    pub fn head(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        weight: &GpuBuffer<f32>,
        bias: &GpuBuffer<f32>,
        out_channels: usize,
        tanh: bool,
    ) -> Result<GpuTensor> {
        let raw = GpuBuffer::<f32>::zeros(gpu, out_channels * x.height * x.width)?;
        let y = GpuTensor::zeros(gpu, out_channels, x.height, x.width)?;
        head_into(gpu, rec, x, (weight, bias), tanh, &raw, &y)?;
        Ok(y)
    }

    /// [`head`] into buffers the caller made (tests poison them): `raw` for the matmul's
    /// product and `y`, both out channels x pixels.
    pub fn head_into(
        gpu: &Gpu,
        rec: &mut Recording,
        x: &GpuTensor,
        (weight, bias): (&GpuBuffer<f32>, &GpuBuffer<f32>),
        tanh: bool,
        raw: &GpuBuffer<f32>,
        y: &GpuTensor,
    ) -> Result<()> {
        let pixels = x.height * x.width;
        let out_channels = y.channels;
        check_shape("head output", y, (x.height, x.width))?;
        record_conv(
            gpu,
            rec,
            (&x.data, x.channels, (x.height, x.width)),
            weight,
            (1, 1, 0),
            (raw, out_channels, (x.height, x.width)),
        )?;
        let p = Uniform::new(
            gpu,
            &BiasParams {
                channels: out_channels as u32,
                pixels: pixels as u32,
                tanh: tanh as u32,
                _pad: 0,
            },
        )?;
        let n = out_channels * pixels;
        let g = groups(n, 256);
        rec.dispatch(Dispatch {
            kernel: "bias_act",
            buffers: &[&raw.buffer, &bias.buffer, &y.data.buffer, &p.buffer],
            workgroups: [g.min(65535), g.div_ceil(65535), 1],
        });
        Ok(())
    }

    pub(super) fn check_len(what: &str, b: &GpuBuffer<f32>, want: usize) -> Result<()> {
        if b.len() != want {
            return Err(Error::BadInput(format!(
                "{what}: buffer of {} values; expected {want}",
                b.len()
            )));
        }
        Ok(())
    }

    fn check_shape(what: &str, y: &GpuTensor, (h, w): (usize, usize)) -> Result<()> {
        check_len(what, &y.data, y.channels * h * w)?;
        if (y.height, y.width) != (h, w) {
            return Err(Error::BadInput(format!(
                "{what}: {}x{}; expected {h}x{w}",
                y.height, y.width
            )));
        }
        Ok(())
    }

    /// A transposed-convolution kernel (in, out, k, k) as the (out k k x in) matrix the
    /// matmul wants.
    pub fn transpose_kernel(w: &[f32], c_in: usize, c_out: usize, k: usize) -> Vec<f32> {
        let mut t = vec![0f32; w.len()];
        for i in 0..c_in {
            for o in 0..c_out {
                for kk in 0..k * k {
                    t[(o * k * k + kk) * c_in + i] = w[(i * c_out + o) * k * k + kk];
                }
            }
        }
        t
    }
}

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
