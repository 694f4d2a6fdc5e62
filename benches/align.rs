//! One full alignment of real pairs, by stage, beside Open3D's RANSAC tutorial pipeline on the
//! same frames, in one run: the shipped sample pair, and two 7scenes-dev pairs that go through
//! the recurrent steps where that folder is at hand. `cargo bench --bench align`.
//!
//! relpose runs as `relpose align` does on this machine: the shipped models, the matcher's
//! kernels on the GPU unless the adapter is a CPU one (then their Rust twins), refinement on
//! the frames' full-resolution points. The peer is `benches/peers/open3d_pair.py`, run with
//! the Python of `RELPOSE_PEERS_PYTHON`, else `peers-env/bin/python` (benches/peers/README.md
//! makes it, with `peers-lib/` for Open3D's libusb); without either it is skipped with a
//! message. Each pair's peer runs just before relpose on the same pair.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use relpose::pipeline::{Timings, refine::Cloud, spec::FRAME_CLOUD_POINTS};
use relpose::{Aligner, Compute, Gpu, Scan, scan::load_7scenes};

const RUNS: usize = 5;

/// Open3D's median seconds per pair over `RUNS` runs, or why it was skipped.
fn run_open3d(root: &Path, a: &Path, b: &Path) -> Result<f64, String> {
    let python = std::env::var_os("RELPOSE_PEERS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("peers-env/bin/python"));
    if !python.exists() {
        return Err(format!(
            "{} not found (benches/peers/README.md makes it; or set RELPOSE_PEERS_PYTHON)",
            python.display()
        ));
    }
    let lib = root.join("peers-lib");
    let library_path = match std::env::var("LD_LIBRARY_PATH") {
        Ok(p) if !p.is_empty() => format!("{}:{p}", lib.display()),
        _ => lib.display().to_string(),
    };
    let out = Command::new(&python)
        .arg(root.join("benches/peers/open3d_pair.py"))
        .args([a, b])
        .args(["--repeat", &RUNS.to_string(), "--threads", "2"])
        .current_dir(root.join("benches/peers"))
        .env("LD_LIBRARY_PATH", library_path)
        .output()
        .map_err(|e| format!("running {}: {e}", python.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!(
            "open3d_pair.py failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    for line in text.lines() {
        if line.starts_with("rotation error") {
            println!("  Open3D RANSAC: {line}");
        }
    }
    text.lines()
        .find_map(|l| l.strip_prefix("seconds per pair (median of "))
        .and_then(|l| l.split(": ").nth(1))
        .and_then(|s| s.trim().parse::<f64>().ok())
        .ok_or_else(|| format!("no time in open3d_pair.py's output:\n{text}"))
}

/// Pairs timed: the shipped sample pair (95% overlap, which the geometric exit takes), and
/// where `../shared/data/7scenes-dev` is at hand two of its pairs that go through the steps
/// (14% and 1.5% overlap), so that the ratio is not only the exit's.
const PAIRS: [(&str, &str, &str); 3] = [
    ("assets/sample", "frame-000010", "frame-000050"),
    ("../shared/data/7scenes-dev", "frame-000250", "frame-000410"),
    ("../shared/data/7scenes-dev", "frame-000050", "frame-000410"),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    relpose::net::keep_freed_memory();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let pairs: Vec<(PathBuf, PathBuf)> = PAIRS
        .iter()
        .map(|(dir, a, b)| (root.join(dir).join(a), root.join(dir).join(b)))
        .filter(|(a, b)| {
            let there = |p: &Path| p.with_extension("depth.png").exists();
            there(a) && there(b)
        })
        .collect();
    let gpu = Gpu::new().ok();
    let aligner = Aligner::shipped(gpu.as_ref())?;
    let mut ratios = Vec::new();
    for (sa, sb) in &pairs {
        // Each pair's peer just before relpose on it, so that both see the machine alike (it
        // is shared and drifts); after a pause, since a peer run right after relpose's was
        // slower (its idle thread pool still spinning).
        std::thread::sleep(std::time::Duration::from_millis(500));
        let open3d = run_open3d(root, sa, sb);
        let total = bench_pair(&aligner, sa, sb)?;
        match open3d {
            Err(why) => println!("Open3D peer skipped: {why}"),
            Ok(o) => {
                println!("  Open3D RANSAC tutorial pipeline: {o:.3} s per pair (median)");
                println!("relpose/Open3D per pair: {:.2}x", total / o);
                ratios.push(total / o);
            }
        }
    }
    if !ratios.is_empty() {
        println!(
            "relpose/Open3D over the {} pairs: {:?}",
            ratios.len(),
            ratios
                .iter()
                .map(|r| (r * 100.0).round() / 100.0)
                .collect::<Vec<_>>()
        );
    }
    Ok(())
}

/// One pair timed `RUNS` times after a warm-up, printed by stage; its median seconds.
fn bench_pair(aligner: &Aligner, sa: &Path, sb: &Path) -> Result<f64, Box<dyn std::error::Error>> {
    let compute = aligner.compute();
    let (fa, fb) = (load_7scenes(sa)?, load_7scenes(sb)?);
    let size = aligner.face_size();
    let name = |p: &Path| {
        p.file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into())
    };
    println!(
        "{} and {} ({}), {RUNS} runs after a warm-up; matcher on {}",
        name(sa),
        name(sb),
        sa.parent()
            .map_or(String::new(), |p| p.display().to_string()),
        match compute {
            Compute::Cpu => "the CPU".to_string(),
            Compute::Gpu(g) => g.info().name.clone(),
        }
    );
    // (total, resampling with the sensor keypoints, refinement clouds, the aligner's stages)
    let mut runs: Vec<(f64, f64, f64, Timings)> = Vec::new();
    let mut error = f64::NAN;
    for run in 0..=RUNS {
        let start = Instant::now();
        // Side by side, as `relpose align` resamples them.
        let (a, b) = rayon::join(
            || Scan::from_frame(&fa, size, compute),
            || Scan::from_frame(&fb, size, compute),
        );
        let (a, b) = (a?, b?);
        let resample = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let (ca, cb) = (
            Cloud::from_frame(&fa, FRAME_CLOUD_POINTS),
            Cloud::from_frame(&fb, FRAME_CLOUD_POINTS),
        );
        let clouds = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let result = aligner.align_with_clouds(&a, &b, Some((&ca, &cb)))?;
        let align = start.elapsed().as_secs_f64();
        if let (Some(ma), Some(mb)) = (fa.camera_to_world, fb.camera_to_world) {
            let truth = relpose::Pose::between_cameras(&ma, &mb);
            error = relpose::geom::rotation_error_deg(&result.pose, &truth);
        }
        if run > 0 {
            runs.push((resample + clouds + align, resample, clouds, result.timings));
        }
        if run == RUNS && result.steps.is_empty() {
            println!("  (taken by the geometric exit: no recurrent steps)");
        }
    }
    runs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (total, resample, clouds, t) = runs[runs.len() / 2].clone();
    println!(
        "  relpose: rotation error {error:.2} deg; {total:.3} s per pair (median): resample with \
         the sensor keypoints {resample:.3}, clouds {clouds:.3}, completion {:.3}, warp {:.3}, \
         matching {:.3} (keypoints on the faces, candidates, spectral + IRLS), geometric \
         hypotheses {:.3}, scoring {:.3}, refinement {:.3}",
        t.completion, t.warp, t.matching, t.geometric, t.scoring, t.refinement
    );
    println!(
        "  relpose per pair, all {RUNS} runs: {:?} s",
        runs.iter()
            .map(|r| (r.0 * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    Ok(total)
}
