#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod camera;
mod error;
mod intrinsics;
mod ndc;
mod pose;
mod ray;
mod sampling;
mod similarity;

pub use camera::Camera;
pub use error::GeometryError;
pub use intrinsics::Intrinsics;
pub use ndc::ForwardFacingFrame;
pub use pose::{Convention, Pose, RIGID_TOLERANCE};
pub use ray::{Aabb, Ray};
pub use sampling::{fibonacci_cameras, fibonacci_sphere};
pub use similarity::Similarity;

pub use nalgebra::{Matrix3, Matrix4, Point2, Point3, Vector3};
