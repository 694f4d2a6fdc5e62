//! Every kernel in `shaders/` beside its plain-Rust (or candle) twin, the test that runs both,
//! and the host structs it shares with the shader, so that each is found from the kernel's
//! name. `tests/shaders.rs` checks the table against the files: every shader listed once, each
//! twin and test present, each test poisoning its outputs, and each host struct laid out
//! exactly as naga lays out the WGSL struct it mirrors. It sits above every module that owns a
//! kernel (and `gpu/` imports none of them).

use crate::gpu::layout::HostLayout;

/// One kernel and what checks it.
#[derive(Clone, Debug)]
pub struct Kernel {
    /// `shaders/NAME.wgsl`.
    pub name: &'static str,
    /// The twin: source file and function.
    pub twin: (&'static str, &'static str),
    /// The test that compares kernel and twin: test file and function.
    pub test: (&'static str, &'static str),
    /// The host structs the kernel reads (uniforms and storage elements).
    pub layouts: Vec<HostLayout>,
    /// What in the test makes an output the kernel never writes fail: `POISON` (outputs
    /// filled with it first), or for a render pass, whose targets are cleared, the check that
    /// rejects the clear value.
    pub unwritten_check: &'static str,
}

/// The table, in the order of the shader files.
pub fn kernels() -> Vec<Kernel> {
    use crate::{gpu, net, pose, scan, synth, warp};
    let k = |name, twin, test, layouts| Kernel {
        name,
        twin,
        test,
        layouts,
        unwritten_check: "POISON",
    };
    let candle = "src/net/candle.rs";
    // The implicit-GEMM convolution's tile shapes: one body, one twin, one test.
    let gemm = |name| {
        k(
            name,
            (candle, "conv2d_circular"),
            ("tests/net.rs", "conv_matches_candle_with_circular_width"),
            vec![net::wgsl::conv_layout()],
        )
    };
    vec![
        k(
            "bias_act",
            (candle, "forward"),
            ("tests/net.rs", "group_norm_leaky_and_heads_match_candle"),
            vec![net::wgsl::bias_layout()],
        ),
        k(
            "blur",
            ("src/pose/keypoints/mod.rs", "blur_cpu"),
            ("tests/pose.rs", "blur_matches_twin"),
            vec![pose::keypoints::blur_layout()],
        ),
        k(
            "col2im_transposed",
            (candle, "conv_transpose2d_circular"),
            (
                "tests/net.rs",
                "conv_transpose_matches_candle_and_a_direct_scatter",
            ),
            vec![net::wgsl::conv_layout()],
        ),
        k(
            "consistency",
            ("src/pose/consistency.rs", "consistency_cpu"),
            ("tests/pose.rs", "consistency_matrix_matches_twin"),
            pose::consistency::layouts(),
        ),
        gemm("conv_direct_8x256"),
        gemm("conv_gemm_16x256"),
        gemm("conv_gemm_32x128"),
        gemm("conv_gemm_64x16"),
        gemm("conv_gemm_64x64"),
        gemm("conv_gemm_8x256"),
        k(
            "dog_extrema",
            ("src/pose/keypoints/mod.rs", "dog_extrema_cpu"),
            ("tests/pose.rs", "dog_extrema_match_twin_and_find_blobs"),
            vec![pose::keypoints::dog_layout()],
        ),
        k(
            "groupnorm_leaky",
            (candle, "group_norm_leaky"),
            ("tests/net.rs", "group_norm_leaky_and_heads_match_candle"),
            vec![net::wgsl::norm_layout()],
        ),
        k(
            "match_descriptors",
            ("src/pose/matching/mod.rs", "nearest_cpu"),
            (
                "tests/pose.rs",
                "descriptor_matching_matches_twin_with_exclusions",
            ),
            vec![pose::matching::layout()],
        ),
        k(
            "matmul",
            ("src/gpu/matmul.rs", "matmul_cpu"),
            (
                "tests/gpu_kernels.rs",
                "matmul_matches_twin_on_ragged_sizes",
            ),
            vec![gpu::matmul::layout()],
        ),
        k(
            "normalize",
            ("src/pose/spectral/cpu.rs", "normalize_cpu"),
            ("tests/pose.rs", "matvec_and_normalize_match_twins"),
            vec![pose::spectral::normalize_layout()],
        ),
        k(
            "normals",
            ("src/scan/normals.rs", "normals_cpu"),
            (
                "tests/gpu_kernels.rs",
                "normals_match_twin_on_random_panoramas",
            ),
            vec![scan::normals::layout()],
        ),
        k(
            "reduce",
            ("src/gpu/reduce.rs", "reduce_cpu"),
            ("tests/gpu_kernels.rs", "reduce_matches_twin_and_exact_sum"),
            vec![gpu::reduce::layout()],
        ),
        Kernel {
            // The targets are cleared to depth 0, which no pixel of a closed room may keep.
            unwritten_check: "closed rooms have no gaps",
            ..k(
                "render_room",
                ("src/synth/render/cpu.rs", "render_cpu"),
                (
                    "tests/synth.rs",
                    "gpu_render_matches_ray_cast_twin_on_random_rooms",
                ),
                synth::render::layouts(),
            )
        },
        k(
            "resample_face",
            ("src/scan/resample.rs", "resample_cpu"),
            (
                "tests/gpu_kernels.rs",
                "resample_matches_twin_on_random_frames",
            ),
            vec![scan::resample::layout()],
        ),
        k(
            "spectral_matvec",
            ("src/pose/spectral/cpu.rs", "matvec_cpu"),
            ("tests/pose.rs", "matvec_and_normalize_match_twins"),
            vec![pose::spectral::matvec_layout()],
        ),
        k(
            "warp_resolve",
            ("src/warp.rs", "warp_cpu"),
            ("tests/warp.rs", "warp_matches_twin_on_random_points"),
            vec![warp::layout()],
        ),
        k(
            "warp_splat",
            ("src/warp.rs", "warp_cpu"),
            ("tests/warp.rs", "warp_matches_twin_on_random_points"),
            vec![warp::layout()],
        ),
    ]
}
