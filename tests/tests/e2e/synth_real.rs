//! nef-synth's cameras follow ABC-NEF's conventions (checked against 00000006's files).

use std::path::PathBuf;

use nalgebra::Point3;
use nef_synth::RenderOptions;

/// The ABC-NEF object folder `id` under `NEF_DATA`, or `None` (with a notice) when the
/// variable is unset or the folder is missing.
fn abc_object(id: &str) -> Option<PathBuf> {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("NEF_DATA is not set: skipping the real-data check");
        return None;
    };
    let dir = PathBuf::from(root).join("abc-nef").join(id);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("{} is missing: skipping the real-data check", dir.display());
        None
    }
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn cameras_follow_abc_nef_conventions() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let text = std::fs::read_to_string(dir.join("transforms_train.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let angle = json["camera_angle_x"].as_f64().unwrap();
    assert_eq!(angle, nef_synth::ABC_NEF_CAMERA_ANGLE_X);
    let ours = RenderOptions::default();
    let k = ours.train_cameras().unwrap()[0]
        .intrinsics
        .to_opencv_matrix();
    for fr in json["frames"].as_array().unwrap() {
        let m: Vec<Vec<f64>> = serde_json::from_value(fr["transform_matrix"].clone()).unwrap();
        let kk: Vec<Vec<f64>> = serde_json::from_value(fr["camera_intrinsics"].clone()).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                assert!((kk[r][c] - k[(r, c)]).abs() < 1e-3, "K[{r}][{c}]");
            }
        }
        // Same look-at convention: a camera of ours at their eye has their rotation.
        let eye = Point3::new(m[0][3], m[1][3], m[2][3]);
        assert!((eye.coords.norm() - 4.0).abs() < 1e-5);
        let pose =
            nef_geometry::Pose::look_at(&eye, &Point3::new(0.5, 0.5, 0.5), &nalgebra::Vector3::z())
                .unwrap();
        let gl = pose.to_matrix(nef_geometry::Convention::OpenGl);
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    (gl[(r, c)] - m[r][c]).abs() < 1e-5,
                    "R[{r}][{c}]: {} vs {}",
                    gl[(r, c)],
                    m[r][c]
                );
            }
        }
    }
}
