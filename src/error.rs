//! The crate's one error type. Every variant names what was wrong and where (file, line, key)
//! so a user can fix their input without reading code.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    // The cause is in the message and not chained as a `source`: anyhow's `{:#}` would print it
    // twice ("…: No such file or directory: No such file or directory").
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    InvalidFile { path: PathBuf, message: String },
    #[error("configuration {origin}: {message}")]
    Config { origin: String, message: String },
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("tracker: {0}")]
    Tracker(String),
    #[error("server: {0}")]
    Server(String),
    #[error("model {path}: {message}; expected signature {expected}")]
    Model {
        path: PathBuf,
        message: String,
        expected: String,
    },
    #[error("inference: {0}")]
    Inference(String),
    /// A stored tracker snapshot that cannot be read back (corrupt, or of another version).
    #[error("snapshot: {0}")]
    Snapshot(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }

    pub fn parse(path: &Path, line: usize, message: impl Into<String>) -> Error {
        Error::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub fn invalid_file(path: &Path, message: impl Into<String>) -> Error {
        Error::InvalidFile {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
