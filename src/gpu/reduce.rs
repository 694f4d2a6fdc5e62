//! Parallel reduction of an f32 buffer to one value: `shaders/reduce.wgsl` and its CPU twin.

use super::{Dispatch, Gpu, GpuBuffer, Uniform};
use crate::error::{Error, Result};

const WG: usize = 256;
/// Workgroups of the first pass; the second pass folds their partials in one workgroup.
const MAX_GROUPS: usize = 256;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
/// How [`reduce_into`] combines values.
pub enum ReduceOp {
    /// The sum.
    Sum,
    /// The largest value.
    Max,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    op: u32,
    _pad: [u32; 2],
}

pub(crate) fn layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!("Params", Params { n, op, _pad })
}

fn op_code(op: ReduceOp) -> u32 {
    match op {
        ReduceOp::Sum => 0,
        ReduceOp::Max => 1,
    }
}

fn first_pass_groups(n: usize) -> usize {
    n.div_ceil(WG).clamp(1, MAX_GROUPS)
}

/// Reduces `input` on the GPU (two dispatches in one submission, one float read back).
/// The max of an empty buffer is `f32::MIN`; its sum is 0.
pub fn reduce(gpu: &Gpu, input: &GpuBuffer<f32>, op: ReduceOp) -> Result<f32> {
    let partials = GpuBuffer::<f32>::zeros(gpu, partials_len(input.len()))?;
    let result = GpuBuffer::<f32>::zeros(gpu, 1)?;
    reduce_into(gpu, input, op, &partials, &result)
}

/// The length of the first pass's output for `n` inputs.
pub fn partials_len(n: usize) -> usize {
    first_pass_groups(n)
}

/// [`reduce`] through buffers the caller made (tests poison them): `partials` of
/// [`partials_len`] values and `result` of one.
pub fn reduce_into(
    gpu: &Gpu,
    input: &GpuBuffer<f32>,
    op: ReduceOp,
    partials: &GpuBuffer<f32>,
    result: &GpuBuffer<f32>,
) -> Result<f32> {
    let groups = first_pass_groups(input.len());
    if partials.len() != groups || result.len() != 1 {
        return Err(Error::BadInput(format!(
            "reduce: {} partials and {} results; expected {groups} and 1",
            partials.len(),
            result.len()
        )));
    }
    let p1 = Uniform::new(
        gpu,
        &Params {
            n: input.len() as u32,
            op: op_code(op),
            _pad: [0; 2],
        },
    )?;
    let p2 = Uniform::new(
        gpu,
        &Params {
            n: groups as u32,
            op: op_code(op),
            _pad: [0; 2],
        },
    )?;
    gpu.run(&[
        Dispatch {
            kernel: crate::gpu::shaders::kernel::REDUCE,
            buffers: &[&input.buffer, &partials.buffer, &p1.buffer],
            workgroups: [groups as u32, 1, 1],
        },
        Dispatch {
            kernel: crate::gpu::shaders::kernel::REDUCE,
            buffers: &[&partials.buffer, &result.buffer, &p2.buffer],
            workgroups: [1, 1, 1],
        },
    ])?;
    Ok(result.read(gpu)?[0])
}

/// One workgroup pass of the kernel, folded in the kernel's order.
fn pass_cpu(input: &[f32], groups: usize, op: ReduceOp) -> Vec<f32> {
    let combine = |a: f32, b: f32| match op {
        ReduceOp::Sum => a + b,
        ReduceOp::Max => a.max(b),
    };
    let init = match op {
        ReduceOp::Sum => 0.0,
        ReduceOp::Max => f32::MIN,
    };
    let stride = groups * WG;
    (0..groups)
        .map(|g| {
            let mut partial: Vec<f32> = (0..WG)
                .map(|l| {
                    input
                        .iter()
                        .skip(g * WG + l)
                        .step_by(stride)
                        .fold(init, |a, &x| combine(a, x))
                })
                .collect();
            let mut width = WG / 2;
            while width > 0 {
                for l in 0..width {
                    partial[l] = combine(partial[l], partial[l + width]);
                }
                width /= 2;
            }
            partial[0]
        })
        .collect()
}

/// CPU twin of [`reduce`]: the same partition and folding order.
pub fn reduce_cpu(input: &[f32], op: ReduceOp) -> f32 {
    let groups = first_pass_groups(input.len());
    let partials = pass_cpu(input, groups, op);
    pass_cpu(&partials, 1, op)[0]
}
