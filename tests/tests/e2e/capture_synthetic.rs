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

/// Edges from geometry on opaque photographs (`--geometry-edges merge`): a radiance field
/// trained on them first gives every view an object mask (its opacity) whose coverage is
/// the box's, so the view-consistency test runs without masks in the capture, and its depth
/// and normal edges join the photograph edges.
#[test]
fn geometric_edge_maps_give_photographs_masks_and_edges() {
    let d = tempfile::tempdir().unwrap();
    let scene = box_scene(d.path());
    let opts = CaptureOptions {
        layout: nef_synth::CaptureLayout::ColmapText,
        ..CaptureOptions::default()
    };
    let capture = d.path().join("capture");
    write_capture(&scene, &capture, &opts).unwrap();
    let mut cfg = crate::reconstruct_synthetic::small_config();
    cfg.geometry_edges = Some(nef_pipeline::GeometryEdges {
        resolution: 65,
        steps: 600,
        ..nef_pipeline::GeometryEdges::default()
    });
    let out = d.path().join("out");
    let report = reconstruct(&capture, &out, &cfg, &mut |_| {}).unwrap();
    let g = report
        .geometry_edges
        .as_ref()
        .expect("the geometric edge maps ran");
    eprintln!("{g:?}");
    assert_eq!(g.masked_views, 24);
    // The field's surface covers what the box covers in the renders' alpha (haze would add
    // to it, holes take from it).
    let renders = nef_data::load_scene(
        &scene.dir,
        &nef_data::LoadOptions {
            resolution: None,
            load_alpha: true,
            ..nef_data::LoadOptions::default()
        },
    )
    .unwrap();
    let (covered, pixels) = renders.views.iter().fold((0, 0), |(c, n), v| {
        let a = v.alpha.as_ref().expect("renders have alpha");
        (
            c + a.data.iter().filter(|&&x| x > 0.5).count(),
            n + a.data.len(),
        )
    });
    let coverage = covered as f64 / pixels as f64;
    assert!(
        (g.surface_fraction - coverage).abs() < 0.25 * coverage,
        "surface {} against the renders' {coverage}",
        g.surface_fraction
    );
    assert!(g.edge_fraction > 0.002 && g.edge_fraction < 0.05, "{g:?}");
    assert!(g.train_psnr > 22.0, "{g:?}");
    assert!(
        report.edge_reason.contains("radiance field"),
        "{}",
        report.edge_reason
    );
    let vc = report
        .view_consistency
        .as_ref()
        .expect("the field's masks reach the view-consistency test");
    assert_eq!(vc.masked_views, 24);
    let normals = image::open(out.join("geometry_normals_0.png")).unwrap();
    assert_eq!(normals.width(), 3 * 160);
    // The field's density-gradient edges, in the capture's frame: on the box's surface,
    // inside the region of interest.
    let density = report
        .density_edges
        .as_ref()
        .expect("the density-gradient edges ran");
    assert!(density.world && density.frame.is_none(), "{density:?}");
    let surface =
        nef_cloud::read_ply(out.join("density_points.ply"), nef_cloud::Frame::World).unwrap();
    let roi = report.capture.as_ref().expect("a capture").roi;
    let margin = 0.1 * roi.extent().norm();
    assert!(surface.len() > 100, "{} surface points", surface.len());
    for p in &surface.points {
        assert!(
            (0..3).all(|a| p[a] > roi.min[a] - margin && p[a] < roi.max[a] + margin),
            "{p:?} outside {roi:?}"
        );
    }
    assert!(out.join("density_creases.ply").is_file());
    if density.curves > 0 {
        let beziers = CurveSet::read_json(out.join("density_curves.bezier.json")).unwrap();
        assert!(!beziers.is_empty());
    }
    // The geometric edges do not help yet (docs/benchmarks.md): the curves exist and are
    // printed, but only the path's own outputs are checked here.
    let curves = CurveSet::read_json(out.join("curves.json")).unwrap();
    assert!(!curves.is_empty());
    eprintln!(
        "box capture, geometric edges: {} curves, report {:?}",
        curves.len(),
        report
            .metrics
            .as_ref()
            .and_then(|m| m.nef.as_ref())
            .map(|n| n.fscore)
    );
}
