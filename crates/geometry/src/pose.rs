//! Rigid camera-to-world poses in the OpenGL and OpenCV conventions.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::GeometryError;

/// Tolerance on `R^T R = I` when validating a pose. Poses in JSON files are often stored
/// in f32, so their rotations are orthonormal to about 1e-7 only.
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// Axis convention of a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Convention {
    /// OpenGL / Blender / NeRF `transform_matrix`: the camera looks down -z, +x right, +y up.
    OpenGl,
    /// OpenCV / COLMAP / EMAP `camtoworld`: the camera looks down +z, +x right, +y down.
    OpenCv,
}

/// `diag(1, -1, -1)`: flips between the two conventions (it is its own inverse).
fn flip() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// A rigid camera-to-world transform, stored in the OpenCV convention.
///
/// `camera_to_world(p) = R p + t`, where `p` is in the OpenCV camera frame
/// (x right, y down, z forward); `t` is the camera centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PoseRepr", into = "PoseRepr")]
pub struct Pose {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
}

/// Serialised form: the OpenCV camera-to-world matrix, row-major, validated on load.
#[derive(Serialize, Deserialize)]
struct PoseRepr {
    camera_to_world_opencv: [[f64; 4]; 4],
}

impl TryFrom<PoseRepr> for Pose {
    type Error = GeometryError;
    fn try_from(r: PoseRepr) -> Result<Self, Self::Error> {
        let m = Matrix4::from_fn(|i, j| r.camera_to_world_opencv[i][j]);
        Pose::from_matrix(&m, Convention::OpenCv)
    }
}

impl From<Pose> for PoseRepr {
    fn from(p: Pose) -> Self {
        let m = p.to_matrix(Convention::OpenCv);
        PoseRepr {
            camera_to_world_opencv: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
        }
    }
}

impl Pose {
    /// Validates and converts a 4x4 camera-to-world matrix given in `convention`.
    ///
    /// Checks: every entry finite ([`GeometryError::NonFinite`]); bottom row `(0, 0, 0, 1)`,
    /// rotation orthonormal within [`RIGID_TOLERANCE`] and `det > 0`
    /// ([`GeometryError::NonRigid`]). The rotation is kept as given (not re-orthonormalised),
    /// so `to_matrix` returns the input exactly.
    pub fn from_matrix(m: &Matrix4<f64>, convention: Convention) -> Result<Self, GeometryError> {
        if !m.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::non_finite("pose matrix"));
        }
        let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if bottom != [0.0, 0.0, 0.0, 1.0] {
            return Err(GeometryError::NonRigid {
                detail: format!("bottom row is {bottom:?}, expected [0, 0, 0, 1]"),
            });
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
        Self::from_rotation_translation(&r, &t, convention)
    }

    /// Validated constructor from a camera-to-world rotation and the camera centre.
    pub fn from_rotation_translation(
        rotation: &Matrix3<f64>,
        translation: &Vector3<f64>,
        convention: Convention,
    ) -> Result<Self, GeometryError> {
        if !rotation
            .iter()
            .chain(translation.iter())
            .all(|v| v.is_finite())
        {
            return Err(GeometryError::non_finite("pose"));
        }
        let err = (rotation.transpose() * rotation - Matrix3::identity())
            .abs()
            .max();
        if err > RIGID_TOLERANCE {
            return Err(GeometryError::NonRigid {
                detail: format!(
                    "rotation is not orthonormal (max |R^T R - I| = {err:.3e} > {RIGID_TOLERANCE:e}); \
                     scaled or sheared matrices are not camera poses"
                ),
            });
        }
        let det = rotation.determinant();
        if det <= 0.0 {
            return Err(GeometryError::NonRigid {
                detail: format!("rotation has determinant {det:.6}, expected +1 (a reflection?)"),
            });
        }
        let rotation = match convention {
            Convention::OpenCv => *rotation,
            Convention::OpenGl => rotation * flip(),
        };
        Ok(Self {
            rotation,
            translation: *translation,
        })
    }

    /// The identity pose: camera at the origin with the OpenCV axes equal to the world axes.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A camera at `eye` looking at `target`, with `up` pointing up in the image.
    ///
    /// Fails if an input is non-finite, `eye == target`, or `up` is parallel to the view.
    pub fn look_at(
        eye: &Point3<f64>,
        target: &Point3<f64>,
        up: &Vector3<f64>,
    ) -> Result<Self, GeometryError> {
        if !eye
            .iter()
            .chain(target.iter())
            .chain(up.iter())
            .all(|v| v.is_finite())
        {
            return Err(GeometryError::non_finite("look_at input"));
        }
        let forward = target - eye;
        let z = forward
            .try_normalize(1e-12)
            .ok_or_else(|| GeometryError::Degenerate {
                detail: "look_at: eye and target coincide".into(),
            })?;
        // OpenCV axes: x right, y down, z forward; x = y × z with y = -up gives x = z × up.
        let x = z
            .cross(up)
            .try_normalize(1e-9 * up.norm().max(1e-300))
            .ok_or_else(|| GeometryError::Degenerate {
                detail: "look_at: up vector is zero or parallel to the viewing direction".into(),
            })?;
        let y = z.cross(&x);
        Ok(Self {
            rotation: Matrix3::from_columns(&[x, y, z]),
            translation: eye.coords,
        })
    }

    /// The 4x4 camera-to-world matrix in `convention`.
    pub fn to_matrix(&self, convention: Convention) -> Matrix4<f64> {
        let r = self.rotation_in(convention);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Camera centre in world coordinates.
    pub fn center(&self) -> Point3<f64> {
        Point3::from(self.translation)
    }

    /// Camera-to-world rotation in the OpenCV convention (columns: the camera's right, down
    /// and forward axes in world coordinates).
    pub fn rotation(&self) -> Matrix3<f64> {
        self.rotation
    }

    /// Camera-to-world rotation in `convention`.
    pub fn rotation_in(&self, convention: Convention) -> Matrix3<f64> {
        match convention {
            Convention::OpenCv => self.rotation,
            Convention::OpenGl => self.rotation * flip(),
        }
    }

    /// Viewing direction (the camera's +z in OpenCV, -z in OpenGL) in world coordinates.
    pub fn forward(&self) -> Vector3<f64> {
        self.rotation.column(2).into_owned()
    }

    /// World point to the OpenCV camera frame: `R^T (p - t)`.
    pub fn world_to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation.tr_mul(&(p.coords - self.translation)))
    }

    /// OpenCV camera-frame point to world: `R p + t`.
    pub fn camera_to_world(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords + self.translation)
    }

    /// A camera-frame (OpenCV) direction rotated into the world frame.
    pub fn direction_to_world(&self, d: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot_z(a: f64) -> Matrix3<f64> {
        let (s, c) = a.sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    fn gl_matrix() -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot_z(0.3));
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(1.0, 2.0, 3.0));
        m
    }

    #[test]
    fn opengl_opencv_round_trip() {
        let m = gl_matrix();
        let p = Pose::from_matrix(&m, Convention::OpenGl).unwrap();
        assert_eq!(p.to_matrix(Convention::OpenGl), m);
        // The OpenCV matrix of the same camera has its y and z columns negated.
        let cv = p.to_matrix(Convention::OpenCv);
        for i in 0..4 {
            assert_eq!(cv[(i, 0)], m[(i, 0)]);
            assert_eq!(cv[(i, 3)], m[(i, 3)]);
        }
        for i in 0..3 {
            assert_eq!(cv[(i, 1)], -m[(i, 1)]);
            assert_eq!(cv[(i, 2)], -m[(i, 2)]);
        }
        let q = Pose::from_matrix(&cv, Convention::OpenCv).unwrap();
        assert_eq!(p, q);
        assert_eq!(p.center(), Point3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn opengl_identity_looks_down_minus_z() {
        let p = Pose::from_matrix(&Matrix4::identity(), Convention::OpenGl).unwrap();
        assert_eq!(p.forward(), Vector3::new(0.0, 0.0, -1.0));
        // A point above the camera (world +y) has negative OpenCV y (up in the image).
        let c = p.world_to_camera(&Point3::new(0.0, 1.0, -2.0));
        assert_eq!(c, Point3::new(0.0, -1.0, 2.0));
    }

    #[test]
    fn world_camera_round_trip() {
        let p = Pose::from_matrix(&gl_matrix(), Convention::OpenGl).unwrap();
        let w = Point3::new(-0.7, 4.0, 2.5);
        let back = p.camera_to_world(&p.world_to_camera(&w));
        assert!((back - w).norm() < 1e-14);
        assert_eq!(p.world_to_camera(&p.center()), Point3::origin());
    }

    #[test]
    fn rejects_nan() {
        let mut m = gl_matrix();
        m[(1, 2)] = f64::NAN;
        assert!(matches!(
            Pose::from_matrix(&m, Convention::OpenGl),
            Err(GeometryError::NonFinite { .. })
        ));
        m[(1, 2)] = f64::INFINITY;
        assert!(Pose::from_matrix(&m, Convention::OpenCv).is_err());
    }

    #[test]
    fn rejects_non_rigid() {
        let scaled = gl_matrix() * Matrix4::new_scaling(2.0);
        let mut scaled = scaled;
        scaled[(3, 3)] = 1.0;
        assert!(matches!(
            Pose::from_matrix(&scaled, Convention::OpenGl),
            Err(GeometryError::NonRigid { .. })
        ));
        let mut sheared = gl_matrix();
        sheared[(0, 1)] += 0.1;
        assert!(matches!(
            Pose::from_matrix(&sheared, Convention::OpenCv),
            Err(GeometryError::NonRigid { .. })
        ));
        let mut reflected = Matrix4::identity();
        reflected[(2, 2)] = -1.0;
        let e = Pose::from_matrix(&reflected, Convention::OpenCv).unwrap_err();
        assert!(e.to_string().contains("determinant"), "{e}");
        let mut bottom = Matrix4::identity();
        bottom[(3, 0)] = 0.5;
        let e = Pose::from_matrix(&bottom, Convention::OpenCv).unwrap_err();
        assert!(e.to_string().contains("bottom row"), "{e}");
        // f32-level noise is accepted.
        let mut noisy = gl_matrix();
        noisy[(0, 0)] += 1e-7;
        assert!(Pose::from_matrix(&noisy, Convention::OpenGl).is_ok());
    }

    #[test]
    fn look_at_axes() {
        let p = Pose::look_at(
            &Point3::new(0.0, 0.0, 0.0),
            &Point3::new(5.0, 0.0, 0.0),
            &Vector3::new(0.0, 0.0, 1.0),
        )
        .unwrap();
        // Looking along +x with +z up: right = -y, down = -z.
        assert_eq!(
            p.rotation(),
            Matrix3::from_columns(&[
                Vector3::new(0.0, -1.0, 0.0),
                Vector3::new(0.0, 0.0, -1.0),
                Vector3::new(1.0, 0.0, 0.0),
            ])
        );
        assert!(p.rotation().determinant() > 0.0);
        let up = Vector3::new(0.0, 0.0, 1.0);
        assert!(Pose::look_at(&Point3::origin(), &Point3::origin(), &up).is_err());
        assert!(Pose::look_at(&Point3::origin(), &Point3::new(0.0, 0.0, 3.0), &up).is_err());
    }

    #[test]
    fn serde_round_trip_validates() {
        let p = Pose::from_matrix(&gl_matrix(), Convention::OpenGl).unwrap();
        let s = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<Pose>(&s).unwrap(), p);
        let bad = r#"{"camera_to_world_opencv":[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#;
        assert!(serde_json::from_str::<Pose>(bad).is_err());
    }
}
