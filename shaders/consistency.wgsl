// Pairwise consistency w(c, c') of candidate correspondences (DESIGN.md §4.3):
// w = exp(-1/2 sum_i (D_i / g_i)^2) with D1^2 = |f(q1) - f(q2)|^2 + |f(q1') - f(q2')|^2,
// D2 = |p1 - p1'| - |p2 - p2'|, D3 = angle(n1, n1') - angle(n2, n2'),
// D4 = angle(n1, p1->p1') - angle(n2, p2->p2'), D5 = angle(n1', p1->p1') - angle(n2', p2->p2').
// Two gates as in the reference: candidates sharing a source keypoint or a target pixel
// exclude each other (w = 0), and so do pairs whose points are closer than `min_sep` (their
// directions and lengths say nothing). The diagonal is the unary term exp(-|f1 - f2|^2 / g1^2).
// CPU twin: src/pose/consistency.rs `consistency_cpu`.

struct Candidate {
    p1: vec3<f32>,
    source: u32,
    n1: vec3<f32>,
    target_pixel: u32,
    p2: vec3<f32>,
    feat: f32, // |f(q1) - f(q2)|^2
    n2: vec3<f32>,
    _pad: f32,
}

struct Params {
    n: u32,
    _pad: u32,
    _pad1: u32,
    _pad2: u32,
    g_feat: f32,
    g_dist: f32,
    g_normal: f32,
    g_direction: f32,
    min_sep: f32,
    _pad3: f32,
    _pad4: f32,
    _pad5: f32,
}

@group(0) @binding(0) var<storage, read> cands: array<Candidate>;
@group(0) @binding(1) var<storage, read_write> w: array<f32>; // n x n
@group(0) @binding(2) var<uniform> params: Params;

fn angle(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return acos(clamp(dot(a, b), -1.0, 1.0));
}

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let row = gid.y;
    let col = gid.x;
    if row >= params.n || col >= params.n {
        return;
    }
    // Both halves take the pair in index order, so that W is symmetric to the bit (acos(-x)
    // is not exactly pi - acos(x) in f32).
    let i = min(row, col);
    let j = max(row, col);
    let a = cands[i];
    let b = cands[j];
    var value = 0.0;
    if i == j {
        value = exp(-a.feat / (params.g_feat * params.g_feat));
    } else if a.source != b.source && a.target_pixel != b.target_pixel {
        let e1 = b.p1 - a.p1;
        let e2 = b.p2 - a.p2;
        let l1 = length(e1);
        let l2 = length(e2);
        if min(l1, l2) >= params.min_sep {
            let u1 = e1 / l1;
            let u2 = e2 / l2;
            let d1 = (a.feat + b.feat) / (params.g_feat * params.g_feat);
            let d2 = (l1 - l2) / params.g_dist;
            let d3 = (angle(a.n1, b.n1) - angle(a.n2, b.n2)) / params.g_normal;
            let d4 = (angle(a.n1, u1) - angle(a.n2, u2)) / params.g_direction;
            let d5 = (angle(b.n1, u1) - angle(b.n2, u2)) / params.g_direction;
            value = exp(-0.5 * (d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5));
        }
    }
    w[row * params.n + col] = value;
}
