// What the convolution kernels (the conv_gemm_* tiles, conv_direct_8x256.wgsl,
// col2im_transposed.wgsl) share: their parameters, mirrored by src/net/wgsl.rs `ConvParams`, and
// the circular wrap of panorama columns.

struct Params {
    channels: u32, // of the input
    height: u32, // of the input
    width: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
    out_height: u32,
    out_width: u32,
    out_channels: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// i modulo n in [0, n), for negative i too: the panorama's columns wrap around.
fn wrap(i: i32, n: i32) -> i32 {
    return (i % n + n) % n;
}

// The same for i within one width of [0, n) (a tap of a convolution whose padding is under the
// width): a compare instead of two remainders, for the convolutions' inner loops.
fn wrap_near(i: i32, n: i32) -> i32 {
    if i < 0 {
        return i + n;
    }
    if i >= n {
        return i - n;
    }
    return i;
}
