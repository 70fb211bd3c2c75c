//! NeRF's frames for radiance fields: the recentred, rescaled frame of a forward-facing capture
//! with its normalised device coordinates (NDC), and the unit-sphere frame of an object.

use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Camera, GeometryError, Intrinsics, Pose};

/// The training frame of a forward-facing capture (LLFF), as NeRF builds it: the world is
/// scaled so that the nearest depth bound times 0.75 becomes 1, then rotated and shifted so the
/// average camera sits at the origin looking down -z (OpenGL axes), and rays are mapped to NDC
/// with the near plane at 1: a ray's parameter `t` in \[0, 1\] then runs from the near plane to
/// infinity, linearly in disparity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForwardFacingFrame {
    /// Columns: the average camera's x, y (up), z (backwards) axes in the world.
    pub rotation: [[f64; 3]; 3],
    /// The average camera centre (world).
    pub center: [f64; 3],
    /// World-to-training scale.
    pub scale: f64,
    /// Focal lengths of the NDC projection (pixels).
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// Image size of the NDC projection.
    pub width: f64,
    /// See `width`.
    pub height: f64,
    /// Near plane of the NDC map in the training frame (1 as NeRF).
    pub near: f64,
}

impl ForwardFacingFrame {
    /// NeRF's frame from the cameras, the smallest near bound of the capture and the
    /// intrinsics of the images rays are cast from.
    pub fn from_cameras(
        poses: &[Pose],
        near_bound: f64,
        intrinsics: &Intrinsics,
    ) -> Result<Self, GeometryError> {
        if poses.is_empty() {
            return Err(GeometryError::Degenerate {
                detail: "a forward-facing frame needs at least one camera".into(),
            });
        }
        if !(near_bound.is_finite() && near_bound > 0.0) {
            return Err(GeometryError::Degenerate {
                detail: format!("near bound {near_bound} must be positive"),
            });
        }
        let n = poses.len() as f64;
        let center = poses
            .iter()
            .map(|p| p.center().coords)
            .sum::<Vector3<f64>>()
            / n;
        // OpenCV axes: y down, z forward; NeRF averages OpenGL's up (-y) and backwards (-z).
        let back: Vector3<f64> = poses.iter().map(|p| -p.rotation().column(2)).sum();
        let up: Vector3<f64> = poses.iter().map(|p| -p.rotation().column(1)).sum();
        let z = back
            .try_normalize(1e-12)
            .ok_or_else(|| GeometryError::Degenerate {
                detail: "the cameras' viewing directions cancel out".into(),
            })?;
        let x = up
            .cross(&z)
            .try_normalize(1e-12)
            .ok_or_else(|| GeometryError::Degenerate {
                detail: "the cameras' up and viewing directions are parallel".into(),
            })?;
        let y = z.cross(&x);
        let r = Matrix3::from_columns(&[x, y, z]);
        Ok(Self {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])),
            center: center.into(),
            scale: 1.0 / (near_bound * 0.75),
            fx: intrinsics.fx,
            fy: intrinsics.fy,
            width: f64::from(intrinsics.width),
            height: f64::from(intrinsics.height),
            near: 1.0,
        })
    }

    fn rot(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.rotation[i][j])
    }

    /// A world point in the training frame (before NDC).
    pub fn to_training(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rot().transpose() * (p.coords - Vector3::from(self.center)) * self.scale)
    }

    /// A training-frame point back in the world.
    pub fn to_world(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rot() * (p.coords / self.scale) + Vector3::from(self.center))
    }

    /// The NDC ray `(origin, direction)` of pixel point `(u, v)` of `camera` (world frame):
    /// `origin + t * direction` for `t` in \[0, 1\] runs from the near plane to infinity.
    /// `None` for a ray that does not go away from the near plane.
    pub fn ndc_ray(&self, camera: &Camera, u: f64, v: f64) -> Option<([f32; 3], [f32; 3])> {
        let ray = camera.ray_at(u, v);
        let o = self.to_training(&ray.origin).coords;
        let d = self.rot().transpose() * ray.dir;
        if d.z >= -1e-9 {
            return None;
        }
        // Move the origin to the near plane z = -near (NeRF's ndc_rays).
        let t = -(self.near + o.z) / d.z;
        let o = o + d * t;
        let ax = -2.0 * self.fx / self.width;
        let ay = -2.0 * self.fy / self.height;
        let o_ndc = [ax * o.x / o.z, ay * o.y / o.z, 1.0 + 2.0 * self.near / o.z];
        let d_ndc = [
            ax * (d.x / d.z - o.x / o.z),
            ay * (d.y / d.z - o.y / o.z),
            -2.0 * self.near / o.z,
        ];
        Some((o_ndc.map(|x| x as f32), d_ndc.map(|x| x as f32)))
    }

    /// The world point of NDC point `p` (`p.z < 1`).
    pub fn ndc_to_world(&self, p: [f64; 3]) -> Point3<f64> {
        // z_ndc = 1 + 2 near / z  =>  z = 2 near / (z_ndc - 1); x_ndc = ax x / z.
        let z = 2.0 * self.near / (p[2] - 1.0);
        let ax = -2.0 * self.fx / self.width;
        let ay = -2.0 * self.fy / self.height;
        self.to_world(&Point3::new(p[0] * z / ax, p[1] * z / ay, z))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ndc_rays_pass_through_the_world_points_they_image() {
        let k = Intrinsics::new(400.0, 400.0, 252.0, 189.0, 504, 378).unwrap();
        let poses: Vec<Pose> = (0..3)
            .map(|i| {
                Pose::look_at(
                    &Point3::new(i as f64 - 1.0, 0.3 * i as f64, -10.0),
                    &Point3::new(0.0, 0.0, 20.0),
                    &Vector3::new(0.0, -1.0, 0.0),
                )
                .unwrap()
            })
            .collect();
        let frame = ForwardFacingFrame::from_cameras(&poses, 5.0, &k).unwrap();
        let cam = Camera::new(k, poses[2]);
        for (u, v, depth) in [
            (10.5, 20.5, 7.0),
            (252.0, 189.0, 30.0),
            (500.0, 370.0, 100.0),
        ] {
            let ray = cam.ray_at(u, v);
            let world = ray.at(depth);
            let (o, d) = frame.ndc_ray(&cam, u, v).unwrap();
            // The NDC ray's points map back onto the world ray; find the one at `depth`.
            let back = |t: f64| {
                frame.ndc_to_world(std::array::from_fn(|a| {
                    f64::from(o[a]) + t * f64::from(d[a])
                }))
            };
            let (mut lo, mut hi) = (0.0, 0.999_999);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if (back(mid) - ray.origin).norm() < depth {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let p = back(lo);
            assert!((p - world).norm() < 1e-5 * depth, "{p} vs {world}");
            // t = 0 is the near plane, t -> 1 is infinity.
            assert!((frame.to_training(&back(0.0)).z + 1.0).abs() < 1e-5);
        }
        let p = Point3::new(1.0, 2.0, 3.0);
        assert!((frame.to_world(&frame.to_training(&p)) - p).norm() < 1e-12);
        assert!(ForwardFacingFrame::from_cameras(&[], 1.0, &k).is_err());
    }
}
