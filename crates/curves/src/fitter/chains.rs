//! Line-arc chains: a cubic whose points run along a line and then round an
//! arc (a rounded rectangle's side and corner, a slot's end) becomes those
//! lines and arcs, meeting end to end.
//!
//! Stage 1 finds the straight parts, but stage 2 and the smooth merges join
//! a line with the arc it runs into, since their tangents agree: one cubic
//! then follows both about as well as the pair, and neither the line test
//! nor the arc test of the last step accepts it. Here the cubic's points, in
//! the order of travel, are segmented by dynamic programming into pieces
//! that are each a line or a circular arc, with a penalty per piece; the
//! chain replaces the cubic when it holds a line and fits the points better
//! than the cubic by the Bayesian information criterion.

use nalgebra::{Matrix3, Vector3};

use super::arcs;
use super::cleanup::{JunctionOut, Piece, reverse};
use super::geom::{Moments, norm};
use super::index::{KdIndex, P3, dot, sub};

/// Fewest points of a chain piece.
const PIECE_POINTS: usize = 8;
/// Shortest chain piece (spacings between its first and last point).
const PIECE_LENGTH: f64 = 3.0;
/// Largest RMS distance (spacings) of a piece's points from its line or arc,
/// and of the points from their plane, for points closer to the cubic.
const PIECE_RMS: f64 = 0.5;
/// The points' RMS distance from their plane and from each piece may reach
/// this multiple of their RMS distance from the cubic (when over
/// `PIECE_RMS`).
const SCATTER: f64 = 1.5;
/// Paths whose points scatter more than this (RMS, spacings) about their
/// curves are left alone: no line or arc is sure there.
const MAX_SCATTER: f64 = 1.0;
/// The least squared scatter (spacings) the piece penalty assumes.
const MIN_SCATTER2: f64 = 0.05;
/// Candidate breaks along the points, at most.
const BREAKS: usize = 96;
/// Penalty of a piece, in units of the squared scatter times `ln n` (the
/// Bayesian information criterion of a piece's free coordinates).
const PIECE_PENALTY: f64 = 2.0;
/// Farthest (spacings) the cubic's ends may lie from their pieces.
const END_OFF: f64 = 2.0;
/// A line and an arc meet along the arc's tangent when the line passes
/// within this share of the radius from the circle.
const TANGENT_GAP: f64 = 0.1;
/// An arc's sweep (degrees) under this is a line.
const MIN_SWEEP: f64 = 10.0;
/// A path whose two ends are free and this close (spacings) closes into a
/// loop where its first and last pieces are a line and an arc along its
/// tangent.
const CLOSE_GAP: f64 = 4.0;

/// Running sums of the 2D points of a segment, for its line and circle fits.
#[derive(Clone, Copy, Default)]
struct Sums {
    n: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
    yy: f64,
    z: f64,
    xz: f64,
    yz: f64,
    zz: f64,
}

impl Sums {
    fn add(&self, p: [f64; 2]) -> Self {
        let (x, y) = (p[0], p[1]);
        let z = x * x + y * y;
        Self {
            n: self.n + 1.0,
            x: self.x + x,
            y: self.y + y,
            xx: self.xx + x * x,
            xy: self.xy + x * y,
            yy: self.yy + y * y,
            z: self.z + z,
            xz: self.xz + x * z,
            yz: self.yz + y * z,
            zz: self.zz + z * z,
        }
    }

    fn minus(&self, o: &Self) -> Self {
        Self {
            n: self.n - o.n,
            x: self.x - o.x,
            y: self.y - o.y,
            xx: self.xx - o.xx,
            xy: self.xy - o.xy,
            yy: self.yy - o.yy,
            z: self.z - o.z,
            xz: self.xz - o.xz,
            yz: self.yz - o.yz,
            zz: self.zz - o.zz,
        }
    }

    /// Sum of squared distances to the least-squares line.
    fn line_sse(&self) -> f64 {
        let n = self.n.max(1.0);
        let (mx, my) = (self.x / n, self.y / n);
        let (a, b, c) = (
            self.xx / n - mx * mx,
            self.xy / n - mx * my,
            self.yy / n - my * my,
        );
        let tr = a + c;
        let disc = ((a - c) * (a - c) + 4.0 * b * b).sqrt();
        (n * 0.5 * (tr - disc)).max(0.0)
    }

    /// The algebraic (Kasa) circle fit: centre, radius and the sum of
    /// squared distances to it (the algebraic residual over `4 r^2`, close
    /// to the geometric one for points near the circle).
    fn circle(&self) -> Option<([f64; 2], f64, f64)> {
        let m = Matrix3::new(
            self.xx, self.xy, self.x, self.xy, self.yy, self.y, self.x, self.y, self.n,
        );
        let rhs = -Vector3::new(self.xz, self.yz, self.z);
        let s = m.lu().solve(&rhs)?;
        let (d, e, f) = (s[0], s[1], s[2]);
        let r2 = (d * d + e * e) / 4.0 - f;
        if !(r2 > 0.0 && r2.is_finite()) {
            return None;
        }
        let alg = self.zz
            + d * d * self.xx
            + e * e * self.yy
            + f * f * self.n
            + 2.0 * (d * self.xz + e * self.yz + f * self.z + d * e * self.xy)
            + 2.0 * (d * f * self.x + e * f * self.y);
        Some(([-d / 2.0, -e / 2.0], r2.sqrt(), (alg / (4.0 * r2)).max(0.0)))
    }
}

/// One piece of the best segmentation, over points `a..b`.
#[derive(Clone, Copy)]
enum Fit {
    Line,
    Arc([f64; 2], f64),
}

/// The points `pts` of a path (in the order of travel, from `start` to
/// `end`; `None`: a free end, which goes where the points end), split into
/// a chain of lines and arcs from `start` to `end`, each
/// next piece starting where the last ends: when that chain holds a line and
/// an arc and beats the path's present curves by the Bayesian information
/// criterion, `n ln(rss_chain / rss_now) + (dof_chain - dof_now) ln n <= 0`
/// (`rss_now` their squared distances, `dof_now` their free coordinates, see
/// [`dof`]). The flag says whether the chain closed into a loop (its last
/// piece ends where its first starts, see [`CLOSE_GAP`]).
pub(crate) fn line_arc_chain(
    pts: &[P3],
    start: Option<P3>,
    end: Option<P3>,
    rss_now: f64,
    dof_now: f64,
) -> Option<(Vec<Piece>, bool)> {
    let n = pts.len();
    if n < 2 * PIECE_POINTS {
        return None;
    }
    // The points' own scatter about the present curves sets the tolerances.
    let rss_now = rss_now.max(1e-12 * n as f64);
    let sigma2 = rss_now / n as f64;
    if sigma2 > MAX_SCATTER * MAX_SCATTER {
        return None;
    }
    let tol2 = (PIECE_RMS * PIECE_RMS).max(SCATTER * SCATTER * sigma2);
    // The points' plane and 2D coordinates in it.
    let mut moments = Moments::default();
    pts.iter().for_each(|p| moments.add(p));
    let (mean, [e1, e2, normal], ev) = moments.axes()?;
    if ev[2] > tol2 {
        return None;
    }
    let flat: Vec<[f64; 2]> = pts
        .iter()
        .map(|p| {
            let d = sub(p, &mean);
            [dot(&d, &e1), dot(&d, &e2)]
        })
        .collect();
    let lift =
        |q: [f64; 2]| -> P3 { std::array::from_fn(|a| mean[a] + q[0] * e1[a] + q[1] * e2[a]) };
    let mut prefix = vec![Sums::default(); n + 1];
    for (k, q) in flat.iter().enumerate() {
        prefix[k + 1] = prefix[k].add(*q);
    }
    // Candidate breaks, evenly spread over the points.
    let step = n.div_ceil(BREAKS).max(1);
    let mut breaks: Vec<usize> = (0..n).step_by(step).collect();
    breaks.push(n);
    let m = breaks.len();
    let ln_n = (n as f64).ln();
    let penalty = PIECE_PENALTY * sigma2.max(MIN_SCATTER2) * ln_n;
    let piece = |a: usize, b: usize| -> Option<(f64, Fit)> {
        let span = {
            let (p, q) = (flat[a], flat[b - 1]);
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        };
        if b - a < PIECE_POINTS || span < PIECE_LENGTH {
            return None;
        }
        let s = prefix[b].minus(&prefix[a]);
        let cnt = s.n;
        let line = s.line_sse();
        let arc = s.circle().filter(|&(_, r, _)| {
            // Chord over radius: the sweep, nearly.
            span / r >= MIN_SWEEP.to_radians()
        });
        let best = match arc {
            Some((centre, r, sse)) if sse < line => (sse, Fit::Arc(centre, r)),
            _ => (line, Fit::Line),
        };
        (best.0 / cnt <= tol2).then_some(best)
    };
    // best[j]: the least cost of points 0..breaks[j], and the last piece.
    let mut best: Vec<Option<(f64, usize, Fit)>> = vec![None; m];
    best[0] = Some((0.0, 0, Fit::Line));
    for j in 1..m {
        for i in 0..j {
            let Some((before, _, _)) = best[i] else {
                continue;
            };
            let Some((sse, fit)) = piece(breaks[i], breaks[j]) else {
                continue;
            };
            let cost = before + sse + penalty;
            if best[j].is_none_or(|(c, _, _)| cost < c) {
                best[j] = Some((cost, i, fit));
            }
        }
    }
    let mut segs = Vec::new();
    let mut j = m - 1;
    while j > 0 {
        let (_, i, fit) = best[j]?;
        segs.push((breaks[i], breaks[j], fit));
        j = i;
    }
    segs.reverse();
    let arcs_in = segs.iter().filter(|s| matches!(s.2, Fit::Arc(..))).count();
    if arcs_in == 0 || arcs_in == segs.len() {
        return None;
    }
    // Each piece's ends: its first and last point moved onto it; a break is
    // the midpoint of the two pieces' ends there.
    let onto = |fit: &Fit, a: usize, b: usize, q: [f64; 2]| -> [f64; 2] {
        match *fit {
            Fit::Line => {
                let s = prefix[b].minus(&prefix[a]);
                let (mx, my) = (s.x / s.n, s.y / s.n);
                let (cxx, cxy, cyy) = (
                    s.xx / s.n - mx * mx,
                    s.xy / s.n - mx * my,
                    s.yy / s.n - my * my,
                );
                let ang = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
                let (dx, dy) = (ang.cos(), ang.sin());
                let t = (q[0] - mx) * dx + (q[1] - my) * dy;
                [mx + t * dx, my + t * dy]
            }
            Fit::Arc(cen, r) => {
                let (dx, dy) = (q[0] - cen[0], q[1] - cen[1]);
                let l = (dx * dx + dy * dy).sqrt().max(1e-12);
                [cen[0] + r * dx / l, cen[1] + r * dy / l]
            }
        }
    };
    // The foot of the centre `cen` on the line of points `a..b`, when the
    // line runs along the circle's tangent (passes within TANGENT_GAP r).
    let tangent_foot = |a: usize, b: usize, cen: [f64; 2], r: f64| -> Option<[f64; 2]> {
        let foot = onto(&Fit::Line, a, b, cen);
        let gap = ((foot[0] - cen[0]).powi(2) + (foot[1] - cen[1]).powi(2)).sqrt() - r;
        (gap.abs() <= TANGENT_GAP * r).then_some(foot)
    };
    // The point of `range` nearest `q`.
    let nearest = |range: std::ops::Range<usize>, q: [f64; 2]| -> Option<usize> {
        let d2 = |x: usize| (flat[x][0] - q[0]).powi(2) + (flat[x][1] - q[1]).powi(2);
        range.min_by(|&x, &y| d2(x).total_cmp(&d2(y)))
    };
    // A line running into an arc along its tangent: the break is the
    // tangent point, the foot of the centre on the line. With noise the
    // segmentation puts it where the arc's points leave the line by more
    // than their scatter, some way into the arc. The points are split there
    // again and both pieces refitted, twice.
    let mut tangent: Vec<Option<[f64; 2]>> = vec![None; segs.len() - 1];
    for _ in 0..2 {
        for k in 0..segs.len() - 1 {
            let (a0, b0, f0) = segs[k];
            let (a1, b1, f1) = segs[k + 1];
            let (line, (cen, r)) = match (f0, f1) {
                (Fit::Line, Fit::Arc(c, r)) => ((a0, b0), (c, r)),
                (Fit::Arc(c, r), Fit::Line) => ((a1, b1), (c, r)),
                _ => continue,
            };
            tangent[k] = tangent_foot(line.0, line.1, cen, r);
            let Some(foot) = tangent[k] else {
                continue;
            };
            // The new split: the point nearest the foot, each side keeping
            // enough points.
            let lo = a0 + PIECE_POINTS;
            let hi = b1.saturating_sub(PIECE_POINTS);
            if lo >= hi {
                continue;
            }
            let Some(cut) = nearest(lo..hi + 1, foot) else {
                continue;
            };
            let refit = |a: usize, b: usize, f: Fit| -> Fit {
                match f {
                    Fit::Line => Fit::Line,
                    Fit::Arc(..) => prefix[b]
                        .minus(&prefix[a])
                        .circle()
                        .map_or(f, |(c, r, _)| Fit::Arc(c, r)),
                }
            };
            segs[k] = (a0, cut, refit(a0, cut, f0));
            segs[k + 1] = (cut, b1, refit(cut, b1, f1));
        }
    }
    // Ends in junctions stay the chain's: each must lie on its piece. A free
    // end goes where the points end: a stray overshoot of the old curves
    // past a rounded corner must not pin it.
    let off = |fit: &Fit, a: usize, b: usize, p: &P3| -> f64 {
        let d = sub(p, &mean);
        let q = [dot(&d, &e1), dot(&d, &e2)];
        let across = dot(&d, &normal);
        let on = onto(fit, a, b, q);
        ((q[0] - on[0]).powi(2) + (q[1] - on[1]).powi(2) + across * across).sqrt()
    };
    let end_off = END_OFF.max(2.0 * tol2.sqrt());
    let (a0, b0, f0) = segs[0];
    let (a1, b1, f1) = segs[segs.len() - 1];
    let start = match start {
        Some(p) if off(&f0, a0, b0, &p) > end_off => return None,
        Some(p) => p,
        None => lift(onto(&f0, a0, b0, flat[a0])),
    };
    let end = match end {
        Some(p) if off(&f1, a1, b1, &p) > end_off => return None,
        Some(p) => p,
        None => lift(onto(&f1, a1, b1, flat[b1 - 1])),
    };
    // Two free ends that nearly meet, a line's and an arc's: a loop broken
    // where the old curves overlapped (the line overshooting into the arc).
    // It closes at the tangent point; the line's points past it, in the
    // arc's stretch, leave the line's fit.
    let mut closed = None;
    let last = segs.len() - 1;
    if segs.len() > 2 && norm(&sub(&start, &end)) <= CLOSE_GAP {
        let pair = match (f0, f1) {
            (Fit::Line, Fit::Arc(c, r)) => Some((0, c, r)),
            (Fit::Arc(c, r), Fit::Line) => Some((last, c, r)),
            _ => None,
        };
        if let Some((li, cen, r)) = pair {
            for _ in 0..2 {
                let (a, b, _) = segs[li];
                closed = tangent_foot(a, b, cen, r);
                let Some(foot) = closed else {
                    break;
                };
                let range = if li == 0 {
                    a..b.saturating_sub(PIECE_POINTS)
                } else {
                    (a + PIECE_POINTS).min(b)..b
                };
                let Some(cut) = nearest(range, foot) else {
                    break;
                };
                if li == 0 {
                    segs[0].0 = cut;
                } else {
                    segs[last].1 = cut + 1;
                }
            }
        }
    }
    let (start, end) = match closed {
        Some(foot) => (lift(foot), lift(foot)),
        None => (start, end),
    };
    let mut ends: Vec<P3> = vec![start];
    for (k, w) in segs.windows(2).enumerate() {
        if let Some(t) = tangent[k] {
            ends.push(lift(t));
            continue;
        }
        let (a0, b0, f0) = w[0];
        let (a1, b1, f1) = w[1];
        let p = onto(&f0, a0, b0, flat[b0 - 1]);
        let q = onto(&f1, a1, b1, flat[a1]);
        ends.push(lift([(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0]));
    }
    ends.push(end);
    let chain: Vec<Piece> = segs
        .iter()
        .enumerate()
        .map(|(k, &(a, b, fit))| match fit {
            Fit::Line => Piece::Line([ends[k], ends[k + 1]]),
            Fit::Arc(..) => Piece::Arc([
                ends[k],
                lift(onto(&fit, a, b, flat[(a + b) / 2])),
                ends[k + 1],
            ]),
        })
        .collect();
    let samples: Vec<P3> = chain.iter().flat_map(Piece::dense).collect();
    let rss_chain = rss(&samples, pts).max(1e-12 * n as f64);
    let ok = n as f64 * (rss_chain / rss_now).ln() + (dof(&chain) - dof_now) * ln_n <= 0.0;
    ok.then_some((chain, closed.is_some()))
}

/// Free coordinates of a path of curves meeting end to end, in their plane:
/// two per inner end (shared), none inside a line, one inside an arc (its
/// bulge), four inside a cubic (two inner control points).
pub(crate) fn dof(path: &[Piece]) -> f64 {
    let inner: f64 = path
        .iter()
        .map(|p| match p {
            Piece::Line(_) => 0.0,
            Piece::Arc(_) => 1.0,
            Piece::Circle(_) => 2.0,
            Piece::Cubic(_) => 4.0,
        })
        .sum();
    inner + 2.0 * (path.len().max(1) - 1) as f64
}

/// Sum of squared distances from `pts` to the polyline through `samples`.
fn rss(samples: &[P3], pts: &[P3]) -> f64 {
    let all: Vec<u32> = (0..pts.len() as u32).collect();
    arcs::sample_rss(samples, pts, &all)
}

/// The points `owned` of `targets` in the order of travel along a curve
/// given by its dense `samples` (by their nearest sample).
pub(crate) fn ordered(samples: &[P3], targets: &[P3], owned: &[u32]) -> Vec<P3> {
    let tree = KdIndex::new(samples);
    let mut order: Vec<(usize, P3)> = owned
        .iter()
        .filter_map(|&i| {
            let p = targets[i as usize];
            tree.nearest(&p).map(|(k, _)| (k, p))
        })
        .collect();
    order.sort_by_key(|x| x.0);
    order.into_iter().map(|x| x.1).collect()
}

/// A piece's end (`true`: the end at t = 1).
pub(crate) fn end_of(p: &Piece, e: bool) -> P3 {
    match (p, e) {
        (Piece::Line(l), false) => l[0],
        (Piece::Line(l), true) => l[1],
        (Piece::Arc(a) | Piece::Circle(a), false) => a[0],
        (Piece::Arc(a), true) => a[2],
        (Piece::Circle(a), true) => a[0],
        (Piece::Cubic(c), false) => c[0],
        (Piece::Cubic(c), true) => c[3],
    }
}

/// The pieces, each with whether it runs backwards, of the path through
/// two-curve junctions that contains piece `i`, and the junctions at its two
/// ends (`None`: a free end; the same one twice for a loop). `through[j]`
/// says whether junction `j` joins exactly two ends of two different pieces.
#[allow(clippy::type_complexity)]
fn path_of(
    i: usize,
    at: &[[Option<usize>; 2]],
    junctions: &[Option<JunctionOut>],
    through: &[bool],
) -> (Vec<(usize, bool)>, [Option<usize>; 2]) {
    let other = |j: usize, from: (usize, bool)| -> Option<(usize, bool)> {
        junctions[j]
            .as_ref()?
            .ends
            .iter()
            .copied()
            .find(|&e| e != from)
    };
    // Walk back from i's start to the path's first piece: `(p, r)` enters p
    // by its end `r` and leaves by `!r`.
    let (mut first, mut rev) = (i, false);
    for _ in 0..at.len() {
        let Some(j) = at[first][usize::from(rev)].filter(|&j| through[j]) else {
            break;
        };
        let Some((q, qe)) = other(j, (first, rev)) else {
            break;
        };
        if q == i {
            break;
        }
        // q leaves by qe.
        (first, rev) = (q, !qe);
    }
    let mut path = vec![(first, rev)];
    let start = at[first][usize::from(rev)];
    let end = loop {
        let (p, r) = *path.last().expect("one piece");
        let Some(j) = at[p][usize::from(!r)] else {
            break None;
        };
        if !through[j] {
            break Some(j);
        }
        let Some((q, qe)) = other(j, (p, !r)) else {
            break Some(j);
        };
        if path.iter().any(|x| x.0 == q) {
            break Some(j);
        }
        // q enters by qe.
        path.push((q, qe));
    };
    (path, [start, end])
}

/// Replaces each path of curves meeting end to end in two-curve junctions
/// that is a line-arc chain (see [`line_arc_chain`]) by the chain's lines
/// and arcs, meeting in new two-curve junctions; the path's points go to the
/// nearest of them.
pub(crate) fn split_chains(
    pieces: &mut Vec<Option<Piece>>,
    junctions: &mut Vec<Option<JunctionOut>>,
    owned: &mut Vec<Vec<u32>>,
    targets: &[P3],
) {
    let mut at = vec![[None; 2]; pieces.len()];
    for (j, jn) in junctions.iter().enumerate() {
        for &(c, e) in jn.iter().flat_map(|x| &x.ends) {
            if c < at.len() {
                at[c][usize::from(e)] = Some(j);
            }
        }
    }
    let through: Vec<bool> = junctions
        .iter()
        .map(|j| {
            j.as_ref()
                .is_some_and(|j| j.ends.len() == 2 && j.ends[0].0 != j.ends[1].0)
        })
        .collect();
    let mut done = vec![false; pieces.len()];
    for i in 0..pieces.len() {
        if done[i] || pieces[i].is_none() {
            continue;
        }
        let (path, [js, je]) = path_of(i, &at, junctions, &through);
        for &(p, _) in &path {
            done[p] = true;
        }
        let Some(now): Option<Vec<Piece>> = path
            .iter()
            .map(|&(p, r)| {
                let piece = pieces[p]?;
                Some(if r { reversed(&piece) } else { piece })
            })
            .collect()
        else {
            continue;
        };
        if !now
            .iter()
            .any(|p| matches!(p, Piece::Cubic(_) | Piece::Arc(_)))
        {
            continue;
        }
        let dense: Vec<Vec<P3>> = now.iter().map(Piece::dense).collect();
        let pts: Vec<P3> = path
            .iter()
            .zip(&dense)
            .flat_map(|(&(p, _), d)| ordered(d, targets, &owned[p]))
            .collect();
        let samples = dense.concat();
        let (start, end) = (
            js.map(|_| end_of(&now[0], false)),
            je.map(|_| end_of(&now[now.len() - 1], true)),
        );
        let Some((chain, closed)) =
            line_arc_chain(&pts, start, end, rss(&samples, &pts), dof(&now))
        else {
            continue;
        };
        // The path's slots, then new ones.
        let mut slots: Vec<usize> = path.iter().map(|x| x.0).collect();
        while slots.len() < chain.len() {
            slots.push(pieces.len());
            pieces.push(None);
            owned.push(Vec::new());
        }
        let all: Vec<u32> = path.iter().flat_map(|&(p, _)| owned[p].clone()).collect();
        for &s in &slots {
            pieces[s] = None;
            owned[s].clear();
        }
        // Inner junctions go; the two at the path's ends move to the chain's.
        for w in path.windows(2) {
            if let Some(j) = at[w[0].0][usize::from(!w[0].1)] {
                junctions[j] = None;
            }
        }
        let (first, last) = (path[0], path[path.len() - 1]);
        let (c0, c1) = (slots[0], slots[chain.len() - 1]);
        for (j, from, to) in [
            (js, (first.0, first.1), (c0, false)),
            (je, (last.0, !last.1), (c1, true)),
        ] {
            if let Some(jn) = j.and_then(|j| junctions[j].as_mut()) {
                for e in &mut jn.ends {
                    if *e == from {
                        *e = to;
                    }
                }
            }
        }
        let trees: Vec<KdIndex> = chain.iter().map(|p| KdIndex::new(&p.dense())).collect();
        for &t in &all {
            let p = &targets[t as usize];
            let d = |k: usize| trees[k].nearest(p).map_or(f64::INFINITY, |x| x.1);
            let k = (0..chain.len())
                .min_by(|&a, &b| d(a).total_cmp(&d(b)))
                .unwrap_or(0);
            owned[slots[k]].push(t);
        }
        if closed {
            junctions.push(Some(JunctionOut {
                position: end_of(&chain[0], false),
                ends: vec![(slots[chain.len() - 1], true), (slots[0], false)],
            }));
        }
        for (k, piece) in chain.into_iter().enumerate() {
            if k > 0 {
                junctions.push(Some(JunctionOut {
                    position: end_of(&piece, false),
                    ends: vec![(slots[k - 1], true), (slots[k], false)],
                }));
            }
            pieces[slots[k]] = Some(piece);
        }
    }
}

/// The same curve, travelled the other way.
fn reversed(p: &Piece) -> Piece {
    match p {
        Piece::Line(l) => Piece::Line([l[1], l[0]]),
        Piece::Arc(a) => Piece::Arc([a[2], a[1], a[0]]),
        Piece::Circle(a) => Piece::Circle([a[0], a[2], a[1]]),
        Piece::Cubic(c) => Piece::Cubic(reverse(c)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fitter::cleanup::dense;
    use crate::fitter::geom::fit_cubic;
    use crate::fitter::index::dist2;

    /// A side of 40 spacings running into a quarter circle of radius `r`
    /// (tangent at (40, 0, 0)), points half a spacing apart, with a
    /// deterministic wobble of `wobble` spacings across.
    fn side_and_corner(r: f64, wobble: f64) -> Vec<P3> {
        let mut pts: Vec<P3> = (0..80).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        let n = (r * std::f64::consts::FRAC_PI_2 / 0.5).round() as usize;
        pts.extend((0..=n).map(|i| {
            let a = i as f64 / n as f64 * std::f64::consts::FRAC_PI_2;
            [40.0 + r * a.sin(), r - r * a.cos(), 0.0]
        }));
        for (k, p) in pts.iter_mut().enumerate() {
            p[2] += wobble * ((k as f64) * 1.7).sin();
            p[1] += wobble * ((k as f64) * 2.3).cos();
        }
        pts
    }

    #[test]
    fn a_cubic_over_a_side_and_its_rounded_corner_becomes_a_line_and_an_arc() {
        for (r, wobble) in [(10.0, 0.0), (20.0, 0.2), (30.0, 0.3)] {
            let pts = side_and_corner(r, wobble);
            let c = fit_cubic(&pts, pts[0], *pts.last().unwrap(), 5).expect("a cubic");
            let rss_cubic = rss(&dense(&c), &pts);
            let (chain, closed) =
                line_arc_chain(&pts, Some(c[0]), Some(c[3]), rss_cubic, 4.0).expect("a chain");
            assert!(!closed);
            assert_eq!(chain.len(), 2, "r {r}: {chain:?}");
            let (Piece::Line(l), Piece::Arc(a)) = (&chain[0], &chain[1]) else {
                panic!("r {r}: {chain:?}");
            };
            assert_eq!(l[0], c[0]);
            assert_eq!(a[2], c[3]);
            assert_eq!(l[1], a[0]);
            assert!(dist2(&l[1], &[40.0, 0.0, 0.0]) < 3.0 * 3.0, "r {r}: {l:?}");
            let f = arcs::frame(a, false).expect("an arc");
            assert!((f.radius - r).abs() < 0.05 * r, "r {r}: {}", f.radius);
        }
    }

    #[test]
    fn a_path_over_two_sides_and_a_rounded_corner_becomes_line_arc_line() {
        // Side (0, 0) -> (40, 0), a quarter circle of radius 15 to (55, 15),
        // side to (55, 55); points half a spacing apart with a wobble of 0.3.
        let (r, h) = (15.0, std::f64::consts::FRAC_PI_2);
        let mut pts: Vec<P3> = (0..80).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        let n = (r * h / 0.5).round() as usize;
        pts.extend((0..n).map(|i| {
            let a = i as f64 / n as f64 * h;
            [40.0 + r * a.sin(), r - r * a.cos(), 0.0]
        }));
        pts.extend((0..=80).map(|i| [55.0, 15.0 + i as f64 * 0.5, 0.0]));
        for (k, p) in pts.iter_mut().enumerate() {
            p[2] += 0.3 * ((k as f64) * 1.7).sin();
            p[0] += 0.3 * ((k as f64) * 2.3).cos();
        }
        // As the clean-up leaves it: half the first side as a line, the rest
        // as one cubic, meeting in a two-curve junction.
        let c = fit_cubic(&pts[40..], pts[40], *pts.last().unwrap(), 5).expect("a cubic");
        let mut pieces = vec![Some(Piece::Line([pts[0], pts[40]])), Some(Piece::Cubic(c))];
        let mut junctions = vec![Some(JunctionOut {
            position: pts[40],
            ends: vec![(0, true), (1, false)],
        })];
        let mut owned = vec![
            (0..40).collect::<Vec<u32>>(),
            (40..pts.len() as u32).collect(),
        ];
        split_chains(&mut pieces, &mut junctions, &mut owned, &pts);
        let live: Vec<&Piece> = pieces.iter().flatten().collect();
        assert_eq!(live.len(), 3, "{live:?}");
        let (Piece::Line(a), Piece::Arc(b), Piece::Line(c)) = (live[0], live[1], live[2]) else {
            panic!("{live:?}");
        };
        // Free ends go where the points end, onto their pieces.
        assert!(dist2(&a[0], &pts[0]) < 1.0, "{a:?}");
        assert!(dist2(&c[1], pts.last().unwrap()) < 1.0, "{c:?}");
        assert!(a[0][1].abs() < 0.5 && (c[1][0] - 55.0).abs() < 0.5);
        assert_eq!((a[1], b[2]), (b[0], c[0]));
        assert!(dist2(&a[1], &[40.0, 0.0, 0.0]) < 2.0 * 2.0, "{a:?}");
        assert!(dist2(&c[0], &[55.0, 15.0, 0.0]) < 2.0 * 2.0, "{c:?}");
        // The old junction went; the two new ones chain the pieces.
        let js: Vec<&JunctionOut> = junctions.iter().flatten().collect();
        assert_eq!(js.len(), 2, "{js:?}");
        assert!(js.iter().all(|j| j.ends.len() == 2));
        assert_eq!(owned.iter().map(Vec::len).sum::<usize>(), pts.len());
        // A straight path is left alone.
        let line: Vec<P3> = (0..100).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        let mut pieces = vec![Some(Piece::Line([line[0], line[99]]))];
        let mut owned = vec![(0..100).collect::<Vec<u32>>()];
        split_chains(&mut pieces, &mut Vec::new(), &mut owned, &line);
        assert_eq!(pieces, vec![Some(Piece::Line([line[0], line[99]]))]);
    }

    #[test]
    fn a_free_end_goes_where_the_points_end_and_a_junction_end_must_lie_on_its_piece() {
        // The side and corner, the cubic's last end 4 spacings out from the
        // circle (where a stray overshoot past a rounded corner leaves the
        // path's end): in a junction that end refuses the chain; free, the
        // chain ends on the arc at the last point.
        let r = 20.0;
        let pts = side_and_corner(r, 0.2);
        let c = fit_cubic(&pts, pts[0], *pts.last().unwrap(), 5).expect("a cubic");
        let rss_cubic = rss(&dense(&c), &pts);
        let past = [40.0 + r + 4.0, r, 0.0];
        assert!(line_arc_chain(&pts, Some(c[0]), Some(past), rss_cubic, 4.0).is_none());
        let (chain, _) = line_arc_chain(&pts, Some(c[0]), None, rss_cubic, 4.0).expect("a chain");
        let (Piece::Line(l), Piece::Arc(a)) = (&chain[0], &chain[1]) else {
            panic!("{chain:?}");
        };
        assert_eq!(l[0], c[0]);
        assert!(dist2(&a[2], pts.last().unwrap()) < 0.5 * 0.5, "{a:?}");
        let f = arcs::frame(a, false).expect("an arc");
        assert!((f.radius - r).abs() < 0.05 * r, "{}", f.radius);
        // Both ends free: the line starts at the first point.
        let (chain, _) = line_arc_chain(&pts, None, None, rss_cubic, 4.0).expect("a chain");
        let Piece::Line(l) = &chain[0] else {
            panic!("{chain:?}");
        };
        assert!(dist2(&l[0], &pts[0]) < 0.5 * 0.5, "{l:?}");
    }

    #[test]
    fn a_loop_broken_where_a_side_overshoots_into_a_corner_closes_at_the_tangent_point() {
        // A rectangle 40 x 30 with corners of radius 10, points half a spacing apart with a
        // wobble of 0.2, in the order of travel from 5 points before the bottom side's
        // tangent point (10, 0) (the end of the last corner, where the old side ran on) to 10
        // points before it: the two free ends lie 2.5 spacings apart.
        let (r, q) = (10.0, std::f64::consts::FRAC_PI_2);
        let mut ring: Vec<P3> = Vec::new();
        let side = |ring: &mut Vec<P3>, a: [f64; 2], b: [f64; 2]| {
            let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / 0.5).round() as usize;
            ring.extend((0..n).map(|i| {
                let t = i as f64 / n as f64;
                [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), 0.0]
            }));
        };
        let corner = |ring: &mut Vec<P3>, c: [f64; 2], from: f64| {
            let n = (r * q / 0.5).round() as usize;
            ring.extend((0..n).map(|i| {
                let a = from + q * i as f64 / n as f64;
                [c[0] + r * a.cos(), c[1] + r * a.sin(), 0.0]
            }));
        };
        side(&mut ring, [10.0, 0.0], [50.0, 0.0]);
        corner(&mut ring, [50.0, 10.0], -q);
        side(&mut ring, [60.0, 10.0], [60.0, 40.0]);
        corner(&mut ring, [50.0, 40.0], 0.0);
        side(&mut ring, [50.0, 50.0], [10.0, 50.0]);
        corner(&mut ring, [10.0, 40.0], q);
        side(&mut ring, [0.0, 40.0], [0.0, 10.0]);
        corner(&mut ring, [10.0, 10.0], 2.0 * q);
        for (k, p) in ring.iter_mut().enumerate() {
            p[2] += 0.2 * ((k as f64) * 1.7).sin();
            p[1] += 0.2 * ((k as f64) * 2.3).cos();
        }
        let n = ring.len();
        let pts: Vec<P3> = (0..n - 5).map(|k| ring[(k + n - 5) % n]).collect();
        let (chain, closed) =
            line_arc_chain(&pts, None, None, 0.5 * pts.len() as f64, 0.0).expect("a chain");
        assert!(closed, "{chain:?}");
        assert_eq!(chain.len(), 8, "{chain:?}");
        let (Piece::Line(first), Piece::Arc(last)) = (&chain[0], &chain[7]) else {
            panic!("{chain:?}");
        };
        assert_eq!(first[0], last[2]);
        assert!(dist2(&first[0], &[10.0, 0.0, 0.0]) < 1.0, "{first:?}");
        // The last corner half missing (ends 17 spacings apart): the chain stays open.
        let open: Vec<P3> = ring[..n - 40].to_vec();
        let (chain, closed) =
            line_arc_chain(&open, None, None, 0.5 * open.len() as f64, 0.0).expect("a chain");
        assert!(!closed, "{chain:?}");
    }

    #[test]
    fn a_path_scattering_over_a_spacing_is_left_alone() {
        // The side and corner again, scattering 1.08 spacings about their
        // cubic (as junk a field leaves does): no line or arc is sure there,
        // although the segmentation and the criterion alone would take one.
        let pts = side_and_corner(20.0, 1.0);
        let c = fit_cubic(&pts, pts[0], *pts.last().unwrap(), 5).expect("a cubic");
        let rss_cubic = rss(&dense(&c), &pts);
        assert!(rss_cubic / pts.len() as f64 > 1.0);
        assert!(line_arc_chain(&pts, Some(c[0]), Some(c[3]), rss_cubic, 4.0).is_none());
    }
}
