#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod cloud;
mod error;
mod frame;
mod ply;

pub use cloud::{PointCloud, Property};
pub use error::CloudError;
pub use frame::Frame;
pub use ply::{PlyEncoding, read_ply, read_ply_from, write_ply, write_ply_to};
