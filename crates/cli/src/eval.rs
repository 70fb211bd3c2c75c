//! `nef eval`: score curves or points against ground truth.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use nef_cloud::Frame;
use nef_curves::CurveSet;
use nef_eval::{Evaluation, GroundTruth, Protocols};

/// Curve file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CurveFormat {
    /// Decide from the file's content (`curves_ctl_pts` means nef-record).
    Auto,
    /// Our curve JSON (world frame).
    Nef,
    /// The original NEF's `curves_ctl_pts` record (voxel-index frame by default).
    NefRecord,
}

/// Which protocols to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProtocolArg {
    /// NEF (CVPR 2023) protocol: CD, P, R, F, IoU at 0.02.
    Nef,
    /// Strict (EMAP) protocol: accuracy, completeness, P/R/F/IoU at 0.005, 0.01, 0.02.
    Strict,
    /// Both protocols.
    Both,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["curves", "points"])))]
pub struct EvalArgs {
    /// Scene folder; its ground truth is read from `DIR/gt` unless --gt is given.
    #[arg(long, value_name = "DIR")]
    pub scene: Option<PathBuf>,
    /// Ground-truth folder (ABC mesh + features + stats.json, curves.json, or sampled_pts_0.005.ply).
    #[arg(long, value_name = "DIR")]
    pub gt: Option<PathBuf>,
    /// ABC object id inside the GT folder (default: from the feature file name).
    #[arg(long)]
    pub gt_id: Option<String>,
    /// Predicted curves (our JSON or the original NEF record).
    #[arg(long, value_name = "FILE")]
    pub curves: Option<PathBuf>,
    /// Format of --curves.
    #[arg(long, value_enum, default_value_t = CurveFormat::Auto)]
    pub format: CurveFormat,
    /// Predicted points as PLY.
    #[arg(long, value_name = "FILE.ply")]
    pub points: Option<PathBuf>,
    /// Frame of the input coordinates: world, nef-voxel256 (the original's files) or
    /// nef-voxel256-exact. Default: world for our files, nef-voxel256 for NEF records.
    #[arg(long, value_parser = parse_frame)]
    pub frame: Option<Frame>,
    /// Protocols to run.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Both)]
    pub protocol: ProtocolArg,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the NEF protocol's misses as PLY: predicted points farther than 0.02 from
    /// the GT (`miss` = 0) and GT points farther than that from the prediction (`miss` = 1),
    /// with their `distance` (world frame).
    #[arg(long, value_name = "FILE.ply")]
    pub misses: Option<PathBuf>,
}

fn parse_frame(s: &str) -> Result<Frame, String> {
    s.parse::<Frame>().map_err(|e| e.to_string())
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let gt_dir = match (&args.gt, &args.scene) {
        (Some(g), _) => g.clone(),
        (None, Some(s)) => {
            if !s.is_dir() {
                bail!("scene folder {} does not exist", s.display());
            }
            crate::default_gt_dir(s)
        }
        (None, None) => bail!("give --scene DIR or --gt DIR to say where the ground truth is"),
    };
    let gt = nef_eval::load_ground_truth(&gt_dir, args.gt_id.as_deref())
        .with_context(|| format!("loading the ground truth from {}", gt_dir.display()))?;
    let protocols = match args.protocol {
        ProtocolArg::Nef => Protocols::Nef,
        ProtocolArg::Strict => Protocols::Strict,
        ProtocolArg::Both => Protocols::Both,
    };
    let (what, eval, misses) = if let Some(path) = &args.curves {
        let set = read_curves(path, args.format, args.frame)?;
        tracing::info!(curves = set.len(), "loaded {}", path.display());
        (
            format!("{} ({} curves)", path.display(), set.len()),
            nef_eval::evaluate_curves(&set, &gt, protocols),
            args.misses
                .as_ref()
                .map(|_| nef_eval::nef_misses_of_curves(&set, &gt)),
        )
    } else if let Some(path) = &args.points {
        let cloud = nef_cloud::read_ply(path, args.frame.unwrap_or(Frame::World))?;
        if cloud.is_empty() {
            bail!("{} holds no points", path.display());
        }
        (
            format!("{} ({} points)", path.display(), cloud.len()),
            nef_eval::evaluate_points(&cloud.points, &gt, protocols),
            args.misses
                .as_ref()
                .map(|_| nef_eval::nef_misses_of_points(&cloud.points, &gt)),
        )
    } else {
        bail!("give --curves FILE or --points FILE.ply");
    };
    if let (Some(out), Some(m)) = (&args.misses, &misses) {
        write_misses(out, m)?;
        tracing::info!(
            far_predictions = m.far_predictions.len(),
            missed_gt = m.missed_gt.len(),
            "wrote {}",
            out.display()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&eval)?);
    } else {
        print!("{}", table(&what, &gt, &eval));
    }
    Ok(())
}

/// Writes the misses as one PLY with `miss` (0: far prediction, 1: missed GT) and `distance`.
fn write_misses(path: &Path, m: &nef_eval::NefMisses) -> Result<()> {
    let all = m
        .far_predictions
        .iter()
        .map(|&(p, d)| (p, d, 0.0))
        .chain(m.missed_gt.iter().map(|&(p, d)| (p, d, 1.0)));
    let (mut points, mut distance, mut miss) = (Vec::new(), Vec::new(), Vec::new());
    for (p, d, k) in all {
        points.push(p);
        distance.push(d);
        miss.push(k);
    }
    let cloud = nef_cloud::PointCloud::new(points)
        .with_property("miss", miss)?
        .with_property("distance", distance)?;
    nef_cloud::write_ply(path, &cloud, Frame::World, nef_cloud::PlyEncoding::Ascii)
        .with_context(|| format!("writing the misses to {}", path.display()))?;
    Ok(())
}

/// Reads a curve file in the given (or detected) format.
pub fn read_curves(path: &Path, format: CurveFormat, frame: Option<Frame>) -> Result<CurveSet> {
    let format = match format {
        CurveFormat::Auto => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            if text.contains("\"curves_ctl_pts\"") {
                CurveFormat::NefRecord
            } else {
                CurveFormat::Nef
            }
        }
        f => f,
    };
    Ok(match format {
        CurveFormat::NefRecord => {
            CurveSet::read_nef_record(path, frame.unwrap_or(Frame::NefVoxel256))?
        }
        _ => {
            let set = CurveSet::read_json(path)?;
            match frame {
                None | Some(Frame::World) => set,
                Some(f) => bail!(
                    "our curve JSON is always in the world frame; --frame {f} applies to NEF records and PLY files"
                ),
            }
        }
    })
}

/// The human-readable report.
pub fn table(what: &str, gt: &GroundTruth, e: &Evaluation) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "prediction: {what}");
    let _ = writeln!(
        s,
        "ground truth: {}",
        crate::reconstruct::gt_source_name(gt.source)
    );
    if let Some(m) = &e.nef {
        let _ = writeln!(
            s,
            "\nNEF protocol (threshold 0.02; {} predicted / {} GT points)",
            m.n_pred,
            gt.nef.len()
        );
        let _ = writeln!(
            s,
            "  {:>9} {:>8} {:>8} {:>8} {:>8}",
            "CD", "P", "R", "F", "IoU"
        );
        let _ = writeln!(
            s,
            "  {:>9.6} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
            m.chamfer, m.precision, m.recall, m.fscore, m.iou
        );
    }
    if let Some(m) = &e.strict {
        let _ = writeln!(
            s,
            "\nStrict protocol ({} predicted / {} GT points)",
            m.n_pred, m.n_gt
        );
        let _ = writeln!(
            s,
            "  accuracy {:.3}  completeness {:.3}  (x1000)",
            m.accuracy, m.completeness
        );
        let _ = writeln!(
            s,
            "  {:>9} {:>9} {:>9} {:>9} {:>9}",
            "threshold", "precision", "recall", "F", "IoU"
        );
        for t in &m.thresholds {
            let _ = writeln!(
                s,
                "  {:>9} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
                nef_eval::format_threshold(t.threshold),
                t.precision,
                t.recall,
                t.fscore,
                t.iou
            );
        }
    }
    if let Some(t) = &e.topology {
        let _ = writeln!(
            s,
            "\nWireframe graph (matches within {}): curves {} ours / {} GT, junctions {} ours / {} GT",
            nef_eval::TOPOLOGY_THRESHOLD,
            t.curves,
            t.gt_curves,
            t.junctions,
            t.gt_junctions
        );
        let _ = writeln!(
            s,
            "  curve precision {:.3}  recall {:.3}; junction precision {:.3}  recall {:.3}  error {:.4}",
            t.curve_precision,
            t.curve_recall,
            t.junction_precision,
            t.junction_recall,
            t.junction_error
        );
    }
    s
}
