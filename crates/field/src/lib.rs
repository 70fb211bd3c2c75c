#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod adam;
mod encoding;
mod error;
mod field;
pub mod gradcheck;
mod hashgrid;
pub mod layers;
mod mlp;
mod radiance;
mod spec;
mod voxel;

pub use adam::{Adam, AdamConfig, MASK_BITS, TouchMask, mask_words, merge_masked};
pub use encoding::FrequencyEncoding;
pub use error::FieldError;
pub use field::{
    CHECKPOINT_VERSION, CheckpointFamily, CheckpointMeta, EdgeDensity, Field, FieldCheckpoint,
    checkpoint_family,
};
pub use hashgrid::{HashGridConfig, HashGridField, HashGridTape, TouchedSet};
pub use layers::Linear;
pub use mlp::{NefMlp, NefMlpConfig, NefMlpTape};
pub use radiance::{
    RADIANCE_CHANNELS, RADIANCE_CHECKPOINT_VERSION, RadianceCheckpoint, RadianceField,
    RadianceGrad, RadianceGrid, RadianceGridConfig, RadianceGridTape, RadianceSample, RadianceTape,
    inverse_softplus,
};
pub use spec::{AnyField, FieldKind, FieldSpec, SpecField};
pub use voxel::{VoxelConfig, VoxelField, VoxelLayout, VoxelTape};
