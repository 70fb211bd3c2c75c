//! # nef-pipeline
//!
//! The whole reconstruction, as one call: load a scene (ABC-NEF or EMAP layout), train the
//! edge-density field on its edge maps, extract 3D edge points, fit parametric curves, score
//! them when the scene has ground truth, and write the outputs:
//!
//! | file | what |
//! |---|---|
//! | `curves.json` | the curves, our curve JSON (world frame) |
//! | `curves.obj` | the curves as OBJ polylines, for any viewer |
//! | `points.ply` | the extracted edge points with their density |
//! | `field.nef` | the trained field |
//! | `train.json` | the training loss curve and timings |
//! | `preview_view_K.png` | the curves projected over input edge map K |
//! | `preview_curves_K.png` | the curves drawn from a viewpoint on white |
//! | `report.json` | settings, time per stage, counts, and both protocols' metrics |
//!
//! Outputs are staged in a hidden folder beside the output folder and moved in only when
//! every stage succeeded, so a failed run leaves nothing half-written.
//!
//! ```no_run
//! use nef_pipeline::{ReconstructConfig, reconstruct};
//! # fn main() -> Result<(), nef_pipeline::PipelineError> {
//! let report = reconstruct(
//!     std::path::Path::new("scene"),
//!     std::path::Path::new("out"),
//!     &ReconstructConfig::default(),
//!     &mut |p| eprintln!("{:?} {:.0}%", p.stage, 100.0 * p.fraction),
//! )?;
//! println!("{} curves in {:.1} s", report.counts.curves, report.seconds.total);
//! # Ok(())
//! # }
//! ```

mod preview;

use std::path::{Path, PathBuf};
use std::time::Instant;

use nef_curves::{CurveSet, FitConfig};
use nef_data::{EdgeDetector, EdgeMaps, EdgeOrigin, LoadOptions, Scene};
use nef_eval::{Evaluation, Protocols};
use nef_field::FieldCheckpoint;
use nef_points::ExtractConfig;
use nef_render::TrainConfig;
use serde::Serialize;

pub use preview::{draw_curves_on_white, draw_curves_over_view};

/// Errors of the pipeline; each wraps the failing stage's own error.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Loading the scene failed.
    #[error("loading the scene: {0}")]
    Data(#[from] nef_data::DataError),
    /// Training failed.
    #[error("training: {0}")]
    Render(#[from] nef_render::RenderError),
    /// Point extraction failed.
    #[error("extracting points: {0}")]
    Points(#[from] nef_points::PointsError),
    /// Curve fitting or writing curves failed.
    #[error("curves: {0}")]
    Curves(#[from] nef_curves::CurveError),
    /// Writing points failed.
    #[error(transparent)]
    Cloud(#[from] nef_cloud::CloudError),
    /// Saving the field failed.
    #[error(transparent)]
    Field(#[from] nef_field::FieldError),
    /// Evaluation failed (ground truth unreadable).
    #[error("evaluation: {0}")]
    Eval(#[from] nef_eval::EvalError),
    /// The scene is unusable for reconstruction.
    #[error("{}: {detail}", .path.display())]
    BadScene {
        /// The scene folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The output folder cannot be written.
    #[error("{}: cannot write the output: {source}", .path.display())]
    Output {
        /// The folder or file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A preview image could not be encoded.
    #[error("{}: cannot write the preview image: {detail}", .path.display())]
    Preview {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

/// Minimum number of training views.
pub const MIN_VIEWS: usize = 2;

/// Settings of a reconstruction. `Default` is the best setting we know.
#[derive(Debug, Clone)]
pub struct ReconstructConfig {
    /// Training resolution (image width in pixels; the reference uses 400).
    pub resolution: Option<u32>,
    /// The shipped edge maps, or our detector on the renders (default: detect on renders of
    /// an isolated object, read the maps otherwise).
    pub edges: EdgeMaps,
    /// Field training.
    pub train: TrainConfig,
    /// Point extraction.
    pub extract: ExtractConfig,
    /// Drops extracted points that look like silhouettes of curved faces; `None` keeps all.
    pub silhouette_filter: Option<SilhouetteFilter>,
    /// Curve fitting.
    pub fit: FitConfig,
    /// Ground-truth folder; default `SCENE/gt` when it exists.
    pub gt_dir: Option<PathBuf>,
    /// Score against the ground truth when there is one.
    pub evaluate: bool,
    /// Preview images of each kind.
    pub previews: usize,
    /// Side of the on-white previews, pixels.
    pub preview_size: u32,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        Self {
            resolution: Some(400),
            edges: EdgeMaps::Auto(EdgeDetector::default()),
            train: TrainConfig::voxel(),
            extract: ExtractConfig::default(),
            silhouette_filter: Some(SilhouetteFilter::default()),
            fit: FitConfig::default(),
            gt_dir: None,
            evaluate: true,
            previews: 3,
            preview_size: 800,
        }
    }
}

/// The silhouette filter. A sharp edge is an edge pixel from a broad set of view directions.
/// A point on a curved face is one only where it lies on the silhouette, that is, from
/// directions perpendicular to the face normal. So the mean `d d^T` of the directions `d` of
/// the views in which a point falls on an edge pixel has one eigenvalue near 0 and two large
/// ones. A point goes when its smallest eigenvalue is below `min_spread` and the middle one
/// above it (a small cluster of directions, e.g. an edge seen from few views, stays).
///
/// Where the views have object masks (`View::alpha`), a second test: a silhouette lies on the
/// object's outline in the image, a sharp edge also inside it. A point goes when fewer than
/// `min_inner_fraction` of the views that see it show an edge pixel there away from the
/// outline (farther than `outline_band_px`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SilhouetteFilter {
    /// Eigenvalue threshold (uniform directions give 1/3 each).
    pub min_spread: f64,
    /// Edge pixels are above this value.
    pub edge_threshold: f32,
    /// Dilation of the edge maps (pixels).
    pub dilate_px: u32,
    /// Share of the seeing views that must show the point as an edge inside the outline
    /// (0 turns the outline test off).
    pub min_inner_fraction: f64,
    /// Edge pixels this close to the mask's outline (pixels) count as on it.
    pub outline_band_px: u32,
}

impl Default for SilhouetteFilter {
    /// The spread test, measured on ABC 00000006 (drops 3 of its 5163 points within 0.01 of
    /// the GT) and the synthetic cylinder (drops 5368 of its 6905 points farther than that).
    /// The outline test at 0.06 (3 of 50 views): on the 26 synthetic objects' points it
    /// raised the mean NEF F of the fitted curves from 0.889 to 0.907 (cylinder 0.73 -> 0.91,
    /// frustum 0.74 -> 0.88), with the line-only mean 0.9996 -> 0.9985; 0.1 raised the mean
    /// to 0.914 but cost the line-only objects up to 4 % (pyramid) and 00000006 2.8 %.
    fn default() -> Self {
        Self {
            min_spread: 0.1,
            edge_threshold: 0.3,
            dilate_px: 1,
            min_inner_fraction: 0.06,
            outline_band_px: 2,
        }
    }
}

/// The pipeline's stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Loading the scene.
    Load,
    /// Training the field.
    Train,
    /// Extracting points.
    Extract,
    /// Fitting curves.
    Fit,
    /// Scoring.
    Evaluate,
    /// Writing outputs.
    Write,
}

/// Reported to the progress callback.
#[derive(Debug, Clone)]
pub struct StageProgress {
    /// The running stage.
    pub stage: Stage,
    /// Progress within the stage, in \[0, 1\].
    pub fraction: f64,
    /// A short status line (loss, counts).
    pub message: String,
}

/// Seconds per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageSeconds {
    /// Scene loading.
    pub load: f64,
    /// Field training.
    pub train: f64,
    /// Point extraction.
    pub extract: f64,
    /// Curve fitting.
    pub fit: f64,
    /// Scoring.
    pub evaluate: f64,
    /// Writing outputs and previews.
    pub write: f64,
    /// Everything.
    pub total: f64,
}

/// Counts of the outputs.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counts {
    /// Training views.
    pub views: usize,
    /// Extracted points (after the silhouette filter).
    pub points: usize,
    /// Points the silhouette filter dropped.
    pub silhouette_dropped: usize,
    /// Curves in all.
    pub curves: usize,
    /// Lines.
    pub lines: usize,
    /// Cubic Beziers.
    pub cubics: usize,
    /// Polylines.
    pub polylines: usize,
    /// Junctions.
    pub junctions: usize,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ReconstructReport {
    /// The scene folder.
    pub scene: PathBuf,
    /// The output folder.
    pub output: PathBuf,
    /// Settings used.
    pub settings: serde_json::Value,
    /// Whether the edge maps were the scene's files or detected on its renders.
    pub edge_maps: EdgeOrigin,
    /// Time per stage.
    pub seconds: StageSeconds,
    /// Output counts.
    pub counts: Counts,
    /// Training summary: steps, rays per second, final loss.
    pub training: serde_json::Value,
    /// Extraction statistics.
    pub extraction: serde_json::Value,
    /// Both protocols' metrics, when the scene has ground truth.
    pub metrics: Option<Evaluation>,
    /// The files written.
    pub files: Vec<String>,
}

/// Runs the whole pipeline on `scene_dir`, writing into `out_dir`.
pub fn reconstruct(
    scene_dir: &Path,
    out_dir: &Path,
    cfg: &ReconstructConfig,
    progress: &mut dyn FnMut(&StageProgress),
) -> Result<ReconstructReport, PipelineError> {
    let t_all = Instant::now();
    let mut seconds = StageSeconds::default();
    let staging = Staging::new(out_dir)?;

    // Load.
    progress(&StageProgress {
        stage: Stage::Load,
        fraction: 0.0,
        message: format!("loading {}", scene_dir.display()),
    });
    let t = Instant::now();
    let scene = nef_data::load_scene(
        scene_dir,
        &LoadOptions {
            resolution: cfg.resolution,
            edges: cfg.edges,
            load_alpha: cfg
                .silhouette_filter
                .is_some_and(|f| f.min_inner_fraction > 0.0),
            ..LoadOptions::default()
        },
    )?;
    if scene.views.len() < MIN_VIEWS {
        return Err(PipelineError::BadScene {
            path: scene_dir.to_path_buf(),
            detail: format!(
                "the scene has {} training view(s); reconstruction needs at least {MIN_VIEWS}",
                scene.views.len()
            ),
        });
    }
    seconds.load = t.elapsed().as_secs_f64();

    // Train.
    let t = Instant::now();
    let mut field = nef_render::default_voxel_field(&scene)?;
    let train_cfg = TrainConfig {
        checkpoint_path: None,
        ..cfg.train.clone()
    };
    let train_report = nef_render::train(&scene, &mut field, &train_cfg, |p| {
        progress(&StageProgress {
            stage: Stage::Train,
            fraction: p.fraction,
            message: format!(
                "step {} loss {:.4} {:.0} rays/s",
                p.step, p.loss, p.rays_per_second
            ),
        });
    })?;
    FieldCheckpoint::of(
        &field,
        nef_render::checkpoint_meta(train_report.steps, train_report.beta, &scene),
    )
    .save(&staging.path("field.nef"))?;
    train_report.write_json(&staging.path("train.json"))?;
    seconds.train = t.elapsed().as_secs_f64();

    // Extract.
    let t = Instant::now();
    progress(&StageProgress {
        stage: Stage::Extract,
        fraction: 0.0,
        message: "querying the field".into(),
    });
    let mut extraction = nef_points::extract(&field, &scene.bounds, &cfg.extract, None)?;
    let silhouette_dropped = match &cfg.silhouette_filter {
        Some(f) => {
            let settings = nef_render::BackProjection {
                resolution: 1,
                edge_threshold: f.edge_threshold,
                dilate_px: f.dilate_px,
                min_view_fraction: 0.0,
            };
            let masked = scene.views.iter().any(|v| v.alpha.is_some());
            let outline = masked && f.min_inner_fraction > 0.0;
            let band = if outline { f.outline_band_px } else { 0 };
            let stats =
                nef_render::edge_view_stats(&scene, &extraction.cloud.points, &settings, band);
            let keep: Vec<bool> = stats
                .iter()
                .map(|s| {
                    let flat = s.spread[0] < f.min_spread && s.spread[1] > f.min_spread;
                    let outline_only =
                        outline && (s.inner_hits as f64) < f.min_inner_fraction * s.seen as f64;
                    !(flat || outline_only)
                })
                .collect();
            extraction.cloud.retain_mask(&keep)
        }
        None => 0,
    };
    nef_cloud::write_ply(
        &staging.path("points.ply"),
        &extraction.cloud,
        nef_cloud::Frame::World,
        nef_cloud::PlyEncoding::BinaryLittleEndian,
    )?;
    seconds.extract = t.elapsed().as_secs_f64();

    // Fit.
    let t = Instant::now();
    let fit = nef_curves::fit_with_progress(&extraction.cloud.points, &cfg.fit, &mut |p| {
        let (fraction, message) = match p {
            nef_curves::FitProgress::Thinning => (0.0, "thinning".to_string()),
            nef_curves::FitProgress::Stage1 {
                lines, remaining, ..
            } => (
                0.3,
                format!("stage 1: {lines} lines, {remaining} points left"),
            ),
            nef_curves::FitProgress::Stage2 { step, steps } => (
                0.5 + 0.4 * step as f64 / steps.max(1) as f64,
                format!("stage 2: step {step}/{steps}"),
            ),
            nef_curves::FitProgress::Cleanup => (0.95, "clean-up".to_string()),
        };
        progress(&StageProgress {
            stage: Stage::Fit,
            fraction,
            message,
        });
    })?;
    let curves: CurveSet = fit.curves;
    seconds.fit = t.elapsed().as_secs_f64();

    // Evaluate.
    let t = Instant::now();
    let gt_dir = cfg.gt_dir.clone().unwrap_or_else(|| scene.gt_dir());
    let metrics = if cfg.evaluate && gt_dir.is_dir() {
        progress(&StageProgress {
            stage: Stage::Evaluate,
            fraction: 0.0,
            message: format!("scoring against {}", gt_dir.display()),
        });
        let gt = nef_eval::load_ground_truth(&gt_dir, None)?;
        Some(nef_eval::evaluate_curves(&curves, &gt, Protocols::Both))
    } else {
        None
    };
    seconds.evaluate = t.elapsed().as_secs_f64();

    // Write.
    let t = Instant::now();
    progress(&StageProgress {
        stage: Stage::Write,
        fraction: 0.0,
        message: "writing curves and previews".into(),
    });
    curves.write_json(&staging.path("curves.json"))?;
    curves.write_obj(&staging.path("curves.obj"), 100)?;
    write_previews(&scene, &curves, cfg, &staging)?;
    let kinds = curves.count_by_kind();
    let counts = Counts {
        views: scene.views.len(),
        points: extraction.cloud.len(),
        silhouette_dropped,
        curves: curves.len(),
        lines: kinds.lines,
        cubics: kinds.cubics,
        polylines: kinds.polylines,
        junctions: curves.junctions.len(),
    };
    seconds.write = t.elapsed().as_secs_f64();
    seconds.total = t_all.elapsed().as_secs_f64();
    let mut report = ReconstructReport {
        scene: scene_dir.to_path_buf(),
        output: out_dir.to_path_buf(),
        settings: serde_json::json!({
            "resolution": cfg.resolution,
            "edges": format!("{:?}", cfg.edges),
            "train": &cfg.train,
            "extract": &cfg.extract,
            "silhouette_filter": cfg.silhouette_filter.map(|f| format!("{f:?}")),
            "fit": format!("{:?}", cfg.fit),
        }),
        edge_maps: scene.edge_origin,
        seconds,
        counts,
        training: serde_json::json!({
            "field": train_report.field,
            "num_params": train_report.num_params,
            "steps": train_report.steps,
            "seconds": train_report.seconds,
            "rays_per_second": train_report.rays_per_second,
            "final_loss": train_report.final_loss(),
        }),
        extraction: serde_json::to_value(&extraction.stats).unwrap_or_default(),
        metrics,
        files: Vec::new(),
    };
    report.files = staging.names();
    report.files.push("report.json".into());
    let text = serde_json::to_vec_pretty(&report).map_err(|e| PipelineError::Output {
        path: staging.path("report.json"),
        source: std::io::Error::other(e),
    })?;
    nef_cloud::write_atomic(&staging.path("report.json"), |w| w.write_all(&text))?;
    staging.commit()?;
    Ok(report)
}

fn write_previews(
    scene: &Scene,
    curves: &CurveSet,
    cfg: &ReconstructConfig,
    staging: &Staging,
) -> Result<(), PipelineError> {
    let n = cfg.previews.min(scene.views.len());
    for k in 0..n {
        let v = &scene.views[k * scene.views.len() / n.max(1)];
        let img = draw_curves_over_view(&v.camera, &v.edge, curves);
        save_png(&img, &staging.path(&format!("preview_view_{k}.png")))?;
    }
    if n > 0 {
        let cams =
            preview::preview_cameras(n, cfg.preview_size).map_err(|e| PipelineError::BadScene {
                path: scene.root.clone(),
                detail: e.to_string(),
            })?;
        for (k, cam) in cams.iter().enumerate() {
            let img = draw_curves_on_white(cam, curves);
            save_png(&img, &staging.path(&format!("preview_curves_{k}.png")))?;
        }
    }
    Ok(())
}

fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), PipelineError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| PipelineError::Preview {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    nef_cloud::write_atomic(path, |w| w.write_all(&bytes))?;
    Ok(())
}

/// A hidden folder beside the output folder that receives every file; `commit` moves them
/// into the output folder, and dropping it uncommitted removes it.
struct Staging {
    dir: PathBuf,
    out: PathBuf,
    committed: bool,
}

impl Staging {
    fn new(out: &Path) -> Result<Self, PipelineError> {
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if out.exists() && !out.is_dir() {
            return Err(PipelineError::Output {
                path: out.to_path_buf(),
                source: std::io::Error::other("exists and is not a folder"),
            });
        }
        let dir = parent.join(format!(".{name}.partial-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|source| PipelineError::Output {
            path: dir.clone(),
            source,
        })?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
            committed: false,
        })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.dir)
            .map(|it| {
                it.filter_map(Result::ok)
                    .filter_map(|e| e.file_name().to_str().map(str::to_string))
                    .filter(|n| !n.starts_with('.'))
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    fn commit(mut self) -> Result<(), PipelineError> {
        let err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| PipelineError::Output { path, source }
        };
        std::fs::create_dir_all(&self.out).map_err(err(&self.out))?;
        for name in self.names() {
            let to = self.out.join(&name);
            std::fs::rename(self.dir.join(&name), &to).map_err(err(&to))?;
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
