//! A rendered synthetic view (what `relpose synth` writes and [`super::dataset`] reads back):
//! every pixel of the cube map a camera sees, and the scan its camera observes of it.

use crate::geom::Pose;
use crate::geom::cube::{FRONT, pixel_face};

/// Everything a camera sees, as `s x 4s` panoramas (row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Face size s.
    pub size: u32,
    /// Colour per pixel.
    pub color: Vec<[u8; 3]>,
    /// z-depth along each face's axis; 0 where nothing was hit.
    pub depth: Vec<f32>,
    /// Unit normal in the camera frame, facing the camera.
    pub normal: Vec<[f32; 3]>,
    /// Room-frame point of the surface seen (the oracle for perfect descriptors).
    pub surface: Vec<[f32; 3]>,
    /// Instance id of the object seen; 0 = nothing.
    pub instance: Vec<u32>,
    /// Semantic class (from the instance), 255 = nothing.
    pub semantic: Vec<u8>,
}

impl super::Scan {
    /// What a camera of a synthetic view observes, as a scan: its front face (colour, depth,
    /// normals), nothing elsewhere, and no semantics (a sensor gives none).
    pub fn from_view(
        view: &View,
        camera_to_world: Option<Pose>,
        source: std::path::PathBuf,
    ) -> super::Scan {
        let n = view.depth.len();
        let seen: Vec<bool> = (0..n)
            .map(|i| pixel_face(i, view.size) == FRONT && view.depth[i] > 0.0)
            .collect();
        super::Scan {
            size: view.size,
            color: (0..n)
                .map(|i| match seen[i] {
                    true => view.color[i].map(|c| c as f32 / 255.0),
                    false => [0.0; 3],
                })
                .collect(),
            depth: (0..n)
                .map(|i| if seen[i] { view.depth[i] } else { 0.0 })
                .collect(),
            normal: (0..n)
                .map(|i| if seen[i] { view.normal[i] } else { [0.0; 3] })
                .collect(),
            semantic: vec![255; n],
            mask: seen.iter().map(|&b| b as u8).collect(),
            keypoints: Vec::new(),
            camera_to_world,
            source,
        }
    }
}

impl crate::geom::cube::CubeMap for View {
    fn size(&self) -> u32 {
        self.size
    }

    fn depth(&self) -> &[f32] {
        &self.depth
    }
}
