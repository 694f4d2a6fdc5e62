//! The oracle benchmark of the pose module: ground-truth cube maps from the renderer with
//! perfect descriptors (the method's upper bound), the observed face only with perfect
//! descriptors, and ground-truth cube maps with plain descriptors.

use crate::geom::cube::{FRONT, pixel_face};
use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;

use super::table::PairResult;
use crate::error::{Error, Result};
use crate::geom::Bucket;
use crate::geom::{rotation_error_deg, translation_error};
use crate::net::complete::Completion;
use crate::pipeline::{Descriptors, PLAIN_DIM, join_descriptors, push_plain};
use crate::pose::{FeatureMap, Matcher, estimate};
use crate::scan::Compute;
use crate::synth::View;
use crate::synth::dataset::{read_manifest, read_view};
use crate::synth::pairs::PairSet;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
/// What the pose module is given in the oracle benchmark.
pub enum OracleInput {
    /// Ground-truth completions (all 4 faces), descriptors = the room-frame surface point.
    OracleComplete,
    /// Only the observed face, descriptors = the room-frame surface point.
    OracleObserved,
    /// Ground-truth completions, descriptors = colour and semantic one-hot.
    PlainComplete,
    /// Only the observed face, descriptors = its true colour and semantic one-hot: what the
    /// matcher makes of the observed faces alone, with perfect plain descriptors.
    PlainObserved,
}

impl OracleInput {
    /// Every input, in the order the benchmark runs them.
    pub const ALL: [OracleInput; 4] = [
        OracleInput::OracleComplete,
        OracleInput::OracleObserved,
        OracleInput::PlainComplete,
        OracleInput::PlainObserved,
    ];

    /// The method name in results tables.
    pub fn name(self) -> &'static str {
        match self {
            OracleInput::OracleComplete => "oracle-complete",
            OracleInput::OracleObserved => "oracle-observed",
            OracleInput::PlainComplete => "plain-complete",
            OracleInput::PlainObserved => "plain-observed",
        }
    }

    /// The descriptor distance scale g1 that suits these descriptors: metres for surface
    /// points (about a pixel's spacing at s = 64), colour/one-hot units for plain ones.
    pub fn default_feat_sigma(self) -> f32 {
        match self {
            OracleInput::OracleComplete | OracleInput::OracleObserved => 0.05,
            OracleInput::PlainComplete | OracleInput::PlainObserved => 0.25,
        }
    }
}

/// The matcher's input for one rendered view.
pub fn feature_map(view: &View, input: OracleInput) -> FeatureMap {
    let n = view.depth.len();
    let in_front = |i: usize| pixel_face(i, view.size) == FRONT;
    let depth: Vec<f32> = match input {
        OracleInput::OracleObserved | OracleInput::PlainObserved => (0..n)
            .map(|i| if in_front(i) { view.depth[i] } else { 0.0 })
            .collect(),
        _ => view.depth.clone(),
    };
    let (descriptor, dim) = match input {
        OracleInput::OracleComplete | OracleInput::OracleObserved => {
            (view.surface.iter().flatten().copied().collect(), 3)
        }
        OracleInput::PlainComplete | OracleInput::PlainObserved => {
            let mut d = Vec::with_capacity(n * PLAIN_DIM);
            for i in 0..n {
                push_plain(
                    &mut d,
                    view.color[i].map(|c| c as f32 / 255.0),
                    view.semantic[i],
                );
            }
            (d, PLAIN_DIM)
        }
    };
    FeatureMap {
        sensor_keypoints: Vec::new(),
        size: view.size,
        color: view
            .color
            .iter()
            .map(|c| c.map(|v| v as f32 / 255.0))
            .collect(),
        observed: (0..n)
            .map(|i| (in_front(i) && depth[i] > 0.0) as u8)
            .collect(),
        depth,
        normal: view.normal.clone(),
        descriptor,
        dim,
        depth_error: None,
    }
}

/// The centroid of scan A's observed points (face 1), for the translation error.
pub fn observed_centroid(view: &View) -> Vector3<f64> {
    crate::geom::metrics::centroid(&crate::synth::camera::observed_points(
        &view.depth,
        view.size,
    ))
}

/// Indices of the pairs used: all, or the first `limit` of each bucket.
pub fn select(pairs: &PairSet, limit: Option<usize>) -> Vec<usize> {
    let per_bucket = limit.unwrap_or(usize::MAX);
    let mut counts = [0usize; 3];
    let mut out = Vec::new();
    for (i, p) in pairs.pairs.iter().enumerate() {
        let k = p.bucket.index();
        if counts[k] < per_bucket {
            counts[k] += 1;
            out.push(i);
        }
    }
    out
}

/// Loads the two views of every pair [`select`] picks, once.
pub fn load_pairs(
    data: &Path,
    pairs: &PairSet,
    limit: Option<usize>,
) -> Result<Vec<(Bucket, View, View, crate::geom::Pose)>> {
    let mut out = Vec::new();
    for i in select(pairs, limit) {
        let p = &pairs.pairs[i];
        let k = p.bucket;
        let dir = data.join(&p.room);
        let m = read_manifest(&dir)?;
        if m.face_size != pairs.face_size {
            return Err(Error::bad_file(
                dir.join("manifest.json"),
                format!(
                    "has {}-pixel faces; the pair list was drawn from {}-pixel ones (another dataset?)",
                    m.face_size, pairs.face_size
                ),
            ));
        }
        let (va, vb) = (read_view(&dir, &m, p.a)?, read_view(&dir, &m, p.b)?);
        // The list's ground truth must be what the manifest's cameras say.
        let cameras = crate::geom::Pose::between_cameras(
            &m.views[p.a].camera_to_room,
            &m.views[p.b].camera_to_room,
        );
        let (deg, metres) = (
            rotation_error_deg(&p.pose, &cameras),
            (p.pose.t - cameras.t).norm(),
        );
        if deg > 0.01 || metres > 1e-3 {
            return Err(Error::bad_file(
                dir.join("manifest.json"),
                format!(
                    "its cameras {} and {} are {deg:.3}° and {metres:.4} m from the pair list's pose \
                     (a list from another dataset, or edited?)",
                    p.a, p.b
                ),
            ));
        }
        out.push((k, va, vb, p.pose));
    }
    Ok(out)
}

/// A ground-truth cube map with the descriptors of `learned`, a network's output for the whole
/// ground-truth panorama (a descriptor-stage network's setting): learned alone, or after the
/// plain colour + semantic ones as the pipeline's `both` does.
pub fn learned_feature_map(view: &View, learned: &Completion, kind: Descriptors) -> FeatureMap {
    let mut map = feature_map(view, OracleInput::PlainComplete);
    let plain = std::mem::take(&mut map.descriptor);
    (map.descriptor, map.dim) =
        join_descriptors(kind, plain, &learned.descriptor, learned.descriptor_dim);
    map
}

/// Runs the module on every loaded pair with the given input kind.
pub fn run(
    compute: Compute,
    pairs: &[(Bucket, View, View, crate::geom::Pose)],
    input: OracleInput,
    matcher: &Matcher,
    progress: impl FnMut(usize),
) -> Result<Vec<PairResult>> {
    let map = |i: usize| {
        let (_, a, b, _) = &pairs[i];
        Ok((feature_map(a, input), feature_map(b, input)))
    };
    run_maps(compute, pairs, map, matcher, progress)
}

/// Runs the module on every loaded pair with the feature maps `maps` makes of pair i's views.
pub fn run_maps(
    compute: Compute,
    pairs: &[(Bucket, View, View, crate::geom::Pose)],
    mut maps: impl FnMut(usize) -> Result<(FeatureMap, FeatureMap)>,
    matcher: &Matcher,
    mut progress: impl FnMut(usize),
) -> Result<Vec<PairResult>> {
    let mut out = Vec::with_capacity(pairs.len());
    for (i, (bucket, a, _, truth)) in pairs.iter().enumerate() {
        let (fa, fb) = maps(i)?;
        let start = Instant::now();
        let est = estimate(compute, &fa, &fb, matcher, 0)?;
        let seconds = start.elapsed().as_secs_f64();
        out.push(PairResult {
            bucket: Some(*bucket),
            rot_err_deg: rotation_error_deg(&est.pose, truth),
            trans_err_m: translation_error(&est.pose, truth, &observed_centroid(a)),
            seconds,
            confidence: est.confidence,
            probability: None,
            top_rot_err: None,
            pool_rot_err: None,
        });
        progress(i + 1);
    }
    Ok(out)
}

/// Each pair's two views as a descriptor-stage network `net` describes their whole
/// ground-truth panoramas (on the CPU).
pub fn describe_ground_truth(
    net: &crate::net::candle::CandleNet,
    loaded: &[(Bucket, View, View, crate::geom::Pose)],
) -> Result<Vec<(Completion, Completion)>> {
    use crate::net::complete::{Completer, ground_truth_input};
    let completer = Completer::candle(net);
    let describe = |v| completer.complete_named(&ground_truth_input(v)?);
    loaded
        .iter()
        .map(|(_, a, b, _)| Ok((describe(a)?, describe(b)?)))
        .collect()
}

/// The matcher for an oracle input: the parameter file's, or the reference's with g1 for the
/// input.
pub fn matcher_for(input: OracleInput, params: Option<&Path>) -> Result<Matcher> {
    match params {
        Some(p) => Ok(crate::pipeline::PipelineParams::read(p)?.matcher),
        None => {
            let mut m = Matcher::default();
            for g in &mut m.consistency.steps {
                g.feat = input.default_feat_sigma();
            }
            Ok(m)
        }
    }
}

/// The matcher that learned descriptors on ground truth are matched with (`eval oracle
/// --descriptor-net`, and where `tune --descriptor-net` starts): the parameter file's, or the
/// shipped pipeline's (learned descriptors have no oracle g1 of their own).
pub fn learned_matcher(params: Option<&Path>) -> Result<Matcher> {
    match params {
        Some(p) => Ok(crate::pipeline::PipelineParams::read(p)?.matcher),
        None => Ok(crate::pipeline::shipped::params()?.matcher),
    }
}

/// The maps `relpose tune` fits the matcher on: each pair's oracle maps for `input`, or with
/// a descriptor-stage network (`described`) its ground-truth cube maps with that network's
/// descriptors of the kind given.
pub fn tuning_maps(
    loaded: &[(Bucket, View, View, crate::geom::Pose)],
    input: OracleInput,
    described: Option<(&crate::net::candle::CandleNet, Descriptors)>,
) -> Result<Vec<(FeatureMap, FeatureMap, crate::geom::Pose)>> {
    Ok(match described {
        None => loaded
            .iter()
            .map(|(_, a, b, t)| (feature_map(a, input), feature_map(b, input), *t))
            .collect(),
        Some((net, kind)) => describe_ground_truth(net, loaded)?
            .iter()
            .zip(loaded)
            .map(|((la, lb), (_, a, b, t))| {
                (
                    learned_feature_map(a, la, kind),
                    learned_feature_map(b, lb, kind),
                    *t,
                )
            })
            .collect(),
    })
}
