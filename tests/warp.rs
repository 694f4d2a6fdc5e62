//! The warp: GPU splat against its CPU twin (outputs poisoned first), the z-buffer's rules, and
//! the conventions on rendered views (a view warped by the true pose lands where the other
//! camera sees the same surfaces).

mod common;

use common::{POISON, gpu, rng};
use glam::Vec3;
use nalgebra::Vector3;
use relpose::Pose;
use relpose::gpu::GpuBuffer;
use relpose::synth::camera::{camera_pose, sample_cameras};
use relpose::synth::{Renderer, Room, RoomMesh};
use relpose::warp::{WarpSource, warp_cpu, warp_gpu, warp_gpu_into};

#[test]
fn warp_matches_twin_on_random_points() {
    let mut rng = rng("warp");
    for (size, count) in [(8u32, 50usize), (32, 3000), (64, 20000)] {
        let points: Vec<Vec3> = (0..count)
            .map(|_| {
                Vec3::new(
                    rng.range(-4.0, 4.0) as f32,
                    rng.range(-3.0, 3.0) as f32,
                    rng.range(-4.0, 4.0) as f32,
                )
            })
            .collect();
        let normals: Vec<Vec3> = (0..count).map(|_| rng.unit_vector()).collect();
        let colors: Vec<[f32; 3]> = (0..count)
            .map(|_| [rng.f32(), rng.f32(), rng.f32()])
            .collect();
        let src = WarpSource {
            points: &points,
            normals: &normals,
            colors: &colors,
        };
        let pose = Pose::from_axis_angle(
            Vector3::new(rng.normal(), rng.normal(), rng.normal()),
            rng.range(0.0, 3.0),
            Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-0.5, 0.5),
                rng.range(-1.0, 1.0),
            ),
        );
        let n = (4 * size * size) as usize;
        let d = GpuBuffer::filled(gpu(), n, POISON).unwrap();
        let nb = GpuBuffer::filled(gpu(), n, [POISON; 4]).unwrap();
        let cb = GpuBuffer::filled(gpu(), n, [POISON; 4]).unwrap();
        warp_gpu_into(gpu(), &src, &pose, size, &d, &nb, &cb).unwrap();
        let (gd, gn, gc) = (
            d.read(gpu()).unwrap(),
            nb.read(gpu()).unwrap(),
            cb.read(gpu()).unwrap(),
        );
        assert!(
            gd.iter().all(|v| v.is_finite())
                && gn.iter().flatten().all(|v| v.is_finite())
                && gc.iter().flatten().all(|v| v.is_finite()),
            "unwritten output"
        );
        let want = warp_cpu(&src, &pose, size).unwrap();
        let mut off = 0;
        for k in 0..n {
            let same = (gd[k] - want.depth[k]).abs() <= 1e-5 * want.depth[k].max(1.0)
                && (0..3).all(|c| {
                    (gn[k][c] - want.normal[k][c]).abs() < 1e-5 && gc[k][c] == want.color[k][c]
                });
            off += !same as usize;
        }
        // A point exactly on a pixel border may round to the neighbour: allow very few.
        assert!(
            off * 1000 <= n.max(1000),
            "size {size}: {off} of {n} pixels differ"
        );
        assert!(want.depth.iter().any(|d| *d > 0.0));
    }
}

/// Points exactly on the four seams land on the same faces on the GPU as on the CPU (the
/// kernel's `project_face` and `geom::cube::project`).
#[test]
fn seam_points_land_on_the_same_face_as_the_twin() {
    let mut rng = rng("warp_seams");
    let size = 16u32;
    let mut points = Vec::new();
    for (sx, sz) in [(-1.0f32, 1.0f32), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
        for _ in 0..6 {
            let (r, y) = (rng.range(0.5, 4.0) as f32, rng.range(-0.4, 0.4) as f32);
            points.push(Vec3::new(sx * r, y * r, sz * r));
        }
    }
    let normals = vec![Vec3::Y; points.len()];
    let colors: Vec<[f32; 3]> = (0..points.len())
        .map(|_| [rng.f32(), rng.f32(), rng.f32()])
        .collect();
    let src = WarpSource {
        points: &points,
        normals: &normals,
        colors: &colors,
    };
    let n = (4 * size * size) as usize;
    let d = GpuBuffer::filled(gpu(), n, POISON).unwrap();
    let nb = GpuBuffer::filled(gpu(), n, [POISON; 4]).unwrap();
    let cb = GpuBuffer::filled(gpu(), n, [POISON; 4]).unwrap();
    warp_gpu_into(gpu(), &src, &Pose::identity(), size, &d, &nb, &cb).unwrap();
    let (gd, gc) = (d.read(gpu()).unwrap(), cb.read(gpu()).unwrap());
    let want = warp_cpu(&src, &Pose::identity(), size).unwrap();
    let hit: Vec<usize> = (0..n).filter(|&k| want.depth[k] > 0.0).collect();
    assert!(hit.len() >= 12, "{} pixels hit", hit.len());
    for k in 0..n {
        assert_eq!(gd[k] > 0.0, want.depth[k] > 0.0, "pixel {k}");
        if want.depth[k] > 0.0 {
            assert_eq!(gc[k][..3], want.color[k][..], "pixel {k}");
        }
    }
}

#[test]
fn nearest_point_wins_and_ties_go_to_the_lowest_index() {
    let dir = Vec3::new(0.1, -0.05, 1.0);
    let points = [dir * 5.0, dir * 2.0, dir * 3.0, dir * 2.0];
    let normals = [Vec3::Z; 4];
    let colors = [
        [0.1, 0.0, 0.0],
        [0.2, 0.0, 0.0],
        [0.3, 0.0, 0.0],
        [0.4, 0.0, 0.0],
    ];
    for order in [[0usize, 1, 2, 3], [3, 2, 1, 0]] {
        let p: Vec<Vec3> = order.iter().map(|&i| points[i]).collect();
        let c: Vec<[f32; 3]> = order.iter().map(|&i| colors[i]).collect();
        let src = WarpSource {
            points: &p,
            normals: &normals,
            colors: &c,
        };
        for w in [
            warp_gpu(gpu(), &src, &Pose::identity(), 16).unwrap(),
            warp_cpu(&src, &Pose::identity(), 16).unwrap(),
        ] {
            let k = w.depth.iter().position(|d| *d > 0.0).unwrap();
            assert!((w.depth[k] - 2.0).abs() < 1e-6);
            // Points 1 and 3 tie at depth 2: the one listed first wins.
            let first = if order[0] == 0 { 0.2 } else { 0.4 };
            assert_eq!(w.color[k][0], first);
            assert_eq!(w.depth.iter().filter(|d| **d > 0.0).count(), 1);
        }
    }
    let bad = [Vec3::new(f32::NAN, 0.0, 1.0)];
    assert!(
        warp_cpu(
            &WarpSource {
                points: &bad,
                normals: &[Vec3::Z],
                colors: &[[0.0; 3]]
            },
            &Pose::identity(),
            16
        )
        .is_err()
    );
    assert!(
        warp_cpu(
            &WarpSource {
                points: &points,
                normals: &[Vec3::Z],
                colors: &colors
            },
            &Pose::identity(),
            16
        )
        .is_err()
    );
}

#[test]
fn rendered_view_warped_by_the_true_pose_matches_the_other_camera() {
    let gpu = gpu();
    let mut rng = rng("warp_render");
    let s = 32u32;
    let renderer = Renderer::new(gpu, s).unwrap();
    let mut agree = 0usize;
    let mut landed = 0usize;
    for seed in 0..3u64 {
        let room = Room::generate(seed + 100);
        let mesh = RoomMesh::new(gpu, &room).unwrap();
        let cams = sample_cameras(&room, 2, &mut rng);
        let (va, vb) = (
            renderer.render(gpu, &mesh, &cams[0]).unwrap(),
            renderer.render(gpu, &mesh, &cams[1]).unwrap(),
        );
        let w = 4 * s;
        // All of A's pixels (a complete scan), into B's frame.
        let idx: Vec<usize> = (0..va.depth.len()).filter(|&i| va.depth[i] > 0.0).collect();
        let points: Vec<Vec3> = idx
            .iter()
            .map(|&i| relpose::geom::cube::pixel_point(i as u32 % w, i as u32 / w, va.depth[i], s))
            .collect();
        let normals: Vec<Vec3> = idx.iter().map(|&i| Vec3::from(va.normal[i])).collect();
        let colors: Vec<[f32; 3]> = idx
            .iter()
            .map(|&i| va.color[i].map(|c| c as f32 / 255.0))
            .collect();
        let rel = Pose::between_cameras(&cams[0], &cams[1]);
        let warped = warp_gpu(
            gpu,
            &WarpSource {
                points: &points,
                normals: &normals,
                colors: &colors,
            },
            &rel,
            s,
        )
        .unwrap();
        for k in 0..warped.depth.len() {
            if warped.depth[k] > 0.0 {
                landed += 1;
                agree += ((warped.depth[k] - vb.depth[k]).abs() < 0.05 * vb.depth[k]) as usize;
            }
        }
        // Identity warp of A into itself gives A back.
        let same = warp_gpu(
            gpu,
            &WarpSource {
                points: &points,
                normals: &normals,
                colors: &colors,
            },
            &Pose::identity(),
            s,
        )
        .unwrap();
        for &i in &idx {
            assert!(
                (same.depth[i] - va.depth[i]).abs() <= 1e-4 * va.depth[i],
                "pixel {i}"
            );
        }
    }
    let share = agree as f64 / landed as f64;
    assert!(
        share > 0.8,
        "only {share:.2} of warped pixels agree with the other camera's depth"
    );
    // The pose convention end to end: a camera turned 90° to the right sees its former front
    // on its left face.
    let ahead = camera_pose([2.0, 1.5, 2.0], 0.0, 0.0, 0.0);
    let right = camera_pose([2.0, 1.5, 2.0], -std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let rel = Pose::between_cameras(&ahead, &right);
    let front = [Vec3::new(0.0, 0.0, 3.0)];
    let w = warp_cpu(
        &WarpSource {
            points: &front,
            normals: &[Vec3::Z],
            colors: &[[1.0; 3]],
        },
        &rel,
        16,
    )
    .unwrap();
    let k = w.depth.iter().position(|d| *d > 0.0).unwrap();
    assert_eq!((k % 64) / 16, 0, "lands on face 0 (left)");
}
