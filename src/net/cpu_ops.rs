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

/// Where the taps of a k x k window land: the `small` grid (a convolution's output, a
/// transposed convolution's input) against the `big` one (a convolution's input, a transposed
/// convolution's output). Tap (ky, kx) of small pixel (y, x) is big pixel
/// (y*s + ky - p, (x*s + kx - p) mod W): rows outside the big grid are zero padding, columns
/// wrap around the panorama.
#[derive(Clone, Copy, Debug)]
struct Window {
    k: usize,
    stride: usize,
    padding: usize,
    small: (usize, usize),
    big: (usize, usize),
}

impl Window {
    fn small_len(&self) -> usize {
        self.small.0 * self.small.1
    }

    fn big_len(&self) -> usize {
        self.big.0 * self.big.1
    }

    /// A 1 x 1 window without stride or padding: im2col would copy the input as it is.
    fn is_identity(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.padding == 0
    }

    /// The big row of tap row `ky` for small row `y`, if inside the grid.
    fn big_row(&self, y: usize, ky: usize) -> Option<usize> {
        let r = (y * self.stride + ky).checked_sub(self.padding)?;
        (r < self.big.0).then_some(r)
    }

    /// Per tap column kx, the small columns as runs whose big columns step by the stride
    /// (`(x*s + kx - p) mod W`, cut where it wraps around), in the order of x: so that the
    /// inner loops copy or add whole runs and do no division.
    fn column_runs(&self) -> Vec<Vec<Run>> {
        let w = self.big.1;
        (0..self.k)
            .map(|kx| {
                let mut runs: Vec<Run> = Vec::new();
                for x in 0..self.small.1 {
                    let c = (x * self.stride + kx + w - self.padding) % w;
                    match runs.last_mut() {
                        Some(r) if r.c0 + r.len * self.stride == c => r.len += 1,
                        _ => runs.push(Run {
                            x0: x,
                            c0: c,
                            len: 1,
                        }),
                    }
                }
                runs
            })
            .collect()
    }

    /// im2col: `cols[(c*k*k + ky*k + kx) * small + y*w + x]` = the big pixel under that tap
    /// (zero in the padding), for each of `channels` planes of `big`.
    fn gather(&self, big: &[f32], cols: &mut [f32]) {
        let (n, kk, w) = (self.small_len(), self.k * self.k, self.small.1);
        let runs = self.column_runs();
        cols.par_chunks_mut(kk * n)
            .zip(big.par_chunks(self.big_len()))
            .for_each(|(cols, plane)| {
                for (tap, row) in cols.chunks_mut(n).enumerate() {
                    let (ky, kx) = (tap / self.k, tap % self.k);
                    for y in 0..self.small.0 {
                        let dst = &mut row[y * w..][..w];
                        match self.big_row(y, ky) {
                            None => dst.fill(0.0),
                            Some(r) => {
                                let src = &plane[r * self.big.1..][..self.big.1];
                                for run in &runs[kx] {
                                    run.copy(self.stride, src, dst);
                                }
                            }
                        }
                    }
                }
            });
    }

    /// col2im, the adjoint of [`Window::gather`]: adds every column entry onto its big pixel
    /// (each pixel's addends in the order of the taps, rows and columns, as one loop would).
    fn scatter_add(&self, cols: &[f32], big: &mut [f32]) {
        if self.stride == 2 && self.big.1 == 2 * self.small.1 {
            return self.scatter_add_stride2(cols, big);
        }
        self.scatter_add_runs(cols, big);
    }

    /// [`Window::scatter_add`] by runs of columns: any window.
    fn scatter_add_runs(&self, cols: &[f32], big: &mut [f32]) {
        let (n, kk, w) = (self.small_len(), self.k * self.k, self.small.1);
        let runs = self.column_runs();
        big.par_chunks_mut(self.big_len())
            .zip(cols.par_chunks(kk * n))
            .for_each(|(plane, cols)| {
                for (tap, row) in cols.chunks(n).enumerate() {
                    let (ky, kx) = (tap / self.k, tap % self.k);
                    for y in 0..self.small.0 {
                        if let Some(r) = self.big_row(y, ky) {
                            let dst = &mut plane[r * self.big.1..][..self.big.1];
                            for run in &runs[kx] {
                                run.add(self.stride, &row[y * w..][..w], dst);
                            }
                        }
                    }
                }
            });
    }

    /// [`Window::scatter_add`] for stride 2 onto a big grid twice as wide as the small one (the
    /// network's 4 x 4 layers): a big row at a time, its even and odd columns apart, so that
    /// each tap adds a small row onto one of them as two contiguous runs (the wrap-around cuts
    /// it) instead of onto every other value; then the two are interleaved into the row. Every
    /// big pixel still adds its addends onto its value in the order of the taps, as the runs
    /// do: the same bits.
    fn scatter_add_stride2(&self, cols: &[f32], big: &mut [f32]) {
        let (n, kk, w) = (self.small_len(), self.k * self.k, self.small.1);
        big.par_chunks_mut(self.big_len())
            .zip(cols.par_chunks(kk * n))
            .for_each(|(plane, cols)| {
                // Even and odd columns of one big row.
                let mut halves = vec![0f32; 2 * w];
                for (r, row) in plane.chunks_exact_mut(2 * w).enumerate() {
                    // From the row's own values, so that each sum starts where the runs' does.
                    let (even, odd) = halves.split_at_mut(w);
                    for ((pair, e), o) in row.chunks_exact(2).zip(even).zip(odd) {
                        (*e, *o) = (pair[0], pair[1]);
                    }
                    for (tap, tap_cols) in cols.chunks_exact(n).enumerate() {
                        let (ky, kx) = (tap / self.k, tap % self.k);
                        // The small row y with 2 y + ky - p = r.
                        let Some(t) = (r + self.padding).checked_sub(ky) else {
                            continue;
                        };
                        if t % 2 != 0 || t / 2 >= self.small.0 {
                            continue;
                        }
                        let src = &tap_cols[t / 2 * w..][..w];
                        // Small column x lands on big column (2 x + kx - p) mod 2w: half
                        // (kx - p) mod 2, at (x + off) mod w.
                        let d = kx as isize - self.padding as isize;
                        let parity = d.rem_euclid(2) as usize;
                        let off = ((d - parity as isize) / 2).rem_euclid(w as isize) as usize;
                        let dst = &mut halves[parity * w..][..w];
                        let (head, tail) = src.split_at(w - off);
                        for (o, v) in dst[off..].iter_mut().zip(head) {
                            *o += v;
                        }
                        for (o, v) in dst[..off].iter_mut().zip(tail) {
                            *o += v;
                        }
                    }
                    let (even, odd) = halves.split_at(w);
                    for ((pair, e), o) in row.chunks_exact_mut(2).zip(even).zip(odd) {
                        (pair[0], pair[1]) = (*e, *o);
                    }
                }
            });
    }
}

/// Small columns `x0..x0 + len` under big columns `c0, c0 + s, ...` (one tap column).
#[derive(Clone, Copy, Debug)]
struct Run {
    x0: usize,
    c0: usize,
    len: usize,
}

impl Run {
    /// `small[x] = big[c]` over the run, for a big row and a small row.
    fn copy(&self, stride: usize, big: &[f32], small: &mut [f32]) {
        let dst = &mut small[self.x0..][..self.len];
        let src = &big[self.c0..];
        match stride {
            1 => dst.copy_from_slice(&src[..self.len]),
            2 => {
                for (d, pair) in dst.iter_mut().zip(src.chunks(2)) {
                    *d = pair[0];
                }
            }
            s => {
                for (d, v) in dst.iter_mut().zip(src.iter().step_by(s)) {
                    *d = *v;
                }
            }
        }
    }

    /// `big[c] += small[x]` over the run, in the order of x.
    fn add(&self, stride: usize, small: &[f32], big: &mut [f32]) {
        let src = &small[self.x0..][..self.len];
        let dst = &mut big[self.c0..];
        match stride {
            1 => {
                for (d, v) in dst[..self.len].iter_mut().zip(src) {
                    *d += v;
                }
            }
            2 => {
                for (pair, v) in dst.chunks_mut(2).zip(src) {
                    pair[0] += v;
                }
            }
            s => {
                for (d, v) in dst.iter_mut().step_by(s).zip(src) {
                    *d += v;
                }
            }
        }
    }
}

/// `c = a · b` (or `c += a · b`), with a m x k and b k x n, each stored row-major or, when its
/// flag says so, transposed: sgemm's kernels over all of rayon's threads (the CPU path's
/// products, also the roofline bench's CPU reference).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    dims: (usize, usize, usize),
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    b_transposed: bool,
    c: &mut [f32],
    accumulate: bool,
) {
    // SAFETY: c is initialised, so it may be read when accumulating.
    unsafe {
        gemm_raw(
            dims,
            a,
            a_transposed,
            b,
            b_transposed,
            (c.as_mut_ptr(), c.len()),
            accumulate,
            rayon::current_num_threads(),
        )
    }
}

/// [`gemm`] writing `c = a · b` into memory not yet initialised (an op's fresh output): sgemm
/// reads no value of c when beta is 0, and writes every one.
fn gemm_uninit(
    dims: (usize, usize, usize),
    a: &[f32],
    b: &[f32],
    c: &mut [std::mem::MaybeUninit<f32>],
) {
    // SAFETY: not accumulating, sgemm only writes c.
    unsafe {
        gemm_raw(
            dims,
            a,
            false,
            b,
            false,
            (c.as_mut_ptr().cast(), c.len()),
            false,
            rayon::current_num_threads(),
        )
    }
}

/// A pointer to an output that several threads write, each its own part (gemm's blocks of
/// `c`), which the borrow checker cannot see; the one way a raw pointer crosses threads here.
#[derive(Clone, Copy)]
struct SharedMut<T>(*mut T);

// SAFETY: only the disjoint parts each thread writes are reached through it (see its uses).
unsafe impl<T> Send for SharedMut<T> {}
// SAFETY: as for Send: no two threads reach the same element.
unsafe impl<T> Sync for SharedMut<T> {}

impl<T> SharedMut<T> {
    /// The pointer (a method, so that closures capture the wrapper, not the bare field).
    fn get(self) -> *mut T {
        self.0
    }
}

/// [`gemm`] in at most `threads` blocks.
///
/// # Safety
/// `c` points to `c.1` writable values, initialised when `accumulate` is set.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    b_transposed: bool,
    c: (*mut f32, usize),
    accumulate: bool,
    threads: usize,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.1 >= m * n);
    let (rsa, csa) = if a_transposed { (1, m) } else { (k, 1) };
    let (rsb, csb) = if b_transposed { (1, k) } else { (n, 1) };
    let beta = if accumulate { 1.0 } else { 0.0 };
    // (rows, columns, left operand with its row and column strides, right operand, c's
    // strides). Few output rows over many pixels (the thin layers): sgemm's kernels fill far
    // better computing cᵀ = bᵀ aᵀ, the same operands through swapped strides, written straight
    // into c's layout; 1.5-3x faster here, with the same bits.
    let (rows, cols, (l, rsl, csl), (r, rsr, csr), (rsc, csc)) = if m <= 64 && n > m {
        (n, m, (b, csb, rsb), (a, csa, rsa), (1, n))
    } else {
        (m, n, (a, rsa, csa), (b, rsb, csb), (n, 1))
    };
    // sgemm runs on one thread; rayon splits the longer side of c into a block per thread.
    // Each value of c is still one sgemm kernel's sum over k in the same blocks of k, so the
    // split does not change the bits. (sgemm's own threads spun on sched_yield between the
    // calls, competing with rayon's for the two cores.)
    let split_rows = rows >= cols;
    let long = if split_rows { rows } else { cols };
    let blocks = if 2 * rows * k * cols < MIN_SPLIT_FLOPS {
        1
    } else {
        threads.min(long.div_ceil(16))
    };
    let step = long.div_ceil(blocks).next_multiple_of(16).min(long);
    let c = SharedMut(c.0);
    let block = |start: usize| {
        let len = step.min(long - start);
        let (rows, cols) = if split_rows { (len, cols) } else { (rows, len) };
        let (l_at, r_at, c_at) = if split_rows {
            (start * rsl, 0, start * rsc)
        } else {
            (0, start * csr, start * csc)
        };
        // SAFETY: the strides address only elements inside the slices, checked above; a
        // block writes its own rows (or columns) of c; sgemm reads c only when beta is 1.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                k,
                cols,
                1.0,
                l.as_ptr().add(l_at),
                rsl as isize,
                csl as isize,
                r.as_ptr().add(r_at),
                rsr as isize,
                csr as isize,
                beta,
                c.get().add(c_at),
                rsc as isize,
                csc as isize,
            );
        }
    };
    if blocks == 1 {
        block(0);
    } else {
        (0..long.div_ceil(step))
            .into_par_iter()
            .for_each(|i| block(i * step));
    }
}

/// Products below this many flops run as one sgemm call, on the caller's thread.
const MIN_SPLIT_FLOPS: usize = 1 << 20;

/// `c (+)= a · bᵀ` for a m x k and b n x k, both row-major: the weight gradients, whose rows
/// run over every pixel. When the product is small and k long (the thin full-resolution
/// layers: 8 x 36 outputs over 16384 pixels), sgemm's packing costs several times the
/// arithmetic, so each entry is then a dot product of two contiguous rows, split over k.
fn gemm_weight_grad(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    accumulate: bool,
) {
    if m * n > 512 || k < 4096 {
        return gemm((m, k, n), a, false, b, true, c, accumulate);
    }
    const CHUNK: usize = 1024;
    let parts: Vec<Vec<f32>> = (0..k.div_ceil(CHUNK))
        .into_par_iter()
        .map(|q| {
            let ks = q * CHUNK..((q + 1) * CHUNK).min(k);
            let mut out = vec![0.0; m * n];
            for (i, out) in out.chunks_mut(n).enumerate() {
                let row = &a[i * k..][ks.clone()];
                for (j, o) in out.iter_mut().enumerate() {
                    *o = dot(row, &b[j * k..][ks.clone()]);
                }
            }
            out
        })
        .collect();
    if !accumulate {
        c[..m * n].fill(0.0);
    }
    for part in parts {
        for (c, v) in c.iter_mut().zip(part) {
            *c += v;
        }
    }
}

/// Σ a_i b_i over 16 lanes (so that it vectorises), then the tail.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for ((l, x), y) in lanes.iter_mut().zip(x).zip(y) {
            *l += x * y;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        bail!("{what}: only f32 is supported")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("{what}: the input must be contiguous"),
    }
}

fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// The gradient of an op's input, shaped like it, when the input needs one.
fn input_grad(wanted: bool, grad: Vec<f32>, input: &Tensor) -> Result<Option<Tensor>> {
    wanted
        .then(|| Tensor::from_vec(grad, input.shape(), input.device()))
        .transpose()
}

fn dims4(l: &Layout, what: &str) -> Result<(usize, usize, usize, usize)> {
    match l.shape().dims() {
        &[a, b, c, d] => Ok((a, b, c, d)),
        d => bail!("{what}: expected 4 dimensions, got {d:?}"),
    }
}

/// k x k convolution, weight (out, in, k, k), no bias; circular along the width.
struct Conv {
    stride: usize,
    padding: usize,
}

impl Conv {
    fn window(&self, x: (usize, usize), k: usize) -> Result<Window> {
        let (h, w) = x;
        if h + 2 * self.padding < k || self.padding > w {
            bail!("conv: input {h}x{w} too small for kernel {k}");
        }
        let out = |d: usize| (d + 2 * self.padding - k) / self.stride + 1;
        Ok(Window {
            k,
            stride: self.stride,
            padding: self.padding,
            small: (out(h), out(w)),
            big: (h, w),
        })
    }
}

impl CustomOp2 for Conv {
    fn name(&self) -> &'static str {
        "conv2d-circular"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, wt) = (f32_slice(s1, l1, "conv")?, f32_slice(s2, l2, "conv")?);
        let (b, c_in, h, w) = dims4(l1, "conv")?;
        let (c_out, c_in_w, k, _) = dims4(l2, "conv")?;
        if c_in != c_in_w {
            bail!("conv: input has {c_in} channels, the weight expects {c_in_w}");
        }
        let win = self.window((h, w), k)?;
        let (n, rows) = (win.small_len(), c_in * k * k);
        let mut y = Vec::with_capacity(b * c_out * n);
        let out = &mut y.spare_capacity_mut()[..b * c_out * n];
        if win.is_identity() {
            // A 1 x 1 convolution (the heads): the input is its own im2col matrix.
            for (x, y) in x.chunks(c_in * h * w).zip(out.chunks_mut(c_out * n)) {
                gemm_uninit((c_out, rows, n), wt, x, y);
            }
        } else {
            crate::scratch::with_scratch(rows * n, |cols| {
                for (x, y) in x.chunks(c_in * h * w).zip(out.chunks_mut(c_out * n)) {
                    win.gather(x, cols);
                    gemm_uninit((c_out, rows, n), wt, cols, y);
                }
            });
        }
        // SAFETY: every value was written by a product above.
        unsafe { y.set_len(b * c_out * n) };
        let shape = Shape::from((b, c_out, win.small.0, win.small.1));
        Ok((CpuStorage::F32(y), shape))
    }

    fn bwd(
        &self,
        x_t: &Tensor,
        w_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c_in, h, w) = x_t.dims4()?;
        let (c_out, _, k, _) = w_t.dims4()?;
        let win = self.window((h, w), k)?;
        let (n, rows) = (win.small_len(), c_in * k * k);
        let (x, wt, gy) = (to_vec(x_t)?, to_vec(w_t)?, to_vec(grad)?);
        let mut gw = vec![0.0; c_out * rows];
        let want_gx = x_t.track_op();
        let mut gx = vec![0.0; if want_gx { x.len() } else { 0 }];
        crate::scratch::with_scratch(rows * n, |cols| {
            for i in 0..b {
                let gy = &gy[i * c_out * n..][..c_out * n];
                win.gather(&x[i * c_in * h * w..][..c_in * h * w], cols);
                gemm_weight_grad((c_out, n, rows), gy, cols, &mut gw, i > 0);
                if want_gx {
                    gemm((rows, c_out, n), &wt, true, gy, false, cols, false);
                    win.scatter_add(cols, &mut gx[i * c_in * h * w..][..c_in * h * w]);
                }
            }
        });
        Ok((
            input_grad(want_gx, gx, x_t)?,
            Some(Tensor::from_vec(gw, w_t.shape(), w_t.device())?),
        ))
    }
}

/// Transposed convolution, weight (in, out, k, k), output exactly `stride` times the input
/// along the width (circular) and `(h - 1) * stride + k - 2 * padding` rows (cropped).
struct ConvTranspose {
    stride: usize,
    padding: usize,
}

impl ConvTranspose {
    fn window(&self, x: (usize, usize), k: usize) -> Result<Window> {
        let (h, w) = x;
        let rows = ((h - 1) * self.stride + k).checked_sub(2 * self.padding);
        match rows {
            Some(rows) if rows > 0 && self.padding <= w * self.stride => Ok(Window {
                k,
                stride: self.stride,
                padding: self.padding,
                small: (h, w),
                big: (rows, w * self.stride),
            }),
            _ => bail!("conv-transpose: input {h}x{w} too small for kernel {k}"),
        }
    }
}

impl CustomOp2 for ConvTranspose {
    fn name(&self) -> &'static str {
        "conv-transpose2d-circular"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let what = "conv-transpose";
        let (x, wt) = (f32_slice(s1, l1, what)?, f32_slice(s2, l2, what)?);
        let (b, c_in, h, w) = dims4(l1, what)?;
        let (c_in_w, c_out, k, _) = dims4(l2, what)?;
        if c_in != c_in_w {
            bail!("{what}: input has {c_in} channels, the weight expects {c_in_w}");
        }
        let win = self.window((h, w), k)?;
        let (n, rows, big) = (h * w, c_out * k * k, win.big_len());
        let mut y = vec![0.0; b * c_out * big];
        crate::scratch::with_scratch(rows * n, |cols| {
            for (x, y) in x.chunks(c_in * n).zip(y.chunks_mut(c_out * big)) {
                gemm((rows, c_in, n), wt, true, x, false, cols, false);
                win.scatter_add(cols, y);
            }
        });
        let shape = Shape::from((b, c_out, win.big.0, win.big.1));
        Ok((CpuStorage::F32(y), shape))
    }

    fn bwd(
        &self,
        x_t: &Tensor,
        w_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c_in, h, w) = x_t.dims4()?;
        let (_, c_out, k, _) = w_t.dims4()?;
        let win = self.window((h, w), k)?;
        let (n, rows, big) = (h * w, c_out * k * k, win.big_len());
        let (x, wt, gy) = (to_vec(x_t)?, to_vec(w_t)?, to_vec(grad)?);
        let mut gw = vec![0.0; c_in * rows];
        let want_gx = x_t.track_op();
        let mut gx = vec![0.0; if want_gx { x.len() } else { 0 }];
        crate::scratch::with_scratch(rows * n, |cols| {
            for i in 0..b {
                win.gather(&gy[i * c_out * big..][..c_out * big], cols);
                let x = &x[i * c_in * n..][..c_in * n];
                gemm_weight_grad((c_in, n, rows), x, cols, &mut gw, i > 0);
                if want_gx {
                    let gx = &mut gx[i * c_in * n..][..c_in * n];
                    gemm((c_in, rows, n), &wt, false, cols, false, gx, false);
                }
            }
        });
        Ok((
            input_grad(want_gx, gx, x_t)?,
            Some(Tensor::from_vec(gw, w_t.shape(), w_t.device())?),
        ))
    }
}

/// GroupNorm over (channels of the group, height, width) per sample, affine, then LeakyReLU.
struct GroupNormLeaky {
    groups: usize,
    eps: f64,
    slope: f32,
}

/// Partial sums kept apart, so that the f64 sums over a group vectorise instead of waiting on
/// one accumulator per value.
const LANES: usize = 8;

/// Σ (x - centre)^p over `v` in f64 (p = 1 or 2), in [`LANES`] partial sums.
#[inline(always)]
fn lane_sum(v: &[f32], centre: f64, square: bool) -> f64 {
    #[inline(always)]
    fn term(x: f32, centre: f64, square: bool) -> f64 {
        let d = x as f64 - centre;
        if square { d * d } else { d }
    }
    let mut lanes = [0.0f64; LANES];
    let chunks = v.chunks_exact(LANES);
    let mut tail = 0.0;
    for &x in chunks.remainder() {
        tail += term(x, centre, square);
    }
    for chunk in chunks {
        for l in 0..LANES {
            lanes[l] += term(chunk[l], centre, square);
        }
    }
    lanes.iter().sum::<f64>() + tail
}

crate::simd::simd_dispatch! {
    /// Mean and 1 / standard deviation of one group, in f64. (Compiled for AVX-512 and AVX2 too, chosen
    /// at run time: `crate::simd`.)
    fn moments(v: &[f32], eps: f64) -> (f32, f32) {
        let n = v.len() as f64;
        let mean = lane_sum(v, 0.0, false) / n;
        let var = lane_sum(v, mean, true) / n;
        (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
    }
}

/// LeakyReLU's factor for a value: 1 above zero, the slope otherwise. A product with a
/// selected factor (v · 1 is v, to the bit) instead of a branch on the sign, so that the
/// loops over values vectorise.
#[inline(always)]
fn leaky_factor(v: f32, slope: f32) -> f32 {
    if v > 0.0 { 1.0 } else { slope }
}

crate::simd::simd_dispatch! {
    /// One channel of GroupNorm + LeakyReLU: `y = leaky(g (x - mean) rstd + b)`. (Compiled
    /// for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn normalize_leaky(y: &mut [f32], x: &[f32], affine: (f32, f32), moments: (f32, f32), slope: f32) {
        let ((g, b), (mean, rstd)) = (affine, moments);
        for (y, &x) in y.iter_mut().zip(x) {
            let v = g * (x - mean) * rstd + b;
            *y = v * leaky_factor(v, slope);
        }
    }
}

/// Per value of a channel of GroupNorm + LeakyReLU's backward pass: its gradient before the
/// affine map (written to `gx`), and the four addends (gamma's and beta's gradients,
/// Σ g_xhat, Σ g_xhat · xhat).
#[inline(always)]
fn value_grad(
    x: f32,
    gy: f32,
    affine: (f32, f32),
    moments: (f32, f32),
    slope: f32,
) -> (f32, [f64; 4]) {
    let ((gam, bet), (mean, rstd)) = (affine, moments);
    let xhat = (x - mean) * rstd;
    let v = gam * xhat + bet;
    let g = gy * leaky_factor(v, slope);
    let g_xhat = g * gam;
    let terms = [
        (g * xhat) as f64,
        g as f64,
        g_xhat as f64,
        (g_xhat * xhat) as f64,
    ];
    (g_xhat, terms)
}

crate::simd::simd_dispatch! {
    /// [`value_grad`] over one channel, its four sums in [`LANES`] partial sums each (the
    /// tail in lane 0). (Compiled for AVX-512 and AVX2 too, chosen at run time: `crate::simd`.)
    fn channel_grad(
        gx: &mut [f32],
        x: &[f32],
        gy: &[f32],
        affine: (f32, f32),
        moments: (f32, f32),
        slope: f32,
    ) -> [[f64; LANES]; 4] {
        let mut lanes = [[0.0f64; LANES]; 4];
        let chunks = gx
            .chunks_exact_mut(LANES)
            .zip(x.chunks_exact(LANES))
            .zip(gy.chunks_exact(LANES));
        for ((gx, x), gy) in chunks {
            for l in 0..LANES {
                let (g, t) = value_grad(x[l], gy[l], affine, moments, slope);
                gx[l] = g;
                for k in 0..4 {
                    lanes[k][l] += t[k];
                }
            }
        }
        let done = x.len() - x.len() % LANES;
        for i in done..x.len() {
            let (g, t) = value_grad(x[i], gy[i], affine, moments, slope);
            gx[i] = g;
            for k in 0..4 {
                lanes[k][0] += t[k];
            }
        }
        lanes
    }
}

impl GroupNormLeaky {
    fn check(&self, c: usize) -> Result<usize> {
        if self.groups == 0 || c % self.groups != 0 {
            bail!(
                "group-norm: {c} channels do not split into {} groups",
                self.groups
            );
        }
        Ok(c / self.groups)
    }
}

impl CustomOp3 for GroupNormLeaky {
    fn name(&self) -> &'static str {
        "group-norm-leaky"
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
        let what = "group-norm";
        let x = f32_slice(s1, l1, what)?;
        let (gamma, beta) = (f32_slice(s2, l2, what)?, f32_slice(s3, l3, what)?);
        let (_, c, h, w) = dims4(l1, what)?;
        let per_group = self.check(c)?;
        if gamma.len() != c || beta.len() != c {
            bail!("{what}: gamma and beta need {c} values");
        }
        let (hw, len) = (h * w, per_group * h * w);
        let mut y = vec![0.0; x.len()];
        y.par_chunks_mut(len)
            .zip(x.par_chunks(len))
            .enumerate()
            .for_each(|(i, (y, x))| {
                let m = moments(x, self.eps);
                let c0 = (i % self.groups) * per_group;
                // A channel at a time, so the inner loop has no division and vectorises.
                for (ch, (y, x)) in (c0..).zip(y.chunks_mut(hw).zip(x.chunks(hw))) {
                    normalize_leaky(y, x, (gamma[ch], beta[ch]), m, self.slope);
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x_t: &Tensor,
        gamma_t: &Tensor,
        beta_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (_, c, h, w) = x_t.dims4()?;
        let per_group = self.check(c)?;
        let (x, gamma, beta, gy) = (
            to_vec(x_t)?,
            to_vec(gamma_t)?,
            to_vec(beta_t)?,
            to_vec(grad)?,
        );
        let (hw, len) = (h * w, per_group * h * w);
        let mut gx = vec![0.0; x.len()];
        // Per group: the gamma and beta gradients of its channels.
        let partial: Vec<(usize, Vec<f64>, Vec<f64>)> = gx
            .par_chunks_mut(len)
            .zip(x.par_chunks(len).zip(gy.par_chunks(len)))
            .enumerate()
            .map(|(i, (gx, (x, gy)))| {
                let (mean, rstd) = moments(x, self.eps);
                let c0 = (i % self.groups) * per_group;
                let (mut g_gamma, mut g_beta) = (vec![0.0f64; per_group], vec![0.0f64; per_group]);
                let (mut sum, mut sum_xhat) = (0.0f64, 0.0f64);
                // First pass: the gradient before the leaky slope and the affine map, a
                // channel at a time (no division per value), its four sums in lanes.
                for (ch, ((gx, x), gy)) in gx
                    .chunks_mut(hw)
                    .zip(x.chunks(hw))
                    .zip(gy.chunks(hw))
                    .enumerate()
                {
                    let affine = (gamma[c0 + ch], beta[c0 + ch]);
                    let lanes = channel_grad(gx, x, gy, affine, (mean, rstd), self.slope);
                    let [g_gam, g_bet, s, s_xhat] = lanes.map(|l| l.iter().sum::<f64>());
                    g_gamma[ch] = g_gam;
                    g_beta[ch] = g_bet;
                    sum += s;
                    sum_xhat += s_xhat;
                }
                let n = len as f64;
                let (mean_g, mean_gx) = ((sum / n) as f32, (sum_xhat / n) as f32);
                for (gx, &x) in gx.iter_mut().zip(x) {
                    let xhat = (x - mean) * rstd;
                    *gx = rstd * (*gx - mean_g - xhat * mean_gx);
                }
                (c0, g_gamma, g_beta)
            })
            .collect();
        let (mut g_gamma, mut g_beta) = (vec![0.0f64; c], vec![0.0f64; c]);
        for (c0, gg, gb) in partial {
            for j in 0..per_group {
                g_gamma[c0 + j] += gg[j];
                g_beta[c0 + j] += gb[j];
            }
        }
        let to_tensor = |v: Vec<f64>, like: &Tensor| {
            Tensor::from_vec(
                v.into_iter().map(|x| x as f32).collect::<Vec<_>>(),
                like.shape(),
                like.device(),
            )
        };
        Ok((
            input_grad(x_t.track_op(), gx, x_t)?,
            Some(to_tensor(g_gamma, gamma_t)?),
            Some(to_tensor(g_beta, beta_t)?),
        ))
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

struct L1 {
    target: Vec<f32>,
    mask: Option<Vec<f32>>,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The stride-2 col2im gives the runs' bits, onto non-zero big values too: transposed
    /// convolutions' windows (k 4 p 1, k 2 p 0, k 3 p 1, k 4 p 2) and a convolution's (k 4 s 2
    /// p 1), narrow widths where the wrap-around cuts every run, several planes.
    #[test]
    fn stride_2_col2im_is_the_runs_to_the_bit() {
        let mut rng = crate::rng::Rng::new(5);
        let mut windows = Vec::new();
        for (h, w) in [(1, 1), (2, 3), (5, 2), (4, 8), (7, 13)] {
            for (k, p) in [(4, 1), (2, 0), (3, 1), (4, 2)] {
                let t = ConvTranspose {
                    stride: 2,
                    padding: p,
                };
                windows.extend(t.window((h, w), k));
            }
        }
        for (h, w) in [(4, 8), (6, 16), (8, 2)] {
            let c = Conv {
                stride: 2,
                padding: 1,
            };
            windows.push(c.window((h, w), 4).unwrap());
        }
        let mut checked = 0;
        for win in windows {
            if win.big.1 != 2 * win.small.1 {
                continue;
            }
            let planes = 3;
            let cols = rng.vec_f32(planes * win.k * win.k * win.small_len(), -1.0, 1.0);
            let start = rng.vec_f32(planes * win.big_len(), -1.0, 1.0);
            let (mut fast, mut runs) = (start.clone(), start);
            win.scatter_add_stride2(&cols, &mut fast);
            win.scatter_add_runs(&cols, &mut runs);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&runs), "{win:?}");
            checked += 1;
        }
        assert!(checked >= 15, "{checked} windows checked");
    }

    /// The product in one sgemm call and in blocks gives the same bits, and the value of a
    /// plain triple loop: both sides split (rows and columns), both operand layouts, the thin
    /// swapped case, accumulating.
    #[test]
    fn gemm_in_blocks_gives_one_call_s_bits() {
        let mut rng = crate::rng::Rng::new(11);
        for (m, k, n, at, bt, acc) in [
            (300, 70, 90, false, false, false),
            (40, 50, 700, true, false, true),
            (8, 36, 5000, false, true, false),
            (90, 64, 400, true, true, true),
        ] {
            let a = rng.vec_f32(m * k, -1.0, 1.0);
            let b = rng.vec_f32(k * n, -1.0, 1.0);
            let c0 = rng.vec_f32(m * n, -1.0, 1.0);
            let run = |threads: usize| {
                let mut c = c0.clone();
                // SAFETY: c is initialised and holds m x n values.
                unsafe {
                    gemm_raw(
                        (m, k, n),
                        &a,
                        at,
                        &b,
                        bt,
                        (c.as_mut_ptr(), c.len()),
                        acc,
                        threads,
                    )
                };
                c
            };
            let one = run(1);
            for threads in [2, 3] {
                let split = run(threads);
                assert!(
                    one.iter()
                        .zip(&split)
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{m}x{k}x{n}: {threads} blocks differ from one call"
                );
            }
            let at_ = |i: usize, l: usize| if at { a[l * m + i] } else { a[i * k + l] };
            let bt_ = |l: usize, j: usize| if bt { b[j * k + l] } else { b[l * n + j] };
            for i in (0..m).step_by(7) {
                for j in (0..n).step_by(13) {
                    let want: f64 = (0..k)
                        .map(|l| at_(i, l) as f64 * bt_(l, j) as f64)
                        .sum::<f64>()
                        + if acc { c0[i * n + j] as f64 } else { 0.0 };
                    let got = one[i * n + j] as f64;
                    assert!(
                        (got - want).abs() < 1e-4,
                        "{m}x{k}x{n} ({i}, {j}): {got} against {want}"
                    );
                }
            }
        }
    }

    /// The dispatched loops give the same bits at every instruction set the CPU has
    /// (`crate::simd`), on lengths that are and are not multiples of the lanes, with values of
    /// both signs and large ones.
    #[test]
    fn dispatched_loops_are_the_same_at_every_level() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        for n in [1usize, 7, 8, 17, 37, 1000] {
            let x: Vec<f32> = (0..n)
                .map(|_| rng.range(-4.0, 4.0) as f32 * if rng.below(8) == 0 { 1e3 } else { 1.0 })
                .collect();
            let gy = rng.vec_f32(n, -1.0, 1.0);
            let (affine, slope) = ((1.3f32, -0.2f32), 0.2f32);
            let got = crate::simd::at_every_level(|| {
                let m = moments(&x, 1e-5);
                let mut y = vec![f32::NAN; n];
                normalize_leaky(&mut y, &x, affine, m, slope);
                let mut gx = vec![f32::NAN; n];
                let lanes = channel_grad(&mut gx, &x, &gy, affine, m, slope);
                let mut t = vec![f32::NAN; n];
                tanh_all(&mut t, &x);
                let (mut b, mut c) = (x.clone(), x.clone());
                add_bias_tanh(&mut b, 0.3, true);
                add_bias_tanh(&mut c, 0.3, false);
                (m, y, gx, lanes, t, b, c)
            });
            // And the values they stand for (the reference for the rest is elsewhere).
            let (m, _, _, _, t, _, c) = got;
            let mean = x.iter().map(|v| *v as f64).sum::<f64>() / n as f64;
            assert!(
                (m.0 as f64 - mean).abs() <= 1e-4 * (1.0 + mean.abs()),
                "seed {seed}"
            );
            for ((t, c), x) in t.iter().zip(&c).zip(&x) {
                assert_eq!(t.to_bits(), tanh_f32(*x).to_bits(), "seed {seed}");
                assert_eq!(c.to_bits(), (x + 0.3).to_bits(), "seed {seed}");
            }
        }
    }

    /// The f64 tanh (glibc's, within an ulp of f64) rounded to f32: the reference.
    fn reference(x: f32) -> f32 {
        (x as f64).tanh() as f32
    }

    fn ulps(a: f32, b: f32) -> u32 {
        let key = |v: f32| {
            let b = v.to_bits() as i32;
            if b < 0 { i32::MIN - b } else { b }
        };
        key(a).abs_diff(key(b))
    }

    /// Every f32 from 2^-30 to 12 in steps of a few hundred floats (and their negatives), and
    /// the cases at the ends: all within an ulp of the rounded f64 tanh, nearly all equal.
    #[test]
    fn tanh_is_within_an_ulp_of_the_f64_one_nearly_always_equal() {
        let (lo, hi) = (2f32.powi(-30).to_bits(), 12f32.to_bits());
        let (mut n, mut off) = (0usize, 0usize);
        for bits in (lo..hi).step_by(301) {
            for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
                let (got, want) = (tanh_f32(x), reference(x));
                assert!(ulps(got, want) <= 1, "tanh({x:e}) = {got:e}, want {want:e}");
                n += 1;
                off += (got != want) as usize;
            }
        }
        assert!(off * 100_000 < n, "{off} of {n} values differ by an ulp");
        for (x, want) in [
            (0.0f32, 0.0f32),
            (1e-40, 1e-40),
            (30.0, 1.0),
            (-1e30, -1.0),
            (f32::INFINITY, 1.0),
            (f32::NEG_INFINITY, -1.0),
        ] {
            assert_eq!(tanh_f32(x).to_bits(), want.to_bits(), "tanh({x:e})");
        }
        assert_eq!(tanh_f32(-0.0).to_bits(), (-0.0f32).to_bits());
        assert!(tanh_f32(f32::NAN).is_nan());
    }
}
