//! Every GPU kernel against its CPU twin, on fresh random inputs, outputs poisoned first.

mod common;

use common::{POISON, assert_close, gpu, rng};
use relpose::gpu::GpuBuffer;
use relpose::gpu::matmul::{matmul, matmul_cpu};
use relpose::gpu::reduce::{ReduceOp, reduce, reduce_cpu};

#[test]
fn reduce_matches_twin_and_exact_sum() {
    let gpu = gpu();
    let mut rng = rng("reduce");
    // Sizes around the workgroup (256) and first-pass (256 x 256) boundaries.
    for n in [1usize, 255, 256, 257, 1000, 65_535, 65_536, 65_537, 300_001] {
        let data = rng.vec_f32(n, -1.0, 1.0);
        let buf = GpuBuffer::from_slice(gpu, &data).unwrap();
        for op in [ReduceOp::Sum, ReduceOp::Max] {
            let got = reduce(gpu, &buf, op).unwrap();
            let twin = reduce_cpu(&data, op);
            let scale = data.iter().map(|x| x.abs()).sum::<f32>();
            assert!(
                (got - twin).abs() <= 1e-6 * scale.max(1.0),
                "n={n} {op:?}: gpu {got}, twin {twin}"
            );
            let exact = match op {
                ReduceOp::Sum => data.iter().map(|&x| x as f64).sum::<f64>(),
                ReduceOp::Max => data.iter().fold(f64::MIN, |a, &x| a.max(x as f64)),
            };
            assert!(
                (got as f64 - exact).abs() <= 1e-5 * (scale as f64).max(1.0),
                "n={n} {op:?}: gpu {got}, exact {exact}"
            );
        }
    }
}

#[test]
fn matmul_matches_twin_on_ragged_sizes() {
    let gpu = gpu();
    let mut rng = rng("matmul");
    // Not multiples of the 64 tile or the 16-deep k slice, plus degenerate thin shapes.
    for (m, k, n) in [
        (1, 1, 1),
        (37, 19, 53),
        (64, 16, 64),
        (65, 17, 130),
        (130, 70, 7),
        (3, 200, 129),
    ] {
        let a = rng.vec_f32(m * k, -1.0, 1.0);
        let b = rng.vec_f32(k * n, -1.0, 1.0);
        let (ga, gb) = (
            GpuBuffer::from_slice(gpu, &a).unwrap(),
            GpuBuffer::from_slice(gpu, &b).unwrap(),
        );
        let gc = GpuBuffer::filled(gpu, m * n, POISON).unwrap();
        matmul(gpu, &ga, &gb, &gc, (m, k, n)).unwrap();
        let got = gc.read(gpu).unwrap();
        let want = matmul_cpu(&a, &b, (m, k, n)).unwrap();
        assert_close(
            &format!("matmul {m}x{k}x{n}"),
            &got,
            &want,
            1e-5 * k as f32,
            1e-5,
        );
    }
}

#[test]
fn matmul_rejects_mismatched_buffers() {
    let gpu = gpu();
    let a = GpuBuffer::<f32>::zeros(gpu, 6).unwrap();
    let c = GpuBuffer::<f32>::zeros(gpu, 4).unwrap();
    assert!(matmul(gpu, &a, &a, &c, (2, 3, 2)).is_ok());
    let wrong = GpuBuffer::<f32>::zeros(gpu, 5).unwrap();
    assert!(matmul(gpu, &a, &a, &wrong, (2, 3, 2)).is_err());
}
