//! # nef-render
//!
//! Edge-density volume rendering and training for NEF (Neural Edge Fields).
//!
//! * [`model`]: the edge-to-density mapping `sigma(e) = 1e4 a / (1 + exp(-(e - 0.8) 10))`
//!   (`a = |beta| + 1e-4`, `beta` learnt), alpha compositing on a black background, and the
//!   three losses (W-MSE, consistency, Cauchy sparsity), each with a hand-written backward.
//! * [`Sampler`]: where to evaluate the field along a ray: [`StratifiedSampler`] (the
//!   reference) or [`OccupancySampler`], which skips the space an [`OccupancyGrid`] marks
//!   empty. The grid starts from back-projection (a voxel can only hold an edge if it
//!   projects onto edge pixels in enough views) and is pruned from the field as it trains.
//! * [`train()`]: the training loop over any [`Trainable`] field (rayon over ray chunks,
//!   per-chunk tapes and gradients, sparse Adam for grids, coarse-to-fine), with a
//!   [`TrainReport`] (loss curve, rays per second) and checkpoints.
//! * [`render_view`] and [`extract_points`] for inspection and point extraction.
//!
//! ## Example
//!
//! ```
//! use nef_field::{Field, VoxelConfig, VoxelField};
//! use nef_render::{StratifiedSampler, extract_points, render_view};
//! use nef_geometry::{Aabb, Camera, Intrinsics, Point3, Pose, Vector3};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // A 16^3 grid over the unit cube with one bright vertex region.
//! let mut field = VoxelField::new(VoxelConfig { resolution: 16, min: [0.0; 3], max: [1.0; 3],
//!     ..VoxelConfig::default() })?;
//! field.edge_logits_mut()[8 + 16 * (8 + 16 * 8)] = 8.0;
//! let bounds = Aabb::cube(0.0, 1.0)?;
//! let points = extract_points(&field, &bounds, 16, 0.7);
//! assert_eq!(points.len(), 1);
//!
//! // Render it from a camera looking at the cube.
//! let k = Intrinsics::new(40.0, 40.0, 16.0, 16.0, 32, 32)?;
//! let pose = Pose::look_at(&Point3::new(0.5, 0.5, 4.0), &Point3::new(0.5, 0.5, 0.5), &Vector3::y())?;
//! let view = render_view(&field, 0.1, &Camera::new(k, pose), &bounds, 2.0, 6.0,
//!     &StratifiedSampler { n: 256 });
//! assert_eq!(view.edge.len(), 32 * 32);
//! assert!(view.edge.iter().all(|v| (0.0..=1.0).contains(v)));
//! # Ok(())
//! # }
//! ```

mod error;
pub mod model;
mod rays;
mod sampler;
pub mod synthetic;
pub mod train;
mod view;

pub use error::RenderError;
pub use rays::{RayPool, TrainRay, segment_of};
pub use sampler::{
    BackProjection, EdgeViewStats, OccupancyGrid, OccupancySampler, RaySegment, Sampler,
    StratifiedSampler, edge_outline_hits, edge_view_fractions, edge_view_spread, edge_view_stats,
};
pub use train::{
    LossRecord, LrSchedule, Progress, SamplerConfig, TrainConfig, TrainReport, Trainable,
    build_sampler, checkpoint_meta, default_voxel_field, train,
};
pub use view::{ViewRender, extract_points, render_view, write_gray_png};
