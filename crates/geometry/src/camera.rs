//! A pinhole camera: intrinsics plus pose, with pixel rays and projection.

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{GeometryError, Intrinsics, Pose, Ray};

/// A pinhole camera without distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Focal lengths, principal point and image size (continuous, corner-origin pixels).
    pub intrinsics: Intrinsics,
    /// Camera-to-world transform.
    pub pose: Pose,
}

impl Camera {
    /// Bundles intrinsics and pose.
    pub fn new(intrinsics: Intrinsics, pose: Pose) -> Self {
        Self { intrinsics, pose }
    }

    /// World-space ray through the centre of pixel `(i, j)` (column `i`, row `j`).
    pub fn ray(&self, i: u32, j: u32) -> Ray {
        self.ray_at(f64::from(i) + 0.5, f64::from(j) + 0.5)
    }

    /// World-space ray through continuous image point `(u, v)`; origin at the camera centre,
    /// unit direction.
    pub fn ray_at(&self, u: f64, v: f64) -> Ray {
        let k = &self.intrinsics;
        let d_cam = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        Ray {
            origin: self.pose.center(),
            dir: self.pose.direction_to_world(&d_cam).normalize(),
        }
    }

    /// Continuous image coordinates of a world point, or `None` when the point is not in
    /// front of the camera (depth <= 0). The result may lie outside the image; check with
    /// [`Intrinsics::contains`].
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        let c = self.pose.world_to_camera(p);
        if c.z.is_nan() || c.z <= 0.0 {
            return None;
        }
        let k = &self.intrinsics;
        Some(Point2::new(
            k.fx * c.x / c.z + k.cx,
            k.fy * c.y / c.z + k.cy,
        ))
    }

    /// Depth of a world point: its z in the OpenCV camera frame (positive in front).
    pub fn depth(&self, p: &Point3<f64>) -> f64 {
        self.pose.world_to_camera(p).z
    }

    /// The same camera for the image resampled to `width x height`.
    pub fn scaled(&self, width: u32, height: u32) -> Result<Self, GeometryError> {
        Ok(Self {
            intrinsics: self.intrinsics.scaled(width, height)?,
            pose: self.pose,
        })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.intrinsics.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.intrinsics.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Convention;
    use nalgebra::Matrix4;

    fn cv_origin_camera() -> Camera {
        let k = Intrinsics::new(100.0, 100.0, 50.0, 40.0, 100, 80).unwrap();
        Camera::new(k, Pose::identity())
    }

    #[test]
    fn projects_known_point_opencv() {
        let c = cv_origin_camera();
        // u = 100 * 1/10 + 50 = 60, v = 100 * 2/10 + 40 = 60.
        assert_eq!(
            c.project(&Point3::new(1.0, 2.0, 10.0)),
            Some(Point2::new(60.0, 60.0))
        );
        assert_eq!(c.depth(&Point3::new(1.0, 2.0, 10.0)), 10.0);
        assert_eq!(c.project(&Point3::new(1.0, 2.0, -10.0)), None);
        assert_eq!(c.project(&Point3::new(1.0, 2.0, 0.0)), None);
    }

    #[test]
    fn projects_known_point_opengl() {
        // Blender-style camera at (0, 0, 5) looking down -z, +y up.
        let mut m = Matrix4::identity();
        m[(2, 3)] = 5.0;
        let pose = Pose::from_matrix(&m, Convention::OpenGl).unwrap();
        let k = Intrinsics::new(100.0, 100.0, 50.0, 50.0, 100, 100).unwrap();
        let c = Camera::new(k, pose);
        // Camera frame (OpenCV): (1, -1, 5) -> u = 20 + 50 = 70, v = -20 + 50 = 30.
        assert_eq!(
            c.project(&Point3::new(1.0, 1.0, 0.0)),
            Some(Point2::new(70.0, 30.0))
        );
        assert_eq!(c.depth(&Point3::new(1.0, 1.0, 0.0)), 5.0);
    }

    #[test]
    fn ray_of_known_pixel() {
        let c = cv_origin_camera();
        // Pixel (69, 29): centre (69.5, 29.5) -> direction (0.195, -0.105, 1) / norm.
        let r = c.ray(69, 29);
        let n = (0.195f64 * 0.195 + 0.105 * 0.105 + 1.0).sqrt();
        let want = Vector3::new(0.195 / n, -0.105 / n, 1.0 / n);
        assert!((r.dir - want).norm() < 1e-15, "{:?}", r.dir);
        assert_eq!(r.origin, Point3::origin());
        // The principal point's ray is the optical axis.
        assert_eq!(c.ray_at(50.0, 40.0).dir, Vector3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn project_inverts_ray_for_many_pixels() {
        let k = Intrinsics::from_fov_x(0.69, 64, 48).unwrap();
        let pose = Pose::look_at(
            &Point3::new(3.0, -2.0, 1.5),
            &Point3::new(0.5, 0.5, 0.5),
            &Vector3::new(0.0, 0.0, 1.0),
        )
        .unwrap();
        let c = Camera::new(k, pose);
        for j in (0..48).step_by(3) {
            for i in (0..64).step_by(3) {
                for t in [0.5, 2.0, 7.0] {
                    let p = c.project(&c.ray(i, j).at(t)).unwrap();
                    let want = Intrinsics::pixel_center(i, j);
                    assert!((p - want).norm() < 1e-9, "pixel ({i},{j}) t={t}: {p}");
                }
            }
        }
    }

    #[test]
    fn same_physical_camera_same_ray_in_both_conventions() {
        let k = Intrinsics::from_fov_x(0.8, 32, 32).unwrap();
        let a = Pose::look_at(
            &Point3::new(1.0, 4.0, 2.0),
            &Point3::new(0.5, 0.5, 0.5),
            &Vector3::new(0.0, 0.0, 1.0),
        )
        .unwrap();
        let gl = Pose::from_matrix(&a.to_matrix(Convention::OpenGl), Convention::OpenGl).unwrap();
        let cv = Pose::from_matrix(&a.to_matrix(Convention::OpenCv), Convention::OpenCv).unwrap();
        let (cg, cc) = (Camera::new(k, gl), Camera::new(k, cv));
        for (i, j) in [(0, 0), (31, 0), (7, 19), (31, 31)] {
            assert_eq!(cg.ray(i, j), cc.ray(i, j));
        }
        // In OpenGL terms the camera looks down its own -z column.
        let m = a.to_matrix(Convention::OpenGl);
        let minus_z = -Vector3::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]);
        assert!((cg.ray_at(16.0, 16.0).dir - minus_z).norm() < 1e-15);
    }

    #[test]
    fn scaled_camera_keeps_rays() {
        let k = Intrinsics::from_fov_x(0.69, 800, 800).unwrap();
        let c = Camera::new(k, Pose::identity());
        let h = c.scaled(400, 400).unwrap();
        // The same continuous image point (scaled) gives the same ray.
        assert!((c.ray_at(123.0, 456.0).dir - h.ray_at(61.5, 228.0).dir).norm() < 1e-15);
        assert_eq!((h.width(), h.height()), (400, 400));
    }
}
