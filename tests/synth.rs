//! Synthetic rooms and their renderer: geometry checked analytically, the GPU render against
//! its ray-casting twin, generation determinism, overlap ratios.

mod common;

use glam::Vec3;
use nalgebra::Vector3;
use relpose::geom::cube::pixel_ray;
use relpose::synth::camera::{ObservedCloud, camera_pose, sample_cameras};
use relpose::synth::room::class;
use relpose::synth::{CLASSES, Layout, Renderer, Room, RoomMesh, View, render_cpu};

fn render(room: &Room, size: u32, pose: &relpose::Pose) -> View {
    let gpu = common::gpu();
    let renderer = Renderer::new(gpu, size).unwrap();
    renderer
        .render(gpu, &RoomMesh::new(gpu, room).unwrap(), pose)
        .unwrap()
}

#[test]
fn box_room_walls_are_at_analytic_depth_and_normal_on_all_faces() {
    let (w, d, h) = (5.0f32, 4.0f32, 2.8f32);
    let room = Room::empty_box(w, d, h);
    let eye = [1.7f32, 1.4, 2.3];
    let yaw = 0.4f64;
    let pose = camera_pose(eye, yaw, 0.0, 0.0);
    let s = 32u32;
    let gpu_view = render(&room, s, &pose);
    let cpu_view = render_cpu(&room, s, &pose);
    for (name, view) in [("gpu", &gpu_view), ("cpu", &cpu_view)] {
        let mut off = 0;
        for i in 0..(4 * s * s) as usize {
            let (column, row) = (i as u32 % (4 * s), i as u32 / (4 * s));
            let ray = pixel_ray(column, row, s);
            let dir_v = pose.apply_normal(&Vector3::new(ray.x as f64, ray.y as f64, ray.z as f64));
            let dir = Vec3::new(dir_v.x as f32, dir_v.y as f32, dir_v.z as f32);
            let o = Vec3::from(eye);
            // Interior planes: (axis, position, class).
            let planes = [
                (0, 0.0, class::WALL),
                (0, w, class::WALL),
                (2, 0.0, class::WALL),
                (2, d, class::WALL),
                (1, 0.0, class::FLOOR),
                (1, h, class::CEILING),
            ];
            let (t, axis, cls) = planes
                .iter()
                .filter_map(|&(a, p, c)| {
                    let t = (p - o[a]) / dir[a];
                    (t > 0.0).then_some((t, a, c))
                })
                .min_by(|x, y| x.0.total_cmp(&y.0))
                .unwrap();
            assert!(view.depth[i] > 0.0, "{name}: gap at ({column}, {row})");
            // Pixels whose ray runs within a hair of an edge of the box may see either plane.
            let second = planes
                .iter()
                .filter_map(|&(a, p, _)| {
                    let tt = (p - o[a]) / dir[a];
                    (tt > 0.0 && a != axis).then_some(tt)
                })
                .fold(f32::MAX, f32::min);
            if (second - t).abs() < 0.02 * t {
                continue;
            }
            let depth_ok = (view.depth[i] - t).abs() <= 1e-3 * t;
            let mut nw = Vec3::ZERO;
            nw[axis] = -dir[axis].signum();
            let nc =
                pose.inverse()
                    .apply_normal(&Vector3::new(nw.x as f64, nw.y as f64, nw.z as f64));
            let n = view.normal[i];
            let normal_ok = (0..3).all(|k| (n[k] as f64 - nc[k]).abs() < 2e-3);
            if !(depth_ok && normal_ok && view.semantic[i] == cls) {
                off += 1;
                assert!(
                    off < 3,
                    "{name} ({column}, {row}): depth {} want {t}, normal {n:?} want {nc:?}, class {} want {cls}",
                    view.depth[i],
                    view.semantic[i]
                );
            }
        }
    }
    // Seams: the last column of a face and the first of the next see points one pixel apart
    // (rays at a face edge are 1/s radians apart), never a gap.
    let gv = &gpu_view;
    for row in s / 4..3 * s / 4 {
        for face in 0..4u32 {
            let (a, b) = (face * s + s - 1, ((face + 1) % 4) * s);
            let pa = pixel_ray(a, row, s) * gv.depth[(row * 4 * s + a) as usize];
            let pb = pixel_ray(b, row, s) * gv.depth[(row * 4 * s + b) as usize];
            let spacing = pa.length() / s as f32;
            assert!(
                (pa - pb).length() < 3.0 * spacing,
                "seam after face {face}, row {row}: {pa} vs {pb}"
            );
        }
    }
}

#[test]
fn gpu_render_matches_ray_cast_twin_on_random_rooms() {
    let mut rng = common::rng("render_twin");
    let gpu = common::gpu();
    let s = 32u32;
    let renderer = Renderer::new(gpu, s).unwrap();
    let (mut pixels, mut geometry_off, mut color_off) = (0usize, 0usize, 0usize);
    for _ in 0..3 {
        let room = Room::generate(rng.next_u64());
        let mesh = RoomMesh::new(gpu, &room).unwrap();
        for pose in sample_cameras(&room, 2, &mut rng) {
            let g = renderer.render(gpu, &mesh, &pose).unwrap();
            let c = render_cpu(&room, s, &pose);
            for i in 0..g.depth.len() {
                pixels += 1;
                // Pixels at box edges may hit the neighbouring box: count, allow few.
                let same = g.instance[i] == c.instance[i]
                    && (g.depth[i] - c.depth[i]).abs() <= 1e-3 * c.depth[i]
                    && (0..3).all(|k| (g.normal[i][k] - c.normal[i][k]).abs() < 2e-3)
                    && (0..3).all(|k| {
                        (g.surface[i][k] - c.surface[i][k]).abs() < 1e-3 * c.depth[i].max(1.0)
                    });
                if !same {
                    geometry_off += 1;
                } else if (0..3).any(|k| g.color[i][k].abs_diff(c.color[i][k]) > 3) {
                    color_off += 1;
                }
                assert!(g.depth[i] > 0.0, "closed rooms have no gaps");
                assert_eq!(g.semantic[i], room.instances[g.instance[i] as usize].class);
            }
        }
    }
    assert!(
        geometry_off * 100 <= pixels,
        "{geometry_off} of {pixels} pixels see other geometry than the twin"
    );
    assert!(
        color_off * 50 <= pixels,
        "{color_off} of {pixels} pixels differ in colour from the twin"
    );
}

#[test]
fn rooms_are_deterministic_furnished_and_varied() {
    let a = Room::generate(42);
    assert_eq!(a, Room::generate(42));
    let mut kinds = std::collections::HashSet::new();
    let mut l_shapes = 0;
    for seed in 0..60u64 {
        let room = Room::generate(seed);
        kinds.insert(format!("{:?}", room.kind));
        l_shapes += (room.floor.len() == 2) as usize;
        let (x0, z0, x1, z1) = room.bounds();
        assert!(
            (3.0..=8.01).contains(&(x1 - x0)) && (3.0..=8.01).contains(&(z1 - z0)),
            "seed {seed}: {:?}",
            room.floor
        );
        assert!((2.4..=3.2).contains(&room.height));
        let classes: std::collections::HashSet<u8> =
            room.instances.iter().map(|i| i.class).collect();
        for needed in [class::WALL, class::FLOOR, class::CEILING] {
            assert!(classes.contains(&needed));
        }
        assert!(
            room.instances.len() > 6,
            "seed {seed}: only {} instances",
            room.instances.len()
        );
        // No two furniture footprints interpenetrate.
        for (i, f) in room.footprints.iter().enumerate() {
            for g in &room.footprints[i + 1..] {
                let overlap_x = f.x1.min(g.x1) - f.x0.max(g.x0);
                let overlap_z = f.z1.min(g.z1) - f.z0.max(g.z0);
                assert!(
                    overlap_x <= 1e-4 || overlap_z <= 1e-4,
                    "seed {seed}: {f:?} and {g:?} overlap"
                );
            }
        }
    }
    assert_eq!(kinds.len(), 3);
    assert!(l_shapes > 3);
}

/// The walls of a rectangular room that a part touches: 0 x = x0, 1 x = x1, 2 z = z0, 3 z = z1.
fn walls_touched(room: &Room, p: &relpose::synth::room::Part) -> Vec<usize> {
    let r = room.floor[0];
    let near = |a: f32, b: f32| (a - b).abs() < 0.02;
    [
        near(p.min[0], r.x0),
        near(p.max[0], r.x1),
        near(p.min[2], r.z0),
        near(p.max[2], r.z1),
    ]
    .iter()
    .enumerate()
    .filter_map(|(k, &t)| t.then_some(k))
    .collect()
}

#[test]
fn tied_rooms_face_the_television_to_the_sofa_and_keep_windows_on_the_side_walls() {
    let named = |name: &str| CLASSES.iter().position(|c| *c == name).unwrap() as u8;
    let (sofa, bed, tv, window) = (
        named("sofa"),
        named("bed"),
        named("television"),
        named("window"),
    );
    let (mut facing, mut pairs, mut windows) = (0, 0, 0);
    for seed in 0..80u64 {
        let room = Room::generate_with(seed, Layout::Tied);
        assert_eq!(room, Room::generate_with(seed, Layout::Tied));
        assert_eq!(room.layout, Layout::Tied);
        assert_eq!(
            Room::generate_with(seed, Layout::Independent),
            Room::generate(seed)
        );
        if room.floor.len() != 1 {
            continue;
        }
        let first = |class: u8| {
            room.parts
                .iter()
                .find(|p| room.instances[p.instance as usize].class == class)
        };
        // The sofa's (or the bed's) back wall is the anchor: the only wall its largest part
        // touches, as it stands off the side walls.
        let Some(anchor) = first(sofa)
            .or(first(bed))
            .map(|p| walls_touched(&room, p))
            .filter(|w| w.len() == 1)
            .map(|w| w[0])
        else {
            continue;
        };
        let opposite = anchor ^ 1;
        if let Some(t) = first(tv) {
            pairs += 1;
            facing += walls_touched(&room, t).contains(&opposite) as usize;
        }
        for p in room
            .parts
            .iter()
            .filter(|p| room.instances[p.instance as usize].class == window)
        {
            windows += 1;
            let on = walls_touched(&room, p);
            assert!(
                !on.contains(&anchor) && !on.contains(&opposite),
                "seed {seed}: a window on wall {on:?}, the anchor is {anchor}"
            );
        }
    }
    assert!(
        pairs >= 15 && windows >= 10,
        "{pairs} televisions, {windows} windows"
    );
    assert_eq!(
        facing, pairs,
        "televisions on the wall facing the sofa or bed"
    );
}

#[test]
fn a_tied_room_is_written_as_tied_and_an_independent_one_without_the_field() {
    let tied = serde_json::to_value(Room::generate_with(5, Layout::Tied)).unwrap();
    assert_eq!(tied["layout"], "tied");
    let plain = serde_json::to_value(Room::generate(5)).unwrap();
    assert!(plain.get("layout").is_none());
    // Manifests from before layouts read as independent rooms.
    let back: Room = serde_json::from_value(plain).unwrap();
    assert_eq!(back, Room::generate(5));
}

#[test]
fn overlap_of_a_view_with_itself_is_one_and_of_opposite_views_near_zero() {
    let room = Room::empty_box(6.0, 6.0, 2.8);
    let s = 32;
    let ahead = camera_pose([3.0, 1.5, 3.0], 0.0, 0.0, 0.0);
    let behind = camera_pose([3.0, 1.5, 3.0], std::f64::consts::PI, 0.0, 0.0);
    let side = camera_pose([3.2, 1.5, 3.0], 0.3, 0.0, 0.0);
    let cloud = |p: &relpose::Pose| ObservedCloud::new(&render(&room, s, p).depth, s, p);
    let (a, b, c) = (cloud(&ahead), cloud(&behind), cloud(&side));
    assert_eq!(a.overlap(&a), 1.0);
    assert!(a.overlap(&b) < 0.02, "{}", a.overlap(&b));
    let ac = a.overlap(&c);
    assert!(ac > 0.3 && ac < 1.0, "{ac}");
    assert_eq!(ac, c.overlap(&a));
}

#[test]
fn cameras_stay_on_the_floor_upright_and_out_of_furniture() {
    let mut rng = common::rng("cameras");
    for seed in 0..20u64 {
        let room = Room::generate(seed);
        for pose in sample_cameras(&room, 25, &mut rng) {
            let p = pose.t;
            assert!(
                room.inside(p.x as f32, p.z as f32, 0.39),
                "seed {seed}: camera at {p:?}"
            );
            assert!((1.2..=1.8).contains(&p.y));
            // Camera y (down) stays near the room's -y: pitch and roll of at most 5° each tilt it by
            // at most acos(cos 5° cos 5°) = 7.07°.
            let down = pose.apply_normal(&Vector3::y());
            assert!(
                down.dot(&-Vector3::y()) >= 5f64.to_radians().cos().powi(2) - 1e-12,
                "seed {seed}: tilted {down:?}"
            );
            assert!(
                !room
                    .footprints
                    .iter()
                    .any(|f| f.contains(p.x as f32, p.z as f32, -0.29))
            );
        }
    }
}

#[test]
fn a_room_without_a_free_spot_still_gets_cameras_inside_its_walls() {
    let mut rng = common::rng("cameras_crowded");
    let w = rng.range(3.0, 8.0) as f32;
    let d = rng.range(3.0, 8.0) as f32;
    let mut room = Room::empty_box(w, d, 2.6);
    let (x0, z0, x1, z1) = room.bounds();
    // Furniture everywhere: no spot is clear of it.
    room.footprints.push(relpose::synth::room::Rect {
        x0: x0 - 1.0,
        z0: z0 - 1.0,
        x1: x1 + 1.0,
        z1: z1 + 1.0,
    });
    let cams = sample_cameras(&room, 25, &mut rng);
    assert_eq!(cams.len(), 25);
    for pose in cams {
        let p = pose.t;
        assert!(
            room.inside(p.x as f32, p.z as f32, 0.09),
            "camera at {p:?} outside the {w} x {d} room"
        );
    }
}
