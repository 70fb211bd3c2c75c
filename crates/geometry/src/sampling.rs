//! Evenly spread viewpoints on a sphere.

use nalgebra::{Point3, Vector3};

use crate::{Camera, GeometryError, Intrinsics, Pose};

/// `n` points evenly spread on the sphere of `radius` around `center`, on the golden-angle
/// (Fibonacci) spiral: point `k` has `z = 1 - 2 (k + 0.5) / n` and azimuth `k * golden angle`.
/// The half-step offset keeps every point off the poles.
pub fn fibonacci_sphere(n: usize, radius: f64, center: Point3<f64>) -> Vec<Point3<f64>> {
    let golden_angle = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let kf = k as f64;
            let z = 1.0 - 2.0 * (kf + 0.5) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let (s, c) = (kf * golden_angle).sin_cos();
            center + radius * Vector3::new(r * c, r * s, z)
        })
        .collect()
}

/// `n` cameras on [`fibonacci_sphere`] looking at `target`, with world +z up in the image
/// (+y when a view is vertical). Fails on a non-positive or non-finite radius.
pub fn fibonacci_cameras(
    n: usize,
    radius: f64,
    target: Point3<f64>,
    intrinsics: Intrinsics,
) -> Result<Vec<Camera>, GeometryError> {
    if !radius.is_finite() || radius <= 0.0 {
        return Err(GeometryError::Degenerate {
            detail: format!("camera sphere radius must be positive and finite, got {radius}"),
        });
    }
    fibonacci_sphere(n, radius, target)
        .iter()
        .map(|eye| Ok(Camera::new(intrinsics, orbit_pose(eye, &target)?)))
        .collect()
}

/// `look_at` with +z up, or +y up when the view is (nearly) vertical.
fn orbit_pose(eye: &Point3<f64>, target: &Point3<f64>) -> Result<Pose, GeometryError> {
    let view = target - eye;
    let z_up = Vector3::z();
    // Within ~1e-6 rad of vertical, +z is too close to the view to define "up".
    let up = if view.cross(&z_up).norm() < 1e-6 * view.norm() {
        Vector3::y()
    } else {
        z_up
    };
    Pose::look_at(eye, target, &up)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_on_sphere_and_spread() {
        let c = Point3::new(0.5, 0.5, 0.5);
        let pts = fibonacci_sphere(50, 4.0, c);
        assert_eq!(pts.len(), 50);
        for p in &pts {
            assert!(((p - c).norm() - 4.0).abs() < 1e-12);
        }
        // Well spread: the closest pair of 50 points on a radius-4 sphere is far from 0, and
        // the mean is near the centre.
        let mut min_d = f64::INFINITY;
        for (a, p) in pts.iter().enumerate() {
            for q in &pts[a + 1..] {
                min_d = min_d.min((p - q).norm());
            }
        }
        // Ideal spacing for 50 points on area 4 pi 16 is about sqrt(4 pi 16 / 50) = 2.0.
        assert!(min_d > 1.3, "closest pair {min_d}");
        let mean = pts.iter().fold(Vector3::zeros(), |s, p| s + (p - c)) / 50.0;
        assert!(mean.norm() < 0.1, "mean offset {mean}");
        // First point: z = 1 - 1/50 = 0.98, azimuth 0.
        let r0 = (1.0f64 - 0.98 * 0.98).sqrt();
        assert!((pts[0] - (c + 4.0 * Vector3::new(r0, 0.0, 0.98))).norm() < 1e-12);
        assert!(fibonacci_sphere(0, 1.0, c).is_empty());
    }

    #[test]
    fn cameras_look_at_target() {
        let k = Intrinsics::from_fov_x(0.69, 64, 64).unwrap();
        let t = Point3::new(0.5, 0.5, 0.5);
        // n = 1 puts the single camera at the equator; n = 2 gives near-vertical views.
        for n in [1, 2, 20] {
            let cams = fibonacci_cameras(n, 4.0, t, k).unwrap();
            assert_eq!(cams.len(), n);
            for cam in &cams {
                let p = cam.project(&t).unwrap();
                assert!(
                    (p.x - 32.0).abs() < 1e-9 && (p.y - 32.0).abs() < 1e-9,
                    "{p}"
                );
                assert!((cam.depth(&t) - 4.0).abs() < 1e-12);
                // World +z projects upward in the image (smaller v) unless the view is vertical.
                let up = cam.project(&(t + Vector3::new(0.0, 0.0, 0.1))).unwrap();
                assert!(up.y < p.y);
            }
        }
        assert!(fibonacci_cameras(3, 0.0, t, k).is_err());
    }

    #[test]
    fn vertical_view_falls_back_to_y_up() {
        // A camera straight above the target: look_at with +z up would fail.
        let eye = Point3::new(0.0, 0.0, 5.0);
        assert!(Pose::look_at(&eye, &Point3::origin(), &Vector3::z()).is_err());
        let p = orbit_pose(&eye, &Point3::origin()).unwrap();
        assert_eq!(p.forward(), Vector3::new(0.0, 0.0, -1.0));
        // Image "up" (-y in OpenCV) is world +y.
        assert_eq!(-p.rotation().column(1), Vector3::y());
    }
}
