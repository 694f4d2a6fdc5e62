//! `relpose info`, `scan show` and `synth`: the adapter, single scans and synthetic datasets.

use super::*;

pub(crate) fn info() -> Result<()> {
    for (i, a) in Gpu::adapters().iter().enumerate() {
        println!(
            "adapter {i}: {} ({:?}, {:?}, driver {} {})",
            a.name, a.device_type, a.backend, a.driver, a.driver_info
        );
    }
    let gpu = Gpu::new()?;
    let a = gpu.info();
    let l = gpu.limits();
    println!(
        "chosen: {} ({:?} via {:?})",
        a.name, a.device_type, a.backend
    );
    println!(
        "max storage buffer binding: {} MiB",
        l.max_storage_buffer_binding_size >> 20
    );
    println!("max buffer size: {} MiB", l.max_buffer_size >> 20);
    println!(
        "max workgroup storage: {} KiB (kernels keep to 16)",
        l.max_compute_workgroup_storage_size >> 10
    );
    println!(
        "max invocations per workgroup: {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "max workgroups per dimension: {}",
        l.max_compute_workgroups_per_dimension
    );
    println!("features: {:?}", gpu.device.features());
    Ok(())
}

pub(crate) fn scan_show(
    frame: &FrameArgs,
    size: u32,
    out: &std::path::Path,
    scale: Option<u32>,
    device: DeviceChoice,
) -> Result<()> {
    relpose::scan::check_face_size(size)?;
    let source = frame.source()?;
    let mut guard = relpose::files::Guard::new();
    for input in source.inputs() {
        guard = guard.input("the frame", input);
    }
    guard.output("--out", Some(out)).check()?;
    let scale = scale.unwrap_or((1024 / (4 * size)).max(1));
    let (w, h) = sheet::stack_sides(size, 4, scale);
    sheet::check_picture(w, h + sheet::SCALE_BAR_HEIGHT as u64)?;
    let frame = source.load()?;
    let gpu = open_gpu(device)?;
    let compute = gpu.as_ref().map_or(Compute::Cpu, Compute::Gpu);
    let scan = Scan::from_frame(&frame, size, compute)?;
    relpose::files::write_png_rgb(out, &sheet::contact_sheet(&scan, scale))?;
    let observed = scan.mask.iter().filter(|m| **m == 1).count();
    let face = (size * size) as f64;
    let known_normals = scan.normal.iter().filter(|n| **n != [0.0; 3]).count();
    let (near, far) = sheet::depth_range(&scan.depth);
    println!(
        "{}: {}x{} frame -> face size {size} on {}",
        frame.source.display(),
        frame.width,
        frame.height,
        gpu.as_ref()
            .map_or("the CPU".to_string(), |g| g.info().name.clone())
    );
    println!(
        "observed: {:.1}% of face 1, depth {near:.2}-{far:.2} m (2nd-98th percentile), normals on {:.1}% of it",
        100.0 * observed as f64 / face,
        100.0 * known_normals as f64 / observed.max(1) as f64
    );
    if let Some(p) = frame.camera_to_world {
        println!("camera-to-world: {:?}", p.to_matrix4());
    }
    println!(
        "wrote {} (rows: colour, depth, normals, mask)",
        out.display()
    );
    Ok(())
}

pub(crate) fn synth(command: &Option<SynthCommand>, generate: &SynthGenerate) -> Result<()> {
    use relpose::synth::{dataset, pairs, preview};
    match command {
        None => {
            let (Some(rooms), Some(out)) = (generate.rooms, &generate.out) else {
                return Err(Error::BadInput(
                    "relpose synth needs --rooms N and --out DIR (or a subcommand: pairs, preview)"
                        .into(),
                ));
            };
            let gpu = Gpu::new()?;
            let bar = progress_bar(rooms * dataset::VIEWS_PER_ROOM, "views");
            let start = std::time::Instant::now();
            let skipped = dataset::generate(
                &gpu,
                out,
                rooms,
                generate.size,
                generate.seed,
                generate.layout,
                |done, _| bar.set_position(done as u64),
            )?;
            bar.finish();
            println!(
                "{rooms} rooms at face size {} in {} ({skipped} already complete) in {:.1} s on {}",
                generate.size,
                out.display(),
                start.elapsed().as_secs_f64(),
                gpu.info().name
            );
            Ok(())
        }
        Some(SynthCommand::Pairs {
            dir,
            per_bucket,
            split,
            seed,
            observe,
            out,
        }) => {
            check_dataset_out(dir, out)?;
            let bar = progress_bar(0, "rooms");
            let set =
                pairs::sample_pairs(dir, *per_bucket, *split, *seed, *observe, |done, total| {
                    bar.set_length(total as u64);
                    bar.set_position(done as u64);
                })?;
            bar.finish_and_clear();
            relpose::files::write_json(out, &set, "pair list")?;
            for name in relpose::geom::Bucket::ALL {
                let n = set.count(name);
                let note = if n < *per_bucket {
                    " (the split has no more)"
                } else {
                    ""
                };
                println!("{name}: {n} pairs{note}");
            }
            println!(
                "wrote {} (poses map points of view a's camera frame into view b's)",
                out.display()
            );
            Ok(())
        }
        Some(SynthCommand::Preview {
            dir,
            out,
            views,
            scale,
        }) => {
            check_dataset_out(dir, out)?;
            relpose::files::write_png_rgb(out, &preview::preview(dir, *views, *scale)?)?;
            println!(
                "wrote {} (per view, top to bottom: colour, depth, normal, semantic)",
                out.display()
            );
            Ok(())
        }
    }
}

/// Refuses an `--out` among a synthetic dataset's own files.
fn check_dataset_out(dir: &std::path::Path, out: &std::path::Path) -> Result<()> {
    relpose::files::Guard::new()
        .input("the dataset", relpose::files::Input::dataset(dir))
        .output("--out", Some(out))
        .check()
}
