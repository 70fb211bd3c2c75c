//! View consistency of the edge maps, before training: a true edge is an edge pixel in every
//! view that sees it; the silhouette of a curved face is one only in the views that graze it.
//!
//! Where the views have object masks, their visual hull gives each outline pixel's 3D point
//! (where its ray first meets the hull: on the object, since an outline ray touches it) and
//! which views see that point (the hull contains the object, so a ray free of the hull is free
//! of the object). An edge pixel on its view's outline whose point shows as an edge in only a
//! few of the views that see it is a silhouette: its training target goes to 0, so the field
//! never learns it. Edge pixels inside the outline are left alone (a concave crease's ray may
//! meet the hull in front of the object, where the test would mean nothing).

use nef_data::Scene;
use nef_geometry::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::EDGE_THRESHOLD;
use crate::sampler::dilate_above;

/// The test's settings; [`ViewConsistency::apply`] runs it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewConsistency {
    /// A view shows an edge where its map is above this (the candidates are the training's
    /// edge pixels, above `EDGE_THRESHOLD`).
    pub edge_threshold: f32,
    /// Cells of the visual hull along the scene box's longest side.
    pub hull_resolution: usize,
    /// Edge pixels this close to their view's mask outline (pixels) are tested.
    pub outline_band_px: u32,
    /// A view shows the point as an edge when an edge pixel lies this close to its
    /// projection (pixels; half a hull cell's projection is added).
    pub tolerance_px: f64,
    /// Fewer seeing views than this decide nothing (the pixel keeps its target).
    pub min_views: usize,
    /// A pixel is cleared when its point is an edge in fewer than this share of the views
    /// that see it.
    pub min_fraction: f64,
}

impl Default for ViewConsistency {
    fn default() -> Self {
        Self {
            edge_threshold: 0.5,
            hull_resolution: 160,
            outline_band_px: 2,
            tolerance_px: 1.0,
            min_views: 8,
            min_fraction: 0.5,
        }
    }
}

/// What the test did, for the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ConsistencyReport {
    /// Views with a mask (the hull's).
    pub masked_views: usize,
    /// Occupied cells of the visual hull.
    pub hull_cells: usize,
    /// Outline edge pixels whose ray met the hull and whose point enough views see.
    pub tested: usize,
    /// Outline edge pixels whose target went to 0 (tested ones, and those just outside their
    /// view's mask whose tested neighbours mostly failed).
    pub cleared: usize,
    /// The tested pixels by the share of seeing views that show their point as an edge, in
    /// tenths (`[0, 0.1)`, ..., `[0.9, 1]`).
    pub fractions: [usize; 10],
}

/// What the edge maps say of one point, over the views that see it past the visual hull.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PointSupport {
    /// Views that see the point (inside the image, its segment to the camera free of the
    /// hull).
    pub views: usize,
    /// Views in which it shows as an edge.
    pub hits: usize,
    /// The hits' share, each view weighted by how squarely it looks at the point (see
    /// `square_share`); `None` with fewer than `min_views` views.
    pub share: Option<f64>,
}

/// The visual hull on a grid over the scene box: a cell is inside when every masked view
/// that sees it has the mask within the cell's projected radius of its projection.
struct Hull {
    min: Point3<f64>,
    cell: f64,
    dims: [usize; 3],
    inside: Vec<bool>,
}

impl Hull {
    fn carve(scene: &Scene, resolution: usize, mask_dist: &[Option<&[u16]>]) -> Self {
        let b = &scene.bounds;
        let ext = b.max - b.min;
        let cell = ext.max() / resolution.max(1) as f64;
        let dims = [0, 1, 2].map(|a| ((ext[a] / cell).ceil() as usize).max(1));
        let min = b.min;
        let n = dims[0] * dims[1] * dims[2];
        let mut inside = vec![false; n];
        let plane = dims[0] * dims[1];
        inside
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(k, slab)| {
                for (idx, cell_in) in slab.iter_mut().enumerate() {
                    let (i, j) = (idx % dims[0], idx / dims[0]);
                    let c =
                        min + Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * cell;
                    *cell_in = scene.views.iter().zip(mask_dist).all(|(v, d)| {
                        let (Some(d), Some(pixel)) = (d, pixel_of(v, &c)) else {
                            return true;
                        };
                        f64::from(d[pixel]) <= projected_px(v, &c, 0.87 * cell)
                    });
                }
            });
        Self {
            min,
            cell,
            dims,
            inside,
        }
    }

    fn index(&self, p: &Point3<f64>) -> Option<usize> {
        let q = (p - self.min) / self.cell;
        let mut ijk = [0usize; 3];
        for a in 0..3 {
            if q[a].is_nan() || q[a] < 0.0 || q[a] >= self.dims[a] as f64 {
                return None;
            }
            ijk[a] = q[a] as usize;
        }
        Some(ijk[0] + self.dims[0] * (ijk[1] + self.dims[1] * ijk[2]))
    }

    fn occupied(&self, p: &Point3<f64>) -> bool {
        self.index(p).is_some_and(|i| self.inside[i])
    }

    /// Where the ray from `origin` along unit `dir` first enters the grid's hull, within
    /// `[t0, t1]`: the ray parameter of the first sample inside and its cell.
    fn first_hit(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        t0: f64,
        t1: f64,
    ) -> Option<(f64, usize)> {
        let step = 0.5 * self.cell;
        let mut t = t0;
        while t <= t1 {
            let p = origin + dir * t;
            if let Some(i) = self.index(&p).filter(|&i| self.inside[i]) {
                return Some((t, i));
            }
            t += step;
        }
        None
    }

    /// Whether the segment from `p` (just outside the exact hull) to `to` is free of the
    /// hull: the exact one within three cells of `p` (the grid's cells are fatter), the grid
    /// beyond.
    fn clear_path(&self, scene: &Scene, p: &Point3<f64>, to: &Point3<f64>) -> bool {
        let bounds = &scene.bounds;
        let d = to - p;
        let len = d.norm();
        if len <= 0.0 {
            return true;
        }
        let dir = d / len;
        let Ok(ray) = nef_geometry::Ray::new(*p, dir) else {
            return true;
        };
        let end = bounds.intersect(&ray).map_or(0.0, |(_, t1)| t1.min(len));
        let mut t = 0.25 * self.cell;
        while t < end.min(3.0 * self.cell) {
            if inside_masks(scene, &(p + dir * t)) {
                return false;
            }
            t += 0.25 * self.cell;
        }
        while t < end {
            if self.occupied(&(p + dir * t)) {
                return false;
            }
            t += 0.5 * self.cell;
        }
        true
    }
}

/// Whether `p` is inside every masked view's mask that it projects into (the exact visual
/// hull, without the grid's cells).
fn inside_masks(scene: &Scene, p: &Point3<f64>) -> bool {
    scene
        .views
        .iter()
        .all(|v| match (&v.alpha, pixel_of(v, p)) {
            (Some(a), Some(pixel)) => a.data.get(pixel).is_none_or(|&x| x > 0.5),
            _ => true,
        })
}

/// The row-major pixel `p` projects to in `view` (whose maps are the camera's size), if it
/// is in front of the camera and inside the image.
fn pixel_of(view: &nef_data::View, p: &Point3<f64>) -> Option<usize> {
    let k = &view.camera.intrinsics;
    let uv = view.camera.project(p).filter(|uv| k.contains(*uv))?;
    Some(uv.y as usize * k.width as usize + uv.x as usize)
}

/// The point where the ray enters the exact hull, searched from two cells before to two
/// cells after the grid's hit at `t`: the last point outside, to a eightieth of a cell.
fn refine_hit(scene: &Scene, ray: &nef_geometry::Ray, t: f64, cell: f64) -> Option<Point3<f64>> {
    let step = 0.1 * cell;
    let mut prev = t - 2.0 * cell;
    let mut s = prev + step;
    while s <= t + 2.0 * cell {
        if inside_masks(scene, &ray.at(s)) {
            let (mut lo, mut hi) = (prev, s);
            for _ in 0..3 {
                let mid = 0.5 * (lo + hi);
                if inside_masks(scene, &ray.at(mid)) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(ray.at(lo));
        }
        prev = s;
        s += step;
    }
    None
}

/// The length `world` at `p`'s depth in `view`, in pixels.
fn projected_px(view: &nef_data::View, p: &Point3<f64>, world: f64) -> f64 {
    let z = view.camera.depth(p).max(1e-9);
    let k = view.camera.intrinsics;
    world * k.fx.max(k.fy) / z
}

/// Chessboard distance (pixels, saturating) of every pixel to the nearest `true` one.
fn distance_to(mask: &[bool], w: usize, h: usize) -> Vec<u16> {
    const FAR: u16 = u16::MAX;
    let mut d: Vec<u16> = mask.iter().map(|&m| if m { 0 } else { FAR }).collect();
    let at = |x: usize, y: usize| y * w + x;
    for y in 0..h {
        for x in 0..w {
            let mut best = d[at(x, y)];
            let mut take = |v: u16| best = best.min(v.saturating_add(1));
            if x > 0 {
                take(d[at(x - 1, y)]);
            }
            if y > 0 {
                take(d[at(x, y - 1)]);
                if x > 0 {
                    take(d[at(x - 1, y - 1)]);
                }
                if x + 1 < w {
                    take(d[at(x + 1, y - 1)]);
                }
            }
            d[at(x, y)] = best;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let mut best = d[at(x, y)];
            let mut take = |v: u16| best = best.min(v.saturating_add(1));
            if x + 1 < w {
                take(d[at(x + 1, y)]);
            }
            if y + 1 < h {
                take(d[at(x, y + 1)]);
                if x + 1 < w {
                    take(d[at(x + 1, y + 1)]);
                }
                if x > 0 {
                    take(d[at(x - 1, y + 1)]);
                }
            }
            d[at(x, y)] = best;
        }
    }
    d
}

/// Per view: the distance to its mask (for carving; `None` without a mask), to its nearest
/// edge pixel (the test) and its candidates (edge pixels in the outline band).
type ViewPrep = (Option<Vec<u16>>, Vec<u16>, Vec<usize>);

/// A tested point: how many views see it, and the share of them in which it is an edge,
/// weighted by how squarely each looks at it.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    views: usize,
    weighted: f64,
}

impl ViewConsistency {
    /// A view's chessboard distances (pixels) to its mask (`None` without one, or with one of
    /// another size) and to its edge pixels above `edge_threshold`.
    fn distances(&self, v: &nef_data::View) -> (Option<Vec<u16>>, Vec<u16>) {
        let (w, h) = (v.edge.width as usize, v.edge.height as usize);
        let strong: Vec<bool> = v
            .edge
            .data
            .iter()
            .map(|&e| e > self.edge_threshold)
            .collect();
        let mask = v.alpha.as_ref().filter(|a| a.data.len() == w * h).map(|a| {
            let inside: Vec<bool> = a.data.iter().map(|&x| x > 0.5).collect();
            distance_to(&inside, w, h)
        });
        (mask, distance_to(&strong, w, h))
    }

    /// The views that see `p` (it projects into the image, and its segment to the camera,
    /// from `skip` towards it, is free of the hull): each one's unit direction from `p` to
    /// the camera and whether an edge pixel lies within the tolerance of the projection.
    fn looks(
        &self,
        scene: &Scene,
        hull: &Hull,
        edge_dist: &[&[u16]],
        p: &Point3<f64>,
        skip: f64,
    ) -> Vec<(Vector3<f64>, bool)> {
        let mut looks = Vec::new();
        for (v, dist) in scene.views.iter().zip(edge_dist) {
            let Some(pixel) = pixel_of(v, p) else {
                continue;
            };
            let centre = v.camera.pose.center();
            let Some(dir) = (centre - p).try_normalize(1e-12) else {
                continue;
            };
            if !hull.clear_path(scene, &(p + dir * skip), &centre) {
                continue;
            }
            let r = self.tolerance_px + projected_px(v, p, 0.5 * hull.cell);
            looks.push((dir, f64::from(dist[pixel]) <= r));
        }
        looks
    }

    /// For each point, the share of the views that see it (its segment to the camera free
    /// of the masks' visual hull) in which it shows as an edge, weighted as in the outline
    /// test; `None` where fewer than `min_views` views see it. `None` for the whole scene
    /// when it has fewer than `min_views` masked views.
    ///
    /// The points are extracted edge points, on the object or within a hull cell of it: each
    /// view's segment is tested from one hull cell towards its camera, so a point just inside
    /// the hull still counts as seen.
    pub fn point_support(
        &self,
        scene: &Scene,
        points: &[Point3<f64>],
    ) -> Option<Vec<PointSupport>> {
        let masked = scene.views.iter().filter(|v| v.alpha.is_some()).count();
        if masked < self.min_views.max(2) {
            return None;
        }
        let prep: Vec<(Option<Vec<u16>>, Vec<u16>)> =
            scene.views.par_iter().map(|v| self.distances(v)).collect();
        let mask_dist: Vec<Option<&[u16]>> = prep.iter().map(|p| p.0.as_deref()).collect();
        let hull = Hull::carve(scene, self.hull_resolution, &mask_dist);
        let edge_dist: Vec<&[u16]> = prep.iter().map(|p| p.1.as_slice()).collect();
        let shares = points
            .par_iter()
            .map(|p| {
                let looks = self.looks(scene, &hull, &edge_dist, p, hull.cell);
                PointSupport {
                    views: looks.len(),
                    hits: looks.iter().filter(|(_, hit)| *hit).count(),
                    share: (looks.len() >= self.min_views).then(|| square_share(&looks)),
                }
            })
            .collect();
        Some(shares)
    }

    /// Clears the targets of `scene`'s outline edge pixels that are silhouettes (see the
    /// module doc). Scenes with fewer than `min_views` masked views are left as they are
    /// (`None`).
    pub fn apply(&self, scene: &mut Scene) -> Option<ConsistencyReport> {
        let masked = scene.views.iter().filter(|v| v.alpha.is_some()).count();
        if masked < self.min_views.max(2) {
            return None;
        }
        // Per view: distance to the mask (carving), to the nearest edge pixel (the test) and
        // the candidates (edge pixels in the outline band).
        let prep: Vec<ViewPrep> = scene
            .views
            .par_iter()
            .map(|v| {
                let (mask_dist, edge_dist) = self.distances(v);
                let Some(a) = v.alpha.as_ref().filter(|_| mask_dist.is_some()) else {
                    return (None, edge_dist, Vec::new());
                };
                let w = v.edge.width as usize;
                let band = outline_band(&a.data, v.edge.width, v.edge.height, self.outline_band_px);
                let cands = (0..w * v.edge.height as usize)
                    .filter(|&p| v.edge.data[p] > EDGE_THRESHOLD && band[p])
                    .collect();
                (mask_dist, edge_dist, cands)
            })
            .collect();
        let mask_dist: Vec<Option<&[u16]>> = prep.iter().map(|p| p.0.as_deref()).collect();
        let hull = Hull::carve(scene, self.hull_resolution, &mask_dist);
        let mut report = ConsistencyReport {
            masked_views: masked,
            hull_cells: hull.inside.iter().filter(|&&x| x).count(),
            ..ConsistencyReport::default()
        };
        // The hull point and cell of each candidate inside its view's mask (its ray meets the
        // object; the others, just outside, follow their neighbours below).
        let hits: Vec<Vec<(usize, Point3<f64>, usize)>> = scene
            .views
            .par_iter()
            .zip(&prep)
            .map(|(v, (_, _, cands))| {
                let w = v.edge.width as usize;
                let Some(alpha) = &v.alpha else {
                    return Vec::new();
                };
                cands
                    .iter()
                    .filter(|&&pixel| alpha.data[pixel] > 0.5)
                    .filter_map(|&pixel| {
                        let ray = v.camera.ray((pixel % w) as u32, (pixel / w) as u32);
                        let (t0, t1) = scene.bounds.intersect(&ray)?;
                        let (t, cell) = hull.first_hit(&ray.origin, &ray.dir, t0, t1)?;
                        let p = refine_hit(scene, &ray, t, hull.cell)?;
                        Some((pixel, p, cell))
                    })
                    .collect()
            })
            .collect();
        // One test per hull cell (the first point that reached it, in view and pixel order).
        let mut firsts: Vec<(usize, Point3<f64>)> =
            hits.iter().flatten().map(|&(_, p, c)| (c, p)).collect();
        firsts.sort_by_key(|&(c, _)| c);
        firsts.dedup_by_key(|&mut (c, _)| c);
        let edge_dist: Vec<&[u16]> = prep.iter().map(|p| p.1.as_slice()).collect();
        let seen: Vec<Seen> = firsts
            .par_iter()
            .map(|(_, p)| {
                let looks = self.looks(scene, &hull, &edge_dist, p, 0.0);
                Seen {
                    views: looks.len(),
                    weighted: square_share(&looks),
                }
            })
            .collect();
        // Verdicts of the tested pixels; a candidate just outside its view's mask follows the
        // majority of the verdicts within the band around it.
        for ((view, list), (_, _, cands)) in scene.views.iter_mut().zip(&hits).zip(&prep) {
            let (w, h) = (view.edge.width as usize, view.edge.height as usize);
            let mut verdict = vec![0i8; w * h];
            for &(pixel, _, cell) in list {
                let Ok(k) = firsts.binary_search_by_key(&cell, |&(c, _)| c) else {
                    continue;
                };
                let s = seen[k];
                if s.views < self.min_views {
                    continue;
                }
                report.tested += 1;
                let f = s.weighted;
                report.fractions[((f * 10.0) as usize).min(9)] += 1;
                verdict[pixel] = if f < self.min_fraction { 1 } else { -1 };
            }
            let r = self.outline_band_px as usize + 1;
            for &pixel in cands {
                let clear = match verdict[pixel] {
                    1 => true,
                    -1 => false,
                    _ => {
                        let (x, y) = (pixel % w, pixel / w);
                        let (mut clears, mut keeps) = (0usize, 0usize);
                        for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                            for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                                match verdict[yy * w + xx] {
                                    1 => clears += 1,
                                    -1 => keeps += 1,
                                    _ => {}
                                }
                            }
                        }
                        clears > keeps
                    }
                };
                if clear {
                    view.edge.data[pixel] = 0.0;
                    report.cleared += 1;
                }
            }
        }
        Some(report)
    }
}

/// The share of the views in which the point is an edge, each view weighted by `|d . n|`:
/// `d` its direction to the point, `n` the mean of all of them (the visible surface's normal
/// at a smooth point). A silhouette is an edge only in the views that graze the surface (`d .
/// n` near 0), so its share falls as the square of the grazing band's width, while a sharp
/// edge is one from the views that look straight at it too.
fn square_share(looks: &[(Vector3<f64>, bool)]) -> f64 {
    let n = looks
        .iter()
        .fold(Vector3::zeros(), |a, (d, _)| a + d)
        .try_normalize(1e-12)
        .unwrap_or_else(Vector3::z);
    let (mut hit, mut all) = (0.0, 0.0);
    for (d, on_edge) in looks {
        let w = d.dot(&n).abs();
        all += w;
        if *on_edge {
            hit += w;
        }
    }
    if all > 0.0 { hit / all } else { 0.0 }
}

/// Pixels within `radius` of the outline of a mask (alpha above 0.5 inside).
pub(crate) fn outline_band(alpha: &[f32], w: u32, h: u32, radius: u32) -> Vec<bool> {
    let inside = dilate_above(alpha, w, h, 0.5, radius);
    let inverted: Vec<f32> = alpha.iter().map(|&a| 1.0 - a).collect();
    let outside = dilate_above(&inverted, w, h, 0.5, radius);
    inside.iter().zip(&outside).map(|(&a, &b)| a && b).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nef_data::{EdgeMap, Layout, View};
    use nef_geometry::{Aabb, Intrinsics, Ray, fibonacci_cameras};

    const AXIS: (f64, f64) = (0.5, 0.5);
    const RADIUS: f64 = 0.3;
    const Z: (f64, f64) = (0.2, 0.8);

    /// What a ray first meets on the solid cylinder: 1 the side, 2 a cap, 0 nothing.
    fn hit(ray: &Ray) -> u8 {
        let (o, d) = (ray.origin, ray.dir);
        let (ox, oy) = (o.x - AXIS.0, o.y - AXIS.1);
        let mut best = (f64::INFINITY, 0u8);
        let a = d.x * d.x + d.y * d.y;
        let b = 2.0 * (ox * d.x + oy * d.y);
        let c = ox * ox + oy * oy - RADIUS * RADIUS;
        let disc = b * b - 4.0 * a * c;
        if a > 0.0 && disc >= 0.0 {
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let z = o.z + t * d.z;
            if t > 0.0 && z >= Z.0 && z <= Z.1 {
                best = (t, 1);
            }
        }
        for zc in [Z.0, Z.1] {
            let t = (zc - o.z) / d.z;
            let (x, y) = (ox + t * d.x, oy + t * d.y);
            if t > 0.0 && t < best.0 && x * x + y * y <= RADIUS * RADIUS {
                best = (t, 2);
            }
        }
        best.1
    }

    /// Closest approach of a ray to the rim circles.
    fn rim_distance(ray: &Ray) -> f64 {
        (0..1440)
            .flat_map(|k| {
                let a = f64::from(k) * std::f64::consts::TAU / 1440.0;
                [Z.0, Z.1].map(|z| {
                    let p = Point3::new(AXIS.0 + RADIUS * a.cos(), AXIS.1 + RADIUS * a.sin(), z);
                    let v = p - ray.origin;
                    (v - ray.dir * v.dot(&ray.dir)).norm()
                })
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// 50 views of a solid cylinder: masks, and edge maps with its outline (two pixels wide,
    /// as a detector gives) and the rims where a cap meets the side.
    fn cylinder_scene(size: u32) -> Scene {
        let s = f64::from(size);
        let k = Intrinsics::new(s * 1.4, s * 1.4, s / 2.0, s / 2.0, size, size).unwrap();
        let cams = fibonacci_cameras(50, 4.0, Point3::new(0.5, 0.5, 0.5), k).unwrap();
        let views = cams
            .iter()
            .enumerate()
            .map(|(i, cam)| {
                let n = size as usize;
                let kind: Vec<u8> = (0..n * n)
                    .map(|p| hit(&cam.ray((p % n) as u32, (p / n) as u32)))
                    .collect();
                let mut edge = vec![0.0f32; n * n];
                for y in 0..n {
                    for x in 0..n {
                        let here = kind[y * n + x];
                        let differs =
                            [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                                .iter()
                                .any(|&(dx, dy)| {
                                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                                    xx >= 0
                                        && yy >= 0
                                        && (xx as usize) < n
                                        && (yy as usize) < n
                                        && kind[yy as usize * n + xx as usize] != here
                                });
                        if differs {
                            edge[y * n + x] = 1.0;
                        }
                    }
                }
                let alpha = kind.iter().map(|&k| f32::from(u8::from(k > 0))).collect();
                View {
                    name: format!("{i}"),
                    camera: *cam,
                    edge: EdgeMap::new(size, size, edge).unwrap(),
                    rgb: None,
                    alpha: Some(EdgeMap::new(size, size, alpha).unwrap()),
                    edge_path: format!("{i}.png").into(),
                    colour: None,
                }
            })
            .collect();
        Scene {
            root: "synthetic-cylinder".into(),
            layout: Layout::NerfBlender,
            views,
            edge_origin: nef_data::EdgeOrigin::Files,
            edge_reason: "made in memory".into(),
            bounds: Aabb::cube(-0.1, 1.1).unwrap(),
            near: 2.0,
            far: 6.0,
            world_to_gt: None,
            capture: None,
            skipped: Vec::new(),
        }
    }

    /// The cylinder's side silhouettes lose their targets; its rims, on the outline or not,
    /// keep most of theirs; inner edge pixels are never touched.
    #[test]
    fn silhouettes_of_a_cylinder_go_and_its_rims_stay() {
        let mut scene = cylinder_scene(160);
        let before: Vec<Vec<f32>> = scene.views.iter().map(|v| v.edge.data.clone()).collect();
        let cfg = ViewConsistency {
            hull_resolution: 96,
            ..ViewConsistency::default()
        };
        let report = cfg.apply(&mut scene).unwrap();
        assert_eq!(report.masked_views, 50);
        assert!(report.tested > 1000, "{report:?}");
        let (mut side, mut side_cleared, mut rim, mut rim_cleared) = (0, 0, 0, 0);
        for (v, old) in scene.views.iter().zip(&before) {
            let n = v.edge.width as usize;
            let band = outline_band(
                &v.alpha.as_ref().unwrap().data,
                v.edge.width,
                v.edge.height,
                2,
            );
            for p in 0..old.len() {
                if old[p] <= EDGE_THRESHOLD {
                    continue;
                }
                let cleared = v.edge.data[p] == 0.0;
                if !band[p] {
                    assert!(!cleared, "an inner edge pixel was cleared");
                    continue;
                }
                let ray = v.camera.ray((p % n) as u32, (p / n) as u32);
                // Pixels are 0.018 wide at the object: rims within one, sides four away.
                let d = rim_distance(&ray);
                if d < 0.012 {
                    rim += 1;
                    rim_cleared += usize::from(cleared);
                } else if d > 0.07 {
                    side += 1;
                    side_cleared += usize::from(cleared);
                }
            }
        }
        assert!(side > 1000 && rim > 1000, "side {side} rim {rim}");
        assert!(
            side_cleared as f64 > 0.9 * side as f64,
            "side silhouettes: {side_cleared} of {side} cleared"
        );
        // Some rim pixels go: where the 50 views' hull bulges past the rim, their point misses
        // the rim's projection in the views that look straight at it.
        assert!(
            (rim_cleared as f64) < 0.2 * rim as f64,
            "rims: {rim_cleared} of {rim} cleared"
        );
    }

    /// Points on the rims are edges in the views that see them; points on the side are
    /// edges only where they graze the outline; a point inside the cylinder no view sees.
    #[test]
    fn point_support_tells_rims_from_the_side() {
        let scene = cylinder_scene(160);
        let cfg = ViewConsistency {
            hull_resolution: 96,
            edge_threshold: 0.3,
            ..ViewConsistency::default()
        };
        let ring = |r: f64, z: f64| -> Vec<Point3<f64>> {
            (0..36)
                .map(|k| {
                    let a = f64::from(k) * std::f64::consts::TAU / 36.0;
                    Point3::new(AXIS.0 + r * a.cos(), AXIS.1 + r * a.sin(), z)
                })
                .collect()
        };
        let mut points = ring(RADIUS, Z.0);
        points.extend(ring(RADIUS, Z.1));
        points.extend(ring(RADIUS, 0.5 * (Z.0 + Z.1)));
        points.push(Point3::new(AXIS.0, AXIS.1, 0.5));
        let support = cfg.point_support(&scene, &points).unwrap();
        let share = |s: &PointSupport| s.share.unwrap_or_else(|| panic!("unseen: {s:?}"));
        for s in &support[..72] {
            assert!(s.views >= 15 && share(s) > 0.8, "rim {s:?}");
            assert!(s.hits <= s.views);
        }
        for s in &support[72..108] {
            assert!(s.views >= 15 && share(s) < 0.3, "side {s:?}");
        }
        assert_eq!(support[108].views, 0, "{:?}", support[108]);
        assert_eq!(support[108].share, None);
        // Without masks there is no hull to decide what sees a point.
        let mut unmasked = scene;
        for v in &mut unmasked.views {
            v.alpha = None;
        }
        assert!(cfg.point_support(&unmasked, &points).is_none());
    }

    /// Without masks nothing is decided or changed.
    #[test]
    fn scenes_without_masks_are_left_alone() {
        let mut scene = cylinder_scene(48);
        for v in &mut scene.views {
            v.alpha = None;
        }
        let before: Vec<Vec<f32>> = scene.views.iter().map(|v| v.edge.data.clone()).collect();
        assert!(ViewConsistency::default().apply(&mut scene).is_none());
        let after: Vec<Vec<f32>> = scene.views.iter().map(|v| v.edge.data.clone()).collect();
        assert_eq!(before, after);
    }

    #[test]
    fn chessboard_distances() {
        let mut m = vec![false; 25];
        m[12] = true;
        let d = distance_to(&m, 5, 5);
        assert_eq!(d[12], 0);
        assert_eq!(d[0], 2);
        assert_eq!(d[7], 1);
        assert_eq!(d[14], 2);
        assert!(
            distance_to(&[false; 4], 2, 2)
                .iter()
                .all(|&v| v == u16::MAX)
        );
    }
}
