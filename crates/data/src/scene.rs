//! Scene types and the layout-independent part of loading.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use nef_geometry::{Aabb, Camera, Intrinsics};
use rayon::prelude::*;

use crate::DataError;
use crate::colmap::Distortion;
use crate::detect::{EdgeDetector, detect_edges};
use crate::frames::{CENTRE_TOLERANCE_PX, CameraSpec, FrameSpec, SkippedView, frame_name};
use crate::images::{EdgeMap, RgbImage, alpha_of, load_alpha, load_edge_map, load_mask, load_rgb};
use crate::layouts::{self, Layout};
use crate::normalize::{CaptureFrame, normalise_views, region_of_interest};
use crate::options::{EdgeMaps, EdgeOrigin, LoadOptions};
use crate::photo::{PhotoEdgeDetector, detect_photo_edges};
use crate::undistort::{undistort_map, undistort_rgb};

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
    /// How to read the view's colour image again at full size, as the loader did (the
    /// photo previews); `None` for views made in memory.
    pub colour: Option<ColourSource>,
}

/// Where a view's colour image comes from and what the loader does to it.
#[derive(Debug, Clone, PartialEq)]
pub struct ColourSource {
    /// The colour image.
    pub path: PathBuf,
    /// The object mask that becomes its alpha (NeuS/IDR's `mask/`).
    pub mask: Option<PathBuf>,
    /// The full-size pinhole camera and the lens the image is resampled from.
    pub lens: Option<(Intrinsics, Distortion)>,
}

impl ColourSource {
    fn of(f: &FrameSpec) -> Self {
        Self {
            path: f.rgb_path.clone(),
            mask: f.mask_path.clone(),
            lens: match &f.camera {
                CameraSpec::Calibrated {
                    intrinsics,
                    distortion,
                } => Some((*intrinsics, *distortion)),
                _ => None,
            },
        }
    }

    /// The colour image at full size as the loader reads it: the mask as its alpha, the
    /// lens removed.
    pub fn load(&self) -> Result<RgbImage, DataError> {
        let mut c = load_rgb(&self.path)?;
        if let Some(path) = &self.mask
            && let Some(m) = load_mask(path)?
        {
            if (m.width, m.height) != (c.width, c.height) {
                return Err(DataError::SizeMismatch {
                    path: path.clone(),
                    detail: format!(
                        "mask is {}x{} but its image {} is {}x{}",
                        m.width,
                        m.height,
                        self.path.display(),
                        c.width,
                        c.height
                    ),
                });
            }
            for (p, a) in c.data.iter_mut().zip(&m.data) {
                p[3] = p[3].min(*a);
            }
        }
        Ok(match &self.lens {
            Some((k, d)) => undistort_rgb(c, k, d),
            None => c,
        })
    }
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
    /// Why (`--edges auto` decides from the scene's images).
    pub edge_reason: String,
    /// Box the object lies in (world frame).
    pub bounds: Aabb,
    /// Near bound of the sampling range along rays.
    pub near: f64,
    /// Far bound of the sampling range along rays.
    pub far: f64,
    /// World-to-ground-truth transform (EMAP's `worldtogt`); `None` when the world frame is
    /// the ground-truth frame's normalisation (NeRF layout).
    pub world_to_gt: Option<Matrix4<f64>>,
    /// The frames left out because their camera or one of their images is unusable, in
    /// frame order.
    pub skipped: Vec<SkippedView>,
    /// For captures in their own world frame (COLMAP): how that frame maps to the one the
    /// views' cameras, `bounds`, `near` and `far` are in. `None`: the file's frame is the
    /// training frame.
    pub capture: Option<CaptureFrame>,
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

    /// Checks that at least `min` views are usable ([`DataError::TooFewViews`] otherwise,
    /// listing the skipped ones); warns when there are fewer than [`FEW_VIEWS`].
    pub fn require_views(&self, min: usize) -> Result<(), DataError> {
        let n = self.views.len();
        if n < min {
            return Err(DataError::TooFewViews {
                path: self.root.clone(),
                usable: n,
                needed: min,
                skipped: self
                    .skipped
                    .iter()
                    .map(|s| format!("{} ({})", s.name, s.reason))
                    .collect::<Vec<_>>()
                    .join("; "),
            });
        }
        if n < FEW_VIEWS {
            tracing::warn!(
                "{}: only {n} usable views ({} skipped); results need about {FEW_VIEWS} or more",
                self.root.display(),
                self.skipped.len()
            );
        }
        Ok(())
    }
}

/// Fewest usable views a reconstruction runs with.
pub const MIN_VIEWS: usize = 2;
/// Below this many usable views a reconstruction warns.
pub const FEW_VIEWS: usize = 10;

/// Loads a scene folder, detecting its layout from its camera file (see [`Layout`]:
/// `transforms_train.json`, `meta_data.json`, a COLMAP model, `transforms.json`,
/// `cameras/*.projmatrix`, tried in that order).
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
    if parsed.frames.is_empty() && parsed.skipped.is_empty() {
        return Err(DataError::NoFrames {
            path: parsed.json_path,
        });
    }
    check_memory(&parsed.frames, opts)?;
    let (detector, edge_reason) = edge_detector(&parsed.frames, opts)?;
    let results: Vec<Result<(View, bool), DataError>> = parsed
        .frames
        .par_iter()
        .map(|f| load_view(f, &parsed.json_path, opts, detector.as_ref()))
        .collect();
    let mut skipped = parsed.skipped;
    let mut loaded = Vec::with_capacity(results.len());
    for (f, r) in parsed.frames.iter().zip(results) {
        match r {
            Ok(v) => loaded.push(v),
            Err(e) if opts.strict => return Err(e),
            Err(e) => skipped.push(SkippedView::new(f.index, frame_name(&f.edge_path), &e)),
        }
    }
    skipped.sort_by_key(|s| s.frame);
    if loaded.is_empty() {
        return Err(DataError::TooFewViews {
            path: dir.to_path_buf(),
            usable: 0,
            needed: 1,
            skipped: skipped
                .iter()
                .map(|s| format!("{} ({})", s.name, s.reason))
                .collect::<Vec<_>>()
                .join("; "),
        });
    }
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
    let mut views: Vec<View> = loaded.into_iter().map(|(v, _)| v).collect();
    let (mut bounds, mut near, mut far) = (parsed.bounds, parsed.near, parsed.far);
    let capture = match &parsed.capture {
        None => None,
        Some(hint) => {
            let (roi, roi_source) =
                region_of_interest(&views, &hint.points, hint.bound.as_ref(), opts.bbox)?;
            let (to_train, b, n, f) = normalise_views(&mut views, &roi)?;
            (bounds, near, far) = (b, n, f);
            tracing::info!(
                ?roi_source,
                min = ?roi.min.coords.as_slice(),
                max = ?roi.max.coords.as_slice(),
                scale = to_train.scale,
                "region of interest"
            );
            Some(CaptureFrame {
                to_train,
                roi,
                roi_source,
            })
        }
    };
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
        edge_origin: match detector {
            None => EdgeOrigin::Files,
            Some(Detector::Render(_)) => EdgeOrigin::Detected,
            Some(Detector::Photo(_)) => EdgeOrigin::DetectedPhoto,
        },
        edge_reason: edge_reason.to_string(),
        bounds,
        near,
        far,
        world_to_gt: parsed.world_to_gt,
        skipped,
        capture,
    })
}

/// Refuses, before anything is decoded, a scene whose images would not fit in the memory
/// available (see [`memory_needed`]); without a way to read the available memory, or when
/// the first image's header cannot be read (its view is skipped later), it lets the load
/// go on.
fn check_memory(frames: &[FrameSpec], opts: &LoadOptions) -> Result<(), DataError> {
    let Some(available) = available_memory() else {
        return Ok(());
    };
    let Some(first) = frames.first() else {
        return Ok(());
    };
    let probe = if opts.edges == EdgeMaps::Files && first.edge_path.is_file() {
        &first.edge_path
    } else {
        &first.rgb_path
    };
    let Ok((w, h)) = image::image_dimensions(probe) else {
        return Ok(());
    };
    let needed = memory_needed(frames.len(), w, h, opts, rayon::current_num_threads());
    require_memory(
        needed,
        available,
        probe.parent().unwrap_or(probe),
        frames.len(),
        (w, h),
    )
}

/// [`DataError::NotEnoughMemory`] when loading `views` images of `size` from `path` needs
/// more than the `available` bytes.
pub(crate) fn require_memory(
    needed: u64,
    available: u64,
    path: &Path,
    views: usize,
    (width, height): (u32, u32),
) -> Result<(), DataError> {
    if needed > available {
        return Err(DataError::NotEnoughMemory {
            path: path.to_path_buf(),
            views,
            width,
            height,
            needed_mib: needed >> 20,
            available_mib: available >> 20,
        });
    }
    Ok(())
}

/// Estimated peak bytes of loading `views` images of `w x h`: every view's stored maps at
/// the loaded resolution (edge map, and colour and mask when asked for), plus, per decoding
/// thread, one image at full size (8-bit RGBA, then as f32 RGBA and edge map).
pub(crate) fn memory_needed(
    views: usize,
    w: u32,
    h: u32,
    opts: &LoadOptions,
    threads: usize,
) -> u64 {
    let (w, h) = (u64::from(w), u64::from(h));
    let (tw, th) = match opts.resolution {
        Some(r) if u64::from(r) < w => (u64::from(r), (h * u64::from(r)).div_ceil(w.max(1))),
        _ => (w, h),
    };
    let mut per_view = 4; // edge map, f32
    if opts.load_rgb {
        per_view += 16;
    }
    if opts.load_alpha {
        per_view += 4;
    }
    let stored = views as u64 * tw * th * per_view;
    let transient = threads.max(1) as u64 * w * h * (4 + 16 + 4);
    stored + transient
}

/// Bytes of memory available to this process: the kernel's `MemAvailable`, capped by the
/// cgroup's limit less its use where there is one (Linux); `None` elsewhere.
pub fn available_memory() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kib: u64 = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    let mut avail = kib * 1024;
    let read = |p: &str| -> Option<u64> { std::fs::read_to_string(p).ok()?.trim().parse().ok() };
    if let (Some(max), Some(cur)) = (
        read("/sys/fs/cgroup/memory.max"),
        read("/sys/fs/cgroup/memory.current"),
    ) {
        avail = avail.min(max.saturating_sub(cur));
    }
    Some(avail)
}

/// A detector run on the views' colour images.
#[derive(Debug, Clone, Copy)]
enum Detector {
    Render(EdgeDetector),
    Photo(PhotoEdgeDetector),
}

impl Detector {
    fn run(&self, img: &RgbImage) -> EdgeMap {
        match self {
            Detector::Render(d) => detect_edges(img, d),
            Detector::Photo(d) => detect_photo_edges(img, d),
        }
    }
}

/// The detector to run on every view's colour image, or `None` to read the edge-map files,
/// and why.
fn edge_detector(
    frames: &[FrameSpec],
    opts: &LoadOptions,
) -> Result<(Option<Detector>, &'static str), DataError> {
    match opts.edges {
        EdgeMaps::Files => Ok((None, "--edges files: the scene's edge-map files")),
        EdgeMaps::Detect(d) => Ok((
            Some(Detector::Render(d)),
            "--edges detect: the render detector on the colour images",
        )),
        EdgeMaps::DetectPhoto(d) => Ok((
            Some(Detector::Photo(d)),
            "--edges photo: the photograph detector on the colour images",
        )),
        EdgeMaps::Auto(d) => {
            if !frames.iter().all(|f| f.rgb_path.is_file()) {
                return Ok((
                    None,
                    "not every view has its colour image: the scene's edge-map files",
                ));
            }
            // Photographs with object masks (NeuS/IDR): the photograph detector, on the
            // object alone (it composites on black through the alpha).
            if frames.iter().any(|f| f.mask_path.is_some()) {
                return Ok((
                    Some(Detector::Photo(PhotoEdgeDetector::default())),
                    "photographs with object masks: the photograph detector on the masked \
                     object",
                ));
            }
            // The first render that decodes decides; an unreadable one is that view's
            // problem (it is skipped when its turn comes).
            let masked = frames
                .iter()
                .find_map(|f| load_alpha(&f.rgb_path).ok())
                .is_some_and(|a| a.is_some());
            if masked {
                return Ok((
                    Some(Detector::Render(d)),
                    "renders with a transparent background: the render detector",
                ));
            }
            let has_maps = frames
                .first()
                .is_some_and(|f| f.edge_path != f.rgb_path && f.edge_path.is_file());
            Ok(if has_maps {
                (
                    None,
                    "opaque images with edge maps beside them: the edge-map files",
                )
            } else {
                (
                    Some(Detector::Photo(PhotoEdgeDetector::default())),
                    "opaque photographs without edge maps: the photograph detector",
                )
            })
        }
    }
}

/// The file a view's edge map came from.
fn edge_path_of(f: &FrameSpec, detected: bool) -> PathBuf {
    if detected {
        f.rgb_path.clone()
    } else {
        f.edge_path.clone()
    }
}

fn load_view(
    f: &FrameSpec,
    json_path: &Path,
    opts: &LoadOptions,
    detector: Option<&Detector>,
) -> Result<(View, bool), DataError> {
    let (edge, colour, edge_path) = match detector {
        Some(det) => {
            // The view's edge-map file is not used, but one that is there and unreadable
            // says the view's files are damaged: such a view is left out too.
            if f.edge_path != f.rgb_path
                && f.edge_path.is_file()
                && let Err(source) = image::image_dimensions(&f.edge_path)
            {
                return Err(DataError::Decode {
                    path: f.edge_path.clone(),
                    source,
                });
            }
            let c = ColourSource::of(f).load()?;
            (det.run(&c), Some(c), f.rgb_path.clone())
        }
        None => {
            let mut e = load_edge_map(&f.edge_path)?;
            if let CameraSpec::Calibrated {
                intrinsics,
                distortion,
            } = &f.camera
            {
                e = undistort_map(e, intrinsics, distortion);
            }
            (e, None, f.edge_path.clone())
        }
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
        CameraSpec::Calibrated { intrinsics, .. } => {
            if (w, h) != (intrinsics.width, intrinsics.height) {
                return Err(DataError::SizeMismatch {
                    path: edge_path_of(f, detector.is_some()),
                    detail: format!(
                        "image is {w}x{h} but its camera in {} is {}x{}",
                        json_path.display(),
                        intrinsics.width,
                        intrinsics.height
                    ),
                });
            }
            intrinsics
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
            let c = ColourSource::of(f).load()?;
            check_size(p, c.width, c.height)?;
            Some(c)
        }
        c => c,
    };
    let alpha = match &colour {
        _ if !opts.load_alpha => None,
        Some(c) => alpha_of(c),
        None if f.mask_path.is_some() || p.is_file() => {
            let a = match &f.mask_path {
                Some(m) => load_mask(m)?,
                None => load_alpha(p)?,
            };
            if let Some(a) = &a {
                check_size(f.mask_path.as_deref().unwrap_or(p), a.width, a.height)?;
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
            colour: Some(ColourSource::of(f)),
        },
        empty,
    ))
}
