//! Writing a synthetic scene in the ABC-NEF layout, atomically, and the scene cache.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use image::{ImageBuffer, Luma, Rgba};
use nef_geometry::{Camera, Convention, Intrinsics};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{
    EdgeMode, ObjectSpec, Renderer, SynthError, SynthObject, build, detector_edge_map, ideal_edges,
    orbit_cameras,
};

/// ABC-NEF's `camera_angle_x` (its transforms files hold this value).
pub const ABC_NEF_CAMERA_ANGLE_X: f64 = 0.6911110281944275;
/// Depth PNGs store depth in units of 1e-4 (0.1 mm of a 1 m object): 16 bits reach 6.55.
pub const DEPTH_UNIT: f64 = 1e-4;
/// Validation cameras sit on their own spiral, turned by this azimuth (radians).
const VAL_AZIMUTH: f64 = 1.2;
/// Name of the scene's metadata file.
pub const SYNTH_JSON: &str = "synth.json";

/// How to render a scene. Defaults follow ABC-NEF: 50 training and 4 validation views at
/// 800 x 800, 4 units from the origin, `camera_angle_x` 0.6911, detector edge maps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderOptions {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Training views (Fibonacci spiral).
    pub train_views: usize,
    /// Validation views (a second spiral, turned about z).
    pub val_views: usize,
    /// Horizontal field of view in radians.
    pub camera_angle_x: f64,
    /// Distance of the cameras from the world origin.
    pub camera_distance: f64,
    /// Edge maps from the detector or ideal.
    pub edge_mode: EdgeMode,
    /// Line width of ideal edge maps in pixels.
    pub ideal_line_width: f64,
    /// Also write `train_depth/` and `val_depth/` (16-bit PNG, units of [`DEPTH_UNIT`]).
    pub write_depth: bool,
    /// Faces meeting at less than this angle (degrees) are shaded smoothly, like a curved
    /// surface; 0 shades every facet flat.
    pub smooth_angle_deg: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            width: 800,
            height: 800,
            train_views: 50,
            val_views: 4,
            camera_angle_x: ABC_NEF_CAMERA_ANGLE_X,
            camera_distance: 4.0,
            edge_mode: EdgeMode::Detector,
            ideal_line_width: 2.5,
            write_depth: true,
            smooth_angle_deg: crate::render::DEFAULT_SMOOTH_ANGLE_DEG,
        }
    }
}

impl RenderOptions {
    /// Small scenes for tests: `views` training views of `size x size`, ideal edges.
    pub fn small(size: u32, views: usize) -> Self {
        Self {
            width: size,
            height: size,
            train_views: views,
            val_views: 2,
            edge_mode: EdgeMode::Ideal,
            ..Self::default()
        }
    }

    /// Checks sizes, counts and the camera distance (it must keep the unit cube in front
    /// of every camera and inside near = d - 2, far = d + 2).
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |detail: String| Err(SynthError::BadOptions { detail });
        if self.width < 4 || self.height < 4 || self.width > 8192 || self.height > 8192 {
            return bad(format!(
                "image size must be 4 to 8192 pixels, got {}x{}",
                self.width, self.height
            ));
        }
        if self.train_views == 0 {
            return bad("train_views must be at least 1".into());
        }
        if !(self.camera_distance.is_finite() && self.camera_distance > 2.0) {
            return bad(format!(
                "camera_distance must exceed 2 (the object must lie beyond near = d - 2), got {}",
                self.camera_distance
            ));
        }
        if !(self.ideal_line_width.is_finite()
            && self.ideal_line_width > 0.0
            && self.ideal_line_width < 32.0)
        {
            return bad(format!(
                "ideal_line_width must be in (0, 32) pixels, got {}",
                self.ideal_line_width
            ));
        }
        Intrinsics::from_fov_x(self.camera_angle_x, self.width, self.height).map_err(|e| {
            SynthError::BadOptions {
                detail: e.to_string(),
            }
        })?;
        Ok(())
    }

    /// The training cameras.
    pub fn train_cameras(&self) -> Result<Vec<Camera>, SynthError> {
        let k = Intrinsics::from_fov_x(self.camera_angle_x, self.width, self.height)?;
        orbit_cameras(self.train_views, self.camera_distance, 0.0, k)
    }

    /// The validation cameras.
    pub fn val_cameras(&self) -> Result<Vec<Camera>, SynthError> {
        let k = Intrinsics::from_fov_x(self.camera_angle_x, self.width, self.height)?;
        orbit_cameras(self.val_views, self.camera_distance, VAL_AZIMUTH, k)
    }
}

/// A scene on disk and what it was made from.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// The scene folder (ABC-NEF layout).
    pub dir: PathBuf,
    /// The object in the world frame, with its exact curves.
    pub object: SynthObject,
    /// Training cameras, in frame order.
    pub train_cameras: Vec<Camera>,
    /// Validation cameras.
    pub val_cameras: Vec<Camera>,
    /// [`scene_hash`] of the spec and options.
    pub hash: String,
}

/// A stable 16-hex-digit hash (FNV-1a, 64 bit) of a spec and options, for cache folders.
pub fn scene_hash(spec: &ObjectSpec, opts: &RenderOptions) -> String {
    let text = serde_json::to_string(&(spec, opts)).unwrap_or_default();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The cache folder of a spec and options: `cache_root/<name>-<hash>`.
pub fn cache_dir(cache_root: &Path, spec: &ObjectSpec, opts: &RenderOptions) -> PathBuf {
    cache_root.join(format!("{}-{}", spec.name, scene_hash(spec, opts)))
}

/// Like [`generate`] into [`cache_dir`], but reuses a complete scene already there (one
/// with `synth.json`, which is written last, inside the atomically renamed folder).
pub fn generate_cached(
    spec: &ObjectSpec,
    opts: &RenderOptions,
    cache_root: &Path,
) -> Result<GeneratedScene, SynthError> {
    let dir = cache_dir(cache_root, spec, opts);
    if dir.join(SYNTH_JSON).is_file() {
        opts.validate()?;
        return Ok(GeneratedScene {
            object: build(spec)?,
            train_cameras: opts.train_cameras()?,
            val_cameras: opts.val_cameras()?,
            hash: scene_hash(spec, opts),
            dir,
        });
    }
    generate(spec, opts, &dir)
}

/// Builds, renders and writes a scene into `out_dir` in the ABC-NEF layout:
///
/// `transforms_{train,val}.json` (`camera_angle_x`, `near`, `far`, frames with
/// `file_path` `./train/<i>_colors`, camera-to-world OpenGL `transform_matrix`, OpenCV
/// `camera_intrinsics`), `train/` and `val/` (8-bit gray edge maps), `train_img/` and
/// `val_img/` (RGBA renders, transparent background), `train_depth/` and `val_depth/`
/// (16-bit depth in [`DEPTH_UNIT`]s, 0 = background), `gt/curves.json` (exact sharp
/// curves, world frame), `gt/mesh.obj`, and `synth.json` (spec, options, normalisation).
///
/// Everything is written into a hidden temporary folder next to `out_dir` that is renamed
/// into place at the end (replacing an existing scene), so a failure leaves no
/// half-written scene behind.
pub fn generate(
    spec: &ObjectSpec,
    opts: &RenderOptions,
    out_dir: &Path,
) -> Result<GeneratedScene, SynthError> {
    opts.validate()?;
    let object = build(spec)?;
    let train = opts.train_cameras()?;
    let val = opts.val_cameras()?;
    let hash = scene_hash(spec, opts);
    let tmp = make_temp_dir(out_dir)?;
    let written = write_scene(&tmp, spec, opts, &object, &train, &val, &hash)
        .and_then(|()| swap_into_place(&tmp, out_dir));
    if let Err(e) = written {
        // Best effort: the write error matters more than a failed cleanup.
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    Ok(GeneratedScene {
        dir: out_dir.to_path_buf(),
        object,
        train_cameras: train,
        val_cameras: val,
        hash,
    })
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

fn temp_sibling(out_dir: &Path, tag: &str) -> Result<PathBuf, SynthError> {
    let name = out_dir.file_name().ok_or_else(|| {
        SynthError::io(
            out_dir,
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "output folder has no name",
            ),
        )
    })?;
    let parent = match out_dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Ok(parent.join(format!(
        ".{}.{tag}-{}-{n}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

pub(crate) fn make_temp_dir(out_dir: &Path) -> Result<PathBuf, SynthError> {
    if out_dir.exists() && !out_dir.is_dir() {
        return Err(SynthError::io(
            out_dir,
            std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "exists and is not a folder",
            ),
        ));
    }
    let tmp = temp_sibling(out_dir, "tmp")?;
    if let Some(parent) = tmp.parent() {
        std::fs::create_dir_all(parent).map_err(|e| SynthError::io(parent, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| SynthError::io(&tmp, e))?;
    Ok(tmp)
}

pub(crate) fn swap_into_place(tmp: &Path, out_dir: &Path) -> Result<(), SynthError> {
    if out_dir.is_dir() {
        let old = temp_sibling(out_dir, "old")?;
        std::fs::rename(out_dir, &old).map_err(|e| SynthError::io(out_dir, e))?;
        if let Err(e) = std::fs::rename(tmp, out_dir) {
            let _ = std::fs::rename(&old, out_dir);
            return Err(SynthError::io(out_dir, e));
        }
        std::fs::remove_dir_all(&old).map_err(|e| SynthError::io(&old, e))?;
        return Ok(());
    }
    std::fs::rename(tmp, out_dir).map_err(|e| SynthError::io(out_dir, e))
}

pub(crate) fn mkdir(p: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(p).map_err(|e| SynthError::io(p, e))
}

pub(crate) fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), SynthError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SynthError::Parse {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    nef_io::write_atomic(path, |w| w.write_all(text.as_bytes()))?;
    Ok(())
}

pub(crate) fn image_err(path: &Path, e: impl std::fmt::Display) -> SynthError {
    SynthError::Image {
        path: path.to_path_buf(),
        detail: e.to_string(),
    }
}

#[allow(clippy::too_many_arguments)]
fn write_scene(
    dir: &Path,
    spec: &ObjectSpec,
    opts: &RenderOptions,
    object: &SynthObject,
    train: &[Camera],
    val: &[Camera],
    hash: &str,
) -> Result<(), SynthError> {
    let renderer = Renderer::with_smoothing(&object.mesh, opts.smooth_angle_deg);
    for (split, cams) in [("train", train), ("val", val)] {
        mkdir(&dir.join(split))?;
        mkdir(&dir.join(format!("{split}_img")))?;
        if opts.write_depth {
            mkdir(&dir.join(format!("{split}_depth")))?;
        }
        cams.par_iter()
            .enumerate()
            .try_for_each(|(i, cam)| write_view(dir, split, i, cam, opts, &renderer, object))?;
        let rows = |n: usize, at: &dyn Fn(usize, usize) -> f64| -> nef_data::JsonMatrix {
            (0..n)
                .map(|r| (0..n).map(|c| Some(at(r, c))).collect())
                .collect()
        };
        let frames = cams
            .iter()
            .enumerate()
            .map(|(i, cam)| {
                let m = cam.pose.to_matrix(Convention::OpenGl);
                let k = cam.intrinsics.to_opencv_matrix();
                nef_data::TransformsFrame {
                    file_path: format!("./{split}/{i}_colors"),
                    transform_matrix: rows(4, &|r, c| m[(r, c)]),
                    camera_intrinsics: Some(rows(3, &|r, c| k[(r, c)])),
                }
            })
            .collect();
        let file = nef_data::TransformsFile {
            camera_angle_x: Some(opts.camera_angle_x),
            frames,
            aabb: None,
            near: Some(opts.camera_distance - 2.0),
            far: Some(opts.camera_distance + 2.0),
        };
        write_json(&dir.join(format!("transforms_{split}.json")), &file)?;
    }
    let gt = dir.join("gt");
    mkdir(&gt)?;
    object.curves.write_json(gt.join("curves.json"))?;
    object.mesh.write_obj(gt.join("mesh.obj"))?;
    let counts = object.curves.count_by_kind();
    let record = SynthRecord {
        format: "nef-synth".into(),
        version: 1,
        name: spec.name.clone(),
        hash: hash.to_string(),
        spec: spec.clone(),
        options: opts.clone(),
        normalization: SynthNormalization {
            scale: object.scale,
            center: [object.center.x, object.center.y, object.center.z],
        },
        curves: SynthCurveCounts {
            total: object.curves.len(),
            lines: counts.lines,
            polylines: counts.polylines,
        },
        line_only: object.is_line_only(),
        depth_unit: DEPTH_UNIT,
    };
    write_json(&dir.join(SYNTH_JSON), &record)
}

/// `synth.json`: what a generated scene is and how it was made (written last: its presence
/// marks a complete scene in the cache).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthRecord {
    /// `"nef-synth"`.
    pub format: String,
    /// Layout version of this record.
    pub version: u32,
    /// The object's name.
    pub name: String,
    /// Hash of the spec and options (the cache key).
    pub hash: String,
    /// The object.
    pub spec: ObjectSpec,
    /// The render options.
    pub options: RenderOptions,
    /// CAD-to-world normalisation.
    pub normalization: SynthNormalization,
    /// Ground-truth curve counts.
    pub curves: SynthCurveCounts,
    /// Whether every sharp edge is straight.
    pub line_only: bool,
    /// Units of the 16-bit depth images.
    pub depth_unit: f64,
}

/// The object's normalisation into the unit cube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthNormalization {
    /// Scale.
    pub scale: f64,
    /// The CAD centre mapped to (0.5, 0.5, 0.5).
    pub center: [f64; 3],
}

/// How many ground-truth curves of each kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SynthCurveCounts {
    /// All.
    pub total: usize,
    /// Lines.
    pub lines: usize,
    /// Polylines.
    pub polylines: usize,
}

fn write_view(
    dir: &Path,
    split: &str,
    i: usize,
    cam: &Camera,
    opts: &RenderOptions,
    renderer: &Renderer,
    object: &SynthObject,
) -> Result<(), SynthError> {
    let view = renderer.render(cam);
    let edges = match opts.edge_mode {
        EdgeMode::Detector => detector_edge_map(&view),
        EdgeMode::Ideal => ideal_edges(renderer, cam, &object.curves, opts.ideal_line_width),
    };
    let (w, h) = (view.width, view.height);
    let name = format!("{i}_colors.png");
    let p = dir.join(split).join(&name);
    let gray: Vec<u8> = edges
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    ImageBuffer::<Luma<u8>, _>::from_raw(w, h, gray)
        .ok_or_else(|| image_err(&p, "buffer size mismatch"))?
        .save(&p)
        .map_err(|e| image_err(&p, e))?;
    let p = dir.join(format!("{split}_img")).join(&name);
    ImageBuffer::<Rgba<u8>, _>::from_raw(w, h, view.rgba8())
        .ok_or_else(|| image_err(&p, "buffer size mismatch"))?
        .save(&p)
        .map_err(|e| image_err(&p, e))?;
    if opts.write_depth {
        let p = dir.join(format!("{split}_depth")).join(&name);
        ImageBuffer::<Luma<u16>, _>::from_raw(w, h, view.depth16(DEPTH_UNIT))
            .ok_or_else(|| image_err(&p, "buffer size mismatch"))?
            .save(&p)
            .map_err(|e| image_err(&p, e))?;
    }
    Ok(())
}
