//! Embeds every shader in the binary: `shaders/*.wgsl` are kernels (one per file; compute entry
//! point `main`, or `vs_main` + `fs_main` for render shaders), `shaders/include/*.wgsl` are
//! snippets that kernels pull in with `#include NAME`.

use std::{env, fs, path::Path};

fn list(dir: &Path) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .filter_map(|entry| {
            let path = entry.ok()?.path();
            (path.extension()? == "wgsl").then(|| {
                let name = path.file_stem().unwrap().to_string_lossy().into_owned();
                (
                    name,
                    path.canonicalize().unwrap().to_string_lossy().into_owned(),
                )
            })
        })
        .collect();
    out.sort();
    out
}

fn table(name: &str, doc: &str, items: &[(String, String)]) -> String {
    let mut s = format!("/// {doc}\npub static {name}: &[(&str, &str)] = &[\n");
    for (stem, path) in items {
        s += &format!("    ({stem:?}, include_str!({path:?})),\n");
    }
    s + "];\n"
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    println!("cargo:rerun-if-changed={}", root.display());
    println!("cargo:rerun-if-changed={}", root.join("include").display());
    let code = table(
        "KERNELS",
        "Every kernel under `shaders/`: (name, WGSL source).",
        &list(&root),
    ) + &table(
        "INCLUDES",
        "Every file under `shaders/include/`: (name, WGSL source).",
        &list(&root.join("include")),
    );
    // A typed handle per kernel: a kernel that does not exist is a compile error, not a
    // failed dispatch.
    let mut handles = String::from(
        "/// A handle per kernel of `shaders/`, by its name in capitals.\npub mod kernel {\n    use super::Kernel;\n",
    );
    for (stem, _) in &list(&root) {
        handles += &format!(
            "    /// `shaders/{stem}.wgsl`.\n    pub const {}: Kernel = Kernel({stem:?});\n",
            stem.to_uppercase()
        );
    }
    let code = code + &handles + "}\n";
    let out = Path::new(&env::var("OUT_DIR").unwrap()).join("shaders.rs");
    fs::write(out, code).unwrap();
}
