//! The whole pipeline on a small synthetic object: its curves come back within tolerance,
//! the output files parse back, and bad inputs leave nothing behind.

use std::path::Path;

use nef_curves::CurveSet;
use nef_eval::{GroundTruth, Protocols, evaluate_curves};
use nef_pipeline::{PipelineError, ReconstructConfig, ReconstructReport, reconstruct};
use nef_synth::{RenderOptions, builtin_objects, generate};

/// A fast setting for small scenes: short training, a 128^3 extraction grid.
pub(crate) fn small_config() -> ReconstructConfig {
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
    // Data from the wild: one render cut short, one edge map of random bytes. Both views
    // are skipped and listed; the other 22 reconstruct the box.
    let render = scene_dir.join("train_img/5_colors.png");
    let bytes = std::fs::read(&render).unwrap();
    std::fs::write(&render, &bytes[..bytes.len() / 3]).unwrap();
    let noise: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 11) as u8)
        .collect();
    std::fs::write(scene_dir.join("train/9_colors.png"), noise).unwrap();
    let out = d.path().join("out");
    let cfg = ReconstructConfig {
        keep_field: true,
        ..small_config()
    };
    let report = reconstruct(&scene_dir, &out, &cfg, &mut |_| {}).unwrap();
    // Every file is there and parses.
    for f in [
        "curves.json",
        "curves.bezier.json",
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
    // The Bezier copy: only lines and cubics, the arcs and circles cut into pieces.
    let bez = CurveSet::read_json(out.join("curves.bezier.json")).unwrap();
    assert_eq!(bez, curves.to_beziers());
    let c = &report.counts;
    assert!(bez.len() >= c.lines + c.cubics + 8 * c.circles + c.arcs);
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
    // Both views are skipped: the truncated render, and the view whose edge-map file is
    // damaged (its edges are detected on its render, but its files are suspect).
    let skipped: Vec<&str> = rep.skipped_views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(skipped, ["5_colors", "9_colors"], "{:?}", rep.skipped_views);
    assert!(
        rep.skipped_views[0]
            .reason
            .contains("train_img/5_colors.png")
    );
    assert!(rep.skipped_views[1].reason.contains("train/9_colors.png"));
    assert_eq!(rep.counts.views, 22);
    assert_eq!(rep.metrics_reason, None);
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
    assert!(e.to_string().contains("2 needed"), "{e}");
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

/// A run stopped during training (here by a panic in the progress callback, as a kill would
/// stop it) resumes from its last saved state and ends with the curves of a run that was
/// never stopped, bit for bit.
#[test]
fn a_stopped_run_resumes_to_the_same_curves() {
    let d = tempfile::tempdir().unwrap();
    let scene_dir = scene(d.path(), "l-bracket", 128, 20);
    let mut cfg = small_config();
    cfg.train.steps = Some(180);
    cfg.train.state_every_seconds = 0.2;
    cfg.evaluate = false;
    cfg.previews = 0;
    // Into folders that do not exist yet, as `nef demo`'s `out/demo` on a fresh clone.
    let whole = d.path().join("runs/new/whole");
    let a = reconstruct(&scene_dir, &whole, &cfg, &mut |_| {}).unwrap();
    assert!(!a.resumed);
    // 180 steps (not 240: 44 s instead of 57 s alone) still give curves to compare (21);
    // 120 give no points above the threshold.
    assert!(a.counts.curves > 0, "{:?}", a.counts);
    let out = d.path().join("out");
    let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let _ = reconstruct(&scene_dir, &out, &cfg, &mut |p| {
            assert!(
                !(p.stage == nef_pipeline::Stage::Train && p.fraction > 0.6),
                "stopped"
            );
        });
    }));
    assert!(stopped.is_err());
    assert!(!out.exists(), "a stopped run leaves no output folder");
    let staged = d.path().join(".out.partial");
    assert!(staged.join(".train-state").is_file());
    let resumed = ReconstructConfig {
        resume: true,
        ..cfg.clone()
    };
    let b = reconstruct(&scene_dir, &out, &resumed, &mut |_| {}).unwrap();
    assert!(b.resumed);
    assert!(b.training.steps == 180 && !staged.exists());
    assert_eq!(
        std::fs::read(whole.join("curves.json")).unwrap(),
        std::fs::read(out.join("curves.json")).unwrap()
    );
    assert_eq!(
        std::fs::read(whole.join("points.ply")).unwrap(),
        std::fs::read(out.join("points.ply")).unwrap()
    );
    // Resuming with other settings is refused, naming the state.
    let mut other = resumed.clone();
    other.train.seed = 7;
    let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let _ = reconstruct(&scene_dir, &out, &cfg, &mut |p| {
            assert!(!(p.stage == nef_pipeline::Stage::Train && p.fraction > 0.3));
        });
    }));
    assert!(stopped.is_err());
    let e = reconstruct(&scene_dir, &out, &other, &mut |_| {}).unwrap_err();
    assert!(e.to_string().contains("another run"), "{e}");
}
