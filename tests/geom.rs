//! Conventions of src/geom: poses, cube-map faces, the weighted Horn fit, metrics.

mod common;

use glam::Vec3;
use nalgebra::{Matrix3, Vector3};
use relpose::Error;
use relpose::geom::cube::{CubeFace, face_ray, pixel_point, pixel_ray, project};
use relpose::geom::{
    HornInput, Pose, fit_rigid, least_turn, rotation_error_deg, translation_error,
};
use relpose::rng::Rng;

fn random_pose(rng: &mut Rng) -> Pose {
    let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
    let t = Vector3::new(
        rng.range(-3.0, 3.0),
        rng.range(-3.0, 3.0),
        rng.range(-3.0, 3.0),
    );
    Pose::from_axis_angle(axis, rng.range(0.0, std::f64::consts::PI), t)
}

fn random_points(rng: &mut Rng, n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|_| {
            Vector3::new(
                rng.range(-2.0, 2.0),
                rng.range(-2.0, 2.0),
                rng.range(0.5, 5.0),
            )
        })
        .collect()
}

fn unit(rng: &mut Rng) -> Vector3<f64> {
    Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize()
}

#[test]
fn pose_algebra_round_trips() {
    let mut rng = common::rng("pose_algebra");
    for _ in 0..50 {
        let (a, b) = (random_pose(&mut rng), random_pose(&mut rng));
        let p = random_points(&mut rng, 1)[0];
        // compose = apply first, then self
        let ab = b.compose(&a);
        assert!((ab.apply_point(&p) - b.apply_point(&a.apply_point(&p))).norm() < 1e-9);
        assert!((a.inverse().apply_point(&a.apply_point(&p)) - p).norm() < 1e-9);
        assert!((a.apply_normal(&p) - a.r * p).norm() < 1e-12);
        let back = Pose::from_matrix4(&a.to_matrix4()).unwrap();
        assert!((back.r - a.r).abs().max() < 1e-12 && (back.t - a.t).norm() < 1e-12);
        let q = a.quaternion();
        let from_q = Pose::from_quaternion(q, a.t.into()).unwrap();
        assert!((from_q.r - a.r).abs().max() < 1e-9);
        let json = serde_json::to_string(&a).unwrap();
        let parsed: Pose = serde_json::from_str(&json).unwrap();
        assert!((parsed.r - a.r).abs().max() < 1e-12);
    }
}

#[test]
fn between_cameras_maps_a_into_b() {
    let mut rng = common::rng("between_cameras");
    let (ma, mb) = (random_pose(&mut rng), random_pose(&mut rng));
    let rel = Pose::between_cameras(&ma, &mb);
    let p_a = random_points(&mut rng, 1)[0];
    let world = ma.apply_point(&p_a);
    let p_b = mb.inverse().apply_point(&world);
    assert!((rel.apply_point(&p_a) - p_b).norm() < 1e-9);
}

#[test]
fn from_matrix4_rejects_non_rigid() {
    let mut m = Pose::identity().to_matrix4();
    m[0][0] = 2.0;
    assert!(Pose::from_matrix4(&m).is_err());
    let mut m = Pose::identity().to_matrix4();
    m[3][0] = 1.0;
    assert!(Pose::from_matrix4(&m).is_err());
    let mut m = Pose::identity().to_matrix4();
    m[2][2] = -1.0; // a reflection
    assert!(Pose::from_matrix4(&m).is_err());
    let mut m = Pose::identity().to_matrix4();
    m[1][3] = f64::NAN;
    assert!(Pose::from_matrix4(&m).is_err());
    assert!(Pose::from_quaternion([0.0; 4], [0.0; 3]).is_err());
}

#[test]
fn metrics_follow_the_papers_protocol() {
    let truth = Pose::identity();
    let rot = Pose::from_axis_angle(Vector3::y(), 30f64.to_radians(), Vector3::zeros());
    assert!((rotation_error_deg(&rot, &truth) - 30.0).abs() < 1e-9);
    // A rotation about A's camera misplaces a centroid 2 m ahead by the chord length.
    let c = Vector3::new(0.0, 0.0, 2.0);
    let chord = 2.0 * 2.0 * (15f64.to_radians()).sin();
    assert!((translation_error(&rot, &truth, &c) - chord).abs() < 1e-9);
    let shift = Pose::new(Matrix3::identity(), Vector3::new(0.3, 0.0, 0.4));
    assert!((translation_error(&shift, &truth, &c) - 0.5).abs() < 1e-12);
}

#[test]
fn horn_recovers_random_poses_exactly() {
    let mut rng = common::rng("horn_exact");
    for trial in 0..100 {
        let truth = random_pose(&mut rng);
        let n = 3 + trial % 20;
        let p1 = random_points(&mut rng, n);
        let p2: Vec<_> = p1.iter().map(|p| truth.apply_point(p)).collect();
        let n1: Vec<_> = (0..n).map(|_| unit(&mut rng)).collect();
        let n2: Vec<_> = n1.iter().map(|v| truth.apply_normal(v)).collect();
        let weights: Vec<f64> = (0..n).map(|_| rng.range(0.1, 2.0)).collect();
        for mu in [0.0, 0.5] {
            let fit = fit_rigid(&HornInput {
                p1: &p1,
                p2: &p2,
                n1: &n1,
                n2: &n2,
                weights: &weights,
                mu,
            })
            .unwrap();
            assert!(
                (fit.r - truth.r).abs().max() < 1e-8,
                "trial {trial} mu {mu}"
            );
            assert!((fit.t - truth.t).norm() < 1e-8, "trial {trial} mu {mu}");
            assert!((fit.r.determinant() - 1.0).abs() < 1e-9);
        }
    }
}

#[test]
fn horn_returns_a_rotation_when_the_best_orthogonal_map_is_a_reflection() {
    let mut rng = common::rng("horn_reflection");
    let p1 = random_points(&mut rng, 12);
    // Mirror image: the unconstrained optimum has det -1.
    let p2: Vec<_> = p1.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
    let w = vec![1.0; 12];
    let fit = fit_rigid(&HornInput {
        p1: &p1,
        p2: &p2,
        n1: &[],
        n2: &[],
        weights: &w,
        mu: 0.0,
    })
    .unwrap();
    assert!((fit.r.determinant() - 1.0).abs() < 1e-9);
    assert!(
        (fit.r.transpose() * fit.r - Matrix3::identity())
            .abs()
            .max()
            < 1e-9
    );
    // Planar points (rank-2 M) are not degenerate and still recover the pose exactly.
    let truth = random_pose(&mut rng);
    let flat: Vec<_> = (0..10)
        .map(|_| Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 2.0))
        .collect();
    let moved: Vec<_> = flat.iter().map(|p| truth.apply_point(p)).collect();
    let w = vec![1.0; 10];
    let fit = fit_rigid(&HornInput {
        p1: &flat,
        p2: &moved,
        n1: &[],
        n2: &[],
        weights: &w,
        mu: 0.0,
    })
    .unwrap();
    assert!(rotation_error_deg(&fit, &truth) < 1e-5);
}

#[test]
fn horn_degenerate_inputs_are_errors_not_nan() {
    let mut rng = common::rng("horn_degenerate");
    let p = random_points(&mut rng, 5);
    let fit = |p1: &[Vector3<f64>], p2: &[Vector3<f64>], w: &[f64]| {
        fit_rigid(&HornInput {
            p1,
            p2,
            n1: &[],
            n2: &[],
            weights: w,
            mu: 0.0,
        })
    };
    assert!(matches!(
        fit(&p[..2], &p[..2], &[1.0, 1.0]),
        Err(Error::Degenerate(_))
    ));
    assert!(matches!(fit(&p, &p, &[0.0; 5]), Err(Error::Degenerate(_))));
    assert!(matches!(
        fit(&p, &p, &[1.0, 1.0, 0.0, 0.0, 0.0]),
        Err(Error::Degenerate(_))
    ));
    let line: Vec<_> = (0..6)
        .map(|i| Vector3::new(1.0, 2.0, 3.0) * i as f64)
        .collect();
    assert!(matches!(
        fit(&line, &line, &[1.0; 6]),
        Err(Error::Degenerate(_))
    ));
    let same = vec![Vector3::new(1.0, 1.0, 1.0); 4];
    assert!(matches!(
        fit(&same, &same, &[1.0; 4]),
        Err(Error::Degenerate(_))
    ));
    let mut nan = p.clone();
    nan[2].y = f64::NAN;
    assert!(fit(&nan, &p, &[1.0; 5]).is_err());
    assert!(fit(&p, &p[..4], &[1.0; 5]).is_err());
    assert!(fit(&p, &p, &[1.0, -1.0, 1.0, 1.0, 1.0]).is_err());
}

#[test]
fn least_turn_takes_one_direction_onto_another_by_the_least_angle() {
    let mut rng = common::rng("least_turn");
    for trial in 0..200 {
        let from = unit(&mut rng);
        // Every tenth pair nearly opposite or nearly equal: the cases where the axis vanishes.
        let to = match trial % 10 {
            0 => (-from + 1e-13 * unit(&mut rng)).normalize(),
            1 => (from + 1e-13 * unit(&mut rng)).normalize(),
            _ => unit(&mut rng),
        };
        let r = least_turn(&from, &to);
        assert!((r * from - to).norm() < 1e-9, "trial {trial}");
        assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-9);
        assert!((r.determinant() - 1.0).abs() < 1e-9);
        // The least turn: its angle is the angle between the two.
        let angle = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
        let between = from.dot(&to).clamp(-1.0, 1.0).acos();
        assert!((angle - between).abs() < 1e-6, "trial {trial}");
    }
}

#[test]
fn cube_faces_are_laid_out_as_designed() {
    let axes = [Vec3::NEG_X, Vec3::Z, Vec3::X, Vec3::NEG_Z];
    for (k, axis) in axes.iter().enumerate() {
        let face = CubeFace(k as u32);
        assert!((face.axis() - *axis).length() < 1e-6, "face {k} axis");
        assert!(
            (face.rotation().y_axis - Vec3::Y).length() < 1e-6,
            "face {k} keeps y down"
        );
        assert!((face.rotation().determinant() - 1.0).abs() < 1e-6);
        // The right edge of face k is the left edge of face k+1 (3 wraps to 0).
        let s = 32;
        let right_edge = face_ray(face, s as f32, 10.5, s).normalize();
        let left_edge = face_ray(CubeFace(((k + 1) % 4) as u32), 0.0, 10.5, s).normalize();
        assert!(
            (right_edge - left_edge).length() < 1e-6,
            "seam after face {k}"
        );
    }
}

/// A point exactly on a seam goes to the face on the seam's left in the panorama (the wrap
/// 3|0 included), as `project`'s doc says and `shaders/include/cube.wgsl` does.
#[test]
fn seam_points_go_to_the_face_on_the_left() {
    for (p, face) in [
        (Vec3::new(-1.0, 0.2, 1.0), 0),
        (Vec3::new(1.0, 0.2, 1.0), 1),
        (Vec3::new(1.0, -0.2, -1.0), 2),
        (Vec3::new(-1.0, 0.2, -1.0), 3),
    ] {
        assert_eq!(project(p * 2.5, 16).unwrap().face, CubeFace(face), "{p}");
    }
}

#[test]
fn pixel_point_pixel_round_trips_on_all_faces_and_seams() {
    let mut rng = common::rng("cube_round_trip");
    for s in [8u32, 64, 160] {
        for row in 0..s {
            for column in [
                0,
                1,
                s - 1,
                s,
                s + 1,
                2 * s - 1,
                2 * s,
                3 * s - 1,
                3 * s,
                4 * s - 1,
            ] {
                let depth = rng.range(0.2, 10.0) as f32;
                let p = pixel_point(column, row, depth, s);
                let hit = project(p, s).unwrap();
                assert_eq!(hit.pixel(s), (column, row), "s {s} pixel ({column}, {row})");
                assert!((hit.depth - depth).abs() <= 1e-5 * depth);
                let ray = pixel_ray(column, row, s);
                assert!(
                    (hit.face.axis().dot(ray) - 1.0).abs() < 1e-5,
                    "ray has unit depth on its face"
                );
            }
        }
        // Random continuous directions.
        for _ in 0..2000 {
            let p = Vec3::new(
                rng.range(-5.0, 5.0) as f32,
                rng.range(-5.0, 5.0) as f32,
                rng.range(-5.0, 5.0) as f32,
            );
            if let Some(hit) = project(p, s) {
                let q = face_ray(hit.face, hit.u, hit.v, s) * hit.depth;
                assert!(
                    (q - p).length() <= 1e-4 * p.length(),
                    "{p} -> {hit:?} -> {q}"
                );
                assert!((0.0..=s as f32).contains(&hit.u) && (0.0..=s as f32).contains(&hit.v));
            } else {
                // Only points above or below the four faces (no floor, ceiling) have no pixel.
                assert!(p.y.abs() > p.x.abs().max(p.z.abs()) - 1e-5);
            }
        }
    }
    assert!(project(Vec3::ZERO, 64).is_none());
    assert!(project(Vec3::new(0.0, -3.0, 1.0), 64).is_none());
    assert!(project(Vec3::new(f32::NAN, 0.0, 1.0), 64).is_none());
}

#[test]
fn buckets_split_overlap_at_the_papers_bounds_and_read_back_by_name() {
    use relpose::geom::Bucket;
    for (overlap, want) in [
        (1.0, Bucket::High),
        (0.5, Bucket::High),
        (0.4999, Bucket::Medium),
        (0.1, Bucket::Medium),
        (0.0999, Bucket::Low),
        (0.0, Bucket::Low),
    ] {
        assert_eq!(Bucket::of(overlap), want, "{overlap}");
    }
    for (k, b) in Bucket::ALL.into_iter().enumerate() {
        assert_eq!(b.index(), k);
        assert_eq!(Bucket::parse(b.name()), Some(b));
        let json = serde_json::to_string(&b).unwrap();
        assert_eq!(json, format!("\"{}\"", b.name()));
        assert_eq!(serde_json::from_str::<Bucket>(&json).unwrap(), b);
    }
    assert_eq!(
        Bucket::ALL.map(Bucket::name),
        ["[0.5,1]", "[0.1,0.5)", "[0,0.1)"]
    );
    let e = serde_json::from_str::<Bucket>("\"[0,1]\"")
        .unwrap_err()
        .to_string();
    assert!(e.contains("expected one of"), "{e}");
}
