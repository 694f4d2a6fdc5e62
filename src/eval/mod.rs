//! Evaluation (DESIGN.md §6): the paper's table per overlap bucket, and the benchmarks that
//! fill it.

pub mod align;
pub mod completion;
pub mod descriptors;
pub mod oracle;
pub mod peers;
#[cfg(feature = "plot")]
pub mod plot;
pub mod table;

pub use table::{
    PairResult, Row, by_method, merge, print_markdown, print_summary_markdown, print_table,
    read_rows, rows, write_json,
};
