//! The CPU training ops (GEMM convolutions, fused GroupNorm + LeakyReLU) against candle's own
//! composite ops: values and gradients on fresh random inputs; their gradients against central
//! finite differences (DESIGN.md §7), which do not trust any autodiff; and no gradient for an
//! input that does not need one.

mod common;

use candle_core::{Device, Tensor, Var};
use common::{assert_close, rng};
use relpose::net::candle::{
    GROUP_NORM_EPS, LEAKY_SLOPE, conv_transpose2d_circular, conv2d_circular, group_norm_leaky,
};
use relpose::net::cpu_ops;
use relpose::rng::Rng;

fn var(rng: &mut Rng, shape: &[usize]) -> Var {
    let n = shape.iter().product();
    Var::from_tensor(&Tensor::from_vec(rng.vec_f32(n, -1.0, 1.0), shape, &Device::Cpu).unwrap())
        .unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// Compares `fast` and `reference` on the same parameters: outputs, then the gradients of a
/// random linear function of the output with respect to every parameter.
fn check(
    what: &str,
    rng: &mut Rng,
    params: &[Var],
    fast: impl Fn(&[Tensor]) -> Tensor,
    reference: impl Fn(&[Tensor]) -> Tensor,
) {
    let ts: Vec<Tensor> = params.iter().map(|v| v.as_tensor().clone()).collect();
    let (yf, yr) = (fast(&ts), reference(&ts));
    assert_eq!(yf.dims(), yr.dims(), "{what}: shapes");
    assert_close(
        &format!("{what} forward"),
        &values(&yf),
        &values(&yr),
        1e-4,
        1e-4,
    );
    let n = yr.elem_count();
    let r = Tensor::from_vec(rng.vec_f32(n, -1.0, 1.0), yr.shape(), &Device::Cpu).unwrap();
    let gf = (yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
    let gr = (yr * &r).unwrap().sum_all().unwrap().backward().unwrap();
    for (i, p) in ts.iter().enumerate() {
        let (a, b) = (gf.get(p).unwrap(), gr.get(p).unwrap());
        let scale = values(b).iter().fold(0f32, |m, v| m.max(v.abs()));
        assert_close(
            &format!("{what} gradient {i}"),
            &values(a),
            &values(b),
            1e-4 * scale.max(1.0),
            1e-3,
        );
    }
}

#[test]
fn gemm_convolutions_match_candle_values_and_gradients() {
    let mut rng = rng("cpu_ops_conv");
    for (b, c, o, h, w, k, s, p) in [
        (2, 4, 8, 16, 64, 3, 1, 1),
        (3, 8, 16, 16, 64, 4, 2, 1),
        (1, 5, 3, 6, 10, 3, 1, 1),
        (2, 3, 7, 8, 24, 1, 1, 0),
        // A stride the network does not use (the general strided gather and scatter).
        (2, 3, 5, 9, 30, 3, 3, 1),
        // Long enough (4096 output pixels) for the dot-product weight gradient.
        (2, 3, 4, 33, 130, 3, 1, 1),
    ] {
        let (x, wt) = (var(&mut rng, &[b, c, h, w]), var(&mut rng, &[o, c, k, k]));
        check(
            &format!("conv {c}->{o} {h}x{w} k{k} s{s}"),
            &mut rng,
            &[x, wt],
            |t| cpu_ops::conv2d(&t[0], &t[1], s, p).unwrap(),
            |t| conv2d_circular(&t[0], &t[1], s, p).unwrap(),
        );
    }
    for (b, c, o, h, w) in [
        (2, 16, 8, 4, 16),
        (3, 6, 10, 5, 7),
        (1, 8, 8, 1, 4),
        (2, 4, 2, 33, 127),
    ] {
        let (x, wt) = (var(&mut rng, &[b, c, h, w]), var(&mut rng, &[c, o, 4, 4]));
        check(
            &format!("conv-transpose {c}->{o} {h}x{w}"),
            &mut rng,
            &[x, wt],
            |t| cpu_ops::conv_transpose2d(&t[0], &t[1], 2, 1).unwrap(),
            |t| conv_transpose2d_circular(&t[0], &t[1], 2, 1).unwrap(),
        );
    }
}

#[test]
fn fused_group_norm_leaky_matches_candle_values_and_gradients() {
    let mut rng = rng("cpu_ops_group_norm");
    for (b, c, h, w, groups) in [(2, 16, 8, 32, 8), (3, 8, 5, 7, 4), (1, 6, 3, 3, 1)] {
        let x = var(&mut rng, &[b, c, h, w]);
        let (gamma, beta) = (var(&mut rng, &[c]), var(&mut rng, &[c]));
        check(
            &format!("group norm {c}/{groups} {h}x{w}"),
            &mut rng,
            &[x, gamma, beta],
            |t| {
                cpu_ops::group_norm_leaky(&t[0], &t[1], &t[2], groups, GROUP_NORM_EPS, LEAKY_SLOPE)
                    .unwrap()
            },
            |t| group_norm_leaky(&t[0], &t[1], &t[2], groups).unwrap(),
        );
    }
}

/// The fused L1 sum against candle's sub, abs, mask and sum: the same value (to rounding, the
/// sums run in another order) and the very same gradient, with and without a mask, ties
/// (x = target) included; the target gets no gradient.
#[test]
fn fused_l1_matches_candle_value_and_gradient_exactly() {
    let mut rng = rng("cpu_ops_l1");
    for (b, c, h, w, masked) in [(2, 3, 8, 32, true), (1, 5, 4, 6, false), (3, 1, 5, 7, true)] {
        let x = var(&mut rng, &[b, c, h, w]);
        // Every third element a tie (target = x), where the gradient's sign is candle's +1.
        let t: Vec<f32> = values(x.as_tensor())
            .into_iter()
            .enumerate()
            .map(|(i, x)| {
                if i % 3 == 1 {
                    x
                } else {
                    rng.f64() as f32 * 2.0 - 1.0
                }
            })
            .collect();
        let target =
            Var::from_tensor(&Tensor::from_vec(t, (b, c, h, w), &Device::Cpu).unwrap()).unwrap();
        let mask: Vec<f32> = (0..b * h * w)
            .map(|_| (rng.below(3) > 0) as u8 as f32)
            .collect();
        let mask = Tensor::from_vec(mask, (b, 1, h, w), &Device::Cpu).unwrap();
        let scale = rng.f64() * 3.0 + 0.1;
        let fused = cpu_ops::l1_sum(x.as_tensor(), target.as_tensor(), masked.then_some(&mask))
            .unwrap()
            .affine(scale, 0.0)
            .unwrap();
        let diff = (x.as_tensor() - target.as_tensor()).unwrap().abs().unwrap();
        let diff = if masked {
            diff.broadcast_mul(&mask).unwrap()
        } else {
            diff
        };
        let reference = diff.sum_all().unwrap().affine(scale, 0.0).unwrap();
        let (f, r): (f32, f32) = (fused.to_scalar().unwrap(), reference.to_scalar().unwrap());
        assert!(
            (f - r).abs() <= 1e-5 * r.abs().max(1.0),
            "l1 {f} against {r}"
        );
        let (gf, gr) = (fused.backward().unwrap(), reference.backward().unwrap());
        let bits = |t: &Tensor| -> Vec<u32> { values(t).iter().map(|v| v.to_bits()).collect() };
        assert_eq!(
            bits(gf.get(x.as_tensor()).unwrap()),
            bits(gr.get(x.as_tensor()).unwrap())
        );
        assert!(gf.get(target.as_tensor()).is_none(), "the target is data");
    }
    let x = var(&mut rng, &[1, 2, 3, 4]);
    let other = var(&mut rng, &[1, 2, 3, 5]);
    assert!(cpu_ops::l1_sum(x.as_tensor(), other.as_tensor(), None).is_err());
    let bad_mask = Tensor::zeros((1, 2, 3, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(cpu_ops::l1_sum(x.as_tensor(), x.as_tensor(), Some(&bad_mask)).is_err());
}

/// The op's backward pass against central differences of `sum(op(params) * r)` (in f64, from
/// the op's f32 outputs) at `probes` random elements of each parameter. With `kinked`, the op
/// ends in a LeakyReLU (positive slope, so an output's sign is its pre-activation's): a probe
/// whose step flips any output's sign crossed the kink, where differences mean nothing, and is
/// drawn again.
fn finite_differences(
    what: &str,
    rng: &mut Rng,
    params: &[Var],
    op: impl Fn(&[Tensor]) -> Tensor,
    (eps, kinked): (f32, bool),
    probes: usize,
) {
    let ts: Vec<Tensor> = params.iter().map(|v| v.as_tensor().clone()).collect();
    let y = op(&ts);
    let r = rng.vec_f32(y.elem_count(), -1.0, 1.0);
    let rt = Tensor::from_vec(r.clone(), y.shape(), &Device::Cpu).unwrap();
    let grads = (y.clone() * &rt)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let signs = |out: &[f32]| out.iter().map(|v| *v > 0.0).collect::<Vec<_>>();
    let base_signs = signs(&values(&y));
    for (i, p) in ts.iter().enumerate() {
        let analytic = values(grads.get(p).unwrap());
        let base = values(p);
        let scale = analytic.iter().fold(1f32, |m, v| m.max(v.abs()));
        let (mut used, mut crossed) = (0, 0);
        while used < probes {
            assert!(
                crossed <= 20 * probes,
                "{what}: parameter {i}: every probe crossed a kink"
            );
            let k = rng.below(base.len());
            let moved = |delta: f32| {
                let mut v = base.clone();
                v[k] += delta;
                let mut inputs = ts.clone();
                inputs[i] = Tensor::from_vec(v, p.shape(), &Device::Cpu).unwrap();
                let out = values(&op(&inputs));
                let objective: f64 = out.iter().zip(&r).map(|(a, b)| *a as f64 * *b as f64).sum();
                (objective, signs(&out) == base_signs)
            };
            let ((up, up_same), (down, down_same)) = (moved(eps), moved(-eps));
            if kinked && !(up_same && down_same) {
                crossed += 1;
                continue;
            }
            used += 1;
            let numeric = ((up - down) / (2.0 * eps as f64)) as f32;
            let err = (numeric - analytic[k]).abs();
            assert!(
                err <= 5e-3 * scale + 1e-2 * analytic[k].abs(),
                "{what}: parameter {i} element {k}: backward {}, finite difference {numeric}",
                analytic[k]
            );
        }
    }
}

#[test]
fn custom_op_gradients_match_finite_differences() {
    let mut rng = rng("cpu_ops_finite_differences");
    // Convolutions are linear in each input, so differences are exact up to rounding.
    let (x, wt) = (var(&mut rng, &[2, 3, 6, 12]), var(&mut rng, &[4, 3, 3, 3]));
    finite_differences(
        "conv k3 s1",
        &mut rng,
        &[x, wt],
        |t| cpu_ops::conv2d(&t[0], &t[1], 1, 1).unwrap(),
        (1e-2, false),
        24,
    );
    let (x, wt) = (var(&mut rng, &[1, 4, 8, 16]), var(&mut rng, &[5, 4, 4, 4]));
    finite_differences(
        "conv k4 s2",
        &mut rng,
        &[x, wt],
        |t| cpu_ops::conv2d(&t[0], &t[1], 2, 1).unwrap(),
        (1e-2, false),
        24,
    );
    let (x, wt) = (var(&mut rng, &[2, 6, 3, 8]), var(&mut rng, &[6, 4, 4, 4]));
    finite_differences(
        "conv-transpose",
        &mut rng,
        &[x, wt],
        |t| cpu_ops::conv_transpose2d(&t[0], &t[1], 2, 1).unwrap(),
        (1e-2, false),
        24,
    );
    // GroupNorm + LeakyReLU is smooth away from LeakyReLU's kink.
    let x = var(&mut rng, &[2, 8, 4, 6]);
    let (gamma, beta) = (var(&mut rng, &[8]), var(&mut rng, &[8]));
    finite_differences(
        "group norm + leaky",
        &mut rng,
        &[x, gamma, beta],
        |t| cpu_ops::group_norm_leaky(&t[0], &t[1], &t[2], 4, GROUP_NORM_EPS, LEAKY_SLOPE).unwrap(),
        (1e-3, true),
        24,
    );
}

#[test]
fn inputs_that_need_no_gradient_get_none() {
    let mut rng = rng("cpu_ops_no_input_gradient");
    let x = Tensor::from_vec(
        rng.vec_f32(2 * 4 * 8 * 16, -1.0, 1.0),
        (2, 4, 8, 16),
        &Device::Cpu,
    )
    .unwrap();
    let w = var(&mut rng, &[8, 4, 4, 4]);
    let wt = var(&mut rng, &[8, 4, 4, 4]);
    let y = cpu_ops::conv2d(&x, w.as_tensor(), 2, 1).unwrap();
    let z = cpu_ops::conv_transpose2d(&y, wt.as_tensor(), 2, 1).unwrap();
    assert_eq!(z.dims(), x.dims());
    let g = z.sum_all().unwrap().backward().unwrap();
    assert!(g.get(&x).is_none(), "the constant input got a gradient");
    assert!(g.get(w.as_tensor()).is_some());
    assert!(g.get(wt.as_tensor()).is_some());
}

#[test]
fn inference_head_is_the_product_bias_and_tanh_to_the_bit() {
    let mut rng = rng("cpu_ops_head_inference");
    for (b, c_in, c_out, h, w, tanh) in [
        (1, 16, 32, 8, 32, true),
        (2, 5, 3, 3, 7, false),
        (1, 1, 1, 1, 1, true),
        (1, 9, 15, 4, 40, false),
    ] {
        let t = |rng: &mut Rng, shape: &[usize], scale: f32| {
            let n = shape.iter().product();
            Tensor::from_vec(rng.vec_f32(n, -scale, scale), shape, &Device::Cpu).unwrap()
        };
        let x = t(&mut rng, &[b, c_in, h, w], 2.0);
        let wt = t(&mut rng, &[c_out, c_in, 1, 1], 1.0);
        let bias = t(&mut rng, &[c_out], 1.0);
        let got = values(&cpu_ops::head_inference(&x, &wt, &bias, tanh).unwrap());
        let y = cpu_ops::conv2d(&x, &wt, 1, 0)
            .unwrap()
            .broadcast_add(&bias.reshape((1, c_out, 1, 1)).unwrap())
            .unwrap();
        let y = if tanh { cpu_ops::tanh(&y).unwrap() } else { y };
        let want = values(&y);
        assert_eq!(got.len(), b * c_out * h * w);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&got),
            bits(&want),
            "{b}x{c_in}->{c_out} {h}x{w} tanh {tanh}"
        );
    }
    // A weight that is not 1 x 1, or biases of the wrong count: errors.
    let x = Tensor::zeros((1, 4, 3, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    let w3 = Tensor::zeros((2, 4, 3, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    let w1 = Tensor::zeros((2, 4, 1, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
    let b2 = Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap();
    let b3 = Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(cpu_ops::head_inference(&x, &w3, &b2, false).is_err());
    assert!(cpu_ops::head_inference(&x, &w1, &b3, true).is_err());
}
