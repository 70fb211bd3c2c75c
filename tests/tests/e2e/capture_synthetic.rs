//! A photo capture end to end: a nef-synth object as opaque photographs through a lens, a
//! COLMAP model in a world frame of its own; the curves come back in that frame.

use std::path::Path;

use nef_curves::CurveSet;
use nef_data::colmap::Distortion;
use nef_eval::{GroundTruth, Protocols, evaluate_curves};
use nef_pipeline::{ReconstructReport, reconstruct};
use nef_synth::{
    CaptureOptions, GeneratedScene, RenderOptions, builtin_objects, generate, write_capture,
};

/// The suite's box at 160 px from 24 views.
fn box_scene(dir: &Path) -> GeneratedScene {
    let spec = builtin_objects()
        .into_iter()
        .find(|o| o.name == "box")
        .unwrap();
    generate(&spec, &RenderOptions::small(160, 24), &dir.join("box")).unwrap()
}

/// The curves in `out`, mapped back from the capture's frame into the object's, score as
/// from renders.
fn assert_box_scores(label: &str, out: &Path, opts: &CaptureOptions, scene: &GeneratedScene) {
    let curves = CurveSet::read_json(out.join("curves.json")).unwrap();
    let back = opts.to_capture.inverse();
    let world = curves.map_points(|p| back.apply(p));
    let gt = GroundTruth::from_curves(&scene.object.curves);
    let e = evaluate_curves(&world, &gt, Protocols::Both);
    let (nef, strict) = (e.nef.unwrap(), e.strict.unwrap());
    eprintln!(
        "{label}: {} curves, NEF CD {:.4} F {:.3}; strict acc {:.2} comp {:.2} F@0.01 {:.1}",
        curves.len(),
        nef.chamfer,
        nef.fscore,
        strict.accuracy,
        strict.completeness,
        strict.fscore(0.01).unwrap()
    );
    assert!(nef.fscore > 0.95, "NEF {nef:?}");
    assert!(strict.fscore(0.01).unwrap() > 85.0);
}

#[test]
fn a_colmap_capture_of_photographs_reconstructs_in_its_own_frame() {
    let d = tempfile::tempdir().unwrap();
    let scene = box_scene(d.path());
    let opts = CaptureOptions {
        layout: nef_synth::CaptureLayout::ColmapBinary,
        distortion: Some(Distortion {
            k1: -0.05,
            k2: 0.0,
            p1: 2e-4,
            p2: 0.0,
        }),
        ..CaptureOptions::default()
    };
    let capture = d.path().join("capture");
    write_capture(&scene, &capture, &opts).unwrap();
    let cfg = crate::reconstruct_synthetic::small_config();
    let out = d.path().join("out");
    let report = reconstruct(&capture, &out, &cfg, &mut |_| {}).unwrap();
    assert_eq!(report.edge_maps, nef_data::EdgeOrigin::DetectedPhoto);
    let frame = report.capture.expect("a capture frame");
    assert_eq!(frame.roi_source, nef_data::RoiSource::EdgeHull);
    // The report's metrics are against gt/curves.json, written in the capture's frame.
    assert!(report.metrics.is_some(), "{:?}", report.metrics_reason);
    let rep = ReconstructReport::read(out.join("report.json")).unwrap();
    assert_eq!(rep.capture, Some(frame));
    // The curves over the photographs, as over the edge maps.
    if cfg.previews > 0 {
        let photo = image::open(out.join("preview_photo_0.png"))
            .unwrap()
            .to_rgb8();
        let view = image::open(out.join("preview_view_0.png"))
            .unwrap()
            .to_rgb8();
        assert_eq!(photo.dimensions(), view.dimensions());
        assert_ne!(photo.as_raw(), view.as_raw());
    }
    // Back in the object's own frame the box's edges score as from renders.
    assert_box_scores("box capture", &out, &opts, &scene);
    // The points are in the capture's frame too.
    let cloud = nef_cloud::read_ply(out.join("points.ply"), nef_cloud::Frame::World).unwrap();
    let grow = 0.1 * (frame.roi.max - frame.roi.min).max();
    assert!(
        cloud
            .points
            .iter()
            .all(|p| (0..3)
                .all(|a| p[a] > frame.roi.min[a] - grow && p[a] < frame.roi.max[a] + grow))
    );
}

/// A NeuS/IDR capture (`cameras.npz`, `image/`, `mask/`): the masks become the views' alpha,
/// so the photographs' edges are the object's alone and the view-consistency test runs;
/// the curves come back in `world_mat`'s frame.
#[test]
fn a_neus_capture_with_masks_reconstructs_in_its_own_frame() {
    let d = tempfile::tempdir().unwrap();
    let scene = box_scene(d.path());
    let opts = CaptureOptions {
        layout: nef_synth::CaptureLayout::Neus,
        ..CaptureOptions::default()
    };
    let capture = d.path().join("capture");
    write_capture(&scene, &capture, &opts).unwrap();
    let cfg = crate::reconstruct_synthetic::small_config();
    let out = d.path().join("out");
    let report = reconstruct(&capture, &out, &cfg, &mut |_| {}).unwrap();
    assert_eq!(report.edge_maps, nef_data::EdgeOrigin::DetectedPhoto);
    assert!(
        report.edge_reason.contains("object masks"),
        "{}",
        report.edge_reason
    );
    assert!(report.capture.is_some());
    let vc = report
        .view_consistency
        .as_ref()
        .expect("the masks reach the test");
    assert_eq!(vc.masked_views, 24);
    assert_box_scores("box NeuS capture", &out, &opts, &scene);
}
