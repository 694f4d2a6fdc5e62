//! The completion network (DESIGN.md §4): one model spec, a candle model built from it (CPU
//! reference, training), and WGSL inference built from the same spec.

pub mod adam;
pub mod candle;
pub mod complete;
pub mod cpu_ops;
pub mod spec;
pub mod wgsl;

pub use spec::{Layer, LayerKind, ModelSpec, NetConfig};

/// Makes glibc's allocator keep freed memory for reuse instead of handing it back to the
/// system after every layer. A forward pass allocates a few MB per layer and frees it at
/// once; by default glibc returns such blocks (mmap, then trimming the heap), so the next
/// layer's buffers are fresh pages that the kernel faults in and zeroes: about 4,000 page
/// faults per one-sample forward pass of the `small` net, and about a fifth of its time on the
/// CPU (100 passes: 0.065-0.069 s each without this, 0.050-0.053 s with it). Process-wide, so
/// the command line and the benches call it and a host application decides for itself; a
/// no-op off glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // Blocks under 32 MB come from the heap, and up to 256 MB of free heap stays mapped.
        // SAFETY: mallopt only changes the allocator's thresholds; any value is valid.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
        }
    }
}
