#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod config;
mod consistency;
mod error;
mod march;
pub mod model;
pub mod radiance;
mod rays;
mod sampler;
mod silhouette;
mod state;
pub mod synthetic;
mod train;
mod view;

pub use config::{
    DEFAULT_STATE_EVERY_SECONDS, LossRecord, LrSchedule, Progress, SamplerConfig, TrainConfig,
    TrainReport, TrainSummary, checkpoint_meta,
};
pub use consistency::{ConsistencyReport, PointSupport, ViewConsistency};
pub use error::RenderError;
pub use rays::{RayPool, TrainRay, segment_of};
pub use sampler::{
    BackProjection, OccupancyGrid, OccupancySampler, RaySegment, Sampler, StratifiedSampler,
};
pub use silhouette::SilhouetteFilter;
pub use state::{STATE_VERSION, StateHeader, TrainState};
pub use train::{
    Trainable, Trained, build_sampler, field_for_scene, final_num_params, render_sampler,
    scene_box, train,
};
pub use view::{FieldRender, render_view, write_gray_png};
