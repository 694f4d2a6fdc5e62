//! The completion network (DESIGN.md §4): one model spec, a candle model built from it (CPU
//! reference, training), and WGSL inference built from the same spec.

pub mod adam;
pub mod candle;
pub mod complete;
pub mod cpu_ops;
pub mod spec;
pub mod train;
pub mod wgsl;

pub use spec::{Layer, LayerKind, ModelSpec, NetConfig};
