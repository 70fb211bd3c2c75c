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
fn dilate_above(data: &[f32], w: u32, h: u32, threshold: f32, radius: u32) -> Vec<bool> {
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

fn dilated_masks(scene: &Scene, settings: &BackProjection) -> Vec<Vec<bool>> {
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
fn for_each_seeing_view(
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

/// For each point, the share of the views that see it in which it projects onto a (dilated,
/// `settings.dilate_px`) edge pixel (above `settings.edge_threshold`); 0 where no view sees
/// it. A sharp edge is an edge in most views that see it; a point on a curved face is one only
/// where it lies on the silhouette, which moves with the viewpoint.
pub fn edge_view_fractions(
    scene: &Scene,
    points: &[Point3<f64>],
    settings: &BackProjection,
) -> Vec<f32> {
    let masks = dilated_masks(scene, settings);
    points
        .par_iter()
        .map(|p| {
            let (seen, hit) = edge_views(scene, &masks, p);
            if seen == 0 {
                0.0
            } else {
                hit as f32 / seen as f32
            }
        })
        .collect()
}

/// Pixels within `radius` of the outline of a mask (alpha above 0.5 inside).
fn outline_band(alpha: &[f32], w: u32, h: u32, radius: u32) -> Vec<bool> {
    let inside = dilate_above(alpha, w, h, 0.5, radius);
    let inverted: Vec<f32> = alpha.iter().map(|&a| 1.0 - a).collect();
    let outside = dilate_above(&inverted, w, h, 0.5, radius);
    inside.iter().zip(&outside).map(|(&a, &b)| a && b).collect()
}

/// What the edge maps say of one point, over the views that see it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeViewStats {
    /// Views that see the point (it projects inside the image).
    pub seen: usize,
    /// Views in which it falls on a (dilated) edge pixel away from the object's outline
    /// (every hit, in views without a mask).
    pub inner_hits: usize,
    /// Views in which it falls on one within the outline band of the view's mask.
    pub outline_hits: usize,
    /// Eigenvalues (ascending) of the mean `d d^T` of the unit view directions `d` of all
    /// hits; zero without hits.
    pub spread: [f64; 3],
}

impl EdgeViewStats {
    /// Views in which the point falls on an edge pixel.
    pub fn hits(&self) -> usize {
        self.inner_hits + self.outline_hits
    }
}

/// The [`EdgeViewStats`] of each point, in one walk over the views: edge pixels are those above
/// `settings.edge_threshold`, dilated by `settings.dilate_px`; the outline band is `band_px`
/// wide on each side of a view's mask (`View::alpha`) outline (0: no band, every hit inner).
pub fn edge_view_stats(
    scene: &Scene,
    points: &[Point3<f64>],
    settings: &BackProjection,
    band_px: u32,
) -> Vec<EdgeViewStats> {
    let masks = dilated_masks(scene, settings);
    let bands: Vec<Option<Vec<bool>>> = scene
        .views
        .par_iter()
        .map(|v| {
            v.alpha
                .as_ref()
                .filter(|_| band_px > 0)
                .map(|a| outline_band(&a.data, a.width, a.height, band_px))
        })
        .collect();
    points
        .par_iter()
        .map(|p| {
            let mut stats = EdgeViewStats::default();
            let mut m = nalgebra::Matrix3::<f64>::zeros();
            for_each_seeing_view(scene, &masks, p, |index, view, pixel, on_edge| {
                stats.seen += 1;
                if !on_edge {
                    return;
                }
                let d = (p - view.camera.pose.center()).normalize();
                m += d * d.transpose();
                if bands[index].as_ref().is_some_and(|b| b[pixel]) {
                    stats.outline_hits += 1;
                } else {
                    stats.inner_hits += 1;
                }
            });
            let hits = stats.hits();
            if hits > 0 {
                let e = (m / hits as f64).symmetric_eigenvalues();
                stats.spread = [e[0], e[1], e[2]];
                stats.spread.sort_by(f64::total_cmp);
            }
            stats
        })
        .collect()
}

/// For each point: how many views see it, in how many it falls on a (dilated) edge pixel
/// away from the object's outline, and in how many on one within `band_px` of the outline
/// (see [`edge_view_stats`]). A sharp edge is an edge inside the outline in many views; a
/// curved face's silhouette is one only on the outline.
pub fn edge_outline_hits(
    scene: &Scene,
    points: &[Point3<f64>],
    settings: &BackProjection,
    band_px: u32,
) -> Vec<[usize; 3]> {
    edge_view_stats(scene, points, settings, band_px)
        .into_iter()
        .map(|s| [s.seen, s.inner_hits, s.outline_hits])
        .collect()
}

/// For each point: the eigenvalues (ascending) of the mean outer product `d d^T` of the unit
/// view directions `d` of the views in which it projects onto a (dilated) edge pixel, and
/// how many such views there are (see [`edge_view_stats`]). A sharp edge is an edge from a
/// broad set of directions; a silhouette on a curved face only from directions perpendicular
/// to the face normal (a great circle: one eigenvalue near 0, the other two large).
pub fn edge_view_spread(
    scene: &Scene,
    points: &[Point3<f64>],
    settings: &BackProjection,
) -> Vec<([f64; 3], usize)> {
    edge_view_stats(scene, points, settings, 0)
        .into_iter()
        .map(|s| (s.spread, s.hits()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{wire_cube_points, wire_cube_scene};

    /// Every pixel a dense sample of the solid cube `[0.25, 0.75]^3` projects to.
    fn solid_cube_mask(cam: &nef_geometry::Camera) -> nef_data::EdgeMap {
        let (w, h) = (cam.width(), cam.height());
        let mut data = vec![0.0f32; (w * h) as usize];
        let n = 60;
        for a in 0..=n {
            for b in 0..=n {
                for c in 0..=n {
                    let f = |k: i32| 0.25 + 0.5 * f64::from(k) / f64::from(n);
                    let p = Point3::new(f(a), f(b), f(c));
                    if let Some(uv) = cam.project(&p)
                        && uv.x >= 0.0
                        && uv.y >= 0.0
                        && uv.x < f64::from(w)
                        && uv.y < f64::from(h)
                    {
                        data[uv.y as usize * w as usize + uv.x as usize] = 1.0;
                    }
                }
            }
        }
        nef_data::EdgeMap::new(w, h, data).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn outline_hits_tell_silhouettes_from_edges() {
        let mut scene = wire_cube_scene(40, 200).unwrap_or_else(|e| panic!("{e}"));
        let settings = BackProjection {
            resolution: 1,
            edge_threshold: 0.3,
            dilate_px: 1,
            min_view_fraction: 0.0,
        };
        let on: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(61).collect();
        // Without masks every hit counts as inside the outline.
        for [seen, inner, outline] in edge_outline_hits(&scene, &on, &settings, 2) {
            assert_eq!(outline, 0);
            assert!(inner > seen / 2, "{inner} of {seen}");
        }
        for v in &mut scene.views {
            v.alpha = Some(solid_cube_mask(&v.camera));
        }
        // A cube edge lies inside the outline in a good share of the views (it is on the
        // outline where one of its faces is hidden); only near the corners less often.
        let hits = edge_outline_hits(&scene, &on, &settings, 2);
        let inside = hits
            .iter()
            .filter(|[seen, inner, _]| inner * 4 >= *seen)
            .count();
        assert!(
            inside * 10 >= hits.len() * 9,
            "{inside} of {}: {hits:?}",
            hits.len()
        );
        assert!(
            hits.iter().all(|[seen, inner, _]| inner * 10 >= *seen),
            "{hits:?}"
        );
        // Edge maps that are the outline itself, as a curved face's silhouette is: every hit
        // is on the outline.
        for v in &mut scene.views {
            let a = v.alpha.as_ref().unwrap_or_else(|| panic!());
            let band = outline_band(&a.data, a.width, a.height, 1);
            v.edge.data = band.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        }
        let hits = edge_outline_hits(&scene, &on, &settings, 2);
        assert!(hits.iter().any(|h| h[2] > 0));
        assert!(hits.iter().all(|h| h[1] == 0), "{hits:?}");
    }

    #[test]
    fn silhouette_like_hits_have_a_flat_spread_and_edges_a_broad_one() {
        let mut scene = wire_cube_scene(40, 48).unwrap();
        let settings = BackProjection {
            resolution: 1,
            edge_threshold: 0.3,
            dilate_px: 1,
            min_view_fraction: 0.0,
        };
        // The cube's edges are edges in every view: broad spread.
        let on: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(97).collect();
        let fractions = edge_view_fractions(&scene, &on, &settings);
        assert!(fractions.iter().all(|&f| f > 0.9), "{fractions:?}");
        for (e, hits) in edge_view_spread(&scene, &on, &settings) {
            assert!(e[0] > 0.1 && hits > 30, "{e:?} {hits}");
        }
        // Now every pixel is an edge, but only in the views looking across z (as a face
        // with normal z shows a silhouette only there): a flat spread.
        let centre = Point3::new(0.5, 0.5, 0.5);
        let mut equatorial = 0;
        for v in &mut scene.views {
            let d = (centre - v.camera.pose.center()).normalize();
            let on_band = d.z.abs() < 0.2;
            equatorial += usize::from(on_band);
            let value = if on_band { 1.0 } else { 0.0 };
            v.edge.data.iter_mut().for_each(|x| *x = value);
        }
        assert!(equatorial >= 3);
        for (e, hits) in edge_view_spread(&scene, &[centre], &settings) {
            assert_eq!(hits, equatorial);
            assert!(e[0] < 0.05 && e[1] > 0.3, "{e:?}");
        }
        // Points nobody sees as an edge get nothing.
        let far = Point3::new(50.0, 50.0, 50.0);
        assert_eq!(edge_view_spread(&scene, &[far], &settings)[0].1, 0);
        assert_eq!(edge_view_fractions(&scene, &[far], &settings)[0], 0.0);
    }
}
