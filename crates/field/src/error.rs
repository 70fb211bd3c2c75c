//! The error type of `nef-field`.

use std::path::PathBuf;

/// Errors of field construction, checkpoints and queries.
#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    /// Reading or writing a checkpoint failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The checkpoint file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint is malformed or belongs to another field.
    #[error("{}: bad checkpoint: {detail}", .path.display())]
    BadCheckpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A configuration value is out of range.
    #[error("invalid field configuration: {detail}")]
    InvalidConfig {
        /// What is wrong.
        detail: String,
    },
}

impl From<nef_io::IoError> for FieldError {
    fn from(e: nef_io::IoError) -> Self {
        Self::Io {
            path: e.path,
            source: e.source,
        }
    }
}
