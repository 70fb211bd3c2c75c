//! The crate's single error type.

use std::path::{Path, PathBuf};

use nef_cloud::CloudError;

/// Everything that can go wrong in `nef-curves`. Every variant that concerns
/// a file names it; curve and junction problems also give the 0-based index.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CurveError {
    /// An error from `nef-cloud` (reading a PLY).
    #[error(transparent)]
    Cloud(#[from] CloudError),

    /// Writing a file failed (the atomic writer).
    #[error(transparent)]
    Write(#[from] nef_io::IoError),

    /// Reading the file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// The file is not valid JSON, or its JSON does not have the expected
    /// shape (the message gives line and column).
    #[error("{}: {source}", path.display())]
    Json {
        /// The file involved.
        path: PathBuf,
        /// The parser's error, with line and column.
        #[source]
        source: serde_json::Error,
    },

    /// The file is JSON but not the expected format (wrong `format`,
    /// `version` or `frame`, or a missing top-level field).
    #[error("{}: {detail}", path.display())]
    Format {
        /// The file involved.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },

    /// A curve is invalid (wrong number of control points, non-finite
    /// coordinates, a kind the format cannot store, ...).
    #[error("{}: curve {index}: {detail}", path.display())]
    InvalidCurve {
        /// The file involved.
        path: PathBuf,
        /// 0-based index of the curve in the file.
        index: usize,
        /// What is wrong.
        detail: String,
    },

    /// A junction is invalid (refers to a curve that does not exist, or has a
    /// non-finite position).
    #[error("{}: junction {index}: {detail}", path.display())]
    InvalidJunction {
        /// The file involved.
        path: PathBuf,
        /// 0-based index of the junction.
        index: usize,
        /// What is wrong.
        detail: String,
    },

    /// The file holds no curves (a valid set in memory, but nothing to work on).
    #[error("{}: the file contains no curves", path.display())]
    Empty {
        /// The file involved.
        path: PathBuf,
    },

    /// The fitter was given no points.
    #[error("cannot fit curves to an empty point cloud")]
    NoPoints,

    /// The fitter was given too few points to support a single curve.
    #[error("cannot fit curves to {found} points: at least {needed} are needed")]
    TooFewPoints {
        /// How many points there are.
        found: usize,
        /// The fewest the fitter accepts with its configuration.
        needed: usize,
    },

    /// A point handed to the fitter has a NaN or infinite coordinate.
    #[error("point {index} has a NaN or infinite coordinate")]
    NonFinitePoint {
        /// 0-based index of the point.
        index: usize,
    },

    /// The point cloud has no usable spread (for example all points
    /// coincide), so no point spacing can be estimated.
    #[error("degenerate point cloud: {detail}")]
    DegenerateCloud {
        /// What is wrong.
        detail: String,
    },

    /// A fitter setting or an argument is out of range.
    #[error("invalid setting: {detail}")]
    InvalidConfig {
        /// Which setting and why.
        detail: String,
    },
}

impl CurveError {
    pub(crate) fn config(detail: impl Into<String>) -> Self {
        Self::InvalidConfig {
            detail: detail.into(),
        }
    }

    pub(crate) fn format(path: &Path, detail: impl Into<String>) -> Self {
        Self::Format {
            path: path.to_path_buf(),
            detail: detail.into(),
        }
    }

    pub(crate) fn curve(path: &Path, index: usize, detail: impl Into<String>) -> Self {
        Self::InvalidCurve {
            path: path.to_path_buf(),
            index,
            detail: detail.into(),
        }
    }
}
