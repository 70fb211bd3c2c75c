//! Analytic edge fields with a known answer, for tests, benches and examples.
//!
//! A [`TubeField`] is a Gaussian tube of density around line segments and circles:
//! `e(p) = peak * exp(-d(p)^2 / (2 sigma^2))` with `d` the distance to the nearest primitive.
//! Its ridge is exactly the primitives, and the density exceeds `t` within
//! [`TubeField::radius_at`]`(t)` of them.

use nalgebra::{Point3, Vector3};
use nef_field::EdgeDensity;

/// A curve the density is centred on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// The segment from `a` to `b`.
    Segment {
        /// One end.
        a: Point3<f64>,
        /// The other end.
        b: Point3<f64>,
    },
    /// A circle of `radius` around `centre` in the plane normal to `normal`.
    Circle {
        /// Centre.
        centre: Point3<f64>,
        /// Unit normal of the circle's plane.
        normal: Vector3<f64>,
        /// Radius.
        radius: f64,
    },
}

impl Primitive {
    /// Euclidean distance from `p` to the primitive.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        match self {
            Primitive::Segment { a, b } => {
                let ab = b - a;
                let len2 = ab.norm_squared();
                let t = if len2 > 0.0 {
                    ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (p - (a + t * ab)).norm()
            }
            Primitive::Circle {
                centre,
                normal,
                radius,
            } => {
                let q = p - centre;
                let h = q.dot(normal);
                let rho = (q - h * normal).norm();
                (h * h + (rho - radius).powi(2)).sqrt()
            }
        }
    }
}

/// A Gaussian tube of density around a set of primitives.
#[derive(Debug, Clone, PartialEq)]
pub struct TubeField {
    /// The curves.
    pub primitives: Vec<Primitive>,
    /// The tube's Gaussian width (world units).
    pub sigma: f64,
    /// Density on the centre line, in (0, 1].
    pub peak: f64,
}

impl TubeField {
    /// A tube of width `sigma` and peak density 1.
    pub fn new(primitives: Vec<Primitive>, sigma: f64) -> Self {
        Self {
            primitives,
            sigma,
            peak: 1.0,
        }
    }

    /// The distance from the primitives at which the density falls to `t` (0 if `t >= peak`).
    pub fn radius_at(&self, t: f64) -> f64 {
        if t >= self.peak || t <= 0.0 {
            return 0.0;
        }
        self.sigma * (2.0 * (self.peak / t).ln()).sqrt()
    }

    /// Distance from `p` to the nearest primitive (infinity when there are none).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.primitives
            .iter()
            .map(|q| q.distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

impl EdgeDensity for TubeField {
    fn density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        let k = -0.5 / (self.sigma * self.sigma);
        for (p, e) in positions.iter().zip(edge.iter_mut()) {
            let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let d = self.distance(&q);
            *e = (self.peak * (k * d * d).exp()) as f32;
        }
    }
}

/// The 12 edges of the box `[lo, hi]`.
pub fn box_edges(lo: Point3<f64>, hi: Point3<f64>) -> Vec<Primitive> {
    let corner = |m: usize| {
        Point3::new(
            if m & 1 == 0 { lo.x } else { hi.x },
            if m & 2 == 0 { lo.y } else { hi.y },
            if m & 4 == 0 { lo.z } else { hi.z },
        )
    };
    let mut edges = Vec::with_capacity(12);
    for m in 0..8usize {
        for bit in [1usize, 2, 4] {
            if m & bit == 0 {
                edges.push(Primitive::Segment {
                    a: corner(m),
                    b: corner(m | bit),
                });
            }
        }
    }
    edges
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_and_radius() {
        let s = Primitive::Segment {
            a: Point3::new(0.0, 0.0, 0.0),
            b: Point3::new(1.0, 0.0, 0.0),
        };
        assert!((s.distance(&Point3::new(0.5, 0.3, 0.4)) - 0.5).abs() < 1e-12);
        assert!((s.distance(&Point3::new(2.0, 0.0, 0.0)) - 1.0).abs() < 1e-12);
        let c = Primitive::Circle {
            centre: Point3::new(0.5, 0.5, 0.5),
            normal: Vector3::z(),
            radius: 0.3,
        };
        assert!((c.distance(&Point3::new(0.8, 0.5, 0.6)) - 0.1).abs() < 1e-12);
        assert_eq!(
            box_edges(Point3::origin(), Point3::new(1.0, 1.0, 1.0)).len(),
            12
        );
        let f = TubeField::new(vec![s], 0.01);
        let r = f.radius_at(0.7);
        let mut e = [0f32];
        f.density(&[[0.5, r as f32, 0.0]], &mut e);
        assert!((e[0] - 0.7).abs() < 1e-4);
    }
}
