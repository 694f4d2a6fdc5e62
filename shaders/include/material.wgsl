// Procedural surface materials, mirroring src/synth/material.rs (the CPU twin computes the
// same values with the same f32 and wrapping-u32 arithmetic).

struct Material {
    pattern: u32, // 0 plain, 1 noise, 2 stripes, 3 wood, 4 tiles, 5 checker
    scale: f32,
    angle: f32,
    _pad: f32,
    color_a: vec4<f32>,
    color_b: vec4<f32>,
}

fn hash2(x: i32, y: i32, seed: u32) -> f32 {
    var h = (u32(x) * 0x8da6b343u) ^ (u32(y) * 0xd8163841u) ^ (seed * 0xcb1ab31fu);
    h = h ^ (h >> 15u);
    h = h * 0x2c1b3c6du;
    h = h ^ (h >> 12u);
    h = h * 0x297a2d39u;
    h = h ^ (h >> 15u);
    return f32(h >> 8u) / 16777216.0;
}

fn value_noise(u: f32, v: f32, seed: u32) -> f32 {
    let fu = floor(u);
    let fv = floor(v);
    let iu = i32(fu);
    let iv = i32(fv);
    let tu = u - fu;
    let tv = v - fv;
    let su = tu * tu * (3.0 - 2.0 * tu);
    let sv = tv * tv * (3.0 - 2.0 * tv);
    let a = hash2(iu, iv, seed);
    let b = hash2(iu + 1, iv, seed);
    let c = hash2(iu, iv + 1, seed);
    let d = hash2(iu + 1, iv + 1, seed);
    let top = a + (b - a) * su;
    let bottom = c + (d - c) * su;
    return top + (bottom - top) * sv;
}

fn fbm(u: f32, v: f32, seed: u32) -> f32 {
    let n = 0.5 * value_noise(u, v, seed) + 0.25 * value_noise(2.0 * u, 2.0 * v, seed + 1u)
        + 0.125 * value_noise(4.0 * u, 4.0 * v, seed + 2u);
    return n / 0.875;
}

// Colour of material `m` at world point `p` on a surface with axis-aligned normal `n`.
fn material_color(m: Material, p: vec3<f32>, n: vec3<f32>, seed: u32) -> vec3<f32> {
    var a = p.x;
    var b = p.y;
    if abs(n.x) > 0.5 {
        a = p.z;
    } else if abs(n.y) > 0.5 {
        b = p.z;
    }
    let c = cos(m.angle);
    let s = sin(m.angle);
    let u = (c * a - s * b) * m.scale;
    let v = (s * a + c * b) * m.scale;
    let ca = m.color_a.rgb;
    let cb = m.color_b.rgb;
    var color = ca;
    switch m.pattern {
        case 1u: {
            color = mix(ca, cb, fbm(u, v, seed));
        }
        case 2u: {
            color = select(cb, ca, u - floor(u) < 0.5) * (0.95 + 0.05 * value_noise(3.0 * u, 3.0 * v, seed));
        }
        case 3u: {
            let g = u + 1.5 * fbm(0.5 * u, 4.0 * v, seed);
            color = mix(ca, cb, smoothstep(0.3, 0.7, g - floor(g)));
        }
        case 4u: {
            let grout = u - floor(u) < 0.05 || v - floor(v) < 0.05;
            color = select(ca * (0.85 + 0.3 * hash2(i32(floor(u)), i32(floor(v)), seed)), cb * 0.6, grout);
        }
        case 5u: {
            let parity = (i32(floor(u)) + i32(floor(v))) & 1;
            color = select(ca, cb, parity == 1);
        }
        default: {
            color = ca * (0.92 + 0.08 * fbm(3.0 * u, 3.0 * v, seed));
        }
    }
    // Fixed soft light from above so that walls of one colour still differ by orientation.
    let light = normalize(vec3<f32>(0.4, 0.85, 0.3));
    return clamp(color * (0.6 + 0.4 * abs(dot(n, light))), vec3<f32>(0.0), vec3<f32>(1.0));
}
