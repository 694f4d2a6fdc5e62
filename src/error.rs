//! One error type for the whole library. Every variant that comes from a file names it.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A file exists but its content is unusable (undecodable, wrong bit depth, wrong size, ...).
    #[error("{path}: {problem}")]
    BadFile { path: PathBuf, problem: String },

    /// Input that is not tied to one file (arguments, in-memory arrays).
    #[error("invalid input: {0}")]
    BadInput(String),

    /// No adapter, device creation failed, or wgpu reported a validation / out-of-memory error.
    #[error("GPU: {0}")]
    Gpu(String),

    /// candle failed inside the network's code: a bug, or a tensor too large for memory. Input
    /// the network cannot take (a wrong channel count, a missing plane) is `BadInput`.
    #[error("network: {0}")]
    Network(String),

    /// A shader did not compile or validate; the message is naga's.
    #[error("shader `{name}`: {message}")]
    Shader { name: String, message: String },

    /// A geometric problem without a unique answer (too few points, collinear points, zero weights).
    #[error("degenerate input: {0}")]
    Degenerate(String),
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub fn bad_file(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Error::BadFile {
            path: path.into(),
            problem: problem.into(),
        }
    }
}
