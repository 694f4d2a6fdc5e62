//! What the timing benches share: the adapter, or a clear exit without one, and the roofline
//! line that kernel benches state their fractions of.
#![allow(dead_code)]

use std::time::Instant;

use relpose::gpu::GpuBuffer;
use relpose::gpu::matmul::matmul;
use relpose::{Gpu, Result};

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

/// Throughput of the same `n x n x n` product on the GPU kernel and on a native CPU GEMM
/// (`relpose::gemm::gemm`: matrixmultiply's kernels on all cores), median of `reps`
/// timed runs after one warm-up each.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Roofline {
    pub n: usize,
    pub gpu_gflops: f64,
    pub cpu_gflops: f64,
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn roofline(gpu: &Gpu, n: usize, reps: usize) -> Result<Roofline> {
    let mut rng = relpose::rng::Rng::new(7);
    let a = rng.vec_f32(n * n, -1.0, 1.0);
    let b = rng.vec_f32(n * n, -1.0, 1.0);
    let flops = 2.0 * (n as f64).powi(3);
    let (ga, gb) = (
        GpuBuffer::from_slice(gpu, &a)?,
        GpuBuffer::from_slice(gpu, &b)?,
    );
    let gc = GpuBuffer::<f32>::zeros(gpu, n * n)?;
    let mut gpu_times = Vec::new();
    for rep in 0..=reps {
        let start = Instant::now();
        matmul(gpu, &ga, &gb, &gc, (n, n, n))?;
        if rep > 0 {
            gpu_times.push(start.elapsed().as_secs_f64());
        }
    }
    let mut c = vec![0f32; n * n];
    let mut cpu_times = Vec::new();
    for rep in 0..=reps {
        let start = Instant::now();
        relpose::gemm::gemm((n, n, n), &a, false, &b, false, &mut c, false);
        if rep > 0 {
            cpu_times.push(start.elapsed().as_secs_f64());
        }
    }
    Ok(Roofline {
        n,
        gpu_gflops: flops / median(gpu_times) / 1e9,
        cpu_gflops: flops / median(cpu_times) / 1e9,
    })
}
