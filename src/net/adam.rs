//! Adam over the network's parameters, written here (not candle-nn's) so that its moments are
//! named, checkpointed and resumed with the weights.
//!
//! On the CPU one pass over each parameter's values does the whole update; elsewhere (and as
//! that pass's reference) it is composed of candle ops. Both perform the same f32 operations in
//! the same order, so they give the same bits (a test checks this).

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};

use super::candle::{CandleNet, net_err};
use crate::error::Result;

/// One parameter with its first and second moments.
pub struct AdamVar {
    /// The parameter's name ([`ModelSpec::parameters`](super::ModelSpec::parameters)).
    pub name: String,
    /// The parameter.
    pub param: Var,
    /// First-moment estimate.
    pub m: Var,
    /// Second-moment estimate.
    pub v: Var,
}

/// Adam's state: every parameter of a network with its moments, in name order.
pub struct Adam {
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// The parameters and their moments.
    pub vars: Vec<AdamVar>,
    /// Compose the update of candle ops even on the CPU (the reference of the fused pass).
    pub composed: bool,
}

/// The denominator's guard, added to the square root of the second moment.
const EPS: f64 = 1e-8;

impl Adam {
    /// Moments at zero for every parameter of `net`, whose parameters become the variables
    /// (so that a backward pass reports their gradients).
    pub fn new(net: &mut CandleNet, beta1: f64, beta2: f64) -> Result<Adam> {
        let mut names: Vec<String> = net.params.keys().cloned().collect();
        names.sort();
        let mut vars = Vec::new();
        for name in names {
            let param = Var::from_tensor(&net.params[&name]).map_err(net_err)?;
            let zeros = param.as_tensor().zeros_like().map_err(net_err)?;
            let (m, v) = (
                Var::from_tensor(&zeros).map_err(net_err)?,
                Var::from_tensor(&zeros).map_err(net_err)?,
            );
            net.params.insert(name.clone(), param.as_tensor().clone());
            vars.push(AdamVar { name, param, m, v });
        }
        Ok(Adam {
            beta1,
            beta2,
            vars,
            composed: false,
        })
    }

    /// Update `t` (counted from 1) at learning rate `lr`; parameters without a gradient in
    /// `grads` are left alone.
    pub fn step(&self, grads: &GradStore, t: usize, lr: f64) -> Result<()> {
        let (b1, b2) = (self.beta1, self.beta2);
        let t = t as i32;
        let (c1, c2) = (1.0 / (1.0 - b1.powi(t)), 1.0 / (1.0 - b2.powi(t)));
        for var in &self.vars {
            let Some(g) = grads.get(var.param.as_tensor()) else {
                continue;
            };
            let (p, m, v) = if self.composed || !matches!(g.device(), Device::Cpu) {
                composed(var, g, [b1, b2, c1, c2, lr])?
            } else {
                fused(var, g, [b1, b2, c1, c2, lr])?
            };
            var.param.set(&p).map_err(net_err)?;
            var.m.set(&m).map_err(net_err)?;
            var.v.set(&v).map_err(net_err)?;
        }
        Ok(())
    }
}

/// The update as candle ops: new (parameter, m, v).
fn composed(
    var: &AdamVar,
    g: &Tensor,
    [b1, b2, c1, c2, lr]: [f64; 5],
) -> Result<(Tensor, Tensor, Tensor)> {
    let e = net_err;
    let m_new = (var.m.as_tensor().affine(b1, 0.0).map_err(e)?
        + g.affine(1.0 - b1, 0.0).map_err(e)?)
    .map_err(e)?;
    let v_new = (var.v.as_tensor().affine(b2, 0.0).map_err(e)?
        + g.sqr().map_err(e)?.affine(1.0 - b2, 0.0).map_err(e)?)
    .map_err(e)?;
    let m_hat = m_new.affine(c1, 0.0).map_err(e)?;
    let v_hat = v_new.affine(c2, 0.0).map_err(e)?;
    let update = m_hat
        .div(&v_hat.sqrt().map_err(e)?.affine(1.0, EPS).map_err(e)?)
        .map_err(e)?
        .affine(lr, 0.0)
        .map_err(e)?;
    let p_new = (var.param.as_tensor() - update).map_err(e)?;
    Ok((p_new, m_new, v_new))
}

/// The same update in one pass over the values: each line is one of [`composed`]'s ops, in
/// f32 (candle's `affine(mul, add)` is `v * mul as f32 + add as f32`).
fn fused(
    var: &AdamVar,
    g: &Tensor,
    [b1, b2, c1, c2, lr]: [f64; 5],
) -> Result<(Tensor, Tensor, Tensor)> {
    let flat = |t: &Tensor| -> Result<Vec<f32>> {
        t.flatten_all().and_then(|t| t.to_vec1()).map_err(net_err)
    };
    let (mut p, mut m, mut v, g_values) = (
        flat(var.param.as_tensor())?,
        flat(var.m.as_tensor())?,
        flat(var.v.as_tensor())?,
        flat(g)?,
    );
    let f = |x: f64| x as f32;
    let (b1, one_b1, b2, one_b2, c1, c2, lr, eps) = (
        f(b1),
        f(1.0 - b1),
        f(b2),
        f(1.0 - b2),
        f(c1),
        f(c2),
        f(lr),
        f(EPS),
    );
    for (((p, m), v), &g) in p
        .iter_mut()
        .zip(m.iter_mut())
        .zip(v.iter_mut())
        .zip(&g_values)
    {
        *m = (*m * b1 + 0.0) + (g * one_b1 + 0.0);
        *v = (*v * b2 + 0.0) + ((g * g) * one_b2 + 0.0);
        let m_hat = *m * c1 + 0.0;
        let v_hat = *v * c2 + 0.0;
        let update = (m_hat / (v_hat.sqrt() * 1.0 + eps)) * lr + 0.0;
        *p -= update;
    }
    let shape = var.param.as_tensor().dims().to_vec();
    let device = var.param.as_tensor().device().clone();
    let tensor =
        |values: Vec<f32>| Tensor::from_vec(values, shape.as_slice(), &device).map_err(net_err);
    Ok((tensor(p)?, tensor(m)?, tensor(v)?))
}
