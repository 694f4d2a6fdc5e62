//! A host wgpu application that lends relpose its own device and queue: it opens a device the
//! way an application would, aligns the two shipped sample frames with the shipped model, and
//! prints the pose. Run with `cargo run --release --example embed`.

use std::path::Path;

use relpose::{Aligner, Gpu, scan::load_7scenes};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The host's own device, as any wgpu application creates it.
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host application"),
        required_limits: adapter.limits(),
        ..Default::default()
    }))?;

    // relpose shares it: no second device is created. The aligner owns what it needs (the
    // shipped models, a handle on the device), so the host can keep it in its own state.
    let gpu = Gpu::from_device(device.clone(), queue.clone());
    // As `relpose align` aligns: the sensor model for sensor windows (these are Kinect frames),
    // the matcher's kernels on the GPU, or on a CPU adapter (lavapipe) their Rust twins, which
    // are faster there.
    let aligner = Aligner::shipped(Some(&gpu))?;

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/sample");
    let fa = load_7scenes(&root.join("frame-000010"))?;
    let fb = load_7scenes(&root.join("frame-000050"))?;
    let result = aligner.align_frames(&fa, &fb)?;

    println!("adapter: {}", gpu.info().name);
    println!("pose of frame-000010's camera frame in frame-000050's (p_B = R p_A + t):");
    for row in result.pose.to_matrix4() {
        println!("  {row:>9.5?}");
    }
    println!(
        "confidence {:.3}, {:.2} s",
        result.confidence, result.seconds
    );
    if let (Some(ma), Some(mb)) = (fa.camera_to_world, fb.camera_to_world) {
        let truth = relpose::Pose::between_cameras(&ma, &mb);
        println!(
            "rotation error against the frames' ground truth: {:.2}°",
            relpose::geom::rotation_error_deg(&result.pose, &truth)
        );
    }
    Ok(())
}
