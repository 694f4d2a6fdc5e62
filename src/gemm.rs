//! The CPU's matrix product: sgemm's kernels (matrixmultiply) split over rayon's threads, with
//! the same bits however it is split. The network's CPU ops and the geometric hypotheses'
//! feature matching use it.

use rayon::prelude::*;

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
pub(crate) fn gemm_uninit(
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
pub(crate) unsafe fn gemm_raw(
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
