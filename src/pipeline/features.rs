//! The matcher's input for a scan: its observed pixels, the completion elsewhere, and the
//! descriptors chosen (DESIGN.md §4, "Descriptors").

use super::Descriptors;
use crate::error::Result;
use crate::net::complete::{Completer, Completion, NetInput, Planes};
use crate::pose::FeatureMap;
use crate::scan::Scan;

/// Length of the plain descriptor: colour (3) and the class one-hot (15).
pub(crate) const PLAIN_DIM: usize = 18;

/// Appends one pixel's plain descriptor: its colour (0-1) and its class one-hot at 0.5.
/// Camera-frame normals are left out: they turn with the unknown relative rotation.
pub(crate) fn push_plain(out: &mut Vec<f32>, color: [f32; 3], class: u8) {
    out.extend(color);
    out.extend((0..15u8).map(|k| if class == k { 0.5 } else { 0.0 }));
}

/// The per-pixel descriptors of `kind` from the plain ones (`PLAIN_DIM` per pixel) and the
/// learned ones (`learned_dim` per pixel): one, the other, or both with the plain first.
pub(crate) fn join_descriptors(
    kind: Descriptors,
    plain: Vec<f32>,
    learned: &[f32],
    learned_dim: usize,
) -> (Vec<f32>, usize) {
    match kind {
        Descriptors::ColorSemantic => (plain, PLAIN_DIM),
        Descriptors::Learned => (learned.to_vec(), learned_dim),
        Descriptors::Both if learned_dim == 0 => (plain, PLAIN_DIM),
        Descriptors::Both => {
            // Pixel by pixel into a vector of the final size (a flat_map's collect cannot
            // know its length and grows the vector step by step).
            let mut both = Vec::with_capacity(plain.len() + learned.len());
            for (p, l) in plain
                .chunks_exact(PLAIN_DIM)
                .zip(learned.chunks_exact(learned_dim))
            {
                both.extend_from_slice(p);
                both.extend_from_slice(l);
            }
            (both, PLAIN_DIM + learned_dim)
        }
    }
}

/// A scan's panorama with its unobserved pixels from a completion (zero without one).
struct Merged {
    color: Vec<[f32; 3]>,
    normal: Vec<[f32; 3]>,
    depth: Vec<f32>,
}

fn merged(scan: &Scan, completion: Option<&Completion>) -> Merged {
    let n = scan.depth.len();
    let seen = |i: usize| scan.mask[i] == 1;
    let pick = |i: usize, own: [f32; 3], done: Option<[f32; 3]>| match (seen(i), done) {
        (false, Some(d)) => d,
        (true, _) => own,
        (false, None) => [0.0; 3],
    };
    Merged {
        color: (0..n)
            .map(|i| pick(i, scan.color[i], completion.map(|c| c.color[i])))
            .collect(),
        normal: (0..n)
            .map(|i| pick(i, scan.normal[i], completion.map(|c| c.normal[i])))
            .collect(),
        depth: (0..n)
            .map(|i| match (seen(i), completion) {
                (true, _) => scan.depth[i],
                (false, Some(c)) => c.depth[i],
                (false, None) => 0.0,
            })
            .collect(),
    }
}

/// The completion with its learned descriptors replaced by those a descriptor-stage network
/// (`train --stage descriptor`, trained on whole ground-truth panoramas) gives the completed
/// panorama: the scan's observed pixels and the completion elsewhere, every pixel as if seen.
pub fn describe_completion(
    describer: &Completer,
    scan: &Scan,
    mut completion: Completion,
) -> Result<Completion> {
    let m = merged(scan, Some(&completion));
    let described = describer.complete(&NetInput::alone(Planes {
        color: &m.color,
        normal: &m.normal,
        depth: &m.depth,
    }))?;
    completion.descriptor = described.descriptor;
    completion.descriptor_dim = described.descriptor_dim;
    Ok(completion)
}

/// The matcher's input for a scan and (optionally) its completion: observed pixels as
/// observed, the rest from the completion; descriptors as chosen. Without a completion only
/// the observed pixels have depth and semantics are unknown.
pub fn feature_map(scan: &Scan, completion: Option<&Completion>, kind: Descriptors) -> FeatureMap {
    let n = scan.depth.len();
    let Merged {
        color,
        normal,
        depth,
    } = merged(scan, completion);
    let semantic = |i: usize| completion.map_or(scan.semantic[i], |c| c.semantic[i]);
    let mut plain = Vec::with_capacity(n * PLAIN_DIM);
    for (i, c) in color.iter().enumerate() {
        push_plain(&mut plain, *c, semantic(i));
    }
    // Without a completion there are no learned channels: colour + semantics stand in.
    let (descriptor, dim) = match completion {
        None => (plain, PLAIN_DIM),
        Some(c) => join_descriptors(kind, plain, &c.descriptor, c.descriptor_dim),
    };
    FeatureMap {
        size: scan.size,
        color,
        depth,
        normal,
        descriptor,
        dim,
        observed: scan.mask.clone(),
        depth_error: completion.and_then(|c| c.depth_error.clone()),
        sensor_keypoints: scan.keypoints.clone(),
    }
}
