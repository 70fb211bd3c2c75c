//! `nef extract` through the binary: a small voxel field with one edge, and bad inputs.

use crate::common::{expect_error, nef, stderr};

use std::path::{Path, PathBuf};

use nef_field::{CheckpointMeta, FieldCheckpoint, VoxelConfig, VoxelField};
use nef_geometry::Aabb;

/// `nef extract --field FIELD -o OUT` with more arguments.
fn extract(field: &Path, out: &Path, more: &[&str]) -> std::process::Output {
    let mut args = vec![
        "extract",
        "--field",
        field.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(more);
    nef(&args)
}

/// A 33^3 voxel field over the unit cube whose density is a Gaussian tube (sigma 0.04)
/// around the segment (0.2, 0.5, 0.5) -> (0.8, 0.5, 0.5); `peak` scales it (0 = empty).
fn voxel_checkpoint(dir: &Path, peak: f32, bounds: Option<Aabb>) -> PathBuf {
    let mut f = VoxelField::new(VoxelConfig {
        resolution: 33,
        min: [0.0; 3],
        max: [1.0; 3],
        ..VoxelConfig::default()
    })
    .unwrap();
    let g = f.clone();
    f.set_edge_logits(|i, j, k| {
        let p = g.vertex_position(i, j, k);
        let x = p[0].clamp(0.2, 0.8);
        let d2 = (p[0] - x).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.5).powi(2);
        let e = (peak * (-d2 / (2.0 * 0.04 * 0.04)).exp()).clamp(1e-4, 1.0 - 1e-4);
        (e / (1.0 - e)).ln()
    });
    let path = dir.join("field.nef");
    let meta = CheckpointMeta {
        bounds,
        ..CheckpointMeta::default()
    };
    FieldCheckpoint::of(&f, meta).save(&path).unwrap();
    path
}

/// A checkpoint file with a hand-written JSON header and `n` zero parameters.
fn raw_checkpoint(path: &Path, header: &str, n: usize) {
    let mut bytes = b"NEFFIELD".to_vec();
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend(std::iter::repeat_n(0u8, 4 * n));
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn extracts_the_edge_of_a_voxel_field_as_ply_and_json() {
    let d = tempfile::tempdir().unwrap();
    let ckpt = voxel_checkpoint(d.path(), 1.0, Some(Aabb::cube(0.0, 1.0).unwrap()));
    for method in ["threshold", "sobel", "canny", "log"] {
        let out = d.path().join(format!("{method}.ply"));
        let o = extract(
            &ckpt,
            &out,
            &["--method", method, "--resolution", "48", "--json"],
        );
        assert!(o.status.success(), "{method}: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let n = v["stats"]["points"].as_u64().unwrap();
        assert!(n > 10, "{method}: {v}");
        assert_eq!(
            v["bounds"]["max"][0], 1.0,
            "bounds come from the checkpoint's meta"
        );
        assert!(v["seconds_total"].as_f64().unwrap() >= 0.0);
        let cloud = nef_cloud::read_ply(&out, nef_cloud::Frame::World).unwrap();
        assert_eq!(cloud.len() as u64, n);
        assert!(cloud.property("density").unwrap().iter().all(|&e| e > 0.1));
        for p in &cloud.points {
            let r = ((p.y - 0.5).powi(2) + (p.z - 0.5).powi(2)).sqrt();
            assert!(r < 0.01 && p.x > 0.12 && p.x < 0.88, "{method}: {p:?}");
        }
    }
    // The text summary.
    let out = d.path().join("t.ply");
    let o = extract(
        &ckpt,
        &out,
        &[
            "--resolution",
            "32",
            "--no-refine",
            "--bounds",
            "0,0,0,1,1,1",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("points (threshold, 32x32x32 grid"), "{text}");
}

#[test]
fn an_empty_field_is_an_error_and_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let ckpt = voxel_checkpoint(d.path(), 0.0, None);
    let out = d.path().join("p.ply");
    let o = extract(&ckpt, &out, &["--resolution", "16"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("no edge points found by threshold") && e.contains("largest density"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn bad_inputs_fail_with_clear_messages() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("p.ply");
    let o = out.to_str().unwrap();
    let check = |args: &[&str], want: &[&str]| {
        expect_error(args, want);
        assert!(!out.exists());
    };
    // Missing checkpoint.
    let missing = d.path().join("nope.nef");
    check(
        &["extract", "--field", missing.to_str().unwrap(), "-o", o],
        &["nope.nef"],
    );
    // Corrupt checkpoint.
    let corrupt = d.path().join("corrupt.nef");
    std::fs::write(&corrupt, b"definitely not a field").unwrap();
    check(
        &["extract", "--field", corrupt.to_str().unwrap(), "-o", o],
        &["corrupt.nef", "magic"],
    );
    // A checkpoint of a kind nobody registered.
    let odd = d.path().join("odd.nef");
    raw_checkpoint(
        &odd,
        r#"{"kind": "quantum", "config": {}, "num_params": 0}"#,
        0,
    );
    check(
        &["extract", "--field", odd.to_str().unwrap(), "-o", o],
        &["odd.nef", "unknown variant", "quantum"],
    );
    // Bad meta bounds.
    let bad = d.path().join("bad_bounds.nef");
    let cfg = r#"{"resolution": 2, "min": [0, 0, 0], "max": [1, 1, 1], "init_edge_logit": 0, "init_gray_logit": 0}"#;
    raw_checkpoint(
        &bad,
        &format!(
            r#"{{"kind": "voxel", "config": {cfg}, "num_params": 16, "meta": {{"bounds": [0, 1]}}}}"#
        ),
        16,
    );
    check(
        &["extract", "--field", bad.to_str().unwrap(), "-o", o],
        &["bad_bounds.nef", "header"],
    );
    let ckpt = voxel_checkpoint(d.path(), 1.0, None);
    let c = ckpt.to_str().unwrap();
    // Bad method, bounds and settings.
    check(
        &["extract", "--field", c, "-o", o, "--method", "prewitt"],
        &["unknown extraction method", "prewitt"],
    );
    check(
        &["extract", "--field", c, "-o", o, "--bounds", "0,0,0,1,1"],
        &["has 5 numbers"],
    );
    check(
        &["extract", "--field", c, "-o", o, "--bounds", "0,0,0,1,1,-1"],
        &["--bounds"],
    );
    check(
        &["extract", "--field", c, "-o", o, "--threshold", "2"],
        &["outside [0, 1]"],
    );
    check(
        &["extract", "--field", c, "-o", o, "--resolution", "2"],
        &["resolution 2"],
    );
    // The memory guard.
    check(
        &[
            "extract",
            "--field",
            c,
            "-o",
            o,
            "--resolution",
            "8192",
            "--memory-budget",
            "64",
        ],
        &["8192x8192x8192", "64 MiB"],
    );
    // An output folder that does not exist.
    let deep = d.path().join("no/such/dir/p.ply");
    check(
        &["extract", "--field", c, "-o", deep.to_str().unwrap()],
        &["does not exist"],
    );
}
