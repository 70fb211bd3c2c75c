//! Collinear pieces of one straight edge become one line: lines that meet
//! in a two-curve junction, or whose free ends face each other (a gap the
//! points fill, or an overlap), when one line fits their points about as
//! well as the two.

use super::arcs::{joined_ends, prefer_simpler};
use super::cleanup::{JunctionOut, Piece, dense, supported};
use super::geom::{norm, seg_dist2, unit};
use super::index::{KdIndex, P3, dot, sub};

/// A curve end: the curve and whether it is the end at t = 1.
type End = (usize, bool);

/// Largest turn (degrees) between two pieces that may merge.
const MERGE_ANGLE: f64 = 10.0;
/// Farthest (spacings) a piece's end may lie off the merged line.
const OFF_LINE: f64 = 2.0;

/// Merges collinear lines (see the module doc) until none is left: across
/// two-curve junctions, and across free ends up to `reach` spacings apart
/// where the points run along the gap (see [`supported`]). The merged line
/// runs between the two far ends (an end in a junction stays where the
/// junction is); it is taken when its mean distance to the points of both
/// is at most `tol` spacings more, or the information criterion prefers it
/// (see [`prefer_simpler`]).
pub(crate) fn merge_lines(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    reach: f64,
) {
    let tree = KdIndex::new(targets);
    loop {
        let mut changed = false;
        for ji in 0..junctions.len() {
            let Some(j) = &junctions[ji] else { continue };
            let [ea, eb] = j.ends[..] else { continue };
            if ea.0 == eb.0 {
                continue;
            }
            if try_merge(curves, junctions, owned, targets, tol, ea, eb, None) {
                junctions[ji] = None;
                changed = true;
            }
        }
        let joined = joined_ends(curves.len(), junctions);
        'pairs: for a in 0..curves.len() {
            for b in a + 1..curves.len() {
                for (x, y) in [(true, false), (true, true), (false, false), (false, true)] {
                    if joined[a][usize::from(x)] || joined[b][usize::from(y)] {
                        continue;
                    }
                    if try_merge(
                        curves,
                        junctions,
                        owned,
                        targets,
                        tol,
                        (a, x),
                        (b, y),
                        Some((&tree, reach)),
                    ) {
                        changed = true;
                        break 'pairs;
                    }
                }
            }
        }
        if !changed {
            return;
        }
    }
}

/// Ends of a line or a cubic oriented so that `e` (the facing end) comes
/// last, and its dense samples.
fn facing(p: &Piece, e: bool) -> Option<([P3; 2], Vec<P3>)> {
    let (ends, samples) = match p {
        Piece::Line(l) => (*l, dense(l)),
        Piece::Cubic(c) => ([c[0], c[3]], dense(c)),
        _ => return None,
    };
    Some(if e {
        (ends, samples)
    } else {
        ([ends[1], ends[0]], samples)
    })
}

/// Merges lines `ea.0` and `eb.0`, which face each other at ends `ea.1` and
/// `eb.1` (in one junction, or free with `gap`'s tree and reach), when one
/// line fits them; the merged line keeps index `ea.0`.
#[allow(clippy::too_many_arguments)]
fn try_merge(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    ea: (usize, bool),
    eb: (usize, bool),
    gap: Option<(&KdIndex, f64)>,
) -> bool {
    let (Some(pa), Some(pb)) = (&curves[ea.0], &curves[eb.0]) else {
        return false;
    };
    // a runs into the meeting, b out of it.
    // At least one is a line; a cubic joins it only if it lies along it.
    if !matches!(pa, Piece::Line(_)) && !matches!(pb, Piece::Line(_)) {
        return false;
    }
    let (Some((a, sa)), Some((b, sb))) = (facing(pa, ea.1), facing(pb, eb.1)) else {
        return false;
    };
    let b = [b[1], b[0]];
    let (Some(ua), Some(ub)) = (unit(&sub(&a[1], &a[0])), unit(&sub(&b[1], &b[0]))) else {
        return false;
    };
    if dot(&ua, &ub) < MERGE_ANGLE.to_radians().cos() {
        return false;
    }
    let merged = [a[0], b[1]];
    let Some(um) = unit(&sub(&merged[1], &merged[0])) else {
        return false;
    };
    // Both pieces lie along the merged line, in order: a's far end first,
    // b's far end last.
    let along = |p: &P3| dot(&sub(p, &merged[0]), &um);
    let len = norm(&sub(&merged[1], &merged[0]));
    if sa
        .iter()
        .chain(&sb)
        .any(|p| seg_dist2(p, &merged[0], &merged[1]) > OFF_LINE * OFF_LINE)
        || along(&a[1]) > len
        || along(&b[0]) < 0.0
    {
        return false;
    }
    if let Some((tree, reach)) = gap {
        // Free ends: near each other (or overlapping), the gap filled.
        let g = along(&b[0]) - along(&a[1]);
        if g > reach || (g > 0.0 && !supported(tree, &a[1], &b[0])) {
            return false;
        }
    }
    let mut data = owned[ea.0].clone();
    data.extend_from_slice(&owned[eb.0]);
    let mut pair = sa;
    pair.extend(sb);
    let ms = dense(&merged);
    if !prefer_simpler(&ms, &pair, targets, &data, tol, 3.0) {
        return false;
    }
    // a's far end becomes the start, b's far end the end.
    let (a_far, b_far) = ((ea.0, !ea.1), (eb.0, !eb.1));
    curves[ea.0] = Some(Piece::Line(merged));
    curves[eb.0] = None;
    owned[ea.0] = data;
    owned[eb.0].clear();
    for j in junctions.iter_mut().flatten() {
        for end in j.ends.iter_mut() {
            if *end == a_far {
                *end = (ea.0, false);
            } else if *end == b_far {
                *end = (ea.0, true);
            }
        }
    }
    true
}

/// Smallest turn (degrees) at a corner whose bridge [`drop_bridges`] removes.
const CORNER_ANGLE: f64 = 20.0;

/// A short piece that cuts a corner between two lines (its ends in two-curve
/// junctions with them) goes, and the two lines run on to where they meet,
/// when they explain the bridge's points about as well (mean distance at
/// most `tol` spacings more, or the information criterion prefers them).
/// The lines must turn by [`CORNER_ANGLE`] or more, pass within [`OFF_LINE`]
/// of each other, and each reach the corner within `reach` spacings plus the
/// bridge's length.
pub(crate) fn drop_bridges(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    targets: &[P3],
    tol: f64,
    reach: f64,
) {
    loop {
        let mut changed = false;
        for k in 0..curves.len() {
            if matches!(curves[k], None | Some(Piece::Circle(_))) {
                continue;
            }
            // The two-curve junctions at k's ends, and the ends across them.
            let mut across = [None, None];
            for (ji, j) in junctions.iter().enumerate() {
                let Some(j) = j else { continue };
                let [x, y] = j.ends[..] else { continue };
                for (me, other) in [(x, y), (y, x)] {
                    if me.0 == k && other.0 != k {
                        across[usize::from(me.1)] = Some((ji, other));
                    }
                }
            }
            let [Some((j0, ea)), Some((j1, eb))] = across else {
                continue;
            };
            if ea.0 == eb.0 {
                continue;
            }
            let (Some(Piece::Line(la)), Some(Piece::Line(lb))) = (curves[ea.0], curves[eb.0])
            else {
                continue;
            };
            // a runs into the corner, b out of it.
            let a = if ea.1 { la } else { [la[1], la[0]] };
            let b = if eb.1 { [lb[1], lb[0]] } else { lb };
            // The corner may lie as far along as the bridge reaches.
            let span = curves[k].as_ref().map_or(0.0, |p| {
                p.dense()
                    .windows(2)
                    .map(|w| norm(&sub(&w[1], &w[0])))
                    .sum::<f64>()
            });
            let Some(m) = corner(&a, &b, reach + span, OFF_LINE) else {
                continue;
            };
            let (na, nb) = ([a[0], m], [m, b[1]]);
            // Judged on the bridge's own points (the lines' would dilute a
            // real curve between them).
            let mut simple = dense(&na);
            simple.extend(dense(&nb));
            let rich = curves[k].as_ref().map_or_else(Vec::new, Piece::dense);
            // Coordinates saved: one corner for two junctions, and the
            // bridge's own (an arc's height and turn, a cubic's inner
            // control points).
            let saved = match curves[k] {
                Some(Piece::Arc(_)) => 5.0,
                Some(Piece::Cubic(_)) => 9.0,
                _ => 3.0,
            };
            if !prefer_simpler(&simple, &rich, targets, &owned[k], tol, saved) {
                continue;
            }
            let mut data = std::mem::take(&mut owned[ea.0]);
            data.extend_from_slice(&owned[k]);
            curves[ea.0] = Some(Piece::Line(if ea.1 { na } else { [na[1], na[0]] }));
            curves[eb.0] = Some(Piece::Line(if eb.1 { [nb[1], nb[0]] } else { nb }));
            curves[k] = None;
            owned[ea.0] = data;
            owned[k].clear();
            junctions[j1] = None;
            junctions[j0] = Some(JunctionOut {
                position: m,
                ends: vec![ea, eb],
            });
            changed = true;
        }
        if !changed {
            return;
        }
    }
}

/// Where line `a` (running into the corner) and line `b` (running out of
/// it) meet: the midpoint of their closest approach, if they turn by
/// [`CORNER_ANGLE`] or more, pass within [`OFF_LINE`] of each other, and the
/// point lies ahead of `a`'s end and behind `b`'s start (or at most `back`
/// the other way), no farther than `reach`.
fn corner(a: &[P3; 2], b: &[P3; 2], reach: f64, back: f64) -> Option<P3> {
    let ua = unit(&sub(&a[1], &a[0]))?;
    let ub = unit(&sub(&b[1], &b[0]))?;
    let c = dot(&ua, &ub);
    if c > CORNER_ANGLE.to_radians().cos() {
        return None;
    }
    // Closest points a[1] + s ua and b[0] + t ub.
    let w = sub(&a[1], &b[0]);
    let (d, e) = (dot(&ua, &w), dot(&ub, &w));
    let den = 1.0 - c * c;
    if den < 1e-9 {
        return None;
    }
    let s = (c * e - d) / den;
    let t = (e - c * d) / den;
    let pa = super::geom::add(&a[1], &super::geom::scale(&ua, s));
    let pb = super::geom::add(&b[0], &super::geom::scale(&ub, t));
    let ok = |x: f64| x > -back && x.abs() <= reach;
    (norm(&sub(&pa, &pb)) <= OFF_LINE && ok(s) && ok(-t)).then(|| super::geom::lerp(&pa, &pb, 0.5))
}

/// A curve that leaves a junction and comes back to it (not a circle) and
/// lies within `near` spacings of other curves all along is a fold the
/// refinement left behind: it goes, its points to the first other curve
/// there.
pub(crate) fn drop_loops(
    curves: &mut [Option<Piece>],
    junctions: &mut [Option<JunctionOut>],
    owned: &mut [Vec<u32>],
    near: f64,
) {
    for ji in 0..junctions.len() {
        let Some(j) = &junctions[ji] else { continue };
        let loops: Vec<usize> = j
            .ends
            .iter()
            .filter(|&&(c, e)| !e && j.ends.contains(&(c, true)))
            .map(|&(c, _)| c)
            .filter(|&c| !matches!(curves[c], None | Some(Piece::Circle(_))))
            .collect();
        for k in loops {
            let others: Vec<P3> = curves
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != k)
                .filter_map(|(_, p)| p.as_ref())
                .flat_map(Piece::dense)
                .collect();
            if others.is_empty() {
                continue;
            }
            let tree = KdIndex::new(&others);
            let Some(p) = &curves[k] else { continue };
            if !p
                .dense()
                .iter()
                .all(|q| tree.nearest(q).is_some_and(|(_, d2)| d2 <= near * near))
            {
                continue;
            }
            curves[k] = None;
            let moved = std::mem::take(&mut owned[k]);
            let Some(j) = &mut junctions[ji] else {
                continue;
            };
            j.ends.retain(|e| e.0 != k);
            if let Some(&(o, _)) = j.ends.first() {
                owned[o].extend(moved);
            }
            if j.ends.len() < 2 {
                junctions[ji] = None;
            }
        }
    }
}

/// Free ends of two lines whose lines meet at a corner (see [`corner`])
/// within `reach` spacings, or up to `reach` behind them (ends that ran past
/// the corner), become one junction there, the lines cut or lengthened to
/// it; the nearest pairs first. Then a free line end whose line passes
/// within [`OFF_LINE`] of a junction no farther than `through_reach` joins
/// it.
pub(crate) fn join_line_ends(
    curves: &mut [Option<Piece>],
    junctions: &mut Vec<Option<JunctionOut>>,
    reach: f64,
    through_reach: f64,
) {
    let joined = joined_ends(curves.len(), junctions);
    let mut cands: Vec<(f64, End, End, P3)> = Vec::new();
    for i in 0..curves.len() {
        for j in i + 1..curves.len() {
            let (Some(Piece::Line(li)), Some(Piece::Line(lj))) = (curves[i], curves[j]) else {
                continue;
            };
            for (x, y) in [(true, false), (true, true), (false, false), (false, true)] {
                if joined[i][usize::from(x)] || joined[j][usize::from(y)] {
                    continue;
                }
                let a = if x { li } else { [li[1], li[0]] };
                let b = if y { [lj[1], lj[0]] } else { lj };
                if let Some(m) = corner(&a, &b, reach, reach) {
                    let d = norm(&sub(&a[1], &m)).max(norm(&sub(&b[0], &m)));
                    cands.push((d, (i, x), (j, y), m));
                }
            }
        }
    }
    cands.sort_by(|p, q| p.0.total_cmp(&q.0));
    let mut used = joined;
    for (_, (i, x), (j, y), m) in cands {
        if used[i][usize::from(x)] || used[j][usize::from(y)] {
            continue;
        }
        let (Some(Piece::Line(li)), Some(Piece::Line(lj))) = (curves[i], curves[j]) else {
            continue;
        };
        let mut li = li;
        let mut lj = lj;
        li[usize::from(x)] = m;
        lj[usize::from(y)] = m;
        // Cut back past the far end: no join.
        let (old_i, old_j) = (curves[i], curves[j]);
        let kept = |new: &[P3; 2], old: Option<Piece>| match old {
            Some(Piece::Line(o)) => {
                norm(&sub(&new[1], &new[0])) >= 1.0
                    && dot(&sub(&new[1], &new[0]), &sub(&o[1], &o[0])) > 0.0
            }
            _ => false,
        };
        if !kept(&li, old_i) || !kept(&lj, old_j) {
            continue;
        }
        curves[i] = Some(Piece::Line(li));
        curves[j] = Some(Piece::Line(lj));
        used[i][usize::from(x)] = true;
        used[j][usize::from(y)] = true;
        junctions.push(Some(JunctionOut {
            position: m,
            ends: vec![(i, x), (j, y)],
        }));
    }
    // A free end whose line runs through a junction within `through_reach` (three
    // edges at a corner the points miss) joins it.
    for i in 0..curves.len() {
        for x in [false, true] {
            if used[i][usize::from(x)] {
                continue;
            }
            let Some(Piece::Line(l)) = curves[i] else {
                continue;
            };
            let (far, end) = if x { (l[0], l[1]) } else { (l[1], l[0]) };
            let Some(u) = unit(&sub(&end, &far)) else {
                continue;
            };
            let mut best: Option<(f64, usize)> = None;
            for (ji, j) in junctions.iter().enumerate() {
                let Some(j) = j else { continue };
                if j.ends.iter().any(|e| e.0 == i) {
                    continue;
                }
                let v = sub(&j.position, &end);
                let along = dot(&v, &u);
                let off2 = dot(&v, &v) - along * along;
                let d = norm(&v);
                if d <= through_reach && off2 <= OFF_LINE * OFF_LINE && best.is_none_or(|b| d < b.0)
                {
                    best = Some((d, ji));
                }
            }
            let Some((_, ji)) = best else { continue };
            let Some(j) = &mut junctions[ji] else {
                continue;
            };
            let mut nl = l;
            nl[usize::from(x)] = j.position;
            if dot(&sub(&nl[1], &nl[0]), &sub(&l[1], &l[0])) <= 0.0 {
                continue;
            }
            curves[i] = Some(Piece::Line(nl));
            j.ends.push((i, x));
            used[i][usize::from(x)] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fitter::index::dist2;

    /// Points every half spacing along the segments, offset alternately by
    /// +-0.2 across (a thin tube).
    fn along(segs: &[([f64; 3], [f64; 3])]) -> Vec<P3> {
        let mut out = Vec::new();
        for (a, b) in segs {
            let n = (norm(&sub(b, a)) * 2.0).round() as usize;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                let s = if k % 2 == 0 { 0.2 } else { -0.2 };
                let p = super::super::geom::lerp(a, b, t);
                out.push([p[0], p[1], p[2] + s]);
            }
        }
        out
    }

    /// Each target to its nearest piece (within 3 spacings).
    fn owned_of(curves: &[Option<Piece>], targets: &[P3]) -> Vec<Vec<u32>> {
        let mut out = vec![Vec::new(); curves.len()];
        for (i, t) in targets.iter().enumerate() {
            let best = curves
                .iter()
                .enumerate()
                .filter_map(|(k, c)| c.as_ref().map(|c| (k, c.dense())))
                .map(|(k, d)| {
                    let m = d.iter().map(|p| dist2(p, t)).fold(f64::INFINITY, f64::min);
                    (m, k)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((d2, k)) = best
                && d2 <= 9.0
            {
                out[k].push(i as u32);
            }
        }
        out
    }

    fn line(a: [f64; 3], b: [f64; 3]) -> Option<Piece> {
        Some(Piece::Line([a, b]))
    }

    fn live(curves: &[Option<Piece>]) -> Vec<Piece> {
        curves.iter().flatten().copied().collect()
    }

    fn close(a: &P3, b: &P3, tol: f64) -> bool {
        dist2(a, b) <= tol * tol
    }

    #[test]
    fn collinear_lines_in_a_junction_become_one() {
        let targets = along(&[([0.0, 0.0, 0.0], [100.0, 0.0, 0.0])]);
        let mut curves = vec![
            line([0.0, 0.0, 0.0], [50.0, 0.3, 0.0]),
            line([50.0, 0.3, 0.0], [100.0, 0.0, 0.0]),
        ];
        let mut junctions = vec![Some(JunctionOut {
            position: [50.0, 0.3, 0.0],
            ends: vec![(0, true), (1, false)],
        })];
        let mut owned = owned_of(&curves, &targets);
        merge_lines(&mut curves, &mut junctions, &mut owned, &targets, 0.1, 8.0);
        let l = live(&curves);
        assert_eq!(l.len(), 1, "{l:?}");
        let Piece::Line(m) = l[0] else {
            panic!("{l:?}")
        };
        assert!(close(&m[0], &[0.0, 0.0, 0.0], 1e-9) && close(&m[1], &[100.0, 0.0, 0.0], 1e-9));
        assert!(junctions.iter().all(Option::is_none));
        assert_eq!(owned[0].len(), targets.len());
    }

    #[test]
    fn free_collinear_lines_merge_across_a_filled_gap_or_an_overlap_only() {
        // The far ends are in junctions with other curves: they stay there.
        for (a1, b0, filled, merges) in [
            (45.0, 50.0, true, true),   // a gap the points fill
            (55.0, 45.0, true, true),   // an overlap
            (45.0, 53.0, false, false), // two edges with a slot between
            (30.0, 50.0, true, false),  // farther apart than the reach
        ] {
            let targets = if filled {
                along(&[([0.0, 0.0, 0.0], [100.0, 0.0, 0.0])])
            } else {
                along(&[
                    ([0.0, 0.0, 0.0], [45.0, 0.0, 0.0]),
                    ([53.0, 0.0, 0.0], [100.0, 0.0, 0.0]),
                ])
            };
            let mut curves = vec![
                line([0.0, 0.0, 0.0], [a1, 0.0, 0.0]),
                line([b0, 0.0, 0.0], [100.0, 0.0, 0.0]),
                line([0.0, 0.0, 0.0], [0.0, 50.0, 0.0]),
            ];
            let mut junctions = vec![Some(JunctionOut {
                position: [0.0, 0.0, 0.0],
                ends: vec![(0, false), (2, false)],
            })];
            let mut owned = owned_of(&curves, &targets);
            merge_lines(&mut curves, &mut junctions, &mut owned, &targets, 0.1, 8.0);
            let n = live(&curves).len();
            assert_eq!(n, if merges { 2 } else { 3 }, "{a1} {b0} {filled}");
            // The junction still holds the merged line's start.
            let j = junctions[0].as_ref().unwrap();
            assert!(j.ends.contains(&(0, false)) && j.ends.contains(&(2, false)));
            if merges {
                assert_eq!(curves[0], line([0.0, 0.0, 0.0], [100.0, 0.0, 0.0]));
            }
        }
    }

    #[test]
    fn lines_that_turn_stay_two() {
        let c = [50.0, 0.0, 0.0];
        let d = [50.0 + 50.0 * 0.9, 50.0 * 0.42, 0.0];
        let targets = along(&[([0.0, 0.0, 0.0], c), (c, d)]);
        let mut curves = vec![line([0.0, 0.0, 0.0], c), line(c, d)];
        let mut junctions = vec![Some(JunctionOut {
            position: c,
            ends: vec![(0, true), (1, false)],
        })];
        let mut owned = owned_of(&curves, &targets);
        merge_lines(&mut curves, &mut junctions, &mut owned, &targets, 0.1, 8.0);
        assert_eq!(live(&curves).len(), 2);
        assert!(junctions[0].is_some());
    }

    /// An L corner at the origin: one edge up the y axis to it, one out
    /// along x.
    fn l_corner() -> Vec<P3> {
        along(&[
            ([0.0, -60.0, 0.0], [0.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [60.0, 0.0, 0.0]),
        ])
    }

    #[test]
    fn a_bridge_across_a_corner_goes_and_the_lines_meet() {
        let targets = l_corner();
        for bridge in [
            line([0.0, -6.0, 0.0], [6.0, 0.0, 0.0]),
            Some(Piece::Cubic([
                [0.0, -6.0, 0.0],
                [0.0, -1.0, 0.0],
                [1.0, 0.0, 0.0],
                [6.0, 0.0, 0.0],
            ])),
        ] {
            let mut curves = vec![
                line([0.0, -60.0, 0.0], [0.0, -6.0, 0.0]),
                bridge,
                line([6.0, 0.0, 0.0], [60.0, 0.0, 0.0]),
            ];
            let mut junctions = vec![
                Some(JunctionOut {
                    position: [0.0, -6.0, 0.0],
                    ends: vec![(0, true), (1, false)],
                }),
                Some(JunctionOut {
                    position: [6.0, 0.0, 0.0],
                    ends: vec![(1, true), (2, false)],
                }),
            ];
            let mut owned = owned_of(&curves, &targets);
            drop_bridges(&mut curves, &mut junctions, &mut owned, &targets, 0.1, 32.0);
            assert!(curves[1].is_none(), "{curves:?}");
            let live_j: Vec<&JunctionOut> = junctions.iter().flatten().collect();
            assert_eq!(live_j.len(), 1);
            let j = live_j[0];
            assert!(
                close(&j.position, &[0.0, 0.0, 0.0], 0.3),
                "{:?}",
                j.position
            );
            assert_eq!(j.ends, vec![(0, true), (2, false)]);
            assert_eq!(curves[0], line([0.0, -60.0, 0.0], j.position));
            assert_eq!(curves[2], line(j.position, [60.0, 0.0, 0.0]));
        }
    }

    #[test]
    fn a_fillet_between_two_lines_stays() {
        // A quarter circle of radius 20 joins the lines: the points follow it.
        let r = 20.0;
        let mut targets = along(&[
            ([0.0, -60.0, 0.0], [0.0, -r, 0.0]),
            ([r, 0.0, 0.0], [60.0, 0.0, 0.0]),
        ]);
        for k in 0..=64 {
            let t = std::f64::consts::FRAC_PI_2 * k as f64 / 64.0;
            targets.push([r - r * t.cos(), -r + r * t.sin(), 0.0]);
        }
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mut curves = vec![
            line([0.0, -60.0, 0.0], [0.0, -r, 0.0]),
            Some(Piece::Arc([
                [0.0, -r, 0.0],
                [r - r * h, -r + r * h, 0.0],
                [r, 0.0, 0.0],
            ])),
            line([r, 0.0, 0.0], [60.0, 0.0, 0.0]),
        ];
        let mut junctions = vec![
            Some(JunctionOut {
                position: [0.0, -r, 0.0],
                ends: vec![(0, true), (1, false)],
            }),
            Some(JunctionOut {
                position: [r, 0.0, 0.0],
                ends: vec![(1, true), (2, false)],
            }),
        ];
        let before = curves.clone();
        let mut owned = owned_of(&curves, &targets);
        drop_bridges(&mut curves, &mut junctions, &mut owned, &targets, 0.1, 32.0);
        assert_eq!(curves, before);
        assert!(junctions.iter().all(Option::is_some));
    }

    #[test]
    fn a_fold_back_to_its_junction_goes() {
        let targets = along(&[([0.0, 0.0, 0.0], [100.0, 0.0, 0.0])]);
        let fold = Some(Piece::Cubic([
            [50.0, 0.0, 0.0],
            [44.0, 1.0, 0.0],
            [56.0, 1.0, 0.0],
            [50.0, 0.0, 0.0],
        ]));
        let mut curves = vec![
            line([0.0, 0.0, 0.0], [50.0, 0.0, 0.0]),
            fold,
            line([50.0, 0.0, 0.0], [100.0, 0.0, 0.0]),
        ];
        let mut junctions = vec![Some(JunctionOut {
            position: [50.0, 0.0, 0.0],
            ends: vec![(1, false), (1, true), (0, true), (2, false)],
        })];
        let mut owned = owned_of(&curves, &targets);
        let total: usize = owned.iter().map(Vec::len).sum();
        drop_loops(&mut curves, &mut junctions, &mut owned, 2.0);
        assert!(curves[1].is_none());
        assert_eq!(
            junctions[0].as_ref().unwrap().ends,
            vec![(0, true), (2, false)]
        );
        assert_eq!(owned.iter().map(Vec::len).sum::<usize>(), total);
        // A loop away from other curves (a real closed edge) stays.
        let ring = Some(Piece::Cubic([
            [50.0, 0.0, 0.0],
            [40.0, 30.0, 0.0],
            [60.0, 30.0, 0.0],
            [50.0, 0.0, 0.0],
        ]));
        let mut curves = vec![
            line([0.0, 0.0, 0.0], [50.0, 0.0, 0.0]),
            ring,
            line([50.0, 0.0, 0.0], [100.0, 0.0, 0.0]),
        ];
        let mut junctions = vec![Some(JunctionOut {
            position: [50.0, 0.0, 0.0],
            ends: vec![(1, false), (1, true), (0, true), (2, false)],
        })];
        drop_loops(&mut curves, &mut junctions, &mut owned, 2.0);
        assert!(curves[1].is_some());
    }

    #[test]
    fn line_ends_at_a_corner_meet_there_and_a_third_line_joins() {
        // Two ends near the corner at the origin: one short of it, one past
        // it; a third edge (along z) ends 20 spacings short of it.
        let mut curves = vec![
            line([0.0, -60.0, 0.0], [0.0, -5.0, 0.0]),
            line([-4.0, 0.0, 0.0], [60.0, 0.0, 0.0]),
            line([0.0, 0.0, 80.0], [0.0, 0.0, 20.0]),
            // Parallel to the first: never a corner.
            line([10.0, -60.0, 0.0], [10.0, -20.0, 0.0]),
        ];
        let mut junctions: Vec<Option<JunctionOut>> = Vec::new();
        join_line_ends(&mut curves, &mut junctions, 8.0, 32.0);
        let live_j: Vec<&JunctionOut> = junctions.iter().flatten().collect();
        assert_eq!(live_j.len(), 1, "{junctions:?}");
        let j = live_j[0];
        assert!(
            close(&j.position, &[0.0, 0.0, 0.0], 1e-9),
            "{:?}",
            j.position
        );
        assert_eq!(j.ends, vec![(0, true), (1, false), (2, true)]);
        assert_eq!(curves[0], line([0.0, -60.0, 0.0], [0.0, 0.0, 0.0]));
        assert_eq!(curves[1], line([0.0, 0.0, 0.0], [60.0, 0.0, 0.0]));
        assert_eq!(curves[2], line([0.0, 0.0, 80.0], [0.0, 0.0, 0.0]));
        assert_eq!(curves[3], line([10.0, -60.0, 0.0], [10.0, -20.0, 0.0]));
    }
}
