//! The curve fitter on the original NEF's own point cloud of ABC object 00000006
//! (`nef-reference/points_voxel256.ply`, 10,044 points), scored with our evaluation against
//! `gt/`: our curves must beat the original's stage-2 curves fitted from the very same points
//! (NEF-REFERENCE.md, sections 4 and 5). Needs NEF_DATA; skipped with a notice otherwise.
//!
//! `ablation` (ignored) prints the numbers of docs/curve-fitting.md:
//! `NEF_DATA=/work/shared/data FIT_VARIANTS=default,default+nocl FIT_SEEDS=8 \
//!  cargo test -p nef-tests --test e2e fit_reference::ablation -- --ignored --nocapture`

use crate::common;

use std::path::Path;

use nalgebra::Point3;
use nef_cloud::Frame;
use nef_curves::{
    FitConfig, LineInit, SampleCount, Stage1Config, Stage2Config, ThinningConfig, fit,
};
use nef_eval::{Evaluation, GroundTruth, Protocols, evaluate_curves, load_ground_truth};

fn reference_cloud(dir: &Path, frame: Frame) -> Vec<Point3<f64>> {
    nef_cloud::read_ply(dir.join("nef-reference/points_voxel256.ply"), frame)
        .expect("the reference cloud reads")
        .points
}

fn line(label: &str, e: &Evaluation, curves: usize, seconds: f64) -> String {
    let n = e.nef.as_ref().expect("NEF protocol");
    let s = e.strict.as_ref().expect("strict protocol");
    format!(
        "{label:<44} {curves:>3} curves {seconds:>6.2} s | CD {:.6} P {:.4} R {:.4} F {:.4} IoU {:.4} \
         | acc {:.3} comp {:.3} F {:.2}/{:.2}/{:.2}",
        n.chamfer,
        n.precision,
        n.recall,
        n.fscore,
        n.iou,
        s.accuracy,
        s.completeness,
        s.fscore(0.005).unwrap_or(f64::NAN),
        s.fscore(0.01).unwrap_or(f64::NAN),
        s.fscore(0.02).unwrap_or(f64::NAN),
    )
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn fits_the_reference_cloud_better_than_the_original() {
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let gt = load_ground_truth(dir.join("gt"), None).expect("ground truth loads");
    for frame in [Frame::NefVoxel256, Frame::NefVoxel256Exact] {
        let points = reference_cloud(&dir, frame);
        assert_eq!(points.len(), 10_044);
        let out = fit(&points, &FitConfig::default()).expect("the fit succeeds");
        out.curves.validate().expect("valid curves");
        let e = evaluate_curves(&out.curves, &gt, Protocols::Both);
        println!(
            "{}",
            line(
                &format!("default, points read as {frame}"),
                &e,
                out.curves.len(),
                out.stats.seconds.total
            )
        );
        if frame != Frame::NefVoxel256 {
            continue; // reported; the original was scored in its own map
        }
        // The original's stage-2 curves: CD 0.018396, F 0.9961, accuracy 8.299,
        // completeness 8.453, F@0.01 65.88 (NEF-REFERENCE.md, section 5).
        let n = e.nef.expect("NEF protocol");
        let s = e.strict.expect("strict protocol");
        assert!(n.chamfer < 0.018396, "CD {}", n.chamfer);
        assert!(n.fscore >= 0.9961, "F {}", n.fscore);
        assert!(s.accuracy < 8.299, "accuracy {}", s.accuracy);
        assert!(s.completeness < 8.453, "completeness {}", s.completeness);
        let f01 = s.fscore(0.01).expect("F at 0.01");
        assert!(f01 > 65.883, "F@0.01 {f01}");
        assert!(out.stats.explained_fraction > 0.99);
    }
}

/// A named variation of the default settings, `+`-separated (see the match).
fn variant(name: &str) -> FitConfig {
    let mut c = FitConfig::default();
    let ransac = |c: &mut FitConfig, f: &dyn Fn(&mut f64, &mut f64)| {
        if let LineInit::Ransac {
            ref mut inlier_distance,
            ref mut min_core,
            ..
        } = c.stage1.init
        {
            f(inlier_distance, min_core);
        }
    };
    for part in name.split('+') {
        let value = |prefix: &str| -> f64 {
            part[prefix.len()..]
                .parse()
                .unwrap_or_else(|_| panic!("bad number in {part}"))
        };
        fn cl(c: &mut FitConfig) -> &mut nef_curves::CleanupConfig {
            c.cleanup.get_or_insert_with(Default::default)
        }
        match part {
            "default" => {}
            "original" => c = FitConfig::original(),
            // Stage 1 and 2 of the original, with our clean-up or without.
            "s1orig" => c.stage1 = Stage1Config::original(),
            "s2orig" => c.stage2 = Stage2Config::original(),
            "nocl" => c.cleanup = None,
            "thin" => {
                c.thinning = Some(ThinningConfig {
                    radius: 3.0,
                    iterations: 2,
                })
            }
            "nosplit" => cl(&mut c).corner_angle = None,
            "notrim" => cl(&mut c).trim_overlap = None,
            "nomerge" => cl(&mut c).merge_tolerance = None,
            "noline" => cl(&mut c).line_tolerance = None,
            "nojoin" => cl(&mut c).join_reach = 0.0,
            "norefine" => cl(&mut c).refine_steps = 0,
            "noavg" => c.stage2.target_cell = None,
            "nocore" => ransac(&mut c, &|_, m| *m = 0.0),
            "fix100" => c.stage2.samples = SampleCount::Fixed(100),
            p if p.starts_with("seed") => c.seed = value("seed") as u64,
            p if p.starts_with("steps") => c.stage2.steps = value("steps") as usize,
            p if p.starts_with("flr") => c.stage2.final_lr = value("flr"),
            p if p.starts_with("er") => c.stage2.endpoint_radius = value("er"),
            p if p.starts_with("tc") => c.stage2.target_cell = Some(value("tc")),
            p if p.starts_with("trunc") => c.stage2.truncate = Some(value("trunc")),
            p if p.starts_with("inl") => ransac(&mut c, &|d, _| *d = value("inl")),
            p if p.starts_with("del") => c.stage1.delete_radius = value("del"),
            p if p.starts_with("polish") => c.stage1.steps = value("polish") as usize,
            p if p.starts_with("td") => cl(&mut c).trim_distance = value("td"),
            p if p.starts_with("trim") => cl(&mut c).trim_overlap = Some(value("trim")),
            p if p.starts_with("mt") => cl(&mut c).merge_tolerance = Some(value("mt")),
            p if p.starts_with("rn") => cl(&mut c).refine_noise = value("rn"),
            p if p.starts_with("sig") => c.stage2.noise_sigma = value("sig"),
            p if p.starts_with("rs") => cl(&mut c).refine_steps = value("rs") as usize,
            p if p.starts_with("jr") => cl(&mut c).junction_radius = value("jr"),
            other => panic!("unknown variant part {other}"),
        }
    }
    c
}

/// The ablation table: every variant in FIT_VARIANTS (comma-separated), each over FIT_SEEDS
/// seeds (default 1), on the points read in FIT_FRAMES (`biased`, `exact` or `both`).
#[test]
#[ignore = "prints the ablation table of docs/curve-fitting.md (minutes)"]
fn ablation() {
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let gt: GroundTruth = load_ground_truth(dir.join("gt"), None).expect("ground truth loads");
    let variants = std::env::var("FIT_VARIANTS").unwrap_or_else(|_| "default".into());
    let seeds: u64 = std::env::var("FIT_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let frames = match std::env::var("FIT_FRAMES").as_deref() {
        Ok("exact") => vec![Frame::NefVoxel256Exact],
        Ok("both") => vec![Frame::NefVoxel256, Frame::NefVoxel256Exact],
        _ => vec![Frame::NefVoxel256],
    };
    for frame in frames {
        let points = reference_cloud(&dir, frame);
        for v in variants.split(',') {
            let mut rows = Vec::new();
            for k in 0..seeds {
                let mut cfg = variant(v);
                cfg.seed += k;
                let out = fit(&points, &cfg).expect("the fit succeeds");
                let e = evaluate_curves(&out.curves, &gt, Protocols::Both);
                let label = format!("{v} seed {} {frame}", cfg.seed);
                println!(
                    "{}",
                    line(&label, &e, out.curves.len(), out.stats.seconds.total)
                );
                let (n, s) = (e.nef.expect("nef"), e.strict.expect("strict"));
                rows.push([
                    n.chamfer,
                    n.fscore,
                    s.accuracy,
                    s.completeness,
                    s.fscore(0.005).unwrap_or(f64::NAN),
                    s.fscore(0.01).unwrap_or(f64::NAN),
                    s.fscore(0.02).unwrap_or(f64::NAN),
                    out.curves.len() as f64,
                ]);
            }
            if seeds > 1 {
                let mean = |k: usize| rows.iter().map(|r| r[k]).sum::<f64>() / rows.len() as f64;
                let worst = |k: usize, high: bool| {
                    rows.iter().map(|r| r[k]).fold(
                        if high { f64::MIN } else { f64::MAX },
                        |a, b| {
                            if high { a.max(b) } else { a.min(b) }
                        },
                    )
                };
                println!(
                    "MEAN (worst) of {seeds} seeds, {v} {frame}: CD {:.6} ({:.6}) F {:.4} ({:.4}) \
                     acc {:.3} ({:.3}) comp {:.3} ({:.3}) F {:.2}/{:.2} ({:.2})/{:.2} curves {:.1}",
                    mean(0),
                    worst(0, true),
                    mean(1),
                    worst(1, false),
                    mean(2),
                    worst(2, true),
                    mean(3),
                    worst(3, true),
                    mean(4),
                    mean(5),
                    worst(5, false),
                    mean(6),
                    mean(7)
                );
            }
        }
    }
}
