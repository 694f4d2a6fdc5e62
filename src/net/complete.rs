//! Running the network on a scan, and the completion metrics (DESIGN.md §4; the paper's
//! Figure 6): depth L1, normal angle error and semantic accuracy on unobserved pixels, by
//! angular distance from the observed face, beside a trivial baseline in which every
//! unobserved column copies the nearest observed column.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use super::candle::{CandleNet, net_err};
use super::spec::DEPTH_UNIT_M;
use super::wgsl::WgslNet;
use crate::error::{Error, Result};
use crate::geom::cube::pixel_ray;
use crate::gpu::Gpu;
use crate::scan::Scan;
use crate::synth::View;
use crate::synth::dataset::{Split, read_view, rooms_in_split};
use crate::synth::observe::Observation;
use crate::warp::Warped;

/// The network's answer for one cube map.
#[derive(Clone, Debug)]
pub struct Completion {
    pub size: u32,
    pub color: Vec<[f32; 3]>,
    pub normal: Vec<[f32; 3]>,
    pub depth: Vec<f32>,
    pub semantic: Vec<u8>,
    /// `pixels x dim`.
    pub descriptor: Vec<f32>,
    pub descriptor_dim: usize,
}

/// Splits the output channels (out_channels x pixels) into a completion.
pub fn split_output(out: &[f32], size: u32, classes: usize, descriptor_dim: usize) -> Completion {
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
        descriptor: (0..n)
            .flat_map(|i| (0..descriptor_dim).map(move |k| ch(7 + classes + k, i)))
            .collect(),
        descriptor_dim,
    }
}

/// One partial cube map as the network reads it: colour, camera-frame normals and depth in
/// metres, `s x 4s`; the mask is where depth is known (depth > 0).
#[derive(Clone, Copy, Debug)]
pub struct Planes<'a> {
    pub color: &'a [[f32; 3]],
    pub normal: &'a [[f32; 3]],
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
    pub fn of_warped(w: &'a Warped) -> Planes<'a> {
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
    pub own: Planes<'a>,
    pub warped: Option<Planes<'a>>,
}

impl<'a> NetInput<'a> {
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
    (0..N).flat_map(|c| v.iter().map(move |p| p[c])).collect()
}

/// The three input tensors (rgb + mask, normal + mask, depth in [`DEPTH_UNIT_M`] + mask) of a
/// partial cube map.
pub fn input_planes(prefix: &str, p: &Planes) -> Vec<(String, Vec<f32>)> {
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
pub enum Completer<'a> {
    Wgsl(WgslNet<'a>),
    Candle(&'a CandleNet),
}

impl<'a> Completer<'a> {
    /// WGSL on a real GPU; candle when there is none or the adapter is a CPU one (lavapipe),
    /// where candle's GEMMs are several times faster than the emulated GPU (`cargo bench
    /// --bench net` measures both).
    pub fn auto(net: &'a CandleNet, gpu: Option<&'a Gpu>) -> Result<Completer<'a>> {
        match gpu {
            Some(g) if g.info().device_type != wgpu::DeviceType::Cpu => {
                Ok(Completer::Wgsl(WgslNet::from_candle(g, net)?))
            }
            _ => Ok(Completer::Candle(net)),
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
        let (n, s) = (input.own.depth.len(), self.face_size() as usize);
        if n != 4 * s * s {
            return Err(Error::BadInput(format!(
                "a scan of {n} pixels given to a network for {s}-pixel faces ({} pixels): the \
                 weights and the data were made at different face sizes",
                4 * s * s
            )));
        }
        self.complete_named(&input.named()?)
    }

    /// Completes one sample given as raw input tensors by name (channels x s x 4s).
    pub fn complete_named(&self, inputs: &HashMap<String, Vec<f32>>) -> Result<Completion> {
        match self {
            Completer::Candle(net) => complete_cpu(net, inputs),
            Completer::Wgsl(net) => {
                let c = net.spec.config;
                let out = net.forward(inputs)?;
                Ok(split_output(&out, c.face, c.classes, c.descriptor_dim))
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
pub fn complete_cpu(net: &CandleNet, inputs: &HashMap<String, Vec<f32>>) -> Result<Completion> {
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
    let out: Vec<f32> = net
        .forward(&t)?
        .flatten_all()
        .and_then(|x| x.to_vec1())
        .map_err(net_err)?;
    let c = net.spec.config;
    Ok(split_output(&out, c.face, c.classes, c.descriptor_dim))
}

/// The nearest-column baseline: each pixel the scan did not observe copies the observed pixel
/// of its row nearest in (circular) column distance, from the nearest row with an observed
/// pixel when its own has none. Depth and normal are the scan's (as observed, noise and all),
/// the class the ground truth's there. On the whole observed face this copies the face's edge
/// columns.
pub fn nearest_column(scan: &Scan, truth_semantic: &[u8]) -> (Vec<f32>, Vec<[f32; 3]>, Vec<u8>) {
    let w = 4 * scan.size as usize;
    let h = scan.size as usize;
    let rows: Vec<Vec<usize>> = (0..h)
        .map(|r| (0..w).filter(|&c| scan.mask[r * w + c] == 1).collect())
        .collect();
    let with_obs: Vec<usize> = (0..h).filter(|&r| !rows[r].is_empty()).collect();
    let n = scan.depth.len();
    let from = |i: usize| -> usize {
        if scan.mask[i] == 1 || with_obs.is_empty() {
            return i;
        }
        let (row, col) = (i / w, i % w);
        let r = *with_obs
            .iter()
            .min_by_key(|&&r| (r as i64 - row as i64).abs())
            .expect("not empty");
        let dist = |c: usize| {
            let d = (c as i64 - col as i64).rem_euclid(w as i64) as usize;
            d.min(w - d)
        };
        r * w
            + *rows[r]
                .iter()
                .min_by_key(|&&c| dist(c))
                .expect("row has one")
    };
    let source: Vec<usize> = (0..n).map(from).collect();
    (
        source.iter().map(|&k| scan.depth[k]).collect(),
        source.iter().map(|&k| scan.normal[k]).collect(),
        source.iter().map(|&k| truth_semantic[k]).collect(),
    )
}

/// Sums of the completion errors over unobserved pixels, overall and per 15° of angular
/// distance from the observed face (9 bins, 0-135°).
#[derive(Clone, Debug, serde::Serialize)]
pub struct CompletionErrors {
    /// Views added.
    pub views: usize,
    pub pixels: usize,
    pub depth_abs: f64,
    pub normal_deg: f64,
    pub semantic_right: usize,
    pub semantic_pixels: usize,
    pub per_angle: Vec<(usize, f64, f64)>,
}

pub const ANGLE_BINS: usize = 9;

impl Default for CompletionErrors {
    fn default() -> Self {
        Self::new()
    }
}

impl CompletionErrors {
    /// No pixels yet, with the angle bins laid out.
    pub fn new() -> Self {
        CompletionErrors {
            views: 0,
            pixels: 0,
            depth_abs: 0.0,
            normal_deg: 0.0,
            semantic_right: 0,
            semantic_pixels: 0,
            per_angle: vec![(0, 0.0, 0.0); ANGLE_BINS],
        }
    }

    /// Adds one view: predicted (depth, normal, semantic) against the ground truth, over the
    /// pixels that have ground-truth depth and that the scan did not observe (`observed` 1).
    pub fn add(
        &mut self,
        truth: &View,
        observed: &[u8],
        depth: &[f32],
        normal: &[[f32; 3]],
        semantic: &[u8],
    ) {
        let s = truth.size;
        self.views += 1;
        for i in 0..truth.depth.len() {
            let (col, row) = (i as u32 % (4 * s), i as u32 / (4 * s));
            if observed[i] == 1 || truth.depth[i] <= 0.0 {
                continue;
            }
            let ray = pixel_ray(col, row, s);
            let distance = (ray.x.atan2(ray.z).abs().to_degrees() - 45.0).max(0.0);
            let bin = ((distance / 15.0) as usize).min(ANGLE_BINS - 1);
            let d = (depth[i] - truth.depth[i]).abs() as f64;
            // Stored normals are f16, not exactly unit: compare directions.
            let (a, b) = (
                glam::Vec3::from(normal[i]).normalize_or_zero(),
                glam::Vec3::from(truth.normal[i]).normalize_or_zero(),
            );
            let angle = if a == glam::Vec3::ZERO {
                90.0
            } else {
                a.dot(b).clamp(-1.0, 1.0).acos().to_degrees() as f64
            };
            self.pixels += 1;
            self.depth_abs += d;
            self.normal_deg += angle;
            self.per_angle[bin].0 += 1;
            self.per_angle[bin].1 += d;
            self.per_angle[bin].2 += angle;
            if truth.semantic[i] != 255 {
                self.semantic_pixels += 1;
                self.semantic_right += (semantic[i] == truth.semantic[i]) as usize;
            }
        }
    }

    pub fn depth_l1(&self) -> f64 {
        self.depth_abs / self.pixels.max(1) as f64
    }

    pub fn normal_mean_deg(&self) -> f64 {
        self.normal_deg / self.pixels.max(1) as f64
    }

    pub fn semantic_accuracy(&self) -> f64 {
        100.0 * self.semantic_right as f64 / self.semantic_pixels.max(1) as f64
    }
}

/// Up to `count` views of a split for evaluation: view k of every room, then view k + 1, ...
/// so that they spread over all its rooms.
pub fn evaluation_views(data: &Path, split: Split, count: usize) -> Result<Vec<View>> {
    let rooms = rooms_in_split(data, split)?;
    let mut views = Vec::new();
    for k in 0.. {
        let before = views.len();
        for (dir, m) in rooms.iter().filter(|(_, m)| k < m.views.len()) {
            if views.len() >= count {
                return Ok(views);
            }
            views.push(read_view(dir, m, k)?);
        }
        if views.len() == before {
            break;
        }
    }
    Ok(views)
}

/// Completion errors of the model and of the baseline over views of a dataset, each view
/// observed under `observation` (view k's sensor drawn from seed k, so every model and run sees
/// the same scans).
pub fn evaluate(
    net: &Completer,
    views: &[View],
    observation: Observation,
    mut progress: impl FnMut(usize),
) -> Result<(CompletionErrors, CompletionErrors)> {
    let (mut model, mut baseline) = (CompletionErrors::new(), CompletionErrors::new());
    for (k, v) in views.iter().enumerate() {
        let mut rng = crate::rng::Rng::new(EVALUATION_SEED ^ k as u64);
        // A sensor that sees nothing of the view (all beyond its range, say) skips it.
        let Ok(o) = observation.observe(v, &mut rng, format!("view {k}").into()) else {
            progress(k + 1);
            continue;
        };
        let c = net.complete(&NetInput::alone(Planes::of_scan(&o)))?;
        model.add(v, &o.mask, &c.depth, &c.normal, &c.semantic);
        let (bd, bn, bs) = nearest_column(&o, &v.semantic);
        baseline.add(v, &o.mask, &bd, &bn, &bs);
        progress(k + 1);
    }
    Ok((model, baseline))
}

/// Seeds the sensors drawn for evaluation views.
pub const EVALUATION_SEED: u64 = 0x0B5E_4E00;
