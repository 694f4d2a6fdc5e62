// Implicit-GEMM convolution in tiles of 8 output channels x 256 output pixels, each thread 2
// channels x 4 pixels: for layers with at most 8 output channels (the first full-resolution
// ones), where a 16-channel tile would leave half its threads idle.
// The body and its description: include/conv_gemm.wgsl.

const TM: u32 = 8u;
const TN: u32 = 256u;
const BK: u32 = 9u;
const THREADS: u32 = 256u;
const RM: u32 = 2u;

#include conv_gemm
