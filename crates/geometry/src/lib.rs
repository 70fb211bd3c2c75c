//! # nef-geometry
//!
//! Pinhole cameras for NEF (Neural Edge Fields): intrinsics, rigid camera-to-world poses in
//! the OpenGL/Blender and OpenCV conventions, pixel rays, projection, ray-box intersection
//! and Fibonacci-sphere viewpoints.
//!
//! ## Conventions
//!
//! * **Pixels** are continuous with the origin at the top-left image *corner*: pixel
//!   `(i, j)` (column, row) has its centre at `(i + 0.5, j + 0.5)`, so a centred 800 px
//!   camera has `cx = cy = 400`. OpenCV `K` matrices put pixel centres at integers;
//!   [`Intrinsics::from_opencv_matrix`] and [`Intrinsics::to_opencv_matrix`] add and remove
//!   the half pixel.
//! * **Poses** are camera-to-world and stored in the OpenCV convention (camera looks down
//!   +z, +y down in the image). NeRF/Blender `transform_matrix` uses OpenGL (looks down -z,
//!   +y up); [`Pose::from_matrix`] converts by right-multiplying the rotation by
//!   `diag(1, -1, -1)`, and [`Pose::to_matrix`] converts back.
//! * **Inputs are validated**: constructors return [`GeometryError`] for NaN, non-rigid
//!   poses, zero-size images or inverted boxes rather than panicking.
//!
//! ## Example
//!
//! ```
//! use nef_geometry::{Aabb, Camera, Convention, Intrinsics, Matrix4, Point3, Pose};
//!
//! # fn main() -> Result<(), nef_geometry::GeometryError> {
//! // A Blender camera 4 units up the +z axis looking down at the origin.
//! let mut m = Matrix4::identity();
//! m[(2, 3)] = 4.0;
//! let pose = Pose::from_matrix(&m, Convention::OpenGl)?;
//! let cam = Camera::new(Intrinsics::from_fov_x(0.6911, 800, 800)?, pose);
//!
//! // The ray through the centre of pixel (399, 399) hits the origin's neighbourhood...
//! let ray = cam.ray(399, 399);
//! let (t_near, t_far) = Aabb::cube(-0.5, 0.5)?.intersect(&ray).expect("ray hits the box");
//! assert!((t_near - 3.5).abs() < 1e-3 && (t_far - 4.5).abs() < 1e-3);
//!
//! // ...and projecting a point on it lands back on that pixel centre.
//! let uv = cam.project(&ray.at(4.0)).expect("in front of the camera");
//! assert!((uv.x - 399.5).abs() < 1e-9 && (uv.y - 399.5).abs() < 1e-9);
//!
//! // Halving the image halves focal length and principal point.
//! let small = cam.scaled(400, 400)?;
//! assert_eq!(small.intrinsics.cx, 200.0);
//! assert_eq!(cam.project(&Point3::origin()).map(|p| (p.x, p.y)), Some((400.0, 400.0)));
//! # Ok(())
//! # }
//! ```

mod camera;
mod error;
mod intrinsics;
mod pose;
mod ray;
mod sampling;

pub use camera::Camera;
pub use error::GeometryError;
pub use intrinsics::Intrinsics;
pub use pose::{Convention, Pose, RIGID_TOLERANCE};
pub use ray::{Aabb, Ray};
pub use sampling::{fibonacci_cameras, fibonacci_sphere};

pub use nalgebra::{Matrix3, Matrix4, Point2, Point3, Vector3};
