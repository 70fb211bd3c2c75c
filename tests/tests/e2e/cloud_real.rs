//! Checks against the original NEF's shipped point cloud. Skipped (with a
//! notice) unless `NEF_DATA` points at the shared data folder.

use std::path::PathBuf;

use nalgebra::Point3;
use nef_cloud::{Frame, read_ply};

fn data_file(rel: &str) -> Option<PathBuf> {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("NEF_DATA not set; skipping the real-data test for {rel}");
        return None;
    };
    Some(PathBuf::from(root).join(rel))
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn nef_reference_point_cloud() {
    let Some(path) = data_file("abc-nef/00000006/nef-reference/points_voxel256.ply") else {
        return;
    };
    let cloud = read_ply(&path, Frame::NefVoxel256).unwrap();
    assert_eq!(cloud.len(), 10044);
    assert!(cloud.properties.is_empty());
    let m = |v: f64| v / 256.0 * 2.4 - 1.2;
    assert_eq!(cloud.points[0], Point3::new(m(178.0), m(126.0), m(170.0)));
    let (lo, hi) = cloud.bounds().unwrap();
    assert!(
        lo.iter().all(|&c| c >= -0.1) && hi.iter().all(|&c| c <= 1.1),
        "{lo} {hi}"
    );

    // The exact frame differs by under one voxel.
    let exact = read_ply(&path, Frame::NefVoxel256Exact).unwrap();
    for (a, b) in cloud.points.iter().zip(&exact.points) {
        assert!((a - b).amax() < 2.4 / 255.0);
    }
}
