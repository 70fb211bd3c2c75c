//! `nef reconstruct` and `nef demo`: the whole pipeline with one progress display.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use nef_pipeline::{ReconstructConfig, ReconstructReport, Stage, StageProgress};

use crate::common::RunArgs;

#[derive(Debug, Args)]
pub struct ReconstructArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Output folder (curves.json, curves.obj, points.ply, previews, train.json, report.json).
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Ground-truth folder (default: SCENE/gt when present).
    #[arg(long, value_name = "DIR")]
    pub gt: Option<PathBuf>,
    /// Skip scoring even when there is ground truth.
    #[arg(long)]
    pub no_eval: bool,
    /// Also write the trained field as OUT/field.nef (134 MB for the default voxel field),
    /// for `nef extract`.
    #[arg(long)]
    pub keep_field: bool,
    /// Print report.json on stdout instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Train on the edge maps as they are: skip the view-consistency test that clears the
    /// silhouettes of curved faces from renders with masks.
    #[arg(long)]
    pub no_view_consistency: bool,
    /// Keep the extracted points that few of the views seeing them (past the masks' visual
    /// hull) show as edges: skip the silhouette filter's visible-share test, which drops
    /// points shown as edges in under 0.3 of those views (it needs masks).
    #[arg(long)]
    pub no_visible_share: bool,
    /// Edges from geometry: train a radiance field on the photographs first and take its
    /// depth and normal discontinuities at every view as edge maps, added to the 2D edges
    /// (`merge`) or instead of them (`only`). Also writes that field's density-gradient edges
    /// (`density_points.ply`, `density_creases.ply`, `density_curves.json`). Adds a few
    /// minutes.
    #[arg(long, value_enum, value_name = "MODE")]
    pub geometry_edges: Option<GeometryArg>,
    /// With `--geometry-edges`: do not give views without masks the field's opacity as
    /// their mask (the view-consistency test then skips photographs without masks).
    #[arg(long)]
    pub no_geometry_masks: bool,
    /// Radiance steps of `--geometry-edges`.
    #[arg(long, value_name = "N", default_value_t = nef_pipeline::GeometryEdges::default().steps)]
    pub geometry_steps: usize,
    /// Radiance grid vertices along the longest side of the box of `--geometry-edges` (finer
    /// geometry, 8x the memory and about 2x the time per doubling).
    #[arg(long, value_name = "N", default_value_t = nef_pipeline::GeometryEdges::default().resolution)]
    pub geometry_resolution: usize,
    /// Frame of the curves and points of a capture in its own frame (COLMAP, projection
    /// matrices): the
    /// capture's (default) or the normalised one the field was trained in.
    #[arg(long, value_enum, default_value_t = FrameArg::Capture)]
    pub frame: FrameArg,
}

/// `--geometry-edges`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GeometryArg {
    /// The geometric edges added to the 2D edge maps.
    Merge,
    /// The geometric edges alone.
    Only,
}

/// `--frame`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FrameArg {
    /// The capture's own world frame.
    Capture,
    /// The training frame (the region of interest in the unit cube).
    Normalized,
}

pub(crate) fn config(args: &ReconstructArgs) -> Result<ReconstructConfig> {
    args.run.validate()?;
    Ok(ReconstructConfig {
        resolution: Some(args.run.scene.resolution),
        edges: args.run.scene.edges.maps(),
        field: args.run.training.field,
        train: args.run.train_config(),
        gt_dir: args.gt.clone(),
        evaluate: !args.no_eval,
        view_consistency: (!args.no_view_consistency).then(nef_render::ViewConsistency::default),
        geometry_edges: args.geometry_edges.map(|m| nef_pipeline::GeometryEdges {
            merge: m == GeometryArg::Merge,
            masks: !args.no_geometry_masks,
            steps: args.geometry_steps,
            resolution: args.geometry_resolution,
            seed: args.run.training.seed,
            ..nef_pipeline::GeometryEdges::default()
        }),
        silhouette_filter: Some(nef_render::SilhouetteFilter {
            min_visible_share: if args.no_visible_share {
                0.0
            } else {
                nef_render::SilhouetteFilter::default().min_visible_share
            },
            ..nef_render::SilhouetteFilter::default()
        }),
        keep_field: args.keep_field,
        strict: args.run.scene.strict,
        resume: args.run.resume,
        bbox: args.run.scene.bbox,
        frame: match args.frame {
            FrameArg::Capture => nef_pipeline::OutputFrame::Capture,
            FrameArg::Normalized => nef_pipeline::OutputFrame::Normalized,
        },
        ..ReconstructConfig::default()
    })
}

/// Runs the pipeline with a progress bar over the stages.
pub fn run_pipeline(
    scene: &Path,
    out: &Path,
    cfg: &ReconstructConfig,
    quiet: bool,
) -> Result<ReconstructReport> {
    let bar = if quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {prefix:8} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    // Share of the bar per stage (training dominates).
    let span = |s: Stage| match s {
        Stage::Load => (0.0, 0.05),
        Stage::Train => (0.05, 0.75),
        Stage::Extract => (0.75, 0.85),
        Stage::Fit => (0.85, 0.95),
        Stage::Evaluate => (0.95, 0.97),
        Stage::Write => (0.97, 1.0),
    };
    let mut last = Stage::Load;
    let report = nef_pipeline::reconstruct(scene, out, cfg, &mut |p: &StageProgress| {
        if p.stage != last {
            tracing::info!("stage {:?}", p.stage);
            last = p.stage;
        }
        let (a, b) = span(p.stage);
        bar.set_position(((a + (b - a) * p.fraction.clamp(0.0, 1.0)) * 1000.0) as u64);
        bar.set_prefix(format!("{:?}", p.stage).to_lowercase());
        bar.set_message(p.message.clone());
    });
    bar.finish_and_clear();
    Ok(report?)
}

pub fn run(args: &ReconstructArgs, quiet: bool) -> Result<()> {
    let cfg = config(args)?;
    let report = run_pipeline(&args.run.scene.scene, &args.output, &cfg, quiet)
        .with_context(|| format!("reconstructing {}", args.run.scene.scene.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", summary(&report));
    }
    Ok(())
}

/// The human-readable summary of a run.
pub fn summary(r: &ReconstructReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let c = &r.counts;
    let t = &r.seconds;
    let _ = writeln!(
        s,
        "{} curves ({} lines, {} arcs, {} circles, {} cubics, {} polylines, {} junctions) from {} \
         points, {} views ({})",
        c.curves,
        c.lines,
        c.arcs,
        c.circles,
        c.cubics,
        c.polylines,
        c.junctions,
        c.points,
        c.views,
        match r.edge_maps {
            nef_data::EdgeOrigin::Files => "the scene's edge maps",
            nef_data::EdgeOrigin::Detected => "edges detected on the renders",
            nef_data::EdgeOrigin::DetectedPhoto => "edges detected on the photographs",
        }
    );
    if c.hidden_creases > 0 {
        let _ = writeln!(
            s,
            "{} of the lines are hidden creases: edges of the solid that no view shows, where two \
             faces meet at a corner that has only two lines (no point lies on them)",
            c.hidden_creases
        );
    }
    if !r.edge_reason.is_empty() {
        let _ = writeln!(s, "edge maps: {}", r.edge_reason);
    }
    if let Some(c) = &r.capture {
        let _ = writeln!(
            s,
            "capture frame: region of interest {:?} to {:?} (from {}), outputs in the {} frame",
            c.roi.min.coords.as_slice(),
            c.roi.max.coords.as_slice(),
            match c.roi_source {
                nef_data::RoiSource::Bbox => "--bbox",
                nef_data::RoiSource::Points => "the sparse points",
                nef_data::RoiSource::EdgeHull => "the hull of the views' edges",
                nef_data::RoiSource::EdgeHullInBound =>
                    "the hull of the views' edges inside the capture's sphere",
                nef_data::RoiSource::Bound => "the capture's sphere",
            },
            match r.settings.frame {
                nef_pipeline::OutputFrame::Capture => "capture's",
                nef_pipeline::OutputFrame::Normalized => "normalised training",
            }
        );
    }
    if !r.skipped_views.is_empty() {
        let names: Vec<&str> = r.skipped_views.iter().map(|v| v.name.as_str()).collect();
        let _ = writeln!(
            s,
            "skipped {} unusable view(s): {} (reasons in report.json)",
            names.len(),
            names.join(", ")
        );
    }
    if r.resumed {
        let _ = writeln!(s, "training resumed from the killed run's saved state");
    }
    let _ = writeln!(
        s,
        "time: load {:.1} s, train {:.1} s, extract {:.1} s, fit {:.1} s, evaluate {:.1} s, write {:.1} s, total {:.1} s",
        t.load, t.train, t.extract, t.fit, t.evaluate, t.write, t.total
    );
    if let Some(reason) = &r.metrics_reason {
        let _ = writeln!(s, "no scores: {reason}");
    }
    if let Some(m) = &r.metrics {
        if let Some(src) = m.gt_source {
            let _ = writeln!(s, "ground truth: {}", gt_source_name(src));
        }
        if let Some(n) = &m.nef {
            let _ = writeln!(
                s,
                "NEF protocol: CD {:.6}  P {:.4}  R {:.4}  F {:.4}  IoU {:.4}",
                n.chamfer, n.precision, n.recall, n.fscore, n.iou
            );
        }
        if let Some(st) = &m.strict {
            let f = |x: f64| st.fscore(x).unwrap_or(f64::NAN);
            let _ = writeln!(
                s,
                "strict protocol: accuracy {:.3}  completeness {:.3}  F@0.005 {:.2}  F@0.01 {:.2}  F@0.02 {:.2}",
                st.accuracy,
                st.completeness,
                f(0.005),
                f(0.01),
                f(0.02)
            );
        }
    }
    let _ = writeln!(
        s,
        "outputs in {}: {}",
        r.output.display(),
        r.files.join(", ")
    );
    s
}

/// How a ground-truth source reads in a summary.
pub fn gt_source_name(s: nef_eval::GtSource) -> &'static str {
    match s {
        nef_eval::GtSource::Mesh => "the ABC mesh and features file",
        nef_eval::GtSource::YmlParametric => {
            "the ABC features file alone (curves evaluated at their parameters)"
        }
        nef_eval::GtSource::Curves => "exact curves (curves.json)",
        nef_eval::GtSource::SampledPoints => "a sampled point file (sampled_pts_*.ply)",
    }
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Built-in synthetic object to reconstruct.
    #[arg(long, default_value = "l-bracket")]
    pub object: String,
    /// Where the generated scene is cached.
    #[arg(long, value_name = "DIR", default_value = ".cache/synthetic")]
    pub cache: PathBuf,
    /// Output folder.
    #[arg(short, long, value_name = "OUT", default_value = "out/demo")]
    pub output: PathBuf,
    /// Print report.json on stdout instead of a summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run_demo(args: &DemoArgs, quiet: bool) -> Result<()> {
    let objects = nef_synth::builtin_objects();
    let Some(spec) = objects.iter().find(|o| o.name == args.object) else {
        let names: Vec<&str> = objects.iter().map(|o| o.name.as_str()).collect();
        bail!(
            "no built-in object named {:?}; choose one of: {}",
            args.object,
            names.join(", ")
        );
    };
    let t = Instant::now();
    if !quiet {
        eprintln!(
            "generating the synthetic object {:?} (50 views, 800x800)...",
            spec.name
        );
    }
    let scene = nef_synth::generate_cached(spec, &nef_synth::RenderOptions::default(), &args.cache)
        .with_context(|| format!("generating {:?} into {}", spec.name, args.cache.display()))?;
    if !quiet {
        eprintln!(
            "scene ready in {:.1} s at {}; reconstructing...",
            t.elapsed().as_secs_f64(),
            scene.dir.display()
        );
    }
    let cfg = ReconstructConfig::default();
    let report = run_pipeline(&scene.dir, &args.output, &cfg, quiet)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", summary(&report));
    }
    Ok(())
}
