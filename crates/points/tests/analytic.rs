//! Every method on analytic tube fields whose exact answer is known: segments, a circle and
//! the 12 edges of a box. Distances are in world units; the grid is 96^3 over [-0.1, 1.1]^3
//! (cell 0.0125) unless said otherwise.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::{AtomicUsize, Ordering};

use nef_curves::{Curve, CurveSet};
use nef_eval::{GroundTruth, NearestIndex, Protocols, evaluate_points};
use nef_field::EdgeDensity;
use nef_geometry::{Aabb, Point3, Vector3};
use nef_points::analytic::{Primitive, TubeField, box_edges};
use nef_points::{ExtractConfig, Method, PointsError, extract};

fn bounds() -> Aabb {
    Aabb::cube(-0.1, 1.1).unwrap()
}

const RES: usize = 96;
const CELL: f64 = 1.2 / RES as f64;

fn segments() -> Vec<Primitive> {
    let p = Point3::new;
    vec![
        // Axis-aligned, diagonal in a plane, and fully oblique.
        Primitive::Segment {
            a: p(0.1, 0.2, 0.3),
            b: p(0.9, 0.2, 0.3),
        },
        Primitive::Segment {
            a: p(0.2, 0.4, 0.8),
            b: p(0.7, 0.9, 0.8),
        },
        Primitive::Segment {
            a: p(0.15, 0.85, 0.1),
            b: p(0.8, 0.45, 0.6),
        },
    ]
}

fn circle() -> Vec<Primitive> {
    vec![Primitive::Circle {
        centre: Point3::new(0.5, 0.5, 0.5),
        normal: Vector3::new(1.0, 2.0, 3.0).normalize(),
        radius: 0.3,
    }]
}

/// The primitives as exact curves, for the evaluation protocols and completeness.
fn curves(prims: &[Primitive]) -> CurveSet {
    CurveSet::new(
        prims
            .iter()
            .map(|p| match *p {
                Primitive::Segment { a, b } => Curve::line(a, b),
                Primitive::Circle {
                    centre,
                    normal,
                    radius,
                } => {
                    let u = normal.cross(&Vector3::x()).normalize();
                    let v = normal.cross(&u);
                    let pts = (0..=720)
                        .map(|k| {
                            let t = k as f64 / 720.0 * std::f64::consts::TAU;
                            centre + radius * (t.cos() * u + t.sin() * v)
                        })
                        .collect();
                    Curve::Polyline { points: pts }
                }
            })
            .collect(),
    )
}

#[derive(Debug)]
struct Score {
    #[allow(dead_code)] // shown in failure messages
    n: usize,
    max: f64,
    mean: f64,
    /// Largest distance from a truth sample to the nearest point.
    gap: f64,
    /// Largest distance from the curves of a point near a free segment end.
    ends: f64,
}

/// Distance to the nearest primitive, and whether the point is in the region of a free
/// segment end (nearest curve point within `end` of the end, or beyond it), where the
/// tube's round cap makes the ridge ill-defined.
fn distance_and_end(prims: &[Primitive], p: &Point3<f64>, end: f64) -> (f64, bool) {
    let mut best = (f64::INFINITY, false);
    for q in prims {
        let d = q.distance(p);
        if d < best.0 {
            let near_end = match q {
                Primitive::Segment { a, b } => {
                    let ab = b - a;
                    let s = (p - a).dot(&ab) / ab.norm();
                    s < end || s > ab.norm() - end
                }
                Primitive::Circle { .. } => false,
            };
            best = (d, near_end);
        }
    }
    best
}

fn score(field: &TubeField, cloud: &[Point3<f64>]) -> Score {
    let de: Vec<(f64, bool)> = cloud
        .iter()
        .map(|p| distance_and_end(&field.primitives, p, 2.0 * field.sigma))
        .collect();
    let d: Vec<f64> = de.iter().filter(|x| !x.1).map(|x| x.0).collect();
    let ends = de.iter().filter(|x| x.1).map(|x| x.0).fold(0.0, f64::max);
    let truth = curves(&field.primitives).sample_arc_length(0.002);
    let gaps = NearestIndex::new(cloud).distances(&truth);
    Score {
        n: cloud.len(),
        max: d.iter().copied().fold(0.0, f64::max),
        mean: d.iter().sum::<f64>() / d.len() as f64,
        gap: gaps.iter().copied().fold(0.0, f64::max),
        ends,
    }
}

fn run(field: &TubeField, cfg: &ExtractConfig) -> Score {
    let out = extract(field, &bounds(), cfg, None).unwrap();
    assert_eq!(
        out.cloud.property("density").unwrap().len(),
        out.cloud.len()
    );
    let s = score(field, &out.cloud.points);
    eprintln!(
        "{} refine={}: {s:?} {:?}",
        cfg.method,
        cfg.refine.is_some(),
        out.stats
    );
    s
}

/// The defaults, except a density floor of 0.3: Canny's and LoG's smoothing (sigma = 1
/// voxel) halves the peak of these tubes of width 1 cell, below the default floor of 0.5.
fn cfg(method: Method, refine: bool) -> ExtractConfig {
    let mut c = ExtractConfig {
        resolution: RES,
        min_density: 0.3,
        ..ExtractConfig::with_method(method)
    };
    if !refine {
        c.refine = None;
    }
    c
}

#[test]
fn threshold_without_refinement_stays_inside_the_tube_and_covers_the_edges() {
    for prims in [segments(), circle()] {
        let f = TubeField::new(prims, CELL);
        let s = run(&f, &cfg(Method::Threshold, false));
        // Voxel centres with density > 0.7 lie within the 0.7 radius by construction.
        assert!(s.max < f.radius_at(0.7) + 1e-6, "{s:?}");
        assert!(s.gap < f.radius_at(0.7) + CELL, "{s:?}");
    }
}

#[test]
fn every_method_with_refinement_lands_on_the_centre_line() {
    for prims in [segments(), circle()] {
        let f = TubeField::new(prims, CELL);
        for m in Method::ALL {
            let s = run(&f, &cfg(m, true));
            assert!(s.mean < 0.01 * CELL, "{m}: {s:?}");
            assert!(s.max < 0.05 * CELL, "{m}: {s:?}");
            assert!(s.ends < 2.0 * CELL, "{m}: {s:?}");
            assert!(s.gap < 1.0 * CELL, "{m}: {s:?}");
        }
    }
}

#[test]
fn gradient_methods_without_refinement_pick_the_centre_not_the_walls() {
    // A wide tube (sigma = 2 cells): its walls, where the gradient peaks, are 2 cells off the
    // edge, while the voxels the centre line passes through are within sqrt(3)/2 cell of it.
    for prims in [segments(), circle()] {
        let f = TubeField::new(prims, 2.0 * CELL);
        for m in [Method::Sobel, Method::Canny, Method::Log] {
            let s = run(&f, &cfg(m, false));
            assert!(s.max < 0.9 * CELL, "{m}: {s:?}");
            assert!(s.mean < 0.6 * CELL, "{m}: {s:?}");
            assert!(s.gap < 1.0 * CELL, "{m}: {s:?}");
        }
    }
}

#[test]
fn box_edges_score_on_both_protocols() {
    let prims = box_edges(Point3::new(0.2, 0.25, 0.3), Point3::new(0.8, 0.75, 0.7));
    let f = TubeField::new(prims, 0.01);
    let gt = GroundTruth::from_curves(&curves(&f.primitives));
    for m in Method::ALL {
        let c = ExtractConfig {
            resolution: 128,
            min_density: 0.3, // tubes about 1 cell wide, as in `cfg`
            ..ExtractConfig::with_method(m)
        };
        let out = extract(&f, &bounds(), &c, None).unwrap();
        let e = evaluate_points(&out.cloud.points, &gt, Protocols::Both);
        let (nef, strict) = (e.nef.unwrap(), e.strict.unwrap());
        eprintln!(
            "box {m}: {} pts, NEF CD {:.5} F {:.4}; strict acc {:.3} comp {:.3} F@0.005 {:.2}",
            out.cloud.len(),
            nef.chamfer,
            nef.fscore,
            strict.accuracy,
            strict.completeness,
            strict.fscore(0.005).unwrap()
        );
        assert!(nef.fscore > 0.99, "{m}: {nef:?}");
        assert!(strict.fscore(0.005).unwrap() > 95.0, "{m}: {strict:?}");
    }
}

/// Counts density calls, and returns zero density.
struct Counting(AtomicUsize);

impl EdgeDensity for Counting {
    fn density(&self, p: &[[f32; 3]], e: &mut [f32]) {
        self.0.fetch_add(p.len(), Ordering::Relaxed);
        e.fill(0.0);
    }
}

#[test]
fn memory_guard_refuses_before_querying() {
    let f = Counting(AtomicUsize::new(0));
    let c = ExtractConfig {
        resolution: 8192,
        memory_budget: 256 << 20,
        ..ExtractConfig::with_method(Method::Canny)
    };
    let e = extract(&f, &bounds(), &c, None).unwrap_err();
    assert!(matches!(e, PointsError::MemoryBudget { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("8192x8192x8192") && msg.contains("256 MiB"),
        "{msg}"
    );
    assert_eq!(f.0.load(Ordering::Relaxed), 0);
}

#[test]
fn too_many_candidates_are_refused_during_the_sweep() {
    let f = TubeField::new(segments(), CELL);
    let c = ExtractConfig {
        density_threshold: 0.0,
        memory_budget: 1 << 20,
        ..cfg(Method::Threshold, false)
    };
    let e = extract(&f, &bounds(), &c, None).unwrap_err();
    assert!(matches!(e, PointsError::TooManyPoints { .. }), "{e}");
}

#[test]
fn an_empty_field_is_a_clear_error() {
    let f = Counting(AtomicUsize::new(0));
    for m in Method::ALL {
        let e = extract(
            &f,
            &bounds(),
            &ExtractConfig {
                resolution: 16,
                ..cfg(m, true)
            },
            None,
        )
        .unwrap_err();
        assert!(matches!(e, PointsError::NoPoints { .. }), "{e}");
        assert!(e.to_string().contains(m.name()), "{e}");
    }
}

#[test]
fn results_do_not_depend_on_batch_size_and_progress_counts_slabs() {
    let f = TubeField::new(circle(), CELL);
    let seen = AtomicUsize::new(0);
    let a = extract(
        &f,
        &bounds(),
        &ExtractConfig {
            batch: 333,
            ..cfg(Method::Canny, true)
        },
        None,
    )
    .unwrap();
    let b = extract(
        &f,
        &bounds(),
        &cfg(Method::Canny, true),
        Some(&|done, total| {
            assert!(done <= total && total == RES);
            seen.fetch_add(1, Ordering::Relaxed);
        }),
    )
    .unwrap();
    assert_eq!(a.cloud, b.cloud);
    assert_eq!(seen.load(Ordering::Relaxed), RES);
}

#[test]
fn method_names_parse() {
    for m in Method::ALL {
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
    assert_eq!("Canny".parse::<Method>().unwrap(), Method::Canny);
    let e = "prewitt".parse::<Method>().unwrap_err().to_string();
    assert!(
        e.contains("prewitt") && e.contains("threshold, sobel, canny, log"),
        "{e}"
    );
}

#[test]
fn bad_settings_are_refused() {
    let f = TubeField::new(circle(), CELL);
    for c in [
        ExtractConfig {
            resolution: 2,
            ..Default::default()
        },
        ExtractConfig {
            density_threshold: 1.5,
            ..Default::default()
        },
        ExtractConfig {
            sigma: 0.0,
            ..Default::default()
        },
        ExtractConfig {
            batch: 0,
            ..Default::default()
        },
    ] {
        let e = extract(&f, &bounds(), &c, None).unwrap_err();
        assert!(matches!(e, PointsError::InvalidConfig { .. }), "{e}");
    }
    let flat = Aabb::new(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0)).unwrap();
    let e = extract(&f, &flat, &ExtractConfig::default(), None).unwrap_err();
    assert!(e.to_string().contains("flat"), "{e}");
}
