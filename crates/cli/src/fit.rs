//! `nef fit-curves`: fit parametric curves to 3D edge points.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use nef_cloud::Frame;
use nef_curves::{CurveFitter, FitConfig, FitProgress, FitStats, NefFitter};
use serde::Serialize;

#[derive(Debug, Args)]
pub struct FitArgs {
    /// Edge points to fit (PLY; ASCII or binary).
    #[arg(long, value_name = "IN.ply")]
    pub points: PathBuf,
    /// Frame of the PLY coordinates: world, nef-voxel256 (the original NEF's
    /// points_voxel256.ply, as it reads them) or nef-voxel256-exact (true voxel centres).
    #[arg(long, default_value = "world", value_parser = parse_frame)]
    pub frame: Frame,
    /// Output curves: our curve JSON, world frame (written atomically).
    #[arg(short = 'o', long = "output", value_name = "curves.json")]
    pub output: PathBuf,
    /// Also write the curves as OBJ polylines, for any 3D viewer.
    #[arg(long, value_name = "curves.obj")]
    pub obj: Option<PathBuf>,
    /// Points per cubic in the OBJ file.
    #[arg(long, default_value_t = 64, value_name = "N")]
    pub obj_samples: usize,
    /// Also write the curves with every arc and circle as cubic Beziers (our curve JSON),
    /// for tools that read only lines and cubics (NEF's and EMAP's evaluators).
    #[arg(long, value_name = "curves.bezier.json")]
    pub bezier: Option<PathBuf>,
    /// Print the fit statistics as one JSON object on stdout (no progress bar).
    #[arg(long)]
    pub json: bool,
    /// Run the original NEF fitter (its settings, no clean-up) instead of the default.
    #[arg(long)]
    pub original: bool,
    /// Seed of the fitter's random choices (the same seed gives the same curves).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The point spacing, in world units (after --frame): the fitter's unit of length
    /// (default: the median distance from a point to its nearest neighbour). A larger one
    /// fits faster and coarser.
    #[arg(long, value_name = "S")]
    pub spacing: Option<f64>,
}

fn parse_frame(s: &str) -> Result<Frame, String> {
    s.parse::<Frame>().map_err(|e| e.to_string())
}

#[derive(Serialize)]
struct Report<'a> {
    points_file: String,
    frame: &'static str,
    output: String,
    obj: Option<String>,
    bezier: Option<String>,
    mode: &'static str,
    curves: usize,
    #[serde(flatten)]
    stats: &'a FitStats,
}

pub fn run(args: &FitArgs, quiet: bool) -> Result<()> {
    let cloud = nef_cloud::read_ply(&args.points, args.frame)
        .with_context(|| format!("reading the edge points from {}", args.points.display()))?;
    let mut config = if args.original {
        FitConfig::original()
    } else {
        FitConfig::default()
    };
    config.seed = args.seed;
    if let Some(s) = args.spacing {
        if !(s.is_finite() && s > 0.0) {
            bail!("--spacing must be a positive distance in world units, not {s}");
        }
        config.spacing = Some(s);
    }

    let bar = if args.json || quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    let mut in_stage2 = false;
    let mut on_progress = |p: FitProgress| match p {
        FitProgress::Thinning => bar.set_message("thinning"),
        FitProgress::Stage1 {
            round,
            lines,
            remaining,
        } => {
            bar.set_message(format!(
                "stage 1: {lines} lines found (round {round}, {remaining} points left)"
            ));
            bar.tick();
        }
        FitProgress::Stage2 { step, steps } => {
            if !in_stage2 {
                in_stage2 = true;
                bar.set_length(steps as u64);
                bar.set_style(
                    ProgressStyle::with_template("stage 2 {bar:40} {pos}/{len} steps {msg}")
                        .unwrap_or_else(|_| ProgressStyle::default_bar()),
                );
                bar.set_message("");
            }
            bar.set_position(step as u64);
        }
        FitProgress::Cleanup => bar.set_message("clean-up"),
    };
    let result = NefFitter::new(config).fit(&cloud.points, &mut on_progress);
    bar.finish_and_clear();
    let out = result.with_context(|| format!("fitting curves to {}", args.points.display()))?;
    if out.curves.is_empty() {
        bail!(
            "no curves found in the {} points of {} (nothing written)",
            cloud.len(),
            args.points.display()
        );
    }
    out.curves.write_json(&args.output)?;
    if let Some(obj) = &args.obj {
        out.curves.write_obj(obj, args.obj_samples)?;
    }
    if let Some(bezier) = &args.bezier {
        out.curves.to_beziers().write_json(bezier)?;
    }
    let s = &out.stats;
    if args.json {
        let report = Report {
            points_file: args.points.display().to_string(),
            frame: args.frame.name(),
            output: args.output.display().to_string(),
            obj: args.obj.as_ref().map(|p| p.display().to_string()),
            bezier: args.bezier.as_ref().map(|p| p.display().to_string()),
            mode: if args.original { "original" } else { "default" },
            curves: out.curves.len(),
            stats: s,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if !quiet {
        println!(
            "{} curves ({}), {} junctions, {} closed chains from {} points in {:.2} s \
             (stage 1 {:.2} s, stage 2 {:.2} s, clean-up {:.2} s); {:.1} % of the points explained",
            out.curves.len(),
            s.counts(),
            s.junctions,
            s.closed_chains,
            s.points,
            s.seconds.total,
            s.seconds.stage1,
            s.seconds.stage2,
            s.seconds.cleanup,
            100.0 * s.explained_fraction
        );
        if s.hidden_creases > 0 {
            println!(
                "{} of the lines are hidden creases (a solid's edges that no point lies on)",
                s.hidden_creases
            );
        }
        println!("wrote {}", args.output.display());
        for extra in [&args.obj, &args.bezier].into_iter().flatten() {
            println!("wrote {}", extra.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(points: PathBuf, output: PathBuf) -> FitArgs {
        FitArgs {
            points,
            frame: Frame::World,
            output,
            obj: None,
            obj_samples: 64,
            bezier: None,
            json: true,
            original: false,
            seed: 0,
            spacing: None,
        }
    }

    #[test]
    fn malformed_ply_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let ply = dir.path().join("bad.ply");
        std::fs::write(
            &ply,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
             property double z\nend_header\n0 0 0\n1 2\n",
        )
        .unwrap();
        let out = dir.path().join("curves.json");
        let e = run(&args(ply.clone(), out.clone()), true).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("bad.ply"), "{msg}");
        assert!(
            msg.contains("bad.ply:9") && msg.contains("missing"),
            "{msg}"
        );
        assert!(!out.exists());
        let e = run(&args(dir.path().join("missing.ply"), out.clone()), true).unwrap_err();
        assert!(format!("{e:#}").contains("missing.ply"));
    }

    #[test]
    fn empty_and_tiny_clouds_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("curves.json");
        for (n, want) in [(0usize, "empty"), (5, "at least")] {
            let ply = dir.path().join(format!("n{n}.ply"));
            let mut text = format!(
                "ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\n\
                 property double y\nproperty double z\nend_header\n"
            );
            for i in 0..n {
                text.push_str(&format!("{} 0 0\n", i));
            }
            std::fs::write(&ply, text).unwrap();
            let e = run(&args(ply, out.clone()), true).unwrap_err();
            assert!(format!("{e:#}").contains(want), "{e:#}");
            assert!(!out.exists());
        }
    }

    #[test]
    fn fits_a_square_and_writes_json_and_obj() {
        let dir = tempfile::tempdir().unwrap();
        let ply = dir.path().join("square.ply");
        let mut pts = Vec::new();
        let corners = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            for i in 0..100 {
                let t = i as f64 / 100.0;
                pts.push(nalgebra::Point3::new(
                    a[0] + (b[0] - a[0]) * t,
                    a[1] + (b[1] - a[1]) * t,
                    0.5,
                ));
            }
        }
        let cloud = nef_cloud::PointCloud::new(pts);
        nef_cloud::write_ply(&ply, &cloud, Frame::World, nef_cloud::PlyEncoding::Ascii).unwrap();
        let out = dir.path().join("curves.json");
        let obj = dir.path().join("curves.obj");
        let mut a = args(ply, out.clone());
        a.obj = Some(obj.clone());
        run(&a, true).unwrap();
        let set = nef_curves::CurveSet::read_json(&out).unwrap();
        assert_eq!(set.len(), 4);
        let text = std::fs::read_to_string(&obj).unwrap();
        assert_eq!(text.lines().filter(|l| l.starts_with("l ")).count(), 4);
        // A spacing given twice the points' own (0.01) fits the same square.
        let coarse = dir.path().join("coarse.json");
        let mut a2 = args(a.points.clone(), coarse.clone());
        a2.spacing = Some(0.02);
        run(&a2, true).unwrap();
        assert_eq!(nef_curves::CurveSet::read_json(&coarse).unwrap().len(), 4);
        for bad in [0.0, -1.0, f64::NAN] {
            let none = dir.path().join("none.json");
            let mut a3 = args(a.points.clone(), none.clone());
            a3.spacing = Some(bad);
            let e = run(&a3, true).unwrap_err();
            assert!(format!("{e:#}").contains("--spacing"), "{e:#}");
            assert!(!none.exists());
        }
    }

    #[test]
    fn a_ring_of_points_is_a_circle_and_its_bezier_copy_has_cubics() {
        let dir = tempfile::tempdir().unwrap();
        let ply = dir.path().join("ring.ply");
        let pts: Vec<_> = (0..600)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / 600.0;
                nalgebra::Point3::new(0.5 + 0.3 * a.cos(), 0.5 + 0.3 * a.sin(), 0.5)
            })
            .collect();
        let cloud = nef_cloud::PointCloud::new(pts);
        nef_cloud::write_ply(&ply, &cloud, Frame::World, nef_cloud::PlyEncoding::Ascii).unwrap();
        let out = dir.path().join("curves.json");
        let bez = dir.path().join("curves.bezier.json");
        let mut a = args(ply, out.clone());
        a.bezier = Some(bez.clone());
        run(&a, true).unwrap();
        let set = nef_curves::CurveSet::read_json(&out).unwrap();
        let k = set.count_by_kind();
        assert_eq!((set.len(), k.circles), (1, 1), "{k}");
        let pieces = nef_curves::CurveSet::read_json(&bez).unwrap();
        assert_eq!(pieces.count_by_kind().cubics, 8);
    }
}
