//! What a layout reader hands the loader: the camera file's frames, validated, before any
//! image is read, and the checks the readers share.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4};
use nef_geometry::{Aabb, Pose};

use crate::DataError;
use crate::json::JsonMatrix;

/// A layout's camera file, validated, before any image is read.
#[derive(Debug)]
pub(crate) struct Parsed {
    pub json_path: PathBuf,
    pub frames: Vec<FrameSpec>,
    pub bounds: Aabb,
    pub near: f64,
    pub far: f64,
    pub world_to_gt: Option<Matrix4<f64>>,
}

/// One frame: where its images are and what is known of its camera.
#[derive(Debug)]
pub(crate) struct FrameSpec {
    pub index: usize,
    pub edge_path: PathBuf,
    /// Where the frame's colour image is expected (it may not exist).
    pub rgb_path: PathBuf,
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
