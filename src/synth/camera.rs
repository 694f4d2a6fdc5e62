//! Cameras in a room, pairs of them, and their overlap ratio (DESIGN.md §5).

use nalgebra::{Matrix3, Vector3};

use super::room::Room;
use crate::geom::Pose;
pub use crate::geom::overlap::{OVERLAP_DISTANCE, ObservedCloud, observed_points};
use crate::rng::Rng;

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
