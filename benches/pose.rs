//! The pose module's heavy kernels at N = 500, 2000, 4000 candidates: the consistency matrix
//! and 20 power iterations, on the adapter beside the CPU twin (all cores), in the same run;
//! as a ratio, and the power iteration's GFLOP/s as a fraction of the matmul roofline measured
//! here too; and the bytes of W it reads per second beside the adapter's buffer-copy bandwidth
//! on the same matrix (a matvec reads each entry once, so that copy is what bounds it).
//! `cargo bench --bench pose`.

mod common;

use std::time::Instant;

use relpose::gpu::{GpuBuffer, Recording};
use relpose::pose::consistency::{consistency_cpu, consistency_gpu_into};
use relpose::pose::spectral::{PowerIteration, SpectralGpu, power_iteration_cpu};
use relpose::pose::{Candidate, Sigmas};
use relpose::rng::Rng;

fn candidates(n: usize, rng: &mut Rng) -> Vec<Candidate> {
    let v = |rng: &mut Rng| {
        [
            rng.range(-3.0, 3.0) as f32,
            rng.range(-1.5, 1.5) as f32,
            rng.range(0.5, 5.0) as f32,
        ]
    };
    let unit = |rng: &mut Rng| rng.unit_vector().to_array();
    (0..n)
        .map(|i| Candidate {
            p1: v(rng),
            source: i as u32,
            n1: unit(rng),
            target_pixel: i as u32,
            p2: v(rng),
            feat: rng.range(0.0, 0.01) as f32,
            n2: unit(rng),
            _pad: 0.0,
        })
        .collect()
}

fn main() {
    let gpu = common::gpu_or_exit("pose bench");
    let roof = common::print_roofline(&gpu);
    println!(
        "{:>5} | {:>10} {:>10} {:>7} | {:>10} {:>10} {:>7} {:>9} | {:>8} {:>8} {:>6}",
        "N",
        "W gpu s",
        "W cpu s",
        "cpu/gpu",
        "PI gpu s",
        "PI cpu s",
        "cpu/gpu",
        "%roofline",
        "PI GB/s",
        "copy GB/s",
        "%copy"
    );
    let g = Sigmas {
        feat: 0.2,
        dist: 0.05,
        normal: 0.3,
        direction: 0.3,
    };
    let iterations = 20;
    // A tolerance of 0 runs exactly `iterations` steps on both sides.
    let opts = PowerIteration {
        max_iterations: iterations,
        tolerance: 0.0,
        check_every: 10,
    };
    let mut rng = Rng::new(3);
    for n in [500usize, 2000, 4000] {
        let c = candidates(n, &mut rng);
        let cb = GpuBuffer::from_slice(&gpu, &c).unwrap();
        let w = GpuBuffer::<f32>::zeros(&gpu, n * n).unwrap();
        consistency_gpu_into(&gpu, &cb, &g, 0.12, &w).unwrap(); // warm-up
        let t = Instant::now();
        consistency_gpu_into(&gpu, &cb, &g, 0.12, &w).unwrap();
        let w_gpu = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let wc = consistency_cpu(&c, &g, 0.12);
        let w_cpu = t.elapsed().as_secs_f64();
        let r = vec![0.1f32; n];
        let s = SpectralGpu::new(&gpu, &w, n).unwrap();
        s.power_iteration(
            &r,
            50.0,
            &PowerIteration {
                max_iterations: 2,
                ..opts
            },
        )
        .unwrap();
        let t = Instant::now();
        s.power_iteration(&r, 50.0, &opts).unwrap();
        let pi_gpu = t.elapsed().as_secs_f64();
        let t = Instant::now();
        power_iteration_cpu(&wc, &r, 50.0, &opts);
        let pi_cpu = t.elapsed().as_secs_f64();
        // Per matrix entry and iteration: sub, sub, mul, max, fma.
        let gflops = 5.0 * (n * n) as f64 * iterations as f64 / pi_gpu / 1e9;
        // The bytes of W read per second, and a buffer copy of W (bytes copied per second).
        let pi_gbs = 4.0 * (n * n) as f64 * iterations as f64 / pi_gpu / 1e9;
        let copy = GpuBuffer::<f32>::zeros(&gpu, n * n).unwrap();
        let mut copy_times: Vec<f64> = (0..4)
            .map(|_| {
                let mut rec = Recording::default();
                rec.copy_into(&w, &copy, 0).unwrap();
                let t = Instant::now();
                gpu.submit(rec).unwrap();
                t.elapsed().as_secs_f64()
            })
            .collect();
        copy_times.remove(0); // warm-up
        let copy_gbs = 4.0 * (n * n) as f64 / common::median(copy_times) / 1e9;
        println!(
            "{n:>5} | {w_gpu:>10.4} {w_cpu:>10.4} {:>7.2} | {pi_gpu:>10.4} {pi_cpu:>10.4} {:>7.2} {:>8.1}% | {pi_gbs:>8.2} {copy_gbs:>8.2} {:>5.1}%",
            w_cpu / w_gpu,
            pi_cpu / pi_gpu,
            100.0 * gflops / roof.gpu_gflops,
            100.0 * pi_gbs / copy_gbs
        );
    }
    println!(
        "(W: consistency matrix; PI: {iterations} power iterations with a readback every 10; GPU times include submit and wait)"
    );
}
