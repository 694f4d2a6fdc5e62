//! One error type for the whole library. Every variant that comes from a file names it.

use std::path::PathBuf;

/// The crate's result type: errors are [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
/// Everything that can go wrong, each naming what it concerns (a file, a shader, an input).
pub enum Error {
    #[error("{path}: {source}")]
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        #[source]
        /// What the operating system said.
        source: std::io::Error,
    },

    /// A file exists but its content is unusable (undecodable, wrong bit depth, wrong size, ...).
    #[error("{path}: {problem}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },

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
    Shader {
        /// The kernel's name.
        name: String,
        /// naga's message.
        message: String,
    },

    /// A geometric problem without a unique answer (too few points, collinear points, zero weights).
    #[error("degenerate input: {0}")]
    Degenerate(String),
}

impl Error {
    /// An I/O failure on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        // The two limits a write meets that the system's own words do not name.
        let limit = match source.raw_os_error() {
            Some(libc::EFBIG) => Some("the file size limit (ulimit -f) stops the write"),
            Some(libc::ENOSPC) => Some("the device is full"),
            Some(libc::EDQUOT) => Some("the disk quota is used up"),
            _ => None,
        };
        match limit {
            Some(limit) => Error::BadFile {
                path: path.into(),
                problem: format!("{limit} ({source})"),
            },
            None => Error::Io {
                path: path.into(),
                source,
            },
        }
    }

    /// A file whose content is unusable, with what is wrong with it.
    pub fn bad_file(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Error::BadFile {
            path: path.into(),
            problem: problem.into(),
        }
    }
}
