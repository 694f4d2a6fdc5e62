//! The CPU training ops (GEMM convolutions, fused GroupNorm + LeakyReLU) against candle's own
//! composite ops: values and gradients on fresh random inputs, and no gradient for an input
//! that does not need one.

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
    for (b, c, o, h, w) in [(2, 16, 8, 4, 16), (3, 6, 10, 5, 7), (1, 8, 8, 1, 4)] {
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
