//! Closest-hit ray casting against a triangle mesh: parry's `TriMesh` (a BVH over the
//! triangles, two-sided triangle tests).

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::{CompositeShapeRef, TriMesh};

use crate::Mesh;

/// A ray hit: distance along the (unit) ray and the triangle index in the mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin.
    pub t: f64,
    /// Index of the triangle in the mesh the caster was built from.
    pub triangle: usize,
}

/// A mesh prepared for ray casting (parry's `TriMesh`, triangles in the mesh's order).
#[derive(Debug, Clone)]
pub struct RayCaster {
    mesh: Option<TriMesh>,
}

impl RayCaster {
    /// Builds the hierarchy. An empty mesh gives a caster that hits nothing.
    pub fn new(mesh: &Mesh) -> Self {
        // Without flags parry keeps every triangle, in order (so its part ids are the mesh's
        // triangle indices), and its only refusal is an empty index list.
        let mesh = TriMesh::new(mesh.vertices.clone(), mesh.triangles.clone()).ok();
        Self { mesh }
    }

    /// Closest hit with `t` in `[0, t_max]` of the ray `origin + t dir`.
    pub fn cast(&self, origin: &Point3<f64>, dir: &Vector3<f64>, t_max: f64) -> Option<Hit> {
        let mesh = self.mesh.as_ref()?;
        let ray = Ray::new(*origin, *dir);
        CompositeShapeRef(mesh)
            .cast_local_ray(&ray, t_max, false)
            .map(|(triangle, t)| Hit {
                t,
                triangle: triangle as usize,
            })
    }

    /// Whether the ray hits anything with `t` in `[0, t_max]`.
    pub fn hits(&self, origin: &Point3<f64>, dir: &Vector3<f64>, t_max: f64) -> bool {
        self.mesh
            .as_ref()
            .is_some_and(|m| m.intersects_local_ray(&Ray::new(*origin, *dir), t_max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ObjectSpec, build};

    /// Moller-Trumbore, two-sided, edges inclusive.
    fn intersect(tri: &[Point3<f64>; 3], o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let e1 = tri[1] - tri[0];
        let e2 = tri[2] - tri[0];
        let p = d.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-12 * e1.norm() * e2.norm() {
            return None;
        }
        let s = o - tri[0];
        let u = s.dot(&p) / det;
        let q = s.cross(&e1);
        let v = d.dot(&q) / det;
        if !(-1e-12..=1.0 + 1e-12).contains(&u) || v < -1e-12 || u + v > 1.0 + 1e-12 {
            return None;
        }
        Some(e2.dot(&q) / det)
    }

    #[test]
    fn matches_brute_force() {
        let spec: ObjectSpec = serde_json::from_str(
            r#"{"name": "t", "shape": {"kind": "cylinder", "radius": 0.5, "height": 1.0, "bore": 0.2},
                "transform": {"rotate_deg": [30, 10, 5]}}"#,
        )
        .unwrap();
        let obj = build(&spec).unwrap();
        let caster = RayCaster::new(&obj.mesh);
        let c = Point3::new(0.5, 0.5, 0.5);
        for k in 0..200 {
            let a = k as f64 * 0.7;
            let origin = c + 3.0 * Vector3::new(a.cos(), a.sin(), (k as f64 * 0.13).sin());
            let target = c + 0.3 * Vector3::new((a * 3.1).sin(), (a * 1.7).cos(), (a * 0.9).sin());
            let dir = (target - origin).normalize();
            let brute = (0..obj.mesh.triangles.len())
                .filter_map(|t| {
                    intersect(&obj.mesh.corners(t), &origin, &dir)
                        .filter(|&s| s > 0.0)
                        .map(|s| (s, t))
                })
                .fold(
                    (f64::INFINITY, usize::MAX),
                    |a, b| if b.0 < a.0 { b } else { a },
                );
            let got = caster.cast(&origin, &dir, f64::INFINITY);
            match got {
                Some(h) => {
                    assert!(
                        (h.t - brute.0).abs() < 1e-9,
                        "ray {k}: {} vs {}",
                        h.t,
                        brute.0
                    );
                    assert_eq!(h.triangle, brute.1, "ray {k}");
                }
                None => assert_eq!(brute.0, f64::INFINITY, "ray {k} missed"),
            }
            assert_eq!(caster.hits(&origin, &dir, f64::INFINITY), got.is_some());
        }
        let empty = Mesh {
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
        let none = RayCaster::new(&empty);
        assert!(none.cast(&c, &Vector3::x(), 1.0).is_none());
    }
}
