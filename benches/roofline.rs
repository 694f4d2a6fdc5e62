//! The roofline every kernel bench states its fraction of: the tiled WGSL matmul's GFLOP/s on
//! this machine's adapter beside a native CPU GEMM of the same size (matrixmultiply's kernels
//! on all cores through rayon, as the CPU path runs them), measured in the same run.
//! `cargo bench --bench roofline`.

mod common;

fn main() {
    let gpu = common::gpu_or_exit("roofline");
    let info = gpu.info();
    println!(
        "adapter: {} ({:?}, {:?})",
        info.name, info.device_type, info.backend
    );
    println!(
        "{:>6} {:>14} {:>14} {:>10}",
        "n", "gpu GFLOP/s", "cpu GFLOP/s", "gpu/cpu"
    );
    for n in [256, 512, 1024] {
        match common::roofline(&gpu, n, 5) {
            Ok(r) => println!(
                "{:>6} {:>14.2} {:>14.2} {:>10.3}",
                r.n,
                r.gpu_gflops,
                r.cpu_gflops,
                r.gpu_gflops / r.cpu_gflops
            ),
            Err(e) => {
                eprintln!("roofline n={n}: {e}");
                std::process::exit(1);
            }
        }
    }
    println!(
        "(median of 5 after a warm-up; gpu time includes submit and wait, not upload or readback)"
    );
}
