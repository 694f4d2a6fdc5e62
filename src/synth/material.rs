//! CPU twin of `shaders/include/material.wgsl`: the same patterns with the same arithmetic.

use glam::Vec3;

use super::room::{Material, Pattern};

pub(crate) fn hash2(x: i32, y: i32, seed: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    (h >> 8) as f32 / 16_777_216.0
}

pub(crate) fn value_noise(u: f32, v: f32, seed: u32) -> f32 {
    let (fu, fv) = (u.floor(), v.floor());
    let (iu, iv) = (fu as i32, fv as i32);
    let (tu, tv) = (u - fu, v - fv);
    let su = tu * tu * (3.0 - 2.0 * tu);
    let sv = tv * tv * (3.0 - 2.0 * tv);
    let a = hash2(iu, iv, seed);
    let b = hash2(iu.wrapping_add(1), iv, seed);
    let c = hash2(iu, iv.wrapping_add(1), seed);
    let d = hash2(iu.wrapping_add(1), iv.wrapping_add(1), seed);
    let top = a + (b - a) * su;
    let bottom = c + (d - c) * su;
    top + (bottom - top) * sv
}

pub(crate) fn fbm(u: f32, v: f32, seed: u32) -> f32 {
    let n = 0.5 * value_noise(u, v, seed)
        + 0.25 * value_noise(2.0 * u, 2.0 * v, seed.wrapping_add(1))
        + 0.125 * value_noise(4.0 * u, 4.0 * v, seed.wrapping_add(2));
    n / 0.875
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Colour of material `m` at world point `p` on a surface with axis-aligned normal `n`.
pub(crate) fn material_color(m: &Material, p: Vec3, n: Vec3, seed: u32) -> Vec3 {
    let (mut a, mut b) = (p.x, p.y);
    if n.x.abs() > 0.5 {
        a = p.z;
    } else if n.y.abs() > 0.5 {
        b = p.z;
    }
    let (c, s) = (m.angle.cos(), m.angle.sin());
    let u = (c * a - s * b) * m.scale;
    let v = (s * a + c * b) * m.scale;
    let (ca, cb) = (Vec3::from(m.color_a), Vec3::from(m.color_b));
    let color = match m.pattern {
        Pattern::Noise => ca.lerp(cb, fbm(u, v, seed)),
        Pattern::Stripes => {
            (if u - u.floor() < 0.5 { ca } else { cb })
                * (0.95 + 0.05 * value_noise(3.0 * u, 3.0 * v, seed))
        }
        Pattern::Wood => {
            let g = u + 1.5 * fbm(0.5 * u, 4.0 * v, seed);
            ca.lerp(cb, smoothstep(0.3, 0.7, g - g.floor()))
        }
        Pattern::Tiles => {
            let grout = u - u.floor() < 0.05 || v - v.floor() < 0.05;
            if grout {
                cb * 0.6
            } else {
                ca * (0.85 + 0.3 * hash2(u.floor() as i32, v.floor() as i32, seed))
            }
        }
        Pattern::Checker => {
            let parity = ((u.floor() as i32).wrapping_add(v.floor() as i32)) & 1;
            if parity == 1 { cb } else { ca }
        }
        Pattern::Plain => ca * (0.92 + 0.08 * fbm(3.0 * u, 3.0 * v, seed)),
    };
    let light = Vec3::new(0.4, 0.85, 0.3).normalize();
    (color * (0.6 + 0.4 * n.dot(light).abs())).clamp(Vec3::ZERO, Vec3::ONE)
}
