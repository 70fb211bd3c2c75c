//! Ground truth from whatever the folder holds: 00000006's `gt/` with files hidden from a
//! copy (the features file alone; the sampled points alone) scores like the mesh, and
//! 00000325's features file alone gives the counts its README states.

use std::path::{Path, PathBuf};

use nef_cloud::{Frame, PlyEncoding, PointCloud};
use nef_curves::CurveSet;
use nef_data::gt::{GroundTruthSource, GtSource, load_ground_truth};
use nef_eval::{Evaluation, Protocols, evaluate_curves};

use crate::common;

/// A copy of `gt` holding only the files whose names pass `keep`.
fn partial_copy(gt: &Path, keep: impl Fn(&str) -> bool) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let to = d.path().join("gt");
    std::fs::create_dir_all(&to).unwrap();
    for e in std::fs::read_dir(gt).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        if keep(&name) {
            std::fs::copy(e.path(), to.join(&name)).unwrap();
        }
    }
    (d, to)
}

fn stage2(dir: &Path) -> CurveSet {
    CurveSet::read_nef_record(
        dir.join("nef-reference/curves_stage2_cubic.json"),
        Frame::NefVoxel256,
    )
    .unwrap()
}

fn score(set: &CurveSet, gt_dir: &Path) -> Evaluation {
    let gt = nef_eval::load_ground_truth(gt_dir, None).unwrap();
    evaluate_curves(set, &gt, Protocols::Both)
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn the_features_file_alone_gives_the_mesh_vertices_and_the_same_scores() {
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let gt = dir.join("gt");
    let (_keep, yml_only) = partial_copy(&gt, |n| !n.ends_with(".obj"));
    let (GroundTruthSource::Abc(mesh), GroundTruthSource::Abc(yml)) = (
        load_ground_truth(&gt, None).unwrap(),
        load_ground_truth(&yml_only, None).unwrap(),
    ) else {
        panic!("expected ABC ground truth from both folders");
    };
    assert_eq!(
        (mesh.source, yml.source),
        (GtSource::Mesh, GtSource::YmlParametric)
    );
    assert_eq!(mesh.curves.len(), yml.curves.len());
    let mut worst = 0.0f64;
    let mut equal = 0;
    let mut total = 0;
    for (a, b) in mesh.curves.iter().zip(&yml.curves) {
        assert_eq!(a.kind, b.kind);
        assert_eq!(a.vertices_raw.len(), b.vertices_raw.len(), "{}", a.kind);
        for (p, q) in a.vertices_raw.iter().zip(&b.vertices_raw) {
            worst = worst.max((p - q).amax());
            equal += usize::from(p == q);
            total += 1;
        }
    }
    eprintln!("{equal} of {total} vertices bit-identical, largest difference {worst:e}");
    assert!(worst <= 1e-6, "largest difference {worst}");
    // The scores of the original NEF's curves are the same, to the last bit.
    let set = stage2(&dir);
    let (a, b) = (score(&set, &gt), score(&set, &yml_only));
    assert_eq!(a.gt_source, Some(GtSource::Mesh));
    assert_eq!(b.gt_source, Some(GtSource::YmlParametric));
    assert_eq!(a.nef, b.nef);
    assert_eq!(a.strict, b.strict);
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn sampled_points_alone_score_within_their_sampling_error() {
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let gt_dir = dir.join("gt");
    // EMAP's sampled_pts_0.005.ply is the strict protocol's GT points as float32.
    let gt = nef_eval::load_ground_truth(&gt_dir, None).unwrap();
    let pts: Vec<_> = gt
        .strict
        .iter()
        .map(|p| p.map(|v| f64::from(v as f32)))
        .collect();
    let (_keep, pts_only) = partial_copy(&gt_dir, |_| false);
    nef_cloud::write_ply(
        pts_only.join("sampled_pts_0.005.ply"),
        &PointCloud::new(pts),
        Frame::World,
        PlyEncoding::BinaryLittleEndian,
    )
    .unwrap();
    let set = stage2(&dir);
    let (a, b) = (score(&set, &gt_dir), score(&set, &pts_only));
    assert_eq!(b.gt_source, Some(GtSource::SampledPoints));
    let (sa, sb) = (a.strict.unwrap(), b.strict.unwrap());
    let (na, nb) = (a.nef.unwrap(), b.nef.unwrap());
    eprintln!(
        "strict acc {:.4} / {:.4}, comp {:.4} / {:.4}, F@0.01 {:.3} / {:.3}; NEF CD {:.6} / \
         {:.6}, F {:.4} / {:.4} (mesh / sampled points)",
        sa.accuracy,
        sb.accuracy,
        sa.completeness,
        sb.completeness,
        sa.fscore(0.01).unwrap(),
        sb.fscore(0.01).unwrap(),
        na.chamfer,
        nb.chamfer,
        na.fscore,
        nb.fscore
    );
    // The strict protocol scores against the same points, rounded to float32.
    assert!(
        (sa.accuracy - sb.accuracy).abs() < 1e-3,
        "{} {}",
        sa.accuracy,
        sb.accuracy
    );
    assert!((sa.completeness - sb.completeness).abs() < 1e-3);
    assert!((sa.fscore(0.01).unwrap() - sb.fscore(0.01).unwrap()).abs() < 0.05);
    // The NEF protocol's GT becomes the dense samples instead of the mesh vertices: the
    // GT-to-prediction half of the chamfer and the recall are measured over other points.
    assert!(
        (na.chamfer - nb.chamfer).abs() < 2e-3,
        "{} {}",
        na.chamfer,
        nb.chamfer
    );
    assert!(
        (na.fscore - nb.fscore).abs() < 0.01,
        "{} {}",
        na.fscore,
        nb.fscore
    );
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn the_features_file_of_00000325_gives_its_readmes_counts() {
    let Some(dir) = common::abc_object("00000325") else {
        return;
    };
    let gt = nef_eval::load_ground_truth(dir.join("gt"), None).unwrap();
    assert_eq!(gt.source, GtSource::YmlParametric);
    // README: NEF GT 1,029 vertices, EMAP GT 347,490 points.
    assert_eq!(gt.nef.len(), 1029);
    assert_eq!(gt.strict.len(), 347_490);
    // Every GT point lies in the unit cube (the object's frame).
    for p in &gt.nef {
        assert!(p.iter().all(|&v| (-1e-9..=1.0 + 1e-9).contains(&v)), "{p}");
    }
}

/// The GT's own graph as our curves: its pieces as polylines, with a junction wherever three
/// or more of their ends meet.
fn graph_as_curves(g: &nef_eval::GtGraph) -> CurveSet {
    use nef_curves::{Curve, CurveEnd, End, Junction};
    let curves: Vec<Curve> = g
        .pieces
        .iter()
        .map(|p| Curve::Polyline { points: p.clone() })
        .collect();
    let junctions = g
        .junctions
        .iter()
        .map(|&position| Junction {
            position,
            ends: curves
                .iter()
                .enumerate()
                .flat_map(|(i, c)| {
                    [(c.start(), End::Start), (c.end(), End::End)]
                        .into_iter()
                        .filter(|(q, _)| (q - position).norm() < 1e-12)
                        .map(move |(_, end)| CurveEnd { curve: i, end })
                })
                .collect(),
        })
        .collect();
    CurveSet { curves, junctions }
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn the_wireframe_graph_of_both_abc_objects() {
    // 00000006: its 32 sharp curves meet at 18 vertices of three or more; 00000325: its 21
    // lines (its README) at 14.
    for (id, pieces, junctions) in [("00000006", 32, 18), ("00000325", 21, 14)] {
        let Some(dir) = common::abc_object(id) else {
            return;
        };
        let gt = nef_eval::load_ground_truth(dir.join("gt"), None).unwrap();
        let g = gt.graph.clone().expect("ABC ground truth has a graph");
        eprintln!(
            "{id}: {} pieces, {} junctions",
            g.pieces.len(),
            g.junctions.len()
        );
        assert_eq!(
            (g.pieces.len(), g.junctions.len()),
            (pieces, junctions),
            "{id}"
        );
        // The perfect answer scores 1 everywhere.
        let t = evaluate_curves(&graph_as_curves(&g), &gt, Protocols::Nef)
            .topology
            .unwrap();
        assert_eq!(
            (
                t.curve_precision,
                t.curve_recall,
                t.junction_precision,
                t.junction_recall
            ),
            (1.0, 1.0, 1.0, 1.0),
            "{id}: {t:?}"
        );
    }
    // The original NEF's curves of 00000006, 0.0066 off by its voxel map: few within 0.01.
    let Some(dir) = common::abc_object("00000006") else {
        return;
    };
    let t = score(&stage2(&dir), &dir.join("gt")).topology.unwrap();
    eprintln!("NEF's stage 2 on 00000006: {t:?}");
    assert!(t.curve_recall < 0.5 && t.curves == 42, "{t:?}");
}
