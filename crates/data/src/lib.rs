#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod colmap;
mod detect;
mod error;
mod features;
mod frames;
pub mod gt;
mod images;
mod json;
mod layouts;
mod normalize;
mod options;
mod photo;
pub mod radiance;
mod scene;
mod undistort;

#[cfg(test)]
mod tests;

use std::path::Path;

pub use detect::{EdgeDetector, StepMeasure, detect_edges, detect_edges_with_cue};
pub use error::DataError;
pub use frames::SkippedView;
pub use images::{EdgeMap, RgbImage, alpha_of, load_alpha, load_edge_map, load_rgb};
pub use json::JsonMatrix;
pub use layouts::Layout;
pub use layouts::nerf::{TransformsFile, TransformsFrame};
pub use layouts::projmatrix::projmatrix_text;
pub use layouts::transforms::{CaptureTransforms, CaptureTransformsFrame, TransformsIntrinsics};
pub use normalize::{BOX_MARGIN, CaptureFrame, RoiSource};
pub use options::{EdgeMaps, EdgeOrigin, EdgeSource, LoadOptions, Split};
pub use photo::{PhotoEdgeDetector, detect_photo_edges, photo_edge_pixels};
pub use scene::{
    ColourSource, EMPTY_EDGE_THRESHOLD, FEW_VIEWS, MIN_VIEWS, Scene, View, available_memory,
    load_scene,
};

/// `Ok` when `path` is a file; otherwise [`DataError::MissingFolder`] naming its folder when
/// that is missing too, else [`DataError::MissingFile`] naming the file.
pub(crate) fn require_file(path: &Path) -> Result<(), DataError> {
    if path.is_file() {
        return Ok(());
    }
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => {
            Err(DataError::MissingFolder {
                path: dir.to_path_buf(),
            })
        }
        _ => Err(DataError::MissingFile {
            path: path.to_path_buf(),
            detail: "file not found".into(),
        }),
    }
}
