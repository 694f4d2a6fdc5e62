//! The CPU twins' hot loops compiled for AVX-512 and for AVX2 where the processor has them,
//! chosen at run time: the release build targets baseline x86-64 (SSE2) so that it runs
//! anywhere.
//!
//! The bits do not change: Rust never fuses a product into a sum (no FMA contraction), so a
//! loop compiled for wider registers adds the same values in the same order per lane.
//! (One loop fuses on purpose: the descriptor search's approximate distances in
//! `pose/matching.rs`, which only rank pixels; the distances it returns are summed exactly.)
//! Tests run the kernels at every [`Level`] the machine has ([`with_level`]) and compare.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU8, Ordering};

/// The instruction sets the dispatched loops are compiled for, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Baseline x86-64 (SSE2), or another architecture.
    Baseline = 0,
    /// AVX2 (FMA too where a loop fuses on purpose and the CPU has it).
    Avx2 = 1,
    /// AVX-512 F and VL with AVX2 and FMA: 32 vector registers.
    Avx512 = 2,
}

/// The highest level in use: [`Level::Avx512`] unless [`with_level`] caps it.
static CAP: AtomicU8 = AtomicU8::new(Level::Avx512 as u8);
/// One cap at a time.
static CAPPING: Mutex<()> = Mutex::new(());

/// The highest level this CPU has.
pub fn detected() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") && has!("avx512vl") && has!("avx2") && has!("fma") {
            return Level::Avx512;
        }
        if has!("avx2") {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// The level the dispatched loops run at now: what the CPU has, at most the cap.
#[inline]
pub fn level() -> Level {
    let detected = detected();
    match CAP.load(Ordering::Relaxed) {
        0 => Level::Baseline,
        1 => detected.min(Level::Avx2),
        _ => detected,
    }
}

/// Every level this CPU has, lowest first.
pub fn levels() -> Vec<Level> {
    [Level::Baseline, Level::Avx2, Level::Avx512]
        .into_iter()
        .filter(|l| *l <= detected())
        .collect()
}

/// Runs `f` with the dispatched loops capped at `cap`, on every thread: for tests that compare
/// the levels. Other work running meanwhile runs at the cap too, which changes no result (the
/// levels give the same bits), only its speed. Not reentrant: `f` must not call it again (the
/// inner call would wait for the outer one's lock).
pub fn with_level<R>(cap: Level, f: impl FnOnce() -> R) -> R {
    let _one = CAPPING.lock().unwrap_or_else(|e| e.into_inner());
    // Restored even when `f` panics (a failing test).
    struct Restore;
    impl Drop for Restore {
        fn drop(&mut self) {
            CAP.store(Level::Avx512 as u8, Ordering::Relaxed);
        }
    }
    let _restore = Restore;
    CAP.store(cap as u8, Ordering::Relaxed);
    f()
}

/// Runs `f` at every level this CPU has ([`with_level`]) and checks that all give the same
/// result, compared by `Debug` (which tells any two floats apart, but not one NaN from
/// another); returns it. For tests of the dispatched loops.
pub fn at_every_level<R: std::fmt::Debug>(mut f: impl FnMut() -> R) -> R {
    let mut first: Option<(Level, String)> = None;
    let mut result = None;
    for level in levels() {
        let r = with_level(level, &mut f);
        let text = format!("{r:?}");
        match &first {
            Some((first, want)) => assert!(
                *want == text,
                "{level:?} gives another result than {first:?}"
            ),
            None => first = Some((level, text)),
        }
        result = Some(r);
    }
    result.expect("the baseline level at least")
}

/// `simd_dispatch! { fn name(a: A, ...) -> R { body } }` defines `name`, whose body is compiled
/// three times, with AVX-512, with AVX2 and as it is, and runs the highest that [`level`]
/// allows. Functions the body calls should be `#[inline(always)]`, so that they are compiled
/// inside it; a closure in the body is a function of its own, compiled for the baseline, so hot
/// loops stay out of them.
macro_rules! simd_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            fn avx512($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            match $crate::simd::level() {
                // SAFETY: `level` is at most what the CPU has.
                $crate::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                // SAFETY: as above.
                $crate::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                $crate::simd::Level::Baseline => {}
            }
            body($($arg),*)
        }
    };
}
pub(crate) use simd_dispatch;

#[cfg(test)]
mod tests {
    use super::*;

    /// A cap lowers the level on every thread while it lasts and is lifted after, also when
    /// the capped work panics.
    #[test]
    fn with_level_caps_every_thread_and_is_lifted() {
        let top = detected();
        assert_eq!(levels().last(), Some(&top));
        for cap in levels() {
            let on_worker = with_level(cap, || std::thread::spawn(level).join().unwrap());
            assert_eq!(on_worker, cap);
        }
        let _ = std::panic::catch_unwind(|| with_level(Level::Baseline, || panic!("capped")));
        let _one = CAPPING.lock().unwrap_or_else(|e| e.into_inner());
        assert_eq!(level(), top);
    }

    /// A result that depends on the level is caught.
    #[test]
    fn at_every_level_tells_levels_apart() {
        assert_eq!(at_every_level(|| 1.5f32), 1.5);
        if levels().len() > 1 {
            let differs = std::panic::catch_unwind(|| at_every_level(|| level() as u8 as f32));
            assert!(differs.is_err());
        }
    }
}
