//! The spectral step: the leading eigenvector of the clipped consistency matrix by power
//! iteration (`shaders/spectral_matvec.wgsl`, `shaders/normalize.wgsl`), on the GPU without a
//! readback per iteration (the host reads the convergence statistic every few iterations).

mod cpu;

pub use cpu::*;

use crate::error::Result;
use crate::gpu::{Dispatch, Gpu, GpuBuffer, Uniform};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MatvecParams {
    n: u32,
    plain: u32,
    _pad: [u32; 2],
    delta: f32,
    _pad1: [f32; 3],
}

pub(crate) fn matvec_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!(
        "Params",
        MatvecParams {
            n,
            plain,
            _pad,
            delta,
            _pad1
        }
    )
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct NormParams {
    n: u32,
    _pad: [u32; 3],
}

pub(crate) fn normalize_layout() -> crate::gpu::layout::HostLayout {
    crate::gpu::layout::host_layout!("Params", NormParams { n, _pad })
}

/// How the power iteration stops.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowerIteration {
    /// Iterations at most.
    pub max_iterations: usize,
    /// Stop when |x_new - x|^2 falls below this.
    pub tolerance: f32,
    /// Iterations per submission between convergence checks.
    pub check_every: usize,
}

impl Default for PowerIteration {
    fn default() -> Self {
        PowerIteration {
            max_iterations: 300,
            tolerance: 1e-10,
            check_every: 10,
        }
    }
}

/// GPU buffers of one spectral problem: W stays on the GPU across the alternations.
pub struct SpectralGpu<'a> {
    gpu: &'a Gpu,
    n: usize,
    /// The consistency matrix W (n x n).
    pub w: &'a GpuBuffer<f32>,
    r: GpuBuffer<f32>,
    x: GpuBuffer<f32>,
    y: GpuBuffer<f32>,
    stats: GpuBuffer<f32>,
    norm_params: Uniform<NormParams>,
}

impl<'a> SpectralGpu<'a> {
    /// Buffers for an n x n problem on `w`.
    pub fn new(gpu: &'a Gpu, w: &'a GpuBuffer<f32>, n: usize) -> Result<Self> {
        Ok(SpectralGpu {
            gpu,
            n,
            w,
            r: GpuBuffer::zeros(gpu, n)?,
            x: GpuBuffer::zeros(gpu, n)?,
            y: GpuBuffer::zeros(gpu, n)?,
            stats: GpuBuffer::zeros(gpu, 2)?,
            norm_params: Uniform::new(
                gpu,
                &NormParams {
                    n: n as u32,
                    _pad: [0; 3],
                },
            )?,
        })
    }

    fn matvec_params(&self, delta: Option<f32>) -> Result<Uniform<MatvecParams>> {
        Uniform::new(
            self.gpu,
            &MatvecParams {
                n: self.n as u32,
                plain: delta.is_none() as u32,
                _pad: [0; 2],
                delta: delta.unwrap_or(0.0),
                _pad1: [0.0; 3],
            },
        )
    }

    /// The normalisation's buffers: y in, x updated, statistics out.
    fn norm_buffers(&self) -> [&wgpu::Buffer; 4] {
        [
            &self.y.buffer,
            &self.x.buffer,
            &self.stats.buffer,
            &self.norm_params.buffer,
        ]
    }

    /// Fills the kernels' outputs (the product and the statistics) with `value`: tests poison
    /// them so that an element the kernels skip cannot pass.
    pub fn fill_outputs(&self, value: f32) -> Result<()> {
        self.y.write(self.gpu, &vec![value; self.n])?;
        self.stats.write(self.gpu, &[value; 2])
    }

    /// `W x` (or the clipped `A x` with `delta`) for a given x, read back.
    pub fn matvec(&self, r: &[f32], x: &[f32], delta: Option<f32>) -> Result<Vec<f32>> {
        self.r.write(self.gpu, r)?;
        self.x.write(self.gpu, x)?;
        let p = self.matvec_params(delta)?;
        self.gpu.run(&[Dispatch {
            kernel: crate::gpu::shaders::kernel::SPECTRAL_MATVEC,
            buffers: &[
                &self.w.buffer,
                &self.r.buffer,
                &self.x.buffer,
                &self.y.buffer,
                &p.buffer,
            ],
            workgroups: [matvec_groups(self.n), 1, 1],
        }])?;
        self.y.read(self.gpu)
    }

    /// The leading eigenvector of A = max(0, W (delta - r_i - r_j)).
    pub fn power_iteration(&self, r: &[f32], delta: f32, opts: &PowerIteration) -> Result<Eigen> {
        let n = self.n;
        self.r.write(self.gpu, r)?;
        self.x.write(self.gpu, &vec![1.0 / (n as f32).sqrt(); n])?;
        let p = self.matvec_params(Some(delta))?;
        let matvec = Dispatch {
            kernel: crate::gpu::shaders::kernel::SPECTRAL_MATVEC,
            buffers: &[
                &self.w.buffer,
                &self.r.buffer,
                &self.x.buffer,
                &self.y.buffer,
                &p.buffer,
            ],
            workgroups: [matvec_groups(n), 1, 1],
        };
        let norm_buffers = self.norm_buffers();
        let normalize = Dispatch {
            kernel: crate::gpu::shaders::kernel::NORMALIZE,
            buffers: &norm_buffers,
            workgroups: [1, 1, 1],
        };
        let mut done = 0;
        let mut stats = vec![0.0; 2];
        while done < opts.max_iterations {
            let batch = opts.check_every.min(opts.max_iterations - done).max(1);
            let mut list = Vec::with_capacity(2 * batch);
            for _ in 0..batch {
                list.push(matvec);
                list.push(normalize);
            }
            self.gpu.run(&list)?;
            done += batch;
            stats = self.stats.read(self.gpu)?;
            if stats[1] < opts.tolerance {
                return Ok(Eigen {
                    vector: self.x.read(self.gpu)?,
                    value: stats[0],
                    iterations: done,
                    converged: true,
                });
            }
        }
        Ok(Eigen {
            vector: self.x.read(self.gpu)?,
            value: stats[0],
            iterations: done,
            converged: false,
        })
    }

    /// Runs one matvec + normalise into the stored x (for the kernel test).
    pub fn normalize_once(&self, y: &[f32], x: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        self.y.write(self.gpu, y)?;
        self.x.write(self.gpu, x)?;
        self.gpu.run(&[Dispatch {
            kernel: crate::gpu::shaders::kernel::NORMALIZE,
            buffers: &self.norm_buffers(),
            workgroups: [1, 1, 1],
        }])?;
        Ok((self.x.read(self.gpu)?, self.stats.read(self.gpu)?))
    }
}

/// The spectral step's parameters (DESIGN.md §4.4): the residual clip of W and how the
/// power iteration stops.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpectralStep {
    /// W_ij is clipped to max(0, W_ij (delta - r_i - r_j)).
    pub delta: f32,
    /// The power iteration that finds the leading eigenvector.
    pub power: PowerIteration,
}

/// Upper bound on power-iteration counts from a parameter file.
pub use crate::limits::MAX_POWER_ITERATIONS;

impl Default for SpectralStep {
    fn default() -> Self {
        SpectralStep {
            delta: 50.0,
            power: PowerIteration::default(),
        }
    }
}

impl SpectralStep {
    pub(super) fn check(&self) -> std::result::Result<(), String> {
        use super::{check_count, check_scale};
        check_count(
            "spectral.power.max_iterations",
            self.power.max_iterations,
            1,
            MAX_POWER_ITERATIONS,
        )?;
        check_count(
            "spectral.power.check_every",
            self.power.check_every,
            1,
            MAX_POWER_ITERATIONS,
        )?;
        check_scale("spectral.delta", self.delta as f64)?;
        check_scale("spectral.power.tolerance", self.power.tolerance as f64)
    }
}

/// The consistency matrix of one problem, on the GPU or the CPU, ready for spectral steps.
pub(super) enum SpectralWeights<'a> {
    /// W column-major (see [`consistency_cpu_columns`](super::consistency::consistency_cpu_columns)),
    /// or borrowed where it is a whole matrix another problem built.
    Cpu {
        columns: std::borrow::Cow<'a, [f32]>,
        n: usize,
    },
    Gpu {
        gpu: &'a Gpu,
        w: GpuBuffer<f32>,
        n: usize,
    },
}

impl<'a> SpectralWeights<'a> {
    pub(super) fn new(
        compute: crate::gpu::Compute<'a>,
        cands: &[super::Candidate],
        g: &super::Sigmas,
        min_sep: f32,
    ) -> Result<Self> {
        use super::consistency::{consistency_cpu_columns, consistency_gpu_into};
        Ok(match compute {
            crate::gpu::Compute::Cpu => SpectralWeights::Cpu {
                columns: consistency_cpu_columns(cands, g, min_sep).into(),
                n: cands.len(),
            },
            crate::gpu::Compute::Gpu(gpu) => {
                let c = GpuBuffer::from_slice(gpu, cands)?;
                let w = GpuBuffer::<f32>::zeros(gpu, cands.len() * cands.len())?;
                consistency_gpu_into(gpu, &c, g, min_sep, &w)?;
                SpectralWeights::Gpu {
                    gpu,
                    w,
                    n: cands.len(),
                }
            }
        })
    }

    /// The problem of the candidates `keep` (indices, ascending) of a CPU problem: W's entries
    /// depend on their two candidates alone, so its rows and columns `keep` are the matrix that
    /// [`SpectralWeights::new`] would build for them, to the bit. All of them borrow it.
    pub(super) fn restricted(&self, keep: &[usize]) -> Option<SpectralWeights<'_>> {
        let &SpectralWeights::Cpu { ref columns, n } = self else {
            return None;
        };
        Some(SpectralWeights::Cpu {
            columns: if keep.len() == n {
                std::borrow::Cow::Borrowed(&columns[..])
            } else {
                sub_matrix(columns, n, keep).into()
            },
            n: keep.len(),
        })
    }

    /// The spectral weights a_c = prior_c x_c (W x)_c of DESIGN.md §4.4 under residuals `r`,
    /// and the leading eigenvalue per candidate.
    pub(super) fn weights(
        &self,
        r: &[f64],
        p: &SpectralStep,
        prior: &[f64],
    ) -> Result<(Vec<f64>, f64)> {
        let r32: Vec<f32> = r.iter().map(|v| *v as f32).collect();
        let (eigen, wx) = match self {
            SpectralWeights::Cpu { columns, .. } => {
                let e = power_iteration_columns(columns, &r32, p.delta, &p.power);
                let wx = matvec_columns(columns, &e.vector);
                (e, wx)
            }
            SpectralWeights::Gpu { gpu, w, n } => {
                let s = SpectralGpu::new(gpu, w, *n)?;
                let e = s.power_iteration(&r32, p.delta, &p.power)?;
                let wx = s.matvec(&r32, &e.vector, None)?;
                (e, wx)
            }
        };
        let a: Vec<f64> = eigen
            .vector
            .iter()
            .zip(&wx)
            .zip(prior)
            .map(|((x, y), p)| (x.max(0.0) as f64) * (y.max(0.0) as f64) * p)
            .collect();
        Ok((a, eigen.value as f64 / r.len() as f64))
    }
}

/// Rows and columns `keep` of the `n x n` matrix `w` (either order: the same indices for both).
pub fn sub_matrix(w: &[f32], n: usize, keep: &[usize]) -> Vec<f32> {
    use rayon::prelude::*;
    let m = keep.len();
    let mut out = vec![0f32; m * m];
    out.par_chunks_mut(m.max(1))
        .zip(keep.par_iter())
        .for_each(|(line, &k)| {
            let src = &w[k * n..][..n];
            for (v, &i) in line.iter_mut().zip(keep) {
                *v = src[i];
            }
        });
    out
}
