//! # nef-curves
//!
//! Parametric 3D curves for the NEF pipeline: straight lines, cubic Bezier
//! curves and polylines ([`Curve`]), sets of them with the junctions between
//! their ends ([`CurveSet`]), and their file formats:
//!
//! - our JSON format (`"format": "nef-curves"`, world frame):
//!   [`CurveSet::read_json`], [`CurveSet::write_json`];
//! - the original NEF's records (`curves_ctl_pts`, in its voxel frame):
//!   [`CurveSet::read_nef_record`], [`CurveSet::write_nef_record`].
//!
//! Every curve is parametrised over `t` in `[0, 1]`. Cubics follow
//! `B(t) = sum_j bernstein(t)[j] P_j` ([`bernstein`]); polylines are
//! parametrised by arc-length fraction. Curves evaluate, differentiate,
//! measure their arc length (exact for lines and polylines, composite Simpson
//! for cubics) and sample themselves at uniform `t` (as the NEF evaluation
//! protocol does) or at even arc-length spacing.
//!
//! Writers are atomic (through [`nef_cloud::write_atomic`]); readers check
//! point counts, finiteness and junction indices, and their errors name the
//! file and the curve.
//!
//! ## Example
//!
//! ```
//! use nalgebra::Point3;
//! use nef_curves::{Curve, CurveSet};
//! use nef_cloud::Frame;
//!
//! # fn main() -> Result<(), nef_curves::CurveError> {
//! let line = Curve::line(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0));
//! let cubic = line.line_to_cubic(); // same curve, as a Bezier
//! assert!((cubic.arc_length() - 1.0).abs() < 1e-12);
//! assert!((cubic.sample_uniform_t(3)[1] - Point3::new(0.5, 0.0, 0.0)).norm() < 1e-15);
//!
//! let set = CurveSet::new(vec![line, cubic]);
//! let dir = tempfile::tempdir().expect("temp dir");
//! let path = dir.path().join("curves.json");
//! set.write_json(&path)?;
//! assert_eq!(CurveSet::read_json(&path)?, set);
//!
//! // Our JSON's minimal core is just the curve list.
//! let core = r#"{"curves": [{"kind": "line", "control_points": [[0, 0, 0], [0, 0, 2]]}]}"#;
//! assert_eq!(CurveSet::from_json_str(core, "inline")?.total_length(), 2.0);
//!
//! // The original NEF's records store (y, x, z) voxel indices.
//! let rec = dir.path().join("record.json");
//! set.write_nef_record(&rec, Frame::NefVoxel256)?;
//! let back = CurveSet::read_nef_record(&rec, Frame::NefVoxel256)?;
//! assert!((back.curves[0].end() - Point3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
//! # Ok(())
//! # }
//! ```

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
    CUBIC_ARC_LENGTH_INTERVALS, Curve, CurveKind, MAX_ARC_LENGTH_SAMPLES, bernstein,
    bernstein_derivative,
};
pub use error::CurveError;
pub use fitter::{
    CleanupConfig, CurveFitter, FitConfig, FitOutput, FitProgress, FitStats, LineInit, NefFitter,
    SampleCount, Stage1Config, Stage2Config, StageTimes, ThinningConfig, estimate_spacing, fit,
    fit_with_progress, thin_points,
};
pub use io::{JSON_FORMAT_NAME, JSON_FORMAT_VERSION};
pub use set::{CurveEnd, CurveSet, End, Junction, KindCounts};
