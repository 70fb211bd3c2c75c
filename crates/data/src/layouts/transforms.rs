//! instant-ngp / nerfstudio captures: one `transforms.json` with the intrinsics shared at
//! the top level (`fl_x`, `fl_y`, `cx`, `cy`, `w`, `h`, `k1`, `k2`, `p1`, `p2`, or
//! `camera_angle_x`) or per frame, and each frame's `file_path` and OpenGL camera-to-world
//! `transform_matrix`, in the capture's own world frame. Frames whose image is missing are
//! skipped with a warning. Optional edge maps in `edges/` (PNG, named as the images).
//! (ABC-NEF's `transforms_train.json` is the NeRF layout, read by `nerf.rs`.)

use std::path::{Component, Path, PathBuf};

use nalgebra::Matrix4;
use nef_geometry::{Convention, Intrinsics, Pose};
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::colmap::Distortion;
use crate::frames::{CameraSpec, FrameSpec, Parsed, frame_name, split_frames};
use crate::json::{JsonMatrix, read_json, to_matrix};
use crate::options::{LoadOptions, Split};

/// The camera file.
pub(crate) const TRANSFORMS_JSON: &str = "transforms.json";

/// Camera models this reader takes (nerfstudio's `camera_model`); the fisheye and
/// equirectangular ones are refused by name.
const MODELS: [&str; 3] = ["OPENCV", "PINHOLE", "SIMPLE_PINHOLE"];

/// Intrinsics as `transforms.json` states them, at the top level or per frame (a frame's
/// own values win).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformsIntrinsics {
    /// Focal length along x, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fl_x: Option<f64>,
    /// Focal length along y, pixels (default `fl_x`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fl_y: Option<f64>,
    /// Principal point, pixels from the left edge (default `w / 2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point, pixels from the top edge (default `h / 2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Image width, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w: Option<f64>,
    /// Image height, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<f64>,
    /// Horizontal field of view, radians (when `fl_x` is absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_angle_x: Option<f64>,
    /// Radial distortion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial distortion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// Tangential distortion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Tangential distortion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
}

impl TransformsIntrinsics {
    /// `self` with the values it lacks taken from `base`.
    fn or(&self, base: &Self) -> Self {
        Self {
            fl_x: self.fl_x.or(base.fl_x),
            fl_y: self.fl_y.or(base.fl_y),
            cx: self.cx.or(base.cx),
            cy: self.cy.or(base.cy),
            w: self.w.or(base.w),
            h: self.h.or(base.h),
            camera_angle_x: self.camera_angle_x.or(base.camera_angle_x),
            k1: self.k1.or(base.k1),
            k2: self.k2.or(base.k2),
            p1: self.p1.or(base.p1),
            p2: self.p2.or(base.p2),
        }
    }
}

/// `transforms.json` as this reader takes it and as nef-synth writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureTransforms {
    /// nerfstudio's camera model (`OPENCV`, `PINHOLE`; absent means OPENCV's parameters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_model: Option<String>,
    /// The shared intrinsics.
    #[serde(flatten)]
    pub intrinsics: TransformsIntrinsics,
    /// The views.
    pub frames: Vec<CaptureTransformsFrame>,
}

/// One view of a [`CaptureTransforms`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureTransformsFrame {
    /// The photograph, relative to the folder.
    pub file_path: String,
    /// Camera-to-world, 4x4 (or 3x4), OpenGL convention (x right, y up, looking down -z).
    pub transform_matrix: JsonMatrix,
    /// This frame's own intrinsics, if any.
    #[serde(flatten)]
    pub intrinsics: TransformsIntrinsics,
}

impl CaptureTransformsFrame {
    /// The frame of the photograph at `file_path` taken from `pose`, with no intrinsics of
    /// its own.
    pub fn from_pose(file_path: impl Into<String>, pose: &Pose) -> Self {
        let m = pose.to_matrix(Convention::OpenGl);
        Self {
            file_path: file_path.into(),
            transform_matrix: (0..4)
                .map(|r| (0..4).map(|c| Some(m[(r, c)])).collect())
                .collect(),
            intrinsics: TransformsIntrinsics::default(),
        }
    }
}

/// A folder with `transforms.json` (and not the NeRF layout's split files).
pub(crate) fn detect(root: &Path) -> bool {
    root.join(TRANSFORMS_JSON).is_file()
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let json_path = root.join(TRANSFORMS_JSON);
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: json_path });
    }
    let t: CaptureTransforms = read_json(&json_path)?;
    if let Some(m) = &t.camera_model
        && !MODELS.contains(&m.as_str())
    {
        return Err(DataError::Invalid {
            path: json_path,
            detail: format!(
                "camera_model {m:?} is not supported (supported: {})",
                MODELS.join(", ")
            ),
        });
    }
    if t.frames.is_empty() {
        return Err(DataError::Invalid {
            path: json_path,
            detail: "no frames".into(),
        });
    }
    let results = t
        .frames
        .iter()
        .enumerate()
        .map(|(index, fr)| {
            let rgb_path = image_path(root, &fr.file_path);
            let name = frame_name(&rgb_path);
            (index, name, frame_spec(root, &json_path, &t, index, fr))
        })
        .collect();
    let (frames, skipped) = split_frames(results, opts.strict)?;
    Parsed::capture(json_path, frames, skipped, Vec::new())
}

fn frame_spec(
    root: &Path,
    json_path: &Path,
    t: &CaptureTransforms,
    index: usize,
    fr: &CaptureTransformsFrame,
) -> Result<FrameSpec, DataError> {
    let bad = |detail: String| DataError::Invalid {
        path: json_path.to_path_buf(),
        detail: format!("frame {index} ({}): {detail}", fr.file_path),
    };
    let m = transform(&fr.transform_matrix, index, json_path)?;
    let pose = Pose::from_matrix(&m, Convention::OpenGl).map_err(|source| DataError::BadPose {
        path: json_path.to_path_buf(),
        frame: index,
        source,
    })?;
    let rgb_path = image_path(root, &fr.file_path);
    if !rgb_path.is_file() {
        return Err(DataError::MissingFile {
            path: rgb_path,
            detail: format!("the image of frame {index} in {}", json_path.display()),
        });
    }
    let k = fr.intrinsics.or(&t.intrinsics);
    let size = |v: Option<f64>, what: &str| -> Result<u32, DataError> {
        match v {
            Some(x) if x.is_finite() && x >= 1.0 && x.fract() == 0.0 && x <= 65536.0 => {
                Ok(x as u32)
            }
            Some(x) => Err(bad(format!("{what} = {x} is not an image size"))),
            None => Err(bad(format!(
                "no {what} (set it at the top level or per frame)"
            ))),
        }
    };
    let (w, h) = (size(k.w, "w")?, size(k.h, "h")?);
    let fx = match (k.fl_x, k.camera_angle_x) {
        (Some(f), _) => f,
        (None, Some(a)) if a.is_finite() && a > 0.0 && a < std::f64::consts::PI => {
            0.5 * f64::from(w) / (0.5 * a).tan()
        }
        (None, Some(a)) => return Err(bad(format!("camera_angle_x = {a} is not a field of view"))),
        (None, None) => return Err(bad("no fl_x and no camera_angle_x".into())),
    };
    let intrinsics = Intrinsics::new(
        fx,
        k.fl_y.unwrap_or(fx),
        k.cx.unwrap_or(f64::from(w) / 2.0),
        k.cy.unwrap_or(f64::from(h) / 2.0),
        w,
        h,
    )
    .map_err(|source| DataError::BadIntrinsics {
        path: json_path.to_path_buf(),
        frame: index,
        source,
    })?;
    let pinhole = matches!(
        t.camera_model.as_deref(),
        Some("PINHOLE" | "SIMPLE_PINHOLE")
    );
    let distortion = if pinhole {
        Distortion::default()
    } else {
        Distortion {
            k1: k.k1.unwrap_or(0.0),
            k2: k.k2.unwrap_or(0.0),
            p1: k.p1.unwrap_or(0.0),
            p2: k.p2.unwrap_or(0.0),
        }
    };
    if ![distortion.k1, distortion.k2, distortion.p1, distortion.p2]
        .iter()
        .all(|v| v.is_finite())
    {
        return Err(bad("a distortion coefficient is not finite".into()));
    }
    let name = rgb_path.file_name().unwrap_or_default().to_string_lossy();
    Ok(FrameSpec {
        index,
        edge_path: super::colmap::edge_path(root, &name),
        rgb_path,
        mask_path: None,
        pose,
        camera: CameraSpec::Calibrated {
            intrinsics,
            distortion,
        },
    })
}

/// The 4x4 camera-to-world matrix (a 3x4 gets the row `0 0 0 1`).
fn transform(v: &JsonMatrix, index: usize, path: &Path) -> Result<Matrix4<f64>, DataError> {
    let key = format!("frame {index}: transform_matrix");
    if v.len() == 3 {
        let m = to_matrix::<3, 4>(v, &key, path)?;
        let mut out = Matrix4::identity();
        out.fixed_view_mut::<3, 4>(0, 0).copy_from(&m);
        Ok(out)
    } else {
        to_matrix::<4, 4>(v, &key, path)
    }
}

/// `root/file_path` without `./` segments; a path without extension (as NeRF's own files
/// write them) gets the first of `.png`, `.jpg`, `.jpeg` that exists.
fn image_path(root: &Path, file_path: &str) -> PathBuf {
    let p = root.join(
        Path::new(file_path)
            .components()
            .filter(|c| !matches!(c, Component::CurDir))
            .collect::<PathBuf>(),
    );
    if p.extension().is_some() || p.is_file() {
        return p;
    }
    ["png", "jpg", "jpeg"]
        .iter()
        .map(|e| {
            let mut s = p.clone().into_os_string();
            s.push(".");
            s.push(e);
            PathBuf::from(s)
        })
        .find(|c| c.is_file())
        .unwrap_or(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A capture folder with two 8x6 images and `text` as its `transforms.json`.
    fn folder(text: &str) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("images")).unwrap();
        for i in 0..2 {
            image::RgbImage::from_pixel(8, 6, image::Rgb([90, 120, 200]))
                .save(d.path().join(format!("images/{i}.png")))
                .unwrap();
        }
        std::fs::write(d.path().join(TRANSFORMS_JSON), text).unwrap();
        d
    }

    const EYE: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

    fn parse_text(text: &str) -> Result<Parsed, DataError> {
        let d = folder(text);
        parse(d.path(), &LoadOptions::default())
    }

    /// The error of a strict read of the folder with `text` as its `transforms.json`.
    fn strict_error(text: &str) -> String {
        let d = folder(text);
        let strict = LoadOptions {
            strict: true,
            ..LoadOptions::default()
        };
        parse(d.path(), &strict)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn shared_and_per_frame_intrinsics_and_missing_images() {
        let text = format!(
            r#"{{"fl_x": 10, "cx": 4, "cy": 3, "w": 8, "h": 6, "k1": 0.01,
                "frames": [
                  {{"file_path": "./images/0.png", "transform_matrix": {EYE}}},
                  {{"file_path": "images/1", "transform_matrix": {EYE}, "fl_x": 12, "fl_y": 11}},
                  {{"file_path": "images/2.png", "transform_matrix": {EYE}}}
                ]}}"#
        );
        let p = parse_text(&text).unwrap();
        assert_eq!(p.frames.len(), 2);
        // The missing image is skipped, named.
        assert_eq!(p.skipped.len(), 1);
        assert!(
            p.skipped[0].reason.contains("2.png"),
            "{}",
            p.skipped[0].reason
        );
        let ks: Vec<_> = p
            .frames
            .iter()
            .map(|f| match f.camera {
                CameraSpec::Calibrated {
                    intrinsics,
                    distortion,
                } => (intrinsics.fx, intrinsics.fy, distortion.k1),
                _ => panic!("not calibrated"),
            })
            .collect();
        assert_eq!(ks, [(10.0, 10.0, 0.01), (12.0, 11.0, 0.01)]);
        // OpenGL camera-to-world: the camera at z = 4 looks down -z.
        let f = p.frames[0].pose.forward();
        assert!((f.z + 1.0).abs() < 1e-12, "{f}");
        assert!(p.frames[1].rgb_path.ends_with("images/1.png"));
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let d = tempfile::tempdir().unwrap();
        let e = parse(d.path(), &LoadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("transforms.json"), "{e}");
        let one = |extra: &str, matrix: &str| {
            let text = format!(
                r#"{{"fl_x": 10, "w": 8, "h": 6, {extra}
                    "frames": [{{"file_path": "images/0.png", "transform_matrix": {matrix}}}]}}"#
            );
            strict_error(&text)
        };
        let e = one("", "[[1,0,0],[0,1,0],[0,0,1]]");
        assert!(e.contains("transform_matrix"), "{e}");
        let e = one("", "[[1,0,0,0],[0,1,0,0],[0,0,null,4],[0,0,0,1]]");
        assert!(
            e.contains("transform_matrix") || e.contains("finite"),
            "{e}"
        );
        let e = one(r#""camera_model": "OPENCV_FISHEYE","#, EYE);
        assert!(
            e.contains("OPENCV_FISHEYE") && e.contains("not supported"),
            "{e}"
        );
        // JSON has no NaN: an overflowing number is refused while parsing.
        let e = one(r#""k2": 1e999,"#, EYE);
        assert!(e.contains("transforms.json"), "{e}");
        let e = one(r#""fl_y": -3,"#, EYE);
        assert!(
            e.contains("transforms.json") && e.contains("frame 0"),
            "{e}"
        );
        let text = format!(
            r#"{{"fl_x": 10, "frames": [{{"file_path": "images/0.png", "transform_matrix": {EYE}}}]}}"#
        );
        let e = strict_error(&text);
        assert!(e.contains("no w"), "{e}");
        let e = parse_text(r#"{"fl_x": 1, "w": 8, "h": 6, "frames": []}"#)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no frames"), "{e}");
    }
}
