//! One training step of the `small` network (batch 4 at 64 x 256, random inputs, an L1 loss,
//! Adam) with the GEMM-based CPU ops of `net::cpu_ops` beside candle's stock ops, and beside
//! PyTorch on exactly the same network, in one run. `cargo bench --bench train`.
//!
//! The PyTorch peer (`benches/peers/torch_net.py`) builds the network from the spec this bench
//! writes as JSON, with the same parameters, and must reproduce candle's output on the same
//! batch before its time counts. It runs with the Python of `RELPOSE_TORCH_PYTHON`, else
//! `torch-env/bin/python` (benches/peers/README.md makes it); without either it is skipped
//! with a message.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use relpose::net::adam::Adam;
use relpose::net::candle::CandleNet;
use relpose::net::{ModelSpec, NetConfig};

const BATCH: usize = 4;
const RUNS: usize = 5;

/// Seconds of each part of one step.
#[derive(Clone, Copy, Debug, Default)]
struct Step {
    forward: f64,
    backward: f64,
    adam: f64,
}

impl Step {
    fn total(&self) -> f64 {
        self.forward + self.backward + self.adam
    }
}

fn median_step(mut v: Vec<Step>) -> Step {
    v.sort_by(|a, b| a.total().total_cmp(&b.total()));
    v[v.len() / 2]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median of `RUNS` steps (after one warm-up) of forward, loss + backward, and Adam.
fn time_step(
    net: &CandleNet,
    adam: &Adam,
    inputs: &HashMap<String, Tensor>,
    target: &Tensor,
) -> Step {
    let once = |t: usize| {
        let start = Instant::now();
        let y = net.forward(inputs).unwrap();
        let forward = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let n = target.elem_count() as f64;
        let loss = if net.cpu_ops {
            relpose::net::cpu_ops::l1_sum(&y, target, None)
                .unwrap()
                .affine(1.0 / n, 0.0)
                .unwrap()
        } else {
            (y - target).unwrap().abs().unwrap().mean_all().unwrap()
        };
        let grads = loss.backward().unwrap();
        assert!(grads.get(&net.params["trunk.4.weight"]).is_some());
        let backward = start.elapsed().as_secs_f64();
        let start = Instant::now();
        adam.step(&grads, t, 2e-4).unwrap();
        Step {
            forward,
            backward,
            adam: start.elapsed().as_secs_f64(),
        }
    };
    once(1);
    median_step((0..RUNS).map(|i| once(i + 2)).collect())
}

/// Median seconds of one sample's forward pass without gradients (inference).
fn time_inference(net: &CandleNet, inputs: &HashMap<String, Tensor>) -> f64 {
    let one: HashMap<String, Tensor> = inputs
        .iter()
        .map(|(k, v)| (k.clone(), v.narrow(0, 0, 1).unwrap()))
        .collect();
    let once = || {
        let start = Instant::now();
        net.forward(&one).unwrap();
        start.elapsed().as_secs_f64()
    };
    once();
    median((0..RUNS).map(|_| once()).collect())
}

/// The Python that has torch, if any.
fn torch_python(root: &Path) -> Option<PathBuf> {
    match std::env::var_os("RELPOSE_TORCH_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            let p = root.join("torch-env/bin/python");
            p.exists().then_some(p)
        }
    }
}

/// The peer's figures (`torch_net.py`'s JSON line).
#[derive(serde::Deserialize)]
struct TorchStep {
    torch: String,
    threads: usize,
    max_abs_diff: f64,
    forward_s: f64,
    backward_s: f64,
    adam_s: f64,
    step_s: f64,
    inference_one_s: f64,
}

/// Writes the spec, parameters and batch where the peer reads them, runs it, and returns its
/// figures, or why it did not run.
fn run_torch(
    net: &CandleNet,
    inputs: &HashMap<String, Tensor>,
    target: &Tensor,
    threads: usize,
) -> Result<TorchStep, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = torch_python(root).ok_or(
        "no torch-env/bin/python and RELPOSE_TORCH_PYTHON unset (benches/peers/README.md)",
    )?;
    let dir = root.join("target/bench-train");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    std::fs::write(
        dir.join("spec.json"),
        serde_json::to_string(&net.spec).unwrap(),
    )
    .map_err(|e| e.to_string())?;
    net.save(&dir.join("params.safetensors"))
        .map_err(|e| e.to_string())?;
    let mut batch = inputs.clone();
    batch.insert("target".into(), target.clone());
    batch.insert(
        "candle_output".into(),
        net.forward(inputs).unwrap().detach(),
    );
    candle_core::safetensors::save(&batch, dir.join("batch.safetensors"))
        .map_err(|e| e.to_string())?;
    let out = std::process::Command::new(&python)
        .arg(root.join("benches/peers/torch_net.py"))
        .arg(&dir)
        .args([
            "--threads",
            &threads.to_string(),
            "--runs",
            &RUNS.to_string(),
        ])
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(3).collect();
        return Err(format!(
            "{} failed: {}",
            python.display(),
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or(""))
        .map_err(|e| format!("torch_net.py printed no result: {e}"))
}

fn main() {
    relpose::net::keep_freed_memory();
    let spec = ModelSpec::new(NetConfig::small()).unwrap();
    let mut net = CandleNet::init(spec.clone(), &Device::Cpu, 1).unwrap();
    let inference_net = CandleNet::init(spec.clone(), &Device::Cpu, 1).unwrap();
    let mut adam = Adam::new(&mut net, 0.5, 0.999).unwrap();
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let inputs: HashMap<String, Tensor> = spec
        .inputs
        .iter()
        .map(|(n, c)| {
            (
                n.clone(),
                Tensor::randn(0f32, 1.0, (BATCH, *c, h, w), &Device::Cpu).unwrap(),
            )
        })
        .collect();
    let target = Tensor::randn(
        0f32,
        1.0,
        (BATCH, spec.config.out_channels(), h, w),
        &Device::Cpu,
    )
    .unwrap();
    let threads = rayon::current_num_threads();
    println!(
        "small net, {} parameters, batch {BATCH} at {h}x{w}: forward, L1 loss + backward, Adam \
         (median of {RUNS}); {threads} threads",
        spec.parameter_count()
    );
    let row = |name: &str, s: Step| {
        println!(
            "  {name:<22} forward {:.3} s  backward {:.3} s  adam {:.3} s  step {:.3} s  {:.1} samples/s",
            s.forward,
            s.backward,
            s.adam,
            s.total(),
            BATCH as f64 / s.total()
        )
    };
    // The peer runs first: while it ran after candle's timings it was 1.5-2x slower than
    // alone (the CPU stayed busy with this process's idle thread pools).
    let torch = run_torch(&net, &inputs, &target, threads);
    let mut steps = Vec::new();
    for (name, custom, composed_adam) in [
        ("candle stock ops", false, true),
        ("GEMM custom ops", true, true),
        ("custom ops, fused Adam", true, false),
    ] {
        net.cpu_ops = custom;
        adam.composed = composed_adam;
        let s = time_step(&net, &adam, &inputs, &target);
        row(name, s);
        steps.push(s);
    }
    let ours = steps[2];
    println!("  stock / custom: {:.2}x", steps[0].total() / ours.total());
    let inference = time_inference(&inference_net, &inputs);
    println!("  candle inference, one sample: {inference:.3} s");
    match torch {
        Err(why) => println!("PyTorch peer skipped: {why}"),
        Ok(t) => {
            println!(
                "  PyTorch {} ({} threads): forward {:.3} s  backward {:.3} s  adam {:.3} s  step {:.3} s; \
                 inference, one sample: {:.3} s; its output against candle's: max |diff| {:.1e}",
                t.torch,
                t.threads,
                t.forward_s,
                t.backward_s,
                t.adam_s,
                t.step_s,
                t.inference_one_s,
                t.max_abs_diff
            );
            if t.max_abs_diff > 1e-3 {
                println!(
                    "  PyTorch's network differs from candle's (max |diff| {:.1e}): no ratio",
                    t.max_abs_diff
                );
                return;
            }
            println!(
                "  candle/PyTorch forward {:.1}x, backward {:.1}x, adam {:.1}x",
                ours.forward / t.forward_s,
                ours.backward / t.backward_s,
                ours.adam / t.adam_s
            );
            println!(
                "candle/PyTorch inference, one sample: {:.1}x",
                inference / t.inference_one_s
            );
            println!("candle/PyTorch per step: {:.1}x", ours.total() / t.step_s);
        }
    }
}
