//! Trains the default (voxel) field on ABC object 00000006 and checks that its threshold-0.7
//! points beat the original NEF's shipped point cloud under both protocols
//! (NEF-REFERENCE.md section 5: CD 0.021772, F 0.879; strict accuracy 13.01, completeness
//! 4.45, F@0.01 52.6). Needs NEF_DATA.
//!
//! A step budget rather than wall time, so the test does the same work in the test profile
//! as in release (the step count is about 60 s of release training on 2 cores).

use crate::common;

use nef_data::{LoadOptions, load_scene};
use nef_eval::{Protocols, evaluate_points, load_ground_truth};
use nef_field::FieldKind;
use nef_points::{ExtractConfig, Method, extract};
use nef_render::{TrainConfig, field_for_scene, train};

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn voxel_field_beats_the_reference_point_cloud() {
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let opts = LoadOptions {
        resolution: Some(400),
        ..LoadOptions::default()
    };
    let scene = load_scene(&dir, &opts).unwrap();
    let mut field = field_for_scene(FieldKind::Voxel, &scene, 0).unwrap();
    // Two fixed work chunks: the same losses and points on any machine (this is what the
    // default gives on a 2-core machine).
    let config = TrainConfig {
        chunks: 2,
        ..TrainConfig::voxel()
    };
    let report = train(&scene, &mut field, &config, |_| {}).unwrap().report;
    eprintln!(
        "trained {} steps in {:.1} s ({:.0} rays/s), final loss {:?}",
        report.steps,
        report.seconds,
        report.rays_per_second,
        report.final_loss()
    );
    // Plain threshold-0.7 extraction on a 256 grid over the scene bounds (voxel centres).
    let cfg = ExtractConfig {
        refine: None,
        thin: 0.0,
        ..ExtractConfig::with_method(Method::Threshold)
    };
    let points = extract(&field, &scene.bounds, &cfg, None)
        .unwrap()
        .cloud
        .points;
    let gt = load_ground_truth(dir.join("gt"), None).unwrap();
    let eval = evaluate_points(&points, &gt, Protocols::Both);
    let nef = eval.nef.unwrap();
    let strict = eval.strict.unwrap();
    let f01 = strict.fscore(0.01).unwrap();
    eprintln!(
        "{} points: NEF CD {:.5} F {:.4}; strict acc {:.2} comp {:.2} F@0.01 {:.1}",
        points.len(),
        nef.chamfer,
        nef.fscore,
        strict.accuracy,
        strict.completeness,
        f01
    );
    assert!(nef.chamfer < 0.0218, "NEF CD {}", nef.chamfer);
    assert!(nef.fscore > 0.879, "NEF F {}", nef.fscore);
    assert!(
        strict.accuracy < 13.0,
        "strict accuracy {}",
        strict.accuracy
    );
    assert!(
        strict.completeness < 4.45,
        "strict completeness {}",
        strict.completeness
    );
    assert!(f01 > 52.6, "strict F@0.01 {f01}");
}
