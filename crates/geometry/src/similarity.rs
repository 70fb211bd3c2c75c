//! Uniform scale plus translation between a capture's world frame and the frame a field is
//! trained in.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Aabb, GeometryError, Pose};

/// `p_out = scale * p_in + offset`: a capture's world frame to the training frame (the
/// region of interest in the unit cube). Rotations are left alone, so camera axes, curve
/// kinds and every ratio of lengths carry over.
///
/// ```
/// use nef_geometry::{Point3, Similarity};
/// let s = Similarity::new(2.0, [0.5, 0.0, 0.0].into()).unwrap();
/// let p = Point3::new(1.0, 2.0, 3.0);
/// assert_eq!(s.apply(&p), Point3::new(2.5, 4.0, 6.0));
/// assert_eq!(s.inverse().apply(&s.apply(&p)), p);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Similarity {
    /// Scale factor (positive).
    pub scale: f64,
    /// Translation after the scale.
    pub offset: Vector3<f64>,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            offset: Vector3::zeros(),
        }
    }

    /// Validated: a finite positive scale and a finite offset.
    pub fn new(scale: f64, offset: Vector3<f64>) -> Result<Self, GeometryError> {
        if !(scale.is_finite() && scale > 0.0 && offset.iter().all(|v| v.is_finite())) {
            return Err(GeometryError::NonFinite {
                what: format!("similarity (scale {scale}, offset {offset:?})"),
            });
        }
        Ok(Self { scale, offset })
    }

    /// The similarity that maps `roi`'s centre to `(0.5, 0.5, 0.5)` and its longest side to 1.
    pub fn into_unit_cube(roi: &Aabb) -> Result<Self, GeometryError> {
        let side = (roi.max - roi.min).max();
        let scale = 1.0 / side;
        let centre = roi.min.coords + 0.5 * (roi.max - roi.min);
        Self::new(scale, Vector3::repeat(0.5) - scale * centre)
    }

    /// Whether this is the identity.
    pub fn is_identity(&self) -> bool {
        self.scale == 1.0 && self.offset == Vector3::zeros()
    }

    /// The mapped point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.scale * p.coords + self.offset)
    }

    /// The inverse map.
    pub fn inverse(&self) -> Self {
        Self {
            scale: 1.0 / self.scale,
            offset: -self.offset / self.scale,
        }
    }

    /// The mapped camera pose: the same orientation at the mapped centre.
    pub fn apply_pose(&self, pose: &Pose) -> Result<Pose, GeometryError> {
        let c = self.apply(&pose.center());
        Pose::from_rotation_translation(
            &pose.rotation_in(crate::Convention::OpenCv),
            &c.coords,
            crate::Convention::OpenCv,
        )
    }

    /// The mapped box.
    pub fn apply_aabb(&self, b: &Aabb) -> Result<Aabb, GeometryError> {
        Aabb::new(self.apply(&b.min), self.apply(&b.max))
    }

    /// Lengths are multiplied by this.
    pub fn length_scale(&self) -> f64 {
        self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_cube_map_and_poses() {
        let roi = Aabb::new(Point3::new(-2.0, 0.0, 1.0), Point3::new(2.0, 1.0, 2.0)).unwrap();
        let s = Similarity::into_unit_cube(&roi).unwrap();
        let b = s.apply_aabb(&roi).unwrap();
        assert!((b.min.x - 0.0).abs() < 1e-12 && (b.max.x - 1.0).abs() < 1e-12);
        assert!((b.min.y - 0.375).abs() < 1e-12 && (b.max.y - 0.625).abs() < 1e-12);
        let pose = Pose::look_at(
            &Point3::new(5.0, 1.0, 0.0),
            &Point3::new(0.0, 0.5, 1.5),
            &Vector3::z(),
        )
        .unwrap();
        let q = s.apply_pose(&pose).unwrap();
        assert_eq!(q.rotation(), pose.rotation());
        assert!((q.center() - s.apply(&pose.center())).norm() < 1e-12);
        assert!(Similarity::new(0.0, Vector3::zeros()).is_err());
        assert!(Similarity::new(1.0, Vector3::new(f64::NAN, 0.0, 0.0)).is_err());
        assert!(Similarity::identity().is_identity());
    }
}
