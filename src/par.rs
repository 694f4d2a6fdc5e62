//! Running work on rayon's pool.

/// Runs `f` on a thread of rayon's global pool and returns its result; directly where the
/// caller already is one. A parallel step started from outside the pool is handed to a worker
/// while the caller sleeps until it is done, two context switches per step; started from a
/// worker, the worker takes its share itself. Worth it for work made of many short parallel
/// steps (an alignment has hundreds). Where the work runs does not change its results: every
/// parallel step of relpose splits its work the same way on any thread.
pub fn in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}
