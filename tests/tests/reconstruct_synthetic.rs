//! The whole pipeline on a small synthetic object: its curves come back within tolerance,
//! the output files parse back, and bad inputs leave nothing behind.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use nef_curves::CurveSet;
use nef_eval::{GroundTruth, Protocols, evaluate_curves};
use nef_pipeline::{PipelineError, ReconstructConfig, ReconstructReport, reconstruct};
use nef_synth::{RenderOptions, builtin_objects, generate};

/// A fast setting for small scenes: short training, a 128^3 extraction grid.
fn small_config() -> ReconstructConfig {
    let mut cfg = ReconstructConfig {
        resolution: None,
        previews: 1,
        preview_size: 128,
        ..ReconstructConfig::default()
    };
    cfg.train.steps = Some(400);
    cfg.train.batch_rays = 2048;
    cfg.train.upsample = vec![(0.3, 128)];
    cfg.train.chunks = 2;
    cfg.extract.resolution = 128;
    cfg
}

fn scene(dir: &Path, name: &str, size: u32, views: usize) -> std::path::PathBuf {
    let spec = builtin_objects()
        .into_iter()
        .find(|o| o.name == name)
        .expect("built-in object");
    generate(&spec, &RenderOptions::small(size, views), &dir.join(name))
        .unwrap()
        .dir
}

#[test]
fn reconstructs_a_box_and_its_outputs_parse_back() {
    let d = tempfile::tempdir().unwrap();
    let scene_dir = scene(d.path(), "box", 160, 24);
    let out = d.path().join("out");
    let cfg = ReconstructConfig {
        keep_field: true,
        ..small_config()
    };
    let report = reconstruct(&scene_dir, &out, &cfg, &mut |_| {}).unwrap();
    // Every file is there and parses.
    for f in [
        "curves.json",
        "curves.obj",
        "points.ply",
        "field.nef",
        "train.json",
        "report.json",
        "preview_view_0.png",
        "preview_curves_0.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let curves = CurveSet::read_json(out.join("curves.json")).unwrap();
    assert_eq!(curves.len(), report.counts.curves);
    let cloud = nef_cloud::read_ply(out.join("points.ply"), nef_cloud::Frame::World).unwrap();
    assert_eq!(cloud.len(), report.counts.points);
    // The report reads back typed, with the settings it ran with.
    let rep = ReconstructReport::read(out.join("report.json")).unwrap();
    assert_eq!(rep.version, nef_pipeline::REPORT_VERSION);
    assert!(rep.seconds.total > 0.0);
    assert_eq!(rep.counts, report.counts);
    assert_eq!(rep.settings.train, cfg.train);
    assert_eq!(rep.settings.fit, cfg.fit);
    assert_eq!(rep.training.steps, 400);
    // The renders have a transparent background, so the default detects edges on them.
    assert_eq!(rep.edge_maps, nef_data::EdgeOrigin::Detected);
    let (_, meta) = nef_field::AnyField::load(out.join("field.nef")).unwrap();
    assert_eq!(meta.step, 400);
    // No staging folder is left beside the output.
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty());

    // The box's 12 edges come back: scored against the exact GT curves.
    let gt =
        GroundTruth::from_curves(&CurveSet::read_json(scene_dir.join("gt/curves.json")).unwrap());
    let e = evaluate_curves(&curves, &gt, Protocols::Both);
    let strict = e.strict.unwrap();
    let nef = e.nef.unwrap();
    eprintln!(
        "box: {} curves, NEF CD {:.4} F {:.3}; strict acc {:.2} comp {:.2} F@0.01 {:.1} F@0.02 {:.1}",
        curves.len(),
        nef.chamfer,
        nef.fscore,
        strict.accuracy,
        strict.completeness,
        strict.fscore(0.01).unwrap(),
        strict.fscore(0.02).unwrap()
    );
    // Measured: 12 curves, CD 0.0071, F 0.999, acc 2.85, comp 3.36, F@0.01 99.3.
    assert!((12..=14).contains(&curves.len()), "{} curves", curves.len());
    assert!(nef.fscore > 0.98 && nef.chamfer < 0.01, "NEF {nef:?}");
    assert!(strict.fscore(0.01).unwrap() > 95.0);
    assert!(strict.accuracy < 5.0 && strict.completeness < 5.0);
    // The report carries the same metrics.
    assert!(report.metrics.is_some());
}

#[test]
fn bad_scenes_and_outputs_fail_cleanly() {
    let d = tempfile::tempdir().unwrap();
    // An empty folder is no scene.
    let empty = d.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = d.path().join("out");
    let e = reconstruct(&empty, &out, &small_config(), &mut |_| {}).unwrap_err();
    assert!(matches!(e, PipelineError::Data(_)), "{e}");
    assert!(!out.exists(), "nothing may be written for a failed run");
    // A missing folder.
    let e = reconstruct(&d.path().join("nope"), &out, &small_config(), &mut |_| {}).unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    // Fewer than 2 views.
    let one = scene(d.path(), "box", 32, 1);
    let e = reconstruct(&one, &out, &small_config(), &mut |_| {}).unwrap_err();
    assert!(e.to_string().contains("at least 2"), "{e}");
    assert!(!out.exists());
    // An output path that is a file cannot be written.
    let file = d.path().join("file");
    std::fs::write(&file, "x").unwrap();
    let e = reconstruct(&one, &file, &small_config(), &mut |_| {}).unwrap_err();
    assert!(matches!(e, PipelineError::Io(_)), "{e}");
    assert!(e.to_string().contains("file"), "{e}");
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "staging folders left: {leftovers:?}");
}
