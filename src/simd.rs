//! The CPU twins' hot loops compiled for AVX2 where the processor has it, chosen at run time:
//! the release build targets baseline x86-64 (SSE2) so that it runs anywhere.
//!
//! The bits do not change: Rust never fuses a product into a sum (no FMA contraction), so a
//! loop compiled for wider registers adds the same values in the same order per lane.
//! (One loop fuses on purpose: the descriptor search's approximate distances in
//! `pose/matching.rs`, which only rank pixels; the distances it returns are summed exactly.)

/// `avx2_dispatch! { fn name(a: A, ...) -> R { body } }` defines `name`, whose body is compiled
/// twice, with AVX2 enabled and as it is, and runs the first where the CPU has AVX2. Functions
/// the body calls should be `#[inline(always)]`, so that they are compiled inside it; a closure
/// in the body is a function of its own, compiled without AVX2, so hot loops stay out of them.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2, checked just above.
                return unsafe { avx2($($arg),*) };
            }
            body($($arg),*)
        }
    };
}
pub(crate) use avx2_dispatch;
