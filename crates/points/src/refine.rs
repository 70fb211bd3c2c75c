//! Sub-voxel refinement onto the density ridge, thinning, and density queries at points.
//!
//! Refinement queries the field itself (it is continuous; the grid is only a sample of it):
//! at each point a 19-sample finite-difference stencil of step `h` gives the gradient `g`
//! and Hessian `H`. The tube direction is `H`'s eigenvector of the smallest |eigenvalue|; along
//! the two others (across the tube) the point takes a Newton step `-(g . v) / lambda`, or a
//! half-step uphill where the density is not concave in that direction (outside the tube's
//! inflection radius). Nothing moves along the tube, so points keep their spacing along the
//! edge. Central differences of a profile that is symmetric across the tube vanish exactly
//! on its centre line, so the fixed point is the ridge whatever `h` is.

use std::collections::HashMap;

use nalgebra::{Matrix3, Point3, Vector3};
use nef_field::EdgeDensity;
use rayon::prelude::*;

use crate::RefineConfig;
use crate::stencil::sorted_eigen;

/// The 19 stencil offsets: centre, 6 axis neighbours, 12 edge neighbours.
const OFFSETS: [[i8; 3]; 19] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [-1, -1, 0],
    [1, 0, 1],
    [1, 0, -1],
    [-1, 0, 1],
    [-1, 0, -1],
    [0, 1, 1],
    [0, 1, -1],
    [0, -1, 1],
    [0, -1, -1],
];

/// Index in [`OFFSETS`] of the edge neighbour `(sa, sb)` in the plane of axes `a < b`.
fn edge_index(a: usize, b: usize, sa: i8, sb: i8) -> usize {
    let base = match (a, b) {
        (0, 1) => 7,
        (0, 2) => 11,
        _ => 15,
    };
    base + usize::from(sa < 0) * 2 + usize::from(sb < 0)
}

/// Gradient and Hessian from the 19 stencil values with step `h`.
pub(crate) fn stencil_derivatives(f: &[f32], h: f64) -> (Vector3<f64>, Matrix3<f64>) {
    let v = |i: usize| f64::from(f[i]);
    let mut g = Vector3::zeros();
    let mut hess = Matrix3::zeros();
    for a in 0..3 {
        let (p, m) = (v(1 + 2 * a), v(2 + 2 * a));
        g[a] = (p - m) / (2.0 * h);
        hess[(a, a)] = (p - 2.0 * v(0) + m) / (h * h);
    }
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        let d = v(edge_index(a, b, 1, 1)) - v(edge_index(a, b, 1, -1)) - v(edge_index(a, b, -1, 1))
            + v(edge_index(a, b, -1, -1));
        hess[(a, b)] = d / (4.0 * h * h);
        hess[(b, a)] = hess[(a, b)];
    }
    (g, hess)
}

/// Curvature ratio `lambda3 / lambda2` above which the density is a blob, not a tube.
const BLOB_RATIO: f64 = 0.5;

/// One ridge step in the plane across the tube, each component limited to `max_step`.
pub(crate) fn ridge_step(g: &Vector3<f64>, h: &Matrix3<f64>, max_step: f64) -> Vector3<f64> {
    let (vals, vecs) = sorted_eigen(h);
    // The tube runs along the least curved axis. Taking the smallest |lambda| (not the
    // largest lambda) matters off the tube's core: beyond the profile's inflection the
    // radial curvature is positive and the largest, and would pass for the tube direction.
    let along = (0..3)
        .min_by(|&a, &b| vals[a].abs().total_cmp(&vals[b].abs()))
        .unwrap_or(2);
    // A blob (every direction about as concave as the others: a segment's cap, a corner
    // where tubes meet) has no reliable tube direction; step to the 3D maximum instead.
    let blob = vals[2] < BLOB_RATIO * vals[1];
    let mut step = Vector3::zeros();
    for k in (0..3).filter(|&k| blob || k != along) {
        let gk = g.dot(&vecs[k]);
        let d = if vals[k] < 0.0 {
            -gk / vals[k]
        } else if gk != 0.0 {
            // Not concave here: climb, the Newton step would go downhill.
            0.5 * max_step * gk.signum()
        } else {
            0.0
        };
        step += d.clamp(-max_step, max_step) * vecs[k];
    }
    step
}

/// Per-chunk scratch of [`refine_points`]: stencil positions, their densities, the
/// starting points and the indices still moving.
type RefineScratch = (Vec<[f32; 3]>, Vec<f32>, Vec<Point3<f64>>, Vec<usize>);

/// Moves each point onto the nearby density ridge. Returns, per point, whether it stayed
/// within `max_shift` voxels of where it started (the others found no ridge and should be
/// dropped). `cell` is the voxel size; `batch` the positions per density call.
pub fn refine_points(
    field: &dyn EdgeDensity,
    points: &mut [Point3<f64>],
    cell: f64,
    cfg: &RefineConfig,
    batch: usize,
) -> Vec<bool> {
    let per_chunk = (batch / OFFSETS.len()).max(1);
    let h = cfg.step * cell;
    let max_step = cfg.max_step * cell;
    let converged = 1e-3 * cell;
    let mut ok = vec![true; points.len()];
    points
        .par_chunks_mut(per_chunk)
        .zip(ok.par_chunks_mut(per_chunk))
        .for_each_init(
            || {
                (
                    Vec::with_capacity(per_chunk * OFFSETS.len()),
                    Vec::with_capacity(per_chunk * OFFSETS.len()),
                    Vec::with_capacity(per_chunk),
                    Vec::with_capacity(per_chunk),
                )
            },
            |(pos, val, start, active): &mut RefineScratch, (pts, ok)| {
                start.clear();
                start.extend_from_slice(pts);
                active.clear();
                active.extend(0..pts.len());
                for _ in 0..cfg.iterations {
                    if active.is_empty() {
                        break;
                    }
                    pos.clear();
                    for &i in active.iter() {
                        let p = pts[i];
                        for o in &OFFSETS {
                            pos.push([
                                (p.x + h * f64::from(o[0])) as f32,
                                (p.y + h * f64::from(o[1])) as f32,
                                (p.z + h * f64::from(o[2])) as f32,
                            ]);
                        }
                    }
                    val.clear();
                    val.resize(pos.len(), 0.0);
                    field.density(pos, val);
                    let mut keep = 0;
                    for t in 0..active.len() {
                        let i = active[t];
                        let f = &val[t * OFFSETS.len()..(t + 1) * OFFSETS.len()];
                        if f.iter().any(|v| !v.is_finite()) {
                            continue; // leave the point where it is; judged by its shift below
                        }
                        let (g, hess) = stencil_derivatives(f, h);
                        let s = ridge_step(&g, &hess, max_step);
                        pts[i] += s;
                        if s.norm() > converged {
                            active[keep] = i;
                            keep += 1;
                        }
                    }
                    active.truncate(keep);
                }
                for i in 0..pts.len() {
                    ok[i] = (pts[i] - start[i]).norm() <= cfg.max_shift * cell
                        && pts[i].iter().all(|c| c.is_finite());
                }
            },
        );
    ok
}

/// The field's density at each point, in parallel batches.
pub fn densities_at(field: &dyn EdgeDensity, points: &[Point3<f64>], batch: usize) -> Vec<f32> {
    let mut out = vec![0f32; points.len()];
    out.par_chunks_mut(batch)
        .zip(points.par_chunks(batch))
        .for_each_init(
            || Vec::with_capacity(batch),
            |pos: &mut Vec<[f32; 3]>, (o, p)| {
                pos.clear();
                pos.extend(p.iter().map(|q| [q.x as f32, q.y as f32, q.z as f32]));
                field.density(pos, o);
            },
        );
    out
}

/// Greedy thinning: visits points by decreasing `priority` and keeps a point only if no
/// kept point lies within `radius`. Returns the kept indices in ascending order.
pub fn thin_by_priority(points: &[Point3<f64>], priority: &[f32], radius: f64) -> Vec<usize> {
    if radius.is_nan() || radius <= 0.0 {
        return (0..points.len()).collect();
    }
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| priority[b].total_cmp(&priority[a]).then(a.cmp(&b)));
    let key = |p: &Point3<f64>| {
        [
            (p.x / radius).floor() as i64,
            (p.y / radius).floor() as i64,
            (p.z / radius).floor() as i64,
        ]
    };
    let mut buckets: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    let mut kept = Vec::new();
    let r2 = radius * radius;
    for i in order {
        let c = key(&points[i]);
        let mut near = false;
        'search: for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(b) = buckets.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        && b.iter()
                            .any(|&j| (points[j] - points[i]).norm_squared() < r2)
                    {
                        near = true;
                        break 'search;
                    }
                }
            }
        }
        if !near {
            buckets.entry(c).or_default().push(i);
            kept.push(i);
        }
    }
    kept.sort_unstable();
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples `f` on the stencil around `p` with step `h`.
    fn stencil(f: impl Fn(Vector3<f64>) -> f64, p: Vector3<f64>, h: f64) -> Vec<f32> {
        OFFSETS
            .iter()
            .map(|o| {
                f(p + h * Vector3::new(f64::from(o[0]), f64::from(o[1]), f64::from(o[2]))) as f32
            })
            .collect()
    }

    #[test]
    fn stencil_derivatives_are_exact_on_quadratics() {
        let q = |v: Vector3<f64>| {
            let (x, y, z) = (v.x, v.y, v.z);
            0.2 + x - 0.5 * y + 0.25 * z + 0.3 * x * x - 0.1 * y * y + 0.2 * z * z + 0.4 * x * y
                - 0.3 * x * z
                + 0.1 * y * z
        };
        let p = Vector3::new(0.1, -0.2, 0.3);
        let (g, h) = stencil_derivatives(&stencil(q, p, 0.05), 0.05);
        // Analytic gradient and Hessian at p.
        let eg = Vector3::new(
            1.0 + 0.6 * p.x + 0.4 * p.y - 0.3 * p.z,
            -0.5 - 0.2 * p.y + 0.4 * p.x + 0.1 * p.z,
            0.25 + 0.4 * p.z - 0.3 * p.x + 0.1 * p.y,
        );
        let eh = Matrix3::new(0.6, 0.4, -0.3, 0.4, -0.2, 0.1, -0.3, 0.1, 0.4);
        assert!((g - eg).norm() < 1e-4, "{g} vs {eg}");
        assert!((h - eh).norm() < 2e-3, "{h} vs {eh}");
    }

    #[test]
    fn ridge_step_lands_on_a_quadratic_ridge_and_ignores_the_tube_direction() {
        // f = 1 - (x - 0.3)^2 - 2 (y + 0.1)^2 + 0.5 z: ridge along z through (0.3, -0.1).
        let g = Vector3::new(-2.0 * (0.0 - 0.3), -4.0 * (0.0 + 0.1), 0.5);
        let h = Matrix3::new(-2.0, 0.0, 0.0, 0.0, -4.0, 0.0, 0.0, 0.0, 0.0);
        let s = ridge_step(&g, &h, 10.0);
        assert!((s - Vector3::new(0.3, -0.1, 0.0)).norm() < 1e-12, "{s}");
        // The trust region limits each component.
        let s = ridge_step(&g, &h, 0.05);
        assert!(s.x <= 0.05 + 1e-12 && s.y.abs() <= 0.05 + 1e-12);
    }

    #[test]
    fn thinning_keeps_the_densest_of_close_points() {
        let pts = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.05, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
        ];
        assert_eq!(thin_by_priority(&pts, &[0.5, 0.9, 0.1], 0.1), vec![1, 2]);
        assert_eq!(thin_by_priority(&pts, &[0.5, 0.9, 0.1], 0.0), vec![0, 1, 2]);
    }
}
