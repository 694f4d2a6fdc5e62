//! Scratch memory kept between calls on each thread: the convolutions' im2col matrices and the
//! power iteration's clipped matrix are large, written whole before they are read, and made
//! again for every call, so they are neither allocated nor cleared each time.

/// The largest scratch kept between calls (values): 64 MiB.
const MAX_SCRATCH: usize = 16 << 20;

thread_local! {
    static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` on `len` values of scratch memory whose contents are left over from earlier calls:
/// `f` must write every value before it reads it (a gather, or a product that does not
/// accumulate). Above [`MAX_SCRATCH`], or while this thread's scratch is in use (a task stolen
/// by a thread waiting inside `f`), the memory is allocated for the call alone.
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut kept) if len <= MAX_SCRATCH => {
            if kept.len() < len {
                kept.resize(len, 0.0);
            }
            f(&mut kept[..len])
        }
        _ => f(&mut vec![0.0; len]),
    })
}
