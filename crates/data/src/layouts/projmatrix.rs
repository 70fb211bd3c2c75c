//! Folders of projection matrices: `cameras/*.projmatrix` (text, the 3x4 matrix `P` of one
//! image, 12 numbers) and the images in `images/` (or its one subfolder), paired by the
//! last number in their names (`midday-640x-0007.png` with `007.projmatrix`). `P = K [R | t]`
//! is split by RQ decomposition. Optional edge maps in `edges/` (PNG, named as the images). `P` maps world points to continuous pixel coordinates with
//! the image's top-left corner at `(0, 0)` (pixel `(i, j)` centred at `(i + 0.5, j + 0.5)`,
//! Blender's and COLMAP's convention). Poses are in the capture's own frame.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Matrix3x4;
use nef_geometry::{GeometryError, Intrinsics};

use crate::DataError;
use crate::colmap::Distortion;
use crate::frames::{CameraSpec, FrameSpec, Parsed, SkippedView, split_frames};
use crate::options::{LoadOptions, Split};
use crate::radiance::decompose_projection;

/// The matrices' folder.
pub(crate) const CAMERAS_DIR: &str = "cameras";
/// The images' folder.
pub(crate) const IMAGES_DIR: &str = "images";
/// The matrix files' extension.
pub(crate) const EXTENSION: &str = "projmatrix";
/// Most skew a camera may have, relative to its focal length (our intrinsics have none).
const MAX_SKEW: f64 = 1e-6;

/// A projection-matrix folder has `cameras/` holding `.projmatrix` files.
pub(crate) fn detect(root: &Path) -> bool {
    let dir = root.join(CAMERAS_DIR);
    std::fs::read_dir(&dir).is_ok_and(|mut r| {
        r.any(|e| e.is_ok_and(|e| e.path().extension().is_some_and(|x| x == EXTENSION)))
    })
}

/// The last run of digits in a file stem, as a number.
fn trailing_number(stem: &str) -> Option<u64> {
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

fn list(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let read = std::fs::read_dir(dir).map_err(|source| {
        if dir.is_dir() {
            DataError::Io {
                path: dir.to_path_buf(),
                source,
            }
        } else {
            DataError::MissingFolder {
                path: dir.to_path_buf(),
            }
        }
    })?;
    let mut v: Vec<PathBuf> = read.filter_map(Result::ok).map(|e| e.path()).collect();
    v.sort();
    Ok(v)
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|x| x.to_str())
        .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
}

/// The image files: those in `images/`, else those of its only subfolder.
fn image_files(root: &Path) -> Result<Vec<PathBuf>, DataError> {
    let dir = root.join(IMAGES_DIR);
    let entries = list(&dir)?;
    let images: Vec<PathBuf> = entries.iter().filter(|p| is_image(p)).cloned().collect();
    if !images.is_empty() {
        return Ok(images);
    }
    let subs: Vec<&PathBuf> = entries.iter().filter(|p| p.is_dir()).collect();
    match subs.as_slice() {
        [one] => Ok(list(one)?.into_iter().filter(|p| is_image(p)).collect()),
        [] => Err(DataError::MissingFile {
            path: dir,
            detail: "no images (.png, .jpg)".into(),
        }),
        many => Err(DataError::Invalid {
            path: dir,
            detail: format!(
                "several image folders ({}); keep one sequence per scene folder",
                many.iter()
                    .filter_map(|p| p.file_name())
                    .map(|n| n.to_string_lossy().into_owned())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }),
    }
}

/// The `.projmatrix` text of `camera` (the inverse of the reader): `P = K [R | t]` in
/// continuous pixel coordinates, three rows of four numbers in their shortest exact form.
pub fn projmatrix_text(camera: &nef_geometry::Camera) -> String {
    let k = &camera.intrinsics;
    let r = camera
        .pose
        .rotation_in(nef_geometry::Convention::OpenCv)
        .transpose();
    let t = -r * camera.pose.center().coords;
    let kk = nalgebra::Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
    let (m, v) = (kk * r, kk * t);
    (0..3)
        .map(|i| {
            format!(
                "{:?} {:?} {:?} {:?}\n",
                m[(i, 0)],
                m[(i, 1)],
                m[(i, 2)],
                v[i]
            )
        })
        .collect()
}

/// Reads one `.projmatrix`: 12 finite numbers.
pub(crate) fn read_projmatrix(path: &Path) -> Result<Matrix3x4<f64>, DataError> {
    crate::require_file(path)?;
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |detail: String| DataError::Parse {
        path: path.to_path_buf(),
        line: None,
        detail,
    };
    let v = text
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("{t:?} is not a finite number")))
        })
        .collect::<Result<Vec<f64>, _>>()?;
    if v.len() != 12 {
        return Err(bad(format!(
            "a projection matrix has 12 numbers (3 rows of 4), found {}",
            v.len()
        )));
    }
    Ok(Matrix3x4::from_row_slice(&v))
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let cam_dir = root.join(CAMERAS_DIR);
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: cam_dir });
    }
    let mut cameras: BTreeMap<u64, PathBuf> = BTreeMap::new();
    for p in list(&cam_dir)? {
        if p.extension().is_some_and(|x| x == EXTENSION)
            && let Some(n) = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(trailing_number)
        {
            cameras.insert(n, p);
        }
    }
    let images = image_files(root)?;
    let mut results = Vec::new();
    let mut unpaired = Vec::new();
    for (index, img) in images.iter().enumerate() {
        let name = crate::frames::frame_name(img);
        let Some(cam) = trailing_number(&name).and_then(|n| cameras.get(&n)) else {
            unpaired.push(SkippedView::new(
                index,
                name.clone(),
                &DataError::MissingFile {
                    path: img.clone(),
                    detail: format!(
                        "no {EXTENSION} file in {} with its number",
                        cam_dir.display()
                    ),
                },
            ));
            continue;
        };
        let spec = frame_spec(root, index, img, cam);
        results.push((index, name, spec));
    }
    let (frames, mut skipped) = split_frames(results, opts.strict)?;
    if opts.strict
        && let Some(s) = unpaired.first()
    {
        return Err(DataError::Invalid {
            path: root.to_path_buf(),
            detail: format!("{}: {}", s.name, s.reason),
        });
    }
    skipped.extend(unpaired);
    skipped.sort_by_key(|s| s.frame);
    Parsed::capture(cam_dir, frames, skipped, Vec::new())
}

fn frame_spec(root: &Path, index: usize, img: &Path, cam: &Path) -> Result<FrameSpec, DataError> {
    let p = read_projmatrix(cam)?;
    let bad = |detail: String| DataError::Invalid {
        path: cam.to_path_buf(),
        detail,
    };
    let d = decompose_projection(&p).map_err(bad)?;
    let k = d.k;
    if k[(0, 1)].abs() > MAX_SKEW * k[(0, 0)] {
        return Err(bad(format!(
            "the camera has skew {} (not supported)",
            k[(0, 1)]
        )));
    }
    let (w, h) = image::image_dimensions(img).map_err(|source| DataError::Decode {
        path: img.to_path_buf(),
        source,
    })?;
    let intrinsics =
        Intrinsics::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], w, h).map_err(|source| {
            DataError::BadIntrinsics {
                path: cam.to_path_buf(),
                frame: index,
                source,
            }
        })?;
    let pose = d
        .pose()
        .map_err(|source: GeometryError| DataError::BadPose {
            path: cam.to_path_buf(),
            frame: index,
            source,
        })?;
    Ok(FrameSpec {
        index,
        edge_path: super::colmap::edge_path(root, &crate::frames::frame_name(img)),
        rgb_path: img.to_path_buf(),
        mask_path: None,
        pose,
        camera: CameraSpec::Calibrated {
            intrinsics,
            distortion: Distortion::default(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_pair_images_with_matrices() {
        assert_eq!(trailing_number("midday-640x-0007"), Some(7));
        assert_eq!(trailing_number("007"), Some(7));
        assert_eq!(trailing_number("frame12b"), Some(12));
        assert_eq!(trailing_number("none"), None);
    }

    #[test]
    fn bad_matrices_are_refused_naming_the_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("001.projmatrix");
        std::fs::write(&p, "1 0 0 0\n0 1 0 0\n").unwrap();
        let e = read_projmatrix(&p).unwrap_err().to_string();
        assert!(e.contains("found 8") && e.contains("001.projmatrix"), "{e}");
        std::fs::write(&p, "1 0 0 0\n0 1 0 0\n0 0 nan 1\n").unwrap();
        let e = read_projmatrix(&p).unwrap_err().to_string();
        assert!(e.contains("not a finite number"), "{e}");
        let e = read_projmatrix(&d.path().join("002.projmatrix"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("002.projmatrix"), "{e}");
    }
}
