// Implicit-GEMM convolution in tiles of 32 output channels x 128 output pixels: for layers with
// at most 32 output channels, where a 64-channel tile would leave half its threads idle.
// The body and its description: include/conv_gemm.wgsl.

const TM: u32 = 32u;
const TN: u32 = 128u;
const BK: u32 = 16u;
const THREADS: u32 = 256u;
const RM: u32 = 4u;

#include conv_gemm
