//! LLFF captures in `nef reconstruct`: `poses_bounds.npy` and the reduced photographs in
//! `images_8/` (as `nef radiance` reads them, see `crate::radiance`), in the capture's own
//! world frame (COLMAP's). The region of interest comes from the sparse points of
//! `sparse/0/points3D` when they are there, else from the views' depth bounds.

use std::path::Path;

use nalgebra::Point3;

use crate::DataError;
use crate::colmap::{ColmapModel, Distortion};
use crate::frames::{CameraSpec, FrameSpec, Parsed, frame_name, split_frames};
use crate::options::{LoadOptions, Split};
use crate::radiance::{LLFF_IMAGE_DIRS, llff_image_files, poses_bounds, row_intrinsics, row_pose};

/// Pixels per side of the grid of rays whose near and far points stand in for the sparse
/// points when there are none.
const BOUNDS_GRID: u32 = 5;

/// `poses_bounds.npy` beside an images folder.
pub(crate) fn detect(root: &Path) -> bool {
    root.join("poses_bounds.npy").is_file() && LLFF_IMAGE_DIRS.iter().any(|d| root.join(d).is_dir())
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let (pb_path, rows) = poses_bounds(root)?;
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: pb_path });
    }
    let files = llff_image_files(root)?;
    let results = files
        .iter()
        .zip(&rows)
        .enumerate()
        .map(|(index, (file, row))| {
            let spec = (|| -> Result<FrameSpec, DataError> {
                let (w, h) = image::image_dimensions(file).map_err(|source| DataError::Decode {
                    path: file.clone(),
                    source,
                })?;
                let intrinsics =
                    row_intrinsics(row, w, h).map_err(|source| DataError::BadIntrinsics {
                        path: pb_path.clone(),
                        frame: index,
                        source,
                    })?;
                let pose = row_pose(row).map_err(|source| DataError::BadPose {
                    path: pb_path.clone(),
                    frame: index,
                    source,
                })?;
                let name = file.file_name().unwrap_or_default().to_string_lossy();
                Ok(FrameSpec {
                    index,
                    edge_path: super::colmap::edge_path(root, &name),
                    rgb_path: file.clone(),
                    mask_path: None,
                    pose,
                    camera: CameraSpec::Calibrated {
                        intrinsics,
                        distortion: Distortion::default(),
                    },
                })
            })();
            (index, frame_name(file), spec)
        })
        .collect();
    let (frames, skipped) = split_frames(results, opts.strict)?;
    let points = match ColmapModel::read_points(&root.join("sparse").join("0")) {
        Some(Ok(p)) if p.len() >= 20 => p.into_iter().map(Point3::from).collect(),
        Some(Err(e)) => {
            tracing::warn!("ignoring the sparse points: {e}");
            bounds_points(&frames, &rows)
        }
        _ => bounds_points(&frames, &rows),
    };
    Parsed::capture(pb_path, frames, skipped, points)
}

/// The points at each view's near and far bound along a grid of its rays: what the
/// bounds (COLMAP's depth percentiles) say of where the scene is.
fn bounds_points(frames: &[FrameSpec], rows: &[[f64; 17]]) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for f in frames {
        let (CameraSpec::Calibrated { intrinsics: k, .. }, Some(row)) =
            (&f.camera, rows.get(f.index))
        else {
            continue;
        };
        let cam = nef_geometry::Camera::new(*k, f.pose);
        for i in 0..BOUNDS_GRID {
            for j in 0..BOUNDS_GRID {
                let u = (f64::from(i) + 0.5) / f64::from(BOUNDS_GRID) * f64::from(k.width);
                let v = (f64::from(j) + 0.5) / f64::from(BOUNDS_GRID) * f64::from(k.height);
                let ray = cam.ray_at(u, v);
                // Depth along the optical axis, as LLFF's bounds are.
                let cos = ray.dir.dot(&f.pose.forward().normalize()).max(1e-6);
                for depth in [row[15], row[16]] {
                    out.push(ray.origin + ray.dir * (depth / cos));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::radiance::{NpyArray, write_npy_f64};

    /// An LLFF folder: `n` 8x6 images and the rows (`[R | C | hwf]` of a camera at z = -4
    /// looking up +z, bounds 2 and 6), with `edit` applied to the rows.
    fn folder(n: usize, edit: impl Fn(&mut Vec<f64>)) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("images_8")).unwrap();
        let mut rows = Vec::new();
        for i in 0..n {
            image::RgbImage::from_pixel(8, 6, image::Rgb([90, 120, 200]))
                .save(d.path().join(format!("images_8/image{i:03}.png")))
                .unwrap();
            // Columns [down, right, back] and the centre; hwf of 64x48 photos.
            let x = i as f64 * 0.1;
            rows.extend([0.0, 1.0, 0.0, x, 48.0]);
            rows.extend([1.0, 0.0, 0.0, 0.0, 64.0]);
            rows.extend([0.0, 0.0, -1.0, -4.0, 80.0]);
            rows.extend([2.0, 6.0]);
        }
        edit(&mut rows);
        let cols = rows.len().checked_div(n).unwrap_or(17);
        let arr = NpyArray::new(vec![n, cols], rows).unwrap();
        write_npy_f64(d.path().join("poses_bounds.npy"), &arr).unwrap();
        d
    }

    #[test]
    fn cameras_scale_to_the_images_and_bad_rows_are_skipped() {
        let d = folder(3, |r| r[17 + 3] = f64::NAN);
        let p = parse(d.path(), &LoadOptions::default()).unwrap();
        assert_eq!(p.frames.len(), 2);
        assert_eq!(p.skipped.len(), 1);
        assert!(
            p.skipped[0].reason.contains("poses_bounds.npy"),
            "{}",
            p.skipped[0].reason
        );
        let CameraSpec::Calibrated { intrinsics: k, .. } = p.frames[0].camera else {
            panic!("not calibrated")
        };
        // 80 px at 64 wide is 10 px at 8 wide.
        assert!((k.fx - 10.0).abs() < 1e-12 && (k.cx - 4.0).abs() < 1e-12);
        // OpenCV forward is LLFF's -back: +z.
        assert!((p.frames[0].pose.forward().z - 1.0).abs() < 1e-12);
        // No sparse points: the near and far points of 25 rays a view.
        let hint = p.capture.unwrap();
        assert_eq!(hint.points.len(), 2 * 25 * 2);
        assert!(
            hint.points
                .iter()
                .all(|q| (-2.0 - 1e-9..=2.0 + 1e-9).contains(&q.z))
        );
    }

    #[test]
    fn bad_files_are_refused_naming_them() {
        let d = folder(2, |r| r.truncate(2 * 15));
        let e = parse(d.path(), &LoadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("poses_bounds.npy") && e.contains("(N, 17)"),
            "{e}"
        );
        let d = folder(2, |_| ());
        std::fs::remove_file(d.path().join("images_8/image001.png")).unwrap();
        let e = parse(d.path(), &LoadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("1 images but 2 poses"), "{e}");
        let d = folder(2, |_| ());
        std::fs::remove_dir_all(d.path().join("images_8")).unwrap();
        assert!(!detect(d.path()));
    }
}
