//! Cube-map views rendered per second on this machine's adapter (4 faces, 4 render targets,
//! readback included) beside the CPU ray-casting twin, at s = 64 and s = 160, in one run.
//! `cargo bench --bench render`.

mod common;

use std::time::Instant;

use relpose::rng::Rng;
use relpose::synth::camera::sample_cameras;
use relpose::synth::{Renderer, Room, RoomMesh, render_cpu};

fn main() {
    let gpu = common::gpu_or_exit("render bench");
    println!("adapter: {} ({:?})", gpu.info().name, gpu.info().backend);
    println!(
        "{:>5} {:>14} {:>14} {:>9}",
        "s", "gpu views/s", "cpu views/s", "gpu/cpu"
    );
    let rooms: Vec<Room> = (0..4).map(Room::generate).collect();
    for size in [64u32, 160] {
        let renderer = Renderer::new(&gpu, size).expect("renderer");
        let mut rng = Rng::new(1);
        let jobs: Vec<_> = rooms
            .iter()
            .map(|r| (r, sample_cameras(r, 10, &mut rng)))
            .collect();
        let meshes: Vec<RoomMesh> = rooms
            .iter()
            .map(|r| RoomMesh::new(&gpu, r).expect("mesh"))
            .collect();
        renderer
            .render(&gpu, &meshes[0], &jobs[0].1[0])
            .expect("warm-up");
        let start = Instant::now();
        let mut n = 0;
        for ((_, cams), mesh) in jobs.iter().zip(&meshes) {
            for pose in cams {
                renderer.render(&gpu, mesh, pose).expect("render");
                n += 1;
            }
        }
        let gpu_rate = n as f64 / start.elapsed().as_secs_f64();
        let start = Instant::now();
        let cpu_views = 4;
        for (room, cams) in jobs.iter().take(cpu_views) {
            render_cpu(room, size, &cams[0]);
        }
        let cpu_rate = cpu_views as f64 / start.elapsed().as_secs_f64();
        println!(
            "{size:>5} {gpu_rate:>14.1} {cpu_rate:>14.2} {:>9.1}",
            gpu_rate / cpu_rate
        );
    }
}
