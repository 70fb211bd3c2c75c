//! Surface edges of a radiance field: 3D density-gradient edge detection (Jäger et al.
//! 2023, the second EdgeNeRF variant of `shared/seeds/001`), and the creases among them.
//!
//! A radiance field's density is a *step* at the object's surface, not a tube around an
//! edge, so these detectors look for large density gradients (the surface boundary) where
//! [`crate::extract`] looks for ridges. The density is voxelised as the opacity of one
//! voxel, `alpha = 1 - exp(-sigma * cell)`, which is bounded and does not depend on the
//! field's units. Every threshold is a fraction of the scene's own gradient scale (a high
//! quantile of the gradient magnitudes), so no scene needs its own numbers.
//!
//! - [`Method::Sobel`]: 3D Sobel gradient magnitude above the threshold (a shell about two
//!   voxels thick).
//! - [`Method::Canny`]: Gaussian smoothing, Sobel gradient, non-maximum suppression along
//!   the gradient (with a sub-voxel parabola), double threshold and 26-connected
//!   hysteresis.
//! - [`Method::Log`]: zero crossings of the Laplacian of the Gaussian-smoothed opacity where
//!   the gradient passes the threshold (sub-voxel by linear interpolation).
//!
//! Creases ([`SurfaceEdges::creases`]) are surface points whose neighbourhood holds normals
//! of two directions: the middle eigenvalue of the normals' second-moment matrix within a
//! few voxels (0 on a plane and on gently curved faces, 1/2 on a right-angled edge), kept
//! where it is locally largest.

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::{Matrix3, Point3, Vector3};
use nef_cloud::PointCloud;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::grid::gaussian_kernel;
use crate::{Grid, Method, PointsError};

/// Default fraction of the gradient scale a surface point needs (Canny: the high
/// threshold).
pub const DEFAULT_SURFACE_RELATIVE: f32 = 0.3;
/// Default quantile of the non-zero gradient magnitudes that sets the gradient scale.
pub const DEFAULT_SCALE_QUANTILE: f32 = 0.99;
/// Default neighbourhood radius of the crease measure, in voxels.
pub const DEFAULT_CREASE_RADIUS: f64 = 3.0;
/// Default smallest crease measure of a crease point (two equally weighted normals 33
/// degrees apart give 0.08).
pub const DEFAULT_CREASE_MIN: f32 = 0.08;

/// Settings of [`surface_edges`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurfaceConfig {
    /// Sobel, Canny or LoG ([`Method::Threshold`] is refused: a surface has no density
    /// level that means "edge").
    pub method: Method,
    /// Cells along the longest side of the bounds.
    pub resolution: usize,
    /// Canny and LoG: Gaussian sigma in voxels.
    pub sigma: f32,
    /// Gradient threshold as a fraction of the gradient scale (Canny: the high one).
    pub relative: f32,
    /// Canny: low threshold as a fraction of the high one.
    pub low_ratio: f32,
    /// Quantile of the non-zero gradient magnitudes taken as the scale.
    pub scale_quantile: f32,
    /// Crease measure: neighbourhood radius in voxels.
    pub crease_radius: f64,
    /// Crease measure: the smallest value of a crease point.
    pub crease_min: f32,
    /// Upper bound on working memory in bytes (the volume and its derived grids).
    pub memory_budget: u64,
}

impl SurfaceConfig {
    /// The defaults for `method`.
    pub fn with_method(method: Method) -> Self {
        Self {
            method,
            resolution: 192,
            sigma: 1.0,
            relative: DEFAULT_SURFACE_RELATIVE,
            low_ratio: crate::DEFAULT_LOW_RATIO,
            scale_quantile: DEFAULT_SCALE_QUANTILE,
            crease_radius: DEFAULT_CREASE_RADIUS,
            crease_min: DEFAULT_CREASE_MIN,
            memory_budget: crate::DEFAULT_MEMORY_BUDGET,
        }
    }

    /// Checks every setting.
    pub fn validate(&self) -> Result<(), PointsError> {
        let bad = |detail: String| Err(PointsError::InvalidConfig { detail });
        if self.method == Method::Threshold {
            return bad(
                "surface edges need a gradient method (sobel, canny or log), not threshold".into(),
            );
        }
        if !(4..=crate::MAX_RESOLUTION).contains(&self.resolution) {
            return bad(format!(
                "resolution {} is outside 4..=65536",
                self.resolution
            ));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0 && self.sigma <= 8.0) {
            return bad(format!("sigma {} must be in (0, 8] voxels", self.sigma));
        }
        if !(self.relative > 0.0 && self.relative <= 1.0) {
            return bad(format!(
                "relative threshold {} must be in (0, 1]",
                self.relative
            ));
        }
        if !(self.low_ratio > 0.0 && self.low_ratio <= 1.0) {
            return bad(format!("low ratio {} must be in (0, 1]", self.low_ratio));
        }
        if !(self.scale_quantile > 0.0 && self.scale_quantile <= 1.0) {
            return bad(format!(
                "scale quantile {} must be in (0, 1]",
                self.scale_quantile
            ));
        }
        if !(self.crease_radius.is_finite() && (1.0..=16.0).contains(&self.crease_radius)) {
            return bad(format!(
                "crease radius {} must be 1 to 16 voxels",
                self.crease_radius
            ));
        }
        if !(self.crease_min > 0.0 && self.crease_min <= 0.5) {
            return bad(format!(
                "crease minimum {} must be in (0, 0.5]",
                self.crease_min
            ));
        }
        Ok(())
    }

    /// Working memory of a run on `grid`, in bytes: the volume, its smoothed copy, the
    /// gradient magnitudes and the labels.
    pub fn memory_needed(&self, grid: &Grid) -> u64 {
        grid.cells() * (4 + 4 + 4 + 1)
    }

    /// [`PointsError::MemoryBudget`] when a run on `grid` would exceed the budget.
    pub fn check_memory(&self, grid: &Grid) -> Result<(), PointsError> {
        PointsError::check_budget(
            grid,
            self.method,
            self.memory_needed(grid),
            self.memory_budget,
        )
    }
}

impl Default for SurfaceConfig {
    fn default() -> Self {
        Self::with_method(Method::Canny)
    }
}

/// A batched density query: `density(positions, sigma)`.
pub type DensityQuery<'a> = &'a (dyn Fn(&[[f32; 3]], &mut [f32]) + Sync);

/// Opacity of each cell of a grid (x fastest, then y, then z).
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// The grid.
    pub grid: Grid,
    /// One value per cell, in \[0, 1\].
    pub values: Vec<f32>,
}

impl Volume {
    /// Evaluates `f` at every cell centre (non-finite values become 0, the rest are clamped
    /// to \[0, 1\]).
    pub fn from_fn(grid: Grid, f: impl Fn(Point3<f64>) -> f32 + Sync) -> Self {
        let [nx, ny, _] = grid.dims;
        let values = (0..grid.cells() as usize)
            .into_par_iter()
            .map(|v| {
                let (i, j, k) = (v % nx, v / nx % ny, v / (nx * ny));
                clamp01(f(grid.centre(i as f64, j as f64, k as f64)))
            })
            .collect();
        Self { grid, values }
    }

    /// The opacity of one voxel, `1 - exp(-sigma * cell)`, from a batched density query
    /// (`density(positions, sigma)`, positions in the grid's frame).
    pub fn from_density(grid: Grid, density: DensityQuery<'_>) -> Self {
        let [nx, ny, _] = grid.dims;
        let n = grid.cells() as usize;
        let mut values = vec![0f32; n];
        let cell = grid.cell as f32;
        values
            .par_chunks_mut(crate::DEFAULT_BATCH)
            .enumerate()
            .for_each(|(c, chunk)| {
                let pos: Vec<[f32; 3]> = (0..chunk.len())
                    .map(|t| {
                        let v = c * crate::DEFAULT_BATCH + t;
                        let p = grid.centre(
                            (v % nx) as f64,
                            (v / nx % ny) as f64,
                            (v / (nx * ny)) as f64,
                        );
                        [p.x as f32, p.y as f32, p.z as f32]
                    })
                    .collect();
                density(&pos, chunk);
                for s in chunk.iter_mut() {
                    *s = if s.is_finite() {
                        clamp01(1.0 - (-s.max(0.0) * cell).exp())
                    } else {
                        0.0
                    };
                }
            });
        Self { grid, values }
    }

    #[inline]
    fn at(&self, i: isize, j: isize, k: isize) -> f32 {
        let [nx, ny, nz] = self.grid.dims;
        let i = i.clamp(0, nx as isize - 1) as usize;
        let j = j.clamp(0, ny as isize - 1) as usize;
        let k = k.clamp(0, nz as isize - 1) as usize;
        self.values[(k * ny + j) * nx + i]
    }
}

fn clamp01(v: f32) -> f32 {
    if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// One surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Position in the grid's frame.
    pub position: Point3<f64>,
    /// Outward unit normal (`-grad alpha / |grad alpha|`).
    pub normal: Vector3<f64>,
    /// Gradient magnitude over the gradient scale.
    pub strength: f32,
    /// Crease measure in \[0, 1/2\] (see the module doc).
    pub crease: f32,
}

/// Counts and timings of [`surface_edges`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SurfaceStats {
    /// The detector.
    pub method: String,
    /// Cells along x, y, z.
    pub grid: [usize; 3],
    /// Cell side.
    pub cell: f64,
    /// The gradient scale (opacity per voxel) the thresholds are fractions of.
    pub gradient_scale: f32,
    /// Surface points.
    pub surface_points: usize,
    /// Crease points among them.
    pub crease_points: usize,
    /// Seconds detecting the surface.
    pub seconds_surface: f64,
    /// Seconds measuring creases.
    pub seconds_creases: f64,
}

/// What [`surface_edges`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceEdges {
    /// The surface points.
    pub points: Vec<SurfacePoint>,
    /// Indices into `points` of the crease points.
    pub creases: Vec<usize>,
    /// Counts and timings.
    pub stats: SurfaceStats,
}

impl SurfaceEdges {
    /// The surface points as a cloud with the properties `nx`, `ny`, `nz`, `strength` and
    /// `crease`.
    pub fn surface_cloud(&self) -> Result<PointCloud, PointsError> {
        cloud_of(self.points.iter())
    }

    /// The crease points as a cloud, with the same properties.
    pub fn crease_cloud(&self) -> Result<PointCloud, PointsError> {
        cloud_of(self.creases.iter().map(|&i| &self.points[i]))
    }

    /// The points `f` maps (into another frame, say), the creases among them, and the index
    /// in `self.points` of each point kept; `f` returns `None` for a point to drop.
    pub fn filter_map(
        &self,
        f: impl Fn(&SurfacePoint) -> Option<SurfacePoint>,
    ) -> (SurfaceEdges, Vec<usize>) {
        let mut kept = Vec::with_capacity(self.points.len());
        let mut new_index = vec![None; self.points.len()];
        let points = self
            .points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let q = f(p)?;
                new_index[i] = Some(kept.len());
                kept.push(i);
                Some(q)
            })
            .collect();
        let creases = self.creases.iter().filter_map(|&i| new_index[i]).collect();
        let stats = self.stats.clone();
        (
            SurfaceEdges {
                points,
                creases,
                stats,
            },
            kept,
        )
    }
}

fn cloud_of<'a>(pts: impl Iterator<Item = &'a SurfacePoint>) -> Result<PointCloud, PointsError> {
    let pts: Vec<&SurfacePoint> = pts.collect();
    let col = |f: &dyn Fn(&SurfacePoint) -> f64| pts.iter().map(|p| f(p)).collect::<Vec<f64>>();
    Ok(PointCloud::new(pts.iter().map(|p| p.position).collect())
        .with_property("nx", col(&|p| p.normal.x))?
        .with_property("ny", col(&|p| p.normal.y))?
        .with_property("nz", col(&|p| p.normal.z))?
        .with_property("strength", col(&|p| f64::from(p.strength)))?
        .with_property("crease", col(&|p| f64::from(p.crease)))?)
}

/// Sobel gradient of `v` at cell `(i, j, k)` in opacity per voxel (clamped borders).
fn sobel_gradient(v: &Volume, i: usize, j: usize, k: usize) -> [f32; 3] {
    let (i, j, k) = (i as isize, j as isize, k as isize);
    let mut g = [0f32; 3];
    for dz in -1..=1isize {
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                let w = |d: isize| if d == 0 { 2.0 } else { 1.0 };
                let val = v.at(i + dx, j + dy, k + dz);
                g[0] += dx as f32 * w(dy) * w(dz) * val;
                g[1] += dy as f32 * w(dx) * w(dz) * val;
                g[2] += dz as f32 * w(dx) * w(dy) * val;
            }
        }
    }
    g.map(|c| c / 32.0)
}

fn smoothed(v: &Volume, sigma: f32) -> Volume {
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as isize;
    let [nx, ny, nz] = v.grid.dims;
    let mut cur = v.values.clone();
    for axis in 0..3 {
        let src = cur;
        let stride = [1, nx, nx * ny][axis] as isize;
        let len = [nx, ny, nz][axis] as isize;
        cur = (0..src.len())
            .into_par_iter()
            .map(|c| {
                let pos = [c % nx, c / nx % ny, c / (nx * ny)][axis] as isize;
                let mut acc = 0.0;
                for (t, w) in k.iter().enumerate() {
                    let q = (pos + t as isize - r).clamp(0, len - 1);
                    acc += w * src[(c as isize + (q - pos) * stride) as usize];
                }
                acc
            })
            .collect();
    }
    Volume {
        grid: v.grid,
        values: cur,
    }
}

/// Trilinear interpolation of a per-cell scalar at fractional cell indices.
fn trilinear(values: &[f32], dims: [usize; 3], p: [f64; 3]) -> f32 {
    let mut base = [0usize; 3];
    let mut f = [0f32; 3];
    for a in 0..3 {
        let x = p[a].clamp(0.0, (dims[a] - 1) as f64);
        let i = (x.floor() as usize).min(dims[a].saturating_sub(2));
        base[a] = i;
        f[a] = (x - i as f64) as f32;
    }
    let mut acc = 0.0;
    for c in 0..8 {
        let o = [c & 1, c >> 1 & 1, c >> 2];
        let idx: [usize; 3] = std::array::from_fn(|a| (base[a] + o[a]).min(dims[a] - 1));
        let w: f32 = (0..3)
            .map(|a| if o[a] == 1 { f[a] } else { 1.0 - f[a] })
            .product();
        acc += w * values[(idx[2] * dims[1] + idx[1]) * dims[0] + idx[0]];
    }
    acc
}

/// Detects the surface points of `volume` and the creases among them.
///
/// # Errors
/// [`PointsError::InvalidConfig`] for bad settings, [`PointsError::MemoryBudget`] (before
/// allocating) when the grids would exceed the budget, [`PointsError::NoPoints`] when the
/// volume has no gradient or nothing passes the threshold.
pub fn surface_edges(volume: &Volume, cfg: &SurfaceConfig) -> Result<SurfaceEdges, PointsError> {
    cfg.validate()?;
    let grid = volume.grid;
    cfg.check_memory(&grid)?;
    let t0 = Instant::now();
    let [nx, ny, _] = grid.dims;
    let base = if cfg.method == Method::Sobel {
        None
    } else {
        Some(smoothed(volume, cfg.sigma))
    };
    let vol = base.as_ref().unwrap_or(volume);
    let coords = |c: usize| (c % nx, c / nx % ny, c / (nx * ny));
    let grads: Vec<[f32; 3]> = (0..vol.values.len())
        .into_par_iter()
        .map(|c| {
            let (i, j, k) = coords(c);
            sobel_gradient(vol, i, j, k)
        })
        .collect();
    let mag: Vec<f32> = grads
        .par_iter()
        .map(|g| (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt())
        .collect();
    let mut nonzero: Vec<f32> = mag.iter().copied().filter(|&m| m > 1e-4).collect();
    if nonzero.is_empty() {
        return Err(PointsError::NoPoints {
            method: cfg.method.name().into(),
            detail: "the density has no gradient anywhere in the bounds (empty or uniform)".into(),
        });
    }
    let q = ((nonzero.len() - 1) as f64 * f64::from(cfg.scale_quantile)).round() as usize;
    let (_, &mut scale, _) = nonzero.select_nth_unstable_by(q, f32::total_cmp);
    drop(nonzero);
    let high = cfg.relative * scale;
    let low = high * cfg.low_ratio;

    let point_at = |c: usize, offset: [f64; 3]| -> SurfacePoint {
        let (i, j, k) = coords(c);
        let g = grads[c];
        let n = -Vector3::new(f64::from(g[0]), f64::from(g[1]), f64::from(g[2]));
        SurfacePoint {
            position: grid.centre(
                i as f64 + offset[0],
                j as f64 + offset[1],
                k as f64 + offset[2],
            ),
            normal: n.try_normalize(1e-12).unwrap_or_else(Vector3::z),
            strength: mag[c] / scale,
            crease: 0.0,
        }
    };

    let mut points: Vec<SurfacePoint> = match cfg.method {
        Method::Threshold => unreachable!("refused by validate"),
        Method::Sobel => (0..mag.len())
            .into_par_iter()
            .filter(|&c| mag[c] >= high)
            .map(|c| point_at(c, [0.0; 3]))
            .collect(),
        Method::Canny => {
            // Non-maximum suppression along the gradient; sub-voxel parabola through the
            // three magnitudes.
            let dims = grid.dims;
            let kept: Vec<(usize, f64)> = (0..mag.len())
                .into_par_iter()
                .filter(|&c| mag[c] >= low)
                .filter_map(|c| {
                    let (i, j, k) = coords(c);
                    let g = grads[c];
                    let d = [g[0] / mag[c], g[1] / mag[c], g[2] / mag[c]].map(f64::from);
                    let at = |s: f64| {
                        trilinear(
                            &mag,
                            dims,
                            [
                                i as f64 + s * d[0],
                                j as f64 + s * d[1],
                                k as f64 + s * d[2],
                            ],
                        )
                    };
                    let (m0, mp, mm) = (mag[c], at(1.0), at(-1.0));
                    if m0 < mp || m0 <= mm {
                        return None;
                    }
                    let den = f64::from(mm) - 2.0 * f64::from(m0) + f64::from(mp);
                    let t = if den < 0.0 {
                        (0.5 * (f64::from(mm) - f64::from(mp)) / den).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    };
                    Some((c, t))
                })
                .collect();
            // Double threshold and 26-connected hysteresis over the suppressed voxels.
            let mut label = vec![0u8; mag.len()];
            let mut stack = Vec::new();
            for &(c, _) in &kept {
                label[c] = 1;
                if mag[c] >= high {
                    label[c] = 2;
                    stack.push(c);
                }
            }
            while let Some(c) = stack.pop() {
                let (i, j, k) = coords(c);
                for dz in -1..=1isize {
                    for dy in -1..=1isize {
                        for dx in -1..=1isize {
                            let (a, b, e) = (i as isize + dx, j as isize + dy, k as isize + dz);
                            if a < 0
                                || b < 0
                                || e < 0
                                || a >= dims[0] as isize
                                || b >= dims[1] as isize
                                || e >= dims[2] as isize
                            {
                                continue;
                            }
                            let u = ((e as usize * dims[1]) + b as usize) * dims[0] + a as usize;
                            if label[u] == 1 {
                                label[u] = 2;
                                stack.push(u);
                            }
                        }
                    }
                }
            }
            kept.into_iter()
                .filter(|&(c, _)| label[c] == 2)
                .map(|(c, t)| {
                    let g = grads[c];
                    let d = [g[0] / mag[c], g[1] / mag[c], g[2] / mag[c]].map(f64::from);
                    point_at(c, d.map(|x| x * t))
                })
                .collect()
        }
        Method::Log => {
            let dims = grid.dims;
            let lap: Vec<f32> = (0..vol.values.len())
                .into_par_iter()
                .map(|c| {
                    let (i, j, k) = coords(c);
                    let (i, j, k) = (i as isize, j as isize, k as isize);
                    let v = vol.at(i, j, k);
                    vol.at(i + 1, j, k)
                        + vol.at(i - 1, j, k)
                        + vol.at(i, j + 1, k)
                        + vol.at(i, j - 1, k)
                        + vol.at(i, j, k + 1)
                        + vol.at(i, j, k - 1)
                        - 6.0 * v
                })
                .collect();
            (0..mag.len())
                .into_par_iter()
                .filter(|&c| mag[c] >= high)
                .filter_map(|c| {
                    let (i, j, k) = coords(c);
                    let ijk = [i, j, k];
                    let stride = [1, dims[0], dims[0] * dims[1]];
                    let g = grads[c];
                    // The crossing along the axis best aligned with the gradient, on the
                    // side of the voxel nearer to zero.
                    let mut best: Option<(f32, [f64; 3])> = None;
                    for a in 0..3 {
                        for s in [-1isize, 1] {
                            let q = ijk[a] as isize + s;
                            if q < 0 || q >= dims[a] as isize {
                                continue;
                            }
                            let u = (c as isize + s * stride[a] as isize) as usize;
                            let (l0, l1) = (lap[c], lap[u]);
                            if l0 * l1 < 0.0 && l0.abs() <= l1.abs() {
                                let t = f64::from(l0 / (l0 - l1)) * s as f64;
                                let mut off = [0.0; 3];
                                off[a] = t;
                                if best.is_none_or(|(w, _)| g[a].abs() > w) {
                                    best = Some((g[a].abs(), off));
                                }
                            }
                        }
                    }
                    best.map(|(_, off)| point_at(c, off))
                })
                .collect()
        }
    };
    if points.is_empty() {
        return Err(PointsError::NoPoints {
            method: cfg.method.name().into(),
            detail: format!(
                "no gradient above {:.4} (relative {} of the scale {scale:.4})",
                high, cfg.relative
            ),
        });
    }
    let seconds_surface = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let creases = mark_creases(&mut points, grid.cell * cfg.crease_radius, cfg.crease_min);
    let stats = SurfaceStats {
        method: cfg.method.name().into(),
        grid: grid.dims,
        cell: grid.cell,
        gradient_scale: scale,
        surface_points: points.len(),
        crease_points: creases.len(),
        seconds_surface,
        seconds_creases: t1.elapsed().as_secs_f64(),
    };
    Ok(SurfaceEdges {
        points,
        creases,
        stats,
    })
}

/// Sets each point's crease measure from the normals within `radius` and returns the points
/// whose measure is at least `min` and within 10 % of the largest within `radius / 2` (the
/// crest of the band a crease leaves).
fn mark_creases(points: &mut [SurfacePoint], radius: f64, min: f32) -> Vec<usize> {
    let key = |p: &Point3<f64>| {
        [
            (p.x / radius).floor() as i64,
            (p.y / radius).floor() as i64,
            (p.z / radius).floor() as i64,
        ]
    };
    let mut cells: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        cells.entry(key(&p.position)).or_default().push(i);
    }
    let neighbours = |p: &Point3<f64>, r: f64, f: &mut dyn FnMut(usize)| {
        let c = key(p);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(list) = cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &j in list {
                            if (points[j].position - p).norm_squared() <= r * r {
                                f(j);
                            }
                        }
                    }
                }
            }
        }
    };
    let measure: Vec<f32> = points
        .par_iter()
        .map(|p| {
            let mut m = Matrix3::<f64>::zeros();
            let mut n = 0usize;
            neighbours(&p.position, radius, &mut |j| {
                let q = points[j].normal;
                m += q * q.transpose();
                n += 1;
            });
            let mut e: Vec<f64> = m.symmetric_eigen().eigenvalues.iter().copied().collect();
            e.sort_by(f64::total_cmp);
            (e[1] / n.max(1) as f64) as f32
        })
        .collect();
    let kept = (0..points.len())
        .into_par_iter()
        .filter(|&i| {
            if measure[i] < min {
                return false;
            }
            let mut top = 0f32;
            neighbours(&points[i].position, radius * 0.5, &mut |j| {
                top = top.max(measure[j])
            });
            measure[i] >= 0.9 * top
        })
        .collect();
    for (p, &m) in points.iter_mut().zip(&measure) {
        p.crease = m;
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use nef_geometry::Aabb;

    /// A box `[0.3, 0.7] x [0.35, 0.65] x [0.4, 0.6]` with a soft boundary of width `w`.
    fn box_volume(res: usize, w: f64) -> Volume {
        let grid = Grid::new(&Aabb::cube(0.0, 1.0).unwrap(), res).unwrap();
        let (lo, hi) = ([0.3, 0.35, 0.4], [0.7, 0.65, 0.6]);
        Volume::from_fn(grid, move |p| {
            let d = (0..3)
                .map(|a| (lo[a] - p[a]).max(p[a] - hi[a]))
                .fold(f64::NEG_INFINITY, f64::max);
            (1.0 / (1.0 + (d / w).exp())) as f32
        })
    }

    /// Distance of `p` to the box's surface and to its nearest edge.
    fn box_distances(p: &Point3<f64>) -> (f64, f64) {
        let (lo, hi) = ([0.3, 0.35, 0.4], [0.7, 0.65, 0.6]);
        let out: Vec<f64> = (0..3).map(|a| (lo[a] - p[a]).max(p[a] - hi[a])).collect();
        let inside = out.iter().all(|&d| d <= 0.0);
        let surf = if inside {
            -out.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        } else {
            out.iter().map(|d| d.max(0.0).powi(2)).sum::<f64>().sqrt()
        };
        // Nearest edge: the two axes closest to a face are on their faces.
        let mut gaps: Vec<f64> = (0..3)
            .map(|a| (p[a] - lo[a]).abs().min((p[a] - hi[a]).abs()))
            .collect();
        gaps.sort_by(f64::total_cmp);
        (surf, (gaps[0].powi(2) + gaps[1].powi(2)).sqrt())
    }

    #[test]
    fn every_method_finds_the_surface_of_a_box() {
        let vol = box_volume(64, 0.004);
        for method in [Method::Sobel, Method::Canny, Method::Log] {
            let out = surface_edges(&vol, &SurfaceConfig::with_method(method)).unwrap();
            let cell = vol.grid.cell;
            let tol = if method == Method::Sobel {
                1.5 * cell
            } else {
                0.5 * cell
            };
            let far = out
                .points
                .iter()
                .filter(|p| {
                    // Smoothing rounds the box's edges; the faces must be exact.
                    let (surf, edge) = box_distances(&p.position);
                    surf > tol && edge > 2.0 * cell
                })
                .count();
            assert!(
                far * 100 <= out.points.len(),
                "{method}: {far} of {} off the surface",
                out.points.len()
            );
            // The faces are covered: 2 (0.4*0.3 + 0.4*0.2 + 0.3*0.2) = 0.52 of area, a point
            // per cell^2 at least.
            let area_cells = 0.52 / (cell * cell);
            assert!(
                out.points.len() as f64 > 0.8 * area_cells,
                "{method}: {}",
                out.points.len()
            );
            // Normals point outwards.
            let outward = out
                .points
                .iter()
                .filter(|p| (p.position - Point3::new(0.5, 0.5, 0.5)).dot(&p.normal) > 0.0)
                .count();
            assert!(outward * 100 >= 99 * out.points.len(), "{method}");
        }
    }

    #[test]
    fn canny_creases_are_the_twelve_edges_of_a_box() {
        let vol = box_volume(64, 0.004);
        let out = surface_edges(&vol, &SurfaceConfig::with_method(Method::Canny)).unwrap();
        let cell = vol.grid.cell;
        assert!(!out.creases.is_empty());
        let creases: Vec<Point3<f64>> = out
            .creases
            .iter()
            .map(|&i| out.points[i].position)
            .collect();
        let off = creases
            .iter()
            .filter(|p| box_distances(p).1 > 2.0 * cell)
            .count();
        assert!(
            off * 50 <= creases.len(),
            "{off} of {} crease points off the edges",
            creases.len()
        );
        // Every edge is covered: sample each of the 12 edges every 2 cells.
        let (lo, hi) = ([0.3, 0.35, 0.4], [0.7, 0.65, 0.6]);
        let mut missed = 0;
        let mut total = 0;
        for a in 0..3 {
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            for &vb in &[lo[b], hi[b]] {
                for &vc in &[lo[c], hi[c]] {
                    let steps = ((hi[a] - lo[a]) / (2.0 * cell)) as usize;
                    // Leave the corners out (three faces meet there).
                    for s in 1..steps {
                        let mut q = [0.0; 3];
                        q[a] = lo[a] + s as f64 * 2.0 * cell;
                        q[b] = vb;
                        q[c] = vc;
                        let q = Point3::from(q);
                        total += 1;
                        if !creases.iter().any(|p| (p - q).norm() < 2.0 * cell) {
                            missed += 1;
                        }
                    }
                }
            }
        }
        assert!(
            missed * 20 <= total,
            "{missed} of {total} edge samples without a crease point"
        );
        // Faces are not creases: the crease measure at the face centres is small.
        let flat = out
            .points
            .iter()
            .filter(|p| box_distances(&p.position).1 > 5.0 * cell)
            .map(|p| p.crease)
            .fold(0f32, f32::max);
        assert!(flat < 0.02, "largest crease measure on a face: {flat}");
    }

    #[test]
    fn a_sphere_has_no_creases() {
        let grid = Grid::new(&Aabb::cube(0.0, 1.0).unwrap(), 64).unwrap();
        let vol = Volume::from_fn(grid, |p| {
            let d = (p - Point3::new(0.5, 0.5, 0.5)).norm() - 0.3;
            (1.0 / (1.0 + (d / 0.004).exp())) as f32
        });
        let out = surface_edges(&vol, &SurfaceConfig::with_method(Method::Canny)).unwrap();
        assert!(out.points.len() > 1000);
        assert!(
            out.creases.is_empty(),
            "{} crease points on a sphere",
            out.creases.len()
        );
    }

    #[test]
    fn densities_become_opacities_and_empty_volumes_are_an_error() {
        let grid = Grid::new(&Aabb::cube(0.0, 1.0).unwrap(), 8).unwrap();
        let vol = Volume::from_density(grid, &|pos, out| {
            for (p, o) in pos.iter().zip(out.iter_mut()) {
                *o = if p[0] < 0.5 { f32::NAN } else { 8.0 };
            }
        });
        let expect = 1.0 - (-8.0 * grid.cell as f32).exp();
        for (v, c) in vol.values.iter().enumerate() {
            let want = if v % 8 < 4 { 0.0 } else { expect };
            assert!((c - want).abs() < 1e-6);
        }
        let empty = Volume::from_fn(grid, |_| 0.0);
        let e = surface_edges(&empty, &SurfaceConfig::default()).unwrap_err();
        assert!(matches!(e, PointsError::NoPoints { .. }), "{e}");
        let mut cfg = SurfaceConfig::with_method(Method::Threshold);
        assert!(cfg.validate().is_err());
        cfg.method = Method::Canny;
        cfg.memory_budget = 10;
        assert!(matches!(
            surface_edges(&vol, &cfg),
            Err(PointsError::MemoryBudget { .. })
        ));
    }
}
