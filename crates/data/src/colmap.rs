//! COLMAP sparse models: `cameras`, `images` and `points3D`, in the text (`.txt`) or the
//! binary (`.bin`) form, read and written.
//!
//! Conventions (COLMAP's): an image's pose is world-to-camera, `x_cam = R(q) x_world + t`
//! with the quaternion `q = (qw, qx, qy, qz)`, OpenCV axes (x right, y down, z forward);
//! pixel coordinates have the top-left pixel's centre at `(0.5, 0.5)`, which is
//! [`Intrinsics`]'s convention, so `cx` and `cy` carry over unchanged.
//!
//! ```
//! use nef_data::colmap::{ColmapCamera, ColmapImage, ColmapModel, CameraModel};
//! let model = ColmapModel {
//!     cameras: vec![ColmapCamera { id: 1, model: CameraModel::Pinhole, width: 8, height: 6,
//!         params: vec![10.0, 10.0, 4.0, 3.0] }],
//!     images: vec![ColmapImage { id: 1, qvec: [1.0, 0.0, 0.0, 0.0], tvec: [0.0, 0.0, 4.0],
//!         camera_id: 1, name: "a.jpg".into() }],
//!     points: vec![],
//! };
//! let dir = tempfile::tempdir().unwrap();
//! model.write_text(dir.path()).unwrap();
//! let back = ColmapModel::read(dir.path()).unwrap();
//! assert_eq!(back, model);
//! // The camera sits 4 units behind the origin, looking down +z.
//! let pose = back.images[0].pose().unwrap();
//! assert!((pose.center().z + 4.0).abs() < 1e-12);
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use nef_geometry::{Convention, Intrinsics, Pose};

use crate::DataError;

/// How far a quaternion's norm may be from 1 before the pose is refused (COLMAP writes
/// unit quaternions to 1e-12; hand-edited files round to a few digits).
const QUATERNION_TOLERANCE: f64 = 1e-3;

/// The camera models we undistort (COLMAP's ids in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CameraModel {
    /// `f cx cy` (0).
    SimplePinhole,
    /// `fx fy cx cy` (1).
    Pinhole,
    /// `f cx cy k` (2).
    SimpleRadial,
    /// `f cx cy k1 k2` (3).
    Radial,
    /// `fx fy cx cy k1 k2 p1 p2` (4).
    OpenCv,
}

impl CameraModel {
    const ALL: [CameraModel; 5] = [
        CameraModel::SimplePinhole,
        CameraModel::Pinhole,
        CameraModel::SimpleRadial,
        CameraModel::Radial,
        CameraModel::OpenCv,
    ];

    /// COLMAP's name of the model.
    pub fn name(self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "SIMPLE_PINHOLE",
            CameraModel::Pinhole => "PINHOLE",
            CameraModel::SimpleRadial => "SIMPLE_RADIAL",
            CameraModel::Radial => "RADIAL",
            CameraModel::OpenCv => "OPENCV",
        }
    }

    /// COLMAP's numeric id of the model (binary files).
    pub fn id(self) -> i32 {
        match self {
            CameraModel::SimplePinhole => 0,
            CameraModel::Pinhole => 1,
            CameraModel::SimpleRadial => 2,
            CameraModel::Radial => 3,
            CameraModel::OpenCv => 4,
        }
    }

    /// How many parameters the model has.
    pub fn num_params(self) -> usize {
        match self {
            CameraModel::SimplePinhole => 3,
            CameraModel::Pinhole | CameraModel::SimpleRadial => 4,
            CameraModel::Radial => 5,
            CameraModel::OpenCv => 8,
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    fn from_id(id: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.id() == id)
    }
}

/// COLMAP's other models, named in the error that refuses them.
const OTHER_MODELS: [(i32, &str, usize); 6] = [
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
];

fn supported_names() -> String {
    CameraModel::ALL.map(CameraModel::name).join(", ")
}

/// Lens distortion of the Brown-Conrady kind that COLMAP's radial and OpenCV models use,
/// acting on normalised image coordinates `(x, y) = ((u - cx) / fx, (v - cy) / fy)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial, `r^2`.
    pub k1: f64,
    /// Radial, `r^4`.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
}

impl Distortion {
    /// Whether this is no distortion at all.
    pub fn is_identity(&self) -> bool {
        *self == Distortion::default()
    }

    /// The distorted normalised coordinates of `(x, y)` (OpenCV's and COLMAP's formula).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let xy = x * y;
        (
            x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy,
        )
    }

    /// The undistorted coordinates whose distortion is `(xd, yd)`, by Newton's method
    /// (`None` where it does not converge, far outside the lens's valid field).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.hypot(ey) < 1e-14 {
                return Some((x, y));
            }
            // The Jacobian of `distort`, by central differences (it is smooth).
            let h = 1e-7;
            let (ax, ay) = self.distort(x + h, y);
            let (bx, by) = self.distort(x - h, y);
            let (cx, cy) = self.distort(x, y + h);
            let (dx, dy) = self.distort(x, y - h);
            let (j11, j21) = ((ax - bx) / (2.0 * h), (ay - by) / (2.0 * h));
            let (j12, j22) = ((cx - dx) / (2.0 * h), (cy - dy) / (2.0 * h));
            let det = j11 * j22 - j12 * j21;
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            x -= (j22 * ex - j12 * ey) / det;
            y -= (-j21 * ex + j11 * ey) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).hypot(fy - yd) < 1e-9).then_some((x, y))
    }
}

/// One camera of `cameras.txt` / `cameras.bin`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCamera {
    /// `CAMERA_ID`.
    pub id: u32,
    /// The model.
    pub model: CameraModel,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The model's parameters, in COLMAP's order.
    pub params: Vec<f64>,
}

impl ColmapCamera {
    /// The pinhole part and the distortion of this camera.
    pub fn intrinsics(&self) -> Result<(Intrinsics, Distortion), nef_geometry::GeometryError> {
        let p = &self.params;
        let (fx, fy, cx, cy, d) = match self.model {
            CameraModel::SimplePinhole => (p[0], p[0], p[1], p[2], Distortion::default()),
            CameraModel::Pinhole => (p[0], p[1], p[2], p[3], Distortion::default()),
            CameraModel::SimpleRadial => (
                p[0],
                p[0],
                p[1],
                p[2],
                Distortion {
                    k1: p[3],
                    ..Distortion::default()
                },
            ),
            CameraModel::Radial => (
                p[0],
                p[0],
                p[1],
                p[2],
                Distortion {
                    k1: p[3],
                    k2: p[4],
                    ..Distortion::default()
                },
            ),
            CameraModel::OpenCv => (
                p[0],
                p[1],
                p[2],
                p[3],
                Distortion {
                    k1: p[4],
                    k2: p[5],
                    p1: p[6],
                    p2: p[7],
                },
            ),
        };
        if ![d.k1, d.k2, d.p1, d.p2].iter().all(|v| v.is_finite()) {
            return Err(nef_geometry::GeometryError::NonFinite {
                what: "distortion".into(),
            });
        }
        Ok((Intrinsics::new(fx, fy, cx, cy, self.width, self.height)?, d))
    }
}

/// One registered image of `images.txt` / `images.bin` (its 2D points are not kept).
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    /// `IMAGE_ID`.
    pub id: u32,
    /// World-to-camera rotation `(qw, qx, qy, qz)`.
    pub qvec: [f64; 4],
    /// World-to-camera translation.
    pub tvec: [f64; 3],
    /// The camera it was taken with.
    pub camera_id: u32,
    /// The image file, relative to the images folder.
    pub name: String,
}

impl ColmapImage {
    /// The camera-to-world pose. Refuses non-finite values and quaternions whose norm is
    /// not 1 (within 1e-3; the rotation uses the normalised quaternion).
    pub fn pose(&self) -> Result<Pose, nef_geometry::GeometryError> {
        if !self.qvec.iter().chain(&self.tvec).all(|v| v.is_finite()) {
            return Err(nef_geometry::GeometryError::NonFinite {
                what: "pose".into(),
            });
        }
        let [w, x, y, z] = self.qvec;
        let q = Quaternion::new(w, x, y, z);
        if (q.norm() - 1.0).abs() > QUATERNION_TOLERANCE {
            return Err(nef_geometry::GeometryError::NonRigid {
                detail: format!(
                    "the quaternion {:?} has norm {}, not 1",
                    self.qvec,
                    q.norm()
                ),
            });
        }
        let r_wc: Matrix3<f64> = UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner();
        let t = Vector3::from(self.tvec);
        let r = r_wc.transpose();
        Pose::from_rotation_translation(&r, &(-r * t), Convention::OpenCv)
    }

    /// The COLMAP image of a camera-to-world pose (the inverse of [`ColmapImage::pose`]).
    pub fn from_pose(id: u32, camera_id: u32, name: impl Into<String>, pose: &Pose) -> Self {
        let r_wc = pose.rotation_in(Convention::OpenCv).transpose();
        let t = -r_wc * pose.center().coords;
        let q = UnitQuaternion::from_matrix(&r_wc);
        let q = if q.w < 0.0 {
            -q.into_inner()
        } else {
            q.into_inner()
        };
        Self {
            id,
            qvec: [q.w, q.i, q.j, q.k],
            tvec: [t.x, t.y, t.z],
            camera_id,
            name: name.into(),
        }
    }
}

/// A sparse model: cameras, registered images (in file order) and the 3D points' positions.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ColmapModel {
    /// The cameras, in file order.
    pub cameras: Vec<ColmapCamera>,
    /// The images, in file order.
    pub images: Vec<ColmapImage>,
    /// The 3D points' positions (empty when `points3D` is missing or empty).
    pub points: Vec<[f64; 3]>,
}

/// Which form a model folder holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelForm {
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
    /// `cameras.bin`, `images.bin`, `points3D.bin`.
    Binary,
}

impl ModelForm {
    /// The file of `name` (`"cameras"`, `"images"` or `"points3D"`) in this form.
    pub fn file(self, name: &str) -> String {
        match self {
            ModelForm::Text => format!("{name}.txt"),
            ModelForm::Binary => format!("{name}.bin"),
        }
    }
}

/// The model folder under a capture folder and its form: `sparse/0`, `sparse`, or the
/// folder itself, whichever holds a model first.
pub fn find_model(root: &Path) -> Option<(PathBuf, ModelForm)> {
    [
        root.join("sparse").join("0"),
        root.join("sparse"),
        root.to_path_buf(),
    ]
    .into_iter()
    .find_map(|d| model_form(&d).map(|f| (d, f)))
}

/// The form of the model in `dir` (text when both are there, as COLMAP's reader prefers).
pub fn model_form(dir: &Path) -> Option<ModelForm> {
    [ModelForm::Text, ModelForm::Binary]
        .into_iter()
        .find(|f| dir.join(f.file("cameras")).is_file() && dir.join(f.file("images")).is_file())
}

impl ColmapModel {
    /// Reads the model in `dir` (text or binary; see [`model_form`]). `points3D` is
    /// optional.
    pub fn read(dir: &Path) -> Result<Self, DataError> {
        match model_form(dir) {
            Some(form) => Self::read_form(dir, form),
            None => Err(DataError::MissingFile {
                path: dir.join("cameras.txt"),
                detail: "no COLMAP model here (need cameras.txt and images.txt, or \
                         cameras.bin and images.bin)"
                    .into(),
            }),
        }
    }

    /// The positions in `points3D` of the model in `dir` (text or binary, whichever is
    /// there), without reading the cameras or images; `None` when there is none.
    pub(crate) fn read_points(dir: &Path) -> Option<Result<Vec<[f64; 3]>, DataError>> {
        let text = dir.join(ModelForm::Text.file("points3D"));
        let bin = dir.join(ModelForm::Binary.file("points3D"));
        if text.is_file() {
            Some(parse_points_text(&text))
        } else if bin.is_file() {
            Some(parse_points_bin(&bin))
        } else {
            None
        }
    }

    /// Reads the model's files in `form` (`points3D` only when it is there).
    pub fn read_form(dir: &Path, form: ModelForm) -> Result<Self, DataError> {
        type Parse<T> = fn(&Path) -> Result<Vec<T>, DataError>;
        let (cameras, images, points): (Parse<ColmapCamera>, Parse<ColmapImage>, Parse<[f64; 3]>) =
            match form {
                ModelForm::Text => (parse_cameras_text, parse_images_text, parse_points_text),
                ModelForm::Binary => (parse_cameras_bin, parse_images_bin, parse_points_bin),
            };
        let p = dir.join(form.file("points3D"));
        Ok(Self {
            cameras: cameras(&dir.join(form.file("cameras")))?,
            images: images(&dir.join(form.file("images")))?,
            points: if p.is_file() { points(&p)? } else { Vec::new() },
        })
    }

    /// Writes the model as `cameras.txt`, `images.txt`, `points3D.txt` (atomically, numbers
    /// in their shortest exact form; the points with colour 128 and no tracks).
    pub fn write_text(&self, dir: &Path) -> Result<(), DataError> {
        let mut cams = String::from("# Camera list with one line of data per camera:\n");
        cams.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
        for c in &self.cameras {
            let params: Vec<String> = c.params.iter().map(|v| format!("{v:?}")).collect();
            cams.push_str(&format!(
                "{} {} {} {} {}\n",
                c.id,
                c.model.name(),
                c.width,
                c.height,
                params.join(" ")
            ));
        }
        write_file(&dir.join("cameras.txt"), cams.as_bytes())?;
        let mut imgs = String::from("# Image list with two lines of data per image:\n");
        imgs.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
        imgs.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
        for i in &self.images {
            let [qw, qx, qy, qz] = i.qvec;
            let [tx, ty, tz] = i.tvec;
            imgs.push_str(&format!(
                "{} {qw:?} {qx:?} {qy:?} {qz:?} {tx:?} {ty:?} {tz:?} {} {}\n\n",
                i.id, i.camera_id, i.name
            ));
        }
        write_file(&dir.join("images.txt"), imgs.as_bytes())?;
        let mut pts = String::from("# 3D point list with one line of data per point:\n");
        pts.push_str(
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
        );
        for (k, [x, y, z]) in self.points.iter().enumerate() {
            pts.push_str(&format!("{} {x:?} {y:?} {z:?} 128 128 128 0.0\n", k + 1));
        }
        write_file(&dir.join("points3D.txt"), pts.as_bytes())?;
        Ok(())
    }

    /// Writes the model as `cameras.bin`, `images.bin`, `points3D.bin` (COLMAP's binary
    /// layout, little-endian; images without 2D points, points without tracks).
    pub fn write_binary(&self, dir: &Path) -> Result<(), DataError> {
        let mut b = Vec::new();
        b.extend_from_slice(&(self.cameras.len() as u64).to_le_bytes());
        for c in &self.cameras {
            b.extend_from_slice(&(c.id as i32).to_le_bytes());
            b.extend_from_slice(&c.model.id().to_le_bytes());
            b.extend_from_slice(&u64::from(c.width).to_le_bytes());
            b.extend_from_slice(&u64::from(c.height).to_le_bytes());
            for v in &c.params {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        write_file(&dir.join("cameras.bin"), &b)?;
        let mut b = Vec::new();
        b.extend_from_slice(&(self.images.len() as u64).to_le_bytes());
        for i in &self.images {
            b.extend_from_slice(&(i.id as i32).to_le_bytes());
            for v in i.qvec.iter().chain(&i.tvec) {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&(i.camera_id as i32).to_le_bytes());
            b.extend_from_slice(i.name.as_bytes());
            b.push(0);
            b.extend_from_slice(&0u64.to_le_bytes());
        }
        write_file(&dir.join("images.bin"), &b)?;
        let mut b = Vec::new();
        b.extend_from_slice(&(self.points.len() as u64).to_le_bytes());
        for (k, xyz) in self.points.iter().enumerate() {
            b.extend_from_slice(&(k as u64 + 1).to_le_bytes());
            for v in xyz {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&[128, 128, 128]);
            b.extend_from_slice(&0f64.to_le_bytes());
            b.extend_from_slice(&0u64.to_le_bytes());
        }
        write_file(&dir.join("points3D.bin"), &b)?;
        Ok(())
    }

    /// The cameras by id.
    pub fn camera_map(&self) -> BTreeMap<u32, &ColmapCamera> {
        self.cameras.iter().map(|c| (c.id, c)).collect()
    }
}

/// Writes `bytes` to `path` atomically.
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    nef_io::write_atomic(path, |w| w.write_all(bytes)).map_err(|e| DataError::Io {
        path: path.to_path_buf(),
        source: e.source,
    })
}

fn read_text(path: &Path) -> Result<String, DataError> {
    crate::require_file(path)?;
    std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn parse_err(path: &Path, line: usize, detail: impl Into<String>) -> DataError {
    DataError::Parse {
        path: path.to_path_buf(),
        line: Some(line),
        detail: detail.into(),
    }
}

/// A number of a text line; NaN and infinities are refused.
fn num<T: std::str::FromStr>(
    tok: Option<&str>,
    what: &str,
    path: &Path,
    line: usize,
) -> Result<T, DataError> {
    let tok = tok.ok_or_else(|| parse_err(path, line, format!("missing {what}")))?;
    let bad = || parse_err(path, line, format!("{what} {tok:?} is not a valid number"));
    if tok.eq_ignore_ascii_case("nan") || tok.to_ascii_lowercase().contains("inf") {
        return Err(bad());
    }
    tok.parse().map_err(|_| bad())
}

/// Checks a camera's parameter count and values.
fn check_camera(c: &ColmapCamera, path: &Path, line: Option<usize>) -> Result<(), DataError> {
    let err = |detail: String| DataError::Parse {
        path: path.to_path_buf(),
        line,
        detail,
    };
    if c.params.len() != c.model.num_params() {
        return Err(err(format!(
            "camera {}: {} needs {} parameters, found {}",
            c.id,
            c.model.name(),
            c.model.num_params(),
            c.params.len()
        )));
    }
    if !c.params.iter().all(|v| v.is_finite()) {
        return Err(err(format!("camera {}: a parameter is not finite", c.id)));
    }
    if c.width == 0 || c.height == 0 {
        return Err(err(format!("camera {}: the image size is zero", c.id)));
    }
    Ok(())
}

fn unsupported_model(name: &str) -> String {
    format!(
        "camera model {name} is not supported (supported: {})",
        supported_names()
    )
}

fn parse_cameras_text(path: &Path) -> Result<Vec<ColmapCamera>, DataError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut t = l.split_whitespace();
        let id: u32 = num(t.next(), "CAMERA_ID", path, line)?;
        let name = t
            .next()
            .ok_or_else(|| parse_err(path, line, "missing MODEL"))?;
        let model = CameraModel::from_name(name)
            .ok_or_else(|| parse_err(path, line, unsupported_model(name)))?;
        let width = num(t.next(), "WIDTH", path, line)?;
        let height = num(t.next(), "HEIGHT", path, line)?;
        let params = t
            .map(|s| num::<f64>(Some(s), "parameter", path, line))
            .collect::<Result<Vec<_>, _>>()?;
        let c = ColmapCamera {
            id,
            model,
            width,
            height,
            params,
        };
        check_camera(&c, path, Some(line))?;
        if out.iter().any(|o: &ColmapCamera| o.id == id) {
            return Err(parse_err(
                path,
                line,
                format!("camera {id} is listed twice"),
            ));
        }
        out.push(c);
    }
    Ok(out)
}

fn parse_images_text(path: &Path) -> Result<Vec<ColmapImage>, DataError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((k, raw)) = lines.next() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut t = l.split_whitespace();
        let id: u32 = num(t.next(), "IMAGE_ID", path, line)?;
        let mut q = [0.0; 4];
        for (v, n) in q.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *v = num(t.next(), n, path, line)?;
        }
        let mut tv = [0.0; 3];
        for (v, n) in tv.iter_mut().zip(["TX", "TY", "TZ"]) {
            *v = num(t.next(), n, path, line)?;
        }
        let camera_id = num(t.next(), "CAMERA_ID", path, line)?;
        // The name is the rest of the line (it may hold spaces).
        let name = t.collect::<Vec<_>>().join(" ");
        if name.is_empty() {
            return Err(parse_err(path, line, "missing NAME"));
        }
        out.push(ColmapImage {
            id,
            qvec: q,
            tvec: tv,
            camera_id,
            name,
        });
        // The next line holds the image's 2D points (possibly none); it is not used.
        lines.next();
    }
    Ok(out)
}

fn parse_points_text(path: &Path) -> Result<Vec<[f64; 3]>, DataError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut t = l.split_whitespace();
        let _id: u64 = num(t.next(), "POINT3D_ID", path, line)?;
        let x = num(t.next(), "X", path, line)?;
        let y = num(t.next(), "Y", path, line)?;
        let z = num(t.next(), "Z", path, line)?;
        out.push([x, y, z]);
    }
    Ok(out)
}

/// A little-endian reader over a binary model file that names the file on a short read.
struct Bin<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Bin<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DataError> {
        if self.bytes.len() - self.at < n {
            return Err(DataError::Parse {
                path: self.path.to_path_buf(),
                line: None,
                detail: format!(
                    "the file ends inside {what} (byte {} of {})",
                    self.at,
                    self.bytes.len()
                ),
            });
        }
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, DataError> {
        let s = self.take(8, what)?;
        Ok(u64::from_le_bytes(s.try_into().unwrap_or_default()))
    }
    fn i32(&mut self, what: &str) -> Result<i32, DataError> {
        let s = self.take(4, what)?;
        Ok(i32::from_le_bytes(s.try_into().unwrap_or_default()))
    }
    fn f64(&mut self, what: &str) -> Result<f64, DataError> {
        let s = self.take(8, what)?;
        Ok(f64::from_le_bytes(s.try_into().unwrap_or_default()))
    }
    /// A count that must fit in what is left of the file at `item` bytes per entry.
    fn count(&mut self, what: &str, item: usize) -> Result<usize, DataError> {
        let n = self.u64(what)?;
        let left = (self.bytes.len() - self.at) as u64;
        if n.saturating_mul(item as u64) > left {
            return Err(self.invalid(format!(
                "{what} is {n}, more than the {left} bytes left can hold"
            )));
        }
        Ok(n as usize)
    }
    fn invalid(&self, detail: String) -> DataError {
        DataError::Parse {
            path: self.path.to_path_buf(),
            line: None,
            detail,
        }
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, DataError> {
    crate::require_file(path)?;
    std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn nonneg_id(v: i32, what: &str, b: &Bin<'_>) -> Result<u32, DataError> {
    u32::try_from(v).map_err(|_| b.invalid(format!("{what} {v} is negative")))
}

fn parse_cameras_bin(path: &Path) -> Result<Vec<ColmapCamera>, DataError> {
    let bytes = read_bytes(path)?;
    let mut b = Bin {
        path,
        bytes: &bytes,
        at: 0,
    };
    let n = b.count("the camera count", 24)?;
    let mut out: Vec<ColmapCamera> = Vec::with_capacity(n);
    for k in 0..n {
        let id = b.i32("a camera id")?;
        let id = nonneg_id(id, "camera id", &b)?;
        let model_id = b.i32("a camera model")?;
        let model = match CameraModel::from_id(model_id) {
            Some(m) => m,
            None => {
                let name = OTHER_MODELS
                    .iter()
                    .find(|(i, _, _)| *i == model_id)
                    .map_or_else(|| format!("id {model_id}"), |(_, n, _)| (*n).to_string());
                return Err(b.invalid(format!("camera {k}: {}", unsupported_model(&name))));
            }
        };
        let width = u32::try_from(b.u64("a camera width")?)
            .map_err(|_| b.invalid(format!("camera {id}: width out of range")))?;
        let height = u32::try_from(b.u64("a camera height")?)
            .map_err(|_| b.invalid(format!("camera {id}: height out of range")))?;
        let params = (0..model.num_params())
            .map(|_| b.f64("camera parameters"))
            .collect::<Result<Vec<_>, _>>()?;
        let c = ColmapCamera {
            id,
            model,
            width,
            height,
            params,
        };
        check_camera(&c, path, None)?;
        if out.iter().any(|o| o.id == id) {
            return Err(b.invalid(format!("camera {id} is listed twice")));
        }
        out.push(c);
    }
    Ok(out)
}

fn parse_images_bin(path: &Path) -> Result<Vec<ColmapImage>, DataError> {
    let bytes = read_bytes(path)?;
    let mut b = Bin {
        path,
        bytes: &bytes,
        at: 0,
    };
    let n = b.count("the image count", 64)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = b.i32("an image id")?;
        let id = nonneg_id(id, "image id", &b)?;
        let mut q = [0.0; 4];
        for v in &mut q {
            *v = b.f64("a quaternion")?;
        }
        let mut tv = [0.0; 3];
        for v in &mut tv {
            *v = b.f64("a translation")?;
        }
        let camera_id = b.i32("a camera id")?;
        let camera_id = nonneg_id(camera_id, "camera id", &b)?;
        let rest = &b.bytes[b.at..];
        let end = rest
            .iter()
            .position(|&c| c == 0)
            .ok_or_else(|| b.invalid(format!("image {id}: the name is not terminated")))?;
        let name = String::from_utf8(rest[..end].to_vec())
            .map_err(|_| b.invalid(format!("image {id}: the name is not UTF-8")))?;
        b.at += end + 1;
        let points = b.count("a 2D point count", 24)?;
        b.take(points * 24, "2D points")?;
        out.push(ColmapImage {
            id,
            qvec: q,
            tvec: tv,
            camera_id,
            name,
        });
    }
    Ok(out)
}

fn parse_points_bin(path: &Path) -> Result<Vec<[f64; 3]>, DataError> {
    let bytes = read_bytes(path)?;
    let mut b = Bin {
        path,
        bytes: &bytes,
        at: 0,
    };
    let n = b.count("the point count", 43)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        b.u64("a point id")?;
        let x = b.f64("a point")?;
        let y = b.f64("a point")?;
        let z = b.f64("a point")?;
        b.take(3, "a colour")?;
        b.f64("an error")?;
        let track = b.count("a track length", 8)?;
        b.take(track * 8, "a track")?;
        if [x, y, z].iter().all(|v| v.is_finite()) {
            out.push([x, y, z]);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ColmapModel {
        ColmapModel {
            cameras: vec![
                ColmapCamera {
                    id: 1,
                    model: CameraModel::OpenCv,
                    width: 64,
                    height: 48,
                    params: vec![50.0, 51.0, 32.5, 23.75, -0.1, 0.01, 1e-3, -2e-3],
                },
                ColmapCamera {
                    id: 7,
                    model: CameraModel::SimpleRadial,
                    width: 30,
                    height: 20,
                    params: vec![25.0, 15.0, 10.0, 0.02],
                },
            ],
            images: vec![
                ColmapImage {
                    id: 3,
                    qvec: [0.5, 0.5, -0.5, 0.5],
                    tvec: [0.1, -0.2, 4.0],
                    camera_id: 1,
                    name: "b.jpg".into(),
                },
                ColmapImage {
                    id: 1,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: [0.0, 0.0, 3.0],
                    camera_id: 7,
                    name: "sub dir/a.jpg".into(),
                },
            ],
            points: vec![[0.1, 0.2, 0.3], [1.0, -1.0, 0.5]],
        }
    }

    #[test]
    fn text_and_binary_models_round_trip_exactly() {
        let m = model();
        let d = tempfile::tempdir().unwrap();
        m.write_text(d.path()).unwrap();
        assert_eq!(ColmapModel::read(d.path()).unwrap(), m);
        let b = tempfile::tempdir().unwrap();
        m.write_binary(b.path()).unwrap();
        assert_eq!(model_form(b.path()), Some(ModelForm::Binary));
        assert_eq!(ColmapModel::read(b.path()).unwrap(), m);
        // Poses: from_pose inverts pose.
        for im in &m.images {
            let p = im.pose().unwrap();
            let back = ColmapImage::from_pose(im.id, im.camera_id, im.name.clone(), &p);
            let q = back.pose().unwrap();
            assert!(
                (q.to_matrix(Convention::OpenCv) - p.to_matrix(Convention::OpenCv)).norm() < 1e-12
            );
        }
        // A camera at the origin's -z looking down +z for the identity rotation.
        let p = m.images[1].pose().unwrap();
        assert!((p.center().coords - Vector3::new(0.0, 0.0, -3.0)).norm() < 1e-12);
        assert!((p.forward() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn every_supported_model_gives_its_intrinsics() {
        let cases = [
            (
                CameraModel::SimplePinhole,
                vec![10.0, 4.0, 3.0],
                (10.0, 10.0, 0.0),
            ),
            (
                CameraModel::Pinhole,
                vec![10.0, 11.0, 4.0, 3.0],
                (10.0, 11.0, 0.0),
            ),
            (
                CameraModel::SimpleRadial,
                vec![10.0, 4.0, 3.0, 0.1],
                (10.0, 10.0, 0.1),
            ),
            (
                CameraModel::Radial,
                vec![10.0, 4.0, 3.0, 0.1, 0.2],
                (10.0, 10.0, 0.1),
            ),
            (
                CameraModel::OpenCv,
                vec![10.0, 11.0, 4.0, 3.0, 0.1, 0.2, 0.3, 0.4],
                (10.0, 11.0, 0.1),
            ),
        ];
        for (model, params, (fx, fy, k1)) in cases {
            let c = ColmapCamera {
                id: 1,
                model,
                width: 8,
                height: 6,
                params,
            };
            let (k, d) = c.intrinsics().unwrap();
            assert_eq!(
                (k.fx, k.fy, k.cx, k.cy, d.k1),
                (fx, fy, 4.0, 3.0, k1),
                "{model:?}"
            );
        }
    }

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).unwrap();
    }

    #[test]
    fn bad_text_models_are_refused_naming_file_and_line() {
        let d = tempfile::tempdir().unwrap();
        let good_images = "1 1 0 0 0 0 0 4 1 a.jpg\n\n";
        // Missing files.
        let e = ColmapModel::read(d.path()).unwrap_err();
        assert!(e.to_string().contains("no COLMAP model"), "{e}");
        let cases = [
            ("1 PINHOLE 8 6 10 10 4\n", "needs 4 parameters, found 3"),
            ("1 PINHOLE 8 6 10 nan 4 3\n", "is not a valid number"),
            (
                "1 OPENCV_FISHEYE 8 6 1 1 1 1 0 0 0 0\n",
                "OPENCV_FISHEYE is not supported",
            ),
            ("1 PINHOLE 0 6 10 10 4 3\n", "image size is zero"),
            (
                "1 PINHOLE 8 6 10 10 4 3\n1 PINHOLE 8 6 10 10 4 3\n",
                "listed twice",
            ),
        ];
        for (cams, want) in cases {
            write(d.path(), "cameras.txt", &format!("# comment\n{cams}"));
            write(d.path(), "images.txt", good_images);
            let e = ColmapModel::read(d.path()).unwrap_err().to_string();
            assert!(
                e.contains(want) && (e.contains("cameras.txt:2") || e.contains("cameras.txt:3")),
                "{e}"
            );
        }
        write(d.path(), "cameras.txt", "1 PINHOLE 8 6 10 10 4 3\n");
        for (imgs, want) in [
            ("1 1 0 0 0 0 0 4 1\n\n", "missing NAME"),
            ("1 1 0 0 inf 0 0 4 1 a.jpg\n\n", "not a valid number"),
            ("1 1 0 0\n", "missing QZ"),
        ] {
            write(d.path(), "images.txt", imgs);
            let e = ColmapModel::read(d.path()).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("images.txt"), "{e}");
        }
        // A quaternion that is not a rotation: the pose is refused.
        write(d.path(), "images.txt", "1 2 0 0 0 0 0 4 1 a.jpg\n\n");
        let m = ColmapModel::read(d.path()).unwrap();
        assert!(m.images[0].pose().unwrap_err().to_string().contains("norm"));
    }

    #[test]
    fn bad_binary_models_are_refused_naming_the_file() {
        let m = model();
        let d = tempfile::tempdir().unwrap();
        m.write_binary(d.path()).unwrap();
        // Cut short.
        let p = d.path().join("images.bin");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
        let e = ColmapModel::read(d.path()).unwrap_err().to_string();
        assert!(e.contains("images.bin") && e.contains("ends inside"), "{e}");
        // A count far beyond the file.
        let mut big = bytes.clone();
        big[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&p, &big).unwrap();
        let e = ColmapModel::read(d.path()).unwrap_err().to_string();
        assert!(e.contains("more than the"), "{e}");
        std::fs::write(&p, &bytes).unwrap();
        // A fisheye camera.
        let c = d.path().join("cameras.bin");
        let mut cb = std::fs::read(&c).unwrap();
        cb[12..16].copy_from_slice(&5i32.to_le_bytes());
        std::fs::write(&c, &cb).unwrap();
        let e = ColmapModel::read(d.path()).unwrap_err().to_string();
        assert!(
            e.contains("OPENCV_FISHEYE is not supported") && e.contains("cameras.bin"),
            "{e}"
        );
        // A NaN parameter.
        let mut cb = std::fs::read(&c).unwrap();
        cb[12..16].copy_from_slice(&4i32.to_le_bytes());
        cb[32..40].copy_from_slice(&f64::NAN.to_le_bytes());
        std::fs::write(&c, &cb).unwrap();
        let e = ColmapModel::read(d.path()).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
    }
}
