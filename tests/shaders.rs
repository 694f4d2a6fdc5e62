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

/// `fn name(` in `file`: whether `#[test]` stands right before it, and its text up to the
/// closing brace at the start of a line.
fn find_function(file: &str, name: &str) -> Option<(bool, String)> {
    let text = std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file))
        .unwrap_or_else(|e| panic!("{file}: {e}"));
    let start = text.find(&format!("fn {name}("))?;
    let end = text[start..]
        .find("\n}\n")
        .map_or(text.len(), |e| start + e + 2);
    let is_test = text[..start].trim_end().ends_with("#[test]");
    Some((is_test, text[start..end].to_string()))
}

/// A struct member: name, byte offset, byte size.
type Member = (String, u32, u32);

/// The WGSL struct `name` of a kernel as naga lays it out: size and members.
fn wgsl_layout(kernel: &str, name: &str) -> Option<(u32, Vec<Member>)> {
    let src = shaders::source(kernel).unwrap();
    let module = naga::front::wgsl::parse_str(&src).unwrap();
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    module.types.iter().find_map(|(_, ty)| {
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            return None;
        };
        (ty.name.as_deref() == Some(name)).then(|| {
            let fields = members
                .iter()
                .map(|m| {
                    let size = layouter[m.ty].size;
                    (m.name.clone().unwrap_or_default(), m.offset, size)
                })
                .collect();
            (*span, fields)
        })
    })
}

/// What differs between a host struct and the WGSL struct it mirrors: total size, and every
/// named (not `_` padding) field's offset and size on either side.
fn layout_problems(kernel: &str, host: &relpose::gpu::layout::HostLayout) -> Vec<String> {
    let mut out = Vec::new();
    let Some((size, members)) = wgsl_layout(kernel, host.wgsl) else {
        return vec![format!("{kernel}: no WGSL struct {}", host.wgsl)];
    };
    let at = format!("{kernel}: {}", host.wgsl);
    let summed: usize = host.fields.iter().map(|f| f.2).sum();
    if summed != host.size {
        out.push(format!(
            "{at}: the host fields listed sum to {summed} bytes of {} (one left out, or implicit padding)",
            host.size
        ));
    }
    if size as usize != host.size {
        out.push(format!(
            "{at}: {size} bytes in WGSL, {} on the host",
            host.size
        ));
    }
    for (name, offset, bytes) in host.fields.iter().filter(|f| !f.0.starts_with('_')) {
        match members.iter().find(|m| m.0 == *name) {
            None => out.push(format!("{at}: host field `{name}` is not in WGSL")),
            Some(m) if (m.1 as usize, m.2 as usize) != (*offset, *bytes) => out.push(format!(
                "{at}.{name}: offset {} size {} in WGSL, offset {offset} size {bytes} on the host",
                m.1, m.2
            )),
            Some(_) => {}
        }
    }
    for m in members.iter().filter(|m| !m.0.starts_with('_')) {
        if !host.fields.iter().any(|f| f.0 == m.0) {
            out.push(format!("{at}: WGSL member `{}` has no host field", m.0));
        }
    }
    out
}

/// Every kernel is in `kernel_table` once, with a twin and a test that exist, a test that
/// poisons its outputs and calls the twin, and host structs laid out as naga lays out the WGSL.
#[test]
fn every_kernel_has_its_twin_its_test_and_matching_layouts() {
    let table = relpose::kernel_table::kernels();
    let names: Vec<&str> = table.iter().map(|k| k.name).collect();
    let embedded: Vec<&str> = shaders::kernel_names().collect();
    assert_eq!(
        names, embedded,
        "kernel_table lists every shader once, in file order"
    );
    let mut problems = Vec::new();
    for k in &table {
        let (twin_file, twin) = k.twin;
        if find_function(twin_file, twin).is_none() {
            problems.push(format!("{}: no fn {twin} in {twin_file}", k.name));
        }
        let (test_file, test) = k.test;
        match find_function(test_file, test) {
            None => problems.push(format!("{}: no fn {test} in {test_file}", k.name)),
            Some((is_test, body)) => {
                if !is_test {
                    problems.push(format!("{}: {test} is not a #[test]", k.name));
                }
                if !body.contains(k.unwritten_check) {
                    problems.push(format!(
                        "{}: {test} does not check for unwritten outputs (no `{}`)",
                        k.name, k.unwritten_check
                    ));
                }
            }
        }
        for host in &k.layouts {
            problems.extend(layout_problems(k.name, host));
        }
        if k.layouts.is_empty() {
            problems.push(format!("{}: no host layout listed", k.name));
        }
    }
    assert!(problems.is_empty(), "\n{}", problems.join("\n"));
}

/// The layout check finds what it claims to: a moved field, a missing one, a size mismatch.
#[test]
fn the_layout_check_catches_mismatches() {
    use relpose::gpu::layout::HostLayout;
    let good = relpose::kernel_table::kernels()
        .into_iter()
        .find(|k| k.name == "matmul")
        .unwrap()
        .layouts[0]
        .clone();
    assert!(layout_problems("matmul", &good).is_empty());
    let mut moved = good.clone();
    moved.fields.swap(0, 1);
    (moved.fields[0].1, moved.fields[1].1) = (0, 4);
    assert!(!layout_problems("matmul", &moved).is_empty());
    let mut missing: HostLayout = good.clone();
    missing.fields.retain(|f| f.0 != "k");
    assert!(
        layout_problems("matmul", &missing)
            .iter()
            .any(|p| p.contains("`k` has no host field"))
    );
    let mut bigger = good.clone();
    bigger.size += 16;
    assert!(!layout_problems("matmul", &bigger).is_empty());
    let mut wrong_struct = good;
    wrong_struct.wgsl = "Nothing";
    assert!(!layout_problems("matmul", &wrong_struct).is_empty());
}
