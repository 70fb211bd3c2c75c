//! `nef eval` reproduces the reference scores of the original NEF's shipped outputs on ABC
//! object 00000006 (NEF-REFERENCE.md, section 5). Needs NEF_DATA.

use crate::common;

use common::{abc_object, close};
use nef_cloud::Frame;
use nef_curves::CurveSet;
use nef_eval::{GroundTruth, Protocols, evaluate_curves, evaluate_points, load_ground_truth};

fn ground_truth(dir: &std::path::Path) -> GroundTruth {
    load_ground_truth(dir.join("gt"), None).expect("ground truth loads")
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn stage2_cubics_match_the_reference() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let gt = ground_truth(&dir);
    assert_eq!(gt.nef.len(), 1014);
    let set = CurveSet::read_nef_record(
        dir.join("nef-reference/curves_stage2_cubic.json"),
        Frame::NefVoxel256,
    )
    .unwrap();
    let e = evaluate_curves(&set, &gt, Protocols::Both);
    let n = e.nef.unwrap();
    close("CD", n.chamfer, 0.018396, 2e-5);
    close("P", n.precision, 0.9922, 1e-3);
    close("R", n.recall, 1.0, 1e-3);
    close("F", n.fscore, 0.9961, 1e-3);
    close("IoU", n.iou, 0.9922, 1e-3);
    assert_eq!((n.n_pred, n.n_gt), (1031, 1014));
    let s = e.strict.unwrap();
    close("accuracy", s.accuracy, 8.299, 0.05);
    close("completeness", s.completeness, 8.453, 0.05);
    close("F@0.005", s.fscore(0.005).unwrap(), 18.81, 0.5);
    close("F@0.01", s.fscore(0.01).unwrap(), 65.88, 0.5);
    close("F@0.02", s.fscore(0.02).unwrap(), 99.67, 0.5);
    close("P@0.005", s.precision(0.005).unwrap(), 20.453, 0.5);
    close("R@0.005", s.recall(0.005).unwrap(), 17.406, 0.5);
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn stage1_lines_match_the_reference() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let gt = ground_truth(&dir);
    let set = CurveSet::read_nef_record(
        dir.join("nef-reference/curves_stage1_line.json"),
        Frame::NefVoxel256,
    )
    .unwrap();
    let n = evaluate_curves(&set, &gt, Protocols::Nef).nef.unwrap();
    close("CD", n.chamfer, 0.027647, 2e-5);
    close("P", n.precision, 0.8182, 1e-3);
    close("R", n.recall, 0.8323, 1e-3);
    close("F", n.fscore, 0.8252, 1e-3);
    close("IoU", n.iou, 0.6983, 1e-3);
    assert_eq!((n.n_pred, n.n_gt), (990, 1014));
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn point_cloud_matches_the_reference() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let gt = ground_truth(&dir);
    let cloud = nef_cloud::read_ply(
        dir.join("nef-reference/points_voxel256.ply"),
        Frame::NefVoxel256,
    )
    .unwrap();
    let e = evaluate_points(&cloud.points, &gt, Protocols::Both);
    let n = e.nef.unwrap();
    close("CD", n.chamfer, 0.021772, 2e-5);
    close("P", n.precision, 0.7842, 1e-3);
    close("R", n.recall, 1.0, 1e-3);
    close("F", n.fscore, 0.8790, 1e-3);
    close("IoU", n.iou, 0.5913, 1e-3);
    assert_eq!((n.n_pred, n.n_gt), (3248, 1014));
    let s = e.strict.unwrap();
    close("accuracy", s.accuracy, 13.01, 0.05);
    close("completeness", s.completeness, 4.45, 0.05);
    close("F@0.005", s.fscore(0.005).unwrap(), 21.3, 0.5);
    close("F@0.01", s.fscore(0.01).unwrap(), 52.6, 0.5);
    close("F@0.02", s.fscore(0.02).unwrap(), 91.0, 0.5);
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn strict_ground_truth_has_the_reference_size() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let gt = ground_truth(&dir);
    assert_eq!(gt.strict.len(), 13748);
}
