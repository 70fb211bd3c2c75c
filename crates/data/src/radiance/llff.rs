//! The LLFF layout: `poses_bounds.npy` (per image `[R | C | hwf]` row-major, then near and
//! far) and the 1/8-size images in `images_8/`.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use nef_geometry::{Convention, Intrinsics, Pose};

use super::{
    Loaded, RadianceOptions, RadianceView, check_memory, common_size, decode_all, file_name,
    llff_split, read_npy_f64, skip, to_f32,
};
use crate::DataError;

/// Where the images are looked for, in order; `images/` only when it holds 1/8-size images.
pub const LLFF_IMAGE_DIRS: [&str; 2] = ["images_8", "images"];
/// The reduction of the images the protocol uses.
const FACTOR: f64 = 8.0;

/// `poses_bounds.npy` as rows of 17 numbers.
pub(crate) fn poses_bounds(dir: &Path) -> Result<(PathBuf, Vec<[f64; 17]>), DataError> {
    let path = dir.join("poses_bounds.npy");
    let a = read_npy_f64(&path)?;
    let [_, 17] = a.shape[..] else {
        return Err(DataError::Invalid {
            path,
            detail: format!("shape {:?}, expected (N, 17)", a.shape),
        });
    };
    let rows: Vec<[f64; 17]> = a
        .data
        .chunks_exact(17)
        .map(|r| std::array::from_fn(|k| r[k]))
        .collect();
    if rows.is_empty() {
        return Err(DataError::NoFrames { path });
    }
    Ok((path, rows))
}

/// The images of an LLFF scene as `nvs_eval.py`'s `llff_image_files`: from `images_8/`,
/// else from `images/` when its first image is 1/8 of the poses' width, sorted by name,
/// those whose names end in `JPG`, `jpg` or `png`; their count must equal the poses'.
pub fn llff_image_files(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let (pb_path, rows) = poses_bounds(dir)?;
    let full_w = rows[0][9];
    for d in LLFF_IMAGE_DIRS {
        let p = dir.join(d);
        if !p.is_dir() {
            continue;
        }
        let read = std::fs::read_dir(&p).map_err(|source| DataError::Io {
            path: p.clone(),
            source,
        })?;
        let mut names: Vec<String> = read
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|f| f.ends_with("JPG") || f.ends_with("jpg") || f.ends_with("png"))
            .collect();
        names.sort();
        let files: Vec<PathBuf> = names.iter().map(|f| p.join(f)).collect();
        let Some(first) = files.first() else {
            continue;
        };
        if d == "images" {
            let (w, h) = image::image_dimensions(first).map_err(|source| DataError::Decode {
                path: first.clone(),
                source,
            })?;
            if (full_w / f64::from(w) - FACTOR).abs() > 0.01 {
                return Err(DataError::SizeMismatch {
                    path: first.clone(),
                    detail: format!(
                        "images/ is {w}x{h}, not 1/8 of the {full_w}-pixel-wide photos of {}, \
                         and there is no images_8/",
                        pb_path.display()
                    ),
                });
            }
        }
        if files.len() != rows.len() {
            return Err(DataError::Invalid {
                path: p,
                detail: format!(
                    "{} images but {} poses in {}",
                    files.len(),
                    rows.len(),
                    pb_path.display()
                ),
            });
        }
        return Ok(files);
    }
    Err(DataError::MissingFile {
        path: dir.join("images_8"),
        detail: "no images_8/ (or 1/8-size images/) with JPG, jpg or png images".into(),
    })
}

/// The OpenCV camera-to-world pose of a row: LLFF's rotation columns are [down, right,
/// backwards], so OpenCV's [right, down, forward] are [col1, col0, -col2].
pub(crate) fn row_pose(row: &[f64; 17]) -> Result<Pose, nef_geometry::GeometryError> {
    let m = |i: usize, j: usize| row[5 * i + j];
    let col = |j: usize| Vector3::new(m(0, j), m(1, j), m(2, j));
    let r = Matrix3::from_columns(&[col(1), col(0), -col(2)]);
    Pose::from_rotation_translation(&r, &col(3), Convention::OpenCv)
}

/// The pinhole camera of a row for an image of `width x height`: hwf are of the full-size
/// photos, the images a reduction of them; the principal point is the image centre.
pub(crate) fn row_intrinsics(
    row: &[f64; 17],
    width: u32,
    height: u32,
) -> Result<Intrinsics, nef_geometry::GeometryError> {
    let (full_w, f) = (row[9], row[14]);
    let focal = f * f64::from(width) / full_w;
    Intrinsics::new(
        focal,
        focal,
        0.5 * f64::from(width),
        0.5 * f64::from(height),
        width,
        height,
    )
}

pub(super) fn load(dir: &Path, opts: &RadianceOptions) -> Result<Loaded, DataError> {
    let (pb_path, rows) = poses_bounds(dir)?;
    let files = llff_image_files(dir)?;
    check_memory(dir, files.len(), &files[0], 1)?;
    let jobs: Vec<(PathBuf, Option<PathBuf>)> = files.iter().map(|f| (f.clone(), None)).collect();
    let decoded = decode_all(&jobs, 1);
    let size = common_size(decoded.iter().flatten().map(|(i, _)| (i.width, i.height)));
    let mut skipped = Vec::new();
    let mut views = Vec::new();
    for (index, ((file, row), img)) in files.iter().zip(&rows).zip(decoded).enumerate() {
        let name = file_name(file);
        let view = img.and_then(|(img, _)| {
            let bad_pose = |source| DataError::BadPose {
                path: pb_path.clone(),
                frame: index,
                source,
            };
            let pose = row_pose(row).map_err(bad_pose)?;
            if Some((img.width, img.height)) != size {
                let (w, h) = size.unwrap_or_default();
                return Err(DataError::SizeMismatch {
                    path: file.clone(),
                    detail: format!("{}x{}, the other images are {w}x{h}", img.width, img.height),
                });
            }
            let intrinsics = row_intrinsics(row, img.width, img.height).map_err(|source| {
                DataError::BadIntrinsics {
                    path: pb_path.clone(),
                    frame: index,
                    source,
                }
            })?;
            Ok(RadianceView {
                name: name.clone(),
                index,
                intrinsics,
                pose,
                rgb: to_f32(&img),
                mask: None,
            })
        });
        match view {
            Ok(v) => views.push(v),
            Err(e) => skip(&mut skipped, name, e.to_string()),
        }
    }
    let near = rows.iter().map(|r| r[15]).fold(f64::INFINITY, f64::min);
    let far = rows.iter().map(|r| r[16]).fold(f64::NEG_INFINITY, f64::max);
    if !(near.is_finite() && far.is_finite() && 0.0 < near && near < far) {
        return Err(DataError::Invalid {
            path: pb_path,
            detail: format!("bounds near {near}, far {far}: need 0 < near < far"),
        });
    }
    let (width, height) = size.unwrap_or_default();
    let (train, test) = llff_split(files.len(), opts.n_train);
    Ok(Loaded {
        views,
        skipped,
        width,
        height,
        near,
        far,
        scale_mat: None,
        train,
        test,
    })
}
