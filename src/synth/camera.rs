//! Cameras in a room, pairs of them, and their overlap ratio (DESIGN.md §5).

use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector3};

use super::room::Room;
use crate::geom::Pose;
use crate::rng::Rng;

/// Points whose nearest neighbour in the other scan is within this distance count as overlap.
pub(crate) const OVERLAP_DISTANCE: f32 = 0.08;

/// Camera-to-room pose of a camera at `position` (room frame, y up) turned by `yaw` about the
/// vertical, then tilted by `pitch` (about its x axis) and `roll` (about its optical axis).
/// At zero angles the camera looks along the room's -z with its y axis pointing down.
pub fn camera_pose(position: [f32; 3], yaw: f64, pitch: f64, roll: f64) -> Pose {
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let rot = |axis: Vector3<f64>, a: f64| {
        *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), a).matrix()
    };
    let r = rot(Vector3::y(), yaw) * flip * rot(Vector3::x(), pitch) * rot(Vector3::z(), roll);
    Pose::new(
        r,
        Vector3::new(position[0] as f64, position[1] as f64, position[2] as f64),
    )
}

/// `count` cameras around the room's centre: 1.2-1.8 m high, random yaw, pitch and roll within
/// ±5°, at least 0.4 m from walls and outside furniture footprints (grown by 0.3 m).
pub fn sample_cameras(room: &Room, count: usize, rng: &mut Rng) -> Vec<Pose> {
    let (x0, z0, x1, z1) = room.bounds();
    let (cx, cz) = ((x0 + x1) / 2.0, (z0 + z1) / 2.0);
    let mut out = Vec::with_capacity(count);
    let mut spread = 0.3f32;
    let mut tries = 0;
    while out.len() < count {
        tries += 1;
        if tries % 50 == 0 {
            spread = (spread + 0.1).min(1.0); // crowded centre: look further out
        }
        let x = cx + (x1 - x0) * spread * rng.range(-1.0, 1.0) as f32;
        let z = cz + (z1 - z0) * spread * rng.range(-1.0, 1.0) as f32;
        // A room that leaves no free spot still gets cameras: after many tries, anywhere
        // inside its walls (never outside them), furniture or not.
        let clear = if tries <= 20_000 {
            room.inside(x, z, 0.4) && !room.footprints.iter().any(|f| f.contains(x, z, -0.3))
        } else {
            room.inside(x, z, 0.1)
        };
        if !clear {
            continue;
        }
        let y = rng.range(1.2, 1.8) as f32;
        let tilt = 5f64.to_radians();
        out.push(camera_pose(
            [x, y, z],
            rng.range(0.0, std::f64::consts::TAU),
            rng.range(-tilt, tilt),
            rng.range(-tilt, tilt),
        ));
    }
    out
}

/// The observed points of a view (face 1 with depth, the part a real sensor would see) in
/// the camera frame.
pub fn observed_points(depth: &[f32], size: u32) -> Vec<Vec3> {
    use crate::geom::cube::{FRONT, pixel_face, points_where};
    points_where(depth, size, |i| {
        depth[i] > 0.0 && pixel_face(i, size) == FRONT
    })
}

fn to_room(points: &[Vec3], camera_to_room: &Pose) -> Vec<[f32; 3]> {
    points
        .iter()
        .map(|p| {
            let q = camera_to_room.apply_point(&Vector3::new(p.x as f64, p.y as f64, p.z as f64));
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect()
}

/// Fraction of `from`'s points with a neighbour in `tree` within [`OVERLAP_DISTANCE`].
fn covered(from: &[[f32; 3]], tree: &ImmutableKdTree<f32, 3>) -> f32 {
    if from.is_empty() {
        return 0.0;
    }
    let r2 = OVERLAP_DISTANCE * OVERLAP_DISTANCE;
    let hits = from
        .iter()
        .filter(|p| tree.nearest_one::<SquaredEuclidean>(p).distance <= r2)
        .count();
    hits as f32 / from.len() as f32
}

/// A view's observed points in the room frame with their k-d tree, for repeated overlap queries.
pub struct ObservedCloud {
    points: Vec<[f32; 3]>,
    tree: ImmutableKdTree<f32, 3>,
}

impl ObservedCloud {
    /// A's observed points (depth on the front face), in the room frame, with a search tree.
    pub fn new(depth: &[f32], size: u32, camera_to_room: &Pose) -> ObservedCloud {
        ObservedCloud::from_points(to_room(&observed_points(depth, size), camera_to_room))
    }

    /// A cloud of points already in the room (or world) frame, such as a real frame's.
    pub(crate) fn from_points(points: Vec<[f32; 3]>) -> ObservedCloud {
        let tree = ImmutableKdTree::new_from_slice(&points);
        ObservedCloud { points, tree }
    }

    /// The overlap ratio of DESIGN.md §5: the larger of the two directions' covered fractions.
    pub fn overlap(&self, other: &ObservedCloud) -> f32 {
        if self.points.is_empty() || other.points.is_empty() {
            return 0.0;
        }
        covered(&self.points, &other.tree).max(covered(&other.points, &self.tree))
    }
}
