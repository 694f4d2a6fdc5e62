// What the convolution kernels (im2col.wgsl, col2im_transposed.wgsl) share: their parameters,
// mirrored by src/net/wgsl.rs `ConvParams`, and the circular wrap of panorama columns.

struct Params {
    channels: u32, // im2col: the input's; col2im_transposed: the output's
    height: u32, // of the input
    width: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
    out_height: u32,
    out_width: u32,
}

// i modulo n in [0, n), for negative i too: the panorama's columns wrap around.
fn wrap(i: i32, n: i32) -> i32 {
    return (i % n + n) % n;
}
