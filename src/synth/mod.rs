//! Synthetic training and benchmark data (DESIGN.md §5): procedural rooms, a cube-map renderer,
//! cameras, pairs with overlap ratios, and dataset files.

pub mod camera;
pub mod dataset;
pub mod material;
pub mod observe;
pub mod pairs;
pub mod preview;
pub mod render;
pub mod room;

pub use render::{Renderer, RoomMesh, View, render_cpu};
pub use room::{CLASSES, Layout, Room, RoomKind};
