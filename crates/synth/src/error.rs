//! The error type of `nef-synth`.

use std::path::PathBuf;

/// Errors of building, rendering and writing synthetic scenes.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// An object spec describes an impossible or degenerate shape.
    #[error("object `{object}`: {detail}")]
    BadSpec {
        /// The object's name.
        object: String,
        /// What is wrong, naming the value.
        detail: String,
    },
    /// Render options are out of range.
    #[error("invalid render options: {detail}")]
    BadOptions {
        /// What is wrong.
        detail: String,
    },
    /// A spec or suite file could not be parsed.
    #[error("{}: {detail}", .path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (line, column, unknown kind, ...).
        detail: String,
    },
    /// Reading or writing a file or folder failed.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding an image failed.
    #[error("{}: cannot write image: {detail}", .path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The encoder's message.
        detail: String,
    },
    /// A spec names a built-in object that does not exist.
    #[error("unknown built-in object `{name}` (known: {known})")]
    UnknownObject {
        /// The name asked for.
        name: String,
        /// The built-in names, comma-separated.
        known: String,
    },
    /// Encoding a `.npy` / `.npz` file failed.
    #[error("{}: cannot encode arrays: {detail}", .path.display())]
    Array {
        /// The `.npy` or `.npz` file.
        path: PathBuf,
        /// The encoder's message.
        detail: String,
    },
    /// A camera could not be built.
    #[error(transparent)]
    Geometry(#[from] nef_geometry::GeometryError),
    /// Writing the ground-truth curves failed.
    #[error(transparent)]
    Curves(#[from] nef_curves::CurveError),
    /// An atomic write failed.
    #[error(transparent)]
    Write(#[from] nef_io::IoError),
}

impl SynthError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SynthError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn spec(object: &str, detail: impl Into<String>) -> Self {
        SynthError::BadSpec {
            object: object.to_owned(),
            detail: detail.into(),
        }
    }
}
