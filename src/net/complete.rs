//! Running the network on a scan (DESIGN.md §4): its input planes, the CPU (candle) and GPU
//! (WGSL) paths, and its output split into a completion. How good completions are is measured
//! in `eval::completion`.

use std::collections::HashMap;
use std::sync::Arc;

use candle_core::{Device, Tensor};

use super::candle::{CandleNet, LayerMemo, net_err};
use super::spec::{DEPTH_UNIT_M, NetConfig};
use super::wgsl::WgslNet;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::scan::Scan;
use crate::warp::Warped;

/// The network's answer for one cube map.
#[derive(Clone, Debug)]
pub struct Completion {
    /// Face size s.
    pub size: u32,
    /// RGB in [0, 1] per pixel.
    pub color: Vec<[f32; 3]>,
    /// Unit normal per pixel, camera frame.
    pub normal: Vec<[f32; 3]>,
    /// Depth per pixel, metres.
    pub depth: Vec<f32>,
    /// Class index per pixel (the arg-max of the logits).
    pub semantic: Vec<u8>,
    /// `pixels x dim`.
    pub descriptor: Vec<f32>,
    /// Channels per pixel of `descriptor`.
    pub descriptor_dim: usize,
    /// The network's own estimate of its depth error per pixel (metres, >= 0), from the
    /// confidence head; `None` for weights without one.
    pub depth_error: Option<Vec<f32>>,
}

/// Splits the output channels (out_channels x pixels) into a completion.
pub(crate) fn split_output(out: &[f32], c: &NetConfig) -> Completion {
    let (size, classes, descriptor_dim) = (c.face, c.classes, c.descriptor_dim);
    let n = (4 * size * size) as usize;
    let ch = |c: usize, i: usize| out[c * n + i];
    Completion {
        size,
        color: (0..n)
            .map(|i| [ch(0, i), ch(1, i), ch(2, i)].map(|v| v.clamp(0.0, 1.0)))
            .collect(),
        normal: (0..n)
            .map(|i| {
                let v = glam::Vec3::new(ch(3, i), ch(4, i), ch(5, i));
                v.normalize_or_zero().to_array()
            })
            .collect(),
        depth: (0..n).map(|i| (ch(6, i) * DEPTH_UNIT_M).max(0.0)).collect(),
        semantic: (0..n)
            .map(|i| {
                (0..classes)
                    .max_by(|&a, &b| ch(7 + a, i).total_cmp(&ch(7 + b, i)))
                    .unwrap_or(0) as u8
            })
            .collect(),
        descriptor: pixels_first(&out[c.descriptor_channel() * n..][..descriptor_dim * n], n),
        descriptor_dim,
        depth_error: c
            .confidence_channel()
            .map(|k| (0..n).map(|i| (ch(k, i) * DEPTH_UNIT_M).max(0.0)).collect()),
    }
}

/// One partial cube map as the network reads it: colour, camera-frame normals and depth in
/// metres, `s x 4s`; the mask is where depth is known (depth > 0).
#[derive(Clone, Copy, Debug)]
pub struct Planes<'a> {
    /// RGB in [0, 1] per pixel.
    pub color: &'a [[f32; 3]],
    /// Unit normal per pixel, camera frame.
    pub normal: &'a [[f32; 3]],
    /// Depth per pixel, metres (0 = unknown).
    pub depth: &'a [f32],
}

impl<'a> Planes<'a> {
    /// A scan's observed pixels (its mask is where its depth is known).
    pub fn of_scan(scan: &'a Scan) -> Planes<'a> {
        Planes {
            color: &scan.color,
            normal: &scan.normal,
            depth: &scan.depth,
        }
    }

    /// Another scan warped into this cube map.
    pub(crate) fn of_warped(w: &'a Warped) -> Planes<'a> {
        Planes {
            color: &w.color,
            normal: &w.normal,
            depth: &w.depth,
        }
    }
}

/// What the network completes: this scan's own observed cube map and, in the recurrent steps
/// (and the training's pair samples), the other scan warped into it; `None` = completed alone.
#[derive(Clone, Copy, Debug)]
pub struct NetInput<'a> {
    /// This scan's own observed cube map.
    pub own: Planes<'a>,
    /// The other scan warped into it, if any.
    pub warped: Option<Planes<'a>>,
}

impl<'a> NetInput<'a> {
    /// A scan completed without the other one.
    pub fn alone(own: Planes<'a>) -> NetInput<'a> {
        NetInput { own, warped: None }
    }

    /// The input tensors by the model spec's names, channels-first.
    pub fn named(&self) -> Result<HashMap<String, Vec<f32>>> {
        let n = self.own.depth.len();
        let check = |what: &str, p: &Planes| {
            if p.color.len() != n || p.normal.len() != n || p.depth.len() != n {
                return Err(Error::BadInput(format!(
                    "network input `{what}`: {} colours, {} normals, {} depths for {n} pixels",
                    p.color.len(),
                    p.normal.len(),
                    p.depth.len()
                )));
            }
            Ok(())
        };
        check("own", &self.own)?;
        let zeros = (vec![[0.0; 3]; n], vec![0.0; n]);
        let warped = match &self.warped {
            Some(w) => {
                check("warp", w)?;
                *w
            }
            None => Planes {
                color: &zeros.0,
                normal: &zeros.0,
                depth: &zeros.1,
            },
        };
        Ok(input_planes("own", &self.own)
            .into_iter()
            .chain(input_planes("warp", &warped))
            .collect())
    }
}

/// Channels-first planes of per-pixel arrays.
pub(crate) fn planes<const N: usize>(v: &[[f32; N]]) -> Vec<f32> {
    // Plane by plane into a vector of the final size: a flat_map's collect cannot know its
    // length and grew the vector step by step.
    let mut out = Vec::with_capacity(N * v.len());
    for c in 0..N {
        out.extend(v.iter().map(|p| p[c]));
    }
    out
}

/// Channels-first planes of `n` pixels each as per-pixel runs of channels (a transpose).
fn pixels_first(planes: &[f32], n: usize) -> Vec<f32> {
    if n == 0 {
        return Vec::new();
    }
    let channels = planes.len() / n;
    let mut out = vec![0.0; planes.len()];
    for (k, plane) in planes.chunks_exact(n).enumerate() {
        for (pixel, &v) in out.chunks_exact_mut(channels).zip(plane) {
            pixel[k] = v;
        }
    }
    out
}

/// The three input tensors (rgb + mask, normal + mask, depth in [`DEPTH_UNIT_M`] + mask) of a
/// partial cube map.
pub(crate) fn input_planes(prefix: &str, p: &Planes) -> Vec<(String, Vec<f32>)> {
    let mask: Vec<f32> = p.depth.iter().map(|d| (*d > 0.0) as u8 as f32).collect();
    let mut rgbm = planes(p.color);
    rgbm.extend_from_slice(&mask);
    let mut nm = planes(p.normal);
    nm.extend_from_slice(&mask);
    let mut dm: Vec<f32> = p.depth.iter().map(|d| d / DEPTH_UNIT_M).collect();
    dm.extend_from_slice(&mask);
    vec![
        (format!("{prefix}.rgbm"), rgbm),
        (format!("{prefix}.nm"), nm),
        (format!("{prefix}.dm"), dm),
    ]
}

/// Where completion runs: the WGSL kernels on a GPU, or the candle model on the CPU.
pub enum Completer {
    /// WGSL kernels on a GPU.
    Wgsl(Box<WgslNet>),
    /// The candle model on the CPU (shared: a clone of a [`CandleNet`] shares its tensors).
    Candle(Arc<CandleNet>),
}

impl Completer {
    /// The candle model on the CPU, sharing `net`'s tensors.
    pub fn candle(net: &CandleNet) -> Completer {
        Completer::Candle(Arc::new(net.clone()))
    }

    /// WGSL on a real GPU; candle when there is none or the adapter is a CPU one (lavapipe),
    /// where candle's GEMMs are several times faster than the emulated GPU (`cargo bench
    /// --bench net` measures both).
    pub fn auto(net: &CandleNet, gpu: Option<&Gpu>) -> Result<Completer> {
        match gpu {
            Some(g) if g.info().device_type != wgpu::DeviceType::Cpu => {
                Ok(Completer::Wgsl(Box::new(WgslNet::from_candle(g, net)?)))
            }
            _ => Ok(Completer::candle(net)),
        }
    }

    /// What runs the network, for messages.
    pub fn describe(&self) -> String {
        match self {
            Completer::Wgsl(n) => format!("WGSL on {}", n.gpu().info().name),
            Completer::Candle(_) => "candle on the CPU".into(),
        }
    }

    /// Completes one scan (alone, or with the other scan warped in).
    pub fn complete(&self, input: &NetInput) -> Result<Completion> {
        self.complete_reusing(input, None)
    }

    /// [`Completer::complete`] that reuses what `memo` kept of the same scan's last pass (on
    /// the CPU: [`CandleNet::forward_reusing`]; the WGSL path runs every layer), with the same
    /// result to the bit.
    pub fn complete_reusing(
        &self,
        input: &NetInput,
        memo: Option<&mut LayerMemo>,
    ) -> Result<Completion> {
        let (n, s) = (input.own.depth.len(), self.face_size() as usize);
        if n != 4 * s * s {
            return Err(Error::BadInput(format!(
                "a scan of {n} pixels given to a network for {s}-pixel faces ({} pixels): the \
                 weights and the data were made at different face sizes",
                4 * s * s
            )));
        }
        let inputs = input.named()?;
        match self {
            Completer::Candle(net) => complete_cpu(net, &inputs, memo),
            Completer::Wgsl(_) => self.complete_named(&inputs),
        }
    }

    /// Completes one sample given as raw input tensors by name (channels x s x 4s).
    pub fn complete_named(&self, inputs: &HashMap<String, Vec<f32>>) -> Result<Completion> {
        match self {
            Completer::Candle(net) => complete_cpu(net, inputs, None),
            Completer::Wgsl(net) => {
                let out = net.forward(inputs)?;
                Ok(split_output(&out, &net.spec.config))
            }
        }
    }

    /// The face size the network completes.
    pub fn face_size(&self) -> u32 {
        match self {
            Completer::Candle(net) => net.spec.config.face,
            Completer::Wgsl(net) => net.spec.config.face,
        }
    }
}

/// Runs the candle model on one sample's inputs.
pub(crate) fn complete_cpu(
    net: &CandleNet,
    inputs: &HashMap<String, Vec<f32>>,
    memo: Option<&mut LayerMemo>,
) -> Result<Completion> {
    let s = net.spec.config.face as usize;
    let mut t = HashMap::new();
    for (name, channels) in &net.spec.inputs {
        let plane = inputs
            .get(name)
            .filter(|v| v.len() == channels * s * 4 * s)
            .ok_or_else(|| {
                Error::BadInput(format!(
                    "network input `{name}` is missing or not {channels} x {s} x {}",
                    4 * s
                ))
            })?;
        t.insert(
            name.clone(),
            Tensor::from_vec(plane.clone(), (1, *channels, s, 4 * s), &Device::Cpu)
                .map_err(net_err)?,
        );
    }
    let out = match memo {
        Some(memo) => net.forward_reusing(&t, memo)?,
        None => net.forward(&t)?,
    };
    let out: Vec<f32> = out
        .flatten_all()
        .and_then(|x| x.to_vec1())
        .map_err(net_err)?;
    Ok(split_output(&out, &net.spec.config))
}

impl crate::geom::cube::CubeMap for Completion {
    fn size(&self) -> u32 {
        self.size
    }

    fn depth(&self) -> &[f32] {
        &self.depth
    }
}

/// The network's inputs for a view seen whole: every pixel with depth, as rendered.
pub fn ground_truth_input(view: &crate::scan::view::View) -> Result<HashMap<String, Vec<f32>>> {
    let color: Vec<[f32; 3]> = view
        .color
        .iter()
        .map(|c| c.map(|v| v as f32 / 255.0))
        .collect();
    NetInput::alone(Planes {
        color: &color,
        normal: &view.normal,
        depth: &view.depth,
    })
    .named()
}
