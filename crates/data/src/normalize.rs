//! Captures in their own world frame: finding the region of interest and mapping it into
//! the unit cube the fields are trained in.
//!
//! The region comes from, in order of preference: the user's box (`LoadOptions::bbox`);
//! the sparse points of structure from motion (their 1st to 99th percentiles per axis, 5 %
//! margin); else the **edge hull**: the space that nearly every view that sees it shows
//! inside the convex hull of its edge pixels. The last one needs nothing but the
//! photographs: the object's outline is itself an edge, so the hull of a view's edges holds
//! the object's projection, and cutting space by those hulls from every side leaves the
//! object's convex hull (or, for a scene that fills the frames, the cameras' common view).

use nalgebra::{Matrix3, Point3, Vector3};
use nef_geometry::{Aabb, Similarity};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::scene::View;

/// Edge pixels for the edge hull are above this value.
const HULL_EDGE_THRESHOLD: f32 = 0.3;
/// Margin around each view's edge hull, as a share of the image's longer side.
const HULL_PAD: f64 = 0.01;
/// Most cells per side of the grid the hull is cut on; fewer for small images (about one
/// cell per 4 pixels of the larger image side, at least 32), where finer cells see nothing
/// more.
const HULL_GRID: usize = 96;
/// Share of the views that see a cell that must show it inside their edge box.
const HULL_AGREEMENT: f64 = 0.9;
/// The training box is the unit cube with this margin on every side.
pub const BOX_MARGIN: f64 = 0.1;

/// Where a capture's region of interest came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoiSource {
    /// The box the user gave.
    Bbox,
    /// The sparse structure-from-motion points.
    Points,
    /// The edge hull of the views.
    EdgeHull,
    /// The edge hull of the views, clipped to the box the capture declares (the cube about
    /// NeuS's `scale_mat` sphere).
    EdgeHullInBound,
    /// The box the capture declares, where the edge hull fails or misses it.
    Bound,
}

/// How a capture's world frame maps to the training frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CaptureFrame {
    /// Capture world -> training frame (the region of interest in the unit cube).
    pub to_train: Similarity,
    /// The region of interest, in the capture's frame.
    pub roi: Aabb,
    /// Where it came from.
    pub roi_source: RoiSource,
}

/// The region of interest of views in the capture's frame (see the module's text).
pub(crate) fn region_of_interest(
    views: &[View],
    points: &[Point3<f64>],
    bound: Option<&Aabb>,
    bbox: Option<Aabb>,
) -> Result<(Aabb, RoiSource), DataError> {
    if let Some(b) = bbox {
        return Ok((b, RoiSource::Bbox));
    }
    if points.len() >= 20 {
        let q = |axis: usize, f: f64| {
            let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            v.sort_by(f64::total_cmp);
            v[((v.len() - 1) as f64 * f).round() as usize]
        };
        let lo = Point3::new(q(0, 0.01), q(1, 0.01), q(2, 0.01));
        let hi = Point3::new(q(0, 0.99), q(1, 0.99), q(2, 0.99));
        let pad = 0.05 * (hi - lo).max().max(1e-9);
        let b = Aabb::new(lo - Vector3::repeat(pad), hi + Vector3::repeat(pad))?;
        return Ok((b, RoiSource::Points));
    }
    let Some(bound) = bound else {
        return Ok((edge_hull(views)?, RoiSource::EdgeHull));
    };
    // The declared box is the capture's own: the edge hull only tightens it (without masks
    // the background's edges would widen the hull).
    match edge_hull(views).ok().and_then(|h| clip(&h, bound)) {
        Some(b) => Ok((b, RoiSource::EdgeHullInBound)),
        None => Ok((*bound, RoiSource::Bound)),
    }
}

/// `a` clipped to `b`; `None` when they do not overlap with a positive extent on every axis.
fn clip(a: &Aabb, b: &Aabb) -> Option<Aabb> {
    let lo = a.min.sup(&b.min);
    let hi = a.max.inf(&b.max);
    if (0..3).any(|k| hi[k] - lo[k] <= 0.0) {
        return None;
    }
    Aabb::new(lo, hi).ok()
}

/// The point nearest (least squares) to every camera's optical axis; `None` when the axes
/// are (nearly) parallel.
fn attention_centre(views: &[View]) -> Option<Point3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for v in views {
        let d = v.camera.pose.forward().normalize();
        let m = Matrix3::identity() - d * d.transpose();
        a += m;
        b += m * v.camera.pose.center().coords;
    }
    let eig = a.symmetric_eigen();
    let (lo, hi) = eig
        .eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), &e| (l.min(e), h.max(e)));
    if lo.is_nan() || lo <= 1e-3 * hi {
        return None;
    }
    a.try_inverse().map(|inv| Point3::from(inv * b))
}

/// A view's edge hull: the convex hull of its edge pixels (counter-clockwise, in pixels),
/// or `None` (the whole image) when it has too few edge pixels.
fn edge_polygon(v: &View) -> Option<Vec<(f64, f64)>> {
    let w = v.edge.width as usize;
    let pts: Vec<(f64, f64)> = v
        .edge
        .data
        .iter()
        .enumerate()
        .filter(|&(_, &e)| e > HULL_EDGE_THRESHOLD)
        .map(|(p, _)| ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5))
        .collect();
    if pts.len() < 50 {
        return None;
    }
    let hull = convex_hull(pts);
    (hull.len() >= 3).then_some(hull)
}

/// Andrew's monotone chain: the convex hull, in order around it.
fn convex_hull(mut p: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut lower: Vec<(f64, f64)> = Vec::new();
    for &q in &p {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], q) <= 0.0 {
            lower.pop();
        }
        lower.push(q);
    }
    let mut upper: Vec<(f64, f64)> = Vec::new();
    for &q in p.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], q) <= 0.0 {
            upper.pop();
        }
        upper.push(q);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// A convex polygon grown by a pad, as one `[u0, u1]` interval per pixel row (rows it
/// misses have none): a lookup instead of a test against every side.
struct RowSpans {
    rows: Vec<Option<(f64, f64)>>,
}

impl RowSpans {
    /// The spans of `poly` (convex, in pixels) on an image `height` rows tall, grown by
    /// `pad` pixels (a square grow: each row takes the union of the rows within `pad`).
    fn new(poly: &[(f64, f64)], height: u32, pad: f64) -> Self {
        let n = poly.len();
        let exact: Vec<Option<(f64, f64)>> = (0..height)
            .map(|j| {
                let y = f64::from(j) + 0.5;
                let mut span: Option<(f64, f64)> = None;
                let mut add = |x: f64| {
                    span = Some(span.map_or((x, x), |(a, b)| (a.min(x), b.max(x))));
                };
                for i in 0..n {
                    let (a, b) = (poly[i], poly[(i + 1) % n]);
                    if (a.1 <= y && y <= b.1) || (b.1 <= y && y <= a.1) {
                        if a.1 == b.1 {
                            add(a.0);
                            add(b.0);
                        } else {
                            add(a.0 + (y - a.1) / (b.1 - a.1) * (b.0 - a.0));
                        }
                    }
                }
                span
            })
            .collect();
        let r = pad.ceil() as i64;
        let rows = (0..i64::from(height))
            .map(|j| {
                let mut span: Option<(f64, f64)> = None;
                for k in (j - r).max(0)..=(j + r).min(i64::from(height) - 1) {
                    if let Some((a, b)) = exact[k as usize] {
                        span = Some(span.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
                    }
                }
                span.map(|(a, b)| (a - pad, b + pad))
            })
            .collect();
        Self { rows }
    }

    fn contains(&self, u: f64, v: f64) -> bool {
        if v.is_nan() || v < 0.0 {
            return false;
        }
        match self.rows.get(v as usize) {
            Some(Some((a, b))) => *a <= u && u <= *b,
            _ => false,
        }
    }
}

/// The edge hull's bounding box (see the module's text), cut twice: over the cameras'
/// surroundings, then finer over the first cut's box.
fn edge_hull(views: &[View]) -> Result<Aabb, DataError> {
    let no_hull = |detail: &str| DataError::InvalidArgument {
        detail: format!(
            "cannot find the region of interest ({detail}); give it with a bounding box"
        ),
    };
    if views.len() < 2 {
        return Err(no_hull("fewer than two views"));
    }
    let centre = attention_centre(views).unwrap_or_else(|| {
        let n = views.len() as f64;
        Point3::from(
            views
                .iter()
                .map(|v| v.camera.pose.center().coords)
                .sum::<Vector3<f64>>()
                / n,
        )
    });
    let mut dists: Vec<f64> = views
        .iter()
        .map(|v| (v.camera.pose.center() - centre).norm())
        .collect();
    dists.sort_by(f64::total_cmp);
    let radius = dists[dists.len() / 2].max(1e-9);
    let hulls: Vec<Option<RowSpans>> = views
        .iter()
        .map(|v| {
            let pad = HULL_PAD * f64::from(v.edge.width.max(v.edge.height));
            edge_polygon(v).map(|p| RowSpans::new(&p, v.edge.height, pad))
        })
        .collect();
    let side = views
        .iter()
        .map(|v| v.edge.width.max(v.edge.height) as usize)
        .max()
        .unwrap_or(0);
    let n = (side / 4).clamp(32, HULL_GRID);
    let r = Vector3::repeat(radius);
    let coarse = cut_hull(views, &hulls, &Aabb::new(centre - r, centre + r)?, n)
        .ok_or_else(|| no_hull("the views share no common region"))?;
    // The coarse box, one coarse cell larger each side, cut again.
    let grow = Vector3::repeat(2.0 * radius / n as f64);
    let search = Aabb::new(coarse.min - grow, coarse.max + grow)?;
    Ok(cut_hull(views, &hulls, &search, n).unwrap_or(coarse))
}

/// The bounding box (grown by one cell) of the cells of an `n^3` grid over `search`
/// that at least half the views see and at least [`HULL_AGREEMENT`] of those show inside
/// their edge hull; `None` when fewer than 8 cells are left.
fn cut_hull(views: &[View], hulls: &[Option<RowSpans>], search: &Aabb, n: usize) -> Option<Aabb> {
    let size = search.max - search.min;
    let cell = size / n as f64;
    let kept: Vec<Point3<f64>> = (0..n * n * n)
        .into_par_iter()
        .filter_map(|c| {
            let idx = Vector3::new(c % n, (c / n) % n, c / (n * n));
            let p = search.min + idx.map(|i| i as f64 + 0.5).component_mul(&cell);
            let (mut seen, mut inside) = (0usize, 0usize);
            for (v, hull) in views.iter().zip(hulls) {
                let Some(q) = v.camera.project(&p) else {
                    continue;
                };
                if !v.camera.intrinsics.contains(q) {
                    continue;
                }
                seen += 1;
                if hull.as_ref().is_none_or(|h| h.contains(q.x, q.y)) {
                    inside += 1;
                }
            }
            let need = (HULL_AGREEMENT * seen as f64).ceil() as usize;
            (seen >= 2 && 2 * seen >= views.len() && inside >= need).then_some(p)
        })
        .collect();
    if kept.len() < 8 {
        return None;
    }
    let mut lo = kept[0];
    let mut hi = kept[0];
    for p in &kept {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    Aabb::new(lo - 0.5 * cell, hi + 0.5 * cell).ok()
}

/// Maps the views' cameras into the training frame of `roi`; returns the transform, the
/// training box and the near and far bounds that cover it from every camera.
pub(crate) fn normalise_views(
    views: &mut [View],
    roi: &Aabb,
) -> Result<(Similarity, Aabb, f64, f64), DataError> {
    let s = Similarity::into_unit_cube(roi)?;
    for v in views.iter_mut() {
        v.camera.pose = s.apply_pose(&v.camera.pose)?;
    }
    let bounds = Aabb::cube(-BOX_MARGIN, 1.0 + BOX_MARGIN)?;
    let centre = Point3::new(0.5, 0.5, 0.5);
    let half_diag = 3f64.sqrt() * (0.5 + BOX_MARGIN);
    let (mut near, mut far) = (f64::INFINITY, 0.0f64);
    for v in views.iter() {
        let d = (v.camera.pose.center() - centre).norm();
        near = near.min(d - half_diag);
        far = far.max(d + half_diag);
    }
    let near = near.max(1e-3 * far.max(1.0));
    Ok((s, bounds, near, far.max(near * 1.01)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_the_overlap_or_nothing() {
        let b = |lo: [f64; 3], hi: [f64; 3]| Aabb::new(Point3::from(lo), Point3::from(hi)).unwrap();
        let bound = b([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]);
        let inside = b([-0.5, 0.0, 0.2], [0.5, 0.3, 0.4]);
        assert_eq!(clip(&inside, &bound), Some(inside));
        let wide = b([-3.0, -0.5, -0.5], [0.5, 4.0, 0.5]);
        assert_eq!(
            clip(&wide, &bound),
            Some(b([-1.0, -0.5, -0.5], [0.5, 1.0, 0.5]))
        );
        // Apart, or touching in a face only: nothing.
        assert_eq!(clip(&b([2.0, 0.0, 0.0], [3.0, 1.0, 1.0]), &bound), None);
        assert_eq!(clip(&b([1.0, 0.0, 0.0], [3.0, 1.0, 1.0]), &bound), None);
    }
}
