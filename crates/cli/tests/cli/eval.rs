//! `nef eval` through the binary: output shapes and clear errors on bad input.

use crate::common::{expect_error, nef, stderr};

use std::path::{Path, PathBuf};

/// A tiny ABC-style GT folder: one sharp line of length 1 along x (101 mesh vertices) in a
/// unit bbox, so world = CAD units.
fn gt_scene(dir: &Path) -> PathBuf {
    let gt = dir.join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    let mut obj: String = (0..=100)
        .map(|i| format!("v {} 0 0\n", i as f64 / 100.0))
        .collect();
    obj.push_str("v 1 1 1\n");
    std::fs::write(gt.join("00000042_x_trimesh_000.obj"), obj).unwrap();
    let idx: Vec<String> = (0..=100).map(|i| i.to_string()).collect();
    std::fs::write(
        gt.join("00000042_x_features_000.yml"),
        format!(
            "curves:\n- type: Line\n  sharp: true\n  vert_indices: [{}]\n",
            idx.join(", ")
        ),
    )
    .unwrap();
    std::fs::write(
        gt.join("stats.json"),
        r#"{"00000042": {"bbox": [0, 0, 0, 1, 1, 1, 1, 1, 1]}}"#,
    )
    .unwrap();
    dir.to_path_buf()
}

#[test]
fn perfect_curves_score_perfectly_as_json() {
    let d = tempfile::tempdir().unwrap();
    let scene = gt_scene(d.path());
    // The GT line in the world frame: scale 1, offset 0 (bbox is the unit cube).
    let curves = d.path().join("c.json");
    std::fs::write(
        &curves,
        r#"{"curves": [{"kind": "line", "control_points": [[0, 0, 0], [1, 0, 0]]}]}"#,
    )
    .unwrap();
    let o = nef(&[
        "eval",
        "--scene",
        scene.to_str().unwrap(),
        "--curves",
        curves.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["nef"]["fscore"], 1.0);
    assert_eq!(v["nef"]["n_gt"], 101);
    assert!(v["strict"]["fscore_0.005"].as_f64().unwrap() > 99.0);
    for k in ["chamfer", "precision", "recall", "iou", "n_pred"] {
        assert!(v["nef"].get(k).is_some(), "nef.{k} missing");
    }
    for k in [
        "accuracy",
        "completeness",
        "iou_0.01",
        "recall_0.02",
        "n_gt",
    ] {
        assert!(v["strict"].get(k).is_some(), "strict.{k} missing");
    }
    // The table names both protocols.
    let o = nef(&[
        "eval",
        "--scene",
        scene.to_str().unwrap(),
        "--curves",
        curves.to_str().unwrap(),
    ]);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("NEF protocol") && table.contains("Strict protocol"),
        "{table}"
    );
}

#[test]
fn misses_are_written_as_ply() {
    let d = tempfile::tempdir().unwrap();
    let scene = gt_scene(d.path());
    // The GT line's first half, and a stray line 0.5 above it.
    let curves = d.path().join("c.json");
    std::fs::write(
        &curves,
        r#"{"curves": [{"kind": "line", "control_points": [[0, 0, 0], [0.5, 0, 0]]},
                       {"kind": "line", "control_points": [[0, 0.5, 0], [0.2, 0.5, 0]]}]}"#,
    )
    .unwrap();
    let out = d.path().join("misses.ply");
    let o = nef(&[
        "eval",
        "--scene",
        scene.to_str().unwrap(),
        "--curves",
        curves.to_str().unwrap(),
        "--misses",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cloud = nef_cloud::read_ply(&out, nef_cloud::Frame::World).unwrap();
    let miss = cloud.property("miss").unwrap();
    let far = miss.iter().filter(|&&k| k == 0.0).count();
    let missed = miss.iter().filter(|&&k| k == 1.0).count();
    // The counts are exactly what precision and recall lose.
    let n_pred = v["nef"]["n_pred"].as_f64().unwrap();
    let precision = v["nef"]["precision"].as_f64().unwrap();
    assert_eq!(far, (n_pred * (1.0 - precision)).round() as usize);
    assert!(far > 0);
    let recall = v["nef"]["recall"].as_f64().unwrap();
    assert_eq!(missed, (101.0 * (1.0 - recall)).round() as usize);
    assert!(missed > 40, "the line's second half is missed: {missed}");
    // Missed GT points lie on the uncovered half, far predictions on the stray line.
    for (p, k) in cloud.points.iter().zip(miss) {
        if *k == 1.0 {
            assert!(p.x > 0.5, "{p}");
        } else {
            assert!((p.y - 0.5).abs() < 1e-9, "{p}");
        }
    }
    assert!(
        cloud
            .property("distance")
            .unwrap()
            .iter()
            .all(|&d| d > 0.02)
    );
}

#[test]
fn bad_inputs_give_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let scene = gt_scene(d.path());
    let s = scene.to_str().unwrap();
    let path = |n: &str| d.path().join(n).to_str().unwrap().to_string();

    // Missing scene folder.
    expect_error(
        &[
            "eval",
            "--scene",
            &path("nope"),
            "--curves",
            &path("c.json"),
        ],
        &["nope", "does not exist"],
    );
    // Missing curve file.
    expect_error(
        &["eval", "--scene", s, "--curves", &path("missing.json")],
        &["missing.json"],
    );
    // Bad prediction files: (file, contents, flag); each error names the file.
    let bad_files = [
        (
            "bad.json",
            "{\"curves\": [ {\"kind\": \"line\", ",
            "--curves",
        ),
        ("empty.json", "{\"curves\": []}", "--curves"),
        // Wrong number of control points in a NEF record.
        (
            "rec.json",
            "{\"curves_ctl_pts\": [[[1,2,3],[4,5,6],[7,8,9]]]}",
            "--curves",
        ),
        (
            "bad.ply",
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n",
            "--points",
        ),
        (
            "nan.ply",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n",
            "--points",
        ),
    ];
    for (name, text, flag) in bad_files {
        std::fs::write(path(name), text).unwrap();
        expect_error(&["eval", "--scene", s, flag, &path(name)], &[name]);
    }
    // GT id absent from stats.json.
    expect_error(
        &[
            "eval",
            "--scene",
            s,
            "--gt-id",
            "00000099",
            "--curves",
            &path("c.json"),
        ],
        &["stats.json", "00000099"],
    );
    // Malformed feature YAML.
    let gt2 = d.path().join("gt2");
    std::fs::create_dir_all(&gt2).unwrap();
    for f in ["00000042_x_trimesh_000.obj", "stats.json"] {
        std::fs::copy(scene.join("gt").join(f), gt2.join(f)).unwrap();
    }
    std::fs::write(
        gt2.join("00000042_x_features_000.yml"),
        "curves: [ {type: Line",
    )
    .unwrap();
    expect_error(
        &[
            "eval",
            "--gt",
            gt2.to_str().unwrap(),
            "--curves",
            &path("c.json"),
        ],
        &["features_000.yml"],
    );
    // No ground truth at all.
    let empty = d.path().join("nogt");
    std::fs::create_dir_all(empty.join("gt")).unwrap();
    expect_error(
        &[
            "eval",
            "--scene",
            empty.to_str().unwrap(),
            "--curves",
            &path("c.json"),
        ],
        &["no ground truth"],
    );
}

#[test]
fn help_reads_well() {
    let o = nef(&["--help"]);
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout);
    assert!(h.contains("eval"), "{h}");
    let o = nef(&["eval", "--help"]);
    let h = String::from_utf8_lossy(&o.stdout);
    for flag in [
        "--scene",
        "--curves",
        "--points",
        "--frame",
        "--protocol",
        "--json",
    ] {
        assert!(h.contains(flag), "{flag} missing from eval --help");
    }
}
