//! The overlap of two views (DESIGN.md §5): each one's observed points in the room (or world)
//! frame, and the share of them that has a neighbour in the other's.

use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Vector3;

use super::Pose;

/// Points whose nearest neighbour in the other scan is within this distance count as overlap.
pub const OVERLAP_DISTANCE: f32 = 0.08;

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
