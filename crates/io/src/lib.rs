#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod atomic;
mod error;
mod lock;
mod staging;

pub use atomic::write_atomic;
pub use error::IoError;
pub use lock::OutputLock;
pub use staging::StagedDir;
