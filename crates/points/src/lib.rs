#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod analytic;
mod config;
mod error;
mod extract;
mod grid;
mod refine;
mod stencil;
pub mod surface;

pub use config::{
    DEFAULT_BATCH, DEFAULT_DENSITY_THRESHOLD, DEFAULT_LOW_RATIO, DEFAULT_MEMORY_BUDGET,
    DEFAULT_MIN_DENSITY, DEFAULT_RELATIVE, DEFAULT_RESOLUTION, DEFAULT_SIGMA, ExtractConfig, Grid,
    MAX_RESOLUTION, Method, RefineConfig,
};
pub use error::PointsError;
pub use extract::{ExtractStats, Extraction, estimate_memory, extract};
pub use refine::{densities_at, refine_points, thin_by_priority};
pub use surface::{SurfaceConfig, SurfaceEdges, SurfacePoint, SurfaceStats, Volume, surface_edges};
