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
//! file and the curve. [`CurveSet::write_obj`] exports polylines for any 3D
//! viewer.
//!
//! ## Fitting curves to 3D edge points
//!
//! [`fit`] turns edge points (world frame) into a [`CurveSet`] with
//! [`Junction`]s, following the original NEF fitter (stage 1: fit and drop
//! lines; stage 2: all lines become cubics, refined jointly on a chamfer loss
//! with Adam) with a data-driven start, averaged targets and a clean-up that
//! removes near-duplicates, splits corners, snaps ends into shared junctions,
//! merges smooth chains and turns straight cubics into lines.
//! [`FitConfig::default`] is the best setting measured;
//! [`FitConfig::original`] reproduces the original method. Every length is a
//! multiple of the point spacing (estimated from the data), so any scale
//! works; the same seed gives the same curves. The [`CurveFitter`] trait lets
//! other fitters slot in. See `docs/curve-fitting.md` for the method and its
//! measurements.
//!
//! ```
//! use nalgebra::Point3;
//! use nef_curves::{CurveKind, FitConfig, fit};
//!
//! # fn main() -> Result<(), nef_curves::CurveError> {
//! // Edge points as a field extraction gives them: the centres of the cells of a
//! // grid (cell 0.005) within 0.006 of the sides of a square.
//! let corners = [[0.2, 0.2], [0.8, 0.2], [0.8, 0.8], [0.2, 0.8]];
//! let near_side = |x: f64, y: f64| {
//!     (0..4).any(|k| {
//!         let (a, b) = (corners[k], corners[(k + 1) % 4]);
//!         let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
//!         let t = (((x - a[0]) * dx + (y - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
//!         (x - a[0] - t * dx).hypot(y - a[1] - t * dy) <= 0.006
//!     })
//! };
//! let mut points = Vec::new();
//! for i in 0..160 {
//!     for j in 0..160 {
//!         for k in -1..=1 {
//!             let (x, y, z) = (0.1025 + 0.005 * i as f64, 0.1025 + 0.005 * j as f64, 0.5 + 0.005 * k as f64);
//!             if near_side(x, y) {
//!                 points.push(Point3::new(x, y, z));
//!             }
//!         }
//!     }
//! }
//! let out = fit(&points, &FitConfig::default())?;
//! assert_eq!(out.curves.len(), 4);
//! assert!(out.curves.curves.iter().all(|c| c.kind() == CurveKind::Line));
//! // The corners are shared junctions: a closed chain of four lines.
//! assert_eq!(out.curves.junctions.len(), 4);
//! assert_eq!(out.stats.closed_chains, 1);
//! for j in &out.curves.junctions {
//!     let near = corners.iter().any(|c| (j.position - Point3::new(c[0], c[1], 0.5)).norm() < 0.006);
//!     assert!(near, "{:?}", j.position);
//! }
//! # Ok(())
//! # }
//! ```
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
