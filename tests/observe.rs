//! The observation model: a sensor window of the front face with a structured-light sensor's
//! noise, through the same resampling as real frames.

mod common;

use relpose::eval::completion::nearest_column;
use relpose::rng::Rng;
use relpose::synth::camera::camera_pose;
use relpose::synth::observe::{KINECT, Observation, Sensor, depth_sigma};
use relpose::synth::{Room, View, render_cpu};
use relpose::{Pose, Scan};

/// A box room seen from a random spot inside it, at s = 64.
fn view(rng: &mut Rng, width: f32, depth: f32) -> View {
    let room = Room::empty_box(width, depth, 2.8);
    let eye = [
        rng.range(0.3, 0.7) as f32 * width,
        1.4,
        rng.range(0.3, 0.7) as f32 * depth,
    ];
    let pose: Pose = camera_pose(eye, rng.range(0.0, std::f64::consts::TAU), 0.0, 0.0);
    render_cpu(&room, 64, &pose)
}

#[test]
fn the_whole_face_is_the_view_itself() {
    let mut rng = common::rng("observe_full");
    let v = view(&mut rng, 5.0, 4.0);
    let got = Observation::Full.observe(&v, &mut rng, "v".into()).unwrap();
    let want = Scan::from_view(&v, None, "v".into());
    assert_eq!(got.mask, want.mask);
    assert_eq!(got.depth, want.depth);
}

#[test]
fn a_kinect_window_sees_a_fifth_of_the_front_face_with_the_sensors_noise() {
    let mut rng = common::rng("observe_kinect");
    let v = view(&mut rng, 4.0, 3.5);
    let seed = rng.next_u64();
    let scan = Observation::Kinect
        .observe(&v, &mut Rng::new(seed), "v".into())
        .unwrap();
    let s = 64usize;
    let w = 4 * s;
    let (tan_x, tan_y) = (
        (0.5 * KINECT.horizontal_fov_deg.to_radians()).tan(),
        (0.5 * KINECT.horizontal_fov_deg.to_radians()).tan() / KINECT.aspect,
    );
    let mut observed = 0;
    let mut errors = Vec::new();
    for i in 0..scan.mask.len() {
        if scan.mask[i] == 0 {
            continue;
        }
        observed += 1;
        let (col, row) = (i % w, i / w);
        assert_eq!(col / s, 1, "pixel {i} observed off the front face");
        // The face pixel's centre lies within the window (a pixel of slack for the taps).
        let x = ((col - s) as f64 + 0.5) / (0.5 * s as f64) - 1.0;
        let y = (row as f64 + 0.5) / (0.5 * s as f64) - 1.0;
        let slack = 2.0 / s as f64;
        assert!(
            x.abs() <= tan_x + slack && y.abs() <= tan_y + slack,
            "({x}, {y})"
        );
        if v.depth[i] > 0.0 {
            errors.push(((scan.depth[i] - v.depth[i]).abs(), depth_sigma(v.depth[i])));
        }
    }
    // The window is 4 tan(28.5°) tan(21.4°) / 4 = 21% of the face; holes take some of it.
    let share = observed as f64 / (s * s) as f64;
    assert!((0.08..0.23).contains(&share), "observed share {share}");
    // Noisy: most depths moved; by about the sensor's sigma, not more.
    let moved = errors.iter().filter(|(e, _)| *e > 1e-4).count();
    assert!(
        moved * 2 > errors.len(),
        "{moved} of {} moved",
        errors.len()
    );
    let mut scaled: Vec<f32> = errors.iter().map(|(e, sd)| e / sd).collect();
    scaled.sort_by(f32::total_cmp);
    let median = scaled[scaled.len() / 2];
    assert!(median < 2.0, "median error {median} sigmas");
    // The same seed gives the same scan, another seed another.
    let again = Observation::Kinect
        .observe(&v, &mut Rng::new(seed), "v".into())
        .unwrap();
    assert_eq!(again.depth, scan.depth);
    let other = Observation::Kinect
        .observe(&v, &mut Rng::new(seed ^ 1), "v".into())
        .unwrap();
    assert_ne!(other.depth, scan.depth);
    // The baseline copies observed pixels only, and leaves the observed alone.
    let (bd, _, _) = nearest_column(&scan, &v.semantic);
    let values: std::collections::HashSet<u32> = (0..scan.mask.len())
        .filter(|&i| scan.mask[i] == 1)
        .map(|i| scan.depth[i].to_bits())
        .collect();
    for (i, d) in bd.iter().enumerate() {
        assert!(
            values.contains(&d.to_bits()),
            "pixel {i} copies no observed depth"
        );
        if scan.mask[i] == 1 {
            assert_eq!(*d, scan.depth[i]);
        }
    }
}

#[test]
fn drawn_sensors_cover_the_stated_windows() {
    let mut rng = common::rng("observe_sensor");
    let (mut full, mut windows) = (0, 0);
    for _ in 0..200 {
        match Observation::Sensor.draw(&mut rng) {
            None => full += 1,
            Some(s) => {
                windows += 1;
                assert!((50.0..=90.0).contains(&s.horizontal_fov_deg));
                assert!((4.0..=5.0).contains(&s.max_range));
                let k = s.intrinsics();
                let fov = 2.0 * (0.5 * s.width as f64 / k.fx).atan().to_degrees();
                assert!((fov - s.horizontal_fov_deg).abs() < 1e-9);
            }
        }
    }
    assert!(
        full > 10 && windows > 100,
        "{full} whole faces, {windows} windows"
    );
}

#[test]
fn a_sensor_that_sees_nothing_in_range_is_an_error_not_a_panic() {
    let mut rng = common::rng("observe_empty");
    let v = view(&mut rng, 5.0, 4.0);
    // Nothing in a box room is nearer than the 0.4 m a structured-light sensor needs.
    let short = Sensor {
        max_range: 0.41,
        ..KINECT
    };
    match short.observe(&v, &mut rng, "far.view".into()) {
        Ok(_) => panic!("a sensor that reads nothing gave a scan"),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("far.view") && msg.contains("depth"), "{msg}");
        }
    }
}
