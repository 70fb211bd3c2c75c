#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
// `!(x > 0.0)` is deliberate where NaN must take the rejecting branch; xyz index loops read
// clearer than iterator chains in the geometry kernels.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

mod curve;
mod error;
mod fitter;
mod io;
mod obj;
mod set;

pub use curve::{
    BEZIER_ARC_PIECE, CUBIC_ARC_LENGTH_INTERVALS, CircleFrame, Curve, CurveKind,
    MAX_ARC_LENGTH_SAMPLES, bernstein, bernstein_derivative,
};
pub use error::CurveError;
pub use fitter::{
    CleanupConfig, CurveFitter, FitConfig, FitOutput, FitProgress, FitStats, LineInit, NefFitter,
    SampleCount, Stage1Config, Stage2Config, StageTimes, ThinningConfig, estimate_spacing, fit,
    fit_with_progress, thin_to_centrelines,
};
pub use io::{JSON_FORMAT_NAME, JSON_FORMAT_VERSION};
/// The PLY reader and writer of `nef-cloud`, so that points-in, curves-out needs one crate.
pub use nef_cloud::{Frame, PlyEncoding, PointCloud, read_ply, write_ply};
pub use set::{CurveEnd, CurveSet, End, Junction, KindCounts};
