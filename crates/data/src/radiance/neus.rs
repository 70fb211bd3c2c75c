//! The NeuS/IDR layout (NeuS's `dataset.py`): `cameras.npz` or `cameras_sphere.npz` with
//! `world_mat_i` (the projection `K [R | t]`) and `scale_mat_i` (the normalised frame, the
//! object in the unit sphere, to the capture's world); `image/NNNNNN.png`, `mask/NNN.png`.
//! Also read: the variant with `intrinsics` (N, 3, 3 or 4, 4) and `extrinsics` (N, 4, 4
//! or 3, 4, world-to-camera) arrays, optionally with `scale_mat` or `scale_mat_i`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};
use nef_geometry::{Convention, Intrinsics, Pose};

use super::{
    DTU_DOWNSAMPLE, Loaded, NpyArray, NpzFile, RadianceOptions, RadianceView, check_memory,
    common_size, decode_all, dtu_split, file_name, skip, to_f32,
};
use crate::DataError;

/// The camera files looked for, in order.
pub const NEUS_CAMERA_FILES: [&str; 2] = ["cameras.npz", "cameras_sphere.npz"];
/// Most skew a camera may have, relative to its focal length (our intrinsics have none).
const MAX_SKEW: f64 = 1e-6;

/// The first NeuS camera file present in `dir`.
pub(crate) fn camera_file(dir: &Path) -> Option<PathBuf> {
    NEUS_CAMERA_FILES
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_file())
}

/// A projection matrix split into intrinsics and pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecomposedCamera {
    /// Upper triangular with a positive diagonal and `K[2][2] = 1`, in OpenCV's pixel
    /// coordinates (pixel centres at integers), as the projection matrix was.
    pub k: Matrix3<f64>,
    /// World-to-camera rotation (OpenCV axes), determinant +1.
    pub rotation: Matrix3<f64>,
    /// Camera centre in the world.
    pub center: Vector3<f64>,
}

impl DecomposedCamera {
    /// The camera-to-world pose.
    pub fn pose(&self) -> Result<Pose, nef_geometry::GeometryError> {
        Pose::from_rotation_translation(
            &self.rotation.transpose(),
            &self.center,
            Convention::OpenCv,
        )
    }
}

/// Splits `P = s K [R | t]` (any nonzero scale `s`, sign included) by RQ decomposition of
/// its left 3x3 block: `K` upper triangular with a positive diagonal, normalised to
/// `K[2][2] = 1`, `R` a rotation, the centre `-M^-1 p4`. Fails on non-finite or singular
/// matrices.
pub fn decompose_projection(p: &Matrix3x4<f64>) -> Result<DecomposedCamera, String> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err("projection matrix holds a non-finite value".into());
    }
    let mut m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let mut p4: Vector3<f64> = p.column(3).into_owned();
    let det = m.determinant();
    let scale = m.norm();
    if det.abs() <= 1e-12 * scale.powi(3) {
        return Err(format!(
            "projection matrix is singular (det of its 3x3 block {det:.3e})"
        ));
    }
    // P and -P are the same camera; take the sign that makes R a rotation.
    if det < 0.0 {
        m = -m;
        p4 = -p4;
    }
    // RQ from QR: with J the exchange matrix, (J M)^T = Q U gives M = (J U^T J)(J Q^T).
    let j = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (j * m).transpose().qr();
    let mut k = j * qr.r().transpose() * j;
    let mut r = j * qr.q().transpose();
    // Positive diagonal: K D and D R with D = diag(sign K_ii), D^2 = I.
    for i in 0..3 {
        if k[(i, i)] < 0.0 {
            k.column_mut(i).neg_mut();
            r.row_mut(i).neg_mut();
        }
    }
    let center = -(m.try_inverse().ok_or("projection matrix is singular")? * p4);
    k /= k[(2, 2)];
    // The factors are exactly triangular up to rounding; clear what is below the diagonal.
    k[(1, 0)] = 0.0;
    k[(2, 0)] = 0.0;
    k[(2, 1)] = 0.0;
    Ok(DecomposedCamera {
        k,
        rotation: r,
        center,
    })
}

/// The images of a NeuS/IDR scene by view id, as `nvs_eval.py`'s `dtu_files`: `image/*.png`
/// sorted by name, the id the integer value of the file stem (a later file of the same id
/// wins). Files whose stem is not an integer are returned apart.
pub fn dtu_image_files(dir: &Path) -> Result<(BTreeMap<usize, PathBuf>, Vec<PathBuf>), DataError> {
    let image_dir = dir.join("image");
    let read = std::fs::read_dir(&image_dir).map_err(|source| {
        if image_dir.is_dir() {
            DataError::Io {
                path: image_dir.clone(),
                source,
            }
        } else {
            DataError::MissingFolder {
                path: image_dir.clone(),
            }
        }
    })?;
    let mut names: Vec<String> = read
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".png"))
        .collect();
    names.sort();
    let mut by_id = BTreeMap::new();
    let mut other = Vec::new();
    for n in names {
        let path = image_dir.join(&n);
        match n[..n.len() - 4].parse::<usize>() {
            Ok(id) => {
                by_id.insert(id, path);
            }
            Err(_) => other.push(path),
        }
    }
    Ok((by_id, other))
}

/// The mask of view `id`: `mask/NNN.png`, else `mask/NNNNNN.png`; `None` when neither exists.
pub fn dtu_mask_path(dir: &Path, id: usize) -> Option<PathBuf> {
    [format!("{id:03}.png"), format!("{id:06}.png")]
        .into_iter()
        .map(|n| dir.join("mask").join(n))
        .find(|p| p.is_file())
}

fn matrix4(a: &NpyArray) -> Option<Matrix4<f64>> {
    match a.shape[..] {
        [4, 4] => Some(Matrix4::from_row_slice(&a.data)),
        [3, 4] => {
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 4>(0, 0)
                .copy_from(&Matrix3x4::from_row_slice(&a.data));
            Some(m)
        }
        _ => None,
    }
}

fn to_rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Each camera's projection `P = world_mat @ scale_mat` (first 3 rows) with its
/// `scale_mat`, or why it has none, by view id; and the scene's `scale_mat` (of the lowest
/// id).
type Projections = (
    BTreeMap<usize, Result<(Matrix3x4<f64>, Matrix4<f64>), String>>,
    Option<Matrix4<f64>>,
);

fn projections(npz: &NpzFile) -> Result<Projections, DataError> {
    let file = npz
        .path()
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut out = BTreeMap::new();
    let mut scale0 = None;
    let ids: BTreeSet<usize> = npz
        .names()
        .filter_map(|n| n.strip_prefix("world_mat_")?.parse().ok())
        .collect();
    if !ids.is_empty() {
        for id in ids {
            let p = (|| -> Result<(Matrix3x4<f64>, Matrix4<f64>), String> {
                let shape_err = |k: &str, a: &NpyArray| {
                    format!("{k} in {file} has shape {:?}, expected (4, 4)", a.shape)
                };
                let wk = format!("world_mat_{id}");
                let w = npz.array(&wk).map_err(|e| e.to_string())?;
                let w = matrix4(&w).ok_or_else(|| shape_err(&wk, &w))?;
                let sk = format!("scale_mat_{id}");
                let s = if npz.contains(&sk) {
                    let s = npz.array(&sk).map_err(|e| e.to_string())?;
                    matrix4(&s).ok_or_else(|| shape_err(&sk, &s))?
                } else {
                    Matrix4::identity()
                };
                if scale0.is_none() {
                    scale0 = Some(s);
                }
                Ok(((w * s).fixed_view::<3, 4>(0, 0).into_owned(), s))
            })();
            out.insert(id, p);
        }
        return Ok((out, scale0));
    }
    if npz.contains("intrinsics") && npz.contains("extrinsics") {
        let k = npz.array("intrinsics")?;
        let e = npz.array("extrinsics")?;
        let bad = |detail: String| DataError::Invalid {
            path: npz.path().to_path_buf(),
            detail,
        };
        let (n, kd) = match k.shape[..] {
            [n, 3, 3] => (n, 3),
            [n, 4, 4] => (n, 4),
            _ => {
                return Err(bad(format!(
                    "intrinsics has shape {:?}, expected (N, 3, 3) or (N, 4, 4)",
                    k.shape
                )));
            }
        };
        let er = match e.shape[..] {
            [m, r @ (3 | 4), 4] if m == n => r,
            _ => {
                return Err(bad(format!(
                    "extrinsics has shape {:?}, expected ({n}, 4, 4) or ({n}, 3, 4)",
                    e.shape
                )));
            }
        };
        let shared_scale = if npz.contains("scale_mat") {
            let s = npz.array("scale_mat")?;
            Some(matrix4(&s).ok_or_else(|| {
                bad(format!(
                    "scale_mat has shape {:?}, expected (4, 4)",
                    s.shape
                ))
            })?)
        } else {
            None
        };
        for id in 0..n {
            let kb = &k.data[id * kd * kd..(id + 1) * kd * kd];
            let km = Matrix3::from_fn(|i, j| kb[i * kd + j]);
            let eb = &e.data[id * er * 4..(id + 1) * er * 4];
            let em = Matrix3x4::from_fn(|i, j| eb[i * 4 + j]);
            let sk = format!("scale_mat_{id}");
            let s = match shared_scale {
                Some(s) => Ok(s),
                None if npz.contains(&sk) => {
                    let s = npz.array(&sk)?;
                    matrix4(&s).ok_or_else(|| format!("{sk} has shape {:?}", s.shape))
                }
                None => Ok(Matrix4::identity()),
            };
            let p = s.map(|s| {
                if scale0.is_none() {
                    scale0 = Some(s);
                }
                (km * em * s, s)
            });
            out.insert(id, p);
        }
        return Ok((out, scale0));
    }
    Err(DataError::Npz {
        path: npz.path().to_path_buf(),
        detail: "no world_mat_i arrays (NeuS/IDR) and no intrinsics + extrinsics arrays".into(),
    })
}

/// One view's files and camera, before decoding.
pub(crate) struct Spec {
    pub id: usize,
    pub image: PathBuf,
    pub mask: Option<PathBuf>,
    /// The camera in the normalised frame (`world_mat @ scale_mat`).
    pub camera: DecomposedCamera,
    pub pose: Pose,
    /// The view's `scale_mat`: the normalised frame to the capture's world.
    pub scale: Matrix4<f64>,
}

/// The cameras of a NeuS/IDR folder, before any image is decoded.
pub(crate) struct Specs {
    /// The camera file read.
    pub cam_path: PathBuf,
    pub specs: Vec<Spec>,
    /// Views left out: name and reason.
    pub skipped: Vec<(String, String)>,
    /// The scene's `scale_mat` (of the lowest id).
    pub scale0: Option<Matrix4<f64>>,
}

/// Reads the camera file and lists the views of the NeuS/IDR folder `dir`.
pub(crate) fn specs(dir: &Path) -> Result<Specs, DataError> {
    let cam_path = camera_file(dir).ok_or_else(|| DataError::UnknownRadianceLayout {
        dir: dir.to_path_buf(),
    })?;
    let cam_name = file_name(&cam_path);
    let npz = NpzFile::open(&cam_path)?;
    let (projections, scale0) = projections(&npz)?;
    let (images, others) = dtu_image_files(dir)?;
    let mut skipped = Vec::new();
    for p in others {
        skip(
            &mut skipped,
            file_name(&p),
            format!("{}: the file name is not a view id", p.display()),
        );
    }
    let has_masks = dir.join("mask").is_dir();
    let mut specs = Vec::new();
    let ids: BTreeSet<usize> = projections.keys().chain(images.keys()).copied().collect();
    for id in ids {
        let Some(image) = images.get(&id) else {
            skip(
                &mut skipped,
                format!("{id:06}.png"),
                format!(
                    "{}: no image for camera {id} (neither {id:06}.png nor {id:03}.png)",
                    dir.join("image").display()
                ),
            );
            continue;
        };
        let name = file_name(image);
        let camera = match projections.get(&id) {
            None => Err(format!("{cam_name} has no camera for view {id}")),
            Some(Err(e)) => Err(e.clone()),
            Some(Ok((p, scale))) => decompose_projection(p).and_then(|c| {
                let skew = c.k[(0, 1)];
                if skew.abs() > MAX_SKEW * c.k[(0, 0)] {
                    return Err(format!(
                        "camera {id} has skew {skew:.3e} (fx {:.3}); skewed cameras are not \
                         supported",
                        c.k[(0, 0)]
                    ));
                }
                let pose = c.pose().map_err(|e| e.to_string())?;
                Ok((c, pose, *scale))
            }),
        };
        match camera {
            Ok((camera, pose, scale)) => {
                let mask = dtu_mask_path(dir, id);
                if has_masks && mask.is_none() {
                    tracing::warn!("{}: no mask for view {id}", dir.join("mask").display());
                }
                specs.push(Spec {
                    id,
                    image: image.clone(),
                    mask,
                    camera,
                    pose,
                    scale,
                });
            }
            Err(reason) => skip(
                &mut skipped,
                name,
                format!("{}: {reason}", cam_path.display()),
            ),
        }
    }
    Ok(Specs {
        cam_path,
        specs,
        skipped,
        scale0,
    })
}

pub(super) fn load(dir: &Path, opts: &RadianceOptions) -> Result<Loaded, DataError> {
    let Specs {
        cam_path,
        specs,
        mut skipped,
        scale0,
    } = specs(dir)?;
    // The reduction: asked, else RegNeRF's 4 (its evaluation reduces every DTU image by 4,
    // so training must see the same pixels), else none when the sides do not divide by 4.
    let reduce = match opts.downsample {
        Some(f) => f,
        None => specs
            .first()
            .and_then(|s| image::image_dimensions(&s.image).ok())
            .map_or(1, |(w, h)| {
                if w % DTU_DOWNSAMPLE == 0 && h % DTU_DOWNSAMPLE == 0 {
                    DTU_DOWNSAMPLE
                } else {
                    1
                }
            }),
    };
    if let Some(first) = specs.first() {
        check_memory(dir, specs.len(), &first.image, reduce)?;
    }
    let jobs: Vec<(PathBuf, Option<PathBuf>)> = specs
        .iter()
        .map(|s| (s.image.clone(), s.mask.clone()))
        .collect();
    let decoded = decode_all(&jobs, reduce);
    let size = common_size(decoded.iter().flatten().map(|(i, _)| (i.width, i.height)));
    let mut views = Vec::new();
    let f = f64::from(reduce);
    for (s, d) in specs.iter().zip(decoded) {
        let name = file_name(&s.image);
        let view = d.and_then(|(img, mask)| {
            if Some((img.width, img.height)) != size {
                let (w, h) = size.unwrap_or_default();
                return Err(DataError::SizeMismatch {
                    path: s.image.clone(),
                    detail: format!(
                        "{}x{} after the 1/{reduce} reduction, the other images are {w}x{h}",
                        img.width, img.height
                    ),
                });
            }
            if let (Some(m), Some(p)) = (&mask, &s.mask)
                && (m.width, m.height) != (img.width, img.height)
            {
                return Err(DataError::SizeMismatch {
                    path: p.clone(),
                    detail: format!(
                        "mask is {}x{}, its image {}x{} (after the 1/{reduce} reduction)",
                        m.width, m.height, img.width, img.height
                    ),
                });
            }
            let k = &s.camera.k;
            // OpenCV pixel coordinates to continuous ones (+0.5), then the reduction.
            let intrinsics = Intrinsics::new(
                k[(0, 0)] / f,
                k[(1, 1)] / f,
                (k[(0, 2)] + 0.5) / f,
                (k[(1, 2)] + 0.5) / f,
                img.width,
                img.height,
            )
            .map_err(|e| DataError::Invalid {
                path: cam_path.clone(),
                detail: format!("camera {}: {e}", s.id),
            })?;
            Ok(RadianceView {
                name: name.clone(),
                index: s.id,
                intrinsics,
                pose: s.pose,
                rgb: to_f32(&img),
                mask: mask.map(|m| m.data.iter().map(|p| p[0] as f32).collect()),
            })
        });
        match view {
            Ok(v) => views.push(v),
            Err(e) => skip(&mut skipped, name, e.to_string()),
        }
    }
    // Bounds of the unit sphere seen from the cameras.
    let dists: Vec<f64> = views
        .iter()
        .map(|v| v.pose.center().coords.norm())
        .collect();
    let nearest = dists.iter().copied().fold(f64::INFINITY, f64::min);
    let farthest = dists.iter().copied().fold(0.0, f64::max);
    let far = farthest + 1.0;
    // A camera inside the sphere still needs a positive near bound.
    let near = (nearest - 1.0).max(1e-3 * far);
    let (width, height) = size.unwrap_or_default();
    let (train, test) = dtu_split(opts.n_train);
    Ok(Loaded {
        views,
        skipped,
        width,
        height,
        near,
        far,
        scale_mat: scale0.map(|s| to_rows(&s)),
        train,
        test,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn synthetic(k: Matrix3<f64>, r: Matrix3<f64>, c: Vector3<f64>) -> Matrix3x4<f64> {
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        rt.set_column(3, &(-r * c));
        k * rt
    }

    #[test]
    fn rq_round_trip() {
        let k = Matrix3::new(1200.0, 0.0, 799.5, 0.0, 1180.0, 601.25, 0.0, 0.0, 1.0);
        for (axis, angle, c) in [
            (
                Vector3::new(0.3, -1.0, 0.2),
                2.5,
                Vector3::new(1.0, -2.0, 3.0),
            ),
            (
                Vector3::new(1.0, 0.0, 0.0),
                0.0,
                Vector3::new(0.0, 0.0, -4.0),
            ),
            (
                Vector3::new(0.0, 0.0, 1.0),
                3.1,
                Vector3::new(0.5, 0.5, 0.5),
            ),
        ] {
            let r =
                *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix();
            for s in [1.0, -3.7, 1e-3] {
                let p = synthetic(k, r, c) * s;
                let d = decompose_projection(&p).unwrap();
                assert!((d.k - k).abs().max() < 1e-9, "{} vs {k}", d.k);
                assert!((d.rotation - r).abs().max() < 1e-12);
                assert!((d.center - c).abs().max() < 1e-12);
                let pose = d.pose().unwrap();
                assert!((pose.center().coords - c).norm() < 1e-12);
                // The camera looks down its +z: the world point 1 ahead projects to (cx, cy).
                let ahead = c + r.transpose() * Vector3::new(0.0, 0.0, 1.0);
                let x = p * ahead.push(1.0);
                assert!((x[0] / x[2] - 799.5).abs() < 1e-9);
            }
        }
        // Skew survives the decomposition (it is refused later, by the loader).
        let mut ks = k;
        ks[(0, 1)] = 2.0;
        let d =
            decompose_projection(&synthetic(ks, Matrix3::identity(), Vector3::zeros())).unwrap();
        assert!((d.k[(0, 1)] - 2.0).abs() < 1e-9);
        assert!(decompose_projection(&Matrix3x4::zeros()).is_err());
        let mut nan = synthetic(k, Matrix3::identity(), Vector3::zeros());
        nan[(0, 0)] = f64::NAN;
        assert!(decompose_projection(&nan).is_err());
    }
}
