//! Where along a ray to evaluate the field: the [`Sampler`] seam, plain stratified sampling,
//! and an occupancy grid that skips empty space.

use nef_data::Scene;
use nef_field::EdgeDensity;
use nef_geometry::{Aabb, Point3};
use rand::Rng;
use rand_pcg::Pcg32;
use rayon::prelude::*;

use crate::model::LAST_DELTA;

/// A ray clipped to the scene box: `origin + t dir` for `t` in `[t0, t1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RaySegment {
    /// Ray origin (world).
    pub origin: [f32; 3],
    /// Unit direction.
    pub dir: [f32; 3],
    /// Entry distance.
    pub t0: f32,
    /// Exit distance.
    pub t1: f32,
}

impl RaySegment {
    /// The point at distance `t`.
    #[inline]
    pub fn at(&self, t: f32) -> [f32; 3] {
        std::array::from_fn(|a| self.origin[a] + t * self.dir[a])
    }
}

/// Chooses sample distances along a ray. Implementations: [`StratifiedSampler`] (the
/// reference's uniform bins), [`OccupancySampler`] (skips empty space); an importance or GPU
/// sampler slots in here.
pub trait Sampler: Send + Sync {
    /// Appends increasing distances `ts` and the length `deltas` each sample stands for.
    /// `rng` jitters the samples (training); `None` gives deterministic ones (rendering).
    fn sample(
        &self,
        ray: &RaySegment,
        rng: Option<&mut Pcg32>,
        ts: &mut Vec<f32>,
        deltas: &mut Vec<f32>,
    );
}

/// `n` stratified samples between `t0` and `t1` (one per equal bin, jittered within it), the
/// last with delta [`LAST_DELTA`], as in NeRF/NEF's coarse pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StratifiedSampler {
    /// Samples per ray.
    pub n: usize,
}

impl Sampler for StratifiedSampler {
    fn sample(
        &self,
        ray: &RaySegment,
        mut rng: Option<&mut Pcg32>,
        ts: &mut Vec<f32>,
        deltas: &mut Vec<f32>,
    ) {
        if self.n == 0 || ray.t1 <= ray.t0 {
            return;
        }
        let dt = (ray.t1 - ray.t0) / self.n as f32;
        let start = ts.len();
        for k in 0..self.n {
            let u = rng.as_deref_mut().map_or(0.5, |r| r.random::<f32>());
            ts.push(ray.t0 + (k as f32 + u) * dt);
        }
        for k in start..ts.len() {
            let d = if k + 1 < ts.len() {
                ts[k + 1] - ts[k]
            } else {
                LAST_DELTA
            };
            deltas.push(d);
        }
    }
}

/// A boolean grid of `res^3` cells over a box: which cells may hold an edge.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    res: usize,
    min: [f32; 3],
    size: [f32; 3],
    cells: Vec<bool>,
}

/// Settings of the back-projection initialisation of an [`OccupancyGrid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackProjection {
    /// Cells per axis.
    pub resolution: usize,
    /// A pixel is an edge pixel above this value.
    pub edge_threshold: f32,
    /// Dilation of the edge maps, in pixels (square max filter of this radius).
    pub dilate_px: u32,
    /// A cell is kept when it projects onto (dilated) edge pixels in at least this share
    /// of the views that see it.
    pub min_view_fraction: f32,
}

impl Default for BackProjection {
    fn default() -> Self {
        Self {
            resolution: 128,
            edge_threshold: 0.3,
            dilate_px: 1,
            min_view_fraction: 0.5,
        }
    }
}

impl OccupancyGrid {
    /// Every cell occupied.
    pub fn full(bounds: &Aabb, res: usize) -> Self {
        let res = res.max(1);
        let min = [
            bounds.min.x as f32,
            bounds.min.y as f32,
            bounds.min.z as f32,
        ];
        let e = bounds.extent();
        let size = [
            e.x as f32 / res as f32,
            e.y as f32 / res as f32,
            e.z as f32 / res as f32,
        ];
        Self {
            res,
            min,
            size,
            cells: vec![true; res * res * res],
        }
    }

    /// Cells per axis.
    pub fn resolution(&self) -> usize {
        self.res
    }

    /// Number of occupied cells.
    pub fn count(&self) -> usize {
        self.cells.iter().filter(|&&c| c).count()
    }

    /// The cells as bits (x fastest), for saving the training state.
    pub(crate) fn to_bits(&self) -> Vec<u64> {
        let mut bits = vec![0u64; self.cells.len().div_ceil(64)];
        for (i, _) in self.cells.iter().enumerate().filter(|(_, c)| **c) {
            bits[i / 64] |= 1 << (i % 64);
        }
        bits
    }

    /// Sets the cells from [`OccupancyGrid::to_bits`]; `false` (and no change) when the
    /// length does not fit the grid.
    pub(crate) fn set_bits(&mut self, bits: &[u64]) -> bool {
        if bits.len() != self.cells.len().div_ceil(64) {
            return false;
        }
        for (i, c) in self.cells.iter_mut().enumerate() {
            *c = bits[i / 64] >> (i % 64) & 1 == 1;
        }
        true
    }

    /// Side length of a cell along x.
    pub fn cell_size(&self) -> f32 {
        self.size[0]
    }

    /// Centre of cell `(i, j, k)`.
    pub fn cell_center(&self, i: usize, j: usize, k: usize) -> [f32; 3] {
        let ijk = [i, j, k];
        std::array::from_fn(|a| self.min[a] + (ijk[a] as f32 + 0.5) * self.size[a])
    }

    /// Whether the cell holding `p` is occupied (`false` outside the box).
    #[inline]
    pub fn occupied(&self, p: &[f32; 3]) -> bool {
        let mut idx = 0usize;
        let mut stride = 1usize;
        for (a, &x) in p.iter().enumerate() {
            let q = (x - self.min[a]) / self.size[a];
            if !(q >= 0.0 && q < self.res as f32) {
                return false;
            }
            idx += q as usize * stride;
            stride *= self.res;
        }
        self.cells[idx]
    }

    /// The back-projection initialisation: a cell can only hold an edge if its centre
    /// projects onto (dilated) edge pixels in enough of the views that see it.
    pub fn from_backprojection(scene: &Scene, settings: &BackProjection) -> Self {
        let mut grid = Self::full(&scene.bounds, settings.resolution);
        let masks = dilated_masks(scene, settings);
        let res = grid.res;
        let g = &grid;
        let cells: Vec<bool> = (0..res * res * res)
            .into_par_iter()
            .map(|c| {
                let (i, j, k) = (c % res, (c / res) % res, c / (res * res));
                let p = g.cell_center(i, j, k);
                let p = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                let (seen, hit) = edge_views(scene, &masks, &p);
                seen > 0 && hit as f32 >= settings.min_view_fraction * seen as f32
            })
            .collect();
        grid.cells = cells;
        grid
    }

    /// Clears the cells where the field's edge density stays below `threshold` at the
    /// centre and the 8 half-way points of the cell (occupied cells only; never sets one).
    pub fn prune(&mut self, field: &dyn EdgeDensity, threshold: f32) {
        let res = self.res;
        let this = &*self;
        let keep: Vec<bool> = (0..res * res * res)
            .into_par_iter()
            .map_init(
                || (Vec::with_capacity(9), vec![0.0f32; 9]),
                |(pts, out), c| {
                    if !this.cells[c] {
                        return false;
                    }
                    let (i, j, k) = (c % res, (c / res) % res, c / (res * res));
                    let ctr = this.cell_center(i, j, k);
                    pts.clear();
                    pts.push(ctr);
                    for corner in 0..8 {
                        pts.push(std::array::from_fn(|a| {
                            let s = if corner >> a & 1 == 1 { 0.25 } else { -0.25 };
                            ctr[a] + s * this.size[a]
                        }));
                    }
                    field.density(pts, out);
                    out.iter().any(|&e| e > threshold)
                },
            )
            .collect();
        self.cells = keep;
    }

    /// Projects every occupied cell into a `width x height` image of `camera` and marks the
    /// pixels it may cover: the rays worth sampling.
    pub fn footprint(&self, camera: &nef_geometry::Camera) -> Vec<bool> {
        let (w, h) = (camera.width() as i64, camera.height() as i64);
        let mut mask = vec![false; (w * h) as usize];
        let res = self.res;
        for c in 0..res * res * res {
            if !self.cells[c] {
                continue;
            }
            let p = self.cell_center(c % res, (c / res) % res, c / (res * res));
            let p = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let Some(uv) = camera.project(&p) else {
                continue;
            };
            // Half the cell diagonal, in pixels, plus one for safety.
            let depth = camera.depth(&p).max(1e-6);
            let r =
                (camera.intrinsics.fx * f64::from(self.size[0]) * 0.87 / depth).ceil() as i64 + 1;
            let (cu, cv) = (uv.x as i64, uv.y as i64);
            for v in (cv - r).max(0)..(cv + r + 1).min(h) {
                for u in (cu - r).max(0)..(cu + r + 1).min(w) {
                    mask[(v * w + u) as usize] = true;
                }
            }
        }
        mask
    }
}

/// The pixels above `threshold`, dilated by a square max filter of radius `radius`.
pub(crate) fn dilate_above(data: &[f32], w: u32, h: u32, threshold: f32, radius: u32) -> Vec<bool> {
    let (w, h, r) = (w as i64, h as i64, i64::from(radius));
    let edge: Vec<bool> = data.iter().map(|&v| v > threshold).collect();
    let mut out = vec![false; edge.len()];
    for y in 0..h {
        for x in 0..w {
            if !edge[(y * w + x) as usize] {
                continue;
            }
            for yy in (y - r).max(0)..(y + r + 1).min(h) {
                for xx in (x - r).max(0)..(x + r + 1).min(w) {
                    out[(yy * w + xx) as usize] = true;
                }
            }
        }
    }
    out
}

/// Marches a ray with a fixed step and keeps only the samples in occupied cells; the skipped
/// space counts as empty and the ray ends on a black background.
#[derive(Debug, Clone)]
pub struct OccupancySampler {
    /// Which cells may hold an edge.
    pub grid: OccupancyGrid,
    /// Distance between consecutive samples.
    pub step: f32,
    /// At most this many samples per ray (the nearest are kept).
    pub max_samples: usize,
}

impl Sampler for OccupancySampler {
    fn sample(
        &self,
        ray: &RaySegment,
        rng: Option<&mut Pcg32>,
        ts: &mut Vec<f32>,
        deltas: &mut Vec<f32>,
    ) {
        if self.step.is_nan() || self.step <= 0.0 || ray.t1 <= ray.t0 {
            return;
        }
        let u = rng.map_or(0.5, |r| r.random::<f32>());
        let mut t = ray.t0 + u * self.step;
        let mut kept = 0;
        while t < ray.t1 && kept < self.max_samples {
            if self.grid.occupied(&ray.at(t)) {
                ts.push(t);
                deltas.push(self.step);
                kept += 1;
            }
            t += self.step;
        }
    }
}

pub(crate) fn dilated_masks(scene: &Scene, settings: &BackProjection) -> Vec<Vec<bool>> {
    scene
        .views
        .par_iter()
        .map(|v| {
            let e = &v.edge;
            dilate_above(
                &e.data,
                e.width,
                e.height,
                settings.edge_threshold,
                settings.dilate_px,
            )
        })
        .collect()
}

/// Calls `f(index, view, pixel, on_edge)` for every view that sees `p` (it projects inside
/// the image), with its row-major pixel there and whether that is a (dilated) edge pixel.
pub(crate) fn for_each_seeing_view(
    scene: &Scene,
    masks: &[Vec<bool>],
    p: &Point3<f64>,
    mut f: impl FnMut(usize, &nef_data::View, usize, bool),
) {
    for (index, (view, mask)) in scene.views.iter().zip(masks).enumerate() {
        let Some(uv) = view.camera.project(p) else {
            continue;
        };
        let (w, h) = (view.edge.width, view.edge.height);
        if !(uv.x >= 0.0 && uv.y >= 0.0 && uv.x < f64::from(w) && uv.y < f64::from(h)) {
            continue;
        }
        let pixel = uv.y as usize * w as usize + uv.x as usize;
        f(index, view, pixel, mask[pixel]);
    }
}

/// How many views see `p`, and on how many of them it falls on a (dilated) edge pixel.
fn edge_views(scene: &Scene, masks: &[Vec<bool>], p: &Point3<f64>) -> (usize, usize) {
    let (mut seen, mut hit) = (0usize, 0usize);
    for_each_seeing_view(scene, masks, p, |_, _, _, on_edge| {
        seen += 1;
        hit += usize::from(on_edge);
    });
    (seen, hit)
}
