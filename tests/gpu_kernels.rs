//! Every GPU kernel against its CPU twin, on fresh random inputs, outputs poisoned first.

mod common;

use common::{POISON, assert_close, gpu, rng};
use relpose::gpu::GpuBuffer;
use relpose::gpu::matmul::{matmul, matmul_cpu};
use relpose::gpu::reduce::{ReduceOp, partials_len, reduce, reduce_cpu, reduce_into};

#[test]
fn reduce_matches_twin_and_exact_sum() {
    let gpu = gpu();
    let mut rng = rng("reduce");
    // Sizes around the workgroup (256) and first-pass (256 x 256) boundaries.
    for n in [1usize, 255, 256, 257, 1000, 65_535, 65_536, 65_537, 300_001] {
        let data = rng.vec_f32(n, -1.0, 1.0);
        let buf = GpuBuffer::from_slice(gpu, &data).unwrap();
        for op in [ReduceOp::Sum, ReduceOp::Max] {
            let partials = GpuBuffer::filled(gpu, partials_len(n), POISON).unwrap();
            let result = GpuBuffer::filled(gpu, 1, POISON).unwrap();
            let got = reduce_into(gpu, &buf, op, &partials, &result).unwrap();
            assert!(got.is_finite(), "n={n} {op:?}: unwritten result");
            assert_eq!(got, reduce(gpu, &buf, op).unwrap());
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

use relpose::Frame;
use relpose::geom::Intrinsics;
use relpose::geom::cube::pixel_ray;
use relpose::rng::Rng;
use relpose::scan::{depth_jump, normals_cpu, normals_gpu_into, resample_cpu, resample_gpu_into};

/// A random frame: random size and intrinsics (fields of view narrower and wider than the 90°
/// face), depth with holes, jumps and sensor-like noise, random colours.
/// A random frame that puts something on a face of `size`: its narrower half field of view
/// covers at least two rows (columns) of face pixel centres, 1.5 pixels = 3 / size in tangent.
fn random_frame(rng: &mut Rng, size: u32) -> Frame {
    let width = 40 + rng.below(100);
    let height = 30 + rng.below(80);
    let widest_focal = width.min(height) as f64 * size as f64 / 6.0 / 1.1;
    let f = (width as f64 * rng.range(0.35, 1.6)).min(widest_focal);
    let intrinsics = Intrinsics {
        fx: f,
        fy: f * rng.range(0.9, 1.1),
        cx: width as f64 * rng.range(0.4, 0.6),
        cy: height as f64 * rng.range(0.4, 0.6),
    };
    let (a, b) = (rng.range(-0.02, 0.02), rng.range(-0.02, 0.02));
    let base = rng.range(1.0, 4.0);
    let depth = (0..width * height)
        .map(|i| {
            let (x, y) = ((i % width) as f64, (i / width) as f64);
            if rng.f64() < 0.15 {
                0.0
            } else {
                let step = if x > width as f64 * 0.6 { 1.5 } else { 0.0 };
                (base + a * x + b * y + step + rng.range(-0.01, 0.01)) as f32
            }
        })
        .collect();
    let color = (0..width * height)
        .map(|_| {
            [
                rng.below(256) as u8,
                rng.below(256) as u8,
                rng.below(256) as u8,
            ]
        })
        .collect();
    Frame {
        width,
        height,
        intrinsics,
        depth,
        color,
        camera_to_world: None,
        source: "random".into(),
    }
}

#[test]
fn resample_matches_twin_on_random_frames() {
    let gpu = gpu();
    let mut rng = rng("resample");
    let mut pixels = 0;
    let mut mismatched = 0;
    for trial in 0..12 {
        let size = [8u32, 16, 30, 64][trial % 4];
        let frame = random_frame(&mut rng, size);
        let n = (4 * size * size) as usize;
        let depth = GpuBuffer::filled(gpu, n, POISON).unwrap();
        let color = GpuBuffer::filled(gpu, 3 * n, POISON).unwrap();
        resample_gpu_into(gpu, &frame, size, &depth, &color).unwrap();
        let (gd, gc) = (depth.read(gpu).unwrap(), color.read(gpu).unwrap());
        assert!(
            gd.iter().chain(&gc).all(|v| v.is_finite()),
            "unwritten output"
        );
        let (cd, cc) = resample_cpu(&frame, size);
        for i in 0..n {
            let same_depth = gd[i] == cd[i];
            let same_color = (0..3).all(|c| (gc[3 * i + c] - cc[3 * i + c]).abs() <= 1e-5);
            // Observed pixels only (on either side): a sample position exactly on a pixel
            // boundary may round differently, which random intrinsics make very rare.
            if gd[i] > 0.0 || cd[i] > 0.0 {
                pixels += 1;
                mismatched += !(same_depth && same_color) as usize;
            }
            if i as u32 % (4 * size) / size != 1 {
                assert_eq!((gd[i], gc[3 * i]), (0.0, 0.0), "only face 1 is observed");
            }
        }
        assert!(
            cd.iter().any(|d| *d > 0.0),
            "trial {trial}: nothing observed"
        );
    }
    assert!(pixels > 1000, "only {pixels} observed pixels");
    assert!(
        mismatched <= 1 + pixels / 10_000,
        "{mismatched} of {pixels} observed pixels differ from the twin"
    );
}

#[test]
fn resample_places_a_plane_at_its_depth_and_leaves_the_rest_unobserved() {
    // A 100 x 80 sensor at focal 50 sees tangents [-1, 1] x [-0.8, 0.8]: all of face 1's width.
    let (width, height) = (100, 80);
    let frame = Frame {
        width,
        height,
        intrinsics: Intrinsics {
            fx: 50.0,
            fy: 50.0,
            cx: 49.5,
            cy: 39.5,
        },
        depth: vec![2.5; width * height],
        color: vec![[255, 0, 0]; width * height],
        camera_to_world: None,
        source: "plane".into(),
    };
    let s = 32u32;
    let n = (4 * s * s) as usize;
    let depth = GpuBuffer::filled(gpu(), n, POISON).unwrap();
    let color = GpuBuffer::filled(gpu(), 3 * n, POISON).unwrap();
    resample_gpu_into(gpu(), &frame, s, &depth, &color).unwrap();
    let d = depth.read(gpu()).unwrap();
    let c = color.read(gpu()).unwrap();
    for row in 0..s {
        for column in 0..4 * s {
            let i = (row * 4 * s + column) as usize;
            let ray = pixel_ray(column, row, s);
            let inside = column / s == 1 && ray.y.abs() < 0.8 - 1.0 / s as f32;
            let outside = column / s != 1 || ray.y.abs() > 0.8 + 1.0 / s as f32;
            if inside {
                assert_eq!(d[i], 2.5, "({column}, {row})");
                assert!((c[3 * i] - 1.0).abs() < 1e-6 && c[3 * i + 1] == 0.0);
            } else if outside {
                assert_eq!(d[i], 0.0, "({column}, {row}) is outside the sensor");
            }
        }
    }
}

/// A random smooth depth panorama over all four faces with holes and depth jumps.
fn random_panorama(rng: &mut Rng, s: u32) -> Vec<f32> {
    let (fa, fb, phase) = (
        rng.range(1.0, 4.0),
        rng.range(1.0, 3.0),
        rng.range(0.0, std::f64::consts::TAU),
    );
    (0..4 * s * s)
        .map(|i| {
            let (c, r) = (
                (i % (4 * s)) as f64 / s as f64,
                (i / (4 * s)) as f64 / s as f64,
            );
            if rng.f64() < 0.1 {
                return 0.0;
            }
            let jump = if (c * 3.0 + r).fract() < 0.1 {
                2.0
            } else {
                0.0
            };
            (2.0 + 0.5 * (fa * c + phase).sin() + 0.3 * (fb * r).cos() + jump) as f32
        })
        .collect()
}

#[test]
fn normals_match_twin_on_random_panoramas() {
    let gpu = gpu();
    let mut rng = rng("normals");
    let (mut pixels, mut mismatched) = (0, 0);
    for s in [8u32, 17 * 2, 64] {
        let depth = random_panorama(&mut rng, s);
        let out = GpuBuffer::filled(gpu, 3 * depth.len(), POISON).unwrap();
        normals_gpu_into(gpu, &depth, &out, s, depth_jump(s)).unwrap();
        let got = out.read(gpu).unwrap();
        let want = normals_cpu(&depth, s, depth_jump(s));
        assert!(got.iter().all(|v| v.is_finite()), "unwritten output");
        assert!(want.iter().any(|v| *v != 0.0));
        for i in 0..depth.len() {
            let close = (0..3).all(|c| (got[3 * i + c] - want[3 * i + c]).abs() <= 2e-4);
            // Pixels with depth only (holes have no normal on either side); a range difference
            // exactly at the jump threshold may be judged differently, which is very rare.
            if depth[i] > 0.0 {
                pixels += 1;
                mismatched += !close as usize;
            } else {
                assert!(close, "pixel {i} is a hole but got a normal");
            }
        }
    }
    assert!(
        mismatched <= 1 + pixels / 10_000,
        "{mismatched} of {pixels} normals of pixels with depth differ from the twin"
    );
}

#[test]
fn normals_of_box_walls_are_analytic_on_all_faces_and_seams() {
    // The camera at the centre of a 6 x 6 m box: every face sees a wall 3 m along its axis, so
    // z-depth is 3 everywhere and each wall's normal points back at the camera.
    let s = 32u32;
    let depth = vec![3.0f32; (4 * s * s) as usize];
    let out = GpuBuffer::filled(gpu(), 3 * depth.len(), POISON).unwrap();
    normals_gpu_into(gpu(), &depth, &out, s, depth_jump(s)).unwrap();
    let got = out.read(gpu()).unwrap();
    let want_axis = [
        [1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0],
        [-1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    for (name, normals) in [("gpu", got), ("cpu", normals_cpu(&depth, s, depth_jump(s)))] {
        for row in 0..s {
            for column in 0..4 * s {
                let i = (row * 4 * s + column) as usize;
                let u = column % s;
                // At a seam pixel the central difference spans two walls: skip the two columns.
                if u == 0 || u == s - 1 {
                    continue;
                }
                let w = want_axis[(column / s) as usize];
                for c in 0..3 {
                    assert!(
                        (normals[3 * i + c] - w[c]).abs() < 1e-4,
                        "{name} ({column}, {row}): {:?}",
                        &normals[3 * i..3 * i + 3]
                    );
                }
            }
        }
    }
}

#[test]
fn a_borrowed_device_runs_kernels() {
    // The host application's own device and queue, as a graphics user would pass them.
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&Default::default())).unwrap();
    let (device, queue) = pollster::block_on(adapter.request_device(&Default::default())).unwrap();
    let gpu = relpose::Gpu::from_device(device.clone(), queue);
    let data: Vec<f32> = (0..1000).map(|i| i as f32).collect();
    let buf = GpuBuffer::from_slice(&gpu, &data).unwrap();
    assert_eq!(reduce(&gpu, &buf, ReduceOp::Sum).unwrap(), 499_500.0);
    assert_eq!(gpu.info().name, adapter.get_info().name);
}

#[test]
fn wgpu_validation_errors_come_back_as_errors() {
    use relpose::gpu::Dispatch;
    let gpu = gpu();
    let input = GpuBuffer::from_slice(gpu, &[1.0f32; 4]).unwrap();
    // reduce binds three buffers; binding two is a validation error, not a panic.
    let err = gpu
        .run(&[Dispatch {
            kernel: relpose::gpu::shaders::kernel::REDUCE,
            buffers: &[&input.buffer, &input.buffer],
            workgroups: [1, 1, 1],
        }])
        .unwrap_err();
    assert!(matches!(err, relpose::Error::Gpu(_)), "{err:?}");
    // A kernel that does not exist cannot be dispatched: only `shaders::kernel`'s handles
    // exist (tests/shaders.rs checks that they name the files).
    // The device still works afterwards.
    assert_eq!(reduce(gpu, &input, ReduceOp::Sum).unwrap(), 4.0);
}
