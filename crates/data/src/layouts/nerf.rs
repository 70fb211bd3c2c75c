//! The NeRF/Blender layout of ABC-NEF: `transforms_{train,val}.json`.

use std::path::{Component, Path, PathBuf};

use nalgebra::Matrix4;
use nef_geometry::{Aabb, Convention, Intrinsics, Pose};
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::frames::{
    CameraSpec, FrameSpec, Parsed, check_near_far, frame_name, parse_aabb, split_frames,
};
use crate::json::{JsonMatrix, read_json, to_matrix};
use crate::options::{LoadOptions, Split};

pub(crate) const TRAIN_JSON: &str = "transforms_train.json";
pub(crate) const VAL_JSON: &str = "transforms_val.json";

/// ABC-NEF objects are normalised into the unit cube; this box leaves a margin.
const DEFAULT_BOUNDS: (f64, f64) = (-0.1, 1.1);
/// ABC-NEF cameras sit 4 units from the origin.
const DEFAULT_NEAR: f64 = 2.0;
const DEFAULT_FAR: f64 = 6.0;

/// `transforms_{train,val}.json` of the NeRF/Blender layout, as this reader takes it and as
/// nef-synth writes it. Matrices are rows of numbers (`null` reads as NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformsFile {
    /// Horizontal field of view (radians), for frames without `camera_intrinsics`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_angle_x: Option<f64>,
    /// The views.
    pub frames: Vec<TransformsFrame>,
    /// The scene box `[[min], [max]]` (default `[-0.1, 1.1]^3`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aabb: Option<JsonMatrix>,
    /// Near bound along rays (default 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near: Option<f64>,
    /// Far bound along rays (default 6).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub far: Option<f64>,
}

/// One view of a [`TransformsFile`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformsFrame {
    /// The edge map, relative to the scene folder, usually without extension.
    pub file_path: String,
    /// Camera-to-world, 4x4, OpenGL convention.
    pub transform_matrix: JsonMatrix,
    /// OpenCV K, 3x3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_intrinsics: Option<JsonMatrix>,
}

/// A NeRF-layout folder has `transforms_train.json`.
pub(crate) fn detect(root: &Path) -> bool {
    root.join(TRAIN_JSON).is_file()
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let (json_name, split_name) = match opts.split {
        Split::Train => (TRAIN_JSON, "train"),
        Split::Val => (VAL_JSON, "val"),
    };
    let json_path = root.join(json_name);
    let t: TransformsFile = read_json(&json_path)?;
    let results = t
        .frames
        .iter()
        .enumerate()
        .map(|(index, fr)| {
            let name = frame_name(&image_path(root, &fr.file_path));
            (
                index,
                name,
                frame_spec(root, &json_path, split_name, &t, index, fr),
            )
        })
        .collect();
    let (frames, skipped) = split_frames(results, opts.strict)?;
    let bounds = match &t.aabb {
        Some(a) => parse_aabb(a, "aabb", &json_path)?,
        None => Aabb::cube(DEFAULT_BOUNDS.0, DEFAULT_BOUNDS.1)?,
    };
    let (near, far) = check_near_far(
        t.near.unwrap_or(DEFAULT_NEAR),
        t.far.unwrap_or(DEFAULT_FAR),
        &json_path,
    )?;
    Ok(Parsed {
        json_path,
        frames,
        skipped,
        bounds,
        near,
        far,
        world_to_gt: None,
        capture: None,
    })
}

fn frame_spec(
    root: &Path,
    json_path: &Path,
    split_name: &str,
    t: &TransformsFile,
    index: usize,
    fr: &TransformsFrame,
) -> Result<FrameSpec, DataError> {
    let m: Matrix4<f64> = to_matrix::<4, 4>(
        &fr.transform_matrix,
        &format!("frame {index}: transform_matrix"),
        json_path,
    )?;
    let pose = Pose::from_matrix(&m, Convention::OpenGl).map_err(|source| DataError::BadPose {
        path: json_path.to_path_buf(),
        frame: index,
        source,
    })?;
    let bad_k = |source| DataError::BadIntrinsics {
        path: json_path.to_path_buf(),
        frame: index,
        source,
    };
    // Validate now (with a placeholder size) so bad numbers fail before any image is read.
    let camera = match (&fr.camera_intrinsics, t.camera_angle_x) {
        (Some(k), _) => {
            let k = to_matrix::<3, 3>(k, &format!("frame {index}: camera_intrinsics"), json_path)?;
            Intrinsics::from_opencv_matrix(&k, 1, 1).map_err(bad_k)?;
            CameraSpec::CentredK(k)
        }
        (None, Some(angle)) => {
            Intrinsics::from_fov_x(angle, 1, 1).map_err(bad_k)?;
            CameraSpec::FovX(angle)
        }
        (None, None) => {
            return Err(DataError::Invalid {
                path: json_path.to_path_buf(),
                detail: format!(
                    "frame {index} has no camera_intrinsics and the file has no camera_angle_x"
                ),
            });
        }
    };
    let edge_path = image_path(root, &fr.file_path);
    let rgb_path = rgb_path_for(root, &edge_path, split_name);
    Ok(FrameSpec {
        index,
        edge_path,
        rgb_path,
        mask_path: None,
        pose,
        camera,
    })
}

/// Where the render of an edge map lives: `train/0_colors.png` has its render at
/// `train_img/0_colors.png` (an edge map directly in the root uses `<split>_img/`).
fn rgb_path_for(root: &Path, edge_path: &Path, split_name: &str) -> PathBuf {
    let parent = edge_path.parent().unwrap_or(root);
    let (base, folder) = match parent.file_name() {
        Some(f) if parent != root => (
            parent.parent().unwrap_or(root),
            f.to_string_lossy().into_owned(),
        ),
        _ => (root, split_name.to_owned()),
    };
    let name = edge_path.file_name().unwrap_or_default();
    base.join(format!("{folder}_img")).join(name)
}

/// `root/file_path`, without `./` segments, with `.png` appended unless the path already
/// names a PNG or JPEG (NeRF files omit the extension).
fn image_path(root: &Path, file_path: &str) -> PathBuf {
    let rel: PathBuf = Path::new(file_path)
        .components()
        .filter(|c| !matches!(c, Component::CurDir))
        .collect();
    let has_ext = rel
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()));
    let full = root.join(rel);
    if has_ext {
        full
    } else {
        let mut s = full.into_os_string();
        s.push(".png");
        PathBuf::from(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_paths() {
        let r = Path::new("/s");
        assert_eq!(
            image_path(r, "./train/0_colors"),
            Path::new("/s/train/0_colors.png")
        );
        assert_eq!(
            image_path(r, "train/r_1.PNG"),
            Path::new("/s/train/r_1.PNG")
        );
        assert_eq!(image_path(r, "./val/a.b"), Path::new("/s/val/a.b.png"));
        let e = Path::new("/s/train/0_colors.png");
        assert_eq!(
            rgb_path_for(r, e, "train"),
            Path::new("/s/train_img/0_colors.png")
        );
        let e = Path::new("/s/0.png");
        assert_eq!(rgb_path_for(r, e, "val"), Path::new("/s/val_img/0.png"));
    }
}
