//! The shaders embedded at build time (see build.rs) and the `#include NAME` expansion.

use crate::error::{Error, Result};

include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// One kernel of `shaders/`: only the handles in [`kernel`] exist, one per file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Kernel(&'static str);

impl Kernel {
    /// Its name (the file under `shaders/`, without `.wgsl`).
    pub fn name(self) -> &'static str {
        self.0
    }
}

/// Names of all kernels (files `shaders/NAME.wgsl`).
pub fn kernel_names() -> impl Iterator<Item = &'static str> {
    KERNELS.iter().map(|(name, _)| *name)
}

/// The WGSL source of a kernel with its `#include NAME` lines replaced by the snippets
/// `shaders/include/NAME.wgsl` (each at most once, snippets may include others).
pub fn source(kernel: &str) -> Result<String> {
    let raw = KERNELS
        .iter()
        .find(|(name, _)| *name == kernel)
        .map(|(_, src)| *src)
        .ok_or_else(|| Error::Shader {
            name: kernel.into(),
            message: "no such kernel in shaders/".into(),
        })?;
    let mut done = Vec::new();
    expand(kernel, raw, &mut done)
}

fn expand(owner: &str, src: &str, done: &mut Vec<String>) -> Result<String> {
    let mut out = String::with_capacity(src.len());
    for line in src.lines() {
        match line.trim().strip_prefix("#include") {
            Some(rest) => {
                let name = rest.trim();
                if done.iter().any(|d| d == name) {
                    continue;
                }
                let snippet = INCLUDES
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, s)| *s)
                    .ok_or_else(|| Error::Shader {
                        name: owner.into(),
                        message: format!("#include {name}: no shaders/include/{name}.wgsl"),
                    })?;
                done.push(name.to_string());
                out += &expand(owner, snippet, done)?;
            }
            None => {
                out += line;
                out.push('\n');
            }
        }
    }
    Ok(out)
}
