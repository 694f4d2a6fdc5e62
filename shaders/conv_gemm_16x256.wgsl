// Implicit-GEMM convolution in tiles of 16 output channels x 256 output pixels: for layers with
// at most 16 output channels (the thin full-resolution ones and the heads), where a 64-channel
// tile would leave three quarters of its threads idle.
// The body and its description: include/conv_gemm.wgsl.

const TM: u32 = 16u;
const TN: u32 = 256u;
const BK: u32 = 8u;
const THREADS: u32 = 256u;
const RM: u32 = 4u;

#include conv_gemm
