//! What a layout reader hands the loader: the camera file's frames, validated, before any
//! image is read, and the checks the readers share.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4};
use nef_geometry::{Aabb, Pose};

use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::json::JsonMatrix;

/// A view left out of a scene because one of its files or its camera is unusable.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SkippedView {
    /// Index of the frame in the camera file (0-based).
    pub frame: usize,
    /// The frame's name (its image's file stem).
    pub name: String,
    /// Why it was skipped; names the file at fault.
    pub reason: String,
}

impl SkippedView {
    /// The skip of frame `frame` (`name`) because of `error`, with a warning.
    pub(crate) fn new(frame: usize, name: impl Into<String>, error: &DataError) -> Self {
        let v = Self {
            frame,
            name: name.into(),
            reason: error.to_string(),
        };
        tracing::warn!("skipping view {} (frame {}): {}", v.name, v.frame, v.reason);
        v
    }
}

/// Sorts per-frame results: the frames, and the skips (an error with `strict`).
pub(crate) fn split_frames(
    results: Vec<(usize, String, Result<FrameSpec, DataError>)>,
    strict: bool,
) -> Result<(Vec<FrameSpec>, Vec<SkippedView>), DataError> {
    let mut frames = Vec::with_capacity(results.len());
    let mut skipped = Vec::new();
    for (index, name, r) in results {
        match r {
            Ok(f) => frames.push(f),
            Err(e) if strict => return Err(e),
            Err(e) => skipped.push(SkippedView::new(index, name, &e)),
        }
    }
    Ok((frames, skipped))
}

/// The file stem of a frame's image path, its name in messages and reports.
pub(crate) fn frame_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// A layout's camera file, validated, before any image is read.
#[derive(Debug)]
pub(crate) struct Parsed {
    pub json_path: PathBuf,
    pub frames: Vec<FrameSpec>,
    /// Frames whose camera is unusable (bad pose or intrinsics).
    pub skipped: Vec<SkippedView>,
    pub bounds: Aabb,
    pub near: f64,
    pub far: f64,
    pub world_to_gt: Option<Matrix4<f64>>,
    /// Set when the poses are in a capture's own world frame, to be normalised once the
    /// views are loaded (`bounds`, `near` and `far` are then replaced).
    pub capture: Option<CaptureHint>,
}

impl Parsed {
    /// The frames of a capture in its own world frame, to be normalised once the views are
    /// loaded (the box and the depth range are placeholders until then).
    pub(crate) fn capture(
        json_path: PathBuf,
        frames: Vec<FrameSpec>,
        skipped: Vec<SkippedView>,
        points: Vec<nalgebra::Point3<f64>>,
    ) -> Result<Self, DataError> {
        Ok(Self {
            json_path,
            frames,
            skipped,
            bounds: Aabb::cube(0.0, 1.0)?,
            near: 0.0,
            far: 1.0,
            world_to_gt: None,
            capture: Some(CaptureHint {
                points,
                bound: None,
            }),
        })
    }
}

/// What a capture offers for finding its region of interest.
#[derive(Debug, Default)]
pub(crate) struct CaptureHint {
    /// Sparse structure-from-motion points (may be empty).
    pub points: Vec<nalgebra::Point3<f64>>,
    /// A box the capture declares the object to lie in (the cube about NeuS's
    /// `scale_mat` sphere), in the capture's frame.
    pub bound: Option<Aabb>,
}

/// One frame: where its images are and what is known of its camera.
#[derive(Debug)]
pub(crate) struct FrameSpec {
    pub index: usize,
    pub edge_path: PathBuf,
    /// Where the frame's colour image is expected (it may not exist).
    pub rgb_path: PathBuf,
    /// The object's mask (grey, white on the object), when the layout has one: it becomes
    /// the colour image's alpha.
    pub mask_path: Option<PathBuf>,
    pub pose: Pose,
    pub camera: CameraSpec,
}

/// Intrinsics as the file gives them; the image size is only known once it is decoded.
#[derive(Debug)]
pub(crate) enum CameraSpec {
    /// OpenCV K without an image size (NeRF `camera_intrinsics`): the principal point must
    /// lie within [`CENTRE_TOLERANCE_PX`] of the image centre.
    CentredK(Matrix3<f64>),
    /// NeRF `camera_angle_x`.
    FovX(f64),
    /// OpenCV K with the image size the file states (EMAP).
    SizedK {
        k: Matrix3<f64>,
        width: u32,
        height: u32,
    },
    /// A pinhole camera of the image's stated size with lens distortion: the images are
    /// resampled onto the pinhole camera when loaded.
    Calibrated {
        intrinsics: nef_geometry::Intrinsics,
        distortion: crate::colmap::Distortion,
    },
}

/// How far (px) a NeRF principal point may sit from the image centre before the image is
/// judged not to belong to the intrinsics.
pub(crate) const CENTRE_TOLERANCE_PX: f64 = 2.0;

/// Validates a `[[min], [max]]` box from a JSON file.
pub(crate) fn parse_aabb(v: &JsonMatrix, key: &str, path: &Path) -> Result<Aabb, DataError> {
    let m = crate::json::to_matrix::<2, 3>(v, key, path)?;
    let corner = |r: usize| nalgebra::Point3::new(m[(r, 0)], m[(r, 1)], m[(r, 2)]);
    Aabb::new(corner(0), corner(1)).map_err(|e| DataError::Invalid {
        path: path.to_path_buf(),
        detail: format!("{key}: {e}"),
    })
}

/// Validates a near/far pair from a JSON file.
pub(crate) fn check_near_far(near: f64, far: f64, path: &Path) -> Result<(f64, f64), DataError> {
    if !(near.is_finite() && far.is_finite()) || near < 0.0 || near >= far {
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            detail: format!("need finite 0 <= near < far, got near = {near}, far = {far}"),
        });
    }
    Ok((near, far))
}

/// The file name of a path from a JSON file, as a path segment (drops folder prefixes).
pub(crate) fn file_name_of(p: &str, path: &Path, frame: usize) -> Result<PathBuf, DataError> {
    Path::new(p)
        .file_name()
        .map(PathBuf::from)
        .ok_or_else(|| DataError::Invalid {
            path: path.to_path_buf(),
            detail: format!("frame {frame}: {p:?} has no file name"),
        })
}
