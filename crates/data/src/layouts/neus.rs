//! NeuS / IDR / MonoSDF captures in `nef reconstruct`: `cameras.npz` (or
//! `cameras_sphere.npz`) with `world_mat_i` and `scale_mat_i` (or the `intrinsics` +
//! `extrinsics` arrays), `image/NNNNNN.png` and, when there, `mask/NNN.png`, read as
//! `nef radiance` reads them (see `crate::radiance`).
//!
//! The capture's own world frame is `world_mat`'s (DTU's, for DTU). `scale_mat` maps the
//! normalised frame, the object in the unit sphere, into it; it must be a scale and a
//! translation, as NeuS's preprocessing writes it. The object masks become the views'
//! alpha: the renders' edge detector then sees the object alone, the background gone, and
//! the view-consistency test can use the masks. Without masks the photographs are
//! detected like any other photo capture.

use std::path::Path;

use nalgebra::{Matrix4, Point3, Vector3};
use nef_geometry::{Aabb, Intrinsics, Similarity};

use crate::DataError;
use crate::colmap::Distortion;
use crate::frames::{CameraSpec, FrameSpec, Parsed, SkippedView, split_frames};
use crate::options::{LoadOptions, Split};
use crate::radiance::neus::{Spec, Specs, camera_file, specs};

/// Relative tolerance on `scale_mat` being `s I` in its 3x3 block.
const SCALE_TOLERANCE: f64 = 1e-9;

/// A NeuS camera file beside an `image/` folder.
pub(crate) fn detect(root: &Path) -> bool {
    camera_file(root).is_some() && root.join("image").is_dir()
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let Specs {
        cam_path,
        specs,
        skipped: listed,
        ..
    } = specs(root)?;
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: cam_path });
    }
    let mut skipped = Vec::new();
    for (name, reason) in listed {
        if opts.strict {
            return Err(DataError::Invalid {
                path: cam_path,
                detail: format!("view {name}: {reason}"),
            });
        }
        // The reason was logged when the view was listed.
        let frame = name
            .split('.')
            .next()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        skipped.push(SkippedView {
            frame,
            name,
            reason,
        });
    }
    let results = specs
        .iter()
        .map(|s| {
            let name = crate::frames::frame_name(&s.image);
            (s.id, name, frame(root, &cam_path, s))
        })
        .collect();
    let (frames, more) = split_frames(results, opts.strict)?;
    skipped.extend(more);
    // No sparse points: the region of interest is the views' edge hull (which the masks
    // make the object's own), clipped to the cube about `scale_mat`'s sphere.
    let bound = sphere_bound(specs.iter().filter_map(|s| similarity(&s.scale).ok()));
    let mut parsed = Parsed::capture(cam_path, frames, skipped, Vec::new())?;
    if let Some(hint) = &mut parsed.capture {
        hint.bound = bound;
    }
    Ok(parsed)
}

/// The cube about the unit sphere of NeuS's normalised frame in the capture's frame: the
/// union over the views' `scale_mat`s (NeuS writes one for all); `None` without any.
fn sphere_bound(scales: impl Iterator<Item = Similarity>) -> Option<Aabb> {
    scales
        .filter_map(|s| {
            let (c, r) = (s.apply(&Point3::origin()), s.scale);
            Aabb::new(c - Vector3::repeat(r), c + Vector3::repeat(r)).ok()
        })
        .reduce(|a, b| Aabb {
            min: a.min.inf(&b.min),
            max: a.max.sup(&b.max),
        })
}

/// One view in the capture's world frame.
fn frame(root: &Path, cam_path: &Path, s: &Spec) -> Result<FrameSpec, DataError> {
    let bad = |detail: String| DataError::Invalid {
        path: cam_path.to_path_buf(),
        detail: format!("camera {}: {detail}", s.id),
    };
    let to_world = similarity(&s.scale).map_err(bad)?;
    let pose = to_world
        .apply_pose(&s.pose)
        .map_err(|e| bad(e.to_string()))?;
    let (w, h) = image::image_dimensions(&s.image).map_err(|source| DataError::Decode {
        path: s.image.clone(),
        source,
    })?;
    let k = &s.camera.k;
    // OpenCV pixel coordinates (centres at integers) to ours (centres at +0.5). A
    // similarity leaves the intrinsics as they are.
    let intrinsics = Intrinsics::new(k[(0, 0)], k[(1, 1)], k[(0, 2)] + 0.5, k[(1, 2)] + 0.5, w, h)
        .map_err(|e| bad(e.to_string()))?;
    let name = s
        .image
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    Ok(FrameSpec {
        index: s.id,
        edge_path: super::colmap::edge_path(root, &name),
        rgb_path: s.image.clone(),
        mask_path: s.mask.clone(),
        pose,
        camera: CameraSpec::Calibrated {
            intrinsics,
            distortion: Distortion::default(),
        },
    })
}

/// `scale_mat` as a similarity (`x -> s x + t`), or why it is not one.
fn similarity(m: &Matrix4<f64>) -> Result<Similarity, String> {
    let s = m[(0, 0)];
    let off_diagonal = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .filter(|&(i, j)| i != j)
        .map(|(i, j)| m[(i, j)].abs())
        .fold(0.0, f64::max);
    let tol = SCALE_TOLERANCE * s.abs().max(f64::MIN_POSITIVE);
    if s.is_nan()
        || s <= 0.0
        || (m[(1, 1)] - s).abs() > tol
        || (m[(2, 2)] - s).abs() > tol
        || off_diagonal > tol
        || m[(3, 0)] != 0.0
        || m[(3, 1)] != 0.0
        || m[(3, 2)] != 0.0
        || m[(3, 3)] != 1.0
    {
        return Err(format!(
            "scale_mat is not a uniform scale and a translation (its 3x3 block's diagonal \
             {:.6} {:.6} {:.6}, last row {:?}); only those are supported",
            m[(0, 0)],
            m[(1, 1)],
            m[(2, 2)],
            [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]]
        ));
    }
    Similarity::new(s, Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_mats_are_similarities_or_refused() {
        let mut m = Matrix4::identity() * 2.5;
        m[(3, 3)] = 1.0;
        m[(0, 3)] = 1.0;
        m[(2, 3)] = -3.0;
        let s = similarity(&m).unwrap();
        assert_eq!(s.scale, 2.5);
        assert_eq!(s.offset, Vector3::new(1.0, 0.0, -3.0));
        let mut skewed = m;
        skewed[(1, 1)] = 2.0;
        assert!(similarity(&skewed).unwrap_err().contains("uniform scale"));
        let mut rotated = m;
        rotated[(0, 1)] = 0.3;
        assert!(similarity(&rotated).is_err());
        let mut projective = m;
        projective[(3, 0)] = 0.1;
        assert!(similarity(&projective).is_err());
        assert!(similarity(&(-m)).is_err());
        assert!(similarity(&Matrix4::from_element(f64::NAN)).is_err());
    }

    /// A NeuS folder of 3 views of 64x48 (cameras 4 units out on the x axis, looking at the
    /// origin), masks on the left half; `edit` changes each view's `scale_mat`.
    fn folder(edit: impl Fn(usize, &mut Matrix4<f64>)) -> tempfile::TempDir {
        use crate::radiance::{NpyArray, npz_bytes};
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("image")).unwrap();
        std::fs::create_dir(d.path().join("mask")).unwrap();
        let mut arrays = Vec::new();
        for id in 0..3 {
            let img = image::RgbImage::from_fn(64, 48, |x, y| {
                image::Rgb([(x * 3) as u8, (y * 4) as u8, 90])
            });
            img.save(d.path().join(format!("image/{id:06}.png")))
                .unwrap();
            let mask = image::GrayImage::from_fn(64, 48, |x, _| {
                image::Luma([if x < 32 { 255 } else { 0 }])
            });
            mask.save(d.path().join(format!("mask/{id:03}.png")))
                .unwrap();
            // K [R | t]: the camera at (4 + id, 0, 0) looking down -x, y down.
            let k = nalgebra::Matrix3::new(80.0, 0.0, 31.5, 0.0, 80.0, 23.5, 0.0, 0.0, 1.0);
            let r = nalgebra::Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, -1.0, -1.0, 0.0, 0.0);
            let c = Vector3::new(4.0 + id as f64, 0.0, 0.0);
            let mut w = Matrix4::identity();
            w.fixed_view_mut::<3, 3>(0, 0).copy_from(&(k * r));
            w.fixed_view_mut::<3, 1>(0, 3).copy_from(&(k * (-(r * c))));
            let mut s = Matrix4::identity() * 2.0;
            s[(3, 3)] = 1.0;
            s[(0, 3)] = 0.5;
            edit(id, &mut s);
            let rows = |m: &Matrix4<f64>| {
                NpyArray::new(vec![4, 4], m.transpose().as_slice().to_vec()).unwrap()
            };
            arrays.push((format!("world_mat_{id}"), rows(&w)));
            arrays.push((format!("scale_mat_{id}"), rows(&s)));
        }
        let named: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
        std::fs::write(d.path().join("cameras.npz"), npz_bytes(&named).unwrap()).unwrap();
        d
    }

    #[test]
    fn views_come_in_world_mats_frame_with_their_masks() {
        let d = folder(|_, _| {});
        assert!(detect(d.path()));
        let p = parse(d.path(), &LoadOptions::default()).unwrap();
        assert_eq!(p.frames.len(), 3);
        assert!(p.skipped.is_empty() && p.capture.is_some());
        for (id, f) in p.frames.iter().enumerate() {
            assert!(
                (f.pose.center() - nalgebra::Point3::new(4.0 + id as f64, 0.0, 0.0)).norm() < 1e-9
            );
            assert!((f.pose.forward().normalize() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
            let CameraSpec::Calibrated { intrinsics: k, .. } = &f.camera else {
                panic!("a calibrated camera");
            };
            // OpenCV's 31.5 is the centre of a 64-pixel row: 32 in our convention.
            assert!(
                (k.fx - 80.0).abs() < 1e-9
                    && (k.cx - 32.0).abs() < 1e-9
                    && (k.cy - 24.0).abs() < 1e-9
            );
            assert_eq!(
                f.mask_path,
                Some(d.path().join(format!("mask/{id:03}.png")))
            );
        }
        // The masks are the views' alpha.
        let scene = crate::load_scene(
            d.path(),
            &LoadOptions {
                load_alpha: true,
                resolution: None,
                edges: crate::EdgeMaps::Auto(crate::EdgeDetector::default()),
                bbox: Some(nef_geometry::Aabb::cube(-1.0, 1.0).unwrap()),
                ..LoadOptions::default()
            },
        )
        .unwrap();
        let a = scene.views[0].alpha.as_ref().unwrap();
        assert_eq!((a.get(2, 3), a.get(50, 3)), (1.0, 0.0));
        // The declared bound: the cube about scale_mat's sphere, centre (0.5, 0, 0), radius 2.
        let bound = p.capture.as_ref().and_then(|h| h.bound).unwrap();
        let want = Aabb::new(Point3::new(-1.5, -2.0, -2.0), Point3::new(2.5, 2.0, 2.0)).unwrap();
        assert_eq!(bound, want);
        // Without --bbox the region of interest stays inside it, whatever the edge hull of
        // three nearly coincident views makes of their depth.
        let scene = crate::load_scene(
            d.path(),
            &LoadOptions {
                resolution: None,
                edges: crate::EdgeMaps::Auto(crate::EdgeDetector::default()),
                ..LoadOptions::default()
            },
        )
        .unwrap();
        let c = scene.capture.unwrap();
        assert!(
            matches!(
                c.roi_source,
                crate::RoiSource::EdgeHullInBound | crate::RoiSource::Bound
            ),
            "{:?}",
            c.roi_source
        );
        assert!(
            (0..3).all(|k| c.roi.min[k] >= want.min[k] - 1e-12 && c.roi.max[k] <= want.max[k] + 1e-12),
            "{:?}",
            c.roi
        );
    }

    #[test]
    fn a_view_whose_scale_mat_is_no_similarity_is_skipped_or_fatal_when_strict() {
        let d = folder(|id, s| {
            if id == 1 {
                s[(1, 1)] = 3.0;
            }
        });
        let p = parse(d.path(), &LoadOptions::default()).unwrap();
        assert_eq!(p.frames.len(), 2);
        assert_eq!(p.skipped.len(), 1);
        assert!(
            p.skipped[0].reason.contains("cameras.npz"),
            "{}",
            p.skipped[0].reason
        );
        assert!(p.skipped[0].reason.contains("uniform scale"));
        let strict = LoadOptions {
            strict: true,
            ..LoadOptions::default()
        };
        assert!(matches!(
            parse(d.path(), &strict),
            Err(DataError::Invalid { .. })
        ));
    }
}
