//! `relpose synth preview`: a contact sheet of rendered panoramas (colour, depth, normal,
//! semantic) of the first views of a dataset's rooms.

use std::path::Path;

use image::RgbImage;

use super::dataset::{list_rooms, read_manifest, read_view};
use crate::error::Result;
use crate::scan::sheet::{depth_color, depth_range, grid, normal_color, semantic_color, stack};

/// One block per view: `views` views, taken round-robin from the rooms in order.
pub fn preview(root: &Path, views: usize, scale: u32) -> Result<RgbImage> {
    let rooms = list_rooms(root)?;
    let mut blocks = Vec::new();
    'outer: for k in 0.. {
        for dir in &rooms {
            if blocks.len() >= views {
                break 'outer;
            }
            let m = read_manifest(dir)?;
            if k >= m.views.len() {
                break 'outer;
            }
            let v = read_view(dir, &m, k)?;
            let (near, far) = depth_range(&v.depth);
            blocks.push(stack(
                v.size,
                &[
                    &|i| v.color[i],
                    &|i| depth_color(v.depth[i], near, far),
                    &|i| normal_color(v.normal[i]),
                    &|i| semantic_color(v.semantic[i]),
                ],
                scale,
            ));
        }
    }
    Ok(grid(&blocks, 2))
}
