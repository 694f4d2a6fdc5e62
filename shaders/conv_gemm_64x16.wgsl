// Implicit-GEMM convolution in tiles of 64 output channels x 16 output pixels: for outputs of at
// most 32 pixels (the bottleneck), where a 64-pixel tile would sit mostly idle.
// The body and its description: include/conv_gemm.wgsl.

const TM: u32 = 64u;
const TN: u32 = 16u;
const BK: u32 = 16u;
const THREADS: u32 = 64u;
const RM: u32 = 4u;

#include conv_gemm
