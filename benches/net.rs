//! The completion network's forward pass (`small`, one sample): WGSL on this machine's adapter
//! beside candle on the CPU, in one run; then each convolution layer's GFLOP/s on the GPU as a
//! fraction of the tiled-matmul roofline measured here too (each layer four times in one
//! submission, as a forward pass submits them). `cargo bench --bench net`.

mod common;

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use relpose::gpu::{GpuBuffer, Recording};
use relpose::net::candle::CandleNet;
use relpose::net::wgsl::{GpuTensor, WgslNet, ops};
use relpose::net::{LayerKind, ModelSpec, NetConfig};
use relpose::rng::Rng;

fn main() {
    relpose::net::keep_freed_memory();
    let gpu = common::gpu_or_exit("net bench");
    let roof = common::print_roofline(&gpu);
    let spec = ModelSpec::new(NetConfig::small()).unwrap();
    let net = CandleNet::init(spec.clone(), &Device::Cpu, 1).unwrap();
    let wgsl = WgslNet::from_candle(&gpu, &net).unwrap();
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let mut rng = Rng::new(2);
    let inputs: HashMap<String, Vec<f32>> = spec
        .inputs
        .iter()
        .map(|(n, c)| (n.clone(), rng.vec_f32(c * h * w, -1.0, 1.0)))
        .collect();
    let tensors: HashMap<String, Tensor> = inputs
        .iter()
        .map(|(n, v)| {
            (
                n.clone(),
                Tensor::from_vec(v.clone(), (1, v.len() / (h * w), h, w), &Device::Cpu).unwrap(),
            )
        })
        .collect();
    let time = |f: &mut dyn FnMut()| {
        f();
        let mut v: Vec<f64> = (0..3)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v[1]
    };
    let gpu_s = time(&mut || {
        wgsl.forward(&inputs).unwrap();
    });
    let cpu_s = time(&mut || {
        net.forward(&tensors).unwrap();
    });
    println!(
        "small net ({} parameters), one sample at {h}x{w}: WGSL {gpu_s:.3} s, candle CPU {cpu_s:.3} s, candle/WGSL {:.2}",
        spec.parameter_count(),
        cpu_s / gpu_s
    );
    println!(
        "{:<14} {:>16} {:>9} {:>9} {:>10}",
        "layer", "shape", "GFLOP", "s", "%roofline"
    );
    let mut shapes: HashMap<String, (usize, usize, usize)> = spec
        .inputs
        .iter()
        .map(|(n, c)| (n.clone(), (*c, h, w)))
        .collect();
    for l in &spec.layers {
        let (_, ih, iw) = shapes[&l.inputs[0]];
        let (oh, ow) = match l.kind {
            LayerKind::Conv => (
                (ih + 2 * l.padding - l.kernel) / l.stride + 1,
                (iw + 2 * l.padding - l.kernel) / l.stride + 1,
            ),
            LayerKind::ConvTranspose => (ih * l.stride, iw * l.stride),
            LayerKind::Head => (ih, iw),
        };
        shapes.insert(l.name.clone(), (l.out_channels, oh, ow));
        if l.name.starts_with("warp.") || l.kind == LayerKind::Head {
            continue; // the same shapes as the own stream; heads are tiny
        }
        let x = GpuTensor {
            data: GpuBuffer::from_slice(&gpu, &rng.vec_f32(l.in_channels * ih * iw, -1.0, 1.0))
                .unwrap(),
            channels: l.in_channels,
            height: ih,
            width: iw,
        };
        let weight = GpuBuffer::from_slice(
            &gpu,
            &rng.vec_f32(
                l.in_channels * l.out_channels * l.kernel * l.kernel,
                -0.1,
                0.1,
            ),
        )
        .unwrap();
        // Multiply-adds: per output pixel for a convolution, per input pixel for a transposed one.
        let (op, pixels) = match l.kind {
            LayerKind::Conv => (ops::conv as ops::ConvOp, oh * ow),
            _ => (ops::conv_transpose as ops::ConvOp, ih * iw),
        };
        let flops = 2.0 * (l.out_channels * l.in_channels * l.kernel * l.kernel * pixels) as f64;
        // A forward pass submits all its layers at once, so each layer is timed as REPEAT
        // copies in one submission: the submit-and-wait, paid once per pass, is spread out.
        const REPEAT: usize = 4;
        let s = time(&mut || {
            let mut rec = Recording::default();
            for _ in 0..REPEAT {
                op(
                    &gpu,
                    &mut rec,
                    &x,
                    &weight,
                    l.out_channels,
                    l.kernel,
                    l.stride,
                    l.padding,
                )
                .unwrap();
            }
            gpu.submit(rec).unwrap();
        }) / REPEAT as f64;
        let shape = format!("{}x{}x{}->{}", l.in_channels, ih, iw, l.out_channels);
        println!(
            "{:<14} {:>16} {:>9.3} {:>9.4} {:>9.1}%",
            l.name,
            shape,
            flops / 1e9,
            s,
            100.0 * flops / s / 1e9 / roof.gpu_gflops
        );
    }
}
