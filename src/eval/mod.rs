//! Evaluation (DESIGN.md §6): the paper's table per overlap bucket, and the benchmarks that
//! fill it.

pub mod oracle;
pub mod table;

pub use table::{PairResult, Row, print_table, rows, write_json};
