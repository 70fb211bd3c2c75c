#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod builtin;
mod capture;
mod edges;
mod error;
mod generate;
mod mesh;
mod object;
pub mod radiance;
mod raycast;
mod render;
mod spec;
mod suite;

pub use builtin::builtin_objects;
pub use capture::{CaptureLayout, CaptureOptions, write_capture};
pub use edges::{EdgeMode, detector_edge_map, ideal_edges};
pub use error::SynthError;
pub use generate::{
    ABC_NEF_CAMERA_ANGLE_X, DEPTH_UNIT, GeneratedScene, RenderOptions, SYNTH_JSON,
    SynthCurveCounts, SynthNormalization, SynthRecord, cache_dir, generate, generate_cached,
    scene_hash,
};
pub use mesh::{CIRCLE_SEGMENTS, FILLET_SEGMENTS, Mesh, QUARTER_SEGMENTS};
pub use object::{MAX_SIDES, Solid, SynthObject, build};
pub use radiance::{RadianceRecord, RadianceSceneSpec, write_radiance_scene};
pub use raycast::{Hit, RayCaster};
pub use render::{DEFAULT_SMOOTH_ANGLE_DEG, Pixel, Renderer, SynthView, TARGET, orbit_cameras};
pub use spec::{Bore, ObjectSpec, Shape, StackPart, Transform, UnionPart};
pub use suite::{SUITE_FORMAT, Suite, SuiteEntry, SuiteScene};
