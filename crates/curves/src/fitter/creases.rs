//! Hidden concave creases: edges of a solid that no view shows.
//!
//! Where two plates meet at a concave crease and both faces take the same
//! light, the renders show no edge there, so the field has no points on it.
//! The wireframe still says where the crease is. A solid's corner joins at
//! least three edges, so a corner where only two lines meet misses one. That
//! edge is where the two faces beside the corner meet that are not the two
//! lines' own face, and each of those faces is the plane of one of the lines
//! and the line its far end turns into. The missing edge runs from the corner
//! into both faces until it meets another such edge (at a hidden corner) or
//! the wireframe. Where the field does have some points on such an edge,
//! the fitter may have made a wavy cubic of them, or a cubic bulging into
//! junk beside them that hangs from the edge's far corner: the new edge
//! replaces either.

use std::collections::HashMap;

use super::chains::end_of;
use super::cleanup::{Cleaned, JunctionOut, Piece, supported};
use super::geom::{add, cross, norm, scale, unit};
use super::index::{KdIndex, P3, bounds, dot, sub};

/// Least angle between a corner's two lines, and between two faces, for
/// either to count as distinct (sine).
const MIN_SIN: f64 = 0.5;

/// Least angle between a new edge and each of its faces' lines' side
/// (sine): the edge must run into both faces.
const MIN_SIDE: f64 = 0.17;

/// Distance (spacings) within which two new edges meet, or a new edge meets
/// the wireframe.
const MEET: f64 = 2.5;

/// Shortest new edge (spacings).
const MIN_LEN: f64 = 4.0;

/// Step (spacings) at which a new edge probes for the wireframe.
const PROBE: f64 = 0.25;

/// Rounds: a hidden corner made in one round is a corner of the next.
const ROUNDS: usize = 4;

fn at(o: &P3, d: &P3, s: f64) -> P3 {
    [o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]]
}

/// A corner's missing edge: from `origin` (junction `junction`) along `dir`.
#[derive(Debug, Clone, Copy)]
struct Ray {
    origin: P3,
    dir: P3,
    junction: usize,
}

/// Where a ray ends.
#[derive(Debug, Clone, Copy)]
enum Stop {
    /// At the hidden corner where it meets ray `other`.
    Meet { other: usize, point: P3 },
    /// On the wireframe: at junction `junction`.
    Junction { junction: usize },
    /// On the wireframe: at the free end of a curve.
    FreeEnd { curve: usize, at_end: bool },
    /// On the wireframe: inside line `curve`, split there.
    Split { curve: usize, point: P3 },
}

/// The direction of line `l` away from its end `at_end`, and that end's
/// opposite.
fn outgoing(l: &[P3; 2], at_end: bool) -> P3 {
    if at_end {
        sub(&l[0], &l[1])
    } else {
        sub(&l[1], &l[0])
    }
}

/// Farthest a free line end is extended to close a corner (spacings).
const CLOSE_REACH: f64 = 64.0;

/// Longest spur dropped before corners close (spacings).
const SPUR: f64 = 8.0;

/// Tube (spacings) around a new edge within which a curve other than a line
/// runs along it, and the share of the curve that must: such a curve is the
/// edge's own points fitted as a wavy cubic or arc, and the edge replaces it.
const ALONG: f64 = 2.0 * MEET;
const ALONG_SHARE: f64 = 0.8;
/// The wider tube (spacings) for a curve other than a line joined to
/// nothing: the field smears a concave crease's density beside it, and such
/// a streak fitted on its own hangs free beside the edge.
const LOOSE_ALONG: f64 = 12.0;

/// Adds the hidden creases of `c`; returns how many lines were added.
/// Only lines take part: a crease between curved faces is not a line.
///
/// First, short hooks hanging from line ends go (see [`drop_spurs`]), and
/// pairs of free line ends whose lines meet ahead of both are extended to
/// that corner, where the `points` run along both extensions: a solid's
/// edges have no free ends, and a corner left open hides the corner's
/// missing edge (a rounded corner's points leave the lines, so it stays
/// open). A new edge replaces the curves other than lines that run along
/// it (its own points fitted as a wavy cubic).
pub(crate) fn complete(c: &mut Cleaned, points: &[P3]) -> usize {
    drop_spurs(c);
    close_corners(c, points);
    let mut added = 0;
    for _ in 0..ROUNDS {
        match round(c) {
            0 => break,
            n => added += n,
        }
    }
    added
}

fn length(p: &Piece) -> f64 {
    p.dense().windows(2).map(|w| norm(&sub(&w[1], &w[0]))).sum()
}

/// Removes the curves marked `dead`, and their ends from the junctions.
fn remove(c: &mut Cleaned, dead: &[bool]) {
    let pieces = std::mem::take(&mut c.curves)
        .into_iter()
        .zip(dead)
        .map(|(p, &d)| (!d).then_some(p))
        .collect();
    let junctions = std::mem::take(&mut c.junctions)
        .into_iter()
        .map(Some)
        .collect();
    *c = Cleaned::compact(pieces, junctions);
}

/// Drops each curve other than a line, shorter than [`SPUR`], that hangs
/// with one free end from a junction of only itself and a line; returns how
/// many. Where a line's points bend into a corner the fitter can end the
/// line with such a hook, and the hook keeps the corner from closing.
fn drop_spurs(c: &mut Cleaned) -> usize {
    let joined: std::collections::HashSet<(usize, bool)> = c
        .junctions
        .iter()
        .flat_map(|j| j.ends.iter().copied())
        .collect();
    let mut dead = vec![false; c.curves.len()];
    for j in &c.junctions {
        let [a, b] = j.ends[..] else { continue };
        for ((k, e), (other, _)) in [(a, b), (b, a)] {
            let spur = &c.curves[k];
            if !matches!(spur, Piece::Line(_))
                && line(c, other).is_some()
                && !joined.contains(&(k, !e))
                && length(spur) < SPUR
            {
                dead[k] = true;
            }
        }
    }
    let n = dead.iter().filter(|&&d| d).count();
    if n > 0 {
        remove(c, &dead);
    }
    n
}

/// Extends pairs of free line ends to the corner where their lines meet
/// (within [`MEET`], ahead of both ends, at most [`CLOSE_REACH`] on, the
/// points running along both extensions), nearest corners first; returns
/// how many corners were closed.
fn close_corners(c: &mut Cleaned, points: &[P3]) -> usize {
    let joined: std::collections::HashSet<(usize, bool)> = c
        .junctions
        .iter()
        .flat_map(|j| j.ends.iter().copied())
        .collect();
    let free: Vec<(usize, bool, Ray)> = (0..c.curves.len())
        .flat_map(|k| [(k, false), (k, true)])
        .filter(|e| !joined.contains(e))
        .filter_map(|(k, e)| {
            let l = line(c, k)?;
            let dir = unit(&outgoing(l, !e))?;
            Some((
                k,
                e,
                Ray {
                    origin: l[usize::from(e)],
                    dir,
                    junction: usize::MAX,
                },
            ))
        })
        .collect();
    let mut pairs = Vec::new();
    for (i, a) in free.iter().enumerate() {
        for (j, b) in free.iter().enumerate().skip(i + 1) {
            if a.0 == b.0 || norm(&cross(&a.2.dir, &b.2.dir)) < MIN_SIN {
                continue;
            }
            let Some((s, u, gap)) = approach(&a.2, &b.2) else {
                continue;
            };
            if gap < MEET && s > -MEET && u > -MEET && s.max(u) < CLOSE_REACH {
                pairs.push((s.max(u), i, j, s, u));
            }
        }
    }
    if pairs.is_empty() {
        return 0;
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    let tree = KdIndex::new(points);
    let mut used = vec![false; free.len()];
    let mut closed = 0;
    for (_, i, j, s, u) in pairs {
        if used[i] || used[j] {
            continue;
        }
        let (a, b) = (&free[i], &free[j]);
        let m = at(&a.2.origin, &a.2.dir, s);
        let n = at(&b.2.origin, &b.2.dir, u);
        let corner = scale(&add(&m, &n), 0.5);
        if !supported(&tree, &a.2.origin, &corner) || !supported(&tree, &b.2.origin, &corner) {
            continue;
        }
        for &(k, e, _) in [a, b] {
            if let Piece::Line(l) = &mut c.curves[k] {
                l[usize::from(e)] = corner;
            }
        }
        c.junctions.push(JunctionOut {
            position: corner,
            ends: vec![(a.0, a.1), (b.0, b.1)],
        });
        used[i] = true;
        used[j] = true;
        closed += 1;
    }
    closed
}

fn line(c: &Cleaned, i: usize) -> Option<&[P3; 2]> {
    match c.curves.get(i) {
        Some(Piece::Line(l)) => Some(l),
        _ => None,
    }
}

/// The face beside line `ci` at its far end from the corner: the plane of
/// the line and the line its far end turns into, if exactly one such line
/// leaves the plane `n0` of the corner's own two lines. Its normal and the
/// side of line `ci` the face lies on.
fn face(
    c: &Cleaned,
    at_junction: &HashMap<(usize, bool), usize>,
    ci: usize,
    corner_end: bool,
    n0: &P3,
) -> Option<(P3, P3)> {
    let l = line(c, ci)?;
    let d = unit(&outgoing(l, corner_end))?;
    let far = *at_junction.get(&(ci, !corner_end))?;
    let mut found = None;
    for &(k, e) in &c.junctions[far].ends {
        if k == ci {
            continue;
        }
        let Some(lk) = line(c, k) else { continue };
        let Some(dk) = unit(&outgoing(lk, e)) else {
            continue;
        };
        let n = cross(&d, &dk);
        if norm(&n) < MIN_SIN {
            continue;
        }
        let n = unit(&n)?;
        if norm(&cross(&n, n0)) < MIN_SIN {
            continue; // the corner's own face
        }
        if found.is_some() {
            return None; // two faces: which one is not known
        }
        // The other line's direction, less its part along this line.
        let along = dot(&dk, &d);
        let side = sub(&dk, &d.map(|x| x * along));
        found = Some((n, unit(&side)?));
    }
    found
}

/// The missing edge of junction `j`, if it is a corner of two lines with a
/// face found beside each.
fn ray_of(c: &Cleaned, at_junction: &HashMap<(usize, bool), usize>, j: usize) -> Option<Ray> {
    let jn = &c.junctions[j];
    let [(a, ea), (b, eb)] = jn.ends[..] else {
        return None;
    };
    let da = unit(&outgoing(line(c, a)?, ea))?;
    let db = unit(&outgoing(line(c, b)?, eb))?;
    let n0 = cross(&da, &db);
    if norm(&n0) < MIN_SIN {
        return None;
    }
    let n0 = unit(&n0)?;
    let (na, sa) = face(c, at_junction, a, ea, &n0)?;
    let (nb, sb) = face(c, at_junction, b, eb, &n0)?;
    let e = cross(&na, &nb);
    if norm(&e) < MIN_SIN {
        return None;
    }
    let mut e = unit(&e)?;
    if dot(&e, &sa) < 0.0 {
        e = e.map(|x| -x);
    }
    if dot(&e, &sa) < MIN_SIDE || dot(&e, &sb) < MIN_SIDE || dot(&e, &n0).abs() < MIN_SIN {
        return None;
    }
    Some(Ray {
        origin: jn.position,
        dir: e,
        junction: j,
    })
}

/// Closest approach of two rays: their parameters and distance.
fn approach(r: &Ray, q: &Ray) -> Option<(f64, f64, f64)> {
    let w = sub(&r.origin, &q.origin);
    let b = dot(&r.dir, &q.dir);
    let den = 1.0 - b * b;
    if den < 1e-6 {
        return None;
    }
    let (dr, dq) = (dot(&r.dir, &w), dot(&q.dir, &w));
    let s = (b * dq - dr) / den;
    let u = (dq - b * dr) / den;
    let gap = norm(&sub(&at(&r.origin, &r.dir, s), &at(&q.origin, &q.dir, u)));
    Some((s, u, gap))
}

/// One round: every corner's ray, where each stops, and the new lines.
/// Returns how many lines were added.
fn round(c: &mut Cleaned) -> usize {
    let mut at_junction = HashMap::new();
    for (j, jn) in c.junctions.iter().enumerate() {
        for &(k, e) in &jn.ends {
            at_junction.insert((k, e), j);
        }
    }
    let rays: Vec<Ray> = (0..c.junctions.len())
        .filter_map(|j| ray_of(c, &at_junction, j))
        .collect();
    if rays.is_empty() {
        return 0;
    }
    // The wireframe, densely sampled, for the rays' stops on it.
    let mut samples = Vec::new();
    let mut owner = Vec::new();
    let dense: Vec<Vec<P3>> = c.curves.iter().map(Piece::dense).collect();
    for (k, d) in dense.iter().enumerate() {
        samples.extend_from_slice(d);
        owner.extend(std::iter::repeat_n(k, d.len()));
    }
    if samples.is_empty() {
        return 0;
    }
    let (lo, hi) = bounds(&samples);
    let reach = norm(&sub(&hi, &lo));
    let tree = KdIndex::new(&samples);
    let stops: Vec<Option<(f64, Stop, Vec<usize>)>> = rays
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let own: Vec<usize> = c.junctions[r.junction].ends.iter().map(|e| e.0).collect();
            let along = runs_along(c, &dense, &at_junction, r, &own, reach);
            let mut best: Option<(f64, Stop)> = None;
            for (k, q) in rays.iter().enumerate() {
                if k == i {
                    continue;
                }
                if let Some((s, u, gap)) = approach(r, q)
                    && s > MIN_LEN
                    && u > MIN_LEN
                    && s < reach
                    && gap < MEET
                    && best.is_none_or(|b| s < b.0)
                {
                    let m = at(&r.origin, &r.dir, s);
                    let n = at(&q.origin, &q.dir, u);
                    let point = scale(&add(&m, &n), 0.5);
                    best = Some((s, Stop::Meet { other: k, point }));
                }
            }
            let limit = best.map_or(reach, |b| b.0);
            let ignore: Vec<usize> = own.iter().chain(&along).copied().collect();
            if let Some((s, stop)) = wireframe_stop(c, r, &ignore, &tree, &owner, limit) {
                best = Some((s, stop));
            }
            best.map(|(s, stop)| {
                // Only what runs along the new edge itself goes.
                let mut gone: Vec<usize> = along
                    .into_iter()
                    .filter(|&k| share_along(&dense[k], r, s, tube(&at_junction, k)) >= ALONG_SHARE)
                    .collect();
                let (s, stop) = match stand_in(c, &at_junction, r, stop, s) {
                    Some((t, on, k)) => {
                        gone.push(k);
                        (t, on)
                    }
                    None => (s, stop),
                };
                (s, stop, gone)
            })
        })
        .collect();
    apply(c, &rays, &stops)
}

/// Where a ray that stops at the free end of a curve other than a line goes
/// on to, when that curve's other end is a junction ahead on the ray: the
/// curve joins the two ends the new edge joins, so it stands in for it (the
/// edge's few points and some junk beside them fitted as a bulging cubic),
/// and the edge replaces it, running on to the junction. Returns the new
/// stop, its distance along the ray and the curve.
fn stand_in(
    c: &Cleaned,
    at_junction: &HashMap<(usize, bool), usize>,
    r: &Ray,
    stop: Stop,
    s: f64,
) -> Option<(f64, Stop, usize)> {
    let Stop::FreeEnd { curve, at_end } = stop else {
        return None;
    };
    if matches!(c.curves[curve], Piece::Line(_) | Piece::Circle(_)) {
        return None;
    }
    let j = *at_junction.get(&(curve, !at_end))?;
    if j == r.junction {
        return None;
    }
    let w = sub(&c.junctions[j].position, &r.origin);
    let t = dot(&w, &r.dir);
    (t > s && norm(&sub(&w, &scale(&r.dir, t))) < MEET).then_some((
        t,
        Stop::Junction { junction: j },
        curve,
    ))
}

/// The share of `samples` within `tube` of ray `r` up to `s`.
fn share_along(samples: &[P3], r: &Ray, s: f64, tube: f64) -> f64 {
    let near = samples
        .iter()
        .filter(|p| {
            let w = sub(p, &r.origin);
            let t = dot(&w, &r.dir);
            t > 0.0 && t < s + tube && norm(&sub(&w, &scale(&r.dir, t))) < tube
        })
        .count();
    near as f64 / samples.len().max(1) as f64
}

/// The tube around a new edge that curve `k` must run in to give way to it:
/// [`LOOSE_ALONG`] when neither of its ends is at a junction, else [`ALONG`].
fn tube(at_junction: &HashMap<(usize, bool), usize>, k: usize) -> f64 {
    if at_junction.contains_key(&(k, false)) || at_junction.contains_key(&(k, true)) {
        ALONG
    } else {
        LOOSE_ALONG
    }
}

/// The curves other than lines (and not of `own`) that run along ray `r`
/// for [`ALONG_SHARE`] of their length (in their [`tube`]).
fn runs_along(
    c: &Cleaned,
    dense: &[Vec<P3>],
    at_junction: &HashMap<(usize, bool), usize>,
    r: &Ray,
    own: &[usize],
    reach: f64,
) -> Vec<usize> {
    (0..c.curves.len())
        .filter(|k| !own.contains(k) && !matches!(c.curves[*k], Piece::Line(_)))
        .filter(|&k| share_along(&dense[k], r, reach, tube(at_junction, k)) >= ALONG_SHARE)
        .collect()
}

/// Where ray `r` first comes within [`MEET`] of a curve other than its own
/// corner's (`own`), before `limit`, at a junction, a free curve end or
/// inside a line. A pass by the inside of another curve does not stop it.
fn wireframe_stop(
    c: &Cleaned,
    r: &Ray,
    own: &[usize],
    tree: &KdIndex,
    owner: &[usize],
    limit: f64,
) -> Option<(f64, Stop)> {
    let mut s = MIN_LEN;
    while s < limit {
        // The next pass near the wireframe, at its nearest approach.
        let mut hit: Option<(f64, usize, f64)> = None;
        while s < limit {
            let p = at(&r.origin, &r.dir, s);
            match tree.nearest(&p) {
                Some((k, d2)) if d2 < MEET * MEET && !own.contains(&owner[k]) => {
                    if hit.is_some_and(|h| d2 >= h.2) {
                        break;
                    }
                    hit = Some((s, owner[k], d2));
                }
                _ if hit.is_some() => break,
                _ => {}
            }
            s += PROBE;
        }
        let (s_hit, curve, _) = hit?;
        if let Some(stop) = stop_at(c, r, curve, &at(&r.origin, &r.dir, s_hit)) {
            return stop.map(|stop| (s_hit, stop));
        }
        s += PROBE;
    }
    None
}

/// What ray `r` meets at `p` near `curve`: `Some(None)` when it ends there
/// without a line (its own corner), `None` when it passes on.
fn stop_at(c: &Cleaned, r: &Ray, curve: usize, p: &P3) -> Option<Option<Stop>> {
    let near = |q: &P3| norm(&sub(q, p)) < MEET;
    if let Some(j) = c.junctions.iter().position(|j| near(&j.position)) {
        return Some((j != r.junction).then_some(Stop::Junction { junction: j }));
    }
    let in_junction = |k: usize, e: bool| c.junctions.iter().any(|j| j.ends.contains(&(k, e)));
    if !matches!(c.curves[curve], Piece::Circle(_)) {
        for at_end in [false, true] {
            if near(&end_of(&c.curves[curve], at_end)) && !in_junction(curve, at_end) {
                return Some(Some(Stop::FreeEnd { curve, at_end }));
            }
        }
    }
    let Piece::Line(l) = &c.curves[curve] else {
        return None;
    };
    if !in_junction(curve, false) && !in_junction(curve, true) {
        // A line joined to nothing is no edge of the solid's graph to end on.
        return None;
    }
    let d = sub(&l[1], &l[0]);
    let len = norm(&d);
    let t = if len > 0.0 {
        dot(&sub(p, &l[0]), &d) / (len * len)
    } else {
        0.0
    };
    (t * len > MIN_LEN && (1.0 - t) * len > MIN_LEN).then_some(Some(Stop::Split {
        curve,
        point: at(&l[0], &d, t),
    }))
}

/// Adds the new lines: a pair of rays that meet each other first makes a
/// hidden corner; a ray that stops on the wireframe joins it there. A curve
/// or junction that one stop has changed is left to the next round for the
/// others (so two rays that run into each other's corners add one line).
fn apply(c: &mut Cleaned, rays: &[Ray], stops: &[Option<(f64, Stop, Vec<usize>)>]) -> usize {
    let mut added = 0;
    let mut dead = vec![false; c.curves.len()];
    let mut busy_curve = vec![false; c.curves.len()];
    let mut busy = vec![false; c.junctions.len()];
    let add_line = |c: &mut Cleaned, r: &Ray, end: P3| -> usize {
        c.curves.push(Piece::Line([r.origin, end]));
        let k = c.curves.len() - 1;
        c.junctions[r.junction].ends.push((k, false));
        k
    };
    for (i, stop) in stops.iter().enumerate() {
        let Some((_, stop, ref gone)) = *stop else {
            continue;
        };
        let r = &rays[i];
        if busy[r.junction] {
            continue;
        }
        match stop {
            Stop::Meet { other, point } => {
                let mutual =
                    matches!(stops[other], Some((_, Stop::Meet { other: o, .. }, _)) if o == i);
                if !mutual || busy[rays[other].junction] {
                    continue;
                }
                let a = add_line(c, r, point);
                let b = add_line(c, &rays[other], point);
                c.junctions.push(JunctionOut {
                    position: point,
                    ends: vec![(a, true), (b, true)],
                });
                busy[rays[other].junction] = true;
                if let Some((_, _, g)) = &stops[other] {
                    bury(g, &mut dead, &mut busy_curve);
                }
            }
            Stop::Junction { junction } => {
                if busy[junction] {
                    continue;
                }
                let p = c.junctions[junction].position;
                let k = add_line(c, r, p);
                c.junctions[junction].ends.push((k, true));
                busy[junction] = true;
            }
            Stop::FreeEnd { curve, at_end } => {
                if busy_curve[curve] {
                    continue;
                }
                let p = end_of(&c.curves[curve], at_end);
                let k = add_line(c, r, p);
                c.junctions.push(JunctionOut {
                    position: p,
                    ends: vec![(curve, at_end), (k, true)],
                });
                busy_curve[curve] = true;
            }
            Stop::Split { curve, point } => {
                let Piece::Line(l) = c.curves[curve] else {
                    continue;
                };
                if busy_curve[curve] {
                    continue;
                }
                // The line's second half becomes a new curve, and its end's
                // junction follows it.
                c.curves[curve] = Piece::Line([l[0], point]);
                c.curves.push(Piece::Line([point, l[1]]));
                let tail = c.curves.len() - 1;
                for j in &mut c.junctions {
                    for e in &mut j.ends {
                        if *e == (curve, true) {
                            *e = (tail, true);
                        }
                    }
                }
                let k = add_line(c, r, point);
                c.junctions.push(JunctionOut {
                    position: point,
                    ends: vec![(curve, true), (tail, false), (k, true)],
                });
                busy_curve[curve] = true;
            }
        }
        bury(gone, &mut dead, &mut busy_curve);
        busy[r.junction] = true;
        busy.resize(c.junctions.len(), true);
        busy_curve.resize(c.curves.len(), true);
        added += 1 + usize::from(matches!(stop, Stop::Meet { .. }));
    }
    if dead.contains(&true) {
        dead.resize(c.curves.len(), false);
        remove(c, &dead);
    }
    added
}

/// Marks the curves a new edge replaces as dead, unless a stop already
/// changed them.
fn bury(gone: &[usize], dead: &mut [bool], busy_curve: &mut [bool]) {
    for &k in gone {
        if !busy_curve[k] {
            dead[k] = true;
            busy_curve[k] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The three-plate corner of ABC 00000325, in spacings: plates of
    /// thickness 10 along the three axes, 100 long, meeting at a concave
    /// corner at (10, 10, 10). Every outer edge is there; the three inner
    /// creases from (10, 10, 10) are not.
    fn plates() -> Cleaned {
        let p = |x: f64, y: f64, z: f64| [x, y, z];
        let segs = [
            // floor (z in 0..10): its top face's outer edges
            (p(100.0, 10.0, 10.0), p(100.0, 100.0, 10.0)),
            (p(10.0, 100.0, 10.0), p(100.0, 100.0, 10.0)),
            // wall y in 0..10: its inner face's outer edges
            (p(100.0, 10.0, 10.0), p(100.0, 10.0, 100.0)),
            (p(100.0, 10.0, 100.0), p(10.0, 10.0, 100.0)),
            // wall x in 0..10: its inner face's outer edges
            (p(10.0, 100.0, 10.0), p(10.0, 100.0, 100.0)),
            (p(10.0, 100.0, 100.0), p(10.0, 10.0, 100.0)),
            // the end faces' other edges, one per corner above
            (p(100.0, 100.0, 10.0), p(100.0, 100.0, 0.0)),
            (p(100.0, 10.0, 100.0), p(100.0, 0.0, 100.0)),
            (p(10.0, 100.0, 100.0), p(0.0, 100.0, 100.0)),
        ];
        let curves: Vec<Piece> = segs.iter().map(|&(a, b)| Piece::Line([a, b])).collect();
        // Free ends (the far ends of the last three) are no junctions.
        let junctions = join_ends(&curves);
        Cleaned { curves, junctions }
    }

    /// A junction wherever two or more of the lines' ends coincide.
    fn join_ends(curves: &[Piece]) -> Vec<JunctionOut> {
        let mut junctions: Vec<JunctionOut> = Vec::new();
        for (k, p) in curves.iter().enumerate() {
            let Piece::Line(l) = p else { unreachable!() };
            for (q, e) in [(l[0], false), (l[1], true)] {
                match junctions
                    .iter_mut()
                    .find(|j| norm(&sub(&j.position, &q)) < 1e-9)
                {
                    Some(j) => j.ends.push((k, e)),
                    None => junctions.push(JunctionOut {
                        position: q,
                        ends: vec![(k, e)],
                    }),
                }
            }
        }
        junctions.retain(|j| j.ends.len() > 1);
        junctions
    }

    fn has_line(c: &Cleaned, a: P3, b: P3, tol: f64) -> bool {
        c.curves.iter().any(|p| match p {
            Piece::Line(l) => {
                let d = |x: &P3, y: &P3| norm(&sub(x, y));
                (d(&l[0], &a) < tol && d(&l[1], &b) < tol)
                    || (d(&l[0], &b) < tol && d(&l[1], &a) < tol)
            }
            _ => false,
        })
    }

    #[test]
    fn the_three_hidden_creases_of_a_plate_corner_are_found() {
        let mut c = plates();
        let added = complete(&mut c, &[]);
        assert_eq!(added, 3, "{:?}", c.curves);
        let corner = [10.0, 10.0, 10.0];
        assert!(has_line(&c, [100.0, 10.0, 10.0], corner, 1e-6));
        assert!(has_line(&c, [10.0, 100.0, 10.0], corner, 1e-6));
        assert!(has_line(&c, [10.0, 10.0, 100.0], corner, 1e-6));
        // One hidden corner joins all three, and no corner is left with two.
        let j = c
            .junctions
            .iter()
            .find(|j| norm(&sub(&j.position, &corner)) < 1e-6)
            .expect("the hidden corner");
        assert_eq!(j.ends.len(), 3);
        assert!(c.junctions.iter().all(|j| j.ends.len() >= 3));
    }

    #[test]
    fn a_complete_box_and_a_flat_polygon_get_nothing() {
        // A box: every corner joins three lines.
        let v = |i: usize| {
            [
                [0.0, 0.0, 0.0],
                [50.0, 0.0, 0.0],
                [50.0, 30.0, 0.0],
                [0.0, 30.0, 0.0],
            ][i % 4]
        };
        let mut curves = Vec::new();
        for i in 0..4 {
            let (a, b) = (v(i), v(i + 1));
            curves.push(Piece::Line([a, b]));
            curves.push(Piece::Line([[a[0], a[1], 20.0], [b[0], b[1], 20.0]]));
            curves.push(Piece::Line([a, [a[0], a[1], 20.0]]));
        }
        let junctions = join_ends(&curves);
        let mut boxed = Cleaned { curves, junctions };
        assert_eq!(complete(&mut boxed, &[]), 0);
        // A flat rectangle: corners of two lines, but every face is the
        // rectangle's own plane.
        let rect: Vec<Piece> = (0..4).map(|i| Piece::Line([v(i), v(i + 1)])).collect();
        let mut flat = Cleaned {
            curves: rect,
            junctions: (0..4)
                .map(|i| JunctionOut {
                    position: v(i),
                    ends: vec![((i + 3) % 4, true), (i, false)],
                })
                .collect(),
        };
        assert_eq!(complete(&mut flat, &[]), 0);
    }

    #[test]
    fn an_open_corner_closes_where_its_lines_meet() {
        // Two lines stopping 20 and 30 spacings short of their corner, a
        // third whose line passes behind its free end, and a parallel pair.
        let mut c = Cleaned {
            curves: vec![
                Piece::Line([[100.0, 0.0, 0.0], [20.0, 0.0, 0.0]]),
                Piece::Line([[0.0, 30.0, 0.0], [0.0, 100.0, 0.0]]),
                Piece::Line([[50.0, 50.0, 0.0], [50.0, 80.0, 0.0]]),
                Piece::Line([[200.0, 0.0, 10.0], [300.0, 0.0, 10.0]]),
                Piece::Line([[200.0, 5.0, 10.0], [300.0, 5.0, 10.0]]),
            ],
            junctions: Vec::new(),
        };
        // Points along both lines' full length, up to the corner.
        let mut pts: Vec<P3> = (0..=100).map(|i| [f64::from(i), 0.0, 0.0]).collect();
        pts.extend((0..=100).map(|i| [0.0, f64::from(i), 0.0]));
        assert_eq!(close_corners(&mut c.clone(), &pts[20..120]), 0);
        assert_eq!(close_corners(&mut c, &pts), 1);
        assert_eq!(
            c.curves[0],
            Piece::Line([[100.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        );
        assert_eq!(
            c.curves[1],
            Piece::Line([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0]])
        );
        assert_eq!(c.junctions.len(), 1);
        assert_eq!(c.junctions[0].ends, vec![(0, true), (1, false)]);
        assert_eq!(
            c.curves[2],
            Piece::Line([[50.0, 50.0, 0.0], [50.0, 80.0, 0.0]])
        );
        // Farther than the reach: left open.
        let mut far = Cleaned {
            curves: vec![
                Piece::Line([[200.0, 0.0, 0.0], [100.0, 0.0, 0.0]]),
                Piece::Line([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0]]),
            ],
            junctions: Vec::new(),
        };
        assert_eq!(close_corners(&mut far, &pts), 0);
    }

    #[test]
    fn a_bulging_cubic_standing_in_for_a_crease_gives_way_to_it() {
        // The vertical crease's top part, fitted to a streak of junk as a
        // cubic that bulges 14 spacings off it, hangs from the top corner
        // with its lower end free: the crease from below runs past that end
        // to the corner, and the cubic goes.
        let mut c = plates();
        let top = [10.0, 10.0, 100.0];
        let bulge = [
            top,
            [24.0, 10.0, 92.0],
            [24.0, 10.0, 83.0],
            [10.0, 10.0, 75.0],
        ];
        c.curves.push(Piece::Cubic(bulge));
        let k = c.curves.len() - 1;
        let j = c
            .junctions
            .iter()
            .position(|j| norm(&sub(&j.position, &top)) < 1e-9)
            .unwrap();
        c.junctions[j].ends.push((k, false));
        complete(&mut c, &[]);
        assert!(
            has_line(&c, [10.0, 10.0, 10.0], top, 1e-6),
            "{:?}",
            c.curves
        );
        assert!(!c.curves.iter().any(|p| matches!(p, Piece::Cubic(_))));
        let at_top = c
            .junctions
            .iter()
            .find(|j| norm(&sub(&j.position, &top)) < 1e-9)
            .unwrap();
        assert_eq!(at_top.ends.len(), 3);
    }

    #[test]
    fn a_wavy_cubic_along_a_crease_gives_way_to_it() {
        // The points of the vertical crease's upper part, fitted as a cubic
        // that wanders two spacings off it, and a cubic fifteen spacings
        // away that is an edge of its own.
        let mut c = plates();
        let along = [
            [10.0, 10.0, 80.0],
            [12.0, 9.0, 67.0],
            [8.0, 11.0, 53.0],
            [10.0, 10.0, 40.0],
        ];
        let apart = along.map(|p| [p[0], p[1] + 15.0, p[2]]);
        c.curves.push(Piece::Cubic(along));
        c.curves.push(Piece::Cubic(apart));
        assert_eq!(complete(&mut c, &[]), 3);
        assert!(has_line(&c, [10.0, 10.0, 100.0], [10.0, 10.0, 10.0], 1e-6));
        let cubics: Vec<&Piece> = c
            .curves
            .iter()
            .filter(|p| matches!(p, Piece::Cubic(_)))
            .collect();
        assert_eq!(cubics, [&Piece::Cubic(apart)]);
        assert!(c.junctions.iter().all(|j| j.ends.len() == 3));
    }

    #[test]
    fn a_loose_streak_beside_a_crease_gives_way_to_it() {
        // A hooked cubic joined to nothing, 6 to 9 spacings beside the
        // vertical crease (the field's smear of it): the crease replaces it.
        let streak = [
            [3.0, 10.0, 90.0],
            [1.0, 10.0, 75.0],
            [2.0, 12.0, 65.0],
            [4.0, 8.0, 62.0],
        ];
        let mut c = plates();
        c.curves.push(Piece::Cubic(streak));
        assert_eq!(complete(&mut c, &[]), 3);
        assert!(has_line(&c, [10.0, 10.0, 100.0], [10.0, 10.0, 10.0], 1e-6));
        assert!(c.curves.iter().all(|p| matches!(p, Piece::Line(_))));
        // Joined to another edge, the same curve is an edge of its own and
        // stays.
        let mut c = plates();
        c.curves.push(Piece::Cubic(streak));
        c.curves
            .push(Piece::Line([[3.0, 10.0, 90.0], [3.0, 60.0, 90.0]]));
        let k = c.curves.len();
        c.junctions.push(JunctionOut {
            position: streak[0],
            ends: vec![(k - 2, false), (k - 1, false)],
        });
        assert_eq!(complete(&mut c, &[]), 3);
        assert!(c.curves.contains(&Piece::Cubic(streak)));
    }

    #[test]
    fn a_short_hook_at_a_line_end_goes_and_the_corner_closes() {
        // Two lines stopping short of their corner at the origin; the
        // second ends in a hook bending into the corner, 5 spacings long,
        // the first in a curve too long to be a hook.
        let hook = Piece::Arc([[0.0, 10.0, 0.0], [0.5, 7.5, 0.0], [2.0, 6.0, 0.0]]);
        let tail = Piece::Cubic([
            [30.0, 0.0, 0.0],
            [25.0, 3.0, 0.0],
            [20.0, 6.0, 0.0],
            [15.0, 9.0, 0.0],
        ]);
        let lines = [
            Piece::Line([[100.0, 0.0, 0.0], [30.0, 0.0, 0.0]]),
            Piece::Line([[0.0, 100.0, 0.0], [0.0, 10.0, 0.0]]),
        ];
        let mut pts: Vec<P3> = (0..=100).map(|i| [f64::from(i), 0.0, 0.0]).collect();
        pts.extend((0..=100).map(|i| [0.0, f64::from(i), 0.0]));
        let mut c = Cleaned {
            curves: vec![lines[0], lines[1], hook, tail],
            junctions: vec![
                JunctionOut {
                    position: [0.0, 10.0, 0.0],
                    ends: vec![(1, true), (2, false)],
                },
                JunctionOut {
                    position: [30.0, 0.0, 0.0],
                    ends: vec![(0, true), (3, false)],
                },
            ],
        };
        assert_eq!(drop_spurs(&mut c.clone()), 1);
        // With the tail in place the first line's end is not free.
        complete(&mut c, &pts);
        assert_eq!(c.curves.len(), 3);
        assert_eq!(c.curves[2], tail);
        assert_eq!(c.curves[1], lines[1]);
        // Without it, the corner closes.
        let mut c = Cleaned {
            curves: vec![lines[0], lines[1], hook],
            junctions: vec![JunctionOut {
                position: [0.0, 10.0, 0.0],
                ends: vec![(1, true), (2, false)],
            }],
        };
        complete(&mut c, &pts);
        assert_eq!(c.curves.len(), 2);
        assert!(has_line(&c, [100.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1e-9));
        assert!(has_line(&c, [0.0, 100.0, 0.0], [0.0, 0.0, 0.0], 1e-9));
        assert_eq!(c.junctions.len(), 1);
        assert_eq!(c.junctions[0].ends, vec![(0, true), (1, true)]);
    }

    #[test]
    fn a_line_joined_to_nothing_does_not_stop_a_crease() {
        // Junk among floaters: a line with two free ends across the vertical
        // crease's path, at half height. The crease runs past it to the
        // hidden corner, and the line is not split.
        let mut c = plates();
        let junk = Piece::Line([[5.0, 5.0, 55.0], [15.0, 15.0, 45.0]]);
        c.curves.push(junk);
        assert_eq!(complete(&mut c, &[]), 3);
        assert!(has_line(&c, [10.0, 10.0, 100.0], [10.0, 10.0, 10.0], 1e-6));
        assert_eq!(c.curves.iter().filter(|&&p| p == junk).count(), 1);
        assert_eq!(c.curves.len(), 13);
    }
}
