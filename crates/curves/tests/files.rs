//! File formats: our JSON and the original NEF record (the shipped reference files are
//! read by the workspace's end-to-end tests, `tests/tests/e2e/curves_real.rs`).

use std::path::Path;

use nalgebra::Point3;
use nef_cloud::Frame;
use nef_curves::{Curve, CurveEnd, CurveError, CurveKind, CurveSet, End, Junction};

fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}

fn sample_set() -> CurveSet {
    let mut set = CurveSet::new(vec![
        Curve::line(p(0.1, 0.2, 0.3), p(1.0 / 3.0, -0.0, 1e-300)),
        Curve::cubic([
            p(0.0, 0.0, 0.0),
            p(0.123456789012345, 0.5, 2.5e17),
            p(1.0, 1.0, 0.0),
            p(1.0, 0.0, 1.0),
        ]),
        Curve::Polyline {
            points: vec![
                p(0.0, 0.0, 0.0),
                p(0.7, 0.1, 0.9),
                p(f64::MIN_POSITIVE, 5e-324, -7.0),
            ],
        },
    ]);
    set.junctions.push(Junction {
        position: p(0.0, 0.0, 0.0),
        ends: vec![
            CurveEnd {
                curve: 1,
                end: End::Start,
            },
            CurveEnd {
                curve: 2,
                end: End::Start,
            },
        ],
    });
    set
}

fn assert_bits_equal(a: &CurveSet, b: &CurveSet) {
    assert_eq!(a.len(), b.len());
    for (c, d) in a.curves.iter().zip(&b.curves) {
        assert_eq!(c.kind(), d.kind());
        for (x, y) in c.control_points().iter().zip(d.control_points().iter()) {
            for (u, v) in x.iter().zip(y.iter()) {
                assert_eq!(u.to_bits(), v.to_bits(), "{x} vs {y}");
            }
        }
    }
    assert_eq!(a.junctions, b.junctions);
}

/// Asserts `r` is an error whose message names `file`, and returns it.
fn err_naming(r: Result<CurveSet, CurveError>, file: &str) -> CurveError {
    let e = r.expect_err("expected an error");
    assert!(
        e.to_string().contains(file),
        "message does not name {file}: {e}"
    );
    e
}

#[test]
fn json_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("curves.json");
    let set = sample_set();
    set.write_json(&path).unwrap();
    let back = CurveSet::read_json(&path).unwrap();
    assert_bits_equal(&set, &back);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with(
        "{\n  \"format\": \"nef-curves\",\n  \"version\": 1,\n  \"frame\": \"world\""
    ));
    // One curve per line.
    assert!(
        text.lines()
            .any(|l| l.trim_start().starts_with("{\"kind\": \"cubic\""))
    );
    // And it is plain JSON for any other tool.
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["curves"][2]["kind"], "polyline");
    assert_eq!(v["junctions"][0]["ends"][1]["end"], "start");
    // The empty set writes and parses (but read_json refuses it: see below).
    let empty = CurveSet::default().to_json_string();
    assert!(CurveSet::from_json_str(&empty, "e").unwrap().is_empty());
}

#[test]
fn minimal_core_and_optional_fields() {
    let core = r#"{"curves": [
        {"kind": "cubic", "control_points": [[0,0,0],[1,0,0],[1,1,0],[0,1,0]]},
        {"kind": "polyline", "control_points": [[0,0,0],[1,0,0],[1,1,0]], "closed": true, "note": "ignored"}
    ]}"#;
    let set = CurveSet::from_json_str(core, "core.json").unwrap();
    assert_eq!(set.count_by_kind().cubics, 1);
    assert!(set.junctions.is_empty());
    let Curve::Polyline { points } = &set.curves[1] else {
        panic!()
    };
    assert_eq!(
        points.len(),
        4,
        "closed polyline gets its first point appended"
    );
    assert_eq!(points[3], p(0.0, 0.0, 0.0));
    // Voxel-frame JSON is converted to world.
    let vox = r#"{"frame": "nef-voxel256", "curves": [{"kind": "line", "control_points": [[128,0,256],[0,0,0]]}]}"#;
    let set = CurveSet::from_json_str(vox, "v.json").unwrap();
    assert!((set.curves[0].start() - p(-1.2, 0.0, 1.2)).norm() < 1e-15);
}

#[test]
fn malformed_json_errors_name_the_file_and_curve() {
    let name = "bad-curves.json";
    let e = err_naming(CurveSet::from_json_str("{\"curves\": [", name), name);
    assert!(
        matches!(e, CurveError::Json { .. }) && e.to_string().contains("line 1"),
        "{e}"
    );
    let e = err_naming(CurveSet::from_json_str("", name), name);
    assert!(matches!(e, CurveError::Json { .. }));
    let e = err_naming(CurveSet::from_json_str("[1, 2]", name), name);
    assert!(
        matches!(e, CurveError::Format { .. }) && e.to_string().contains("JSON object"),
        "{e}"
    );
    let e = err_naming(
        CurveSet::from_json_str(
            r#"{"curves": [{"kind": "spline", "control_points": []}]}"#,
            name,
        ),
        name,
    );
    assert!(e.to_string().contains("spline"), "{e}");

    let wrong_count: &[(&str, &str)] = &[
        (
            r#"{"kind": "line", "control_points": [[0,0,0],[1,1,1],[2,2,2]]}"#,
            "exactly 2",
        ),
        (
            r#"{"kind": "cubic", "control_points": [[0,0,0],[1,1,1]]}"#,
            "exactly 4",
        ),
        (
            r#"{"kind": "polyline", "control_points": [[0,0,0]]}"#,
            "at least 2",
        ),
        (
            r#"{"kind": "line", "control_points": [[0,0,0],[1,1,1]], "closed": true}"#,
            "closed",
        ),
    ];
    for (curve, needle) in wrong_count {
        let text = format!(
            r#"{{"curves": [{{"kind": "line", "control_points": [[0,0,0],[1,1,1]]}}, {curve}]}}"#
        );
        let e = err_naming(CurveSet::from_json_str(&text, name), name);
        assert!(
            matches!(e, CurveError::InvalidCurve { index: 1, .. }),
            "{e}"
        );
        assert!(
            e.to_string().contains("curve 1") && e.to_string().contains(needle),
            "{e}"
        );
    }
    // JSON has no NaN; literal NaN, null and overflowing numbers are all refused.
    for bad in ["NaN", "null", "1e999", "\"0.5\""] {
        let text = format!(
            r#"{{"curves": [{{"kind": "line", "control_points": [[0,0,{bad}],[1,1,1]]}}]}}"#
        );
        let e = err_naming(CurveSet::from_json_str(&text, name), name);
        assert!(matches!(e, CurveError::Json { .. }), "{bad}: {e}");
    }
    let j = r#"{"curves": [{"kind": "line", "control_points": [[0,0,0],[1,1,1]]}],
                "junctions": [{"position": [0,0,0], "ends": [{"curve": 1, "end": "start"}]}]}"#;
    let e = err_naming(CurveSet::from_json_str(j, name), name);
    assert!(
        matches!(e, CurveError::InvalidJunction { index: 0, .. }),
        "{e}"
    );
    for (text, needle) in [
        (r#"{"format": "other", "curves": []}"#, "other"),
        (r#"{"version": 2, "curves": []}"#, "version 2"),
        (r#"{"frame": "camera", "curves": []}"#, "camera"),
        (r#"{"curves_ctl_pts": []}"#, "NEF record"),
        (r#"{}"#, "no `curves`"),
    ] {
        let e = err_naming(CurveSet::from_json_str(text, name), name);
        assert!(
            matches!(e, CurveError::Format { .. }) && e.to_string().contains(needle),
            "{e}"
        );
    }
}

#[test]
fn empty_and_missing_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("no-curves.json");
    std::fs::write(
        &empty,
        r#"{"format": "nef-curves", "version": 1, "curves": []}"#,
    )
    .unwrap();
    let e = err_naming(CurveSet::read_json(&empty), "no-curves.json");
    assert!(matches!(e, CurveError::Empty { .. }), "{e}");
    let blank = dir.path().join("blank.json");
    std::fs::write(&blank, "").unwrap();
    err_naming(CurveSet::read_json(&blank), "blank.json");
    let rec = dir.path().join("rec.json");
    std::fs::write(&rec, r#"{"scene_name": "x", "curves_ctl_pts": []}"#).unwrap();
    let e = err_naming(
        CurveSet::read_nef_record(&rec, Frame::NefVoxel256),
        "rec.json",
    );
    assert!(matches!(e, CurveError::Empty { .. }), "{e}");
    let e = err_naming(
        CurveSet::read_json(Path::new("/no/such/curves.json")),
        "/no/such/curves.json",
    );
    assert!(matches!(e, CurveError::Io { .. }));
}

#[test]
fn writers_refuse_invalid_sets_and_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.json");
    let mut set = sample_set();
    set.curves[0] = Curve::line(p(0.0, f64::NAN, 0.0), p(1.0, 1.0, 1.0));
    let e = set.write_json(&path).unwrap_err();
    assert!(matches!(e, CurveError::InvalidCurve { index: 0, .. }));
    assert!(e.to_string().contains("out.json"), "{e}");
    let e = sample_set()
        .write_nef_record(&path, Frame::NefVoxel256)
        .unwrap_err();
    assert!(
        matches!(e, CurveError::InvalidCurve { index: 2, .. }),
        "polyline: {e}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // A missing folder is an I/O error from the atomic writer.
    let e = sample_set()
        .write_json(dir.path().join("no/dir/x.json"))
        .unwrap_err();
    assert!(matches!(e, CurveError::Write(_)), "{e}");
    assert!(e.to_string().contains("x.json"), "{e}");
}

#[test]
fn nef_record_round_trip_and_entry_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("00000006.json");
    let mut set = sample_set();
    set.curves.pop();
    set.junctions.clear();
    for frame in Frame::ALL {
        set.write_nef_record(&path, frame).unwrap();
        let back = CurveSet::read_nef_record(&path, frame).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back.curves[0].kind(), CurveKind::Line);
        assert_eq!(back.curves[1].kind(), CurveKind::Cubic);
        for (c, d) in set.curves.iter().zip(&back.curves) {
            for (x, y) in c.control_points().iter().zip(d.control_points().iter()) {
                assert!(
                    (x - y).norm() <= 1e-12 * (1.0 + x.coords.norm()),
                    "{frame}: {x} vs {y}"
                );
            }
        }
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["scene_name"], "00000006");
    assert_eq!(v["curves_ctl_pts"].as_array().unwrap().len(), 2);
    // In the voxel frame a world point (x, y, z) is stored as (y, x, z) indices.
    let one = CurveSet::new(vec![Curve::line(p(-1.2, 0.0, 1.2), p(0.0, 0.0, 0.0))]);
    one.write_nef_record(&path, Frame::NefVoxel256).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        v["curves_ctl_pts"][0][0],
        serde_json::json!([128.0, 0.0, 256.0])
    );

    let name = "rec.json";
    let bad = r#"{"curves_ctl_pts": [[[0,0,0],[1,1,1]], [[0,0,0],[1,1,1],[2,2,2]]]}"#;
    let e = err_naming(
        CurveSet::from_nef_record_str(bad, Frame::NefVoxel256, name),
        name,
    );
    assert!(
        matches!(e, CurveError::InvalidCurve { index: 1, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("3 control points"), "{e}");
    let e = err_naming(
        CurveSet::from_nef_record_str(r#"{"curves": []}"#, Frame::World, name),
        name,
    );
    assert!(e.to_string().contains("nef-curves JSON"), "{e}");
    err_naming(CurveSet::from_nef_record_str("{", Frame::World, name), name);
}

fn arcs_set() -> CurveSet {
    let mut set = CurveSet::new(vec![
        Curve::line(p(1.0, 0.0, 0.0), p(2.0, 0.0, 0.0)),
        Curve::arc(p(1.0, 0.0, 0.0), p(0.0, 1.0, 0.0), p(-1.0, 0.0, 0.0)),
        Curve::circle(p(0.0, 0.0, 2.0), p(0.5, 0.5, 2.0), p(1.0, 0.0, 2.0)),
    ]);
    set.junctions.push(Junction {
        position: p(1.0, 0.0, 0.0),
        ends: vec![
            CurveEnd {
                curve: 0,
                end: End::Start,
            },
            CurveEnd {
                curve: 1,
                end: End::Start,
            },
        ],
    });
    set
}

#[test]
fn arcs_and_circles_in_every_format() {
    let dir = tempfile::tempdir().unwrap();
    let set = arcs_set();
    // Our JSON keeps them exactly.
    let path = dir.path().join("arcs.json");
    set.write_json(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"kind\": \"arc\"") && text.contains("\"kind\": \"circle\""));
    let back = CurveSet::read_json(&path).unwrap();
    assert_bits_equal(&set, &back);
    let k = back.count_by_kind();
    assert_eq!((k.lines, k.arcs, k.circles), (1, 1, 1));

    // As Beziers: 4 pieces for the half circle, 8 for the circle; the
    // junction stays on the first piece of the arc.
    let bez = set.to_beziers();
    assert_eq!(bez.len(), 1 + 4 + 8);
    assert!(
        bez.curves
            .iter()
            .all(|c| matches!(c.kind(), CurveKind::Line | CurveKind::Cubic))
    );
    assert_eq!(bez.junctions[0].ends[1].curve, 1);
    bez.validate().unwrap();
    assert!((bez.total_length() - set.total_length()).abs() < 1e-4);

    // The NEF record gets the same pieces.
    let rec = dir.path().join("arcs_record.json");
    set.write_nef_record(&rec, Frame::World).unwrap();
    let read = CurveSet::read_nef_record(&rec, Frame::World).unwrap();
    assert_eq!(read.len(), 13);

    // OBJ: arcs and circles sampled like cubics.
    let obj = dir.path().join("arcs.obj");
    set.write_obj(&obj, 9).unwrap();
    let text = std::fs::read_to_string(&obj).unwrap();
    assert_eq!(
        text.lines().filter(|l| l.starts_with("v ")).count(),
        2 + 9 + 9
    );
}

#[test]
fn bad_arcs_are_refused_naming_the_curve() {
    let two = r#"{"curves": [{"kind": "arc", "control_points": [[0,0,0],[1,0,0]]}]}"#;
    let e = CurveSet::from_json_str(two, "two.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("two.json") && e.contains("exactly 3"), "{e}");
    let flat = r#"{"curves": [{"kind": "circle", "control_points": [[0,0,0],[1,0,0],[2,0,0]]}]}"#;
    let e = CurveSet::from_json_str(flat, "flat.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("flat.json") && e.contains("collinear"), "{e}");
    let closed = r#"{"curves": [{"kind": "arc", "closed": true, "control_points": [[0,0,0],[1,1,0],[2,0,0]]}]}"#;
    assert!(CurveSet::from_json_str(closed, "closed.json").is_err());
}
