//! Model selection between cubics and circular arcs, and merging arcs of
//! one circle into longer arcs and full circles (normalised frame).
//!
//! The criterion is the one the chord test uses for lines: a simpler
//! primitive replaces the cubic when the points the cubic explains lie at
//! most a fixed tolerance (in spacings) farther from it on average. An arc
//! has 7 degrees of freedom against the cubic's 12, so a tolerance of a few
//! hundredths of a spacing is the complexity penalty.

use nalgebra::Point3;

use super::cleanup::{JunctionOut, Piece};
use super::geom::{cross, lerp, norm, scale, seg_dist2};
use super::index::{KdIndex, P3, dot, sub};
use super::optim::eval_ctrl;
use crate::CircleFrame;

fn pt(p: &P3) -> Point3<f64> {
    Point3::new(p[0], p[1], p[2])
}

fn p3(p: &Point3<f64>) -> P3 {
    [p.x, p.y, p.z]
}

/// The circle of an arc piece (`full`: a circle piece).
pub(crate) fn frame(points: &[P3; 3], full: bool) -> Option<CircleFrame> {
    CircleFrame::through(&pt(&points[0]), &pt(&points[1]), &pt(&points[2]), full)
}

/// Dense samples (about two per spacing) of an arc or circle piece.
pub(crate) fn dense_arc(points: &[P3; 3], full: bool) -> Vec<P3> {
    match frame(points, full) {
        Some(f) => {
            let n = ((f.length() * 2.0).ceil() as usize + 1).clamp(8, 4096);
            (0..n)
                .map(|k| p3(&f.at(k as f64 / (n - 1) as f64)))
                .collect()
        }
        None => points.to_vec(),
    }
}

/// Distances from the points `idx` of `targets` to the polyline through a
/// curve's dense samples (the nearest sample's two segments), so that the
/// sampling step adds no floor to them.
fn curve_distances<'a>(
    samples: &'a [P3],
    targets: &'a [P3],
    idx: &'a [u32],
) -> impl Iterator<Item = f64> + 'a {
    let tree = (!samples.is_empty()).then(|| KdIndex::new(samples));
    idx.iter().filter_map(move |&i| {
        let q = &targets[i as usize];
        let (k, d2) = tree.as_ref()?.nearest(q)?;
        let mut best = d2;
        if k > 0 {
            best = best.min(seg_dist2(q, &samples[k - 1], &samples[k]));
        }
        if k + 1 < samples.len() {
            best = best.min(seg_dist2(q, &samples[k], &samples[k + 1]));
        }
        Some(best.sqrt())
    })
}

/// Mean distance from the points `idx` of `targets` to a curve given by
/// dense samples (0 for no points).
pub(crate) fn mean_sample_distance(samples: &[P3], targets: &[P3], idx: &[u32]) -> f64 {
    if idx.is_empty() || samples.is_empty() {
        return 0.0;
    }
    curve_distances(samples, targets, idx).sum::<f64>() / idx.len() as f64
}

/// The arc through the cubic's ends (a `free` end, in no junction, moved onto
/// the points' least-squares circle) that best fits the points it explains,
/// if it explains them about as well as the cubic (mean distance at most
/// `tol` spacings more, or the Bayesian information criterion prefers it)
/// and stays within `4 max(tol, 0.5)` spacings of the cubic everywhere.
///
/// The arcs through both ends form a two-parameter family: the plane's turn
/// about the chord, and the signed height of the arc above the chord's
/// midpoint. Both start from the cubic's bulge and are refined by turns of
/// golden-section search on the sum of squared distances. With both ends
/// shared, the cubic has 6 free coordinates and the arc 2, so the arc wins
/// when `n ln(rss_arc / rss_cubic) <= 4 ln n` for `n >= 8` points.
pub(crate) fn arc_for_cubic(
    c: &[P3; 4],
    free: [bool; 2],
    cubic_samples: &[P3],
    targets: &[P3],
    idx: &[u32],
    tol: f64,
) -> Option<[P3; 3]> {
    // A free end (in no junction) moves onto the points' circle.
    let (p0, p3) = free_ends_on_circle(&c[0], !free[0], &c[3], !free[1], targets, idx);
    let arc = best_arc(&p0, &p3, &eval_ctrl(c, 0.5), targets, idx)?;
    let f = frame(&arc, false)?;
    let far = 4.0 * tol.max(0.5);
    if !cubic_samples.iter().all(|p| f.distance(&pt(p)) <= far) {
        return None;
    }
    let arc_samples = dense_arc(&arc, false);
    (prefer_simpler(&arc_samples, cubic_samples, targets, idx, tol, 4.0)
        && fits_all_along(&arc_samples, cubic_samples, targets, idx))
    .then_some(arc)
}

/// Whether the arc explains the points as well as the cubic in every
/// quarter of the cubic (mean distance at most a quarter spacing more
/// wherever 5 or more points lie): a line running into an arc fits one arc
/// on average, with a systematic miss at one end.
fn fits_all_along(arc: &[P3], cubic: &[P3], targets: &[P3], idx: &[u32]) -> bool {
    if arc.is_empty() || cubic.is_empty() {
        return true;
    }
    let ct = KdIndex::new(cubic);
    let mut bins = [(0usize, 0.0f64); 4];
    let da = curve_distances(arc, targets, idx);
    let dc = curve_distances(cubic, targets, idx);
    for ((&i, a), c) in idx.iter().zip(da).zip(dc) {
        let Some((k, _)) = ct.nearest(&targets[i as usize]) else {
            continue;
        };
        let b = (k * 4 / cubic.len()).min(3);
        bins[b].0 += 1;
        bins[b].1 += a - c;
    }
    bins.iter().all(|&(n, sum)| n < 5 || sum / n as f64 <= 0.25)
}

/// Model selection between a simpler curve and a richer one (dense samples
/// of each) on the points `idx` of `targets`: the simpler one when its mean
/// distance is at most `tol` (spacings) more, or when the Bayesian
/// information criterion prefers it, `n ln(rss_simple / rss_rich) <=
/// saved ln n` for `n >= 8` points and `saved` fewer free coordinates.
pub(crate) fn prefer_simpler(
    simple: &[P3],
    rich: &[P3],
    targets: &[P3],
    idx: &[u32],
    tol: f64,
    saved: f64,
) -> bool {
    if mean_sample_distance(simple, targets, idx) <= mean_sample_distance(rich, targets, idx) + tol
    {
        return true;
    }
    let n = idx.len() as f64;
    let rss_simple = sample_rss(simple, targets, idx);
    let rss_rich = sample_rss(rich, targets, idx).max(1e-12 * n);
    idx.len() >= 8 && n * (rss_simple / rss_rich).ln() <= saved * n.ln()
}

/// The arc from `p0` to `p3` that fits the points `idx` of `targets` best
/// in least squares, starting from the arc through `through` (see
/// [`arc_for_cubic`]); with fewer than 8 points, that arc itself. `None`
/// when `through` lies on the chord's line.
fn best_arc(p0: &P3, p3: &P3, through: &P3, targets: &[P3], idx: &[u32]) -> Option<[P3; 3]> {
    let chord = sub(p3, p0);
    let len = norm(&chord);
    if !(len > 0.0) {
        return None;
    }
    let dir = scale(&chord, 1.0 / len);
    let mid = lerp(p0, p3, 0.5);
    let bulge = sub(through, &mid);
    let perp = sub(&bulge, &scale(&dir, dot(&bulge, &dir)));
    let s0 = norm(&perp);
    // Nearly straight: the chord test decides.
    if !(s0 > 1e-3) {
        return None;
    }
    let d0 = scale(&perp, 1.0 / s0);
    let d1 = cross(&dir, &d0);
    let arc_at = |s: f64, psi: f64| {
        let (sn, cs) = psi.sin_cos();
        let d = [
            d0[0] * cs + d1[0] * sn,
            d0[1] * cs + d1[1] * sn,
            d0[2] * cs + d1[2] * sn,
        ];
        [
            *p0,
            [mid[0] + s * d[0], mid[1] + s * d[1], mid[2] + s * d[2]],
            *p3,
        ]
    };
    let rss_of = |arc: &[P3; 3]| {
        frame(arc, false).map_or(f64::INFINITY, |f| {
            idx.iter()
                .map(|&i| f.distance(&pt(&targets[i as usize])).powi(2))
                .sum::<f64>()
        })
    };
    let (mut s, mut psi) = (s0, 0.0);
    if idx.len() >= 8 {
        for _ in 0..3 {
            s = golden(|x| rss_of(&arc_at(x, psi)), 0.5 * s, 2.0 * s, 30);
            psi = golden(|y| rss_of(&arc_at(s, y)), psi - 0.3, psi + 0.3, 30);
        }
    }
    Some(arc_at(s, psi))
}

/// Sum of squared distances from the points `idx` of `targets` to a curve
/// given by dense samples.
pub(crate) fn sample_rss(samples: &[P3], targets: &[P3], idx: &[u32]) -> f64 {
    curve_distances(samples, targets, idx).map(|d| d * d).sum()
}

/// Minimum of a unimodal `f` on `[a, b]` by golden-section search.
fn golden(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, iterations: usize) -> f64 {
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = b - r * (b - a);
    let mut x2 = a + r * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..iterations {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - r * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + r * (b - a);
            f2 = f(x2);
        }
    }
    if f1 <= f2 { x1 } else { x2 }
}

/// The least-squares circle of the points `idx` of `targets`: the plane by
/// principal components, then Kasa's algebraic fit refined by Gauss-Newton
/// on the geometric distances. Returns centre, unit normal and radius;
/// `None` for fewer than 5 points or a degenerate set.
fn fit_circle(targets: &[P3], idx: &[u32]) -> Option<(P3, P3, f64)> {
    use nalgebra::{Matrix3, Vector3};
    if idx.len() < 5 {
        return None;
    }
    let pts: Vec<Vector3<f64>> = idx
        .iter()
        .map(|&i| {
            let p = targets[i as usize];
            Vector3::new(p[0], p[1], p[2])
        })
        .collect();
    let n = pts.len() as f64;
    let mean = pts.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in &pts {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let u: Vector3<f64> = eig.eigenvectors.column(order[0]).into();
    let v: Vector3<f64> = eig.eigenvectors.column(order[1]).into();
    let normal: Vector3<f64> = eig.eigenvectors.column(order[2]).into();
    let xy: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| ((p - mean).dot(&u), (p - mean).dot(&v)))
        .collect();
    // Kasa: x^2 + y^2 + D x + E y + F = 0 in least squares.
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for &(x, y) in &xy {
        let row = Vector3::new(x, y, 1.0);
        a += row * row.transpose();
        b -= row * (x * x + y * y);
    }
    let sol = a.lu().solve(&b)?;
    let (mut cx, mut cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let mut r = (cx * cx + cy * cy - sol[2]).max(0.0).sqrt();
    for _ in 0..10 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for &(x, y) in &xy {
            let d = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            if !(d > 0.0) {
                continue;
            }
            let j = Vector3::new(-(x - cx) / d, -(y - cy) / d, -1.0);
            jtj += j * j.transpose();
            jtr += j * (d - r);
        }
        let Some(step) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        cx += step[0];
        cy += step[1];
        r += step[2];
        if step.norm() < 1e-9 * r.abs().max(1.0) {
            break;
        }
    }
    let c = mean + u * cx + v * cy;
    (r > 0.0 && r.is_finite()).then_some(([c.x, c.y, c.z], [normal.x, normal.y, normal.z], r))
}

/// Three points on the circle `(center, normal, radius)`, a third of a turn
/// apart, the first nearest `start`, travelling counter-clockwise about
/// `normal` (flipped to agree with `orient`).
fn circle_points(
    fit: (P3, P3, f64),
    start: &P3,
    orient: &nalgebra::Vector3<f64>,
) -> Option<[P3; 3]> {
    use nalgebra::Vector3;
    let (c, n, r) = fit;
    let c = Vector3::new(c[0], c[1], c[2]);
    let mut n = Vector3::new(n[0], n[1], n[2]);
    if n.dot(orient) < 0.0 {
        n = -n;
    }
    let s = Vector3::new(start[0], start[1], start[2]) - c;
    let e1 = (s - n * s.dot(&n)).try_normalize(1e-12)?;
    let e2 = n.cross(&e1);
    let at = |a: f64| {
        let q = c + (e1 * a.cos() + e2 * a.sin()) * r;
        [q.x, q.y, q.z]
    };
    let third = std::f64::consts::TAU / 3.0;
    Some([at(0.0), at(third), at(2.0 * third)])
}

/// Whether two arcs lie on one circle: every sample of the shorter lies
/// within 1.5 spacings of the longer one's full circle (a short arc's own
/// radius and plane are poorly fixed, its samples are not).
fn same_circle(a: &[P3; 3], fa: &CircleFrame, b: &[P3; 3], fb: &CircleFrame) -> bool {
    let (long, short_pts) = if fa.length() >= fb.length() {
        (fa, b)
    } else {
        (fb, a)
    };
    let full = CircleFrame {
        sweep: std::f64::consts::TAU,
        ..*long
    };
    dense_arc(short_pts, false)
        .iter()
        .all(|p| full.distance(&pt(p)) <= 1.5)
}

/// Merges arcs that meet at a junction of exactly two ends, or whose free
/// ends lie within `reach` (spacings), and lie on one circle, when the
/// merged arc fits their points within `tol` (spacings) of the two; an arc
/// whose two ends meet each other becomes a circle. Merged
/// curves become `None`, removed junctions `None`; `owned` follows the
/// merges.
pub(crate) fn merge_arcs(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    reach: f64,
) {
    loop {
        let mut changed = false;
        for ji in 0..junctions.len() {
            let Some(j) = &junctions[ji] else { continue };
            if j.ends.len() != 2 {
                continue;
            }
            let (ea, eb) = (j.ends[0], j.ends[1]);
            let (Some(Piece::Arc(pa)), Some(Piece::Arc(pb))) = (curves[ea.0], curves[eb.0]) else {
                continue;
            };
            if ea.0 == eb.0 {
                if close_arc(curves, owned, targets, ea.0, &pa, tol) {
                    junctions[ji] = None;
                    changed = true;
                }
                continue;
            }
            // Orient a to end at the junction and b to start there.
            let a = if ea.1 { pa } else { [pa[2], pa[1], pa[0]] };
            let b = if eb.1 { [pb[2], pb[1], pb[0]] } else { pb };
            let (Some(fa), Some(fb)) = (frame(&a, false), frame(&b, false)) else {
                continue;
            };
            if !same_circle(&a, &fa, &b, &fb) {
                continue;
            }
            if fa.sweep + fb.sweep >= std::f64::consts::TAU * 0.98 {
                // Two arcs that close the circle: one circle if their far
                // ends meet each other alone.
                let Some(oi) = pair_junction(junctions, (ea.0, !ea.1), (eb.0, !eb.1)) else {
                    continue;
                };
                if close_pair(curves, owned, targets, tol, (ea.0, &a, &fa), (eb.0, &b)) {
                    junctions[ji] = None;
                    junctions[oi] = None;
                    changed = true;
                }
                continue;
            }
            let mut data = owned[ea.0].clone();
            data.extend_from_slice(&owned[eb.0]);
            let joined = joined_ends(curves.len(), junctions);
            let (p0, p1) = free_ends_on_circle(
                &a[0],
                joined[ea.0][usize::from(!ea.1)],
                &b[2],
                joined[eb.0][usize::from(!eb.1)],
                targets,
                &data,
            );
            let Some(merged) = best_arc(&p0, &p1, &a[2], targets, &data) else {
                continue;
            };
            let Some(fm) = frame(&merged, false) else {
                continue;
            };
            // The merged arc must run through both (not the short way round).
            if (fm.sweep - (fa.sweep + fb.sweep)).abs() > 0.1 * (fa.sweep + fb.sweep) {
                continue;
            }
            let mut pair = dense_arc(&a, false);
            pair.extend(dense_arc(&b, false));
            if !prefer_simpler(&dense_arc(&merged, false), &pair, targets, &data, tol, 5.0) {
                continue;
            }
            junctions[ji] = None;
            apply_merge(curves, junctions, owned, ea, eb, merged, data);
            changed = true;
        }
        changed |= join_free_arcs(curves, junctions, owned, targets, tol, reach);
        if !changed {
            break;
        }
    }
}

/// Points within this many spacings of an arc's circle carry its free ends
/// on round the circle.
const EXTEND_NEAR: f64 = 1.5;

/// Largest gap (spacings, along the circle) an arc's extension crosses.
const EXTEND_GAP: f64 = 3.0;

/// Fewest points an extension must pass (its own or taken in).
const EXTEND_POINTS: usize = 8;

/// Most a free end's points may lie farther from the extended arc than from
/// the arc before, on average (spacings): the extension must not bend it.
const EXTEND_SLACK: f64 = 0.1;

/// Carries the free ends (in no junction) of every arc on round its circle
/// over the points that continue it: points within [`EXTEND_NEAR`] of the
/// circle, no gap over [`EXTEND_GAP`] along it, owned by no line, arc or
/// circle (a cubic that took them, or nothing). This closes circles whose
/// points a cubic or the support test cut out, so that [`merge_arcs`] can
/// join the arcs. Returns whether an arc changed.
pub(crate) fn extend_free_arcs(
    curves: &mut [Option<Piece>],
    junctions: &[Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
) -> bool {
    const TAU: f64 = std::f64::consts::TAU;
    let joined = joined_ends(curves.len(), junctions);
    // Points held by a line, arc or circle stop an extension.
    let mut held = vec![false; targets.len()];
    let mut owner = vec![usize::MAX; targets.len()];
    for (i, idx) in owned.iter().enumerate() {
        let keeps = matches!(
            curves[i],
            Some(Piece::Line(_) | Piece::Arc(_) | Piece::Circle(_))
        );
        for &k in idx {
            owner[k as usize] = i;
            held[k as usize] |= keeps;
        }
    }
    let mut changed = false;
    for i in 0..curves.len() {
        let Some(Piece::Arc(a)) = curves[i] else {
            continue;
        };
        let free = [!joined[i][0], !joined[i][1]];
        if !free[0] && !free[1] {
            continue;
        }
        let Some(f) = frame(&a, false) else {
            continue;
        };
        let full = CircleFrame { sweep: TAU, ..f };
        let mine = |k: u32| owner[k as usize] == i;
        // Angles past the end (forward) and before the start (backward), of
        // the points near the circle outside the arc; the arc's own points
        // there carry it on without being taken again.
        let mut ahead: Vec<(f64, u32, bool)> = targets
            .iter()
            .enumerate()
            .filter_map(|(k, p)| {
                let q = pt(p);
                if full.distance(&q) > EXTEND_NEAR {
                    return None;
                }
                let t = f.angle_of(&q);
                (t > f.sweep).then_some((t, k as u32, held[k] && !mine(k as u32)))
            })
            .collect();
        ahead.sort_by(|x, y| x.0.total_cmp(&y.0));
        let step = EXTEND_GAP / f.radius;
        // The room left round the circle, shared by both walks.
        let room = 0.98 * TAU;
        let mut end = f.sweep;
        let mut taken: Vec<u32> = Vec::new();
        let mut walked = 0;
        if free[1] {
            for &(t, k, h) in &ahead {
                if h || t - end > step || t > room {
                    break;
                }
                end = t;
                walked += 1;
                if !mine(k) {
                    taken.push(k);
                }
            }
        }
        let mut start = 0.0;
        if free[0] {
            for &(t, k, h) in ahead.iter().rev() {
                let t = t - TAU;
                if h || start - t > step || end - t > room {
                    break;
                }
                start = t;
                walked += 1;
                if !mine(k) {
                    taken.push(k);
                }
            }
        }
        if walked < EXTEND_POINTS {
            continue;
        }
        let at = |t: f64| p3(&(f.center + (f.e1 * t.cos() + f.e2 * t.sin()) * f.radius));
        let ext = [at(start), at(0.5 * (start + end)), at(end)];
        let Some(fe) = frame(&ext, false) else {
            continue;
        };
        let mean = |fr: &CircleFrame, idx: &[u32]| {
            idx.iter()
                .map(|&k| fr.distance(&pt(&targets[k as usize])))
                .sum::<f64>()
                / idx.len().max(1) as f64
        };
        if mean(&fe, &owned[i]) > mean(&f, &owned[i]) + EXTEND_SLACK {
            continue;
        }
        curves[i] = Some(Piece::Arc(ext));
        for &k in &taken {
            let o = owner[k as usize];
            if o != usize::MAX && o != i {
                owned[o].retain(|&x| x != k);
            }
            owner[k as usize] = i;
            held[k as usize] = true;
        }
        owned[i].extend_from_slice(&taken);
        changed = true;
    }
    changed
}

/// The junction that joins exactly the two curve ends `a` and `b`.
fn pair_junction(
    junctions: &[Option<JunctionOut>],
    a: (usize, bool),
    b: (usize, bool),
) -> Option<usize> {
    junctions.iter().position(|o| {
        o.as_ref()
            .is_some_and(|o| o.ends.len() == 2 && o.ends.contains(&a) && o.ends.contains(&b))
    })
}

/// Replaces arcs `a` and `b` (indices, oriented points, and `a`'s circle),
/// which together close their circle, by the least-squares circle of their
/// points when that fits them about as well (4 coordinates saved); the
/// caller drops the junctions between them.
fn close_pair(
    curves: &mut [Option<Piece>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    (ia, a, fa): (usize, &[P3; 3], &CircleFrame),
    (ib, b): (usize, &[P3; 3]),
) -> bool {
    let mut data = owned[ia].clone();
    data.extend_from_slice(&owned[ib]);
    let Some(circle) =
        fit_circle(targets, &data).and_then(|fit| circle_points(fit, &a[0], &fa.normal))
    else {
        return false;
    };
    if frame(&circle, true).is_none() {
        return false;
    }
    let mut pair = dense_arc(a, false);
    pair.extend(dense_arc(b, false));
    if !prefer_simpler(&dense_arc(&circle, true), &pair, targets, &data, tol, 4.0) {
        return false;
    }
    curves[ia] = Some(Piece::Circle(circle));
    curves[ib] = None;
    owned[ia] = data;
    owned[ib].clear();
    true
}

/// Replaces arc `ea.0` by `merged` (from its far end to `eb.0`'s far end)
/// and removes arc `eb.0`; the far ends' junctions follow. `ea.1` / `eb.1`:
/// whether the end where they meet is each one's end at t = 1.
fn apply_merge(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    ea: (usize, bool),
    eb: (usize, bool),
    merged: [P3; 3],
    data: Vec<u32>,
) {
    // a's far end stays at t = 0; b's far end becomes the end at t = 1.
    let b_far_was_end = !eb.1;
    curves[ea.0] = Some(Piece::Arc(merged));
    curves[eb.0] = None;
    owned[ea.0] = data;
    owned[eb.0].clear();
    for jj in junctions.iter_mut().flatten() {
        for end in jj.ends.iter_mut() {
            if end.0 == ea.0 && end.1 != ea.1 {
                *end = (ea.0, false);
            } else if end.0 == eb.0 && end.1 == b_far_was_end {
                *end = (ea.0, true);
            }
        }
    }
}

/// For each curve, whether its start and its end are in a junction.
pub(crate) fn joined_ends(n: usize, junctions: &[Option<JunctionOut>]) -> Vec<[bool; 2]> {
    let mut joined = vec![[false; 2]; n];
    for j in junctions.iter().flatten() {
        for &(c, e) in &j.ends {
            joined[c][usize::from(e)] = true;
        }
    }
    joined
}

/// The ends of a merged arc: an end in a junction stays where it is (the
/// other curves there share it); a free end, which the data fix poorly, is
/// moved onto the least-squares circle of the points `idx`.
fn free_ends_on_circle(
    p0: &P3,
    p0_joined: bool,
    p1: &P3,
    p1_joined: bool,
    targets: &[P3],
    idx: &[u32],
) -> (P3, P3) {
    if p0_joined && p1_joined {
        return (*p0, *p1);
    }
    let Some((c, n, r)) = fit_circle(targets, idx) else {
        return (*p0, *p1);
    };
    let onto = |p: &P3| {
        let d = sub(p, &c);
        let inplane = sub(&d, &scale(&n, dot(&d, &n)));
        let l = norm(&inplane);
        if l > 0.0 {
            let q = scale(&inplane, r / l);
            [c[0] + q[0], c[1] + q[1], c[2] + q[2]]
        } else {
            *p
        }
    };
    (
        if p0_joined { *p0 } else { onto(p0) },
        if p1_joined { *p1 } else { onto(p1) },
    )
}

/// Arcs of one circle whose free ends (in no junction) lie within `reach`
/// of each other, or overlap, stop where the fitter split one edge: they
/// merge into one arc when it fits their points within `tol` of the two.
fn join_free_arcs(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    reach: f64,
) -> bool {
    let joined = joined_ends(curves.len(), junctions);
    let arcs: Vec<usize> = (0..curves.len())
        .filter(|&i| matches!(curves[i], Some(Piece::Arc(_))))
        .collect();
    for (k, &ia) in arcs.iter().enumerate() {
        for &ib in &arcs[k + 1..] {
            let (Some(Piece::Arc(pa)), Some(Piece::Arc(pb))) = (curves[ia], curves[ib]) else {
                continue;
            };
            for (a_end, b_end) in [(true, false), (true, true), (false, false), (false, true)] {
                if joined[ia][usize::from(a_end)] || joined[ib][usize::from(b_end)] {
                    continue;
                }
                let a = if a_end { pa } else { [pa[2], pa[1], pa[0]] };
                let b = if b_end { [pb[2], pb[1], pb[0]] } else { pb };
                let (Some(fa), Some(fb)) = (frame(&a, false), frame(&b, false)) else {
                    continue;
                };
                // Near each other, or overlapping (an end on the other arc).
                let gap = norm(&sub(&a[2], &b[0]))
                    .min(fb.distance(&pt(&a[2])))
                    .min(fa.distance(&pt(&b[0])));
                if gap > reach {
                    continue;
                }
                if !same_circle(&a, &fa, &b, &fb) {
                    continue;
                }
                if fa.sweep + fb.sweep >= 0.98 * std::f64::consts::TAU {
                    // They close the circle: one circle if their other ends
                    // meet each other alone, or are free and near too.
                    let other = pair_junction(junctions, (ia, !a_end), (ib, !b_end));
                    let both_free = !joined[ia][usize::from(!a_end)]
                        && !joined[ib][usize::from(!b_end)]
                        && norm(&sub(&a[0], &b[2])) <= reach;
                    if (other.is_none() && !both_free)
                        || !close_pair(curves, owned, targets, tol, (ia, &a, &fa), (ib, &b))
                    {
                        continue;
                    }
                    if let Some(oi) = other {
                        junctions[oi] = None;
                    }
                    return true;
                }
                let mut data = owned[ia].clone();
                data.extend_from_slice(&owned[ib]);
                let join = lerp(&a[2], &b[0], 0.5);
                let (p0, p1) = free_ends_on_circle(
                    &a[0],
                    joined[ia][usize::from(!a_end)],
                    &b[2],
                    joined[ib][usize::from(!b_end)],
                    targets,
                    &data,
                );
                let Some(merged) = best_arc(&p0, &p1, &join, targets, &data) else {
                    continue;
                };
                let Some(fm) = frame(&merged, false) else {
                    continue;
                };
                // One edge: the merged arc covers both, and overlaps at most
                // a little (not the long way round).
                let sum = fa.sweep + fb.sweep;
                if fm.sweep > 1.1 * sum
                    || fm.sweep < 0.9 * fa.sweep.max(fb.sweep)
                    || fm.sweep >= 0.98 * std::f64::consts::TAU
                {
                    continue;
                }
                let mut pair = dense_arc(&a, false);
                pair.extend(dense_arc(&b, false));
                if !prefer_simpler(&dense_arc(&merged, false), &pair, targets, &data, tol, 5.0) {
                    continue;
                }
                apply_merge(
                    curves,
                    junctions,
                    owned,
                    (ia, a_end),
                    (ib, b_end),
                    merged,
                    data,
                );
                return true;
            }
        }
    }
    false
}

/// Turns the arc `i`, whose ends meet, into the full circle through it if
/// that fits its points within `tol` of the arc.
fn close_arc(
    curves: &mut [Option<Piece>],
    owned: &[Vec<u32>],
    targets: &[P3],
    i: usize,
    arc: &[P3; 3],
    tol: f64,
) -> bool {
    let Some(f) = frame(arc, false) else {
        return false;
    };
    let Some(points) =
        fit_circle(targets, &owned[i]).and_then(|fit| circle_points(fit, &arc[0], &f.normal))
    else {
        return false;
    };
    if frame(&points, true).is_none() {
        return false;
    }
    if !prefer_simpler(
        &dense_arc(&points, true),
        &dense_arc(arc, false),
        targets,
        &owned[i],
        tol,
        1.0,
    ) {
        return false;
    }
    curves[i] = Some(Piece::Circle(points));
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_circle(r: f64, a: f64) -> P3 {
        [r * a.cos(), r * a.sin(), 0.0]
    }

    #[test]
    fn golden_finds_a_parabola_minimum() {
        let x = golden(|x| (x - 1.3) * (x - 1.3), 0.0, 4.0, 60);
        assert!((x - 1.3).abs() < 1e-9, "{x}");
    }

    #[test]
    fn a_cubic_on_a_half_circle_becomes_its_arc() {
        // A cubic through the ends of a half circle of radius 20 with the
        // classic handles (radial error about 2 % of r), and points on the
        // true half circle.
        let r = 20.0;
        let k = 4.0 / 3.0 * r;
        let c = [[r, 0.0, 0.0], [r, k, 0.0], [-r, k, 0.0], [-r, 0.0, 0.0]];
        let targets: Vec<P3> = (0..=200)
            .map(|i| on_circle(r, std::f64::consts::PI * i as f64 / 200.0))
            .collect();
        let idx: Vec<u32> = (0..targets.len() as u32).collect();
        let samples: Vec<P3> = super::super::geom::sample(&c, 200).collect();
        let arc =
            arc_for_cubic(&c, [false, false], &samples, &targets, &idx, 0.05).expect("an arc");
        let f = frame(&arc, false).unwrap();
        assert!(f.center.coords.norm() < 0.05, "{:?}", f.center);
        assert!((f.radius - r).abs() < 0.05, "{}", f.radius);
        assert!((f.sweep - std::f64::consts::PI).abs() < 0.01);
        // A wavy cubic stays a cubic.
        let s = [
            [0.0, 0.0, 0.0],
            [10.0, 15.0, 0.0],
            [20.0, -15.0, 0.0],
            [30.0, 0.0, 0.0],
        ];
        let targets: Vec<P3> = super::super::geom::sample(&s, 300).collect();
        let idx: Vec<u32> = (0..targets.len() as u32).collect();
        assert!(arc_for_cubic(&s, [false, false], &targets, &targets, &idx, 0.05).is_none());
    }

    #[test]
    fn arcs_of_one_circle_merge_into_a_circle() {
        let r = 15.0;
        let q = std::f64::consts::FRAC_PI_2;
        // Four quarter arcs, joined end to start in a loop.
        let mut curves: Vec<Option<Piece>> = (0..4)
            .map(|k| {
                let a = k as f64 * q;
                Some(Piece::Arc([
                    on_circle(r, a),
                    on_circle(r, a + q / 2.0),
                    on_circle(r, a + q),
                ]))
            })
            .collect();
        // Curve 1 reversed, to exercise orientation.
        if let Some(Piece::Arc(p)) = curves[1] {
            curves[1] = Some(Piece::Arc([p[2], p[1], p[0]]));
        }
        let end_of = |k: usize, at_end: bool| (k, if k == 1 { !at_end } else { at_end });
        let mut junctions: Vec<Option<JunctionOut>> = (0..4)
            .map(|k| {
                Some(JunctionOut {
                    position: on_circle(r, (k + 1) as f64 * q),
                    ends: vec![end_of(k, true), end_of((k + 1) % 4, false)],
                })
            })
            .collect();
        let targets: Vec<P3> = (0..400)
            .map(|i| on_circle(r, std::f64::consts::TAU * i as f64 / 400.0))
            .collect();
        let mut owned: Vec<Vec<u32>> = (0..4)
            .map(|k| (k as u32 * 100..(k as u32 + 1) * 100).collect())
            .collect();
        merge_arcs(&mut curves, &mut junctions, &mut owned, &targets, 0.05, 8.0);
        let live: Vec<&Piece> = curves.iter().flatten().collect();
        assert_eq!(live.len(), 1, "{curves:?}");
        let Piece::Circle(p) = live[0] else {
            panic!("not a circle: {live:?}")
        };
        let f = frame(p, true).unwrap();
        assert!((f.radius - r).abs() < 1e-6 && f.center.coords.norm() < 1e-6);
        assert!(junctions.iter().all(Option::is_none), "{junctions:?}");
    }

    #[test]
    fn arcs_of_different_circles_stay_apart() {
        let q = std::f64::consts::FRAC_PI_2;
        let a = [
            on_circle(10.0, 0.0),
            on_circle(10.0, q / 2.0),
            on_circle(10.0, q),
        ];
        // The second continues from (0, 10) on a circle of radius 5 about (0, 5).
        let b = [[0.0, 10.0, 0.0], [-5.0, 5.0, 0.0], [0.0, 0.0, 0.0]];
        let mut curves = vec![Some(Piece::Arc(a)), Some(Piece::Arc(b))];
        let mut junctions = vec![Some(JunctionOut {
            position: [0.0, 10.0, 0.0],
            ends: vec![(0, true), (1, false)],
        })];
        let mut owned = vec![Vec::new(), Vec::new()];
        merge_arcs(&mut curves, &mut junctions, &mut owned, &[], 0.05, 8.0);
        assert!(curves.iter().all(Option::is_some));
        assert!(junctions[0].is_some());
    }

    /// Points on a circle of radius `r` from angle `a0` to `a1`, two per
    /// spacing, wobbling by up to `wobble` spacings in and out of the plane.
    fn circle_cloud(r: f64, a0: f64, a1: f64, wobble: f64) -> Vec<P3> {
        let n = ((a1 - a0) * r * 2.0).ceil() as usize;
        (0..=n)
            .map(|i| {
                let a = a0 + (a1 - a0) * i as f64 / n as f64;
                let w = wobble * (((i * 7919) % 101) as f64 / 50.0 - 1.0);
                let p = on_circle(r + w, a);
                [p[0], p[1], 0.7 * w]
            })
            .collect()
    }

    fn arc_piece(r: f64, a0: f64, a1: f64) -> Piece {
        Piece::Arc([
            on_circle(r, a0),
            on_circle(r, 0.5 * (a0 + a1)),
            on_circle(r, a1),
        ])
    }

    #[test]
    fn free_arc_ends_run_on_over_a_cubics_points_and_the_arcs_close_the_circle() {
        use std::f64::consts::{PI, TAU};
        // A circle of radius 25 whose points split three ways: two arcs own
        // most of it, a cubic (a stray curve) owns a 60-degree stretch.
        let r = 25.0;
        let (g0, g1) = (1.2 * PI, 1.2 * PI + PI / 3.0);
        for wobble in [0.0, 0.4] {
            let mut targets = circle_cloud(r, 0.0, g0, wobble);
            let n0 = targets.len();
            targets.extend(circle_cloud(r, g0 + 0.01, g1, wobble));
            let n1 = targets.len();
            targets.extend(circle_cloud(r, g1 + 0.01, TAU - 0.01, wobble));
            let mut curves = vec![
                Some(arc_piece(r, 0.0, g0 - 0.2)),
                Some(Piece::Cubic([
                    on_circle(r, g0),
                    [0.0, -60.0, 30.0],
                    [10.0, -60.0, 30.0],
                    on_circle(r, g1),
                ])),
                Some(arc_piece(r, g1 + 0.2, TAU - 0.05)),
            ];
            let mut owned: Vec<Vec<u32>> = vec![
                (0..n0 as u32).collect(),
                (n0 as u32..n1 as u32).collect(),
                (n1 as u32..targets.len() as u32).collect(),
            ];
            let mut junctions: Vec<Option<JunctionOut>> = Vec::new();
            assert!(extend_free_arcs(
                &mut curves,
                &junctions,
                &mut owned,
                &targets
            ));
            // The cubic's points moved to the arcs, and the arcs now meet.
            assert!(owned[1].len() < 8, "{}", owned[1].len());
            let (Some(Piece::Arc(a)), Some(Piece::Arc(b))) = (curves[0], curves[2]) else {
                panic!("{curves:?}");
            };
            let gap = norm(&sub(&a[2], &b[0])).min(norm(&sub(&b[2], &a[0])));
            assert!(gap <= EXTEND_GAP + 1.0, "wobble {wobble}: gap {gap}");
            merge_arcs(&mut curves, &mut junctions, &mut owned, &targets, 0.05, 8.0);
            let circles: Vec<&[P3; 3]> = curves
                .iter()
                .flatten()
                .filter_map(|c| match c {
                    Piece::Circle(p) => Some(p),
                    _ => None,
                })
                .collect();
            assert_eq!(circles.len(), 1, "wobble {wobble}: {curves:?}");
            let f = frame(circles[0], true).unwrap();
            assert!((f.radius - r).abs() < 0.3 && f.center.coords.norm() < 0.3);
        }
    }

    #[test]
    fn arc_ends_stop_at_gaps_lines_and_junctions() {
        use std::f64::consts::PI;
        let r = 25.0;
        // Points on a half circle; the arc owns its first quarter.
        let targets = circle_cloud(r, 0.0, PI, 0.0);
        let quarter = targets.len() / 2;
        let ext = |targets: &[P3], owner_kind: Piece, joined: bool| {
            let mut curves = vec![Some(arc_piece(r, 0.0, PI / 2.0)), Some(owner_kind)];
            let mut owned = vec![
                (0..=quarter as u32).collect::<Vec<u32>>(),
                (quarter as u32 + 1..targets.len() as u32).collect(),
            ];
            let junctions = if joined {
                vec![Some(JunctionOut {
                    position: on_circle(r, PI / 2.0),
                    ends: vec![(0, true), (1, false)],
                })]
            } else {
                Vec::new()
            };
            let changed = extend_free_arcs(&mut curves, &junctions, &mut owned, targets);
            let Some(Piece::Arc(a)) = curves[0] else {
                panic!()
            };
            (changed, frame(&a, false).unwrap().sweep)
        };
        let cubic = Piece::Cubic([
            on_circle(r, PI / 2.0),
            [-10.0, 40.0, 0.0],
            [-20.0, 30.0, 0.0],
            on_circle(r, PI),
        ]);
        // Free, over a cubic's points: runs on to the half circle's end.
        let (changed, sweep) = ext(&targets, cubic, false);
        assert!(changed && (sweep - PI).abs() < 0.05, "{sweep}");
        // In a junction: stays.
        let (changed, _) = ext(&targets, cubic, true);
        assert!(!changed);
        // Points a line holds stop it.
        let line = Piece::Line([on_circle(r, PI / 2.0), on_circle(r, PI)]);
        let (changed, _) = ext(&targets, line, false);
        assert!(!changed);
        // A gap of 5 spacings along the circle stops it there.
        let gap_at = 0.75 * PI;
        let with_gap: Vec<P3> = targets
            .iter()
            .copied()
            .filter(|p| {
                let a = p[1].atan2(p[0]);
                (a - gap_at).abs() * r > 2.5
            })
            .collect();
        let (changed, sweep) = ext(&with_gap, cubic, false);
        assert!(changed && (sweep - gap_at).abs() * r < 4.0, "{sweep}");
    }
}
