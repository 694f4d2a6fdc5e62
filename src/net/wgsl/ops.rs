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
        kernel: crate::gpu::shaders::kernel::COL2IM_TRANSPOSED,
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
        kernel: crate::gpu::shaders::kernel::GROUPNORM_LEAKY,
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
        kernel: crate::gpu::shaders::kernel::BIAS_ACT,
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
