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

#[cfg(test)]
mod tests {
    /// The work runs on a worker and hands its result back, from outside the pool and from
    /// inside it.
    #[test]
    fn runs_on_a_worker_of_the_pool() {
        assert_eq!(
            rayon::current_thread_index(),
            None,
            "tests run outside the pool"
        );
        let (on_worker, nested) = super::in_pool(|| {
            let here = rayon::current_thread_index();
            let nested = super::in_pool(rayon::current_thread_index);
            (here.is_some(), nested == here)
        });
        assert!(on_worker, "not on a worker");
        assert!(nested, "a nested call moved to another thread");
    }
}
