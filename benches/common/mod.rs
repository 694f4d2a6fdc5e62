//! What the timing benches share: the adapter, or a clear exit without one, and the roofline
//! line that kernel benches state their fractions of.
#![allow(dead_code)]

use relpose::Gpu;
use relpose::gpu::matmul::{Roofline, roofline};

/// The adapter `Gpu::new` picks; without one the bench says why and exits with 1.
pub fn gpu_or_exit(bench: &str) -> Gpu {
    Gpu::new().unwrap_or_else(|e| {
        eprintln!("{bench}: {e}");
        std::process::exit(1)
    })
}

/// Measures the 1024^3 matmul roofline on `gpu` and prints it with the adapter's name.
pub fn print_roofline(gpu: &Gpu) -> Roofline {
    let roof = roofline(gpu, 1024, 3).expect("roofline");
    println!(
        "adapter: {} ({:?}); roofline: matmul {:.2} GFLOP/s on it, {:.1} on the CPU",
        gpu.info().name,
        gpu.info().backend,
        roof.gpu_gflops,
        roof.cpu_gflops
    );
    roof
}
