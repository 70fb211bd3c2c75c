//! How to load a scene: resolution, which edge maps, which split.

use serde::{Deserialize, Serialize};

use nef_geometry::Aabb;

use crate::detect::EdgeDetector;
use crate::photo::PhotoEdgeDetector;

/// Which edge detector's maps to read (EMAP only; the NeRF layout has one set of maps).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum EdgeSource {
    /// `edge_PidiNet/`.
    #[default]
    PidiNet,
    /// `edge_DexiNed/`.
    DexiNed,
}

impl EdgeSource {
    /// The EMAP folder name of this source.
    pub fn folder(self) -> &'static str {
        match self {
            EdgeSource::PidiNet => "edge_PidiNet",
            EdgeSource::DexiNed => "edge_DexiNed",
        }
    }
}

/// Where the views' edge maps come from.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "detector")]
pub enum EdgeMaps {
    /// The edge-map files the scene ships (PiDiNet's in ABC-NEF).
    #[default]
    Files,
    /// Our detector on the colour images ([`detect_edges`](crate::detect_edges)); every view needs one.
    Detect(EdgeDetector),
    /// Our photograph detector ([`detect_photo_edges`](crate::detect_photo_edges)) on the
    /// colour images.
    DetectPhoto(PhotoEdgeDetector),
    /// When every view has a colour image: [`EdgeMaps::Detect`] with this detector if the
    /// first one has a transparent background (a render of an isolated object, where the
    /// detector is exact), else the scene's edge-map files where the first view has one,
    /// else [`EdgeMaps::DetectPhoto`] with the default photograph detector. Without colour
    /// images, the files.
    Auto(EdgeDetector),
}

/// Which edge maps a loaded scene ended up with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeOrigin {
    /// Read from the scene's edge-map files.
    #[default]
    Files,
    /// Detected on the colour images (renders with a transparent background).
    Detected,
    /// Detected on photographs by the photograph detector.
    DetectedPhoto,
}

/// Which views to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Split {
    /// Training views.
    #[default]
    Train,
    /// Held-out views (NeRF layout only).
    Val,
}

/// How to load a scene.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadOptions {
    /// Target width in pixels; the height scales by the same factor (rounded). `None` keeps
    /// the native size.
    pub resolution: Option<u32>,
    /// Edge maps to read in the EMAP layout.
    pub edge_source: EdgeSource,
    /// Read the edge maps or detect them on the colour images.
    pub edges: EdgeMaps,
    /// Also load the colour images.
    pub load_rgb: bool,
    /// Also read the object masks from the colour images' alpha where those images exist
    /// (a missing image only means no mask; a corrupt one is an error).
    pub load_alpha: bool,
    /// Training or validation views.
    pub split: Split,
    /// Refuse the scene when any view is unusable, instead of skipping that view.
    pub strict: bool,
    /// The region of interest of a capture in its own frame (COLMAP), instead of finding
    /// it from the sparse points or the views' edges.
    pub bbox: Option<Aabb>,
}
