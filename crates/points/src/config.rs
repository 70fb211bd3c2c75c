//! Methods, settings and the voxel grid.

use std::fmt;
use std::str::FromStr;

use nef_geometry::{Aabb, Point3};
use serde::{Deserialize, Serialize};

use crate::PointsError;

/// How voxels are selected as edge points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Keep voxels whose density exceeds [`ExtractConfig::density_threshold`] (the original
    /// NEF's rule). Returns the whole tube cross-section; refinement collapses it onto the
    /// centre line and thinning removes the duplicates.
    #[default]
    Threshold,
    /// Ridge of the raw density, derivatives by 3D Sobel kernels, one threshold on the ridge
    /// strength relative to the scene's maximum.
    Sobel,
    /// Gaussian smoothing, Sobel derivatives, non-maximum suppression across the tube, double
    /// threshold relative to the maximum strength and 26-connected hysteresis.
    Canny,
    /// Laplacian of Gaussian: the ridge response is `-LoG`; voxels where the across-tube
    /// derivative crosses zero and the response passes a relative threshold.
    Log,
}

impl Method {
    /// The lowercase name (`"threshold"`, `"sobel"`, `"canny"`, `"log"`).
    pub fn name(self) -> &'static str {
        match self {
            Method::Threshold => "threshold",
            Method::Sobel => "sobel",
            Method::Canny => "canny",
            Method::Log => "log",
        }
    }

    /// All methods, in documentation order.
    pub const ALL: [Method; 4] = [Method::Threshold, Method::Sobel, Method::Canny, Method::Log];

    /// Whether the method smooths the grid with a Gaussian first.
    pub(crate) fn smooths(self) -> bool {
        matches!(self, Method::Canny | Method::Log)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = PointsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| PointsError::UnknownMethod {
                name: s.to_string(),
            })
    }
}

/// Default cells along the longest side of the bounds (the original's 256^3 grid).
pub const DEFAULT_RESOLUTION: usize = 256;
/// Default density threshold of [`Method::Threshold`] (the original's 0.7).
pub const DEFAULT_DENSITY_THRESHOLD: f32 = 0.7;
/// Default minimum density at a ridge voxel for the gradient methods (on the smoothed field
/// for Canny and LoG): below it a voxel is background, however curved the field is there.
/// On a trained field, faint sharp ridges (floaters) pass the relative strength threshold
/// and the floor keeps them out: on object 00000006, Canny's accuracy is 8.7 thousandths
/// at 0.5, 12.1 at 0.4 and 64 at 0.2. Smoothing with sigma = 1 voxel halves the peak of a
/// tube of Gaussian width 1 voxel, so such thin tubes need a lower floor.
pub const DEFAULT_MIN_DENSITY: f32 = 0.5;
/// Default ridge-strength threshold of Sobel and LoG, and Canny's high threshold, as a
/// fraction of the largest strength in the grid.
pub const DEFAULT_RELATIVE: f32 = 0.1;
/// Default Canny low threshold as a fraction of the high one.
pub const DEFAULT_LOW_RATIO: f32 = 0.4;
/// Default Gaussian sigma of Canny and LoG, in voxels.
pub const DEFAULT_SIGMA: f32 = 1.0;
/// Default memory budget: 2 GiB.
pub const DEFAULT_MEMORY_BUDGET: u64 = 2 << 30;
/// Default positions per density call.
pub const DEFAULT_BATCH: usize = 4096;

/// Sub-voxel refinement settings (see [`crate::refine`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefineConfig {
    /// Newton iterations at most.
    pub iterations: usize,
    /// Finite-difference step, in voxels.
    pub step: f64,
    /// Largest move in one iteration, in voxels (a trust region).
    pub max_step: f64,
    /// Points that end farther than this from their voxel centre (in voxels) found no ridge
    /// nearby and are dropped.
    pub max_shift: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            iterations: 6,
            step: 0.5,
            max_step: 1.0,
            max_shift: 4.0,
        }
    }
}

/// Every setting of an extraction. `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtractConfig {
    /// The detector.
    pub method: Method,
    /// Cells along the longest side of the bounds; cells are cubes.
    pub resolution: usize,
    /// [`Method::Threshold`]: keep voxels with density strictly above this.
    pub density_threshold: f32,
    /// Gradient methods: minimum (smoothed) density at a kept voxel.
    pub min_density: f32,
    /// Gradient methods: ridge-strength threshold (Canny: the high one) as a fraction of the
    /// grid's maximum strength.
    pub relative: f32,
    /// Canny: low threshold as a fraction of the high one.
    pub low_ratio: f32,
    /// Canny and LoG: Gaussian sigma in voxels.
    pub sigma: f32,
    /// Sub-voxel refinement; `None` outputs voxel centres.
    pub refine: Option<RefineConfig>,
    /// After refinement, drop points closer than this many voxels to a denser kept point;
    /// 0 disables thinning.
    pub thin: f64,
    /// Upper bound on working memory in bytes (slab buffers plus candidate points).
    pub memory_budget: u64,
    /// Positions per density call.
    pub batch: usize,
}

impl Default for ExtractConfig {
    fn default() -> Self {
        Self {
            method: Method::Threshold,
            resolution: DEFAULT_RESOLUTION,
            density_threshold: DEFAULT_DENSITY_THRESHOLD,
            min_density: DEFAULT_MIN_DENSITY,
            relative: DEFAULT_RELATIVE,
            low_ratio: DEFAULT_LOW_RATIO,
            sigma: DEFAULT_SIGMA,
            refine: Some(RefineConfig::default()),
            thin: 0.5,
            memory_budget: DEFAULT_MEMORY_BUDGET,
            batch: DEFAULT_BATCH,
        }
    }
}

impl ExtractConfig {
    /// The defaults with another method.
    pub fn with_method(method: Method) -> Self {
        Self {
            method,
            ..Self::default()
        }
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), PointsError> {
        let bad = |detail: String| Err(PointsError::InvalidConfig { detail });
        if !(4..=MAX_RESOLUTION).contains(&self.resolution) {
            return bad(format!(
                "resolution {} is outside 4..={MAX_RESOLUTION}",
                self.resolution
            ));
        }
        let unit = |name: &str, v: f32| -> Result<(), PointsError> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(PointsError::InvalidConfig {
                    detail: format!("{name} {v} is outside [0, 1]"),
                })
            }
        };
        unit("density threshold", self.density_threshold)?;
        unit("minimum density", self.min_density)?;
        unit("relative threshold", self.relative)?;
        unit("low ratio", self.low_ratio)?;
        if !(self.sigma.is_finite() && self.sigma > 0.0 && self.sigma <= 8.0) {
            return bad(format!("sigma {} voxels is outside (0, 8]", self.sigma));
        }
        if !(self.thin.is_finite() && self.thin >= 0.0) {
            return bad(format!(
                "thinning distance {} is not a non-negative number",
                self.thin
            ));
        }
        if self.batch == 0 {
            return bad("batch size 0".into());
        }
        if let Some(r) = &self.refine {
            let ok = |v: f64| v.is_finite() && v > 0.0;
            if r.iterations == 0 || !ok(r.step) || !ok(r.max_step) || !ok(r.max_shift) {
                return bad(format!(
                    "refinement settings {r:?} need positive finite values"
                ));
            }
        }
        Ok(())
    }
}

/// Largest accepted resolution (indices are stored as `u32`, and anything near this is
/// refused by the memory budget long before).
pub const MAX_RESOLUTION: usize = 1 << 16;

/// A regular grid of cubic cells over a box. Cell `(i, j, k)` has its centre at
/// `min + (i + 0.5, j + 0.5, k + 0.5) * cell`: samples are cell centres, never the box faces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Grid {
    /// The lower corner of cell (0, 0, 0).
    pub origin: [f64; 3],
    /// The side of a cell.
    pub cell: f64,
    /// Cells along x, y, z.
    pub dims: [usize; 3],
}

impl Grid {
    /// `resolution` cells along the longest side of `bounds`; the other sides get
    /// `ceil(extent / cell)` cells, so the grid covers the box (overhanging by less than a
    /// cell on the shorter sides).
    pub fn new(bounds: &Aabb, resolution: usize) -> Result<Self, PointsError> {
        let ext = bounds.extent();
        if (0..3).any(|a| ext[a].is_nan() || ext[a] <= 0.0) {
            return Err(PointsError::InvalidConfig {
                detail: format!(
                    "bounds {:?}..{:?} are flat; every side needs a positive length",
                    bounds.min.coords.as_slice(),
                    bounds.max.coords.as_slice()
                ),
            });
        }
        if !(4..=MAX_RESOLUTION).contains(&resolution) {
            return Err(PointsError::InvalidConfig {
                detail: format!("resolution {resolution} is outside 4..={MAX_RESOLUTION}"),
            });
        }
        let cell = ext.max() / resolution as f64;
        let mut dims = [0usize; 3];
        for a in 0..3 {
            // The 1e-9 keeps round-off from adding a cell on the longest side.
            dims[a] = ((ext[a] / cell - 1e-9).ceil() as usize).max(1);
        }
        Ok(Self {
            origin: [bounds.min.x, bounds.min.y, bounds.min.z],
            cell,
            dims,
        })
    }

    /// The centre of cell `(i, j, k)` (fractional indices allowed).
    pub fn centre(&self, i: f64, j: f64, k: f64) -> Point3<f64> {
        Point3::new(
            self.origin[0] + (i + 0.5) * self.cell,
            self.origin[1] + (j + 0.5) * self.cell,
            self.origin[2] + (k + 0.5) * self.cell,
        )
    }

    /// Total cells.
    pub fn cells(&self) -> u64 {
        self.dims.iter().map(|&d| d as u64).product()
    }

    /// Cells in one z-slab.
    pub fn slab_len(&self) -> usize {
        self.dims[0] * self.dims[1]
    }
}
