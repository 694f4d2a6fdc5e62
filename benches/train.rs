//! One training step's forward and backward pass of the `small` network (batch 4 at 64 x 256,
//! random inputs, an L1 loss) with the GEMM-based CPU ops of `net::cpu_ops` beside candle's
//! stock ops, in one run, plus Adam-free samples per second. `cargo bench --bench train`.
//! NOTES.md's figures for comparison: stock candle 0.92 s per step on its 1.06 M-parameter
//! net, PyTorch CPU 0.085 s.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use relpose::net::candle::CandleNet;
use relpose::net::{ModelSpec, NetConfig};

const BATCH: usize = 4;

/// Median of `runs` (after one warm-up) of (forward s, backward s).
fn time_step(
    net: &CandleNet,
    inputs: &HashMap<String, Tensor>,
    target: &Tensor,
    runs: usize,
) -> (f64, f64) {
    let once = || {
        let t = Instant::now();
        let y = net.forward(inputs).unwrap();
        let forward = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let loss = (y - target).unwrap().abs().unwrap().mean_all().unwrap();
        let grads = loss.backward().unwrap();
        assert!(grads.get(&net.params["trunk.4.weight"]).is_some());
        (forward, t.elapsed().as_secs_f64())
    };
    once();
    let mut v: Vec<(f64, f64)> = (0..runs).map(|_| once()).collect();
    v.sort_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)));
    v[runs / 2]
}

fn main() {
    let spec = ModelSpec::new(NetConfig::small()).unwrap();
    let mut net = CandleNet::init(spec.clone(), &Device::Cpu, 1).unwrap();
    // Parameters as variables, as in training.
    for t in net.params.values_mut() {
        *t = Var::from_tensor(t).unwrap().as_tensor().clone();
    }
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
    println!(
        "small net, {} parameters, batch {BATCH} at {h}x{w}, forward + backward (median of 5):",
        spec.parameter_count()
    );
    let mut rows = Vec::new();
    for (name, custom) in [("candle stock ops", false), ("GEMM custom ops", true)] {
        net.cpu_ops = custom;
        let (f, b) = time_step(&net, &inputs, &target, 5);
        println!(
            "  {name:<17} forward {:.3} s  backward {:.3} s  step {:.3} s  {:.1} samples/s",
            f,
            b,
            f + b,
            BATCH as f64 / (f + b)
        );
        rows.push(f + b);
    }
    println!("  stock / custom: {:.2}x", rows[0] / rows[1]);
}
