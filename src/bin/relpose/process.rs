//! The process's own limits, set before any work: worker threads capped at a sane multiple of
//! the cores, a file size limit (`ulimit -f`) met as an error naming the file rather than a
//! signal that kills, an allocation refused (`ulimit -v`) said with the limit, and an argument
//! that is not UTF-8 named.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, Ordering};

/// Most worker threads per core that relpose starts (more only contend for the cores).
const THREADS_PER_CORE: usize = 4;

/// Least address space (`ulimit -v`) relpose starts with: below about 300 MiB the Vulkan
/// driver (lavapipe) crashes while opening, before relpose can say anything.
const MIN_ADDRESS_SPACE_MIB: u64 = 512;

/// Sets the limits up; call first in `main`. An address-space limit too small to start under
/// ends the process with a message naming it.
pub(crate) fn set_up() {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    if unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut limit) } == 0
        && limit.rlim_cur != libc::RLIM_INFINITY
        && limit.rlim_cur >> 20 < MIN_ADDRESS_SPACE_MIB
    {
        eprintln!(
            "error: the address-space limit (ulimit -v) is {} MiB; relpose needs at least \
             {MIN_ADDRESS_SPACE_MIB} MiB (its GPU driver alone maps more): raise the limit",
            limit.rlim_cur >> 20
        );
        std::process::exit(1);
    }
    // SIGXFSZ's default kills the process mid-write, leaving a temporary file and no word;
    // ignored, the write fails with EFBIG and the error names the file and the limit.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    cap_threads();
}

/// Caps rayon's pool at [`THREADS_PER_CORE`] threads a core (at least 8), with a warning when
/// `RAYON_NUM_THREADS` asks for more: a thousand threads on two cores turn a half-second
/// alignment into a minute.
fn cap_threads() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cap = (THREADS_PER_CORE * cores).max(8);
    let asked = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok());
    if let Some(n) = asked.filter(|n| *n > cap) {
        eprintln!(
            "relpose: warning: RAYON_NUM_THREADS={n} on {cores} cores; running {cap} threads \
             ({THREADS_PER_CORE} a core at most)"
        );
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(cap)
            .build_global();
    }
}

/// The allocator: the system's, saying once, when an allocation is refused, how large it was
/// and what the address-space limit is, before Rust's own message and abort.
pub(crate) struct Reporting;

static REPORTED: AtomicBool = AtomicBool::new(false);

/// Appends `v` in decimal to `buf` at `at` (no allocation: the allocator itself calls it).
fn put_number(buf: &mut [u8], at: &mut usize, mut v: u64) {
    let mut digits = [0u8; 20];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for d in digits[..n].iter().rev() {
        if *at < buf.len() {
            buf[*at] = *d;
            *at += 1;
        }
    }
}

fn put(buf: &mut [u8], at: &mut usize, text: &[u8]) {
    for b in text {
        if *at < buf.len() {
            buf[*at] = *b;
            *at += 1;
        }
    }
}

/// Writes the message for a refused allocation of `size` bytes to stderr, once.
fn report(size: usize) {
    if REPORTED.swap(true, Ordering::Relaxed) {
        return;
    }
    let mut buf = [0u8; 320];
    let mut at = 0;
    put(&mut buf, &mut at, b"error: out of memory: ");
    put_number(&mut buf, &mut at, (size >> 20) as u64);
    put(&mut buf, &mut at, b" MiB could not be allocated");
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    if unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut limit) } == 0
        && limit.rlim_cur != libc::RLIM_INFINITY
    {
        put(
            &mut buf,
            &mut at,
            b"; the address-space limit (ulimit -v) is ",
        );
        put_number(&mut buf, &mut at, limit.rlim_cur >> 20);
        put(
            &mut buf,
            &mut at,
            b" MiB: raise it (relpose with its GPU driver and threads needs a few GiB of address space)",
        );
    } else {
        put(&mut buf, &mut at, b" (the machine's memory is used up)");
    }
    put(&mut buf, &mut at, b"\n");
    unsafe {
        libc::write(2, buf.as_ptr().cast(), at);
    }
}

unsafe impl GlobalAlloc for Reporting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if p.is_null() {
            report(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if p.is_null() {
            report(layout.size());
        }
        p
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if p.is_null() {
            report(new_size);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Parses the command line; an argument that is not UTF-8 is named (its place, the flag it
/// belongs to, its bytes shown lossily) where clap would only say that there is one.
pub(crate) fn parse<P: clap::Parser>() -> P {
    match P::try_parse() {
        Ok(cli) => cli,
        Err(e) if e.kind() == clap::error::ErrorKind::InvalidUtf8 => {
            let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
            let bad = args.iter().position(|a| a.to_str().is_none()).unwrap_or(0);
            let flag = bad
                .checked_sub(1)
                .and_then(|k| args[k].to_str())
                .filter(|a| a.starts_with("--"))
                .map(|f| format!(" (the value of {f})"))
                .unwrap_or_default();
            eprintln!(
                "error: argument {bad}{flag}, `{}`, is not UTF-8; relpose takes paths and scan \
                 names in UTF-8 (rename the file, or link it under a UTF-8 name)",
                args[bad].to_string_lossy()
            );
            std::process::exit(2)
        }
        Err(e) => e.exit(),
    }
}
