//! Every kernel in shaders/ parses and validates with naga (so a broken shader fails here with
//! naga's message, not at run time) and keeps its workgroup memory within 16 KiB, the WebGPU
//! default: wgpu does not check it, and real GPUs fail where lavapipe runs.

use naga::valid::{Capabilities, ValidationFlags, Validator};
use relpose::gpu::shaders::{self, KERNELS};

const WORKGROUP_LIMIT: u32 = 16 * 1024;

/// Parses, validates and measures one kernel's workgroup memory; naga's message on failure.
fn check_kernel(name: &str, src: &str) -> Result<(), String> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    let info = Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    // A compute kernel's entry point is `main`; a render shader has `vs_main` and `fs_main`.
    let names: Vec<&str> = module
        .entry_points
        .iter()
        .map(|e| e.name.as_str())
        .collect();
    if !(names.contains(&"main") || (names.contains(&"vs_main") && names.contains(&"fs_main"))) {
        return Err(format!(
            "{name}: entry points {names:?}; expected `main`, or `vs_main` and `fs_main`"
        ));
    }
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .map_err(|e| format!("{name}: {e}"))?;
    for (i, entry) in module.entry_points.iter().enumerate() {
        let uses = info.get_entry_point(i);
        let bytes: u32 = module
            .global_variables
            .iter()
            .filter(|(h, g)| g.space == naga::AddressSpace::WorkGroup && !uses[*h].is_empty())
            .map(|(_, g)| layouter[g.ty].size)
            .sum();
        if bytes > WORKGROUP_LIMIT {
            return Err(format!(
                "{name}::{}: {bytes} bytes of workgroup memory (limit {WORKGROUP_LIMIT})",
                entry.name
            ));
        }
    }
    Ok(())
}

#[test]
fn every_kernel_validates_and_fits_workgroup_memory() {
    assert!(!KERNELS.is_empty());
    let failures: Vec<String> = shaders::kernel_names()
        .filter_map(|name| check_kernel(name, &shaders::source(name).unwrap()).err())
        .collect();
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

/// The check must catch what it claims to: oversized workgroup memory, bad syntax, invalid
/// code, a missing entry point.
#[test]
fn the_check_catches_broken_shaders() {
    let ok = "var<workgroup> tile: array<f32, 4096>;\n@compute @workgroup_size(64) fn main() { tile[0] = 1.0; }";
    assert_eq!(check_kernel("ok", ok), Ok(()));
    let big = ok.replace("4096", "4097");
    assert!(
        check_kernel("big", &big)
            .unwrap_err()
            .contains("16388 bytes of workgroup memory")
    );
    assert!(
        check_kernel(
            "syntax",
            "@compute @workgroup_size(1) fn main() { let x = ; }"
        )
        .is_err()
    );
    assert!(
        check_kernel(
            "types",
            "@compute @workgroup_size(1) fn main() { let x: u32 = 1.5; }"
        )
        .is_err()
    );
    assert!(check_kernel("entry", "@compute @workgroup_size(1) fn other() {}").is_err());
}

#[test]
fn every_wgsl_file_is_embedded() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "wgsl")
                .then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
        })
        .collect();
    on_disk.sort();
    let embedded: Vec<String> = shaders::kernel_names().map(String::from).collect();
    assert_eq!(on_disk, embedded);
    assert!(shaders::source("no_such_kernel").is_err());
}
