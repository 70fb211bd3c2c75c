//! Rays and axis-aligned boxes.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::GeometryError;

/// A half-line `origin + t * dir`, `t >= 0`, with a unit-length `dir`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ray {
    /// Start point.
    pub origin: Point3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
}

impl Ray {
    /// A ray with `dir` normalised; fails on a zero or non-finite direction.
    pub fn new(origin: Point3<f64>, dir: Vector3<f64>) -> Result<Self, GeometryError> {
        if !origin.iter().chain(dir.iter()).all(|v| v.is_finite()) {
            return Err(GeometryError::non_finite("ray"));
        }
        let dir = dir
            .try_normalize(0.0)
            .ok_or_else(|| GeometryError::Degenerate {
                detail: "ray direction is zero".into(),
            })?;
        Ok(Self { origin, dir })
    }

    /// The point at parameter `t` (distance `t` from the origin, since `dir` is unit).
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.origin + self.dir * t
    }
}

/// An axis-aligned box `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AabbRepr", into = "AabbRepr")]
pub struct Aabb {
    /// Lower corner.
    pub min: Point3<f64>,
    /// Upper corner.
    pub max: Point3<f64>,
}

/// `{"min": [x, y, z], "max": [x, y, z]}`; also read as `[[x, y, z], [x, y, z]]` (the form
/// older checkpoints and scene files use).
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum AabbRepr {
    Named { min: [f64; 3], max: [f64; 3] },
    Corners([[f64; 3]; 2]),
}

impl TryFrom<AabbRepr> for Aabb {
    type Error = GeometryError;
    fn try_from(r: AabbRepr) -> Result<Self, Self::Error> {
        let (min, max) = match r {
            AabbRepr::Named { min, max } => (min, max),
            AabbRepr::Corners([min, max]) => (min, max),
        };
        Aabb::new(Point3::from(min), Point3::from(max))
    }
}

impl From<Aabb> for AabbRepr {
    fn from(b: Aabb) -> Self {
        AabbRepr::Named {
            min: b.min.coords.into(),
            max: b.max.coords.into(),
        }
    }
}

impl Aabb {
    /// Validated constructor: finite corners with `min <= max` on every axis (flat boxes allowed).
    pub fn new(min: Point3<f64>, max: Point3<f64>) -> Result<Self, GeometryError> {
        if !min.iter().chain(max.iter()).all(|v| v.is_finite()) {
            return Err(GeometryError::non_finite("box corners"));
        }
        if (0..3).any(|a| min[a] > max[a]) {
            return Err(GeometryError::InvalidBox {
                detail: format!("min {min} exceeds max {max} on some axis"),
            });
        }
        Ok(Self { min, max })
    }

    /// The cube `[lo, hi]^3`.
    pub fn cube(lo: f64, hi: f64) -> Result<Self, GeometryError> {
        Self::new(Point3::new(lo, lo, lo), Point3::new(hi, hi, hi))
    }

    /// Entry and exit parameters `(t_near, t_far)` of `ray` through the box (slab method),
    /// with `t_near` clamped to 0 when the origin is inside; `None` when the ray misses or
    /// the box lies behind it.
    pub fn intersect(&self, ray: &Ray) -> Option<(f64, f64)> {
        let mut t0 = 0.0f64;
        let mut t1 = f64::INFINITY;
        for a in 0..3 {
            let (o, d) = (ray.origin[a], ray.dir[a]);
            if d == 0.0 {
                // Parallel to this slab: either always inside it or never (avoids 0 * inf).
                if o < self.min[a] || o > self.max[a] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d;
            let (mut ta, mut tb) = ((self.min[a] - o) * inv, (self.max[a] - o) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        // NaN input (origin or dir) fails every comparison above; reject it here.
        (t0 <= t1).then_some((t0, t1))
    }

    /// Whether `p` lies in the closed box.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }

    /// Box centre.
    pub fn center(&self) -> Point3<f64> {
        nalgebra::center(&self.min, &self.max)
    }

    /// Side lengths `max - min`.
    pub fn extent(&self) -> Vector3<f64> {
        self.max - self.min
    }

    /// The box grown by `margin` on every side. A negative margin shrinks it; shrinking
    /// past zero width collapses that axis to the centre rather than inverting the box.
    pub fn padded(&self, margin: f64) -> Self {
        let c = self.center();
        let mut min = self.min;
        let mut max = self.max;
        for a in 0..3 {
            min[a] = (self.min[a] - margin).min(c[a]);
            max[a] = (self.max[a] + margin).max(c[a]);
        }
        Self { min, max }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit() -> Aabb {
        Aabb::cube(0.0, 1.0).unwrap()
    }

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray::new(Point3::from(o), Vector3::from(d)).unwrap()
    }

    #[test]
    fn ray_normalises() {
        let r = ray([1.0, 0.0, 0.0], [0.0, 3.0, 4.0]);
        assert_eq!(r.dir, Vector3::new(0.0, 0.6, 0.8));
        assert_eq!(r.at(5.0), Point3::new(1.0, 3.0, 4.0));
        assert!(Ray::new(Point3::origin(), Vector3::zeros()).is_err());
        assert!(Ray::new(Point3::origin(), Vector3::new(f64::NAN, 0.0, 1.0)).is_err());
    }

    #[test]
    fn axis_ray_hits() {
        // Along +x through the middle, starting 2 before the box: enters at 2, leaves at 3.
        assert_eq!(
            unit().intersect(&ray([-2.0, 0.5, 0.5], [1.0, 0.0, 0.0])),
            Some((2.0, 3.0))
        );
        // Reverse direction from the other side.
        assert_eq!(
            unit().intersect(&ray([3.0, 0.5, 0.5], [-1.0, 0.0, 0.0])),
            Some((2.0, 3.0))
        );
    }

    #[test]
    fn origin_inside_clamps_near() {
        assert_eq!(
            unit().intersect(&ray([0.5, 0.5, 0.5], [0.0, 0.0, 1.0])),
            Some((0.0, 0.5))
        );
    }

    #[test]
    fn diagonal_hit() {
        let (t0, t1) = unit()
            .intersect(&ray([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]))
            .unwrap();
        let s3 = 3f64.sqrt();
        assert!((t0 - s3).abs() < 1e-15 && (t1 - 2.0 * s3).abs() < 1e-15);
    }

    #[test]
    fn misses() {
        // Parallel to x, outside the y slab.
        assert_eq!(
            unit().intersect(&ray([-2.0, 1.5, 0.5], [1.0, 0.0, 0.0])),
            None
        );
        // Box behind the ray.
        assert_eq!(
            unit().intersect(&ray([2.0, 0.5, 0.5], [1.0, 0.0, 0.0])),
            None
        );
        // Passing beside a corner.
        assert_eq!(
            unit().intersect(&ray([-1.0, 0.5, 0.5], [1.0, 1.0, 0.0])),
            None
        );
        // Skew ray missing the box.
        assert_eq!(
            unit().intersect(&ray([0.5, -1.0, 0.5], [0.0, 1.0, 1.0])),
            None
        );
    }

    #[test]
    fn zero_components_on_boundary() {
        // Grazing along the face y = 1: the closed box counts it as a hit.
        assert_eq!(
            unit().intersect(&ray([-1.0, 1.0, 0.5], [1.0, 0.0, 0.0])),
            Some((1.0, 2.0))
        );
    }

    #[test]
    fn box_helpers() {
        let b = Aabb::new(Point3::new(-1.0, 0.0, 2.0), Point3::new(1.0, 4.0, 3.0)).unwrap();
        assert_eq!(b.center(), Point3::new(0.0, 2.0, 2.5));
        assert_eq!(b.extent(), Vector3::new(2.0, 4.0, 1.0));
        assert!(b.contains(&Point3::new(1.0, 4.0, 3.0)));
        assert!(!b.contains(&Point3::new(1.0, 4.0, 3.1)));
        let p = b.padded(0.5);
        assert_eq!(p.min, Point3::new(-1.5, -0.5, 1.5));
        assert_eq!(p.max, Point3::new(1.5, 4.5, 3.5));
        let s = b.padded(-0.75);
        assert_eq!(s.min, Point3::new(-0.25, 0.75, 2.5));
        assert_eq!(s.max, Point3::new(0.25, 3.25, 2.5));
        assert!(Aabb::new(Point3::new(1.0, 0.0, 0.0), Point3::origin()).is_err());
        assert!(Aabb::cube(f64::NAN, 1.0).is_err());
    }
}
