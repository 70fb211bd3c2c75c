//! # nef-points
//!
//! World-frame 3D edge points from an edge-density field (anything implementing
//! [`nef_field::EdgeDensity`]).
//!
//! 1. **Grid sweep.** The density is queried at the cell centres of a regular grid of cubic
//!    cells over the bounds (`resolution` cells along the longest side, 256 by default; cell
//!    `(i, j, k)` is centred at `min + (i + 0.5, j + 0.5, k + 0.5) * cell`), one z-slab at a
//!    time, in parallel batches. Only the slabs the filter needs are alive (1 for
//!    threshold, 4 for Sobel, `2 ceil(3 sigma) + 7` for Canny and LoG), and a sweep whose
//!    buffers would exceed the memory budget is refused before anything is allocated.
//! 2. **Detection** ([`Method`]). `threshold` keeps voxels with density above 0.7. The
//!    gradient methods find the *centre line* of the density tube, not its walls: an edge
//!    field is a thin tube of high density around each edge, so its gradient magnitude
//!    peaks on two walls about a tube radius off the edge and vanishes on the edge itself.
//!    They keep voxels that are density maxima across the tube (non-maximum suppression on
//!    the density along the Hessian's two strongly curved axes) and threshold a ridge
//!    strength relative to the scene's own maximum: Sobel on the raw grid, Canny after
//!    Gaussian smoothing with a double threshold and 26-connected hysteresis, LoG with
//!    `-Laplacian` of the smoothed field as the strength.
//! 3. **Refinement** ([`refine_points`]). Each point takes Newton steps on the field itself
//!    in the plane across the tube, landing on the ridge to a small fraction of a voxel.
//!    Optional thinning then drops points within half a voxel of a denser one.
//!
//! ```
//! use nef_geometry::{Aabb, Point3};
//! use nef_points::analytic::{Primitive, TubeField};
//! use nef_points::{ExtractConfig, Method, extract};
//!
//! // A tube of density around the segment (0.2, 0.5, 0.5) -> (0.8, 0.5, 0.5).
//! let field = TubeField::new(
//!     vec![Primitive::Segment { a: Point3::new(0.2, 0.5, 0.5), b: Point3::new(0.8, 0.5, 0.5) }],
//!     0.03,
//! );
//! let cfg = ExtractConfig { resolution: 48, ..ExtractConfig::with_method(Method::Canny) };
//! let out = extract(&field, &Aabb::cube(0.0, 1.0).unwrap(), &cfg, None).unwrap();
//! assert!(out.cloud.len() > 20);
//! // Refined points lie on the segment's line, far closer than a voxel (1/48).
//! for p in &out.cloud.points {
//!     assert!(((p.y - 0.5).powi(2) + (p.z - 0.5).powi(2)).sqrt() < 0.002);
//! }
//! assert!(out.cloud.property("density").is_some());
//! ```

pub mod analytic;
mod config;
mod error;
mod extract;
mod grid;
mod refine;
mod stencil;

pub use config::{
    DEFAULT_BATCH, DEFAULT_DENSITY_THRESHOLD, DEFAULT_LOW_RATIO, DEFAULT_MEMORY_BUDGET,
    DEFAULT_MIN_DENSITY, DEFAULT_RELATIVE, DEFAULT_RESOLUTION, DEFAULT_SIGMA, ExtractConfig, Grid,
    MAX_RESOLUTION, Method, RefineConfig,
};
pub use error::PointsError;
pub use extract::{ExtractStats, Extraction, estimate_memory, extract};
pub use refine::{densities_at, refine_points, thin_points};
