//! # nef-data
//!
//! Loads multi-view edge-map scenes for NEF (Neural Edge Fields): cameras, 2D edge maps and
//! optional colour images, in two on-disk layouts.
//!
//! * **NeRF/Blender** (ABC-NEF): `transforms_train.json` / `transforms_val.json` with
//!   `camera_angle_x` and per-frame `file_path` (no extension), `transform_matrix`
//!   (camera-to-world, OpenGL) and optional `camera_intrinsics` (OpenCV K). Edge maps sit
//!   where `file_path` points (`train/`), renders of the same name in `train_img/`.
//!   Bounds default to `[-0.1, 1.1]^3`, near/far to 2 and 6 (overridable by `aabb`, `near`,
//!   `far` keys).
//! * **EMAP**: `meta_data.json` with `camera_model: "OPENCV"`, `width`, `height`,
//!   `worldtogt`, `scene_box { aabb, near, far }` and `frames[] { rgb_path, camtoworld,
//!   intrinsics }`; colour in `color/`, edge maps in `edge_PidiNet/` or `edge_DexiNed/`.
//!
//! [`load_scene`] detects the layout, validates every pose (finite, rigid) and image size,
//! decodes images in parallel, optionally resizes them (Lanczos3) with matching intrinsics,
//! and reports problems as [`DataError`]s that name the offending file (and frame).
//! Intrinsics follow `nef_geometry`'s continuous, corner-origin pixel convention.
//!
//! ## Example
//!
//! ```
//! use nef_data::{load_scene, LoadOptions};
//! use nef_geometry::{fibonacci_cameras, Convention, Intrinsics, Point3};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // Write a tiny NeRF-layout scene: 2 views of 16x16 edge maps with one bright pixel.
//! let dir = tempfile::tempdir()?;
//! std::fs::create_dir(dir.path().join("train"))?;
//! let k = Intrinsics::new(20.0, 20.0, 8.0, 8.0, 16, 16)?;
//! let cams = fibonacci_cameras(2, 4.0, Point3::new(0.5, 0.5, 0.5), k)?;
//! let mut frames = Vec::new();
//! for (n, cam) in cams.iter().enumerate() {
//!     let mut img = image::GrayImage::new(16, 16);
//!     img.put_pixel(8, 8, image::Luma([255]));
//!     img.save(dir.path().join(format!("train/{n}.png")))?;
//!     let m = cam.pose.to_matrix(Convention::OpenGl);
//!     let rows: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect();
//!     frames.push(serde_json::json!({ "file_path": format!("./train/{n}"), "transform_matrix": rows }));
//! }
//! let angle = 2.0 * (8.0f64 / 20.0).atan();
//! let json = serde_json::json!({ "camera_angle_x": angle, "frames": frames });
//! std::fs::write(dir.path().join("transforms_train.json"), json.to_string())?;
//!
//! // Load it at half resolution.
//! let opts = LoadOptions { resolution: Some(8), ..LoadOptions::default() };
//! let scene = load_scene(dir.path(), &opts)?;
//! assert_eq!(scene.views.len(), 2);
//! let view = &scene.views[0];
//! assert_eq!((view.edge.width, view.edge.height), (8, 8));
//! assert!((view.camera.intrinsics.fx - 10.0).abs() < 1e-9);
//! // The target projects to the image centre of every view.
//! let uv = view.camera.project(&Point3::new(0.5, 0.5, 0.5)).ok_or("behind camera")?;
//! assert!((uv.x - 4.0).abs() < 1e-9 && (uv.y - 4.0).abs() < 1e-9);
//! # Ok(())
//! # }
//! ```

mod detect;
mod emap;
mod error;
pub mod gt;
mod images;
mod json;
mod nerf;
mod scene;

#[cfg(test)]
mod tests;

use std::path::Path;

pub use detect::{EdgeDetector, detect_edges, finish_response, gradient_response, smoothstep};
pub use error::DataError;
pub use images::{EdgeMap, RgbImage, alpha_of, load_alpha, load_edge_map, load_rgb};
pub use scene::{
    EMPTY_EDGE_THRESHOLD, EdgeMaps, EdgeOrigin, EdgeSource, Layout, LoadOptions, Scene, Split,
    View, load_scene,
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
