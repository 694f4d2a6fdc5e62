//! The power iteration's CPU twin: the consistency matrix by columns or in chunks, clipped and iterated.

use super::*;

/// Workgroups of `spectral_matvec.wgsl` for n rows: ROWS = 8 rows each.
pub(super) fn matvec_groups(n: usize) -> u32 {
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
pub(super) fn row_block(n: usize) -> usize {
    n.div_ceil(2 * rayon::current_num_threads())
        .next_multiple_of(8)
        .max(64)
}

/// y_i = sum_j A_ij x_j over a column-major matrix, in j order for every i (so the same sums as
/// one row at a time), vectorised across a block of rows; `y0` is where each sum starts.
pub(super) fn column_matvec(columns: &[f32], x: &[f32], y0: f32) -> Vec<f32> {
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
pub(super) const CHUNK: usize = 64;

/// `out = max(W_ij (d_i - r_j), 0)` from the column-major W, in chunks of [`CHUNK`] rows: chunk
/// c holds rows `c * CHUNK..` of column 0, then of column 1, and so on (the last chunk padded
/// with zeros), so that a chunk's matvec reads one contiguous run. The chunks in parallel.
pub(super) fn clip_chunks(columns: &[f32], d: &[f32], r: &[f32], out: &mut [f32]) {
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
pub(super) fn chunked_matvec(chunks: &[f32], x: &[f32]) -> Vec<f32> {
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
pub(super) fn iterate(clipped: &[f32], n: usize, opts: &PowerIteration) -> Eigen {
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
