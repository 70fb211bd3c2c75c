//! Built-in objects: exact curves on closed meshes, and the curves are exactly the sharp
//! (dihedral > 20 degrees) mesh edges.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};
use nef_curves::Curve;
use nef_synth::{Mesh, ObjectSpec, SynthError, build, builtin_objects};

/// Dihedral angle above which a mesh edge counts as sharp in these checks. Every sharp
/// edge of the built-ins bends by 30 degrees or more; facets of curved surfaces by < 3.
const SHARP_DEG: f64 = 20.0;

fn closest_on_triangle(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> f64 {
    // Distance to the plane when the projection falls inside, else to the edges.
    let n = (b - a).cross(&(c - a));
    let nn = n.norm();
    if nn > 0.0 {
        let n = n / nn;
        let d = (p - a).dot(&n);
        let q = p - n * d;
        let inside = [(a, b), (b, c), (c, a)]
            .iter()
            .all(|(u, v)| (*v - *u).cross(&(q - *u)).dot(&n) >= 0.0);
        if inside {
            return d.abs();
        }
    }
    [(a, b), (b, c), (c, a)]
        .iter()
        .map(|(u, v)| seg_dist(p, u, v))
        .fold(f64::INFINITY, f64::min)
}

fn seg_dist(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

fn mesh_dist(mesh: &Mesh, p: &Point3<f64>) -> f64 {
    (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            closest_on_triangle(p, &a, &b, &c)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Sample points of a curve: its vertices and 9 points inside each line/segment.
fn samples(c: &Curve) -> Vec<Point3<f64>> {
    let pts = c.control_points().into_owned();
    let mut out = Vec::new();
    for w in pts.windows(2) {
        for k in 0..10 {
            out.push(w[0] + (w[1] - w[0]) * (k as f64 / 10.0));
        }
    }
    out.extend(pts.last().copied());
    out
}

/// Sharp edges of a closed mesh; panics when an edge does not have exactly two faces or
/// the orientation is inconsistent.
fn sharp_edges(mesh: &Mesh, name: &str) -> Vec<(Point3<f64>, Point3<f64>)> {
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let e = (tri[k], tri[(k + 1) % 3]);
            assert!(
                directed.insert(e, t).is_none(),
                "{name}: directed edge {e:?} used twice"
            );
        }
    }
    let mut out = Vec::new();
    for (&(a, b), &t) in &directed {
        let Some(&u) = directed.get(&(b, a)) else {
            panic!("{name}: edge ({a}, {b}) has one face (mesh not closed)");
        };
        if a < b {
            let cos = mesh
                .face_normal(t)
                .dot(&mesh.face_normal(u))
                .clamp(-1.0, 1.0);
            if cos.acos().to_degrees() > SHARP_DEG {
                out.push((mesh.vertices[a as usize], mesh.vertices[b as usize]));
            }
        }
    }
    out
}

#[test]
fn builtin_curves_are_exactly_the_sharp_mesh_edges() {
    let specs = builtin_objects();
    assert!(specs.len() >= 20);
    let mut names = std::collections::HashSet::new();
    for spec in &specs {
        assert!(
            names.insert(spec.name.clone()),
            "duplicate name {}",
            spec.name
        );
        let obj = build(spec).unwrap();
        let name = &spec.name;
        // Normalised into the unit cube, centred at 0.5, longest side 1.
        let (lo, hi) = obj.mesh.bounds().unwrap();
        assert!(((hi - lo).max() - 1.0).abs() < 1e-12, "{name}");
        let mid = nalgebra::center(&lo, &hi);
        assert!((mid - Point3::new(0.5, 0.5, 0.5)).norm() < 1e-12, "{name}");
        assert!(!obj.curves.is_empty(), "{name}");
        obj.curves.validate().unwrap();
        for solid in &obj.solids {
            let sharp = sharp_edges(&solid.mesh, name);
            // Every curve sample lies on the mesh and on a sharp edge.
            for c in &solid.curves {
                for p in c.control_points().iter() {
                    assert!(mesh_dist(&solid.mesh, p) < 1e-6, "{name}: {p} off the mesh");
                }
                for p in samples(c) {
                    let d = sharp
                        .iter()
                        .map(|(a, b)| seg_dist(&p, a, b))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        d < 1e-9,
                        "{name}: curve point {p} is {d} from the nearest sharp edge"
                    );
                }
            }
            // Every sharp edge is covered by a curve.
            for (a, b) in &sharp {
                for p in [*a, nalgebra::center(a, b), *b] {
                    let d = solid
                        .curves
                        .iter()
                        .flat_map(|c| {
                            let pts = c.control_points().into_owned();
                            pts.windows(2)
                                .map(|w| seg_dist(&p, &w[0], &w[1]))
                                .collect::<Vec<_>>()
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        d < 1e-9,
                        "{name}: sharp edge point {p} not on any curve ({d})"
                    );
                }
            }
        }
        // The solids' union: also on the whole mesh.
        for c in &obj.curves.curves {
            assert!(c.is_finite());
        }
    }
}

#[test]
fn curve_counts_of_builtins() {
    // (name, lines, polylines)
    let want: &[(&str, usize, usize)] = &[
        ("box", 12, 0),
        ("cube", 12, 0),
        ("plate", 12, 0),
        ("triangular-prism", 9, 0),
        ("hex-prism", 18, 0),
        ("octagonal-prism", 24, 0),
        ("l-bracket", 18, 0),
        ("t-beam", 24, 0),
        ("star-prism", 30, 0),
        ("pyramid", 8, 0),
        ("pyramid-frustum", 15, 0),
        ("chamfered-block", 20, 0),
        ("block-on-block", 24, 0),
        ("stepped-tower", 36, 0),
        ("two-blocks", 24, 0),
        ("cylinder", 0, 2),
        ("tube", 0, 4),
        ("cone", 0, 1),
        ("frustum", 0, 2),
        ("hex-nut", 18, 2),
        ("box-with-bore", 12, 2),
        ("rounded-block", 8, 8),
        ("filleted-cylinder", 0, 1),
        ("cylinder-on-block", 12, 2),
        ("stepped-shaft", 0, 6),
        ("block-and-cylinder", 12, 2),
    ];
    let specs = builtin_objects();
    assert_eq!(specs.len(), want.len());
    for (spec, &(name, lines, polys)) in specs.iter().zip(want) {
        assert_eq!(spec.name, name);
        let k = build(spec).unwrap().curves.count_by_kind();
        assert_eq!(
            (k.lines, k.polylines, k.cubics),
            (lines, polys, 0),
            "{name}"
        );
    }
}

#[test]
fn box_has_twelve_lines_of_the_right_lengths() {
    let spec = builtin_objects()
        .into_iter()
        .find(|s| s.name == "box")
        .unwrap();
    let obj = build(&spec).unwrap();
    let mut lens: Vec<f64> = obj
        .curves
        .curves
        .iter()
        .map(|c| c.arc_length() / obj.scale)
        .collect();
    lens.sort_by(f64::total_cmp);
    let mut want = [[0.5; 4], [0.7; 4], [1.0; 4]].concat();
    want.sort_by(f64::total_cmp);
    for (g, w) in lens.iter().zip(&want) {
        assert!((g - w).abs() < 1e-12, "{lens:?}");
    }
}

#[test]
fn circles_are_closed_and_within_1e4_of_the_true_circle() {
    let spec: ObjectSpec = serde_json::from_str(
        r#"{"name": "c", "shape": {"kind": "cylinder", "radius": 0.5, "height": 0.4}}"#,
    )
    .unwrap();
    let obj = build(&spec).unwrap();
    assert_eq!(obj.curves.len(), 2);
    for c in &obj.curves.curves {
        let Curve::Polyline { points } = c else {
            panic!("not a polyline")
        };
        assert_eq!(points.first(), points.last());
        // Axis along z: radius 0.5 * scale (= 0.5, the diameter is the longest side).
        let centre = Point3::new(0.5, 0.5, points[0].z);
        for w in points.windows(2) {
            for p in [w[0], nalgebra::center(&w[0], &w[1])] {
                let r = (p - centre).xy().norm();
                assert!((r - 0.5).abs() < 1e-4, "radius {r}");
            }
        }
        assert!((c.arc_length() - std::f64::consts::PI).abs() < 1e-4);
    }
    // Rotations keep circles circular: every vertex at the same distance from the centroid.
    let tilted: ObjectSpec = serde_json::from_str(
        r#"{"name": "c", "shape": {"kind": "cylinder", "radius": 0.5, "height": 0.4},
            "transform": {"rotate_deg": [30, 40, 50]}}"#,
    )
    .unwrap();
    let obj = build(&tilted).unwrap();
    let Curve::Polyline { points } = &obj.curves.curves[0] else {
        panic!()
    };
    let n = points.len() - 1;
    let c = points[..n]
        .iter()
        .fold(Vector3::zeros(), |s, p| s + p.coords)
        / n as f64;
    let r0 = (points[0].coords - c).norm();
    assert!(
        points
            .iter()
            .all(|p| ((p.coords - c).norm() - r0).abs() < 1e-12)
    );
}

fn parse(json: &str) -> Result<ObjectSpec, SynthError> {
    ObjectSpec::from_json_str(json, "spec.json".as_ref())
}

#[test]
fn bad_specs_give_clear_errors() {
    let e = parse(r#"{"name": "x", "shape": {"kind": "torus", "radius": 1}}"#).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("spec.json") && msg.contains("torus"), "{msg}");
    let e = parse(r#"{"name": "x", "shape": {"kind": "box", "size": [1, 1, 1], "colour": 3}}"#)
        .unwrap_err();
    assert!(e.to_string().contains("colour"), "{e}");

    let cases = [
        (r#"{"kind": "box", "size": [1, 0, 1]}"#, "size y"),
        (r#"{"kind": "box", "size": [1, 1, -1]}"#, "size z"),
        (
            r#"{"kind": "cylinder", "radius": 0.5, "height": 1, "bore": 0.6}"#,
            "bore",
        ),
        (
            r#"{"kind": "prism", "sides": 2, "radius": 1, "height": 1}"#,
            "sides",
        ),
        (
            r#"{"kind": "extrusion", "polygon": [[0,0],[1,1],[1,0],[0,1]], "height": 1}"#,
            "cross",
        ),
        (
            r#"{"kind": "extrusion", "polygon": [[0,0],[1,0]], "height": 1}"#,
            "3 corners",
        ),
        (
            r#"{"kind": "chamfered_box", "size": [1, 1, 1], "chamfer": 0.6}"#,
            "chamfer",
        ),
        (
            r#"{"kind": "rounded_box", "size": [1, 1, 1], "radius": 0.5}"#,
            "fillet radius",
        ),
        (
            r#"{"kind": "filleted_cylinder", "radius": 0.5, "height": 1, "fillet": 0.5}"#,
            "fillet",
        ),
        (
            r#"{"kind": "cone", "bottom_radius": 0.5, "top_radius": -1, "height": 1}"#,
            "top_radius",
        ),
        (r#"{"kind": "stack", "parts": []}"#, "no parts"),
        (
            r#"{"kind": "stack", "parts": [{"shape": {"kind": "box", "size": [1, 1, 1]}}, {"shape": {"kind": "box", "size": [1, 0.5, 1]}}]}"#,
            "touch",
        ),
        (
            r#"{"kind": "stack", "parts": [{"shape": {"kind": "cone", "bottom_radius": 1, "top_radius": 0, "height": 1}}, {"shape": {"kind": "box", "size": [1, 1, 1]}}]}"#,
            "apex",
        ),
        (
            r#"{"kind": "union", "parts": [{"shape": {"kind": "box", "size": [1, 1, 1]}}, {"shape": {"kind": "box", "size": [1, 1, 1]}, "transform": {"translate": [0.5, 0, 0]}}]}"#,
            "overlap",
        ),
    ];
    for (shape, needle) in cases {
        let spec = parse(&format!(r#"{{"name": "bad", "shape": {shape}}}"#)).unwrap();
        let msg = build(&spec).unwrap_err().to_string();
        assert!(
            msg.contains("bad") && msg.contains(needle),
            "{shape}: {msg}"
        );
    }
    let spec = parse(
        r#"{"name": "x", "shape": {"kind": "box", "size": [1, 1, 1]}, "transform": {"scale": 0}}"#,
    )
    .unwrap();
    assert!(build(&spec).unwrap_err().to_string().contains("scale"));
}

#[test]
fn spec_json_round_trips() {
    for spec in builtin_objects() {
        let back = parse(&spec.to_json_string()).unwrap();
        assert_eq!(back, spec);
    }
}

#[test]
fn spec_and_suite_files_report_the_bad_file() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("weird.json");
    std::fs::write(&spec, r#"{"name": "w", "shape": {"kind": "klein_bottle"}}"#).unwrap();
    let msg = ObjectSpec::read_json(&spec).unwrap_err().to_string();
    assert!(
        msg.contains("weird.json") && msg.contains("klein_bottle"),
        "{msg}"
    );
    let suite = dir.path().join("suite.json");
    std::fs::write(
        &suite,
        r#"{"name": "s", "objects": [{"file": "weird.json"}]}"#,
    )
    .unwrap();
    let msg = nef_synth::Suite::read(&suite).unwrap_err().to_string();
    assert!(
        msg.contains("weird.json") && msg.contains("klein_bottle"),
        "{msg}"
    );
    let missing = ObjectSpec::read_json(dir.path().join("nope.json"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("nope.json"), "{missing}");
    // A wrong line-only mark is caught by `check`.
    std::fs::write(
        &spec,
        r#"{"name": "c", "shape": {"kind": "cylinder", "radius": 1, "height": 1}}"#,
    )
    .unwrap();
    std::fs::write(
        &suite,
        r#"{"name": "s", "objects": [{"file": "weird.json", "line_only": true}]}"#,
    )
    .unwrap();
    let msg = nef_synth::Suite::read(&suite)
        .unwrap()
        .check()
        .unwrap_err()
        .to_string();
    assert!(msg.contains("line_only"), "{msg}");
}
