//! `relpose synth preview`: a contact sheet of rendered panoramas (colour, depth, normal,
//! semantic) of the first views of a dataset's rooms.

use std::path::Path;

use image::RgbImage;

use super::dataset::{list_rooms, read_manifest, read_view};
use crate::error::{Error, Result};
use crate::scan::sheet::{
    check_picture, depth_color, depth_range, grid, normal_color, semantic_color, stack, stack_sides,
};

/// One block per view: `views` views, taken round-robin from the rooms in order.
pub fn preview(root: &Path, views: usize, scale: u32) -> Result<RgbImage> {
    let rooms = list_rooms(root)?;
    if views == 0 {
        return Err(Error::BadInput("--views must be at least 1".into()));
    }
    if let Some(first) = rooms.first() {
        let m = read_manifest(first)?;
        let shown = views.min(rooms.len() * m.views.len()) as u64;
        let (w, h) = stack_sides(m.face_size, 4, scale);
        check_picture(2 * (w + 8), shown.div_ceil(2) * (h + 8))?;
    }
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
