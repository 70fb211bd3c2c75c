//! The error type of `nef-geometry`.

/// Everything that can go wrong when building cameras, poses, rays and boxes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// An input held NaN or an infinity.
    #[error("{what} contains a non-finite value (NaN or infinity)")]
    NonFinite {
        /// Which input was non-finite, e.g. `"pose matrix"`.
        what: String,
    },
    /// A pose matrix is not a rigid transform (rotation + translation).
    #[error("pose is not a rigid transform: {detail}")]
    NonRigid {
        /// What failed: the bottom row, orthonormality or the determinant.
        detail: String,
    },
    /// Camera intrinsics out of range (non-positive focal length, zero image size, ...).
    #[error("invalid camera intrinsics: {detail}")]
    InvalidIntrinsics {
        /// What was wrong.
        detail: String,
    },
    /// An axis-aligned box with `min > max` on some axis.
    #[error("invalid box: {detail}")]
    InvalidBox {
        /// What was wrong.
        detail: String,
    },
    /// A construction that needs distinct or non-parallel inputs got degenerate ones
    /// (eye == target in `look_at`, a zero ray direction, a non-positive radius, ...).
    #[error("degenerate input: {detail}")]
    Degenerate {
        /// What was degenerate.
        detail: String,
    },
}

impl GeometryError {
    pub(crate) fn non_finite(what: impl Into<String>) -> Self {
        Self::NonFinite { what: what.into() }
    }
}
