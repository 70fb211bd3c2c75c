#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod config;
mod error;
mod march;
pub mod model;
mod rays;
mod sampler;
mod silhouette;
pub mod synthetic;
mod train;
mod view;

pub use config::{
    LossRecord, LrSchedule, Progress, SamplerConfig, TrainConfig, TrainReport, TrainSummary,
    checkpoint_meta,
};
pub use error::RenderError;
pub use rays::{RayPool, TrainRay, segment_of};
pub use sampler::{
    BackProjection, OccupancyGrid, OccupancySampler, RaySegment, Sampler, StratifiedSampler,
};
pub use silhouette::SilhouetteFilter;
pub use train::{
    Trainable, Trained, build_sampler, field_for_scene, render_sampler, scene_box, train,
};
pub use view::{FieldRender, render_view, write_gray_png};
