//! `nef train` through the binary: a tiny synthetic scene on disk, and bad inputs.

use crate::common::{expect_error, nef, stderr};

use std::path::Path;

use nef_geometry::Convention;

/// Writes the synthetic wire-cube scene (12 views, 32x32) in the NeRF layout; `blank` makes
/// every edge map black.
fn write_scene(dir: &Path, blank: bool) {
    let scene = nef_render::synthetic::wire_cube_scene(12, 32).unwrap();
    std::fs::create_dir_all(dir.join("train")).unwrap();
    let mut frames = Vec::new();
    for (n, v) in scene.views.iter().enumerate() {
        let bytes: Vec<u8> = v
            .edge
            .data
            .iter()
            .map(|&x| if blank { 0 } else { (x * 255.0) as u8 })
            .collect();
        image::GrayImage::from_raw(32, 32, bytes)
            .unwrap()
            .save(dir.join(format!("train/{n}.png")))
            .unwrap();
        let m = v.camera.pose.to_matrix(Convention::OpenGl);
        let rows: Vec<Vec<f64>> = (0..4)
            .map(|i| (0..4).map(|j| m[(i, j)]).collect())
            .collect();
        frames.push(
            serde_json::json!({ "file_path": format!("./train/{n}"), "transform_matrix": rows }),
        );
    }
    let k = &scene.views[0].camera.intrinsics;
    let angle = 2.0 * (0.5 * f64::from(k.width) / k.fx).atan();
    let json = serde_json::json!({ "camera_angle_x": angle, "frames": frames });
    std::fs::write(dir.join("transforms_train.json"), json.to_string()).unwrap();
}

#[test]
fn trains_a_small_scene_and_writes_its_outputs() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("scene");
    write_scene(&scene, false);
    let out = d.path().join("out");
    let o = nef(&[
        "train",
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--steps",
        "20",
        "--resolution",
        "32",
        "--json",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["steps"], 20);
    assert_eq!(report["field"], "voxel");
    for f in [
        "field.nef",
        "train.json",
        "val_edge.png",
        "val_depth.png",
        "val_target.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn blank_edge_maps_are_a_clear_error() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), true);
    let o = nef(&[
        "train",
        "--scene",
        d.path().to_str().unwrap(),
        "-o",
        d.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("edge maps are empty"), "{e}");
}

#[test]
fn a_missing_image_is_skipped_with_a_warning_or_refused_with_strict() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), false);
    std::fs::remove_file(d.path().join("train/3.png")).unwrap();
    let (s, o) = (d.path().to_str().unwrap(), d.path().join("o"));
    let o = o.to_str().unwrap();
    let out = nef(&["train", "--scene", s, "-o", o, "--steps", "3"]);
    let e = stderr(&out);
    assert!(out.status.success(), "{e}");
    assert!(e.contains("skipping view 3") && e.contains("3.png"), "{e}");
    expect_error(
        &["train", "--scene", s, "-o", o, "--steps", "3", "--strict"],
        &["3.png"],
    );
}

#[test]
fn bad_options_are_rejected() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), false);
    let s = d.path().to_str().unwrap();
    let o_dir = d.path().join("o");
    let o = o_dir.to_str().unwrap();
    for (args, needle) in [
        (vec!["--field", "cnn"], "cnn"),
        (vec!["--steps", "0"], "--steps"),
        (vec!["--seconds", "0"], "--seconds"),
        (
            vec!["--steps", "5", "--seconds", "5"],
            "cannot be used with",
        ),
        (vec!["--resolution", "0"], "--resolution"),
    ] {
        let mut a = vec!["train", "--scene", s, "-o", o];
        a.extend(args);
        expect_error(&a, &[needle]);
    }
    expect_error(
        &["train", "--scene", "/no/such/scene", "-o", o],
        &["/no/such/scene"],
    );
}
