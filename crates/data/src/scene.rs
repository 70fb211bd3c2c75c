//! Scene types and the layout-independent part of loading.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use nef_geometry::{Aabb, Camera, Intrinsics};
use rayon::prelude::*;

use crate::DataError;
use crate::detect::{EdgeDetector, detect_edges};
use crate::frames::{CENTRE_TOLERANCE_PX, CameraSpec, FrameSpec};
use crate::images::{EdgeMap, RgbImage, alpha_of, load_alpha, load_edge_map, load_rgb};
use crate::layouts::{self, Layout};
use crate::options::{EdgeMaps, EdgeOrigin, LoadOptions};

/// An edge map counts as empty when every pixel is below this value.
pub const EMPTY_EDGE_THRESHOLD: f32 = 0.01;

/// One input view: a camera and its edge map (and optionally its colour image).
#[derive(Debug, Clone)]
pub struct View {
    /// The image's file stem, e.g. `"0_colors"`.
    pub name: String,
    /// The camera, with intrinsics matching `edge` (after any resizing).
    pub camera: Camera,
    /// The edge map, at the loaded resolution.
    pub edge: EdgeMap,
    /// The colour image at the same resolution, when `LoadOptions::load_rgb` is set.
    pub rgb: Option<RgbImage>,
    /// The object's coverage in `[0, 1]` (the colour image's alpha) at the same resolution,
    /// when `LoadOptions::load_alpha` is set, the colour image exists and it has
    /// transparent pixels.
    pub alpha: Option<EdgeMap>,
    /// Where the edge map was read from: the edge-map file, or the colour image it was
    /// detected on.
    pub edge_path: PathBuf,
}

/// A loaded scene: views in file order, plus the region and depth range to reconstruct in.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The scene folder.
    pub root: PathBuf,
    /// Which layout it was read as.
    pub layout: Layout,
    /// The views, in the order of the camera file's frames.
    pub views: Vec<View>,
    /// Where the views' edge maps came from.
    pub edge_origin: EdgeOrigin,
    /// Box the object lies in (world frame).
    pub bounds: Aabb,
    /// Near bound of the sampling range along rays.
    pub near: f64,
    /// Far bound of the sampling range along rays.
    pub far: f64,
    /// World-to-ground-truth transform (EMAP's `worldtogt`); `None` when the world frame is
    /// the ground-truth frame's normalisation (NeRF layout).
    pub world_to_gt: Option<Matrix4<f64>>,
}

impl Scene {
    /// `root/gt`, where ABC-NEF keeps the ground-truth mesh and feature curves.
    pub fn gt_dir(&self) -> PathBuf {
        self.root.join("gt")
    }

    /// The cameras of all views, in order.
    pub fn cameras(&self) -> Vec<Camera> {
        self.views.iter().map(|v| v.camera).collect()
    }
}

/// Loads a scene folder, detecting its layout: `transforms_train.json` means
/// [`Layout::NerfBlender`], otherwise `meta_data.json` means [`Layout::Emap`].
///
/// Images are decoded in parallel; views keep the order of the JSON frames.
pub fn load_scene(dir: impl AsRef<Path>, opts: &LoadOptions) -> Result<Scene, DataError> {
    let dir = dir.as_ref();
    if !dir.is_dir() {
        return Err(DataError::MissingFolder {
            path: dir.to_path_buf(),
        });
    }
    if opts.resolution == Some(0) {
        return Err(DataError::InvalidArgument {
            detail: "resolution must be at least 1 pixel".into(),
        });
    }
    let layout = layouts::detect(dir)?;
    let parsed = layouts::parse(layout, dir, opts)?;
    if parsed.frames.is_empty() {
        return Err(DataError::NoFrames {
            path: parsed.json_path,
        });
    }
    let detector = edge_detector(&parsed.frames, opts)?;
    let loaded: Vec<(View, bool)> = parsed
        .frames
        .par_iter()
        .map(|f| load_view(f, &parsed.json_path, opts, detector.as_ref()))
        .collect::<Result<_, _>>()?;
    let count = loaded.len();
    if loaded.iter().all(|(_, empty)| *empty) {
        let dir = loaded
            .first()
            .and_then(|(v, _)| v.edge_path.parent())
            .map_or_else(|| dir.to_path_buf(), Path::to_path_buf);
        return Err(DataError::EmptyEdgeMaps {
            dir,
            count,
            threshold: EMPTY_EDGE_THRESHOLD,
        });
    }
    for (v, empty) in &loaded {
        if *empty {
            tracing::warn!(path = %v.edge_path.display(), "edge map is empty");
        }
    }
    let views: Vec<View> = loaded.into_iter().map(|(v, _)| v).collect();
    tracing::info!(
        root = %dir.display(),
        ?layout,
        views = views.len(),
        width = views.first().map_or(0, |v| v.edge.width),
        height = views.first().map_or(0, |v| v.edge.height),
        "loaded scene"
    );
    Ok(Scene {
        root: dir.to_path_buf(),
        layout,
        views,
        edge_origin: if detector.is_some() {
            EdgeOrigin::Detected
        } else {
            EdgeOrigin::Files
        },
        bounds: parsed.bounds,
        near: parsed.near,
        far: parsed.far,
        world_to_gt: parsed.world_to_gt,
    })
}

/// The detector to run on every view's colour image, or `None` to read the edge-map files.
fn edge_detector(
    frames: &[FrameSpec],
    opts: &LoadOptions,
) -> Result<Option<EdgeDetector>, DataError> {
    match opts.edges {
        EdgeMaps::Files => Ok(None),
        EdgeMaps::Detect(d) => Ok(Some(d)),
        EdgeMaps::Auto(d) => {
            if !frames.iter().all(|f| f.rgb_path.is_file()) {
                return Ok(None);
            }
            let masked = match frames.first() {
                Some(first) => load_alpha(&first.rgb_path)?.is_some(),
                None => false,
            };
            Ok(masked.then_some(d))
        }
    }
}

fn load_view(
    f: &FrameSpec,
    json_path: &Path,
    opts: &LoadOptions,
    detector: Option<&EdgeDetector>,
) -> Result<(View, bool), DataError> {
    let (edge, colour, edge_path) = match detector {
        Some(det) => {
            let c = load_rgb(&f.rgb_path)?;
            (detect_edges(&c, det), Some(c), f.rgb_path.clone())
        }
        None => (load_edge_map(&f.edge_path)?, None, f.edge_path.clone()),
    };
    let (w, h) = (edge.width, edge.height);
    let bad_k = |source| DataError::BadIntrinsics {
        path: json_path.to_path_buf(),
        frame: f.index,
        source,
    };
    let intrinsics = match f.camera {
        CameraSpec::FovX(angle) => Intrinsics::from_fov_x(angle, w, h).map_err(bad_k)?,
        CameraSpec::CentredK(k) => {
            let i = Intrinsics::from_opencv_matrix(&k, w, h).map_err(bad_k)?;
            let (ex, ey) = (0.5 * f64::from(w), 0.5 * f64::from(h));
            if (i.cx - ex).abs() > CENTRE_TOLERANCE_PX || (i.cy - ey).abs() > CENTRE_TOLERANCE_PX {
                return Err(DataError::SizeMismatch {
                    path: f.edge_path.clone(),
                    detail: format!(
                        "image is {w}x{h} but frame {} of {} has its principal point at \
                         ({}, {}) (pixel-centre convention), expected about ({ex}, {ey})",
                        f.index,
                        json_path.display(),
                        i.cx,
                        i.cy
                    ),
                });
            }
            i
        }
        CameraSpec::SizedK { k, width, height } => {
            if (w, h) != (width, height) {
                return Err(DataError::SizeMismatch {
                    path: f.edge_path.clone(),
                    detail: format!(
                        "image is {w}x{h} but {} says {width}x{height}",
                        json_path.display()
                    ),
                });
            }
            Intrinsics::from_opencv_matrix(&k, w, h).map_err(bad_k)?
        }
    };
    // The colour image (and so its alpha) must match its edge map.
    let check_size = |p: &Path, cw: u32, ch: u32| {
        if (cw, ch) == (w, h) {
            Ok(())
        } else {
            Err(DataError::SizeMismatch {
                path: p.to_path_buf(),
                detail: format!(
                    "colour image is {cw}x{ch} but its edge map {} is {w}x{h}",
                    f.edge_path.display()
                ),
            })
        }
    };
    // A detected view already holds its colour image: reuse it for the mask and the colour.
    let p = &f.rgb_path;
    let colour = match colour {
        None if opts.load_rgb => {
            let c = load_rgb(p)?;
            check_size(p, c.width, c.height)?;
            Some(c)
        }
        c => c,
    };
    let alpha = match &colour {
        _ if !opts.load_alpha => None,
        Some(c) => alpha_of(c),
        None if p.is_file() => {
            let a = load_alpha(p)?;
            if let Some(a) = &a {
                check_size(p, a.width, a.height)?;
            }
            a
        }
        None => None,
    };
    let rgb = colour.filter(|_| opts.load_rgb);
    let empty = edge.is_empty_of_edges(EMPTY_EDGE_THRESHOLD);
    let mut camera = Camera::new(intrinsics, f.pose);
    let (edge, rgb, alpha) = match opts.resolution {
        Some(res) if res != w => {
            let th = ((f64::from(h) * f64::from(res) / f64::from(w)).round() as u32).max(1);
            camera = camera.scaled(res, th)?;
            (
                edge.resized(res, th),
                rgb.map(|c| c.resized(res, th)),
                alpha.map(|a| a.resized(res, th)),
            )
        }
        _ => (edge, rgb, alpha),
    };
    let name = f
        .edge_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    tracing::debug!(%name, path = %f.edge_path.display(), "loaded view");
    Ok((
        View {
            name,
            camera,
            edge,
            rgb,
            alpha,
            edge_path,
        },
        empty,
    ))
}
