//! A bounding-volume hierarchy over a triangle mesh for closest-hit ray casting.

use nalgebra::{Point3, Vector3};

use crate::Mesh;

/// Triangles per leaf.
const LEAF_SIZE: usize = 4;
/// Traversal stack depth; median splits keep the depth near log2(n / LEAF_SIZE).
const STACK: usize = 64;

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Leaf: first triangle; inner node: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: triangle count; inner node: 0.
    count: u32,
}

/// A ray hit: distance along the (unit) ray and the triangle index in the mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin.
    pub t: f64,
    /// Index of the triangle in the mesh the BVH was built from.
    pub triangle: usize,
}

/// Median-split BVH with closest-hit queries (Moller-Trumbore triangle tests).
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle corners, in leaf order.
    tris: Vec<[Point3<f64>; 3]>,
    /// Mesh triangle index of each entry of `tris`.
    ids: Vec<u32>,
}

impl Bvh {
    /// Builds the hierarchy.
    pub fn new(mesh: &Mesh) -> Self {
        let mut ids: Vec<u32> = (0..mesh.triangles.len() as u32).collect();
        let cent: Vec<Point3<f64>> = (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.corners(t);
                Point3::from((a.coords + b.coords + c.coords) / 3.0)
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * ids.len() / LEAF_SIZE + 1);
        nodes.push(Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            first: 0,
            count: 0,
        });
        build(mesh, &cent, &mut ids, 0, 0, &mut nodes);
        let tris = ids.iter().map(|&t| mesh.corners(t as usize)).collect();
        Self { nodes, tris, ids }
    }

    /// Closest hit with `t` in `(t_min, t_max)` of the ray `origin + t dir`.
    pub fn cast(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> Option<Hit> {
        if self.tris.is_empty() {
            return None;
        }
        let inv = dir.map(|d| 1.0 / d);
        let mut best = t_max;
        let mut hit = None;
        let mut stack = [0u32; STACK];
        let mut sp = 0;
        let mut node = &self.nodes[0];
        slab(node, origin, &inv, t_min, best)?;
        loop {
            if node.count > 0 {
                let s = node.first as usize;
                for k in s..s + node.count as usize {
                    if let Some(t) = intersect(&self.tris[k], origin, dir)
                        && t > t_min
                        && t < best
                    {
                        best = t;
                        hit = Some(k);
                    }
                }
            } else {
                // Visit the nearer child first so hits shrink `best` early.
                let (l, r) = (node.first as usize, node.first as usize + 1);
                let tl = slab(&self.nodes[l], origin, &inv, t_min, best);
                let tr = slab(&self.nodes[r], origin, &inv, t_min, best);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, r) } else { (r, l) };
                        if sp < STACK {
                            stack[sp] = far as u32;
                            sp += 1;
                        }
                        node = &self.nodes[near];
                        continue;
                    }
                    (Some(_), None) => {
                        node = &self.nodes[l];
                        continue;
                    }
                    (None, Some(_)) => {
                        node = &self.nodes[r];
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next subtree that can still hold a closer hit.
            loop {
                if sp == 0 {
                    return hit.map(|k| Hit {
                        t: best,
                        triangle: self.ids[k] as usize,
                    });
                }
                sp -= 1;
                let n = &self.nodes[stack[sp] as usize];
                if slab(n, origin, &inv, t_min, best).is_some() {
                    node = n;
                    break;
                }
            }
        }
    }
}

fn build(
    mesh: &Mesh,
    cent: &[Point3<f64>],
    ids: &mut [u32],
    offset: usize,
    at: usize,
    nodes: &mut Vec<Node>,
) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let (mut clo, mut chi) = (lo, hi);
    for &t in ids.iter() {
        for p in mesh.corners(t as usize) {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        let c = cent[t as usize];
        for d in 0..3 {
            clo[d] = clo[d].min(c[d]);
            chi[d] = chi[d].max(c[d]);
        }
    }
    nodes[at].lo = lo;
    nodes[at].hi = hi;
    if ids.len() <= LEAF_SIZE {
        nodes[at].first = offset as u32;
        nodes[at].count = ids.len() as u32;
        return;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
        .unwrap_or(0);
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |&a, &b| {
        cent[a as usize][axis].total_cmp(&cent[b as usize][axis])
    });
    let left = nodes.len();
    let blank = nodes[at];
    nodes.push(blank);
    nodes.push(blank);
    nodes[at].first = left as u32;
    nodes[at].count = 0;
    let (l, r) = ids.split_at_mut(mid);
    build(mesh, cent, l, offset, left, nodes);
    build(mesh, cent, r, offset + mid, left + 1, nodes);
}

/// Entry distance of the ray into the node's box within `[t0, t1]`, if it enters.
fn slab(n: &Node, o: &Point3<f64>, inv: &Vector3<f64>, t0: f64, t1: f64) -> Option<f64> {
    let (mut lo, mut hi) = (t0, t1);
    for d in 0..3 {
        let a = (n.lo[d] - o[d]) * inv[d];
        let b = (n.hi[d] - o[d]) * inv[d];
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        // NaN (0 * inf on a slab face) keeps the interval: max/min ignore NaN.
        lo = lo.max(a);
        hi = hi.min(b);
        if lo > hi {
            return None;
        }
    }
    Some(lo)
}

/// Moller-Trumbore, two-sided; edges count as hits so rays through shared edges never
/// slip between triangles.
fn intersect(tri: &[Point3<f64>; 3], o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
    const EPS: f64 = 1e-12;
    let e1 = tri[1] - tri[0];
    let e2 = tri[2] - tri[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < EPS * e1.norm() * e2.norm() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - tri[0];
    let u = s.dot(&p) * inv;
    if !(-1e-12..=1.0 + 1e-12).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = d.dot(&q) * inv;
    if v < -1e-12 || u + v > 1.0 + 1e-12 {
        return None;
    }
    Some(e2.dot(&q) * inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ObjectSpec, build};

    #[test]
    fn matches_brute_force() {
        let spec: ObjectSpec = serde_json::from_str(
            r#"{"name": "t", "shape": {"kind": "cylinder", "radius": 0.5, "height": 1.0, "bore": 0.2},
                "transform": {"rotate_deg": [30, 10, 5]}}"#,
        )
        .unwrap();
        let obj = build(&spec).unwrap();
        let bvh = Bvh::new(&obj.mesh);
        let c = Point3::new(0.5, 0.5, 0.5);
        for k in 0..200 {
            let a = k as f64 * 0.7;
            let origin = c + 3.0 * Vector3::new(a.cos(), a.sin(), (k as f64 * 0.13).sin());
            let target = c + 0.3 * Vector3::new((a * 3.1).sin(), (a * 1.7).cos(), (a * 0.9).sin());
            let dir = (target - origin).normalize();
            let brute = (0..obj.mesh.triangles.len())
                .filter_map(|t| intersect(&obj.mesh.corners(t), &origin, &dir).filter(|&s| s > 0.0))
                .fold(f64::INFINITY, f64::min);
            let got = bvh
                .cast(&origin, &dir, 0.0, f64::INFINITY)
                .map_or(f64::INFINITY, |h| h.t);
            assert_eq!(got, brute, "ray {k}");
        }
    }
}
