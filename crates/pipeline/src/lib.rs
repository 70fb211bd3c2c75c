#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod density_edges;
pub mod geometry_edges;
mod preview;
pub mod radiance;

use std::path::{Path, PathBuf};
use std::time::Instant;

use nef_curves::{CurveFitter, CurveSet, FitConfig, FitProgress, NefFitter};
use nef_data::{EdgeDetector, EdgeMaps, EdgeOrigin, LoadOptions, Scene, SkippedView};
use nef_eval::{Evaluation, Protocols};
use nef_field::{AnyField, FieldKind};
use nef_geometry::Point3;
use nef_io::StagedDir;
use nef_points::{ExtractConfig, ExtractStats, Extraction};
use nef_render::{ConsistencyReport, SilhouetteFilter, TrainConfig, TrainSummary, ViewConsistency};
use serde::{Deserialize, Serialize};

pub use geometry_edges::{GeometryEdges, GeometryEdgesReport};
pub use preview::{draw_curves_on_white, draw_curves_over_photo, draw_curves_over_view};

/// Errors of the pipeline; each wraps the failing stage's own error, which says what failed
/// (the stage's name is in [`Stage`], not repeated in the message).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Loading the scene failed.
    #[error(transparent)]
    Data(#[from] nef_data::DataError),
    /// Training failed.
    #[error(transparent)]
    Render(#[from] nef_render::RenderError),
    /// Point extraction failed.
    #[error(transparent)]
    Points(#[from] nef_points::PointsError),
    /// Curve fitting or writing curves failed.
    #[error(transparent)]
    Curves(#[from] nef_curves::CurveError),
    /// Writing points failed.
    #[error(transparent)]
    Cloud(#[from] nef_cloud::CloudError),
    /// Writing an output file failed.
    #[error(transparent)]
    Io(#[from] nef_io::IoError),
    /// Building or saving the field failed.
    #[error(transparent)]
    Field(#[from] nef_field::FieldError),
    /// Evaluation failed (ground truth unreadable).
    #[error(transparent)]
    Eval(#[from] nef_eval::EvalError),
    /// The scene is unusable for reconstruction.
    #[error("{}: {detail}", .path.display())]
    BadScene {
        /// The scene folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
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

pub use nef_data::{FEW_VIEWS, MIN_VIEWS};

/// The version of [`ReconstructReport`]'s layout (`report.json`'s `version`).
pub const REPORT_VERSION: u32 = 4;

/// The frame curves and points are written in, for captures in their own world frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputFrame {
    /// The capture's own world frame (the transform is in `report.json`).
    #[default]
    Capture,
    /// The frame the field was trained in: the region of interest in the unit cube.
    Normalized,
}

/// The hidden file in the staging folder that holds the resumable training state.
const STATE_FILE: &str = ".train-state";

/// Whether `name` is a file `reconstruct` writes (so an older run's copy is not kept).
fn is_output_name(name: &str) -> bool {
    matches!(
        name,
        "curves.json"
            | "curves.bezier.json"
            | "curves.obj"
            | "points.ply"
            | "field.nef"
            | "train.json"
            | "report.json"
    ) || ((name.starts_with("preview_") || name.starts_with("geometry_normals_"))
        && name.ends_with(".png"))
}

/// Settings of a reconstruction. `Default` is the best setting we know. It is written into
/// `report.json` as it was used.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReconstructConfig {
    /// Training resolution (image width in pixels; the reference uses 400).
    pub resolution: Option<u32>,
    /// The shipped edge maps, or our detector on the renders (default: detect on renders of
    /// an isolated object, read the maps otherwise).
    pub edges: EdgeMaps,
    /// The field to train (with its default settings over the scene box).
    pub field: FieldKind,
    /// Field training.
    pub train: TrainConfig,
    /// Point extraction.
    pub extract: ExtractConfig,
    /// Edge maps from geometry: a radiance field trained on the photographs first, its depth
    /// and normal discontinuities at every view as edges (with the photograph edges, or
    /// alone); `None`: the 2D edge maps of `edges` alone.
    #[serde(default)]
    pub geometry_edges: Option<GeometryEdges>,
    /// Before training, clears the targets of outline edge pixels that are edges in few of
    /// the views that see their point (silhouettes of curved faces; needs object masks);
    /// `None` trains on the edge maps as they are.
    #[serde(default)]
    pub view_consistency: Option<ViewConsistency>,
    /// Drops extracted points that look like silhouettes of curved faces; `None` keeps all.
    pub silhouette_filter: Option<SilhouetteFilter>,
    /// Curve fitting (with the default fitter; [`reconstruct_with`] takes any other).
    pub fit: FitConfig,
    /// Ground-truth folder; default `SCENE/gt` when it exists.
    pub gt_dir: Option<PathBuf>,
    /// Score against the ground truth when there is one.
    pub evaluate: bool,
    /// Preview images of each kind.
    pub previews: usize,
    /// Side of the on-white previews, pixels.
    pub preview_size: u32,
    /// Also write the trained field (`field.nef`) into the output folder.
    pub keep_field: bool,
    /// Refuse the scene when any view is unusable, instead of skipping that view.
    pub strict: bool,
    /// Continue a killed run into the same output folder from its last saved training
    /// state (a fresh run when there is none).
    pub resume: bool,
    /// A capture's region of interest in its own frame (default: found by the loader).
    #[serde(default)]
    pub bbox: Option<nef_geometry::Aabb>,
    /// The frame of the written curves and points (captures in their own frame only).
    #[serde(default)]
    pub frame: OutputFrame,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        Self {
            resolution: Some(400),
            edges: EdgeMaps::Auto(EdgeDetector::default()),
            field: FieldKind::Voxel,
            train: TrainConfig::voxel(),
            extract: ExtractConfig::default(),
            geometry_edges: None,
            view_consistency: Some(ViewConsistency::default()),
            silhouette_filter: Some(SilhouetteFilter::default()),
            fit: FitConfig::default(),
            gt_dir: None,
            evaluate: true,
            previews: 3,
            preview_size: 800,
            keep_field: false,
            strict: false,
            resume: false,
            bbox: None,
            frame: OutputFrame::Capture,
        }
    }
}

/// The pipeline's stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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

impl StageSeconds {
    fn slot(&mut self, stage: Stage) -> &mut f64 {
        match stage {
            Stage::Load => &mut self.load,
            Stage::Train => &mut self.train,
            Stage::Extract => &mut self.extract,
            Stage::Fit => &mut self.fit,
            Stage::Evaluate => &mut self.evaluate,
            Stage::Write => &mut self.write,
        }
    }
}

/// Counts of the outputs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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
    /// Circular arcs.
    #[serde(default)]
    pub arcs: usize,
    /// Full circles.
    #[serde(default)]
    pub circles: usize,
    /// Cubic Beziers.
    pub cubics: usize,
    /// Polylines.
    pub polylines: usize,
    /// Junctions.
    pub junctions: usize,
    /// Lines the fitter added as a solid's hidden creases: no point lies on them (see
    /// `nef_curves::CleanupConfig::hidden_creases`).
    #[serde(default)]
    pub hidden_creases: usize,
}

/// `report.json`: what ran, how long each stage took, what came out and how it scored.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReconstructReport {
    /// [`REPORT_VERSION`] of the writer.
    pub version: u32,
    /// The scene folder.
    pub scene: PathBuf,
    /// The output folder.
    pub output: PathBuf,
    /// Settings used.
    pub settings: ReconstructConfig,
    /// Whether the edge maps were the scene's files or detected on its renders.
    pub edge_maps: EdgeOrigin,
    /// Why those edge maps: what `--edges auto` saw in the scene's images, or the option
    /// given (empty in reports written before it was kept).
    #[serde(default)]
    pub edge_reason: String,
    /// The views left out, each with the reason (a file that cannot be read, a bad pose).
    pub skipped_views: Vec<SkippedView>,
    /// What the view-consistency test cleared before training (`None`: not run, or no
    /// masks).
    #[serde(default)]
    pub view_consistency: Option<ConsistencyReport>,
    /// The radiance field behind the geometric edge maps (`None`: not asked for).
    #[serde(default)]
    pub geometry_edges: Option<GeometryEdgesReport>,
    /// The density-gradient edges of that radiance field, written as `density_points.ply`,
    /// `density_creases.ply` and `density_curves.json` (also `.bezier.json` and `.obj`)
    /// (`None`: no geometric edges, or they failed).
    #[serde(default)]
    pub density_edges: Option<density_edges::DensityEdgeReport>,
    /// For a capture in its own frame: its region of interest and the map into the
    /// training frame (`null` when the scene's frame is the training frame).
    #[serde(default)]
    pub capture: Option<nef_data::CaptureFrame>,
    /// Whether training continued a killed run's saved state.
    pub resumed: bool,
    /// Time per stage.
    pub seconds: StageSeconds,
    /// Output counts.
    pub counts: Counts,
    /// Training summary: steps, rays per second, final loss.
    pub training: TrainSummary,
    /// Extraction statistics.
    pub extraction: ExtractStats,
    /// Both protocols' metrics, when the scene has ground truth.
    pub metrics: Option<Evaluation>,
    /// The same for the edge points the curves were fitted to (no wireframe
    /// graph): what the fitter had to work with.
    #[serde(default)]
    pub points_metrics: Option<Evaluation>,
    /// Why `metrics` is `null` (no ground truth, scoring off, ground truth unreadable).
    pub metrics_reason: Option<String>,
    /// The files written.
    pub files: Vec<String>,
}

impl ReconstructReport {
    /// Reads a `report.json`.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, PipelineError> {
        let path = path.as_ref();
        let bad = |detail: String| PipelineError::BadScene {
            path: path.to_path_buf(),
            detail,
        };
        let text = std::fs::read(path).map_err(|e| bad(format!("cannot read the report: {e}")))?;
        serde_json::from_slice(&text).map_err(|e| bad(format!("not a nef report: {e}")))
    }
}

/// Runs the whole pipeline on `scene_dir` with the default curve fitter
/// ([`NefFitter`] with `cfg.fit`), writing into `out_dir`.
pub fn reconstruct(
    scene_dir: &Path,
    out_dir: &Path,
    cfg: &ReconstructConfig,
    progress: &mut dyn FnMut(&StageProgress),
) -> Result<ReconstructReport, PipelineError> {
    let fitter = NefFitter::new(cfg.fit.clone());
    reconstruct_with(scene_dir, out_dir, cfg, &fitter, progress)
}

/// [`reconstruct`] with any curve fitter.
pub fn reconstruct_with(
    scene_dir: &Path,
    out_dir: &Path,
    cfg: &ReconstructConfig,
    fitter: &dyn CurveFitter,
    progress: &mut dyn FnMut(&StageProgress),
) -> Result<ReconstructReport, PipelineError> {
    let t_all = Instant::now();
    let mut staging = StagedDir::new(out_dir, cfg.resume)?;
    staging.set_outputs(is_output_name);
    let mut run = Stages {
        progress,
        seconds: StageSeconds::default(),
    };
    let Loaded {
        scene,
        consistency,
        geometry,
        geometry_previews,
        density,
    } = run.stage(
        Stage::Load,
        format!("loading {}", scene_dir.display()),
        |p| load(scene_dir, cfg, p),
    )?;
    // From here on a failed or killed run can be resumed from its training state.
    staging.keep_on_failure(true);
    let resumed = staging.resumed() && staging.path(STATE_FILE).is_file();
    let (field, trained) = run.stage(Stage::Train, "training".into(), |p| {
        train(&scene, cfg, &staging, p)
    })?;
    let (extraction, silhouette_dropped) =
        run.stage(Stage::Extract, "querying the field".into(), |_| {
            extract(&scene, &field, cfg, &staging)
        })?;
    drop(field);
    let (curves, hidden_creases) = run.stage(Stage::Fit, "fitting".into(), |p| {
        fit(fitter, &extraction, p)
    })?;
    // Scored and written in the output frame; previews are drawn in the training frame.
    let out_curves = match output_map(&scene, cfg.frame) {
        Some(s) => std::borrow::Cow::Owned(curves.map_points(|p| s.apply(p))),
        None => std::borrow::Cow::Borrowed(&curves),
    };
    let gt_dir = cfg.gt_dir.clone().unwrap_or_else(|| scene.gt_dir());
    let out_points: Vec<Point3<f64>> = match output_map(&scene, cfg.frame) {
        Some(s) => extraction.cloud.points.iter().map(|p| s.apply(p)).collect(),
        None => extraction.cloud.points.clone(),
    };
    let (metrics, points_metrics, metrics_reason) = run.stage(
        Stage::Evaluate,
        format!("scoring against {}", gt_dir.display()),
        |_| Ok(evaluate(&out_curves, &out_points, &gt_dir, cfg)),
    )?;
    drop(out_points);
    run.stage(Stage::Write, "writing curves and previews".into(), |_| {
        for (k, img) in geometry_previews.iter().enumerate() {
            save_png(img, &staging.path(&format!("geometry_normals_{k}.png")))?;
        }
        if let Some(d) = &density {
            for (name, cloud) in [
                ("density_points.ply", &d.surface),
                ("density_creases.ply", &d.creases),
            ] {
                nef_cloud::write_ply(
                    staging.path(name),
                    cloud,
                    nef_cloud::Frame::World,
                    nef_cloud::PlyEncoding::BinaryLittleEndian,
                )?;
            }
            if let Some(c) = &d.curves {
                c.write_json(staging.path("density_curves.json"))?;
                c.to_beziers()
                    .write_json(staging.path("density_curves.bezier.json"))?;
                c.write_obj(staging.path("density_curves.obj"), 64)?;
            }
        }
        write_outputs(&scene, &curves, &out_curves, cfg, &staging)
    })?;
    let kinds = curves.count_by_kind();
    let mut seconds = run.seconds;
    seconds.total = t_all.elapsed().as_secs_f64();
    let mut report = ReconstructReport {
        version: REPORT_VERSION,
        scene: scene_dir.to_path_buf(),
        output: out_dir.to_path_buf(),
        settings: cfg.clone(),
        edge_maps: scene.edge_origin,
        edge_reason: scene.edge_reason.clone(),
        skipped_views: scene.skipped.clone(),
        view_consistency: consistency,
        geometry_edges: geometry,
        density_edges: density.map(|d| d.report),
        capture: scene.capture,
        resumed,
        seconds,
        counts: Counts {
            views: scene.views.len(),
            points: extraction.cloud.len(),
            silhouette_dropped,
            curves: curves.len(),
            lines: kinds.lines,
            arcs: kinds.arcs,
            circles: kinds.circles,
            cubics: kinds.cubics,
            polylines: kinds.polylines,
            junctions: curves.junctions.len(),
            hidden_creases,
        },
        training: trained.summary(),
        extraction: extraction.stats,
        metrics,
        points_metrics,
        metrics_reason,
        files: Vec::new(),
    };
    report.files = staging.names();
    report.files.push("report.json".into());
    let text = serde_json::to_vec_pretty(&report).map_err(|e| nef_io::IoError {
        path: staging.path("report.json"),
        source: std::io::Error::other(e),
    })?;
    nef_io::write_atomic(staging.path("report.json"), |w| w.write_all(&text))?;
    staging.commit()?;
    Ok(report)
}

/// Runs the stages in order: announces each, times it, and hands it a progress reporter.
struct Stages<'p> {
    progress: &'p mut dyn FnMut(&StageProgress),
    seconds: StageSeconds,
}

impl Stages<'_> {
    fn stage<T>(
        &mut self,
        stage: Stage,
        message: String,
        f: impl FnOnce(&mut dyn FnMut(f64, String)) -> Result<T, PipelineError>,
    ) -> Result<T, PipelineError> {
        let t = Instant::now();
        let progress = &mut *self.progress;
        progress(&StageProgress {
            stage,
            fraction: 0.0,
            message,
        });
        let out = f(&mut |fraction, message| {
            progress(&StageProgress {
                stage,
                fraction,
                message,
            });
        });
        *self.seconds.slot(stage) = t.elapsed().as_secs_f64();
        out
    }
}

/// Load: the views at the training resolution (with masks when the view-consistency test or
/// the silhouette filter uses them), the geometric edge maps when asked for (with their
/// previews), then the view-consistency test.
fn load(
    scene_dir: &Path,
    cfg: &ReconstructConfig,
    progress: &mut dyn FnMut(f64, String),
) -> Result<Loaded, PipelineError> {
    let mut scene = nef_data::load_scene(
        scene_dir,
        &LoadOptions {
            resolution: cfg.resolution,
            edges: cfg.edges,
            load_alpha: cfg.view_consistency.is_some()
                || cfg.silhouette_filter.is_some_and(|f| f.uses_masks()),
            load_rgb: cfg.geometry_edges.is_some(),
            strict: cfg.strict,
            bbox: cfg.bbox,
            ..LoadOptions::default()
        },
    )?;
    scene.require_views(MIN_VIEWS)?;
    let mut density = None;
    let (geometry, previews) = match &cfg.geometry_edges {
        Some(g) => {
            let views = preview_views(scene.views.len(), cfg.previews);
            let (r, previews, grid) =
                geometry_edges::apply_geometry_edges(&mut scene, g, &views, progress)?;
            density = density_of_geometry(&scene, &grid, cfg.frame);
            tracing::info!(
                train_seconds = r.train_seconds,
                psnr = r.train_psnr,
                edge_fraction = r.edge_fraction,
                "geometric edge maps from a radiance field ({:.1} dB)",
                r.train_psnr
            );
            scene.edge_reason = format!(
                "{}; {} the depth and normal edges of a radiance field trained on them",
                scene.edge_reason,
                if g.merge { "with" } else { "replaced by" }
            );
            // The colour images were for the radiance field only.
            for v in &mut scene.views {
                v.rgb = None;
            }
            (Some(r), previews)
        }
        None => (None, Vec::new()),
    };
    let report = cfg.view_consistency.and_then(|c| c.apply(&mut scene));
    if let Some(r) = &report {
        tracing::info!(
            tested = r.tested,
            cleared = r.cleared,
            hull_cells = r.hull_cells,
            fractions = ?r.fractions,
            "view consistency: cleared {} of {} outline edge pixels",
            r.cleared,
            r.tested
        );
    }
    Ok(Loaded {
        scene,
        consistency: report,
        geometry,
        geometry_previews: previews,
        density,
    })
}

/// The density-gradient edges of the geometric edge maps' radiance field (3D Canny, crease
/// curves), in the output frame. An optional product: a failure is a warning.
fn density_of_geometry(
    scene: &Scene,
    grid: &nef_field::RadianceGrid,
    frame: OutputFrame,
) -> Option<density_edges::DensityEdges> {
    let out = output_map(scene, frame);
    let map = |p: &Point3<f64>| Some(out.as_ref().map_or(*p, |s| s.apply(p)));
    let world = scene.capture.is_none() || out.is_some();
    match density_edges::density_edges_of(
        grid,
        &map,
        world,
        None,
        &density_edges::DensityEdgeConfig::default(),
    ) {
        Ok(d) => {
            tracing::info!(
                surface = d.surface.len(),
                creases = d.creases.len(),
                curves = d.report.curves,
                "density-gradient edges of the radiance field"
            );
            Some(d)
        }
        Err(e) => {
            tracing::warn!("no density-gradient edges from the radiance field: {e}");
            None
        }
    }
}

/// What the load stage hands on.
struct Loaded {
    scene: Scene,
    consistency: Option<ConsistencyReport>,
    geometry: Option<GeometryEdgesReport>,
    /// Normals | opacity | edges panels of the preview views (geometric edges only).
    geometry_previews: Vec<image::RgbImage>,
    /// The radiance field's density-gradient edges (geometric edges only).
    density: Option<density_edges::DensityEdges>,
}

/// The views the previews are drawn over: `n` spread evenly over `len`.
fn preview_views(len: usize, n: usize) -> Vec<usize> {
    let n = n.min(len);
    (0..n).map(|k| k * len / n.max(1)).collect()
}

/// Train: the field of `cfg.field` over the scene box; writes `train.json` (and `field.nef`
/// when kept).
fn train(
    scene: &Scene,
    cfg: &ReconstructConfig,
    staging: &StagedDir,
    progress: &mut dyn FnMut(f64, String),
) -> Result<(AnyField, nef_render::TrainReport), PipelineError> {
    let mut field = nef_render::field_for_scene(cfg.field, scene, cfg.train.seed)?;
    let train_cfg = TrainConfig {
        checkpoint_path: None,
        state_path: Some(staging.path(STATE_FILE)),
        resume: cfg.resume,
        ..cfg.train.clone()
    };
    check_training_memory(scene, &field, &train_cfg)?;
    let trained = nef_render::train(scene, &mut field, &train_cfg, |p| {
        progress(
            p.fraction,
            format!(
                "step {} loss {:.4} {:.0} rays/s",
                p.step, p.loss, p.rays_per_second
            ),
        );
    })?;
    let report = trained.report;
    if cfg.keep_field {
        field
            .checkpoint(nef_render::checkpoint_meta(
                report.steps,
                report.beta,
                scene,
            ))
            .save(staging.path("field.nef"))?;
    }
    report.write_json(staging.path("train.json"))?;
    Ok((field, report))
}

/// Extract: points from the field, less the silhouette filter's; writes `points.ply`.
fn extract(
    scene: &Scene,
    field: &AnyField,
    cfg: &ReconstructConfig,
    staging: &StagedDir,
) -> Result<(Extraction, usize), PipelineError> {
    let mut extraction = nef_points::extract(field, &scene.bounds, &cfg.extract, None)?;
    let dropped = match &cfg.silhouette_filter {
        Some(f) => f.apply(scene, &mut extraction.cloud),
        None => 0,
    };
    let cloud = match output_map(scene, cfg.frame) {
        Some(s) => std::borrow::Cow::Owned(nef_cloud::PointCloud {
            points: extraction.cloud.points.iter().map(|p| s.apply(p)).collect(),
            properties: extraction.cloud.properties.clone(),
        }),
        None => std::borrow::Cow::Borrowed(&extraction.cloud),
    };
    nef_cloud::write_ply(
        staging.path("points.ply"),
        &cloud,
        nef_cloud::Frame::World,
        nef_cloud::PlyEncoding::BinaryLittleEndian,
    )?;
    Ok((extraction, dropped))
}

/// Fit: curves through the points, and how many of them are hidden creases.
fn fit(
    fitter: &dyn CurveFitter,
    extraction: &Extraction,
    progress: &mut dyn FnMut(f64, String),
) -> Result<(CurveSet, usize), PipelineError> {
    let out = fitter.fit(&extraction.cloud.points, &mut |p| {
        let (fraction, message) = match p {
            FitProgress::Thinning => (0.0, "thinning".to_string()),
            FitProgress::Stage1 {
                lines, remaining, ..
            } => (
                0.3,
                format!("stage 1: {lines} lines, {remaining} points left"),
            ),
            FitProgress::Stage2 { step, steps } => (
                0.5 + 0.4 * step as f64 / steps.max(1) as f64,
                format!("stage 2: step {step}/{steps}"),
            ),
            FitProgress::Cleanup => (0.95, "clean-up".to_string()),
        };
        progress(fraction, message);
    })?;
    Ok((out.curves, out.stats.hidden_creases))
}

/// Evaluate: both protocols against the ground truth, when there is one and scoring is on.
/// It never fails the run: without scores it says why (and warns when the ground truth is
/// there but cannot be read).
/// The curves' scores and the points' (when there are points).
fn evaluate(
    curves: &CurveSet,
    points: &[Point3<f64>],
    gt_dir: &Path,
    cfg: &ReconstructConfig,
) -> (Option<Evaluation>, Option<Evaluation>, Option<String>) {
    if !cfg.evaluate {
        return (None, None, Some("scoring was turned off".into()));
    }
    if !gt_dir.is_dir() {
        return (
            None,
            None,
            Some(format!(
                "no ground truth: {} does not exist",
                gt_dir.display()
            )),
        );
    }
    match nef_eval::load_ground_truth(gt_dir, None) {
        Ok(gt) => {
            let (c, p) = rayon::join(
                || nef_eval::evaluate_curves(curves, &gt, Protocols::Both),
                || {
                    (!points.is_empty())
                        .then(|| nef_eval::evaluate_points(points, &gt, Protocols::Both))
                },
            );
            (Some(c), p, None)
        }
        Err(e) => {
            let reason = format!("the ground truth cannot be read: {e}");
            tracing::warn!("no scores: {reason}");
            (None, None, Some(reason))
        }
    }
}

/// Refuses a training run that would not fit in the memory available: the field at its
/// finest resolution, Adam's two moments and one gradient buffer per work chunk.
fn check_training_memory(
    scene: &Scene,
    field: &AnyField,
    cfg: &TrainConfig,
) -> Result<(), PipelineError> {
    let Some(available) = nef_data::available_memory() else {
        return Ok(());
    };
    let params = nef_render::final_num_params(field, cfg);
    let chunks = if cfg.chunks == 0 {
        rayon::current_num_threads()
    } else {
        cfg.chunks
    };
    let needed = (params as u64) * 4 * (3 + chunks as u64);
    if needed > available {
        return Err(PipelineError::BadScene {
            path: scene.root.clone(),
            detail: format!(
                "training a {} field of {params} parameters needs about {} MiB, but only {} MiB \
                 are available",
                field.spec().kind(),
                needed >> 20,
                available >> 20
            ),
        });
    }
    Ok(())
}

/// The map from the training frame to the output frame, when they differ.
fn output_map(scene: &Scene, frame: OutputFrame) -> Option<nef_geometry::Similarity> {
    match (frame, &scene.capture) {
        (OutputFrame::Capture, Some(c)) => Some(c.to_train.inverse()),
        _ => None,
    }
}

/// Write: the curves (JSON, OBJ; `out_curves`, in the output frame) and the previews
/// (`curves`, in the training frame of the views' cameras).
fn write_outputs(
    scene: &Scene,
    curves: &CurveSet,
    out_curves: &CurveSet,
    cfg: &ReconstructConfig,
    staging: &StagedDir,
) -> Result<(), PipelineError> {
    out_curves.write_json(staging.path("curves.json"))?;
    // For tools that read only lines and cubics (NEF's and EMAP's evaluators).
    out_curves
        .to_beziers()
        .write_json(staging.path("curves.bezier.json"))?;
    out_curves.write_obj(staging.path("curves.obj"), 100)?;
    let n = cfg.previews.min(scene.views.len());
    for (k, &i) in preview_views(scene.views.len(), n).iter().enumerate() {
        let v = &scene.views[i];
        let img = draw_curves_over_view(&v.camera, &v.edge, curves);
        save_png(&img, &staging.path(&format!("preview_view_{k}.png")))?;
        // Photographs: the curves over the photograph too (read again, as the loader read
        // it, when it was not kept).
        if scene.capture.is_some() {
            let photo = match &v.rgb {
                Some(rgb) => Some(std::borrow::Cow::Borrowed(rgb)),
                None => v
                    .colour
                    .as_ref()
                    .and_then(|c| c.load().ok())
                    .map(std::borrow::Cow::Owned),
            };
            if let Some(rgb) = photo {
                let img = draw_curves_over_photo(&v.camera, &rgb, curves);
                save_png(&img, &staging.path(&format!("preview_photo_{k}.png")))?;
            }
        }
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

pub(crate) fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), PipelineError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| PipelineError::Preview {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    nef_io::write_atomic(path, |w| w.write_all(&bytes))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nef_curves::Curve;

    #[test]
    fn scoring_never_fails_a_run_and_says_why_there_are_no_scores() {
        let curves = CurveSet::new(vec![Curve::line(
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
        )]);
        let cfg = ReconstructConfig::default();
        let d = tempfile::tempdir().unwrap();
        let pts = [Point3::new(0.5, 0.0, 0.0)];
        let (m, pm, why) = evaluate(&curves, &pts, &d.path().join("gt"), &cfg);
        assert!(m.is_none() && pm.is_none() && why.unwrap().contains("does not exist"));
        // Unreadable ground truth: a features file that is not YAML.
        let gt = d.path().join("gt");
        std::fs::create_dir_all(&gt).unwrap();
        std::fs::write(gt.join("00000001_x_features_000.yml"), "curves: [").unwrap();
        std::fs::write(gt.join("stats.json"), "{").unwrap();
        let (m, pm, why) = evaluate(&curves, &pts, &gt, &cfg);
        let why = why.unwrap();
        assert!(
            m.is_none() && pm.is_none() && why.contains("cannot be read"),
            "{why}"
        );
        let off = ReconstructConfig {
            evaluate: false,
            ..ReconstructConfig::default()
        };
        assert!(
            evaluate(&curves, &pts, &gt, &off)
                .2
                .unwrap()
                .contains("off")
        );
        // Exact curves score.
        CurveSet::new(vec![Curve::line(
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
        )])
        .write_json(gt.join("curves.json"))
        .unwrap();
        std::fs::remove_file(gt.join("00000001_x_features_000.yml")).unwrap();
        let along: Vec<Point3<f64>> = (0..=1000)
            .map(|i| Point3::new(i as f64 / 1000.0, 0.0, 0.0))
            .collect();
        let (m, pm, why) = evaluate(&curves, &along, &gt, &cfg);
        assert!(why.is_none());
        assert!(m.unwrap().nef.unwrap().fscore > 0.99);
        // The points are scored too (without a wireframe graph); half the
        // line's points score half the recall.
        let pm = pm.unwrap();
        assert!(pm.nef.unwrap().fscore > 0.99 && pm.topology.is_none());
        let (_, half, _) = evaluate(&curves, &along[..500], &gt, &cfg);
        let r = half.unwrap().nef.unwrap().recall;
        assert!((r - 0.5).abs() < 0.05, "{r}");
        // No points, no points' scores.
        assert!(evaluate(&curves, &[], &gt, &cfg).1.is_none());
    }

    #[test]
    fn outputs_of_a_capture_go_back_to_its_frame_unless_asked_otherwise() {
        let mut scene = nef_render::synthetic::wire_cube_scene(2, 16).unwrap();
        assert!(output_map(&scene, OutputFrame::Capture).is_none());
        let to_train =
            nef_geometry::Similarity::new(0.5, nef_geometry::Vector3::new(0.1, 0.2, 0.3)).unwrap();
        scene.capture = Some(nef_data::CaptureFrame {
            to_train,
            roi: scene.bounds,
            roi_source: nef_data::RoiSource::Bbox,
        });
        let back = output_map(&scene, OutputFrame::Capture).unwrap();
        let p = Point3::new(0.6, 0.1, 0.9);
        assert!((to_train.apply(&back.apply(&p)) - p).norm() < 1e-12);
        assert!(output_map(&scene, OutputFrame::Normalized).is_none());
    }

    #[test]
    fn output_names_are_recognised() {
        for n in [
            "curves.json",
            "field.nef",
            "preview_view_2.png",
            "report.json",
        ] {
            assert!(is_output_name(n), "{n}");
        }
        for n in ["notes.txt", "preview.txt", "my.png"] {
            assert!(!is_output_name(n), "{n}");
        }
    }
}
