//! # nef-synth
//!
//! Synthetic CAD-like test objects for NEF with **exact** ground truth. Each object
//! ([`ObjectSpec`], a small JSON type) is built into closed triangle meshes plus its sharp
//! feature curves, normalised into the unit cube like ABC-NEF, rendered by ray casting
//! from Fibonacci-sampled cameras, and written in the ABC-NEF scene layout
//! ([`generate`]), so the whole pipeline (load, train, extract, fit, evaluate) runs on it.
//!
//! * **Shapes**: boxes (optionally with a through-bore), regular prisms (a hex nut is a
//!   6-sided prism with a bore), extrusions of any simple polygon (L, T, star), cylinders
//!   and tubes, cones, frusta and pyramids, chamfered blocks, rounded blocks (filleted
//!   vertical edges), filleted cylinders, stacks (parts standing on each other) and
//!   unions of separate parts. [`builtin_objects`] lists 26 of them.
//! * **Curves**: recorded while the mesh is built, so every curve vertex *is* a mesh
//!   vertex on a sharp edge. Straight edges are [`nef_curves::Curve::Line`]s; circles and
//!   arcs are fine polylines (256 segments per full circle, vertices on the true circle,
//!   chords within `7.5e-5 r`, under 4e-5 in the unit cube).
//! * **Fillets** follow the ABC convention: an edge is sharp when the surface is not
//!   tangent-continuous across it. A fillet's tangent boundaries are therefore *not* sharp
//!   (a rounded block has lines and arcs only at its top and bottom outlines; a filleted
//!   cylinder has only its bottom rim), while chamfer boundaries are.
//! * **Edge maps**: [`EdgeMode::Detector`] (default) runs a gradient detector on the
//!   renders: colour Sobel on the RGB composited on black (three lights of different
//!   colours, so faces of different orientation never shade alike), the alpha step
//!   (silhouettes) and the second difference of inverse depth (occlusions); soft values
//!   2-4 px wide. [`EdgeMode::Ideal`] draws the visible ground-truth curves (visibility by
//!   ray casting to each curve sample) as antialiased 2.5 px lines.
//!
//! ## Example
//!
//! ```
//! use nef_synth::{ObjectSpec, RenderOptions, generate};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let spec = ObjectSpec::from_json_str(
//!     r#"{"name": "nut", "shape": {"kind": "prism", "sides": 6, "radius": 0.5,
//!         "height": 0.3, "bore": 0.2}, "transform": {"rotate_deg": [30, 0, 10]}}"#,
//!     "inline".as_ref(),
//! )?;
//! let obj = nef_synth::build(&spec)?;
//! // 6 top + 6 bottom + 6 wall lines, and the bore's two circles.
//! assert_eq!(obj.curves.count_by_kind().lines, 18);
//! assert_eq!(obj.curves.count_by_kind().polylines, 2);
//!
//! let dir = tempfile::tempdir()?;
//! let scene = generate(&spec, &RenderOptions::small(32, 3), &dir.path().join("nut"))?;
//! assert!(scene.dir.join("transforms_train.json").is_file());
//! assert!(scene.dir.join("train/2_colors.png").is_file());
//! assert!(scene.dir.join("gt/curves.json").is_file());
//! # Ok(())
//! # }
//! ```

mod builtin;
mod bvh;
mod edges;
mod error;
mod generate;
mod mesh;
mod object;
mod render;
mod spec;
mod suite;

pub use builtin::builtin_objects;
pub use bvh::{Bvh, Hit};
pub use edges::{EdgeMode, detect_edges, ideal_edges};
pub use error::SynthError;
pub use generate::{
    ABC_NEF_CAMERA_ANGLE_X, DEPTH_UNIT, GeneratedScene, RenderOptions, SYNTH_JSON, cache_dir,
    generate, generate_cached, scene_hash,
};
pub use mesh::{CIRCLE_SEGMENTS, FILLET_SEGMENTS, Mesh, QUARTER_SEGMENTS};
pub use object::{MAX_SIDES, Solid, SynthObject, build};
pub use render::{DEFAULT_SMOOTH_ANGLE_DEG, Pixel, Renderer, TARGET, ViewRender, orbit_cameras};
pub use spec::{Bore, ObjectSpec, Shape, StackPart, Transform, UnionPart};
pub use suite::{SUITE_FORMAT, Suite, SuiteEntry};
