//! Outputs that never overwrite inputs: before any work, a command names what it reads and
//! what it writes, and an output that would land on one of its inputs, or on another of its
//! outputs, is refused with both names.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Something a command reads, as far as its outputs must stay clear of it.
#[derive(Clone, Debug)]
pub enum Input {
    /// One file.
    File(PathBuf),
    /// The files of one frame: `DIR/STEM.*` (a 7-Scenes frame's colour, depth and pose, a
    /// synthetic view's images).
    Frame {
        /// The frame's folder.
        dir: PathBuf,
        /// The name its files start with, before the first dot of the suffix.
        stem: String,
    },
    /// The data files in a folder and below it (a TUM sequence, a folder of frames): any file
    /// there with one of `extensions` (lowercase, without the dot).
    Folder {
        /// The folder.
        dir: PathBuf,
        /// The extensions of the files its reader reads.
        extensions: &'static [&'static str],
    },
}

/// The extensions of the files a folder of frames holds (images, pose and camera text, EXR).
pub const FRAME_FILES: &[&str] = &["png", "jpg", "jpeg", "txt", "exr"];

impl Input {
    /// A synthetic dataset (`relpose synth`'s folder): its images, EXR depth, view JSON and
    /// text, here and below.
    pub fn dataset(dir: &Path) -> Input {
        Input::Folder {
            dir: dir.to_path_buf(),
            extensions: &["png", "exr", "json", "txt"],
        }
    }
}

/// What one command reads and writes, checked before its work ([`Guard::check`]).
#[derive(Default)]
pub struct Guard {
    inputs: Vec<(String, Input)>,
    outputs: Vec<(String, PathBuf)>,
}

/// Where a path is once symlinks are followed (the file a write lands on), as an absolute path
/// with its folder canonical; `None` where its folder does not exist (it cannot be an input).
fn landing(path: &Path) -> Option<PathBuf> {
    let target = super::write_target(path).ok()?;
    if let Ok(full) = target.canonicalize() {
        return Some(full);
    }
    let name = target.file_name()?;
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Some(dir.canonicalize().ok()?.join(name))
}

/// The (device, inode) of an existing file, for telling hard links apart from copies.
fn identity(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

impl Input {
    /// Whether a write landing on `out` (see [`landing`]) would change this input.
    fn covers(&self, out: &Path) -> bool {
        match self {
            Input::File(p) => {
                landing(p).as_deref() == Some(out)
                    || identity(p).is_some_and(|id| identity(out) == Some(id))
            }
            Input::Frame { dir, stem } => {
                let Some(dir) = dir_of(dir) else {
                    return false;
                };
                let of_frame = |name: &std::ffi::OsStr| {
                    name.to_string_lossy()
                        .strip_prefix(stem.as_str())
                        .is_some_and(|rest| rest.starts_with('.'))
                };
                if out.parent() == Some(dir.as_path()) && out.file_name().is_some_and(of_frame) {
                    return true;
                }
                // A hard link to one of the frame's files, under another name.
                let Some(id) = identity(out) else {
                    return false;
                };
                std::fs::read_dir(&dir).is_ok_and(|entries| {
                    entries
                        .flatten()
                        .any(|e| of_frame(&e.file_name()) && identity(&e.path()) == Some(id))
                })
            }
            Input::Folder { dir, extensions } => {
                let Some(dir) = dir_of(dir) else {
                    return false;
                };
                let ext = out
                    .extension()
                    .map(|e| e.to_string_lossy().to_lowercase())
                    .unwrap_or_default();
                out.starts_with(&dir) && extensions.contains(&ext.as_str())
            }
        }
    }
}

/// A folder's canonical path ("" is the current folder).
fn dir_of(dir: &Path) -> Option<PathBuf> {
    if dir.as_os_str().is_empty() {
        Path::new(".").canonicalize().ok()
    } else {
        dir.canonicalize().ok()
    }
}

impl Guard {
    /// A guard with nothing named yet.
    pub fn new() -> Guard {
        Guard::default()
    }

    /// Adds an input: `what` names it in the refusal (`scan A`, `--weights`, `the pair list`).
    pub fn input(mut self, what: impl Into<String>, input: Input) -> Guard {
        self.inputs.push((what.into(), input));
        self
    }

    /// Adds a file input, if there is one.
    pub fn file(self, what: impl Into<String>, path: Option<&Path>) -> Guard {
        match path {
            Some(p) => self.input(what, Input::File(p.to_path_buf())),
            None => self,
        }
    }

    /// Adds an output, if there is one: `flag` names it in the refusal (`--json`).
    pub fn output(mut self, flag: impl Into<String>, path: Option<&Path>) -> Guard {
        if let Some(p) = path {
            self.outputs.push((flag.into(), p.to_path_buf()));
        }
        self
    }

    /// Refuses an output that lands on an input or on another output, and one that holds
    /// something other than a regular file ([`super::check_out`]).
    pub fn check(&self) -> Result<()> {
        let mut seen: Vec<(&str, &Path, PathBuf)> = Vec::new();
        for (flag, path) in &self.outputs {
            super::check_out(path)?;
            let Some(out) = landing(path) else {
                continue;
            };
            for (what, input) in &self.inputs {
                if input.covers(&out) {
                    return Err(Error::bad_file(
                        path,
                        format!(
                            "{flag} would overwrite {what} ({}); relpose never writes over its \
                             inputs: name another output",
                            match input {
                                Input::File(p) => p.display().to_string(),
                                Input::Frame { dir, stem } =>
                                    format!("{}.*", dir.join(stem).display()),
                                Input::Folder { dir, .. } =>
                                    format!("a data file in {}", dir.display()),
                            }
                        ),
                    ));
                }
            }
            if let Some((other, other_path, _)) = seen.iter().find(|(_, p, at)| {
                *at == out || identity(p).is_some_and(|i| identity(path) == Some(i))
            }) {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "{flag} and {other} ({}) name the same file; give each output its own",
                        other_path.display()
                    ),
                ));
            }
            seen.push((flag, path, out));
        }
        Ok(())
    }
}
