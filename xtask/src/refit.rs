//! `cargo xtask refit`: the fitter alone, with several seeds, on the points that an eval
//! run extracted (`cargo xtask eval --out DIR` leaves `DIR/SCENE/points.ply`).
//!
//! The fitter's structure decisions flip with its seed: on ABC object 00000006 the default
//! settings give F@0.005 between 94.3 and 95.9 over seeds 0 to 2. A change to the fitter is
//! only measured when its effect is compared with that spread, so this task prints each
//! scene's mean over the seeds and the range of F@0.005.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use nef_cloud::Frame;
use nef_curves::FitConfig;
use nef_eval::Protocols;
use nef_pipeline::ReconstructReport;
use serde::{Deserialize, Serialize};

use crate::calib::Calibration;

/// Version of `refit.json`.
const VERSION: u32 = 1;

/// One fit's scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunScore {
    pub seed: u64,
    /// NEF protocol F at 0.02.
    pub nef_f: f64,
    /// Strict protocol accuracy and completeness (x1000) and F@0.005 (percent).
    pub accuracy: f64,
    pub completeness: f64,
    pub f_005: f64,
    /// Wireframe curve and junction recall (absent without GT curves).
    pub curve_recall: Option<f64>,
    pub junction_recall: Option<f64>,
    pub curves: usize,
    /// Fit time in seconds.
    pub seconds: f64,
}

/// One scene's fits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRuns {
    pub name: String,
    pub points: usize,
    pub runs: Vec<RunScore>,
}

/// `refit.json`.
#[derive(Debug, Serialize, Deserialize)]
pub struct RefitResults {
    pub version: u32,
    pub from: PathBuf,
    pub seeds: Vec<u64>,
    pub calibration_before: String,
    pub calibration_after: String,
    pub scenes: Vec<SceneRuns>,
}

/// Mean, smallest and largest value of `f` over `runs` (None when no run has it).
fn spread(runs: &[RunScore], f: impl Fn(&RunScore) -> Option<f64>) -> Option<(f64, f64, f64)> {
    let v: Vec<f64> = runs.iter().filter_map(f).collect();
    if v.is_empty() {
        return None;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((mean, lo, hi))
}

fn mean_of(runs: &[RunScore], f: impl Fn(&RunScore) -> Option<f64>) -> Option<f64> {
    spread(runs, f).map(|s| s.0)
}

fn cell(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.decimals$}"))
}

/// The table: one row per scene (means over the seeds, F@0.005's range), then the means
/// of the synthetic scenes.
fn table(scenes: &[SceneRuns]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| scene | NEF F | acc | comp | F@.005 mean (min - max) | cR | jR | fit s |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for sc in scenes {
        let r = &sc.runs;
        let f5 = spread(r, |x| Some(x.f_005)).map_or_else(
            || "-".into(),
            |(m, a, b)| format!("{m:.2} ({a:.2} - {b:.2})"),
        );
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            sc.name,
            cell(mean_of(r, |x| Some(x.nef_f)), 4),
            cell(mean_of(r, |x| Some(x.accuracy)), 2),
            cell(mean_of(r, |x| Some(x.completeness)), 2),
            f5,
            cell(mean_of(r, |x| x.curve_recall), 2),
            cell(mean_of(r, |x| x.junction_recall), 2),
            cell(mean_of(r, |x| Some(x.seconds)), 2),
        );
    }
    let syn: Vec<&SceneRuns> = scenes
        .iter()
        .filter(|s| s.name.starts_with("synthetic"))
        .collect();
    if !syn.is_empty() {
        let m = |f: &dyn Fn(&RunScore) -> Option<f64>| {
            let v: Vec<f64> = syn.iter().filter_map(|s| mean_of(&s.runs, f)).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let _ = writeln!(
            s,
            "| synthetic mean ({}) | {} | {} | {} | {} | {} | {} | {} |",
            syn.len(),
            cell(m(&|x| Some(x.nef_f)), 4),
            cell(m(&|x| Some(x.accuracy)), 2),
            cell(m(&|x| Some(x.completeness)), 2),
            cell(m(&|x| Some(x.f_005)), 2),
            cell(m(&|x| x.curve_recall), 3),
            cell(m(&|x| x.junction_recall), 3),
            cell(m(&|x| Some(x.seconds)), 2),
        );
    }
    s
}

/// Fits one scene's points once per seed and scores each fit.
fn refit_scene(dir: &Path, seeds: &[u64]) -> Result<SceneRuns> {
    let report = ReconstructReport::read(dir.join("report.json"))?;
    let gt_dir = report.scene.join("gt");
    let gt = nef_eval::load_ground_truth(&gt_dir, None)
        .with_context(|| format!("loading the ground truth of {}", report.scene.display()))?;
    let points_path = dir.join("points.ply");
    let points = nef_cloud::read_ply(&points_path, Frame::World)
        .with_context(|| format!("reading {}", points_path.display()))?
        .points;
    let mut runs = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let cfg = FitConfig {
            seed,
            ..FitConfig::default()
        };
        let t0 = Instant::now();
        let out = nef_curves::fit(&points, &cfg)
            .with_context(|| format!("fitting {} with seed {seed}", points_path.display()))?;
        let seconds = t0.elapsed().as_secs_f64();
        let e = nef_eval::evaluate_curves(&out.curves, &gt, Protocols::Both);
        let (Some(nef), Some(strict)) = (e.nef, e.strict) else {
            anyhow::bail!("{}: the evaluation gave no scores", dir.display());
        };
        runs.push(RunScore {
            seed,
            nef_f: nef.fscore,
            accuracy: strict.accuracy,
            completeness: strict.completeness,
            f_005: strict.fscore(0.005).unwrap_or(f64::NAN),
            curve_recall: e.topology.as_ref().map(|t| t.curve_recall),
            junction_recall: e.topology.as_ref().map(|t| t.junction_recall),
            curves: out.curves.len(),
            seconds,
        });
    }
    Ok(SceneRuns {
        name: dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        points: points.len(),
        runs,
    })
}

pub fn run(from: &Path, seeds: &[u64], filter: Option<&str>, out: Option<&Path>) -> Result<()> {
    let before = Calibration::measure();
    eprintln!("xtask refit: {}", before.line());
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(from)
        .with_context(|| format!("listing {}", from.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("points.ply").is_file() && p.join("report.json").is_file())
        .filter(|p| {
            filter.is_none_or(|f| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().contains(f))
            })
        })
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        anyhow::bail!(
            "{} holds no scene folders with points.ply and report.json (run `cargo xtask eval --out {}` first)",
            from.display(),
            from.display()
        );
    }
    let mut scenes = Vec::new();
    for d in &dirs {
        match refit_scene(d, seeds) {
            Ok(s) => {
                eprintln!(
                    "xtask refit: {}: F@0.005 {}",
                    s.name,
                    s.runs
                        .iter()
                        .map(|r| format!("{:.2}", r.f_005))
                        .collect::<Vec<_>>()
                        .join(" / ")
                );
                scenes.push(s);
            }
            // A scene without ground truth (or with a broken file) is skipped, not fatal.
            Err(e) => eprintln!("xtask refit: skipping {}: {e:#}", d.display()),
        }
    }
    let after = Calibration::measure();
    eprintln!("xtask refit: {}", after.line());
    print!("{}", table(&scenes));
    let results = RefitResults {
        version: VERSION,
        from: from.to_path_buf(),
        seeds: seeds.to_vec(),
        calibration_before: before.line(),
        calibration_after: after.line(),
        scenes,
    };
    let path = out.map_or_else(|| from.join("refit.json"), Path::to_path_buf);
    nef_io::write_atomic(&path, |w| {
        serde_json::to_writer_pretty(w, &results).map_err(std::io::Error::from)
    })?;
    eprintln!("xtask refit: wrote {}", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_score(seed: u64, f5: f64, cr: Option<f64>) -> RunScore {
        RunScore {
            seed,
            nef_f: 0.9 + 0.01 * seed as f64,
            accuracy: 1.0,
            completeness: 2.0,
            f_005: f5,
            curve_recall: cr,
            junction_recall: None,
            curves: 10,
            seconds: 1.0,
        }
    }

    #[test]
    fn spread_gives_mean_and_range_and_skips_missing_values() {
        let runs = [
            run_score(0, 95.0, Some(1.0)),
            run_score(1, 93.0, None),
            run_score(2, 94.0, Some(0.5)),
        ];
        assert_eq!(spread(&runs, |r| Some(r.f_005)), Some((94.0, 93.0, 95.0)));
        assert_eq!(mean_of(&runs, |r| r.curve_recall), Some(0.75));
        assert_eq!(mean_of(&runs, |r| r.junction_recall), None);
    }

    #[test]
    fn the_table_has_a_row_per_scene_and_the_synthetic_mean() {
        let scenes = vec![
            SceneRuns {
                name: "abc-00000006".into(),
                points: 100,
                runs: vec![run_score(0, 96.0, None), run_score(1, 94.0, None)],
            },
            SceneRuns {
                name: "synthetic-cube".into(),
                points: 100,
                runs: vec![run_score(0, 99.0, Some(1.0))],
            },
            SceneRuns {
                name: "synthetic-cone".into(),
                points: 100,
                runs: vec![run_score(0, 81.0, Some(0.5))],
            },
        ];
        let t = table(&scenes);
        assert!(
            t.contains(
                "| abc-00000006 | 0.9050 | 1.00 | 2.00 | 95.00 (94.00 - 96.00) | - | - | 1.00 |"
            ),
            "{t}"
        );
        assert!(
            t.contains("| synthetic mean (2) | 0.9000 | 1.00 | 2.00 | 90.00 | 0.750 | - | 1.00 |"),
            "{t}"
        );
        assert_eq!(t.lines().count(), 2 + 3 + 1);
    }
}
