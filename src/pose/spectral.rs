//! The spectral step: the leading eigenvector of the clipped consistency matrix by power
//! iteration (`shaders/spectral_matvec.wgsl`, `shaders/normalize.wgsl`), on the GPU without a
//! readback per iteration (the host reads the convergence statistic every few iterations).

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

pub(crate) fn matvec_layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!(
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

pub(crate) fn normalize_layout() -> crate::gpu::kernels::HostLayout {
    crate::gpu::kernels::host_layout!("Params", NormParams { n, _pad })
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

/// Workgroups of `spectral_matvec.wgsl` for n rows: ROWS = 8 rows each.
fn matvec_groups(n: usize) -> u32 {
    (n as u32).div_ceil(8)
}

/// CPU twin of the matvec: `delta = None` is the plain `W x`.
pub fn matvec_cpu(w: &[f32], r: &[f32], x: &[f32], delta: Option<f32>) -> Vec<f32> {
    use rayon::prelude::*;
    let n = x.len();
    // Rows in parallel; each row's sum runs in the same order as on one thread.
    (0..n)
        .into_par_iter()
        .map(|i| {
            (0..n)
                .map(|j| {
                    let a = w[i * n + j];
                    let a = match delta {
                        Some(d) => (a * (d - r[i] - r[j])).max(0.0),
                        None => a,
                    };
                    a * x[j]
                })
                .sum()
        })
        .collect()
}

/// CPU twin of the normalisation: returns (|y|, |x_new - x|^2) and updates x.
pub fn normalize_cpu(y: &[f32], x: &mut [f32]) -> (f32, f32) {
    let norm = y.iter().map(|v| v * v).sum::<f32>().sqrt();
    let mut change = 0f32;
    for (xi, yi) in x.iter_mut().zip(y) {
        let v = if norm > 0.0 { yi / norm } else { *xi };
        change += (v - *xi) * (v - *xi);
        *xi = v;
    }
    (norm, change)
}

/// The result of a power iteration.
#[derive(Clone, Debug)]
pub struct Eigen {
    /// The unit eigenvector.
    pub vector: Vec<f32>,
    /// |A x| at the end: the leading eigenvalue when converged.
    pub value: f32,
    /// Iterations run.
    pub iterations: usize,
    /// Whether it converged within the tolerance.
    pub converged: bool,
}

/// Power iteration on the CPU; starts from the uniform positive vector (A is non-negative, so
/// the Perron vector is reached and stays non-negative). `w` is row-major, as the kernel
/// reads it; the CPU pipeline builds it column-major and calls [`power_iteration_columns`].
pub fn power_iteration_cpu(w: &[f32], r: &[f32], delta: f32, opts: &PowerIteration) -> Eigen {
    power_iteration_columns(&transposed(w, r.len()), r, delta, opts)
}

/// The `n x n` matrix `w` transposed.
pub fn transposed(w: &[f32], n: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let mut t = vec![0f32; n * n];
    // A band of 64 columns at a time: each task reads a short run of every row.
    const BAND: usize = 64;
    t.par_chunks_mut((BAND * n).max(1))
        .enumerate()
        .for_each(|(band, out)| {
            let j0 = band * BAND;
            for (i, row) in w.chunks_exact(n).enumerate() {
                for (dj, col) in out.chunks_exact_mut(n).enumerate() {
                    col[i] = row[j0 + dj];
                }
            }
        });
    t
}

/// Rows of y per task of the plain CPU matvec: two tasks per thread, so that each reads long runs
/// of every column (short runs with a long stride cost half the bandwidth at n = 2000), a
/// multiple of 8 (one AVX register), at least 64.
fn row_block(n: usize) -> usize {
    n.div_ceil(2 * rayon::current_num_threads())
        .next_multiple_of(8)
        .max(64)
}

/// y_i = sum_j A_ij x_j over a column-major matrix, in j order for every i (so the same sums as
/// one row at a time), vectorised across a block of rows; `y0` is where each sum starts.
fn column_matvec(columns: &[f32], x: &[f32], y0: f32) -> Vec<f32> {
    use rayon::prelude::*;
    let mut y = vec![y0; x.len()];
    let block = row_block(x.len());
    y.par_chunks_mut(block)
        .enumerate()
        .for_each(|(b, out)| rows_of(columns, x, b * block, out));
    y
}

crate::simd::simd_dispatch! {
    /// Rows `i0..i0 + out.len()` of [`column_matvec`], added into `out`: four columns per pass
    /// over the block, so that y is loaded and stored a quarter as often, each y_i still adding
    /// its terms in j order. (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn rows_of(columns: &[f32], x: &[f32], i0: usize, out: &mut [f32]) {
        let (n, m) = (x.len(), out.len());
        let col = |j: usize| &columns[j * n + i0..][..m];
        let quads = n / 4;
        for j in (0..quads).map(|q| 4 * q) {
            let (c0, c1, c2, c3) = (col(j), col(j + 1), col(j + 2), col(j + 3));
            let (x0, x1, x2, x3) = (x[j], x[j + 1], x[j + 2], x[j + 3]);
            for ((((yi, a0), a1), a2), a3) in out.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
                let mut y = *yi;
                y += a0 * x0;
                y += a1 * x1;
                y += a2 * x2;
                y += a3 * x3;
                *yi = y;
            }
        }
        for (j, &xj) in x.iter().enumerate().skip(4 * quads) {
            for (yi, a) in out.iter_mut().zip(col(j)) {
                *yi += a * xj;
            }
        }
    }
}

/// [`matvec_cpu`]'s plain `W x` from the column-major matrix: the same values to the bit (its
/// sums start at -0.0, as `Iterator::sum` of f32 does).
pub fn matvec_columns(columns: &[f32], x: &[f32]) -> Vec<f32> {
    column_matvec(columns, x, -0.0)
}

/// [`power_iteration_cpu`] on the column-major matrix: each call clips W under its own r,
/// `max(W_ij (delta - r_i - r_j), 0)`, into scratch memory and iterates on that copy, so W
/// itself is left as the consistency pass wrote it; the iterates are those of [`matvec_cpu`]
/// with `Some(delta)`.
pub fn power_iteration_columns(
    columns: &[f32],
    r: &[f32],
    delta: f32,
    opts: &PowerIteration,
) -> Eigen {
    let n = r.len();
    // delta - r_i - r_j evaluates as (delta - r_i) - r_j.
    let delta_i: Vec<f32> = r.iter().map(|ri| delta - ri).collect();
    // The clipped matrix is the same for every iteration of a call. Clipping each entry as it
    // was read cost three operations more per entry than the product and sum, and that bound
    // the matvec; clipped once, the iterations read a plain matrix (the same products, summed
    // in the same order, so the same bits).
    crate::scratch::with_scratch(n.div_ceil(CHUNK) * CHUNK * n, |clipped| {
        clip_chunks(columns, &delta_i, r, clipped);
        iterate(clipped, n, opts)
    })
}

/// Rows of the clipped matrix per chunk of [`clip_chunks`]: eight AVX registers of sums (four
/// AVX-512 ones), which stay in registers through the whole row of the matrix.
const CHUNK: usize = 64;

/// `out = max(W_ij (d_i - r_j), 0)` from the column-major W, in chunks of [`CHUNK`] rows: chunk
/// c holds rows `c * CHUNK..` of column 0, then of column 1, and so on (the last chunk padded
/// with zeros), so that a chunk's matvec reads one contiguous run. The chunks in parallel.
fn clip_chunks(columns: &[f32], d: &[f32], r: &[f32], out: &mut [f32]) {
    use rayon::prelude::*;
    let n = r.len();
    out.par_chunks_mut((CHUNK * n).max(1))
        .enumerate()
        .for_each(|(c, out)| {
            let i0 = c * CHUNK;
            let m = CHUNK.min(n - i0);
            for ((out, column), &rj) in out
                .chunks_exact_mut(CHUNK)
                .zip(columns.chunks_exact(n))
                .zip(r)
            {
                clip_column(&column[i0..i0 + m], &d[i0..i0 + m], rj, &mut out[..m]);
                out[m..].fill(0.0);
            }
        });
}

crate::simd::simd_dispatch! {
    /// One column's rows of [`clip_chunks`]. (Compiled for AVX-512 and AVX2 too: `crate::simd`.)
    fn clip_column(column: &[f32], d: &[f32], rj: f32, out: &mut [f32]) {
        for ((o, w), di) in out.iter_mut().zip(column).zip(d) {
            *o = (w * (di - rj)).max(0.0);
        }
    }
}

/// y = A x over the chunked clipped matrix of [`clip_chunks`], each y_i summed from +0.0 in j
/// order (the sums of [`column_matvec`] from 0.0, to the bit); the chunks in parallel.
fn chunked_matvec(chunks: &[f32], x: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let n = x.len();
    let mut y = vec![0f32; n];
    y.par_chunks_mut(CHUNK)
        .zip(chunks.par_chunks_exact((CHUNK * n).max(1)))
        .for_each(|(out, chunk)| {
            let sums = chunk_rows(chunk, x);
            out.copy_from_slice(&sums[..out.len()]);
        });
    y
}

crate::simd::simd_dispatch! {
    /// One chunk's [`CHUNK`] sums: one column's run added into all of them per step, so each
    /// sum is a chain of its own and the registers' chains overlap. (Compiled for AVX-512 and
    /// AVX2 too: `crate::simd`.)
    fn chunk_rows(chunk: &[f32], x: &[f32]) -> [f32; CHUNK] {
        let mut sums = [0f32; CHUNK];
        for (column, &xj) in chunk.chunks_exact(CHUNK).zip(x) {
            for (s, a) in sums.iter_mut().zip(column) {
                *s += a * xj;
            }
        }
        sums
    }
}

/// The power iteration on an already clipped matrix in chunks ([`clip_chunks`]).
fn iterate(clipped: &[f32], n: usize, opts: &PowerIteration) -> Eigen {
    let matvec = |x: &[f32]| chunked_matvec(clipped, x);
    let mut x = vec![1.0 / (n as f32).sqrt(); n];
    let mut value = 0.0;
    for it in 1..=opts.max_iterations {
        let y = matvec(&x);
        let (norm, change) = normalize_cpu(&y, &mut x);
        value = norm;
        if it % opts.check_every == 0 && change < opts.tolerance {
            return Eigen {
                vector: x,
                value,
                iterations: it,
                converged: true,
            };
        }
    }
    Eigen {
        vector: x,
        value,
        iterations: opts.max_iterations,
        converged: false,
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
            kernel: "spectral_matvec",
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
            kernel: "spectral_matvec",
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
            kernel: "normalize",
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
            kernel: "normalize",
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
        compute: crate::scan::Compute<'a>,
        cands: &[super::Candidate],
        g: &super::Sigmas,
        min_sep: f32,
    ) -> Result<Self> {
        use super::consistency::{consistency_cpu_columns, consistency_gpu_into};
        Ok(match compute {
            crate::scan::Compute::Cpu => SpectralWeights::Cpu {
                columns: consistency_cpu_columns(cands, g, min_sep).into(),
                n: cands.len(),
            },
            crate::scan::Compute::Gpu(gpu) => {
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
