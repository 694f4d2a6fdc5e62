//! Shared test helpers: the GPU (lavapipe in CI), fresh random generators, poison values.
#![allow(dead_code)]

use std::sync::OnceLock;

use relpose::Gpu;
use relpose::rng::Rng;

/// Output buffers start filled with this, so an element a kernel never writes cannot pass.
pub const POISON: f32 = f32::NAN;

/// One device per test binary. A missing adapter fails the test: CI installs lavapipe
/// (mesa-vulkan-drivers), so a skip would hide a broken setup.
pub fn gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        Gpu::new().unwrap_or_else(|e| {
            panic!("{e}\n(GPU tests need an adapter; `apt-get install mesa-vulkan-drivers`)")
        })
    })
}

/// The test's generator ([`Rng::for_test`]: seeded from its name unless
/// `RELPOSE_TEST_SEED=fresh` or a seed is given), its seed printed so that a failure can be
/// replayed with `RELPOSE_TEST_SEED=<seed>`.
pub fn rng(test: &str) -> Rng {
    let (rng, seed) = Rng::for_test(test);
    eprintln!("{test}: RELPOSE_TEST_SEED={seed}");
    rng
}

/// Largest |a - b| / (atol + rtol |b|) over the slices, and where; NaN counts as infinitely far.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let ok = (g - w).abs() <= atol + rtol * w.abs();
        assert!(
            ok,
            "{what}: element {i}: got {g}, want {w} (atol {atol}, rtol {rtol})"
        );
    }
}

/// A scratch folder under the system temp dir, emptied first ([`scratch`]): removed when the
/// test that made it passes, kept (for a look at what it wrote) when it fails.
pub struct Scratch(std::path::PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::PathBuf;
    fn deref(&self) -> &std::path::PathBuf {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Scratch {
    /// The folder, kept after the test: for one that several tests share from a static.
    pub fn keep(self) -> std::path::PathBuf {
        let dir = self.0.clone();
        std::mem::forget(self);
        dir
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A scratch folder under the system temp dir, emptied first, gone when its test passes (a
/// run of the suite left about 90 of them, a few hundred MB, before they went).
pub fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("relpose-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

/// A JSON Lines file (results, pair lists) as one value per line.
pub fn json_lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Runs the relpose binary with `args`.
pub fn relpose(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_relpose"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the relpose binary with `args` and fails the test, with its stderr, unless it succeeds.
pub fn relpose_ok(args: &[&str]) -> std::process::Output {
    let out = relpose(args);
    assert!(
        out.status.success(),
        "relpose {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A one-room dataset under `root/data` (`synth --rooms 1`) and pairs drawn from it on the
/// room's own split (`synth pairs`), through the command line; returns both paths.
pub fn synth_pairs(
    root: &std::path::Path,
    size: u32,
    seed: u64,
    per_bucket: usize,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let data = root.join("data");
    let d = data.to_str().unwrap();
    let (size, seed, per_bucket) = (size.to_string(), seed.to_string(), per_bucket.to_string());
    relpose_ok(&[
        "synth", "--rooms", "1", "--size", &size, "--seed", &seed, "--out", d,
    ]);
    let manifest = relpose::synth::dataset::read_manifest(&data.join("room_00000")).unwrap();
    let split = format!("{:?}", manifest.split).to_lowercase();
    let pairs = root.join("pairs.json");
    relpose_ok(&[
        "synth",
        "pairs",
        d,
        "--per-bucket",
        &per_bucket,
        "--split",
        &split,
        "--out",
        pairs.to_str().unwrap(),
    ]);
    (data, pairs)
}

/// The smallest network the tests train and run: 32 px faces, base width 8.
pub fn tiny_net_config() -> relpose::net::NetConfig {
    relpose::net::NetConfig::tiny()
}

/// How many rooms a dataset made from `seed` needs so that its first rooms include at least
/// `train` rooms of the train split and `val` of the val split.
pub fn rooms_for(seed: u64, train: usize, val: usize) -> usize {
    use relpose::synth::dataset::{Split, room_seed, split_of};
    let (mut t, mut v) = (0, 0);
    for n in 0.. {
        if t >= train && v >= val {
            return n;
        }
        match split_of(room_seed(seed, n)) {
            Split::Train => t += 1,
            Split::Val => v += 1,
            Split::Test => {}
        }
    }
    unreachable!()
}
