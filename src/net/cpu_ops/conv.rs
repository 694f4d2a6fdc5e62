//! Convolution and transposed convolution with circular width padding: the windows' runs,
//! im2col / col2im around [`crate::gemm`], and their gradients.

use super::*;

/// Where the taps of a k x k window land: the `small` grid (a convolution's output, a
/// transposed convolution's input) against the `big` one (a convolution's input, a transposed
/// convolution's output). Tap (ky, kx) of small pixel (y, x) is big pixel
/// (y*s + ky - p, (x*s + kx - p) mod W): rows outside the big grid are zero padding, columns
/// wrap around the panorama.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    pub(super) k: usize,
    pub(super) stride: usize,
    pub(super) padding: usize,
    pub(super) small: (usize, usize),
    pub(super) big: (usize, usize),
}

impl Window {
    pub(super) fn small_len(&self) -> usize {
        self.small.0 * self.small.1
    }

    pub(super) fn big_len(&self) -> usize {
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
    pub(super) fn scatter_add_runs(&self, cols: &[f32], big: &mut [f32]) {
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
    pub(super) fn scatter_add_stride2(&self, cols: &[f32], big: &mut [f32]) {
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
pub(super) struct Run {
    pub(super) x0: usize,
    pub(super) c0: usize,
    pub(super) len: usize,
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

/// `c (+)= a · bᵀ` for a m x k and b n x k, both row-major: the weight gradients, whose rows
/// run over every pixel. When the product is small and k long (the thin full-resolution
/// layers: 8 x 36 outputs over 16384 pixels), sgemm's packing costs several times the
/// arithmetic, so each entry is then a dot product of two contiguous rows, split over k.
pub(super) fn gemm_weight_grad(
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
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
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

/// k x k convolution, weight (out, in, k, k), no bias; circular along the width.
pub(super) struct Conv {
    pub(super) stride: usize,
    pub(super) padding: usize,
}

impl Conv {
    pub(super) fn window(&self, x: (usize, usize), k: usize) -> Result<Window> {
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
pub(super) struct ConvTranspose {
    pub(super) stride: usize,
    pub(super) padding: usize,
}

impl ConvTranspose {
    pub(super) fn window(&self, x: (usize, usize), k: usize) -> Result<Window> {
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
