//! The completion network described once (DESIGN.md §4, "Completion network"): layers, shapes
//! and parameter names. The candle model (`candle.rs`) and the WGSL inference plan
//! (`wgsl.rs`) are both built from this list, so they cannot drift apart.
//!
//! Input tensors (channels-first, the panorama `s x 4s`): `own.rgbm` (rgb + mask), `own.nm`
//! (normal + mask), `own.dm` (depth + mask) and the same three for the other scan warped into
//! this cube map, `warp.*`. The encoder branches share their weights between the two streams.
//! Outputs, concatenated in this order: rgb 3, normal 3, depth 1, semantic logits 15,
//! descriptor `descriptor_dim`, and with a confidence head the predicted depth error 1.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The network sees and predicts depth in units of this many metres (a typical room depth),
/// so that its depth values are of order one like its other channels.
pub(crate) const DEPTH_UNIT_M: f32 = 3.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
/// What a layer computes.
pub enum LayerKind {
    /// k x k convolution, circular padding along the width, zeros along the height, no bias,
    /// then GroupNorm and LeakyReLU(0.1).
    Conv,
    /// Transposed convolution (same padding rules, output exactly `stride` times larger), no
    /// bias, then GroupNorm and LeakyReLU(0.1).
    ConvTranspose,
    /// 1 x 1 convolution with bias, linear (or tanh) output.
    Head,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// One layer of the network.
pub struct Layer {
    /// Name of the tensor this layer produces.
    pub name: String,
    /// Prefix of its parameters (`{weights}.weight`, `.gamma`, `.beta`, `.bias`); layers that
    /// share weights share the prefix.
    pub weights: String,
    /// What it computes.
    pub kind: LayerKind,
    /// Tensors concatenated along channels, in order, as the input.
    pub inputs: Vec<String>,
    /// Channels of its concatenated input.
    pub in_channels: usize,
    /// Channels it produces.
    pub out_channels: usize,
    /// Kernel side k.
    pub kernel: usize,
    /// Stride (transposed convolutions: the upsampling factor).
    pub stride: usize,
    /// Padding on each side.
    pub padding: usize,
    /// tanh on the output (heads only).
    pub tanh: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
/// The network's size and outputs: everything [`ModelSpec::new`] builds the layers from.
pub struct NetConfig {
    /// Face size s; the panorama is s x 4s.
    pub face: u32,
    /// Base width: 64 in the reference (`paper`), 16 for `small`.
    pub ngf: usize,
    /// Learned descriptor channels.
    pub descriptor_dim: usize,
    /// Semantic classes (logits).
    pub classes: usize,
    /// GroupNorm groups.
    pub groups: usize,
    /// tanh on the descriptor.
    pub descriptor_tanh: bool,
    /// A confidence head: one more output channel, the completion's own depth error (in depth
    /// units) predicted per pixel (DESIGN.md §4). Weights without it read as `false`.
    #[serde(default)]
    pub confidence: bool,
    /// The descriptor head takes skips from the own colour encoder (as the colour head does)
    /// instead of upsampling the decoder's s/4 features alone. Weights without them read as
    /// `false`.
    #[serde(default)]
    pub descriptor_skips: bool,
}

impl NetConfig {
    /// Faces of 64 px, a quarter of the reference's channels: trainable on a CPU.
    pub fn small() -> Self {
        NetConfig {
            face: 64,
            ngf: 16,
            descriptor_dim: 32,
            classes: 15,
            groups: 8,
            descriptor_tanh: true,
            confidence: false,
            descriptor_skips: false,
        }
    }

    /// The smallest network that runs, 32 px faces and base width 8: for tests and fuzzing,
    /// never trained for use.
    pub fn tiny() -> Self {
        NetConfig {
            face: 32,
            ngf: 8,
            descriptor_dim: 8,
            classes: 15,
            groups: 4,
            descriptor_tanh: true,
            confidence: false,
            descriptor_skips: false,
        }
    }

    /// 160 px faces and the reference's channels, for a real GPU.
    pub fn paper() -> Self {
        NetConfig {
            face: 160,
            ngf: 64,
            descriptor_dim: 32,
            classes: 15,
            groups: 8,
            descriptor_tanh: true,
            confidence: false,
            descriptor_skips: false,
        }
    }

    /// `small`'s layers on 128 px faces: the same parameters, so `small` weights load into
    /// it (for fine-tuning at the larger face, and for comparing face sizes).
    pub fn small128() -> Self {
        NetConfig {
            face: 128,
            ..Self::small()
        }
    }

    /// `small`, `small128` or `paper`.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "small" => Ok(Self::small()),
            "small128" => Ok(Self::small128()),
            "paper" => Ok(Self::paper()),
            _ => Err(Error::BadInput(format!(
                "network config `{name}`: expected small, small128 or paper"
            ))),
        }
    }

    /// Output channels: rgb 3, normal 3, depth 1, semantic logits, descriptor, and the
    /// predicted depth error when there is a confidence head.
    pub fn out_channels(&self) -> usize {
        self.descriptor_channel() + self.descriptor_dim + self.confidence as usize
    }

    /// The first descriptor channel among the outputs.
    pub fn descriptor_channel(&self) -> usize {
        7 + self.classes
    }

    /// Where the predicted depth error sits among the output channels, if there is one.
    pub fn confidence_channel(&self) -> Option<usize> {
        self.confidence
            .then_some(self.descriptor_channel() + self.descriptor_dim)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// The whole network as a list of layers, built from a [`NetConfig`].
pub struct ModelSpec {
    /// What it was built from.
    pub config: NetConfig,
    /// Layers in execution order.
    pub layers: Vec<Layer>,
    /// The network input tensors with their channel counts.
    pub inputs: Vec<(String, usize)>,
    /// The head tensors concatenated into the output, in order.
    pub outputs: Vec<String>,
}

struct Builder {
    layers: Vec<Layer>,
    channels: std::collections::HashMap<String, usize>,
}

impl Builder {
    #[allow(clippy::too_many_arguments)]
    fn add(
        &mut self,
        name: &str,
        weights: &str,
        kind: LayerKind,
        inputs: &[&str],
        out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        tanh: bool,
    ) {
        let in_channels = inputs.iter().map(|i| self.channels[*i]).sum();
        self.channels.insert(name.to_string(), out);
        self.layers.push(Layer {
            name: name.into(),
            weights: weights.into(),
            kind,
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            in_channels,
            out_channels: out,
            kernel: k,
            stride,
            padding,
            tanh,
        });
    }
}

impl ModelSpec {
    /// The layers of the network `config` describes; a configuration that cannot be built is an error.
    pub fn new(config: NetConfig) -> Result<ModelSpec> {
        let g = config.ngf;
        if g < 4 || g % 2 != 0 {
            return Err(Error::BadInput(format!(
                "ngf {g} must be even and at least 4"
            )));
        }
        // Five stride-2 stages: the face must divide by 32.
        if config.face % 32 != 0 {
            return Err(Error::BadInput(format!(
                "face size {} must be a multiple of 32 for the network",
                config.face
            )));
        }
        let inputs = [
            ("own.rgbm", 4),
            ("own.nm", 4),
            ("own.dm", 2),
            ("warp.rgbm", 4),
            ("warp.nm", 4),
            ("warp.dm", 2),
        ];
        let mut b = Builder {
            layers: Vec::new(),
            channels: inputs.iter().map(|(n, c)| (n.to_string(), *c)).collect(),
        };
        use LayerKind::*;
        for stream in ["own", "warp"] {
            for (branch, input) in [("rgb", "rgbm"), ("n", "nm"), ("d", "dm")] {
                let t = |i: usize| format!("{stream}.{branch}{i}");
                let w = |i: usize| format!("enc.{branch}{i}");
                b.add(
                    &t(1),
                    &w(1),
                    Conv,
                    &[&format!("{stream}.{input}")],
                    g / 2,
                    3,
                    1,
                    1,
                    false,
                );
                b.add(&t(2), &w(2), Conv, &[&t(1)], g, 4, 2, 1, false);
                b.add(&t(3), &w(3), Conv, &[&t(2)], 2 * g, 4, 2, 1, false);
            }
        }
        let enc3 = [
            "own.rgb3",
            "warp.rgb3",
            "own.n3",
            "warp.n3",
            "own.d3",
            "warp.d3",
        ];
        b.add("x4", "trunk.4", Conv, &enc3, 4 * g, 4, 2, 1, false);
        b.add("x5", "trunk.5", Conv, &["x4"], 8 * g, 4, 2, 1, false);
        b.add("x6", "trunk.6", Conv, &["x5"], 8 * g, 4, 2, 1, false);
        b.add("x7", "trunk.7", Conv, &["x6"], 8 * g, 3, 1, 1, false);
        b.add(
            "dx6",
            "dec.6",
            ConvTranspose,
            &["x7", "x6"],
            8 * g,
            4,
            2,
            1,
            false,
        );
        b.add(
            "dx5",
            "dec.5",
            ConvTranspose,
            &["dx6", "x5"],
            4 * g,
            4,
            2,
            1,
            false,
        );
        b.add(
            "dx4",
            "dec.4",
            ConvTranspose,
            &["dx5", "x4"],
            2 * g,
            4,
            2,
            1,
            false,
        );
        // Geometry and colour heads take skips from the own-scan encoder.
        for (head, out) in [("rgb", 3), ("n", 3), ("d", 1)] {
            let (e1, e2, e3) = (
                format!("own.{head}1"),
                format!("own.{head}2"),
                format!("own.{head}3"),
            );
            b.add(
                &format!("h.{head}3"),
                &format!("head.{head}3"),
                ConvTranspose,
                &["dx4", &e3],
                g,
                4,
                2,
                1,
                false,
            );
            b.add(
                &format!("h.{head}2"),
                &format!("head.{head}2"),
                ConvTranspose,
                &[&format!("h.{head}3"), &e2],
                g / 2,
                4,
                2,
                1,
                false,
            );
            b.add(
                &format!("out.{head}"),
                &format!("head.{head}1"),
                Head,
                &[&format!("h.{head}2"), &e1],
                out,
                1,
                1,
                0,
                false,
            );
        }
        for (head, out, tanh, skips) in [
            ("s", config.classes, false, false),
            (
                "f",
                config.descriptor_dim,
                config.descriptor_tanh,
                config.descriptor_skips,
            ),
        ] {
            // With skips, each stage also reads the own colour encoder at its resolution.
            let with = |x: String, skip: &str| match skips {
                true => vec![x, skip.to_string()],
                false => vec![x],
            };
            let ins = with("dx4".into(), "own.rgb3");
            b.add(
                &format!("h.{head}3"),
                &format!("head.{head}3"),
                ConvTranspose,
                &ins.iter().map(String::as_str).collect::<Vec<_>>(),
                g,
                4,
                2,
                1,
                false,
            );
            let ins = with(format!("h.{head}3"), "own.rgb2");
            b.add(
                &format!("h.{head}2"),
                &format!("head.{head}2"),
                ConvTranspose,
                &ins.iter().map(String::as_str).collect::<Vec<_>>(),
                g,
                4,
                2,
                1,
                false,
            );
            let ins = with(format!("h.{head}2"), "own.rgb1");
            b.add(
                &format!("out.{head}"),
                &format!("head.{head}1"),
                Head,
                &ins.iter().map(String::as_str).collect::<Vec<_>>(),
                out,
                1,
                1,
                0,
                tanh,
            );
        }
        // The confidence head reads what the depth head reads: its error follows its features.
        if config.confidence {
            b.add(
                "out.c",
                "head.c1",
                Head,
                &["h.d2", "own.d1"],
                1,
                1,
                1,
                0,
                false,
            );
        }
        for l in &b.layers {
            if l.kind != Head && l.out_channels % config.groups != 0 {
                return Err(Error::BadInput(format!(
                    "layer {}: {} channels do not split into {} groups",
                    l.name, l.out_channels, config.groups
                )));
            }
        }
        Ok(ModelSpec {
            config,
            layers: b.layers,
            inputs: inputs.iter().map(|(n, c)| (n.to_string(), *c)).collect(),
            outputs: ["out.rgb", "out.n", "out.d", "out.s", "out.f"]
                .into_iter()
                .chain(config.confidence.then_some("out.c"))
                .map(String::from)
                .collect(),
        })
    }

    /// Parameter names and shapes, one entry per distinct weight prefix.
    pub fn parameters(&self) -> Vec<(String, Vec<usize>)> {
        let mut seen = std::collections::HashSet::new();
        let mut out = Vec::new();
        for l in &self.layers {
            if !seen.insert(l.weights.clone()) {
                continue;
            }
            let (i, o, k) = (l.in_channels, l.out_channels, l.kernel);
            match l.kind {
                LayerKind::Conv => out.push((format!("{}.weight", l.weights), vec![o, i, k, k])),
                // candle's transposed-convolution kernels are (in, out, k, k).
                LayerKind::ConvTranspose => {
                    out.push((format!("{}.weight", l.weights), vec![i, o, k, k]))
                }
                LayerKind::Head => {
                    out.push((format!("{}.weight", l.weights), vec![o, i, 1, 1]));
                    out.push((format!("{}.bias", l.weights), vec![o]));
                }
            }
            if l.kind != LayerKind::Head {
                out.push((format!("{}.gamma", l.weights), vec![o]));
                out.push((format!("{}.beta", l.weights), vec![o]));
            }
        }
        out
    }

    /// Which network inputs each layer reads, directly or through earlier layers: one bit per
    /// input (in [`ModelSpec::inputs`]' order), one mask per layer (in execution order).
    pub fn input_dependencies(&self) -> Vec<u64> {
        // The spec has six inputs; a mask holds 64.
        assert!(
            self.inputs.len() <= 64,
            "more network inputs than a mask holds"
        );
        let mut of: std::collections::HashMap<&str, u64> = self
            .inputs
            .iter()
            .enumerate()
            .map(|(i, (name, _))| (name.as_str(), 1u64 << i))
            .collect();
        self.layers
            .iter()
            .map(|l| {
                let deps = l
                    .inputs
                    .iter()
                    .fold(0, |m, i| m | of.get(i.as_str()).copied().unwrap_or(0));
                of.insert(&l.name, deps);
                deps
            })
            .collect()
    }

    /// Per layer (in execution order): whether it ends an input branch, that is, it reads
    /// some of the inputs but not all (`deps`: [`ModelSpec::input_dependencies`]) and a layer
    /// that reads other inputs takes its output. A pass that keeps these can skip a whole
    /// branch later.
    pub fn branch_ends(&self, deps: &[u64]) -> Vec<bool> {
        let all = (0..self.inputs.len()).fold(0u64, |m, i| m | 1 << i);
        let deps_of: std::collections::HashMap<&str, u64> = self
            .layers
            .iter()
            .zip(deps)
            .map(|(l, d)| (l.name.as_str(), *d))
            .collect();
        let mut ends = std::collections::HashSet::new();
        for (l, d) in self.layers.iter().zip(deps) {
            for i in &l.inputs {
                if deps_of
                    .get(i.as_str())
                    .is_some_and(|di| di != d && *di != all)
                {
                    ends.insert(i.as_str());
                }
            }
        }
        self.layers
            .iter()
            .map(|l| ends.contains(l.name.as_str()))
            .collect()
    }

    /// Scalars over all parameters.
    pub fn parameter_count(&self) -> usize {
        self.parameters()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}
