// Implicit-GEMM convolution in tiles of 64 output channels x 64 output pixels, for the general case.
// The body and its description: include/conv_gemm.wgsl.

const TM: u32 = 64u;
const TN: u32 = 64u;
const BK: u32 = 16u;
const THREADS: u32 = 256u;
const RM: u32 = 4u;

#include conv_gemm
