//! The crate's single error type.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in `nef-cloud`.
///
/// Variants that come from a file carry its path (and, for text formats, the
/// 1-based line number when it is known), so a message alone tells the user
/// which file to look at.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CloudError {
    /// Opening, reading, writing or renaming a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// The file's contents do not follow the format.
    #[error("{}{}: {detail}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse {
        /// The file involved.
        path: PathBuf,
        /// 1-based line number, for text formats, when known.
        line: Option<usize>,
        /// What is wrong.
        detail: String,
    },

    /// A point has a NaN or infinite coordinate.
    #[error("{}: point {index} has a non-finite coordinate (NaN or infinity)", path.display())]
    NonFinite {
        /// The file involved.
        path: PathBuf,
        /// 0-based index of the point.
        index: usize,
    },

    /// A per-point property does not have one value per point.
    #[error("property `{name}` has {got} values but the cloud has {expected} points")]
    PropertyLength {
        /// The property's name.
        name: String,
        /// Number of points in the cloud.
        expected: usize,
        /// Number of values given.
        got: usize,
    },

    /// A property name cannot be used (empty, contains whitespace, reserved or
    /// duplicated).
    #[error("invalid property name `{name}`: {reason}")]
    InvalidPropertyName {
        /// The offending name.
        name: String,
        /// Why it is rejected.
        reason: String,
    },

    /// A frame name that is not one of `world`, `nef-voxel256`,
    /// `nef-voxel256-exact`.
    #[error("unknown frame `{name}` (expected one of: world, nef-voxel256, nef-voxel256-exact)")]
    UnknownFrame {
        /// The name given.
        name: String,
    },
}

impl From<nef_io::IoError> for CloudError {
    fn from(e: nef_io::IoError) -> Self {
        Self::Io {
            path: e.path,
            source: e.source,
        }
    }
}

impl CloudError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: Option<usize>, detail: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            detail: detail.into(),
        }
    }
}
