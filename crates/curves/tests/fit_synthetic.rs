//! The fitter on synthetic edge points with known answers: points sampled
//! every `H` along known curves with Gaussian noise of standard deviation
//! `SIGMA` per coordinate, with and without 10 % uniform outliers.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic

use nalgebra::{Point3, Vector3};
use nef_curves::{Curve, CurveError, CurveKind, CurveSet, FitConfig, FitOutput, fit};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// Sampling step along the curves (world units).
const H: f64 = 0.005;
/// Noise standard deviation per coordinate.
const SIGMA: f64 = 0.002;
/// What the brief allows a fitted curve to stray from the truth.
const TOL: f64 = 2.0 * SIGMA + H;

fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}

fn normal(rng: &mut Pcg64) -> f64 {
    // Box-Muller: enough for test data.
    let u: f64 = rng.random::<f64>().max(1e-300);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Noisy samples every `H` of arc length along `truth`, plus
/// `outlier_fraction` of that count uniform in the padded bounding box.
fn cloud(truth: &[Curve], outlier_fraction: f64, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut pts = Vec::new();
    for c in truth {
        let mut s = c.sample_arc_length(H);
        s.pop(); // a shared corner is sampled once
        for q in s {
            let n = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
            pts.push(q + n * SIGMA);
        }
    }
    let (lo, hi) = pts
        .iter()
        .fold((pts[0], pts[0]), |(l, h), q| (l.inf(q), h.sup(q)));
    let pad = Vector3::repeat(0.1);
    let (lo, hi) = (lo - pad, hi + pad);
    let n_out = (pts.len() as f64 * outlier_fraction).round() as usize;
    for _ in 0..n_out {
        pts.push(p(
            rng.random_range(lo.x..hi.x),
            rng.random_range(lo.y..hi.y),
            rng.random_range(lo.z..hi.z),
        ));
    }
    pts
}

/// Distance from `q` to the nearest point of dense samples `set`.
fn nearest(q: &Point3<f64>, set: &[Point3<f64>]) -> f64 {
    set.iter()
        .map(|s| (s - q).norm())
        .fold(f64::INFINITY, f64::min)
}

fn dense(curves: &[Curve]) -> Vec<Point3<f64>> {
    dense_at(curves, 1.0)
}

/// Samples every `H / 10` of arc length, for shapes scaled by `scale`.
fn dense_at(curves: &[Curve], scale: f64) -> Vec<Point3<f64>> {
    curves
        .iter()
        .flat_map(|c| c.sample_arc_length(scale * H / 10.0))
        .collect()
}

/// Largest distance from a fitted curve sample to the truth, and from a
/// truth sample to the fitted curves.
fn deviations(fitted: &CurveSet, truth: &[Curve]) -> (f64, f64) {
    deviations_at(fitted, truth, 1.0)
}

fn deviations_at(fitted: &CurveSet, truth: &[Curve], scale: f64) -> (f64, f64) {
    let f = dense_at(&fitted.curves, scale);
    let t = dense_at(truth, scale);
    let to_truth = f.iter().map(|q| nearest(q, &t)).fold(0.0, f64::max);
    let (to_fit, at) =
        t.iter()
            .map(|q| (nearest(q, &f), *q))
            .fold(
                (0.0, Point3::origin()),
                |a, b| if b.0 > a.0 { b } else { a },
            );
    if to_fit > TOL {
        eprintln!("worst-covered truth point {at:?} ({to_fit})");
    }
    (to_truth, to_fit)
}

fn run(truth: &[Curve], outliers: f64, seed: u64) -> FitOutput {
    let pts = cloud(truth, outliers, seed);
    fit(&pts, &FitConfig::default()).unwrap()
}

/// The checks every shape shares: accurate curves that cover the truth.
fn check_close(out: &FitOutput, truth: &[Curve], what: &str) {
    let (to_truth, to_fit) = deviations(&out.curves, truth);
    assert!(
        to_truth < TOL,
        "{what}: a fitted sample is {to_truth} from the truth (limit {TOL})"
    );
    // Coverage: every truth point has a fitted curve near it (ends of open
    // curves may stop a little short: one more spacing).
    assert!(
        to_fit < TOL + H,
        "{what}: a truth sample is {to_fit} from the fit {:?}",
        out.curves
    );
    out.curves.validate().unwrap();
}

fn square() -> Vec<Curve> {
    let c = [
        p(0.2, 0.2, 0.5),
        p(0.8, 0.2, 0.5),
        p(0.8, 0.8, 0.5),
        p(0.2, 0.8, 0.5),
    ];
    (0..4).map(|k| Curve::line(c[k], c[(k + 1) % 4])).collect()
}

fn cube_corners() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    for i in 0..8 {
        v.push(p(
            0.2 + 0.6 * f64::from(i & 1),
            0.2 + 0.6 * f64::from((i >> 1) & 1),
            0.2 + 0.6 * f64::from((i >> 2) & 1),
        ));
    }
    v
}

fn cube() -> Vec<Curve> {
    let v = cube_corners();
    let mut edges = Vec::new();
    for a in 0..8 {
        for bit in [1, 2, 4] {
            if a & bit == 0 {
                edges.push(Curve::line(v[a], v[a | bit]));
            }
        }
    }
    edges
}

/// A circle of radius 0.3 as a 64-gon (its chords stray 0.0004 from the
/// circle, far below the noise).
fn circle() -> Vec<Curve> {
    let (c, r) = (p(0.5, 0.5, 0.5), 0.3);
    (0..64)
        .map(|k| {
            let a0 = std::f64::consts::TAU * f64::from(k) / 64.0;
            let a1 = std::f64::consts::TAU * f64::from(k + 1) / 64.0;
            Curve::line(
                c + Vector3::new(a0.cos(), a0.sin(), 0.0) * r,
                c + Vector3::new(a1.cos(), a1.sin(), 0.0) * r,
            )
        })
        .collect()
}

/// The circle's truth as the real circle (distances to it are exact).
fn circle_distance(q: &Point3<f64>) -> f64 {
    let d = q - p(0.5, 0.5, 0.5);
    let radial = (d.x * d.x + d.y * d.y).sqrt() - 0.3;
    (radial * radial + d.z * d.z).sqrt()
}

/// A U: a half circle of radius 0.15 joined tangentially to two lines.
fn u_shape() -> Vec<Curve> {
    let (c, r) = (p(0.5, 0.35, 0.5), 0.15);
    let mut arc = Vec::new();
    for k in 0..32 {
        let a0 = std::f64::consts::PI * (1.0 + f64::from(k) / 32.0);
        let a1 = std::f64::consts::PI * (1.0 + f64::from(k + 1) / 32.0);
        arc.push(Curve::line(
            c + Vector3::new(a0.cos(), a0.sin(), 0.0) * r,
            c + Vector3::new(a1.cos(), a1.sin(), 0.0) * r,
        ));
    }
    let mut all = vec![Curve::line(p(0.35, 0.8, 0.5), p(0.35, 0.35, 0.5))];
    all.extend(arc);
    all.push(Curve::line(p(0.65, 0.35, 0.5), p(0.65, 0.8, 0.5)));
    all
}

fn s_curve() -> Vec<Curve> {
    vec![Curve::cubic([
        p(0.1, 0.3, 0.4),
        p(0.6, 1.0, 0.5),
        p(0.4, -0.2, 0.5),
        p(0.9, 0.6, 0.6),
    ])]
}

/// Each junction joins `ends` curve ends, and every curve end is in one.
fn check_junctions(set: &CurveSet, ends: usize) {
    for j in &set.junctions {
        assert_eq!(j.ends.len(), ends, "{j:?}");
        for e in &j.ends {
            let c = &set.curves[e.curve];
            let q = match e.end {
                nef_curves::End::Start => c.start(),
                nef_curves::End::End => c.end(),
            };
            assert!(
                (q - j.position).norm() < 1e-12,
                "ends are snapped to the junction"
            );
        }
    }
    assert_eq!(set.junctions.len() * ends, 2 * set.len());
}

#[test]
fn square_gives_four_lines_in_a_closed_loop() {
    for outliers in [0.0, 0.1] {
        let out = run(&square(), outliers, 1);
        let what = format!("square, outliers {outliers}");
        assert_eq!(out.curves.len(), 4, "{what}: {:?}", out.curves.curves);
        assert!(
            out.curves
                .curves
                .iter()
                .all(|c| c.kind() == CurveKind::Line),
            "{what}: {:?} {:?}",
            out.curves.curves,
            out.stats
        );
        check_close(&out, &square(), &what);
        check_junctions(&out.curves, 2);
        assert_eq!(out.stats.closed_chains, 1, "{what}");
        for j in &out.curves.junctions {
            let d = square()
                .iter()
                .map(|c| (c.start() - j.position).norm())
                .fold(f64::MAX, f64::min);
            assert!(d < TOL, "{what}: corner {d} off");
        }
    }
}

#[test]
fn cube_gives_twelve_edges_and_eight_three_way_corners() {
    for outliers in [0.0, 0.1] {
        let out = run(&cube(), outliers, 2);
        let what = format!("cube, outliers {outliers}");
        assert_eq!(out.curves.len(), 12, "{what}: {:?}", out.stats);
        assert!(
            out.curves
                .curves
                .iter()
                .all(|c| c.kind() == CurveKind::Line),
            "{what}: {:?}",
            out.curves.curves
        );
        check_close(&out, &cube(), &what);
        assert_eq!(out.curves.junctions.len(), 8, "{what}");
        check_junctions(&out.curves, 3);
        for corner in cube_corners() {
            let d = out
                .curves
                .junctions
                .iter()
                .map(|j| (j.position - corner).norm())
                .fold(f64::MAX, f64::min);
            assert!(
                d < TOL,
                "{what}: corner {corner:?} has no junction within {TOL} ({d})"
            );
        }
    }
}

#[test]
fn circle_gives_one_circle() {
    for outliers in [0.0, 0.1] {
        let out = run(&circle(), outliers, 3);
        let what = format!("circle, outliers {outliers}");
        let set = &out.curves;
        assert_eq!(set.len(), 1, "{what}: {}", set.count_by_kind());
        assert_eq!(set.curves[0].kind(), CurveKind::Circle, "{what}");
        assert!(set.junctions.is_empty(), "{what}: {:?}", set.junctions);
        assert_eq!(out.stats.closed_chains, 1, "{what}");
        assert_eq!((out.stats.circles, out.stats.cubics), (1, 0), "{what}");
        let f = set.curves[0].circle_frame().unwrap();
        assert!(
            (f.center - p(0.5, 0.5, 0.5)).norm() < SIGMA,
            "{what}: {f:?}"
        );
        assert!((f.radius - 0.3).abs() < SIGMA, "{what}: {f:?}");
        for q in dense(&set.curves) {
            let d = circle_distance(&q);
            assert!(d < TOL, "{what}: a sample is {d} off the circle");
        }
        let (_, to_fit) = deviations(set, &circle());
        assert!(to_fit < TOL, "{what}: {to_fit}");
    }
}

#[test]
fn u_shape_gives_two_legs_and_the_arc() {
    // Two legs joined to the half circle tangentially, so where a leg ends
    // and the arc begins is not sharp: a leg may come out as a cubic that
    // takes up to 30 degrees of the arc, which biases the arc's radius, and
    // with outliers a leg may be a nearly straight cubic or arc.
    for outliers in [0.0, 0.1] {
        let out = run(&u_shape(), outliers, 4);
        let what = format!("U, outliers {outliers}");
        let k = out.curves.count_by_kind();
        assert_eq!((out.curves.len(), k.circles), (3, 0), "{what}: {k}");
        check_close(&out, &u_shape(), &what);
        check_junctions_open_chain(&out.curves);
        let bent: Vec<_> = out
            .curves
            .curves
            .iter()
            .filter_map(Curve::circle_frame)
            .filter(|f| f.sweep > 0.5)
            .collect();
        assert_eq!(bent.len(), 1, "{what}: {k}");
        let f = bent[0];
        assert!(
            (f.center - p(0.5, 0.35, 0.5)).norm() < 0.01,
            "{what}: {f:?}"
        );
        assert!((f.radius - 0.15).abs() < 0.01, "{what}: {f:?}");
        assert!(
            f.sweep > 120f64.to_radians() && f.sweep < 185f64.to_radians(),
            "{what}: {f:?}"
        );
    }
}

/// Model selection on noisy chains, over seeds: an arc of any sweep from 60
/// to 300 degrees is one arc of the right circle, a line only lines, and a
/// planar S-wave only cubics (the fitter may split it).
#[test]
fn each_chain_gets_its_primitive_for_every_seed() {
    let c = p(0.5, 0.5, 0.5);
    // A tilted plane, so that no axis is special.
    let e1 = Vector3::new(1.0, 0.2, -0.3).normalize();
    let e2 = e1.cross(&Vector3::new(0.1, 0.3, 1.0)).normalize();
    let r = 0.2;
    for seed in 0..4u64 {
        for deg in [60.0f64, 120.0, 200.0, 300.0] {
            let sweep = deg.to_radians();
            let at = |a: f64| c + (e1 * a.cos() + e2 * a.sin()) * r;
            let truth = vec![Curve::arc(at(0.0), at(0.5 * sweep), at(sweep))];
            let out = run(&truth, 0.0, 10 + seed);
            let what = format!("arc of {deg} degrees, seed {seed}");
            let k = out.curves.count_by_kind();
            assert_eq!((out.curves.len(), k.arcs), (1, 1), "{what}: {k}");
            check_close(&out, &truth, &what);
            let f = out.curves.curves[0].circle_frame().unwrap();
            // A short arc fixes its radius less well (sagitta 0.027 at 60 degrees).
            let r_tol = if deg < 100.0 { 0.1 } else { 0.03 };
            assert!((f.radius - r).abs() < r_tol * r, "{what}: {f:?}");
            assert!((f.sweep - sweep).abs() < 8f64.to_radians(), "{what}: {f:?}");
            let n_tol = if deg < 100.0 { 0.1 } else { 0.05 };
            assert!(
                f.normal.cross(&e1.cross(&e2)).norm() < n_tol,
                "{what}: {f:?}"
            );
        }
        let line = vec![Curve::line(p(0.1, 0.2, 0.3), p(0.8, 0.6, 0.4))];
        let out = run(&line, 0.0, 20 + seed);
        let k = out.curves.count_by_kind();
        assert_eq!(k.lines, out.curves.len(), "line, seed {seed}: {k}");
        let out = run(&s_curve(), 0.0, 30 + seed);
        let k = out.curves.count_by_kind();
        assert_eq!(k.cubics, out.curves.len(), "S, seed {seed}: {k}");
    }
}

/// An open chain: every junction joins two ends; two ends stay free.
fn check_junctions_open_chain(set: &CurveSet) {
    assert!(set.junctions.iter().all(|j| j.ends.len() == 2));
    assert_eq!(set.junctions.len(), set.len() - 1);
}

#[test]
fn s_curve_gives_one_cubic() {
    for outliers in [0.0, 0.1] {
        let out = run(&s_curve(), outliers, 5);
        let what = format!("S, outliers {outliers}");
        assert_eq!(out.curves.len(), 1, "{what}: {:?}", out.curves.curves);
        assert_eq!(out.curves.curves[0].kind(), CurveKind::Cubic);
        check_close(&out, &s_curve(), &what);
    }
}

#[test]
fn same_seed_same_curves_and_other_seed_still_right() {
    let pts = cloud(&square(), 0.1, 6);
    let a = fit(&pts, &FitConfig::default()).unwrap();
    let b = fit(&pts, &FitConfig::default()).unwrap();
    assert_eq!(a.curves, b.curves);
    let c = fit(
        &pts,
        &FitConfig {
            seed: 99,
            ..FitConfig::default()
        },
    )
    .unwrap();
    assert_eq!(c.curves.len(), 4);
}

#[test]
fn scale_does_not_matter() {
    // The same square at 1000 times the size: the same answer, scaled.
    let pts = cloud(&square(), 0.0, 7);
    let big: Vec<Point3<f64>> = pts
        .iter()
        .map(|q| Point3::from(q.coords * 1000.0))
        .collect();
    let a = fit(&pts, &FitConfig::default()).unwrap();
    let b = fit(&big, &FitConfig::default()).unwrap();
    assert_eq!(a.curves.len(), b.curves.len());
    assert!((b.stats.spacing / a.stats.spacing - 1000.0).abs() < 1e-6);
    let (to_truth, _) = deviations(&a.curves, &square());
    let scaled: Vec<Curve> = square()
        .iter()
        .map(|c| c.map_points(|q| Point3::from(q.coords * 1000.0)))
        .collect();
    let (to_truth_big, _) = deviations_at(&b.curves, &scaled, 1000.0);
    assert!(to_truth_big < 1000.0 * TOL && to_truth < TOL);
}

#[test]
fn bad_input_is_a_clear_error() {
    let cfg = FitConfig::default();
    assert!(matches!(fit(&[], &cfg), Err(CurveError::NoPoints)));
    let few: Vec<Point3<f64>> = (0..5).map(|i| p(f64::from(i), 0.0, 0.0)).collect();
    let e = fit(&few, &cfg).unwrap_err();
    assert!(
        matches!(e, CurveError::TooFewPoints { found: 5, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("at least"));
    let mut nan = cloud(&square(), 0.0, 8);
    nan[17].y = f64::NAN;
    let e = fit(&nan, &cfg).unwrap_err();
    assert!(matches!(e, CurveError::NonFinitePoint { index: 17 }), "{e}");
    let mut inf = cloud(&square(), 0.0, 8);
    inf[3].z = f64::NEG_INFINITY;
    assert!(matches!(
        fit(&inf, &cfg),
        Err(CurveError::NonFinitePoint { index: 3 })
    ));
    let same = vec![p(1.0, 2.0, 3.0); 100];
    assert!(matches!(
        fit(&same, &cfg),
        Err(CurveError::DegenerateCloud { .. })
    ));
    let bad = FitConfig {
        spacing: Some(-1.0),
        ..FitConfig::default()
    };
    let e = fit(&cloud(&square(), 0.0, 8), &bad).unwrap_err();
    assert!(
        matches!(e, CurveError::InvalidConfig { .. }) && e.to_string().contains("spacing"),
        "{e}"
    );
}

/// Pure noise is no error. In units of the point spacing, uniform noise
/// looks like a thick tube everywhere, so a few short curves may come out
/// (the line check in stage 1 refuses most); the result must still be valid.
#[test]
fn pure_noise_is_no_error() {
    let cfg = FitConfig::default();
    let mut rng = Pcg64::seed_from_u64(9);
    let noise: Vec<Point3<f64>> = (0..300)
        .map(|_| p(rng.random(), rng.random(), rng.random()))
        .collect();
    let out = fit(&noise, &cfg).unwrap();
    out.curves.validate().unwrap();
    assert!(out.curves.len() <= 6, "{}", out.curves.len());
}

/// 2,000 points drawn at random on a unit square's four edges, noise 0.003:
/// one closed loop of 4 lines with 4 two-curve junctions at the corners, for
/// every one of 20 seeds.
#[test]
fn a_random_square_closes_for_every_seed() {
    let corners = [
        p(0.0, 0.0, 0.0),
        p(1.0, 0.0, 0.0),
        p(1.0, 1.0, 0.0),
        p(0.0, 1.0, 0.0),
    ];
    let mut failures = Vec::new();
    for seed in 0..20u64 {
        let mut rng = Pcg64::seed_from_u64(1000 + seed);
        let pts: Vec<Point3<f64>> = (0..2000)
            .map(|_| {
                let s: f64 = rng.random_range(0.0..4.0);
                let k = (s.floor() as usize).min(3);
                let (a, b) = (corners[k], corners[(k + 1) % 4]);
                let n = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
                a + (b - a) * (s - k as f64) + n * 0.003
            })
            .collect();
        let out = fit(&pts, &FitConfig::default()).unwrap();
        let k = out.curves.count_by_kind();
        let worst_corner = corners
            .iter()
            .map(|c| {
                out.curves
                    .junctions
                    .iter()
                    .map(|j| (j.position - c).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0f64, f64::max);
        let ok = k.lines == 4
            && out.curves.len() == 4
            && out.curves.junctions.len() == 4
            && out.curves.junctions.iter().all(|j| j.ends.len() == 2)
            && out.stats.closed_chains == 1
            && worst_corner < 0.01;
        if !ok {
            failures.push(format!(
                "seed {seed}: {k}, {} junctions, {} closed, corner off by {worst_corner:.4}",
                out.curves.junctions.len(),
                out.stats.closed_chains
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Three plates of thickness 0.1 joined at a corner, as ABC 00000325: the
/// edges every view shows, and the three concave inner creases from
/// (0.1, 0.1, 0.1), which renders of one shade on both faces do not show.
fn three_plates() -> (Vec<Curve>, Vec<Curve>) {
    let l = |a: [f64; 3], b: [f64; 3]| Curve::line(p(a[0], a[1], a[2]), p(b[0], b[1], b[2]));
    let visible = vec![
        l([1.0, 0.0, 0.0], [1.0, 1.0, 0.0]),
        l([1.0, 1.0, 0.0], [0.0, 1.0, 0.0]),
        l([0.0, 1.0, 0.0], [0.0, 0.0, 0.0]),
        l([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
        l([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        l([1.0, 0.0, 0.0], [1.0, 0.0, 1.0]),
        l([0.0, 1.0, 0.0], [0.0, 1.0, 1.0]),
        l([0.0, 0.0, 1.0], [1.0, 0.0, 1.0]),
        l([0.0, 0.0, 1.0], [0.0, 1.0, 1.0]),
        l([1.0, 0.0, 1.0], [1.0, 0.1, 1.0]),
        l([1.0, 0.1, 1.0], [0.1, 0.1, 1.0]),
        l([0.1, 0.1, 1.0], [0.1, 1.0, 1.0]),
        l([0.1, 1.0, 1.0], [0.0, 1.0, 1.0]),
        l([1.0, 0.1, 1.0], [1.0, 0.1, 0.1]),
        l([1.0, 0.1, 0.1], [1.0, 1.0, 0.1]),
        l([1.0, 1.0, 0.1], [1.0, 1.0, 0.0]),
        l([1.0, 1.0, 0.1], [0.1, 1.0, 0.1]),
        l([0.1, 1.0, 0.1], [0.1, 1.0, 1.0]),
    ];
    let hidden = vec![
        l([0.1, 0.1, 0.1], [1.0, 0.1, 0.1]),
        l([0.1, 0.1, 0.1], [0.1, 1.0, 0.1]),
        l([0.1, 0.1, 0.1], [0.1, 0.1, 1.0]),
    ];
    (visible, hidden)
}

/// The fitter adds the three hidden creases, meeting in one junction at the
/// hidden corner, from the points of the visible edges alone, and every
/// corner joins three lines; with the step off, the creases are missing.
#[test]
fn three_plates_get_their_hidden_creases() {
    let (visible, hidden) = three_plates();
    let pts = cloud(&visible, 0.0, 3);
    let out = fit(&pts, &FitConfig::default()).unwrap();
    let mut truth = visible.clone();
    truth.extend(hidden.iter().cloned());
    let (to_truth, to_fit) = deviations(&out.curves, &truth);
    assert!(
        to_truth < TOL,
        "a fitted sample is {to_truth} from the truth"
    );
    assert!(to_fit < TOL + H, "a truth sample is {to_fit} from the fit");
    // The three creases, and short visible edges the points hold too few
    // of (the plates' 0.1-long end edges) where their corners miss one.
    assert!(out.stats.hidden_creases >= 3, "{:?}", out.curves);
    assert_eq!(out.curves.count_by_kind().lines, out.curves.len());
    let corner = p(0.1, 0.1, 0.1);
    let at_corner = out
        .curves
        .junctions
        .iter()
        .find(|j| (j.position - corner).norm() < TOL)
        .expect("a junction at the hidden corner");
    assert_eq!(at_corner.ends.len(), 3);
    assert!(out.curves.junctions.iter().all(|j| j.ends.len() == 3));
    assert_eq!(out.curves.junctions.len(), 14);
    out.curves.validate().unwrap();

    let mut off = FitConfig::default();
    if let Some(c) = off.cleanup.as_mut() {
        c.hidden_creases = false;
    }
    let plain = fit(&pts, &off).unwrap();
    assert_eq!(plain.stats.hidden_creases, 0);
    let hidden_dense = dense(&hidden);
    let fitted = dense(&plain.curves.curves);
    let missed = hidden_dense
        .iter()
        .filter(|q| nearest(q, &fitted) > TOL + H)
        .count();
    assert!(
        missed * 2 > hidden_dense.len(),
        "{missed} of {}",
        hidden_dense.len()
    );
}
