//! The completion network: each WGSL layer against its candle op on fresh random inputs
//! (outputs poisoned first), the circular transposed convolution against a direct scatter,
//! the whole network WGSL vs candle, and the parameter files.

mod common;

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use common::{POISON, gpu, rng};
use relpose::gpu::{GpuBuffer, Recording};
use relpose::net::candle::{
    CandleNet, conv_transpose2d_circular, conv2d_circular, group_norm_leaky,
};
use relpose::net::complete::Completer;
use relpose::net::wgsl::{GpuTensor, WgslNet, ops};
use relpose::net::{ModelSpec, NetConfig};
use relpose::rng::Rng;
use relpose::synth::Layout;

fn tensor(v: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

fn max_rel(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().map(|v| v.abs()).fold(0f32, f32::max).max(1e-6);
    got.iter()
        .zip(want)
        .map(|(g, w)| {
            if g.is_nan() {
                f32::INFINITY
            } else {
                (g - w).abs() / scale
            }
        })
        .fold(0f32, f32::max)
}

/// Records GPU work with `f`, submits it, and returns what `f` returned.
fn recorded<T>(f: impl FnOnce(&mut Recording) -> T) -> T {
    let mut rec = Recording::default();
    let out = f(&mut rec);
    gpu().submit(rec).unwrap();
    out
}

fn upload(x: &[f32], c: usize, h: usize, w: usize) -> GpuTensor {
    GpuTensor {
        data: GpuBuffer::from_slice(gpu(), x).unwrap(),
        channels: c,
        height: h,
        width: w,
    }
}

/// An output tensor filled with poison.
fn poisoned(c: usize, h: usize, w: usize) -> GpuTensor {
    GpuTensor {
        data: GpuBuffer::filled(gpu(), c * h * w, POISON).unwrap(),
        channels: c,
        height: h,
        width: w,
    }
}

#[test]
fn conv_matches_candle_with_circular_width() {
    let mut rng = rng("net_conv");
    let mut kernels_run = std::collections::BTreeSet::new();
    for (c, o, h, w, k, s, p) in [
        (4, 8, 16, 64, 3, 1, 1),
        (8, 16, 16, 64, 4, 2, 1),
        (6, 12, 5, 40, 3, 1, 1),
        (7, 30, 6, 30, 3, 1, 1),
        (5, 3, 6, 10, 3, 1, 1),
        (3, 7, 8, 24, 1, 1, 0),
        // Ragged in every direction of the 64 x 64 and 64 x 16 tiles, and in the 16-row slices.
        (20, 70, 6, 10, 3, 1, 1),
        (17, 100, 3, 11, 1, 1, 0),
        (35, 65, 4, 12, 3, 2, 1),
        // The direct kernel's ragged last workgroup with a stride, and a thin layer with more
        // taps than it keeps (the 8-channel GEMM tile).
        (2, 8, 7, 18, 3, 2, 1),
        (10, 5, 6, 20, 3, 1, 1),
    ] {
        let x = rng.vec_f32(c * h * w, -1.0, 1.0);
        let wt = rng.vec_f32(o * c * k * k, -0.5, 0.5);
        let want = values(
            &conv2d_circular(
                &tensor(&x, &[1, c, h, w]),
                &tensor(&wt, &[o, c, k, k]),
                s,
                p,
            )
            .unwrap(),
        );
        // The output starts poisoned: every element must be written.
        let input = upload(&x, c, h, w);
        let (ho, wo) = ops::conv_output(&input, k, s, p);
        kernels_run.insert(
            relpose::net::wgsl::conv_kernel(o, c * k * k, ho * wo)
                .0
                .name(),
        );
        let y = GpuTensor {
            data: GpuBuffer::filled(gpu(), o * ho * wo, POISON).unwrap(),
            channels: o,
            height: ho,
            width: wo,
        };
        let wt = GpuBuffer::from_slice(gpu(), &wt).unwrap();
        recorded(|rec| ops::conv_into(gpu(), rec, &input, &wt, (k, s, p), &y)).unwrap();
        let got = y.data.read(gpu()).unwrap();
        assert!(got.iter().all(|v| v.is_finite()), "conv: unwritten output");
        assert!(
            max_rel(&got, &want) < 1e-5,
            "conv {c}->{o} k{k} s{s}: {}",
            max_rel(&got, &want)
        );
    }
    // Every tile shape's kernel was run, and the direct one.
    let all: std::collections::BTreeSet<&str> = relpose::gpu::shaders::kernel_names()
        .filter(|n| n.starts_with("conv_gemm_") || n.starts_with("conv_direct_"))
        .collect();
    assert_eq!(kernels_run, all);
}

/// The circular transposed convolution computed directly: every input pixel scatters its
/// k x k contribution; rows outside the output are dropped, columns wrap.
fn conv_transpose_scatter(
    x: &[f32],
    wt: &[f32],
    (c, o, h, w): (usize, usize, usize, usize),
    (k, s, p): (usize, usize, usize),
) -> Vec<f32> {
    let (ho, wo) = ((h - 1) * s + k - 2 * p, w * s);
    let mut y = vec![0f32; o * ho * wo];
    for i in 0..c {
        for iy in 0..h {
            for ix in 0..w {
                let v = x[(i * h + iy) * w + ix];
                for oc in 0..o {
                    for ky in 0..k {
                        let oy = (iy * s + ky) as i64 - p as i64;
                        if oy < 0 || oy >= ho as i64 {
                            continue;
                        }
                        for kx in 0..k {
                            let ox =
                                ((ix * s + kx) as i64 - p as i64).rem_euclid(wo as i64) as usize;
                            y[(oc * ho + oy as usize) * wo + ox] +=
                                v * wt[((i * o + oc) * k + ky) * k + kx];
                        }
                    }
                }
            }
        }
    }
    y
}

#[test]
fn conv_transpose_matches_candle_and_a_direct_scatter() {
    let mut rng = rng("net_convt");
    for (c, o, h, w) in [(8, 4, 4, 16), (6, 10, 3, 5), (16, 8, 8, 32)] {
        let (k, s, p) = (4, 2, 1);
        let x = rng.vec_f32(c * h * w, -1.0, 1.0);
        let wt = rng.vec_f32(c * o * k * k, -0.5, 0.5);
        let candle = values(
            &conv_transpose2d_circular(
                &tensor(&x, &[1, c, h, w]),
                &tensor(&wt, &[c, o, k, k]),
                s,
                p,
            )
            .unwrap(),
        );
        let direct = conv_transpose_scatter(&x, &wt, (c, o, h, w), (k, s, p));
        assert!(
            max_rel(&candle, &direct) < 1e-5,
            "candle circular convT vs scatter: {}",
            max_rel(&candle, &direct)
        );
        let wt_t = GpuBuffer::from_slice(gpu(), &ops::transpose_kernel(&wt, c, o, k)).unwrap();
        let input = upload(&x, c, h, w);
        let (ho, wo) = ops::conv_transpose_output(&input, k, s, p);
        assert_eq!((ho, wo), (2 * h, 2 * w));
        let cols = GpuBuffer::filled(gpu(), o * k * k * h * w, POISON).unwrap();
        let y = poisoned(o, ho, wo);
        recorded(|rec| ops::conv_transpose_into(gpu(), rec, &input, &wt_t, (k, s, p), &cols, &y))
            .unwrap();
        let got = y.data.read(gpu()).unwrap();
        assert!(got.iter().all(|v| v.is_finite()), "convT: unwritten output");
        assert!(max_rel(&got, &candle) < 1e-5);
        // The allocating form gives the same answer.
        let again =
            recorded(|rec| ops::conv_transpose(gpu(), rec, &input, &wt_t, o, k, s, p)).unwrap();
        assert_eq!(again.data.read(gpu()).unwrap(), got);
    }
}

#[test]
fn group_norm_leaky_and_heads_match_candle() {
    let mut rng = rng("net_norm");
    let (c, h, w, g) = (16, 8, 32, 4);
    let x: Vec<f32> = rng.vec_f32(c * h * w, -2.0, 3.0);
    let gamma = rng.vec_f32(c, 0.5, 1.5);
    let beta = rng.vec_f32(c, -0.5, 0.5);
    let want = values(
        &group_norm_leaky(
            &tensor(&x, &[1, c, h, w]),
            &tensor(&gamma, &[c]),
            &tensor(&beta, &[c]),
            g,
        )
        .unwrap(),
    );
    let out = GpuBuffer::filled(gpu(), c * h * w, POISON).unwrap();
    let (gb, bb) = (
        GpuBuffer::from_slice(gpu(), &gamma).unwrap(),
        GpuBuffer::from_slice(gpu(), &beta).unwrap(),
    );
    recorded(|rec| ops::group_norm_leaky_into(gpu(), rec, &upload(&x, c, h, w), &gb, &bb, g, &out))
        .unwrap();
    assert!(max_rel(&out.read(gpu()).unwrap(), &want) < 1e-5);
    let o = 5;
    let wt = rng.vec_f32(o * c, -0.5, 0.5);
    let bias = rng.vec_f32(o, -0.5, 0.5);
    for tanh in [false, true] {
        let lin = tensor(&x, &[1, c, h, w])
            .conv2d(&tensor(&wt, &[o, c, 1, 1]), 0, 1, 1, 1)
            .unwrap()
            .broadcast_add(&tensor(&bias, &[1, o, 1, 1]))
            .unwrap();
        let want = values(&if tanh { lin.tanh().unwrap() } else { lin });
        let (wt, bias) = (
            GpuBuffer::from_slice(gpu(), &wt).unwrap(),
            GpuBuffer::from_slice(gpu(), &bias).unwrap(),
        );
        let raw = GpuBuffer::filled(gpu(), o * h * w, POISON).unwrap();
        let y = poisoned(o, h, w);
        let input = upload(&x, c, h, w);
        recorded(|rec| ops::head_into(gpu(), rec, &input, (&wt, &bias), tanh, &raw, &y)).unwrap();
        let got = y.data.read(gpu()).unwrap();
        assert!(got.iter().all(|v| v.is_finite()), "head: unwritten output");
        assert!(max_rel(&got, &want) < 1e-5);
    }
}

fn tiny() -> ModelSpec {
    ModelSpec::new(common::tiny_net_config()).unwrap()
}

fn random_inputs(spec: &ModelSpec, rng: &mut Rng) -> HashMap<String, Vec<f32>> {
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    spec.inputs
        .iter()
        .map(|(n, c)| (n.clone(), rng.vec_f32(c * h * w, -1.0, 1.0)))
        .collect()
}

#[test]
fn whole_network_wgsl_matches_candle() {
    let mut rng = rng("net_whole");
    let spec = tiny();
    let net = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
    // Non-trivial norms and biases, so that the test sees them.
    let mut net = net;
    for (name, t) in net.params.iter_mut() {
        if name.ends_with(".gamma") || name.ends_with(".beta") || name.ends_with(".bias") {
            let n = t.elem_count();
            *t = Tensor::from_vec(rng.vec_f32(n, 0.5, 1.5), t.shape(), &Device::Cpu).unwrap();
        }
    }
    let inputs = random_inputs(&spec, &mut rng);
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let candle_inputs: HashMap<String, Tensor> = inputs
        .iter()
        .map(|(n, v)| (n.clone(), tensor(v, &[1, v.len() / (h * w), h, w])))
        .collect();
    let want = values(&net.forward(&candle_inputs).unwrap());
    // The CPU custom ops against candle's stock ops, the reference.
    net.cpu_ops = false;
    let stock = values(&net.forward(&candle_inputs).unwrap());
    net.cpu_ops = true;
    assert!(max_rel(&want, &stock) <= 1e-5, "custom ops vs stock candle");
    let got = WgslNet::from_candle(gpu(), &net)
        .unwrap()
        .forward(&inputs)
        .unwrap();
    assert_eq!(got.len(), spec.config.out_channels() * h * w);
    let err = max_rel(&got, &want);
    assert!(err <= 1e-4, "whole network: relative error {err}");
}

#[test]
fn a_pass_reusing_the_last_one_gives_the_same_bits_and_skips_only_unchanged_branches() {
    let mut rng = rng("net_memo");
    // Descriptor skips and the confidence head read the own encoder from the heads too.
    let spec = ModelSpec::new(NetConfig {
        descriptor_skips: true,
        confidence: true,
        ..common::tiny_net_config()
    })
    .unwrap();
    let mut net = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
    for (name, t) in net.params.iter_mut() {
        if name.ends_with(".gamma") || name.ends_with(".beta") || name.ends_with(".bias") {
            let n = t.elem_count();
            *t = Tensor::from_vec(rng.vec_f32(n, 0.5, 1.5), t.shape(), &Device::Cpu).unwrap();
        }
    }
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let as_tensors = |inputs: &HashMap<String, Vec<f32>>| -> HashMap<String, Tensor> {
        inputs
            .iter()
            .map(|(n, v)| (n.clone(), tensor(v, &[1, v.len() / (h * w), h, w])))
            .collect()
    };
    let bits = |t: &Tensor| -> Vec<u32> { values(t).into_iter().map(f32::to_bits).collect() };
    let mut inputs = random_inputs(&spec, &mut rng);
    for (name, v) in inputs.iter_mut() {
        if name.starts_with("warp.") {
            v.iter_mut().for_each(|x| *x = 0.0);
        }
    }
    let mut memo = relpose::net::candle::LayerMemo::default();
    let pass = |inputs: &HashMap<String, Vec<f32>>, memo: &mut relpose::net::candle::LayerMemo| {
        let t = as_tensors(inputs);
        let got = bits(&net.forward_reusing(&t, memo).unwrap());
        assert_eq!(
            got,
            bits(&net.forward(&t).unwrap()),
            "a reusing pass differs from a fresh one"
        );
        memo.reused()
    };
    // 1. Nothing to reuse yet.
    assert_eq!(pass(&inputs, &mut memo), 0);
    // 2, 3. A new warped stream: the own encoder's three branches are reused.
    for _ in 0..2 {
        for (name, v) in inputs.iter_mut() {
            if name.starts_with("warp.") {
                *v = rng.vec_f32(v.len(), -1.0, 1.0);
            }
        }
        let reused_own = pass(&inputs, &mut memo);
        assert!(
            reused_own >= 3,
            "the own branches were run again ({reused_own} reused)"
        );
    }
    // 4. One own input changes in a single value: that branch runs again (a stale copy would
    // differ from the fresh pass), the other own branches and the warped stream are reused.
    inputs.get_mut("own.rgbm").unwrap()[7] += 1e-3;
    let partly = pass(&inputs, &mut memo);
    assert!(partly > 0, "nothing reused when one branch changed");
    // 5. Everything new: nothing reused.
    let fresh = random_inputs(&spec, &mut rng);
    assert_eq!(pass(&fresh, &mut memo), 0);
    // Back to the earlier inputs: the memo holds the fresh pass, so nothing matches.
    assert_eq!(pass(&inputs, &mut memo), 0);
    // Another network given this one's memo, on the same inputs: nothing is reused.
    let other = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
    let t = as_tensors(&inputs);
    let got = bits(&other.forward_reusing(&t, &mut memo).unwrap());
    assert_eq!(memo.reused(), 0, "another network's layers were reused");
    assert_eq!(got, bits(&other.forward(&t).unwrap()));
}

#[test]
fn completer_runs_either_path_and_auto_picks_candle_on_a_cpu_adapter() {
    let mut rng = rng("net_completer");
    let spec = tiny();
    let net = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
    let auto = Completer::auto(&net, Some(gpu())).unwrap();
    let on_cpu = gpu().info().device_type == wgpu::DeviceType::Cpu;
    assert_eq!(matches!(auto, Completer::Candle(_)), on_cpu);
    assert!(matches!(
        Completer::auto(&net, None).unwrap(),
        Completer::Candle(_)
    ));
    let inputs = random_inputs(&spec, &mut rng);
    let a = Completer::candle(&net).complete_named(&inputs).unwrap();
    // A missing input is an error on either path, not a panic.
    let mut missing = inputs.clone();
    missing.remove("warp.dm");
    assert!(Completer::candle(&net).complete_named(&missing).is_err());
    let b = Completer::Wgsl(Box::new(WgslNet::from_candle(gpu(), &net).unwrap()))
        .complete_named(&inputs)
        .unwrap();
    assert!(max_rel(&b.depth, &a.depth) < 1e-4);
    assert!(max_rel(&b.descriptor, &a.descriptor) < 1e-4);
    let same = a
        .semantic
        .iter()
        .zip(&b.semantic)
        .filter(|(x, y)| x == y)
        .count();
    assert!(same as f64 >= 0.99 * a.semantic.len() as f64);
}

#[test]
fn specs_and_parameter_files() {
    let small = ModelSpec::new(NetConfig::small()).unwrap();
    let paper = ModelSpec::new(NetConfig::paper()).unwrap();
    eprintln!(
        "parameters: small {}, paper {}",
        small.parameter_count(),
        paper.parameter_count()
    );
    assert!(small.parameter_count() * 10 < paper.parameter_count());
    assert!(
        ModelSpec::new(NetConfig {
            face: 48,
            ..NetConfig::small()
        })
        .is_err(),
        "48 does not divide by 32"
    );
    assert!(NetConfig::by_name("huge").is_err());
    let dir = common::scratch("net_files");
    let spec = tiny();
    let net = CandleNet::init(spec.clone(), &Device::Cpu, 4).unwrap();
    let path = dir.join("w.safetensors");
    net.save(&path).unwrap();
    let back = CandleNet::load(spec.clone(), &path, &Device::Cpu).unwrap();
    for (name, t) in &net.params {
        assert_eq!(values(t), values(&back.params[name]), "{name}");
    }
    // Another architecture's file is refused with the tensor named.
    let other = ModelSpec::new(NetConfig {
        ngf: 16,
        ..tiny().config
    })
    .unwrap();
    let err = CandleNet::load(other, &path, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("w.safetensors") && err.contains("tensor"),
        "{err}"
    );
    // f16 weights: half the bytes, outputs within 1% of the f32 network's range.
    let half = dir.join("w16.safetensors");
    net.save_f16(&half).unwrap();
    assert!(
        std::fs::metadata(&half).unwrap().len() * 10 < std::fs::metadata(&path).unwrap().len() * 6
    );
    let net16 = CandleNet::load(spec.clone(), &half, &Device::Cpu).unwrap();
    let mut rng = Rng::new(8);
    let inputs = random_inputs(&spec, &mut rng);
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let t: HashMap<String, Tensor> = inputs
        .iter()
        .map(|(n, v)| (n.clone(), tensor(v, &[1, v.len() / (h * w), h, w])))
        .collect();
    let (a, b) = (
        values(&net.forward(&t).unwrap()),
        values(&net16.forward(&t).unwrap()),
    );
    assert!(max_rel(&b, &a) < 1e-2, "f16 weights: {}", max_rel(&b, &a));
    std::fs::write(dir.join("bad.safetensors"), b"nonsense").unwrap();
    assert!(CandleNet::load(spec.clone(), &dir.join("bad.safetensors"), &Device::Cpu).is_err());
    assert!(CandleNet::load(spec, &dir.join("missing.safetensors"), &Device::Cpu).is_err());
}

#[test]
fn shipped_model_loads_and_beats_the_baseline_on_fresh_rooms() {
    use relpose::eval::completion::{evaluate, evaluation_views};
    use relpose::synth::dataset::{self, Split};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets/model/small64-f16.safetensors");
    let spec = ModelSpec::new(NetConfig::small()).unwrap();
    let net = CandleNet::load(spec, &path, &Device::Cpu).unwrap();
    // Rooms from a seed the model never saw (it trained on seed 2026's train split).
    let root = common::scratch("shipped_model_rooms");
    let seed = 99;
    dataset::generate(
        gpu(),
        &root,
        common::rooms_for(seed, 4, 0),
        64,
        seed,
        Layout::Independent,
        |_, _| {},
    )
    .unwrap();
    let views = evaluation_views(&root, Split::Train, 12).unwrap();
    assert_eq!(views.len(), 12);
    let (model, baseline) = evaluate(
        &Completer::candle(&net),
        &views,
        relpose::synth::observe::Observation::Full,
        |_| {},
    )
    .unwrap();
    // Its figures on these rooms, pinned: a faster kernel or op may reorder sums (the last
    // digits), but it must not change what the shipped weights do (issue 12). Pinned again when
    // the whole-face model was replaced on 2026-12-20 (the one before: 0.44987, 25.12°, 70.39%).
    let figures = (
        model.depth_l1(),
        model.normal_mean_deg(),
        model.semantic_accuracy(),
    );
    eprintln!("shipped model on the seed-99 rooms: {figures:?}");
    assert!((figures.0 - 0.44456).abs() < 2e-4, "depth L1 {figures:?}");
    assert!(
        (figures.1 - 25.0061).abs() < 0.01,
        "normal error {figures:?}"
    );
    assert!(
        (figures.2 - 71.2355).abs() < 0.05,
        "semantic accuracy {figures:?}"
    );
    let gain = 1.0 - model.depth_l1() / baseline.depth_l1();
    assert!(
        gain > 0.2,
        "unobserved depth L1 {:.3} vs nearest-column {:.3}",
        model.depth_l1(),
        baseline.depth_l1()
    );
    assert!(model.normal_mean_deg() < baseline.normal_mean_deg());
    // The sensor model, on the same views seen through a Kinect window and whole: below the
    // baseline on both (val: 49% and 34%), and far better than the shipped model on windows.
    let sensor_path = path.with_file_name("small64-sensor-f16.safetensors");
    let sensor = CandleNet::load(
        ModelSpec::new(NetConfig::small()).unwrap(),
        &sensor_path,
        &Device::Cpu,
    )
    .unwrap();
    use relpose::synth::observe::Observation;
    let run = |net: &CandleNet, o: Observation| {
        let (m, b) = evaluate(&Completer::candle(net), &views, o, |_| {}).unwrap();
        (m.depth_l1(), b.depth_l1())
    };
    let (window, window_base) = run(&sensor, Observation::Kinect);
    let (whole, whole_base) = run(&sensor, Observation::Full);
    let (shipped_window, _) = run(&net, Observation::Kinect);
    assert!(
        window < 0.75 * window_base,
        "{window:.3} vs {window_base:.3}"
    );
    assert!(whole < 0.8 * whole_base, "{whole:.3} vs {whole_base:.3}");
    assert!(
        window < 0.75 * shipped_window,
        "{window:.3} vs {shipped_window:.3}"
    );
}

#[cfg(unix)]
#[test]
fn weight_files_get_the_usual_permissions() {
    use std::os::unix::fs::PermissionsExt;
    let dir = common::scratch("net_file_mode");
    let net = CandleNet::init(tiny(), &Device::Cpu, 1).unwrap();
    let path = dir.join("w.safetensors");
    net.save_f16(&path).unwrap();
    let plain = dir.join("plain");
    std::fs::write(&plain, b"x").unwrap();
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&path), mode(&plain));
}

/// A confidence head adds one output channel (the predicted depth error), runs the same on
/// WGSL as on candle, is found in a weights file by its tensors, and becomes the completion's
/// `depth_error` in metres; weights without it give none.
#[test]
fn confidence_head_on_both_paths_and_in_weight_files() {
    let mut rng = rng("net_confidence");
    let plain = tiny();
    let spec = ModelSpec::new(NetConfig {
        confidence: true,
        ..plain.config
    })
    .unwrap();
    assert_eq!(spec.config.out_channels(), plain.config.out_channels() + 1);
    assert_eq!(spec.parameters().len(), plain.parameters().len() + 2);
    let mut net = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
    // A bias that puts the head's output on both sides of zero.
    let bias = rng.vec_f32(1, -0.1, 0.1);
    net.params.insert(
        "head.c1.bias".into(),
        Tensor::from_vec(bias, 1, &Device::Cpu).unwrap(),
    );
    let inputs = random_inputs(&spec, &mut rng);
    let a = Completer::candle(&net).complete_named(&inputs).unwrap();
    let b = Completer::Wgsl(Box::new(WgslNet::from_candle(gpu(), &net).unwrap()))
        .complete_named(&inputs)
        .unwrap();
    let (ea, eb) = (a.depth_error.unwrap(), b.depth_error.unwrap());
    assert_eq!(ea.len(), a.depth.len());
    assert!(ea.iter().all(|e| e.is_finite() && *e >= 0.0));
    assert!(
        ea.iter().any(|e| *e > 0.0),
        "the head's output is not all clamped"
    );
    assert!(max_rel(&eb, &ea) < 1e-4);
    // The channel is the raw output in depth units, clamped at zero.
    let (h, w) = (spec.config.face as usize, 4 * spec.config.face as usize);
    let t: HashMap<String, Tensor> = inputs
        .iter()
        .map(|(n, v)| (n.clone(), tensor(v, &[1, v.len() / (h * w), h, w])))
        .collect();
    let raw = values(&net.forward(&t).unwrap());
    let k = spec.config.confidence_channel().unwrap();
    for i in [0, h * w / 3, h * w - 1] {
        let want = (raw[k * h * w + i] * 3.0).max(0.0);
        assert!((ea[i] - want).abs() <= 1e-5 * want.max(1.0), "pixel {i}");
    }
    let dir = common::scratch("net_confidence");
    let path = dir.join("c.safetensors");
    net.save(&path).unwrap();
    let back = CandleNet::load(plain.clone(), &path, &Device::Cpu).unwrap();
    assert!(
        back.spec.config.confidence,
        "the head is read from the file"
    );
    let old = dir.join("plain.safetensors");
    CandleNet::init(plain.clone(), &Device::Cpu, 1)
        .unwrap()
        .save(&old)
        .unwrap();
    let old = CandleNet::load(plain.clone(), &old, &Device::Cpu).unwrap();
    assert!(!old.spec.config.confidence);
    let c = Completer::candle(&old)
        .complete_named(&random_inputs(&plain, &mut rng))
        .unwrap();
    assert!(c.depth_error.is_none());
}

/// Descriptor skips change the descriptor head's inputs only, run the same on WGSL as on
/// candle, and are read from a weights file by its shapes (with or without a confidence head).
#[test]
fn descriptor_skips_on_both_paths_and_in_weight_files() {
    let mut rng = rng("net_descriptor_skips");
    let plain = tiny();
    let dir = common::scratch("net_descriptor_skips");
    for confidence in [false, true] {
        let spec = ModelSpec::new(NetConfig {
            descriptor_skips: true,
            confidence,
            ..plain.config
        })
        .unwrap();
        let shapes: HashMap<_, _> = plain.parameters().into_iter().collect();
        for (name, shape) in spec.parameters() {
            let changed = shapes.get(&name) != Some(&shape);
            let expected = name.starts_with("head.f") && name.ends_with(".weight")
                || name.starts_with("head.c1.");
            assert_eq!(changed, expected, "{name}");
        }
        let net = CandleNet::init(spec.clone(), &Device::Cpu, rng.next_u64()).unwrap();
        let inputs = random_inputs(&spec, &mut rng);
        let a = Completer::candle(&net).complete_named(&inputs).unwrap();
        let b = Completer::Wgsl(Box::new(WgslNet::from_candle(gpu(), &net).unwrap()))
            .complete_named(&inputs)
            .unwrap();
        assert!(max_rel(&b.descriptor, &a.descriptor) < 1e-4);
        let path = dir.join(format!("skips-{confidence}.safetensors"));
        net.save(&path).unwrap();
        let back = CandleNet::load(plain.clone(), &path, &Device::Cpu).unwrap();
        assert_eq!(back.spec, spec, "read from the file");
    }
}
