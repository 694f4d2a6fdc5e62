// The epilogue of a 1 x 1 head: y[c][i] = act(x[c][i] + bias[c]), act = tanh when `tanh` is 1,
// identity otherwise. CPU twin: the head in src/net/candle.rs `CandleNet::layer`.

struct Params {
    channels: u32,
    pixels: u32,
    tanh: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> bias: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> params: Params;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 256u;
    if i >= params.channels * params.pixels {
        return;
    }
    var v = x[i] + bias[i / params.pixels];
    if params.tanh == 1u {
        v = tanh(v);
    }
    y[i] = v;
}
