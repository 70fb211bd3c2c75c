//! The slab sweep: density grid -> candidate voxels -> thresholds -> points.

use std::collections::{BTreeMap, HashMap};
use std::time::Instant;

use nef_cloud::PointCloud;
use nef_field::EdgeDensity;
use nef_geometry::{Aabb, Point3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::grid::{eval_slab, gaussian_kernel, smooth_xy, smooth_z};
use crate::refine::{densities_at, refine_points, thin_by_priority};
use crate::stencil::{Neighbourhood, ridge_test};
use crate::{ExtractConfig, Grid, Method, PointsError};

/// A voxel that passed the per-voxel test; thresholds relative to the scene come later.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    idx: [u32; 3],
    strength: f32,
}

/// Counts and timings of one extraction.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExtractStats {
    /// The detector.
    pub method: String,
    /// Cells along x, y, z.
    pub grid: [usize; 3],
    /// Cell size (world units).
    pub cell: f64,
    /// Density queries on the grid.
    pub grid_queries: u64,
    /// Voxels that passed the per-voxel test (threshold, or ridge test and density floor).
    pub candidates: usize,
    /// Voxels left after the scene-relative thresholds (and Canny's hysteresis).
    pub detected: usize,
    /// Points dropped by refinement (they found no ridge within the allowed shift).
    pub dropped_by_refinement: usize,
    /// Points removed by thinning.
    pub removed_by_thinning: usize,
    /// Points returned.
    pub points: usize,
    /// Largest density on the grid.
    pub max_density: f32,
    /// Largest ridge strength among the candidates (the detector's own response).
    pub max_strength: f32,
    /// The absolute strength threshold the relative one became (Canny: the high one).
    pub strength_threshold: f32,
    /// Seconds spent on the grid sweep.
    pub seconds_grid: f64,
    /// Seconds spent on refinement, thinning and final densities.
    pub seconds_refine: f64,
}

/// The result of [`extract`]: the points (world frame, property `"density"`) and stats.
#[derive(Debug, Clone)]
pub struct Extraction {
    /// The edge points with their density.
    pub cloud: PointCloud,
    /// What happened.
    pub stats: ExtractStats,
}

/// Slabs the sweep keeps alive, for the memory estimate.
fn slabs_kept(method: Method, radius: usize) -> usize {
    match method {
        Method::Threshold => 1,
        Method::Sobel => 4,
        // xy-smoothed ring, the raw slab and scratch, and three smoothed slabs.
        Method::Canny | Method::Log => (2 * radius + 1) + 2 + 4,
    }
}

/// Bytes kept per candidate (Canny adds a hash map for the hysteresis).
fn candidate_bytes(method: Method) -> u64 {
    let base = std::mem::size_of::<Candidate>() as u64;
    if method == Method::Canny {
        base * 3
    } else {
        base
    }
}

/// Working-memory estimate of a sweep, in bytes, before any candidate is found.
pub fn estimate_memory(grid: &Grid, cfg: &ExtractConfig) -> u64 {
    let radius = gaussian_kernel(cfg.sigma).len() / 2;
    let slab = grid.slab_len() as u64 * 4;
    let threads = rayon::current_num_threads() as u64;
    slabs_kept(cfg.method, radius) as u64 * slab + threads * cfg.batch as u64 * 16
}

/// Extracts edge points from `field` over `bounds`.
///
/// `progress`, when given, is called after each density slab with `(done, total)`.
///
/// # Errors
/// [`PointsError::InvalidConfig`] for out-of-range settings or flat bounds;
/// [`PointsError::MemoryBudget`] (before allocating) when the slab buffers would exceed
/// `cfg.memory_budget`; [`PointsError::TooManyPoints`] when the candidates outgrow it;
/// [`PointsError::NoPoints`] when nothing passes the detector.
pub fn extract(
    field: &dyn EdgeDensity,
    bounds: &Aabb,
    cfg: &ExtractConfig,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Result<Extraction, PointsError> {
    cfg.validate()?;
    let grid = Grid::new(bounds, cfg.resolution)?;
    let need = estimate_memory(&grid, cfg);
    PointsError::check_budget(&grid, cfg.method, need, cfg.memory_budget)?;
    let t0 = Instant::now();
    let mut sweep = Sweep::new(field, grid, cfg, progress);
    let candidates = sweep.run(need)?;
    let max_density = sweep.max_density;
    let seconds_grid = t0.elapsed().as_secs_f64();

    let mut stats = ExtractStats {
        method: cfg.method.name().into(),
        grid: grid.dims,
        cell: grid.cell,
        grid_queries: grid.cells(),
        candidates: candidates.len(),
        max_density,
        seconds_grid,
        ..Default::default()
    };
    stats.max_strength = candidates.iter().map(|c| c.strength).fold(0.0, f32::max);
    let detected = select(&candidates, cfg, &grid, &mut stats);
    stats.detected = detected.len();
    if detected.is_empty() {
        return Err(PointsError::NoPoints {
            method: cfg.method.name().into(),
            detail: no_points_detail(cfg, &stats),
        });
    }

    let t1 = Instant::now();
    let mut points: Vec<Point3<f64>> = detected
        .iter()
        .map(|c| {
            grid.centre(
                f64::from(c.idx[0]),
                f64::from(c.idx[1]),
                f64::from(c.idx[2]),
            )
        })
        .collect();
    if let Some(r) = &cfg.refine {
        let ok = refine_points(field, &mut points, grid.cell, r, cfg.batch);
        let before = points.len();
        points = points
            .into_iter()
            .zip(ok)
            .filter_map(|(p, ok)| ok.then_some(p))
            .collect();
        stats.dropped_by_refinement = before - points.len();
    }
    let mut density = densities_at(field, &points, cfg.batch);
    if cfg.thin > 0.0 {
        let keep = thin_by_priority(&points, &density, cfg.thin * grid.cell);
        stats.removed_by_thinning = points.len() - keep.len();
        points = keep.iter().map(|&i| points[i]).collect();
        density = keep.iter().map(|&i| density[i]).collect();
    }
    stats.seconds_refine = t1.elapsed().as_secs_f64();
    stats.points = points.len();
    if points.is_empty() {
        return Err(PointsError::NoPoints {
            method: cfg.method.name().into(),
            detail: format!(
                "all {} detected voxels were dropped by refinement (no ridge within {} voxels); try --no-refine",
                stats.detected,
                cfg.refine.map_or(0.0, |r| r.max_shift)
            ),
        });
    }
    let cloud = PointCloud::new(points)
        .with_property("density", density.into_iter().map(f64::from).collect())?;
    Ok(Extraction { cloud, stats })
}

fn no_points_detail(cfg: &ExtractConfig, s: &ExtractStats) -> String {
    match cfg.method {
        Method::Threshold => format!(
            "the largest density on the grid is {:.4}, not above the threshold {}",
            s.max_density, cfg.density_threshold
        ),
        _ if s.candidates == 0 => format!(
            "no voxel is a density ridge with density >= {} (largest density on the grid {:.4})",
            cfg.min_density, s.max_density
        ),
        _ => format!(
            "{} ridge voxels, none above the strength threshold {:.4e}",
            s.candidates, s.strength_threshold
        ),
    }
}

/// Applies the scene-relative thresholds (and hysteresis), keeping sweep order.
fn select(
    cands: &[Candidate],
    cfg: &ExtractConfig,
    grid: &Grid,
    stats: &mut ExtractStats,
) -> Vec<Candidate> {
    match cfg.method {
        Method::Threshold => cands.to_vec(),
        Method::Sobel | Method::Log => {
            let thr = cfg.relative * stats.max_strength;
            stats.strength_threshold = thr;
            cands
                .iter()
                .filter(|c| c.strength >= thr)
                .copied()
                .collect()
        }
        Method::Canny => {
            let high = cfg.relative * stats.max_strength;
            let low = cfg.low_ratio * high;
            stats.strength_threshold = high;
            hysteresis(cands, grid, low, high)
        }
    }
}

/// Canny's double threshold: voxels above `high` seed, and voxels above `low` that are
/// 26-connected to a seed through voxels above `low` join.
fn hysteresis(cands: &[Candidate], grid: &Grid, low: f32, high: f32) -> Vec<Candidate> {
    let [nx, ny, _] = grid.dims;
    let key =
        |i: [u32; 3]| (u64::from(i[2]) * ny as u64 + u64::from(i[1])) * nx as u64 + u64::from(i[0]);
    let weak: HashMap<u64, usize> = cands
        .iter()
        .enumerate()
        .filter(|(_, c)| c.strength >= low)
        .map(|(n, c)| (key(c.idx), n))
        .collect();
    let mut keep = vec![false; cands.len()];
    let mut stack: Vec<usize> = Vec::new();
    for (n, c) in cands.iter().enumerate() {
        if c.strength >= high && !keep[n] {
            keep[n] = true;
            stack.push(n);
            while let Some(m) = stack.pop() {
                let [i, j, k] = cands[m].idx.map(i64::from);
                for dz in -1..=1 {
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            let (a, b, c) = (i + dx, j + dy, k + dz);
                            if a < 0 || b < 0 || c < 0 {
                                continue;
                            }
                            if let Some(&q) = weak.get(&key([a as u32, b as u32, c as u32]))
                                && !keep[q]
                            {
                                keep[q] = true;
                                stack.push(q);
                            }
                        }
                    }
                }
            }
        }
    }
    cands
        .iter()
        .zip(keep)
        .filter_map(|(c, k)| k.then_some(*c))
        .collect()
}

/// The streaming state: only the slabs the filters need are alive.
struct Sweep<'a> {
    field: &'a dyn EdgeDensity,
    grid: Grid,
    cfg: &'a ExtractConfig,
    progress: Option<&'a (dyn Fn(usize, usize) + Sync)>,
    kernel: Vec<f32>,
    /// Raw slabs (xy-smoothed ones for the smoothing methods), by z index.
    xy: BTreeMap<usize, Vec<f32>>,
    /// The slabs the ridge test reads (raw for Sobel, fully smoothed for Canny and LoG).
    smooth: BTreeMap<usize, Vec<f32>>,
    /// Recycled buffers.
    pool: Vec<Vec<f32>>,
    evaluated: usize,
    max_density: f32,
}

impl<'a> Sweep<'a> {
    fn new(
        field: &'a dyn EdgeDensity,
        grid: Grid,
        cfg: &'a ExtractConfig,
        progress: Option<&'a (dyn Fn(usize, usize) + Sync)>,
    ) -> Self {
        let kernel = if cfg.method.smooths() {
            gaussian_kernel(cfg.sigma)
        } else {
            vec![1.0]
        };
        Self {
            field,
            grid,
            cfg,
            progress,
            kernel,
            xy: BTreeMap::new(),
            smooth: BTreeMap::new(),
            pool: Vec::new(),
            evaluated: 0,
            max_density: 0.0,
        }
    }

    fn buffer(&mut self) -> Vec<f32> {
        self.pool
            .pop()
            .unwrap_or_else(|| vec![0.0; self.grid.slab_len()])
    }

    /// Evaluates raw slab `m` (slabs are requested in increasing order, each once).
    fn raw(&mut self, m: usize) -> Vec<f32> {
        let mut buf = self.buffer();
        eval_slab(self.field, &self.grid, m, self.cfg.batch, &mut buf);
        self.max_density = buf.iter().copied().fold(self.max_density, f32::max);
        self.evaluated += 1;
        if let Some(p) = self.progress {
            p(self.evaluated, self.grid.dims[2]);
        }
        buf
    }

    fn ensure_xy(&mut self, m: usize) {
        if self.xy.contains_key(&m) {
            return;
        }
        let raw = self.raw(m);
        let slab = if self.cfg.method.smooths() {
            let (mut dst, mut tmp) = (self.buffer(), self.buffer());
            let [nx, ny, _] = self.grid.dims;
            smooth_xy(&raw, &mut dst, &mut tmp, nx, ny, &self.kernel);
            self.pool.push(raw);
            self.pool.push(tmp);
            dst
        } else {
            raw
        };
        self.xy.insert(m, slab);
    }

    fn ensure_smooth(&mut self, m: usize) {
        if self.smooth.contains_key(&m) {
            return;
        }
        let nz = self.grid.dims[2] as isize;
        let r = (self.kernel.len() / 2) as isize;
        let clamp = |d: isize| (m as isize + d).clamp(0, nz - 1) as usize;
        for d in -r..=r {
            self.ensure_xy(clamp(d));
        }
        let out = if self.cfg.method.smooths() {
            let mut dst = self.buffer();
            let slabs: Vec<&[f32]> = (-r..=r)
                .filter_map(|d| self.xy.get(&clamp(d)).map(Vec::as_slice))
                .collect();
            smooth_z(&slabs, &self.kernel, &mut dst, self.cfg.batch);
            dst
        } else {
            // Sobel reads the raw slab itself: move it over, no copy.
            match self.xy.remove(&m) {
                Some(s) => s,
                None => vec![0.0; self.grid.slab_len()],
            }
        };
        self.smooth.insert(m, out);
    }

    fn evict(&mut self, below_xy: usize, below_smooth: usize) {
        while let Some(e) = self.xy.first_entry() {
            if *e.key() >= below_xy {
                break;
            }
            self.pool.push(e.remove());
        }
        while let Some(e) = self.smooth.first_entry() {
            if *e.key() >= below_smooth {
                break;
            }
            self.pool.push(e.remove());
        }
    }

    fn run(&mut self, slab_bytes: u64) -> Result<Vec<Candidate>, PointsError> {
        let [nx, ny, nz] = self.grid.dims;
        let mut out = Vec::new();
        let per = candidate_bytes(self.cfg.method);
        for k in 0..nz {
            let found = if self.cfg.method == Method::Threshold {
                let slab = self.raw(k);
                let thr = self.cfg.density_threshold;
                let found: Vec<Candidate> = slab
                    .par_chunks(nx)
                    .enumerate()
                    .flat_map_iter(|(j, row)| {
                        row.iter()
                            .enumerate()
                            .filter(|(_, v)| **v > thr)
                            .map(move |(i, v)| Candidate {
                                idx: [i as u32, j as u32, k as u32],
                                strength: *v,
                            })
                    })
                    .collect();
                self.pool.push(slab);
                found
            } else {
                let lo = k.saturating_sub(1);
                let hi = (k + 1).min(nz - 1);
                for m in lo..=hi {
                    self.ensure_smooth(m);
                }
                let (a, b, c) = (
                    self.smooth.get(&lo),
                    self.smooth.get(&k),
                    self.smooth.get(&hi),
                );
                // The density floor applies to the field the detector works on (`b`):
                // smoothing attenuates floaters (thin blobs and sheets of a trained field)
                // more than tubes.
                let found = match (a, b, c) {
                    (Some(a), Some(b), Some(c)) => {
                        ridge_candidates([a, b, c], b, k, nx, ny, self.cfg)
                    }
                    _ => Vec::new(),
                };
                let r = self.kernel.len() / 2;
                self.evict((k + 2).saturating_sub(r), k);
                found
            };
            out.extend(found);
            let need = slab_bytes + out.capacity() as u64 * per;
            if need > self.cfg.memory_budget {
                return Err(PointsError::TooManyPoints {
                    count: out.len(),
                    needed_mib: need.div_ceil(1 << 20),
                    budget_mib: self.cfg.memory_budget >> 20,
                });
            }
        }
        Ok(out)
    }
}

/// The ridge test over slab `k` (`s[1]`), with its neighbours `s[0]` and `s[2]`; voxels
/// whose density in `floor_slab` (slab `k` itself) is below the floor are skipped.
fn ridge_candidates(
    s: [&Vec<f32>; 3],
    floor_slab: &[f32],
    k: usize,
    nx: usize,
    ny: usize,
    cfg: &ExtractConfig,
) -> Vec<Candidate> {
    let floor = cfg.min_density;
    let log = cfg.method == Method::Log;
    (0..ny)
        .into_par_iter()
        .flat_map_iter(|j| {
            let mut found = Vec::new();
            let mut n: Neighbourhood = [0.0; 27];
            for i in 0..nx {
                if floor_slab[j * nx + i] < floor {
                    continue; // background: most of the grid, skipped before any derivative
                }
                for (dz, slab) in s.iter().enumerate() {
                    for dy in 0..3 {
                        let jj = (j + dy).saturating_sub(1).min(ny - 1);
                        for dx in 0..3 {
                            let ii = (i + dx).saturating_sub(1).min(nx - 1);
                            n[dz * 9 + dy * 3 + dx] = slab[jj * nx + ii];
                        }
                    }
                }
                if let Some(r) = ridge_test(&n) {
                    let strength = if log { r.neg_laplacian } else { r.curvature };
                    if strength > 0.0 {
                        found.push(Candidate {
                            idx: [i as u32, j as u32, k as u32],
                            strength: strength as f32,
                        });
                    }
                }
            }
            found
        })
        .collect()
}
