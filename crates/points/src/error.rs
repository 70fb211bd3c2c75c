//! The error type of `nef-points`.

impl PointsError {
    /// The refusal of a run on `grid` by `method` that needs `need` bytes, above `budget`;
    /// `Ok` within the budget.
    pub fn check_budget(
        grid: &crate::Grid,
        method: crate::Method,
        need: u64,
        budget: u64,
    ) -> Result<(), Self> {
        if need <= budget {
            return Ok(());
        }
        Err(Self::MemoryBudget {
            nx: grid.dims[0],
            ny: grid.dims[1],
            nz: grid.dims[2],
            method: method.name().into(),
            needed_mib: need.div_ceil(1 << 20),
            budget_mib: budget >> 20,
        })
    }
}

/// Everything that can go wrong while extracting edge points.
#[derive(Debug, thiserror::Error)]
pub enum PointsError {
    /// A box or other geometric input was invalid.
    #[error(transparent)]
    Geometry(#[from] nef_geometry::GeometryError),
    /// Building or writing the point cloud failed.
    #[error(transparent)]
    Cloud(#[from] nef_cloud::CloudError),
    /// Loading a field failed.
    #[error(transparent)]
    Field(#[from] nef_field::FieldError),
    /// A configuration value is out of range.
    #[error("invalid extraction setting: {detail}")]
    InvalidConfig {
        /// What is wrong.
        detail: String,
    },
    /// A method name that is not one of threshold, sobel, canny, log.
    #[error("unknown extraction method {name:?} (expected one of: threshold, sobel, canny, log)")]
    UnknownMethod {
        /// The name given.
        name: String,
    },
    /// The grid's working buffers would exceed the memory budget; nothing was allocated.
    #[error(
        "a {nx}x{ny}x{nz} grid ({method}) needs about {needed_mib} MiB of slab buffers, above the memory budget of {budget_mib} MiB; lower the resolution or raise the budget"
    )]
    MemoryBudget {
        /// Cells along x.
        nx: usize,
        /// Cells along y.
        ny: usize,
        /// Cells along z.
        nz: usize,
        /// The method, which decides how many slabs are kept.
        method: String,
        /// Estimated need in MiB.
        needed_mib: u64,
        /// The budget in MiB.
        budget_mib: u64,
    },
    /// The candidate points outgrew the memory budget during the sweep.
    #[error(
        "{count} candidate points (about {needed_mib} MiB) exceed the memory budget of {budget_mib} MiB; raise the threshold or lower the resolution"
    )]
    TooManyPoints {
        /// Candidates collected when the sweep stopped.
        count: usize,
        /// Estimated need in MiB.
        needed_mib: u64,
        /// The budget in MiB.
        budget_mib: u64,
    },
    /// Nothing passed the detector: no point cloud to return.
    #[error("no edge points found by {method}: {detail}")]
    NoPoints {
        /// The method used.
        method: String,
        /// What the field looked like (its maximum density) and which threshold rejected it.
        detail: String,
    },
}
