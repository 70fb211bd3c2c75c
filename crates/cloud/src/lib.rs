//! # nef-cloud
//!
//! 3D point clouds for the NEF pipeline: an in-memory [`PointCloud`] (points
//! in the world frame plus named per-point scalars such as `density`), a PLY
//! reader and writer, the coordinate [`Frame`]s of the original NEF's files,
//! and [`write_atomic`], the atomic-output helper the other crates reuse.
//!
//! ## PLY support
//!
//! [`read_ply`] reads `ascii`, `binary_little_endian` and `binary_big_endian`
//! PLY 1.0 files: any header comments, scalar properties of every PLY type
//! (`char` ... `double` and the `int8` ... `float64` aliases), list properties
//! and any other elements (faces, edges), which are parsed and skipped. The
//! `vertex` element must have `x`, `y`, `z`; its other scalar properties are
//! kept. Malformed files give a [`CloudError::Parse`] naming the file and, for
//! text, the line; a NaN or infinite coordinate gives
//! [`CloudError::NonFinite`] naming the point.
//!
//! [`write_ply`] writes ASCII or binary, atomically: a failed write never
//! leaves a partial file behind.
//!
//! ## Frames
//!
//! In memory everything is in the world frame. A [`Frame`] says how a file
//! stores coordinates: `world` as is, or the original NEF's voxel indices
//! (`nef-voxel256`: 256^3 grid over `[-1.2, 1.2]^3`, `(y, x, z)` order,
//! `world = v / 256 * 2.4 - 1.2`; `nef-voxel256-exact`: the true voxel
//! centre `-1.2 + v * 2.4 / 255`). Readers convert to world, writers from it.
//!
//! ## Example
//!
//! ```
//! use nalgebra::Point3;
//! use nef_cloud::{read_ply, write_ply, Frame, PlyEncoding, PointCloud};
//!
//! # fn main() -> Result<(), nef_cloud::CloudError> {
//! let cloud = PointCloud::new(vec![Point3::new(0.5, 0.25, 1.0), Point3::new(0.0, 1.0, 0.5)])
//!     .with_property("density", vec![0.9, 0.75])?;
//!
//! let dir = tempfile::tempdir().expect("temp dir");
//! let path = dir.path().join("edges.ply");
//! write_ply(&path, &cloud, Frame::World, PlyEncoding::BinaryLittleEndian)?;
//!
//! let back = read_ply(&path, Frame::World)?;
//! assert_eq!(back, cloud);
//! assert_eq!(back.property("density"), Some(&[0.9, 0.75][..]));
//!
//! // The original NEF's files hold (y, x, z) voxel indices.
//! let w = Frame::NefVoxel256.to_world(&Point3::new(128.0, 64.0, 0.0));
//! assert_eq!(w, Point3::new(64.0 / 256.0 * 2.4 - 1.2, 0.0, -1.2));
//! # Ok(())
//! # }
//! ```

mod atomic;
mod cloud;
mod error;
mod frame;
mod ply;

pub use atomic::write_atomic;
pub use cloud::{PointCloud, Property};
pub use error::CloudError;
pub use frame::Frame;
pub use ply::{PlyEncoding, read_ply, read_ply_from, write_ply, write_ply_to};
