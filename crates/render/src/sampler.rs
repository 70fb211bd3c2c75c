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

/// A ray's samples in grid units: sample `k` lies at `oq + t dq` for
/// `t = t_start + k step`, below `t_end`; at most `cap` distances in the output.
#[derive(Clone, Copy)]
struct SampleLine {
    oq: [f32; 3],
    dq: [f32; 3],
    t_start: f32,
    step: f32,
    t_end: f32,
    cap: usize,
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
    /// `1 / size`: the samplers locate points by multiplying.
    inv_size: [f32; 3],
    cells: Vec<bool>,
    /// The cells as bits (x fastest), an eighth of the bytes: the march reads these.
    bits: Vec<u64>,
    /// One bit per block of `2^COARSE` cells per axis (x fastest): whether it holds an
    /// occupied cell. 4 KB at 128^3, so it stays in the first-level cache while a ray walks
    /// the blocks.
    blocks: Vec<u64>,
    /// The occupied blocks' bounding box, in blocks: `lo..=hi` per axis (`lo > hi` when no
    /// cell is occupied). The march walks only this box.
    block_lo: [usize; 3],
    block_hi: [usize; 3],
}

/// [`OccupancyGrid`]'s blocks have `2^COARSE` cells per axis.
const COARSE: usize = 2;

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
        let mut grid = Self {
            res,
            min,
            size,
            inv_size: size.map(|s| 1.0 / s),
            cells: vec![true; res * res * res],
            bits: Vec::new(),
            blocks: Vec::new(),
            block_lo: [1; 3],
            block_hi: [0; 3],
        };
        grid.update_blocks();
        grid
    }

    /// Recomputes the bits and the blocks from the cells (after any change of the cells).
    fn update_blocks(&mut self) {
        let (r, rc) = (self.res, self.res.div_ceil(1 << COARSE));
        let mut bits = vec![0u64; self.cells.len().div_ceil(64)];
        let mut blocks = vec![0u64; (rc * rc * rc).div_ceil(64)];
        let (mut lo, mut hi) = ([usize::MAX; 3], [0; 3]);
        for (c, _) in self.cells.iter().enumerate().filter(|(_, c)| **c) {
            bits[c / 64] |= 1 << (c % 64);
            let ijk = [
                (c % r) >> COARSE,
                (c / r % r) >> COARSE,
                (c / (r * r)) >> COARSE,
            ];
            let b = ijk[0] + rc * (ijk[1] + rc * ijk[2]);
            blocks[b / 64] |= 1 << (b % 64);
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a]);
            }
        }
        self.bits = bits;
        self.blocks = blocks;
        (self.block_lo, self.block_hi) = if lo[0] == usize::MAX {
            ([1; 3], [0; 3])
        } else {
            (lo, hi)
        };
    }

    /// Cells per axis.
    pub fn resolution(&self) -> usize {
        self.res
    }

    /// Number of occupied cells.
    pub fn count(&self) -> usize {
        self.cells.iter().filter(|&&c| c).count()
    }

    /// The cells as bits (x fastest), kept with the cells; also what the training state
    /// saves.
    pub(crate) fn bits(&self) -> &[u64] {
        &self.bits
    }

    /// Sets the cells from [`OccupancyGrid::bits`]; `false` (and no change) when the
    /// length does not fit the grid.
    pub(crate) fn set_bits(&mut self, bits: &[u64]) -> bool {
        if bits.len() != self.cells.len().div_ceil(64) {
            return false;
        }
        for (i, c) in self.cells.iter_mut().enumerate() {
            *c = bits[i / 64] >> (i % 64) & 1 == 1;
        }
        self.update_blocks();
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
        let q: [f32; 3] = std::array::from_fn(|a| (p[a] - self.min[a]) * self.inv_size[a]);
        self.cell_at(&q).is_some_and(|c| self.cells[c])
    }

    /// The cell index of grid-space point `q` (`None` outside; NaN is outside).
    #[inline]
    fn cell_at(&self, q: &[f32; 3]) -> Option<usize> {
        let n = self.res as f32;
        if !(q[0] >= 0.0 && q[0] < n && q[1] >= 0.0 && q[1] < n && q[2] >= 0.0 && q[2] < n) {
            return None;
        }
        let (i, j, k) = (q[0] as usize, q[1] as usize, q[2] as usize);
        Some(i + self.res * (j + self.res * k))
    }

    /// Tests samples `k, k + 1, ...` of `line` up to one past `t_stop` on their own cells,
    /// appending the occupied ones; returns the next sample. Inlined: it is the inner loop
    /// of [`OccupancyGrid::march`].
    #[inline(always)]
    fn test_samples(&self, line: &SampleLine, mut k: u32, t_stop: f32, ts: &mut Vec<f32>) -> u32 {
        let SampleLine {
            oq,
            dq,
            t_start,
            step,
            t_end,
            cap,
        } = *line;
        let t_stop = t_stop + step;
        while ts.len() < cap && k < u32::MAX {
            let t = t_start + k as f32 * step;
            if t >= t_stop || t >= t_end {
                break;
            }
            let q: [f32; 3] = std::array::from_fn(|a| oq[a] + t * dq[a]);
            if let Some(c) = self.cell_at(&q)
                && self.bits[c / 64] >> (c % 64) & 1 == 1
            {
                ts.push(t);
            }
            k += 1;
        }
        k
    }

    /// The distances `t` at `t_start + k step` (`k = 0, 1, ...`, below `t_end`, at most `max`)
    /// whose points lie in occupied cells, appended to `ts`: exactly the samples of testing
    /// every one. The ray walks the blocks one wall at a time (a 3D DDA: a compare and an add
    /// per block, in a bit set that stays in cache), and only the samples of occupied blocks
    /// are tested, each on its own cell. From one sample before a block to one past it, so
    /// that rounding at a wall never drops a sample. Only the occupied blocks' bounding box
    /// is walked: rays that miss it cost a few comparisons.
    pub(crate) fn march(
        &self,
        ray: &RaySegment,
        t_start: f32,
        t_end: f32,
        step: f32,
        max: usize,
        ts: &mut Vec<f32>,
    ) -> usize {
        let oq: [f32; 3] =
            std::array::from_fn(|a| (ray.origin[a] - self.min[a]) * self.inv_size[a]);
        let dq: [f32; 3] = std::array::from_fn(|a| ray.dir[a] * self.inv_size[a]);
        if !(t_start.is_finite()
            && t_end.is_finite()
            && step > 0.0
            && oq.iter().chain(&dq).all(|x| x.is_finite()))
            || max == 0
        {
            // A point with a NaN coordinate lies in no cell.
            return 0;
        }
        let rc = self.res.div_ceil(1 << COARSE);
        let (b_lo, b_hi) = (self.block_lo, self.block_hi);
        if (0..3).any(|a| b_lo[a] > b_hi[a]) {
            return 0;
        }
        // The box of the occupied blocks, in cells (the last block may be partial).
        let size = (1usize << COARSE) as f32;
        let box_lo: [f32; 3] = std::array::from_fn(|a| b_lo[a] as f32 * size);
        let box_hi: [f32; 3] =
            std::array::from_fn(|a| ((b_hi[a] + 1) as f32 * size).min(self.res as f32));
        let inv_step = 1.0 / step;
        // The first sample at or before `t` (0 before the start).
        let before = |t: f32| {
            let v = (t - t_start) * inv_step;
            if v >= u32::MAX as f32 {
                u32::MAX
            } else if v > 0.0 {
                v as u32
            } else {
                0
            }
        };
        let kept_before = ts.len();
        let line = SampleLine {
            oq,
            dq,
            t_start,
            step,
            t_end,
            cap: kept_before + max,
        };
        // Where the ray is inside the occupied box.
        let (mut t_in, mut t_out) = (t_start, t_end);
        for a in 0..3 {
            if dq[a] == 0.0 {
                if !(oq[a] >= box_lo[a] && oq[a] < box_hi[a]) {
                    return 0;
                }
            } else {
                let (ta, tb) = ((box_lo[a] - oq[a]) / dq[a], (box_hi[a] - oq[a]) / dq[a]);
                t_in = t_in.max(ta.min(tb));
                t_out = t_out.min(ta.max(tb));
            }
        }
        if t_in >= t_out {
            // Outside, or grazing a face: only rounding can put a sample inside.
            self.test_samples(&line, before(t_in), t_out, ts);
            return ts.len() - kept_before;
        }
        // The block holding the entry point, clamped into the box against rounding, and the
        // distances to its walls (a wall behind the entry gives an empty first interval,
        // which is fine).
        let q_in: [f32; 3] = std::array::from_fn(|a| oq[a] + t_in * dq[a]);
        let b: [usize; 3] = std::array::from_fn(|a| {
            ((q_in[a].max(0.0) as usize) >> COARSE).clamp(b_lo[a], b_hi[a])
        });
        let mut bi = b[0] + rc * (b[1] + rc * b[2]);
        // Per axis: the block index's change across a wall, and how many walls are left
        // before the box ends (none to cross when the ray runs parallel to the axis).
        let mut t_next = [f32::INFINITY; 3];
        let mut dt = [f32::INFINITY; 3];
        let mut delta = [0isize; 3];
        let mut left = [usize::MAX; 3];
        let stride = [1, rc as isize, (rc * rc) as isize];
        for a in 0..3 {
            if dq[a] > 0.0 {
                t_next[a] = ((b[a] + 1) as f32 * size - oq[a]) / dq[a];
                dt[a] = size / dq[a];
                delta[a] = stride[a];
                left[a] = b_hi[a] - b[a];
            } else if dq[a] < 0.0 {
                t_next[a] = (b[a] as f32 * size - oq[a]) / dq[a];
                dt[a] = -size / dq[a];
                delta[a] = -stride[a];
                left[a] = b[a] - b_lo[a];
            }
        }
        let (mut k, mut t_a) = (0u32, t_in);
        loop {
            // The nearest wall, without branches: which axis it is is all but random.
            let a01 = usize::from(t_next[1] < t_next[0]);
            let a2 = usize::from(t_next[2] < t_next[a01]);
            let a = a01 + a2 * (2 - a01);
            let t_b = t_next[a].min(t_out);
            if self.blocks[bi / 64] >> (bi % 64) & 1 == 1 {
                k = self.test_samples(&line, k.max(before(t_a)), t_b, ts);
                if ts.len() >= line.cap {
                    break;
                }
            }
            if t_b >= t_out || left[a] == 0 {
                break;
            }
            left[a] -= 1;
            bi = bi.wrapping_add_signed(delta[a]);
            t_a = t_b;
            t_next[a] += dt[a];
        }
        ts.len() - kept_before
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
        grid.update_blocks();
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
        self.update_blocks();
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
        let kept = self.grid.march(
            ray,
            ray.t0 + u * self.step,
            ray.t1,
            self.step,
            self.max_samples,
            ts,
        );
        deltas.extend(std::iter::repeat_n(self.step, kept));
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

#[cfg(test)]
mod tests {
    use super::*;
    use nef_geometry::Point3;
    use rand::SeedableRng;

    /// The block-skipping march gives exactly the samples of testing every step.
    #[test]
    fn marching_by_blocks_keeps_every_occupied_sample() {
        let bounds = Aabb {
            min: Point3::new(-0.1, -0.2, 0.0),
            max: Point3::new(1.1, 0.9, 1.3),
        };
        let mut rng = Pcg32::seed_from_u64(7);
        for trial in 0..40 {
            let mut grid = OccupancyGrid::full(&bounds, [37, 32][trial / 20]);
            // A few occupied blobs, the rest empty.
            let density = [0.0, 0.002, 0.02, 0.3][trial % 4];
            for c in &mut grid.cells {
                *c = rng.random::<f32>() < density;
            }
            if trial % 5 != 0 {
                // Occupied only inside a sub-box (from cell 4, block 1's wall, in x on some
                // trials), so that the march walks less than the grid.
                let r = grid.res;
                let lo: [usize; 3] = std::array::from_fn(|a| {
                    if a == 0 && trial % 2 == 1 {
                        4
                    } else {
                        rng.random_range(0..r / 2)
                    }
                });
                let hi: [usize; 3] = std::array::from_fn(|a| rng.random_range(lo[a]..r));
                for (c, cell) in grid.cells.iter_mut().enumerate() {
                    let ijk = [c % r, c / r % r, c / (r * r)];
                    if (0..3).any(|a| ijk[a] < lo[a] || ijk[a] > hi[a]) {
                        *cell = false;
                    }
                }
            }
            grid.update_blocks();
            for _ in 0..200 {
                let mut o: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..2.0));
                let target: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
                if trial % 10 == 7 {
                    // Starting on a face of the grid, or on a block's wall inside it.
                    let face = [-0.1, 1.1, 0.1 + 1.2 * 4.0 / 37.0][rng.random_range(0..3)];
                    o[0] = face;
                }
                let mut d: [f32; 3] = std::array::from_fn(|a| target[a] - o[a]);
                if trial % 10 == 3 {
                    d[1] = 0.0; // axis-parallel in y
                }
                if trial % 10 == 5 {
                    // along x only, in a plane of cell walls or inside a cell
                    d = [1.0 - 2.0 * (trial % 2) as f32, 0.0, 0.0];
                    o[1] = [-0.2 + 1.1 * 8.0 / 37.0, target[1]][rng.random_range(0..2)];
                }
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let ray = RaySegment {
                    origin: o,
                    dir: d.map(|x| x / len),
                    t0: 0.0,
                    t1: 4.0,
                };
                // Steps shorter than a cell, and one longer than a block.
                let step = [0.004, 0.013, 0.15][trial % 3];
                let t0 = rng.random_range(0.0..0.01);
                let mut fast = Vec::new();
                let kept = grid.march(&ray, t0, ray.t1, step, 10_000, &mut fast);
                let oq: [f32; 3] =
                    std::array::from_fn(|a| (ray.origin[a] - grid.min[a]) * grid.inv_size[a]);
                let dq: [f32; 3] = std::array::from_fn(|a| ray.dir[a] * grid.inv_size[a]);
                let mut slow = Vec::new();
                for k in 0.. {
                    let t = t0 + k as f32 * step;
                    if t >= ray.t1 {
                        break;
                    }
                    let q = std::array::from_fn(|a| oq[a] + t * dq[a]);
                    if grid.cell_at(&q).is_some_and(|c| grid.cells[c]) {
                        slow.push(t);
                    }
                }
                assert_eq!(kept, fast.len());
                assert_eq!(fast, slow, "trial {trial}");
                // A cap keeps the nearest, and appends after what the buffer holds.
                let mut capped = vec![-1.0];
                let cap = rng.random_range(1..6);
                let kept = grid.march(&ray, t0, ray.t1, step, cap, &mut capped);
                assert_eq!(kept, cap.min(slow.len()));
                assert_eq!(capped[1..], slow[..kept], "trial {trial}");
            }
        }
        // The sample cap keeps the nearest.
        let grid = OccupancyGrid::full(&bounds, 16);
        let ray = RaySegment {
            origin: [0.5, 0.5, -1.0],
            dir: [0.0, 0.0, 1.0],
            t0: 1.0,
            t1: 2.3,
        };
        let mut ts = Vec::new();
        assert_eq!(grid.march(&ray, 1.0, 2.3, 0.01, 5, &mut ts), 5);
        assert!((ts[4] - 1.04).abs() < 1e-6);
    }
}
