//! The original NEF's shipped curve records of 00000006 read back in our types.

use std::path::PathBuf;

use nalgebra::Point3;
use nef_cloud::Frame;
use nef_curves::CurveSet;

fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}

fn reference_file(name: &str) -> Option<PathBuf> {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("NEF_DATA not set; skipping the real-data test for {name}");
        return None;
    };
    Some(
        PathBuf::from(root)
            .join("abc-nef/00000006/nef-reference")
            .join(name),
    )
}

fn assert_in_unit_cube_ish(set: &CurveSet) {
    for c in &set.curves {
        for q in c.control_points().iter() {
            assert!(q.iter().all(|&v| (-0.1..=1.1).contains(&v)), "{q}");
        }
    }
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn nef_reference_stage2_cubics() {
    let Some(path) = reference_file("curves_stage2_cubic.json") else {
        return;
    };
    let set = CurveSet::read_nef_record(&path, Frame::NefVoxel256).unwrap();
    let k = set.count_by_kind();
    assert_eq!((k.lines, k.polylines), (0, 0));
    assert_eq!(k.cubics, set.len());
    assert_eq!(set.len(), 42);
    assert_in_unit_cube_ish(&set);
    // The first control point of the file, (y, x, z) voxels -> world.
    let m = |v: f64| v / 256.0 * 2.4 - 1.2;
    let first = set.curves[0].start();
    assert_eq!(
        first,
        p(
            m(204.91677856445312),
            m(181.14430236816406),
            m(196.75550842285156)
        )
    );
    // Our JSON keeps them exactly.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stage2.json");
    set.write_json(&out).unwrap();
    assert_eq!(CurveSet::read_json(&out).unwrap(), set);
    // NEF protocol sampling: 500 per curve.
    assert_eq!(set.sample_uniform_t(500).len(), 42 * 500);
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn nef_reference_stage1_lines() {
    let Some(path) = reference_file("curves_stage1_line.json") else {
        return;
    };
    let set = CurveSet::read_nef_record(&path, Frame::NefVoxel256).unwrap();
    let k = set.count_by_kind();
    assert!(k.lines > 0);
    assert_eq!((k.cubics, k.polylines), (0, 0));
    assert_in_unit_cube_ish(&set);
    assert!(set.total_length() > 1.0);
}
