//! Clean-up after stage 2: support, duplicates, corners, junctions, merging
//! smooth chains, straight cubics to lines.

use std::collections::HashSet;

use rayon::prelude::*;

use super::geom::{
    Moments, add, approx_length, cubic_tangent, fit_cubic, fit_cubic_from, norm, sample, scale,
    seg_dist2, split_cubic, straight_cubic, unit,
};
use super::index::{Grid, KdIndex, P3, dist2, dot, sub};
use super::optim::{Adam, Bundle, ChamferSpec, Layout, Targets, Work, chamfer_gradient};
use super::{CleanupConfig, SampleCount, Stage2Config, arcs, chains, lines};

/// A fitted curve in the normalised frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Piece {
    Line([P3; 2]),
    /// Start, a point between, end.
    Arc([P3; 3]),
    /// Three points in the order of travel.
    Circle([P3; 3]),
    Cubic([P3; 4]),
}

impl Piece {
    /// Dense samples (about two per spacing).
    pub(crate) fn dense(&self) -> Vec<P3> {
        match self {
            Piece::Line(l) => dense(l),
            Piece::Arc(a) => arcs::dense_arc(a, false),
            Piece::Circle(a) => arcs::dense_arc(a, true),
            Piece::Cubic(c) => dense(c),
        }
    }
}

/// A junction: position and the curve ends there (`true` = the end at t = 1).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct JunctionOut {
    pub position: P3,
    pub ends: Vec<(usize, bool)>,
}

/// The clean-up's result.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Cleaned {
    pub curves: Vec<Piece>,
    pub junctions: Vec<JunctionOut>,
}

impl Cleaned {
    /// Stage 2's cubics as they are.
    pub(crate) fn plain(cubics: Vec<[P3; 4]>) -> Self {
        Self {
            curves: cubics.into_iter().map(Piece::Cubic).collect(),
            junctions: Vec::new(),
        }
    }

    /// The curves that are there, renumbered, and the junctions that still
    /// join two or more of their ends.
    pub(crate) fn compact(pieces: Vec<Option<Piece>>, junctions: Vec<Option<JunctionOut>>) -> Self {
        let mut index = vec![usize::MAX; pieces.len()];
        let mut curves = Vec::new();
        for (i, c) in pieces.into_iter().enumerate() {
            let Some(c) = c else { continue };
            index[i] = curves.len();
            curves.push(c);
        }
        let junctions = junctions
            .into_iter()
            .flatten()
            .filter_map(|j| {
                let ends: Vec<(usize, bool)> = j
                    .ends
                    .iter()
                    .filter(|e| index[e.0] != usize::MAX)
                    .map(|&(c, e)| (index[c], e))
                    .collect();
                (ends.len() >= 2).then_some(JunctionOut {
                    position: j.position,
                    ends,
                })
            })
            .collect();
        Self { curves, junctions }
    }

    /// Connected groups of curves in which every junction joins exactly two
    /// ends and no end is free: loops such as a circle made of cubics, and
    /// full circles.
    pub(crate) fn closed_chains(&self) -> usize {
        let n = self.curves.len();
        let mut uf = UnionFind::new(n);
        let mut degree_ok = vec![true; n];
        let mut joined = vec![[false; 2]; n];
        for j in &self.junctions {
            if j.ends.len() != 2 {
                for &(c, _) in &j.ends {
                    degree_ok[c] = false;
                }
            }
            for &(c, e) in &j.ends {
                joined[c][usize::from(e)] = true;
            }
            if let [(a, _), (b, _)] = j.ends[..] {
                uf.union(a, b);
            }
        }
        let mut bad = vec![false; n];
        for c in 0..n {
            if matches!(self.curves[c], Piece::Circle(_)) {
                continue;
            }
            if !degree_ok[c] || !joined[c][0] || !joined[c][1] {
                bad[uf.find(c)] = true;
            }
        }
        (0..n).filter(|&c| uf.find(c) == c && !bad[c]).count()
    }
}

struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
        }
    }

    fn find(&mut self, mut a: usize) -> usize {
        while self.parent[a] != a {
            self.parent[a] = self.parent[self.parent[a]];
            a = self.parent[a];
        }
        a
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra.max(rb)] = ra.min(rb);
        }
    }
}

/// Dense samples (about two per spacing) of a curve.
pub(crate) fn dense(c: &[P3]) -> Vec<P3> {
    let n = ((approx_length(c, 32) * 2.0).ceil() as usize + 1).clamp(8, 4096);
    sample(c, n).collect()
}

/// How well the final curves fit the points (normalised frame).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Fit {
    /// Points within the radius of a curve.
    pub explained: usize,
    /// Mean distance from a point to the nearest curve.
    pub point_to_curve: f64,
    /// Mean distance from a curve sample to the nearest point.
    pub curve_to_point: f64,
}

/// Coverage and chamfer distances of the final curves against `points`.
pub(crate) fn measure(c: &Cleaned, points: &[P3], radius: f64) -> Fit {
    let samples: Vec<P3> = c.curves.iter().flat_map(Piece::dense).collect();
    if samples.is_empty() || points.is_empty() {
        return Fit::default();
    }
    let tree = KdIndex::new(&samples);
    let r2 = radius * radius;
    let d: Vec<f64> = points
        .par_iter()
        .map(|p| tree.nearest(p).map_or(f64::INFINITY, |(_, d2)| d2))
        .collect();
    let explained = d.iter().filter(|&&d2| d2 <= r2).count();
    let point_to_curve = d.iter().map(|d2| d2.sqrt()).sum::<f64>() / d.len() as f64;
    let ptree = KdIndex::new(points);
    let back: Vec<f64> = samples
        .par_iter()
        .map(|s| ptree.nearest(s).map_or(0.0, |(_, d2)| d2.sqrt()))
        .collect();
    Fit {
        explained,
        point_to_curve,
        curve_to_point: back.iter().sum::<f64>() / back.len() as f64,
    }
}

/// For each curve, how many targets have it as their nearest curve within
/// `radius`.
fn support(curves: &[[P3; 4]], targets: &[P3], radius: f64) -> Vec<usize> {
    let mut samples = Vec::new();
    let mut owner = Vec::new();
    for (i, c) in curves.iter().enumerate() {
        for p in dense(c) {
            samples.push(p);
            owner.push(i);
        }
    }
    let mut count = vec![0usize; curves.len()];
    if samples.is_empty() {
        return count;
    }
    let tree = KdIndex::new(&samples);
    let r2 = radius * radius;
    let hits: Vec<Option<usize>> = targets
        .par_iter()
        .map(|t| {
            tree.nearest(t)
                .filter(|&(_, d2)| d2 <= r2)
                .map(|(k, _)| owner[k])
        })
        .collect();
    for h in hits.into_iter().flatten() {
        count[h] += 1;
    }
    count
}

/// Runs the clean-up on stage 2's cubics (normalised frame).
pub(crate) fn run(
    cubics: Vec<[P3; 4]>,
    targets: &[P3],
    refine_targets: &Targets,
    cfg: &CleanupConfig,
    stage2: &Stage2Config,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Cleaned {
    // 1. Corners first, so each piece is judged on its own.
    let mut curves: Vec<[P3; 4]> = match cfg.corner_angle {
        Some(a) => cubics
            .iter()
            .flat_map(|c| split_corners(c, a, cfg.corner_window, cfg.min_length, 3))
            .collect(),
        None => cubics,
    };
    // 2. Support and length.
    let sup = support(&curves, targets, cfg.support_radius);
    let keep: Vec<bool> = curves
        .iter()
        .zip(&sup)
        .map(|(c, &s)| s >= cfg.min_support && approx_length(c, 32) >= cfg.min_length)
        .collect();
    let mut order: Vec<usize> = (0..curves.len()).filter(|&i| keep[i]).collect();
    // 3. Near-duplicates: best supported first; a curve mostly lying along
    //    the kept ones goes.
    order.sort_by(|&a, &b| sup[b].cmp(&sup[a]).then(a.cmp(&b)));
    let mut kept: Vec<[P3; 4]> = Vec::new();
    let mut kept_samples: Vec<P3> = Vec::new();
    let d2 = cfg.duplicate_distance * cfg.duplicate_distance;
    for i in order {
        let mut c = curves[i];
        let mut s = dense(&c);
        if !kept_samples.is_empty() {
            let kt = KdIndex::new(&kept_samples);
            let covered: Vec<bool> = s
                .iter()
                .map(|p| kt.nearest(p).is_some_and(|(_, e)| e <= d2))
                .collect();
            let near = covered.iter().filter(|&&b| b).count();
            if near as f64 >= cfg.duplicate_fraction * s.len() as f64 {
                continue;
            }
            // Ends that run along kept curves for a while are cut back to
            // where they leave them, so that a tube is not shared.
            if let Some(trim) = cfg.trim_overlap {
                let t2 = cfg.trim_distance * cfg.trim_distance;
                let covered: Vec<bool> = s
                    .iter()
                    .map(|p| kt.nearest(p).is_some_and(|(_, e)| e <= t2))
                    .collect();
                match trim_covered_ends(&c, &s, &covered, trim, cfg.min_length) {
                    Some(t) => {
                        c = t;
                        s = dense(&c);
                    }
                    None => continue,
                }
            }
        }
        kept_samples.extend_from_slice(&s);
        kept.push(c);
    }
    curves = kept;
    // 4. Junctions, 5. smooth merges.
    let mut graph = Graph::build(curves, cfg.junction_radius, cfg.join_reach);
    let target_tree = std::cell::OnceCell::new();
    let target_tree = || target_tree.get_or_init(|| KdIndex::new(targets));
    if cfg.supported_reach > cfg.join_reach {
        graph.join_free_ends(
            cfg.junction_radius,
            cfg.supported_reach,
            Some(target_tree()),
        );
    }
    if let Some(tol) = cfg.merge_tolerance {
        graph.merge_smooth(targets, cfg.support_radius, tol, cfg.smooth_angle);
    }
    // 6. A last joint refinement with the junctions shared: the curves that
    //    remain re-centre in the tubes the dropped ones shared with them.
    if cfg.refine_steps > 0 {
        graph.refine(refine_targets, cfg, stage2, seed, progress);
    }
    // 7. Straight runs of points no curve explains (a short edge stage 1
    //     found no line for) become lines, joined like the rest.
    if let Some(min_points) = cfg.missed_run_points
        && graph.add_missed_runs(targets, cfg.support_radius, min_points)
    {
        graph.join_free_ends(
            cfg.junction_radius,
            cfg.supported_reach.max(cfg.join_reach),
            Some(target_tree()),
        );
    }
    graph.cut_excursions(target_tree(), cfg.min_length);
    graph.finish(
        targets,
        cfg.support_radius,
        cfg.line_tolerance,
        cfg.arc_tolerance,
        cfg.merge_tolerance,
        [cfg.join_reach, cfg.supported_reach.max(cfg.join_reach)],
    )
}

/// Cuts off the leading and trailing runs of `covered` samples (`s`, uniform
/// in t) that are longer than `trim`; `None` when less than `min_len` would
/// remain.
fn trim_covered_ends(
    c: &[P3; 4],
    s: &[P3],
    covered: &[bool],
    trim: f64,
    min_len: f64,
) -> Option<[P3; 4]> {
    let n = s.len();
    let run_len = |idx: &mut dyn Iterator<Item = usize>| -> (usize, f64) {
        let mut k = 0;
        let mut len = 0.0;
        let mut prev: Option<usize> = None;
        for i in idx {
            if !covered[i] {
                break;
            }
            if let Some(p) = prev {
                len += dist2(&s[p], &s[i]).sqrt();
            }
            prev = Some(i);
            k += 1;
        }
        (k, len)
    };
    let (head, head_len) = run_len(&mut (0..n));
    let (tail, tail_len) = run_len(&mut (0..n).rev());
    if head >= n {
        return None;
    }
    let d = (n - 1).max(1) as f64;
    let t0 = if head_len > trim {
        (head - 1) as f64 / d
    } else {
        0.0
    };
    let t1 = if tail_len > trim {
        (n - tail) as f64 / d
    } else {
        1.0
    };
    if t0 == 0.0 && t1 == 1.0 {
        return Some(*c);
    }
    if t1 <= t0 {
        return None;
    }
    let mid = sub_cubic(c, t0, t1);
    (approx_length(&mid, 32) >= min_len).then_some(mid)
}

/// The part of `c` between `t0 < t1` as a cubic (an end of `c` kept stays
/// exactly where it was).
fn sub_cubic(c: &[P3; 4], t0: f64, t1: f64) -> [P3; 4] {
    let right = if t0 > 0.0 { split_cubic(c, t0).1 } else { *c };
    if t1 < 1.0 {
        split_cubic(&right, (t1 - t0) / (1.0 - t0)).0
    } else {
        right
    }
}

/// The parameter ranges of `c` to keep when it strays from the points: each
/// run of its dense samples farther than [`EXCURSION_NEAR`] from every
/// target that reaches farther than [`EXCURSION_FAR`] is cut out, and so is
/// such a run at an end that is `free` (nothing holds a free end where the
/// refinement left it). `None` when nothing is cut.
fn excursion_cuts(c: &[P3; 4], tree: &KdIndex, free: [bool; 2]) -> Option<Vec<(f64, f64)>> {
    let s = dense(c);
    let n = s.len();
    let d: Vec<f64> = s
        .iter()
        .map(|p| tree.nearest(p).map_or(f64::INFINITY, |(_, d2)| d2.sqrt()))
        .collect();
    let loose = |at: usize| d[at] > EXCURSION_NEAR;
    let loose_end = (free[0] && loose(0)) || (free[1] && loose(n - 1));
    if d.iter().all(|&x| x <= EXCURSION_FAR) && !loose_end {
        return None;
    }
    let t = |k: usize| k as f64 / (n - 1).max(1) as f64;
    let mut keep = Vec::new();
    let mut start = 0;
    let mut k = 0;
    while k < n {
        if d[k] <= EXCURSION_NEAR {
            k += 1;
            continue;
        }
        let a = k;
        while k < n && d[k] > EXCURSION_NEAR {
            k += 1;
        }
        let at_free_end = (a == 0 && free[0]) || (k == n && free[1]);
        if at_free_end || d[a..k].iter().any(|&x| x > EXCURSION_FAR) {
            // Samples start..a are kept: from the last supported one before
            // the run to the first after it.
            if a > start {
                keep.push((t(start), t(a - 1)));
            }
            start = k;
        }
    }
    if start < n {
        keep.push((t(start), 1.0));
    }
    Some(keep)
}

/// Splits a cubic where its direction turns by more than `angle` degrees
/// over `window` of arc length; pieces shorter than `min_len` are not cut
/// off.
fn split_corners(c: &[P3; 4], angle: f64, window: f64, min_len: f64, depth: u32) -> Vec<[P3; 4]> {
    let len = approx_length(c, 64);
    if depth == 0 || len < 2.0 * min_len.max(window) {
        return vec![*c];
    }
    let n = ((len * 4.0).ceil() as usize + 1).clamp(32, 4096);
    let pts: Vec<P3> = sample(c, n).collect();
    // Cumulative arc length, so that the window is measured along the curve
    // (a cubic slows down in its bends).
    let mut cum = Vec::with_capacity(n);
    cum.push(0.0);
    for w in pts.windows(2) {
        let last = cum.last().copied().unwrap_or(0.0);
        cum.push(last + dist2(&w[0], &w[1]).sqrt());
    }
    let half = window / 2.0;
    let cos_lim = angle.to_radians().cos();
    let mut best: Option<(f64, usize)> = None;
    // Near an end the window is clipped (down to `END_ARM` on the short
    // side), so that hooks at the ends are found too.
    const END_ARM: f64 = 1.5;
    for k in 1..n - 1 {
        if cum[k] < END_ARM || cum[n - 1] - cum[k] < END_ARM {
            continue;
        }
        let a = cum
            .partition_point(|&x| x <= cum[k] - half)
            .saturating_sub(1);
        let b = cum.partition_point(|&x| x < cum[k] + half).min(n - 1);
        let (Some(u), Some(v)) = (unit(&sub(&pts[k], &pts[a])), unit(&sub(&pts[b], &pts[k])))
        else {
            continue;
        };
        let cos = dot(&u, &v);
        if cos < cos_lim && best.is_none_or(|(bc, _)| cos < bc) {
            best = Some((cos, k));
        }
    }
    let Some((_, k)) = best else {
        return vec![*c];
    };
    let t = k as f64 / (n - 1) as f64;
    let (l, r) = split_cubic(c, t);
    // A piece too short to keep beyond a sharp turn is a hook: cut it off.
    match (
        approx_length(&l, 32) >= min_len,
        approx_length(&r, 32) >= min_len,
    ) {
        (true, true) => {
            let mut out = split_corners(&l, angle, window, min_len, depth - 1);
            out.extend(split_corners(&r, angle, window, min_len, depth - 1));
            out
        }
        (true, false) => split_corners(&l, angle, window, min_len, depth - 1),
        (false, true) => split_corners(&r, angle, window, min_len, depth - 1),
        (false, false) => vec![*c],
    }
}

/// Whether the points run along the segment from `p` to `q`: every probe
/// (half a spacing apart) has a point within [`SUPPORT_RADIUS`], except in
/// empty stretches of at most [`SUPPORT_GAP`] spacings.
pub(crate) fn supported(tree: &KdIndex, p: &P3, q: &P3) -> bool {
    supported_within(tree, p, q, SUPPORT_RADIUS, SUPPORT_GAP)
}

/// [`supported`] with its own probe radius and longest empty stretch
/// (spacings).
pub(crate) fn supported_within(tree: &KdIndex, p: &P3, q: &P3, radius: f64, gap: f64) -> bool {
    let len = dist2(p, q).sqrt();
    let n = (len / 0.5).ceil().max(1.0) as usize;
    let mut empty = 0.0;
    for k in 0..=n {
        let x = super::geom::lerp(p, q, k as f64 / n as f64);
        if tree
            .nearest(&x)
            .is_some_and(|(_, d2)| d2 <= radius * radius)
        {
            empty = 0.0;
        } else {
            empty += len / n as f64;
            if empty > gap {
                return false;
            }
        }
    }
    true
}

/// See [`supported`] (spacings).
const SUPPORT_RADIUS: f64 = 2.0;
const SUPPORT_GAP: f64 = 3.0;
/// How far a far target may lie off an end's tangent line (spacings).
const ON_LINE: f64 = 1.5;

/// What a free end joins: an existing junction or another free end.
enum JoinTarget {
    Junction(usize),
    End(usize, bool),
}

/// Curves and the junctions between their ends, during clean-up.
struct Graph {
    curves: Vec<Option<[P3; 4]>>,
    /// Junction of each curve end (`[start, end]`).
    at: Vec<[Option<usize>; 2]>,
    junctions: Vec<Option<JunctionOut>>,
}

fn end_point(c: &[P3; 4], e: bool) -> P3 {
    if e { c[3] } else { c[0] }
}

/// Unit direction leaving the curve at end `e` (pointing away from it).
fn outward(c: &[P3; 4], e: bool) -> Option<P3> {
    let d = if e {
        cubic_tangent(c, 1.0)
    } else {
        scale(&cubic_tangent(c, 0.0), -1.0)
    };
    unit(&d).or_else(|| {
        unit(&if e {
            sub(&c[3], &c[0])
        } else {
            sub(&c[0], &c[3])
        })
    })
}

impl Graph {
    /// Clusters curve ends closer than `radius` (single linkage) into
    /// junctions placed where the ends' tangent lines meet, joins free ends
    /// to what lies ahead of them within `reach`, and snaps the ends there.
    fn build(curves: Vec<[P3; 4]>, radius: f64, reach: f64) -> Self {
        let n = curves.len();
        let ends: Vec<(usize, bool)> = (0..n).flat_map(|i| [(i, false), (i, true)]).collect();
        let mut uf = UnionFind::new(ends.len());
        let r2 = radius * radius;
        for a in 0..ends.len() {
            for b in a + 1..ends.len() {
                let (pa, pb) = (
                    end_point(&curves[ends[a].0], ends[a].1),
                    end_point(&curves[ends[b].0], ends[b].1),
                );
                if dist2(&pa, &pb) <= r2 {
                    uf.union(a, b);
                }
            }
        }
        let mut groups: Vec<Vec<usize>> = vec![Vec::new(); ends.len()];
        for a in 0..ends.len() {
            groups[uf.find(a)].push(a);
        }
        let mut g = Graph {
            curves: curves.into_iter().map(Some).collect(),
            at: vec![[None, None]; n],
            junctions: Vec::new(),
        };
        for members in groups.into_iter().filter(|m| m.len() >= 2) {
            let mut list: Vec<(usize, bool)> = members.iter().map(|&a| ends[a]).collect();
            let mut pos = g.meeting_point(&list, radius);
            // An end that would have to turn back to reach the meeting point
            // is not part of this junction (it only passes near it).
            let before = list.len();
            list.retain(|&(c, e)| g.reaches(c, e, &pos));
            if list.len() < 2 {
                continue;
            }
            if list.len() < before {
                pos = g.meeting_point(&list, radius);
            }
            let ji = g.junctions.len();
            for &(c, e) in &list {
                g.at[c][usize::from(e)] = Some(ji);
                g.snap(c, e, pos);
            }
            g.junctions.push(Some(JunctionOut {
                position: pos,
                ends: list,
            }));
        }
        g.join_free_ends(radius, reach, None);
        g
    }

    /// A free end that stops short of another end or a junction lying ahead
    /// of it (within `reach`) joins it: curves fitted to the same points
    /// leave gaps of a few spacings at corners, where the points are shared.
    /// With `support`, only where the points run all the way from the end to
    /// the target (see [`supported`]).
    fn join_free_ends(&mut self, radius: f64, reach: f64, support: Option<&KdIndex>) {
        // Far targets: the points run there, or the end's tangent line
        // passes within a spacing and a half of it (a corner the points
        // miss, where the edges' lines still meet).
        let ok = |g: &Self, c: usize, e: bool, q: &P3| {
            support.is_none_or(|t| {
                let Some(cv) = &g.curves[c] else { return false };
                let p = end_point(cv, e);
                supported(t, &p, q)
                    || outward(cv, e).is_some_and(|u| {
                        let v = sub(q, &p);
                        let along = dot(&v, &u);
                        along > 0.0 && dot(&v, &v) - along * along <= ON_LINE * ON_LINE
                    })
            })
        };
        for c in 0..self.curves.len() {
            for e in [false, true] {
                if self.at[c][usize::from(e)].is_some() {
                    continue;
                }
                let Some(cv) = self.curves[c] else { continue };
                let p = end_point(&cv, e);
                // The nearest target ahead: a junction or another end.
                let mut best: Option<(f64, JoinTarget)> = None;
                for (ji, j) in self.junctions.iter().enumerate() {
                    let Some(j) = j else { continue };
                    let d = dist2(&p, &j.position);
                    if d <= reach * reach
                        && !j.ends.iter().any(|x| x.0 == c)
                        && self.reaches(c, e, &j.position)
                        && best.as_ref().is_none_or(|b| d < b.0)
                        && ok(self, c, e, &j.position)
                    {
                        best = Some((d, JoinTarget::Junction(ji)));
                    }
                }
                for c2 in 0..self.curves.len() {
                    if c2 == c {
                        continue;
                    }
                    let Some(cv2) = self.curves[c2] else { continue };
                    for e2 in [false, true] {
                        if self.at[c2][usize::from(e2)].is_some() {
                            continue;
                        }
                        let q = end_point(&cv2, e2);
                        let d = dist2(&p, &q);
                        if d <= reach * reach
                            && self.reaches(c, e, &q)
                            && best.as_ref().is_none_or(|b| d < b.0)
                            && (support.is_none() || {
                                // Both ends run along the points to where
                                // their lines meet (a corner's diagonal
                                // has no points).
                                let m = self.meeting_point(&[(c, e), (c2, e2)], reach);
                                ok(self, c, e, &m) && ok(self, c2, e2, &m)
                            })
                        {
                            best = Some((d, JoinTarget::End(c2, e2)));
                        }
                    }
                }
                let Some((_, target)) = best else { continue };
                let (ji, mut list) = match target {
                    JoinTarget::Junction(ji) => match &self.junctions[ji] {
                        Some(j) => (ji, j.ends.clone()),
                        None => continue,
                    },
                    JoinTarget::End(c2, e2) => {
                        self.junctions.push(None);
                        (self.junctions.len() - 1, vec![(c2, e2)])
                    }
                };
                list.push((c, e));
                let pos = self.meeting_point(&list, reach.max(radius));
                for &(cc, ee) in &list {
                    self.at[cc][usize::from(ee)] = Some(ji);
                    self.snap(cc, ee, pos);
                }
                self.junctions[ji] = Some(JunctionOut {
                    position: pos,
                    ends: list,
                });
            }
        }
        self.merge_close_junctions(radius);
    }

    /// Junctions closer than `radius` become one (joins can make two at one
    /// corner), unless a curve would then have both ends there.
    fn merge_close_junctions(&mut self, radius: f64) {
        loop {
            let mut pair = None;
            'search: for a in 0..self.junctions.len() {
                let Some(ja) = &self.junctions[a] else {
                    continue;
                };
                for b in a + 1..self.junctions.len() {
                    let Some(jb) = &self.junctions[b] else {
                        continue;
                    };
                    if dist2(&ja.position, &jb.position) <= radius * radius
                        && !ja.ends.iter().any(|x| jb.ends.iter().any(|y| y.0 == x.0))
                    {
                        pair = Some((a, b));
                        break 'search;
                    }
                }
            }
            let Some((a, b)) = pair else { return };
            let (Some(ja), Some(jb)) = (self.junctions[a].take(), self.junctions[b].take()) else {
                return;
            };
            let mut list = ja.ends;
            list.extend(jb.ends);
            let pos = self.meeting_point(&list, radius);
            for &(c, e) in &list {
                self.at[c][usize::from(e)] = Some(a);
                self.snap(c, e, pos);
            }
            self.junctions[a] = Some(JunctionOut {
                position: pos,
                ends: list,
            });
        }
    }

    /// Whether end `e` of curve `c` reaches `pos` without turning back: it is
    /// close, or `pos` lies ahead of it (within 60 degrees of its outward
    /// direction).
    fn reaches(&self, c: usize, e: bool, pos: &P3) -> bool {
        let Some(cv) = &self.curves[c] else {
            return false;
        };
        let p = end_point(cv, e);
        let to = sub(pos, &p);
        let d = norm(&to);
        if d <= 1.5 {
            return true;
        }
        outward(cv, e).is_some_and(|u| dot(&u, &to) >= 0.5 * d)
    }

    /// Least-squares meeting point of the ends' tangent lines, regularised
    /// towards the ends' mean (parallel tangents leave it free along them);
    /// the mean when that point is not within `radius` of it.
    fn meeting_point(&self, list: &[(usize, bool)], radius: f64) -> P3 {
        let mut m = Moments::default();
        let mut lines = Vec::with_capacity(list.len());
        for &(c, e) in list {
            let Some(cv) = &self.curves[c] else { continue };
            let p = end_point(cv, e);
            m.add(&p);
            if let Some(d) = outward(cv, e) {
                lines.push((p, d));
            }
        }
        let (mut a, mut rhs) = normal_equations(&lines);
        let mean = m.mean();
        let lambda = 0.05 * list.len() as f64;
        a += nalgebra::Matrix3::identity() * lambda;
        rhs += nalgebra::Vector3::from(mean) * lambda;
        match a.lu().solve(&rhs) {
            Some(x) if dist2(&[x.x, x.y, x.z], &mean) <= radius * radius => [x.x, x.y, x.z],
            _ => mean,
        }
    }

    /// Moves end `e` of curve `c` to `pos`, its neighbouring control point
    /// along (so the end's tangent direction is kept).
    fn snap(&mut self, c: usize, e: bool, pos: P3) {
        if let Some(cv) = &mut self.curves[c] {
            let (i, j) = if e { (3, 2) } else { (0, 1) };
            let d = sub(&pos, &cv[i]);
            cv[i] = pos;
            cv[j] = add(&cv[j], &d);
        }
    }

    /// Replaces pairs of curves that meet smoothly in a two-end junction by
    /// one cubic, when that fits the points they explain about as well: the
    /// mean point distance grows by at most `tol` (spacings).
    fn merge_smooth(&mut self, targets: &[P3], radius: f64, tol: f64, smooth_angle: f64) {
        let cos_lim = -(smooth_angle.to_radians().cos());
        let mut owned = self.assign(targets, radius);
        // A try depends only on its junction's two curves and their points:
        // it is not repeated until a merge changes one of them.
        let mut version = vec![0usize; self.curves.len()];
        let mut failed: HashSet<[usize; 5]> = HashSet::new();
        loop {
            // The smoothest candidate first.
            let mut cands: Vec<(f64, usize)> = Vec::new();
            for (ji, j) in self.junctions.iter().enumerate() {
                let Some(j) = j else { continue };
                let [(a, ea), (b, eb)] = j.ends[..] else {
                    continue;
                };
                if a == b {
                    continue;
                }
                let (Some(ca), Some(cb)) = (&self.curves[a], &self.curves[b]) else {
                    continue;
                };
                let (Some(ua), Some(ub)) = (outward(ca, ea), outward(cb, eb)) else {
                    continue;
                };
                let cos = dot(&ua, &ub);
                // Outward directions of a smooth join are opposite.
                if cos <= cos_lim {
                    cands.push((cos, ji));
                }
            }
            cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let mut merged = false;
            for &(_, ji) in &cands {
                let Some(j) = &self.junctions[ji] else {
                    continue;
                };
                let [(a, _), (b, _)] = j.ends[..] else {
                    continue;
                };
                let key = [ji, a, version[a], b, version[b]];
                if failed.contains(&key) {
                    continue;
                }
                if self.try_merge(ji, targets, &mut owned, tol) {
                    // `a` is the merged curve now and `b` is gone.
                    version[a] += 1;
                    version[b] += 1;
                    merged = true;
                    break;
                }
                failed.insert(key);
            }
            if !merged {
                return;
            }
        }
    }

    fn try_merge(&mut self, ji: usize, targets: &[P3], owned: &mut [Vec<u32>], tol: f64) -> bool {
        let Some(j) = &self.junctions[ji] else {
            return false;
        };
        let [(a, ea), (b, eb)] = j.ends[..] else {
            return false;
        };
        let (Some(ca), Some(cb)) = (self.curves[a], self.curves[b]) else {
            return false;
        };
        // Orient: a runs into the junction, b runs out of it.
        let ca = if ea { ca } else { reverse(&ca) };
        let cb = if eb { reverse(&cb) } else { cb };
        let (ja, jb) = (self.at[a][usize::from(!ea)], self.at[b][usize::from(!eb)]);
        if ja.is_some() && ja == jb {
            return false; // a two-curve loop stays two curves
        }
        // If both were pieces of one cubic M, split at tau, then
        // a'(1) = tau M'(tau) and b'(0) = (1 - tau) M'(tau): that gives the
        // parameters of their samples on M.
        let (sa, sb) = (
            norm(&cubic_tangent(&ca, 1.0)),
            norm(&cubic_tangent(&cb, 0.0)),
        );
        let tau = if sa + sb > 0.0 { sa / (sa + sb) } else { 0.5 };
        let (da, db) = (dense(&ca), dense(&cb));
        let (na, nb) = (da.len(), db.len());
        let mut pts = da;
        pts.pop();
        pts.extend(db);
        let ts: Vec<f64> = (0..na - 1)
            .map(|k| tau * k as f64 / (na - 1) as f64)
            .chain((0..nb).map(|k| tau + (1.0 - tau) * k as f64 / (nb - 1) as f64))
            .collect();
        // That guess, or chord-length parameters: whichever fits the pieces
        // better (the guess fails when the pieces bend at the junction).
        let deviation = |m: &[P3; 4]| {
            let t = KdIndex::new(&dense(m));
            pts.iter()
                .map(|p| t.nearest(p).map_or(0.0, |x| x.1.sqrt()))
                .sum::<f64>()
        };
        let Some(m) = [
            fit_cubic_from(&pts, ts, ca[0], cb[3], 60),
            fit_cubic(&pts, ca[0], cb[3], 60),
        ]
        .into_iter()
        .flatten()
        .min_by(|x, y| deviation(x).total_cmp(&deviation(y))) else {
            return false;
        };
        // Fitted to the pieces, then to the points they explain (ends
        // fixed), and judged on those points.
        let data: Vec<u32> = owned[a].iter().chain(&owned[b]).copied().collect();
        let m = polish_inner(m, targets, &data);
        let ms = dense(&m);
        let (mt, pt) = (KdIndex::new(&ms), KdIndex::new(&pts));
        // A guard for curves with little data: never far from the pieces.
        let far = MERGE_GUARD;
        let within = |from: &[P3], tree: &KdIndex| {
            from.iter()
                .all(|p| tree.nearest(p).is_some_and(|(_, d)| d <= far * far))
        };
        // Nor longer than the two (a smooth pair gives the same length; a
        // loop or a detour does not).
        let longer =
            approx_length(&m, 64) > 1.05 * (approx_length(&ca, 64) + approx_length(&cb, 64));
        if longer || !(within(&pts, &mt) && within(&ms, &pt)) {
            return false;
        }
        if !data.is_empty()
            && mean_distance(targets, &data, &mt) > mean_distance(targets, &data, &pt) + tol
        {
            return false;
        }
        let moved = std::mem::take(&mut owned[b]);
        owned[a].extend(moved);
        // a becomes the merged curve (start = a's far end, end = b's far end).
        self.curves[a] = Some(m);
        self.curves[b] = None;
        self.junctions[ji] = None;
        self.at[a] = [ja, jb];
        self.at[b] = [None, None];
        for (jx, new_end) in [(ja, false), (jb, true)] {
            let Some(jx) = jx else { continue };
            if let Some(jj) = &mut self.junctions[jx] {
                for end in jj.ends.iter_mut() {
                    if (end.0 == a && end.1 != ea) || (end.0 == b && end.1 != eb) {
                        *end = (a, new_end);
                    }
                }
            }
        }
        true
    }

    /// The targets each live curve explains: those whose nearest curve it is,
    /// within `radius`.
    fn assign(&self, targets: &[P3], radius: f64) -> Vec<Vec<u32>> {
        let mut samples = Vec::new();
        let mut owner = Vec::new();
        for (i, c) in self.curves.iter().enumerate() {
            if let Some(c) = c {
                for p in dense(c) {
                    samples.push(p);
                    owner.push(i);
                }
            }
        }
        let mut out = vec![Vec::new(); self.curves.len()];
        if samples.is_empty() {
            return out;
        }
        let tree = KdIndex::new(&samples);
        let r2 = radius * radius;
        let hits: Vec<Option<usize>> = targets
            .par_iter()
            .map(|t| {
                tree.nearest(t)
                    .filter(|&(_, d2)| d2 <= r2)
                    .map(|(k, _)| owner[k])
            })
            .collect();
        for (i, h) in hits.into_iter().enumerate() {
            if let Some(c) = h {
                out[c].push(i as u32);
            }
        }
        out
    }

    /// Junctions whose curves all follow straight runs of points move to
    /// where those runs' lines meet, up to `reach` away: at an acute corner
    /// the field merges the two edges into one blob of points short of the
    /// tip, the refinement pulls the shared end into it, and the lines then
    /// bow into cubics.
    fn place_line_corners(&mut self, targets: &[P3], owned: &[Vec<u32>], reach: f64) {
        for ji in 0..self.junctions.len() {
            let Some(j) = &self.junctions[ji] else {
                continue;
            };
            if j.ends.len() < 2 {
                continue;
            }
            let mut lines = Vec::with_capacity(j.ends.len());
            for &(c, e) in &j.ends {
                let Some(cv) = &self.curves[c] else { break };
                // A curve with both ends here is no straight edge.
                if j.ends.contains(&(c, !e)) {
                    break;
                }
                match straight_run(cv, targets, &owned[c]) {
                    Some(l) => lines.push(l),
                    None => break,
                }
            }
            if lines.len() < j.ends.len() {
                continue;
            }
            let Some(m) = lines_meet(&lines) else {
                continue;
            };
            if dist2(&m, &j.position) > reach * reach
                || !j.ends.iter().all(|&(c, e)| {
                    // No curve turns back or shrinks to under half.
                    self.curves[c].is_some_and(|cv| {
                        let (p, f) = (end_point(&cv, e), end_point(&cv, !e));
                        let v = sub(&p, &f);
                        dot(&sub(&m, &f), &v) >= 0.5 * dot(&v, &v)
                    })
                })
            {
                continue;
            }
            let ends = j.ends.clone();
            for &(c, e) in &ends {
                self.snap(c, e, m);
                // The inner control points follow the moved end.
                if let Some(cv) = self.curves[c] {
                    self.curves[c] = Some(polish_inner(cv, targets, &owned[c]));
                }
            }
            if let Some(j) = &mut self.junctions[ji] {
                j.position = m;
            }
        }
    }

    /// A curve whose points follow a straight run, but whose free end bends
    /// off the run's line (more than [`MEET_OFF`]), becomes straight: the
    /// free end moves onto the line where the run's points end, and its
    /// ends in junctions, which must lie on the line, stay; where the line
    /// explains the curve's points about as well (mean distance at most
    /// `tol` more). Nothing holds a
    /// free end, and the refinement can leave it hooked off its edge; the
    /// hook then keeps the piece from being a line and from merging with
    /// the rest of its edge.
    fn straighten_free_ends(&mut self, targets: &[P3], owned: &[Vec<u32>], tol: f64) {
        for i in 0..self.curves.len() {
            let Some(c) = self.curves[i] else { continue };
            let free = self.at[i].map(|j| j.is_none());
            if free == [false, false] {
                continue;
            }
            let Some((o, d)) = straight_run(&c, targets, &owned[i]) else {
                continue;
            };
            let off = |p: &P3| off_line2(p, &o, &d) > MEET_OFF * MEET_OFF;
            let ends = [c[0], c[3]];
            if (0..2).any(|e| !free[e] && off(&ends[e]))
                || !(0..2).any(|e| free[e] && off(&ends[e]))
            {
                continue;
            }
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for &k in &owned[i] {
                let p = &targets[k as usize];
                if off_line2(p, &o, &d) <= 1.0 {
                    let t = dot(&sub(p, &o), &d);
                    lo = lo.min(t);
                    hi = hi.max(t);
                }
            }
            let t = |p: &P3| dot(&sub(p, &o), &d);
            // Along the run, the start's side is lo when the start comes first.
            let forward = t(&ends[0]) <= t(&ends[1]);
            let mut l = ends;
            for e in 0..2 {
                if free[e] {
                    let at = if (e == 0) == forward { lo } else { hi };
                    l[e] = add(&o, &scale(&d, at));
                }
            }
            // The line must explain the points about as well (a flat arc's
            // points follow a line too).
            let line = straight_cubic(&l);
            let (was, now) = (KdIndex::new(&dense(&c)), KdIndex::new(&dense(&line)));
            if mean_distance(targets, &owned[i], &now)
                <= mean_distance(targets, &owned[i], &was) + tol
            {
                self.curves[i] = Some(line);
            }
        }
    }

    /// Cubics bent round a corner become two straight cubics meeting there
    /// in a new junction (see [`split_bent_cubic`]); their points go to the
    /// nearer one.
    fn split_bent(&mut self, targets: &[P3], owned: &mut Vec<Vec<u32>>, reach: f64) {
        for i in 0..self.curves.len() {
            let Some(c) = self.curves[i] else { continue };
            let Some([l, r]) = split_bent_cubic(&c, targets, &owned[i], reach) else {
                continue;
            };
            let k = self.curves.len();
            self.curves[i] = Some(straight_cubic(&l));
            self.curves.push(Some(straight_cubic(&r)));
            let (mine, theirs): (Vec<u32>, Vec<u32>) = owned[i].iter().partition(|&&t| {
                let p = &targets[t as usize];
                seg_dist2(p, &l[0], &l[1]) <= seg_dist2(p, &r[0], &r[1])
            });
            owned[i] = mine;
            owned.push(theirs);
            let far = self.at[i][1];
            if let Some(ji) = far
                && let Some(j) = &mut self.junctions[ji]
            {
                for e in &mut j.ends {
                    if *e == (i, true) {
                        *e = (k, true);
                    }
                }
            }
            let ji = self.junctions.len();
            self.junctions.push(Some(JunctionOut {
                position: l[1],
                ends: vec![(i, true), (k, false)],
            }));
            self.at[i][1] = Some(ji);
            self.at.push([Some(ji), far]);
        }
    }

    /// Cuts every curve where it strays from the points (see
    /// [`excursion_cuts`]): the parts left keep the curve's junctions at its
    /// ends and get free ends at the cuts; parts shorter than `min_len` go.
    fn cut_excursions(&mut self, tree: &KdIndex, min_len: f64) {
        for i in 0..self.curves.len() {
            let Some(c) = self.curves[i] else { continue };
            let free = self.at[i].map(|j| j.is_none());
            let Some(keep) = excursion_cuts(&c, tree, free) else {
                continue;
            };
            let parts: Vec<(f64, f64, [P3; 4])> = keep
                .into_iter()
                .map(|(t0, t1)| (t0, t1, sub_cubic(&c, t0, t1)))
                .filter(|(_, _, p)| approx_length(p, 32) >= min_len)
                .collect();
            let [at0, at1] = self.at[i];
            let keeps_start = parts.first().is_some_and(|p| p.0 == 0.0);
            let keeps_end = parts.last().is_some_and(|p| p.1 == 1.0);
            // The curve's ends that go leave their junctions.
            for (j, e, kept) in [(at0, false, keeps_start), (at1, true, keeps_end)] {
                if let (Some(ji), false) = (j, kept)
                    && let Some(jj) = &mut self.junctions[ji]
                {
                    jj.ends.retain(|&x| x != (i, e));
                }
            }
            self.curves[i] = None;
            self.at[i] = [None, None];
            let last = parts.len().saturating_sub(1);
            for (k, &(t0, t1, p)) in parts.iter().enumerate() {
                let id = if k == 0 {
                    i
                } else {
                    self.curves.push(None);
                    self.at.push([None, None]);
                    self.curves.len() - 1
                };
                self.curves[id] = Some(p);
                let start = if t0 == 0.0 { at0 } else { None };
                let end = if k == last && t1 == 1.0 { at1 } else { None };
                self.at[id] = [start, end];
                if let Some(ji) = end
                    && let Some(jj) = &mut self.junctions[ji]
                {
                    for x in &mut jj.ends {
                        if *x == (i, true) {
                            *x = (id, true);
                        }
                    }
                }
            }
        }
    }

    /// Adds a straight cubic for each straight run (see [`RunFit`]) of at
    /// least `min_points` targets farther than `radius` from every curve:
    /// the targets linked by gaps under [`MISSED_LINK`] into groups, each
    /// group's run [`MISSED_EXTENT`] long or more with no gap along it over
    /// [`MISSED_LINK`]. Whether any was added.
    fn add_missed_runs(&mut self, targets: &[P3], radius: f64, min_points: usize) -> bool {
        let samples: Vec<P3> = self
            .curves
            .iter()
            .flatten()
            .flat_map(|c| dense(c))
            .collect();
        if samples.is_empty() {
            return false;
        }
        let tree = KdIndex::new(&samples);
        let r2 = radius * radius;
        let missed: Vec<P3> = targets
            .par_iter()
            .filter(|p| tree.nearest(p).is_none_or(|(_, d2)| d2 > r2))
            .copied()
            .collect();
        if missed.len() < min_points || missed.len() > MISSED_MAX {
            return false;
        }
        // Single linkage.
        let mut uf = UnionFind::new(missed.len());
        let grid = Grid::new(&missed, MISSED_LINK);
        for (a, p) in missed.iter().enumerate() {
            grid.for_each_within(&missed, p, MISSED_LINK, |b, _| {
                if b > a {
                    uf.union(a, b);
                }
            });
        }
        let mut groups: Vec<Vec<P3>> = vec![Vec::new(); missed.len()];
        for (a, p) in missed.iter().enumerate() {
            groups[uf.find(a)].push(*p);
        }
        let mut added = false;
        for g in groups.iter().filter(|g| g.len() >= min_points) {
            let Some(run) = line_fit(g) else { continue };
            if !run.is_straight(g.len()) || run.kept < min_points {
                continue;
            }
            let mut ts: Vec<f64> = g
                .iter()
                .filter(|p| off_line2(p, &run.origin, &run.dir) <= 1.0)
                .map(|p| dot(&sub(p, &run.origin), &run.dir))
                .collect();
            ts.sort_by(f64::total_cmp);
            let (Some(&lo), Some(&hi)) = (ts.first(), ts.last()) else {
                continue;
            };
            if hi - lo < MISSED_EXTENT || ts.windows(2).any(|w| w[1] - w[0] > MISSED_LINK) {
                continue;
            }
            let at = |t: f64| add(&run.origin, &scale(&run.dir, t));
            self.curves.push(Some(straight_cubic(&[at(lo), at(hi)])));
            self.at.push([None, None]);
            added = true;
        }
        added
    }

    /// Stage 2 again on the live curves, each junction's ends tied together.
    fn refine(
        &mut self,
        targets: &Targets,
        cfg: &CleanupConfig,
        stage2: &Stage2Config,
        seed: u64,
        progress: &mut dyn FnMut(usize, usize),
    ) {
        let live: Vec<usize> = (0..self.curves.len())
            .filter(|&i| self.curves[i].is_some())
            .collect();
        let mut slot = vec![usize::MAX; self.curves.len()];
        for (k, &i) in live.iter().enumerate() {
            slot[i] = k;
        }
        let curves: Vec<[P3; 4]> = live.iter().filter_map(|&i| self.curves[i]).collect();
        let ties: Vec<Vec<usize>> = self
            .junctions
            .iter()
            .flatten()
            .map(|j| {
                j.ends
                    .iter()
                    .filter(|e| slot[e.0] != usize::MAX)
                    .map(|&(c, e)| 4 * slot[c] + if e { 3 } else { 0 })
                    .collect::<Vec<usize>>()
            })
            .filter(|g| g.len() >= 2)
            .collect();
        let rcfg = Stage2Config {
            steps: cfg.refine_steps,
            lr: cfg.refine_lr,
            final_lr: cfg.refine_lr / 100.0,
            // Merged curves can be long: sample them by length.
            samples: SampleCount::PerLength {
                per_spacing: 1.0,
                min: 16,
                max: 2000,
            },
            noise_sigma: cfg.refine_noise,
            ..*stage2
        };
        let out = super::stage2::refine(&curves, targets, &rcfg, &ties, seed, 4, progress);
        for (&i, c) in live.iter().zip(out) {
            self.curves[i] = Some(c);
        }
        for j in self.junctions.iter_mut().flatten() {
            if let Some(&(c, e)) = j.ends.first()
                && let Some(cv) = &self.curves[c]
            {
                j.position = end_point(cv, e);
            }
        }
    }

    /// Chooses each curve's primitive and compacts indices: a cubic becomes
    /// its chord where the chord fits the points it explains about as well
    /// (mean distance at most `line_tol` more), else an arc where an arc
    /// does (`arc_tol`); arcs of one circle meeting in two-curve junctions
    /// then merge into longer arcs and circles.
    fn finish(
        mut self,
        targets: &[P3],
        radius: f64,
        line_tol: Option<f64>,
        arc_tol: Option<f64>,
        merge_tol: Option<f64>,
        [reach, far_reach]: [f64; 2],
    ) -> Cleaned {
        let mut owned = if line_tol.is_some() || arc_tol.is_some() {
            self.assign(targets, radius)
        } else {
            vec![Vec::new(); self.curves.len()]
        };
        if let Some(tol) = line_tol {
            self.split_bent(targets, &mut owned, reach);
            self.place_line_corners(targets, &owned, reach);
            self.straighten_free_ends(targets, &owned, tol);
        }
        let mut pieces: Vec<Option<Piece>> = self
            .curves
            .par_iter()
            .zip(&owned)
            .zip(&self.at)
            .map(|((c, idx), at)| {
                let free = [at[0].is_none(), at[1].is_none()];
                c.map(|c| choose_piece(&c, free, targets, idx, line_tol, arc_tol))
            })
            .collect();
        let mut junctions = self.junctions;
        if line_tol.is_some() && arc_tol.is_some() {
            chains::split_chains(&mut pieces, &mut junctions, &mut owned, targets);
        }
        if let (Some(_), Some(tol)) = (line_tol, merge_tol) {
            lines::drop_loops(&mut pieces, &mut junctions, &mut owned, LOOP_NEAR);
            lines::drop_bridges(
                &mut pieces,
                &mut junctions,
                &mut owned,
                targets,
                tol,
                far_reach,
            );
            lines::merge_lines(&mut pieces, &mut junctions, &mut owned, targets, tol, reach);
            lines::join_line_ends(&mut pieces, &mut junctions, reach, far_reach);
        }
        if let Some(tol) = arc_tol {
            arcs::extend_free_arcs(&mut pieces, &junctions, &mut owned, targets);
            arcs::merge_arcs(&mut pieces, &mut junctions, &mut owned, targets, tol, reach);
        }
        Cleaned::compact(pieces, junctions)
    }
}

/// The primitive for one cubic: its chord, an arc, or the cubic itself.
fn choose_piece(
    c: &[P3; 4],
    free: [bool; 2],
    targets: &[P3],
    owned: &[u32],
    line_tol: Option<f64>,
    arc_tol: Option<f64>,
) -> Piece {
    let samples = dense(c);
    // A bow under one spacing is below what the points resolve.
    let within_a_spacing = |pts: &[P3]| pts.iter().all(|p| seg_dist2(p, &c[0], &c[3]) <= 1.0);
    let straight = line_tol.is_some_and(|tol| {
        let chord = [c[0], c[3]];
        if !(norm(&sub(&c[3], &c[0])) > 0.0) {
            return false;
        }
        let cs = KdIndex::new(&samples);
        let ls = KdIndex::new(&dense(&chord));
        // The chord also has to stay near the cubic (a guard for
        // curves with little data).
        let far = 4.0 * tol.max(0.5);
        // Or the points follow a line and both ends lie on it: a junction a
        // spacing off that line (noisy points) tilts the chord, and the cubic
        // then fits a little better by hooking round the corner.
        let on_fitted_line = |cubic: f64| {
            let pts: Vec<P3> = owned.iter().map(|&i| targets[i as usize]).collect();
            line_fit(&pts).is_some_and(|f| {
                let off = |p: &P3| off_line2(p, &f.origin, &f.dir);
                let mean = pts.iter().map(|p| off(p).sqrt()).sum::<f64>() / pts.len() as f64;
                off(&c[0]) <= MEET_OFF * MEET_OFF
                    && off(&c[3]) <= MEET_OFF * MEET_OFF
                    && mean <= cubic + tol
            })
        };
        samples
            .iter()
            .all(|p| seg_dist2(p, &c[0], &c[3]) <= far * far)
            && (within_a_spacing(&samples) || {
                let cubic = mean_distance(targets, owned, &cs);
                mean_distance(targets, owned, &ls) <= cubic + tol || on_fitted_line(cubic)
            })
    });
    if straight {
        return Piece::Line([c[0], c[3]]);
    }
    if let Some(tol) = arc_tol
        && let Some(a) = arcs::arc_for_cubic(c, free, &samples, targets, owned, tol)
    {
        // An arc too flat to be one (a few degrees, a bow the points'
        // own bias explains) is a line.
        let flat = || {
            arcs::frame(&a, false).is_some_and(|f| f.sweep < MIN_ARC_SWEEP.to_radians())
                && arcs::dense_arc(&a, false)
                    .iter()
                    .all(|p| seg_dist2(p, &c[0], &c[3]) <= 4.0)
        };
        if line_tol.is_some() && (within_a_spacing(&arcs::dense_arc(&a, false)) || flat()) {
            return Piece::Line([c[0], c[3]]);
        }
        return Piece::Arc(a);
    }
    Piece::Cubic(*c)
}

/// Points a straight run's line may leave at most, as an RMS (spacings).
const RUN_RMS: f64 = 0.5;
/// Smallest share of a curve's points on its straight run.
const RUN_SHARE: f64 = 0.7;
/// Smallest share of a curve's chord a straight run spans.
const RUN_SPAN: f64 = 0.7;
/// Cosine of the largest angle between a straight run and the curve's chord
/// (10 degrees).
const RUN_COS: f64 = 0.985;
/// Fewest points of a straight run.
const RUN_POINTS: usize = 8;
/// Lines meet only if the least eigenvalue of their normal equations is at
/// least this (two lines: 1 - cos of their angle, here 20 degrees).
const MEET_CONDITION: f64 = 0.06;
/// Farthest (spacings) a line may pass from the meeting point.
const MEET_OFF: f64 = 1.5;

/// The line (a point on it, its unit direction) the points `owned` of a curve
/// follow, when they follow one: a principal axis refitted twice on the
/// points near it (dropping a blob where edges merge), which must hold
/// [`RUN_SHARE`] of them within [`RUN_RMS`], span [`RUN_SPAN`] of the
/// curve's chord and run within 10 degrees of it.
fn straight_run(c: &[P3; 4], targets: &[P3], owned: &[u32]) -> Option<(P3, P3)> {
    let pts: Vec<P3> = owned.iter().map(|&i| targets[i as usize]).collect();
    let run = line_fit(&pts)?;
    let (o, d) = (run.origin, run.dir);
    // The run spans the curve and runs along it (its ends may be off the
    // line: that is what is being mended).
    let chord = sub(&c[3], &c[0]);
    let len = norm(&chord);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in &pts {
        if off_line2(p, &o, &d) <= 1.0 {
            let t = dot(&sub(p, &o), &d);
            lo = lo.min(t);
            hi = hi.max(t);
        }
    }
    let along = len > 0.0 && dot(&chord, &d).abs() >= RUN_COS * len && hi - lo >= RUN_SPAN * len;
    (run.is_straight(pts.len()) && along).then_some((o, d))
}

/// Squared distance from `p` to the line through `o` along unit `d`.
fn off_line2(p: &P3, o: &P3, d: &P3) -> f64 {
    let v = sub(p, o);
    let a = dot(&v, d);
    (dot(&v, &v) - a * a).max(0.0)
}

/// A line fitted to points: a principal axis refitted twice on the points
/// near it (dropping a blob where edges merge).
struct RunFit {
    origin: P3,
    dir: P3,
    /// RMS distance of the points kept in the last band.
    rms: f64,
    kept: usize,
}

impl RunFit {
    /// [`RUN_SHARE`] of `of` points kept, within [`RUN_RMS`].
    fn is_straight(&self, of: usize) -> bool {
        self.rms <= RUN_RMS && self.kept as f64 >= RUN_SHARE * of as f64
    }
}

fn line_fit(pts: &[P3]) -> Option<RunFit> {
    if pts.len() < RUN_POINTS {
        return None;
    }
    let mut m = Moments::default();
    for p in pts {
        m.add(p);
    }
    let (mut o, mut d, _) = m.pca()?;
    let mut kept = 0;
    let mut sq = 0.0;
    for band in [1.5f64, 1.0] {
        let mut m = Moments::default();
        sq = 0.0;
        for p in pts {
            let e = off_line2(p, &o, &d);
            if e <= band * band {
                m.add(p);
                sq += e;
            }
        }
        kept = m.count();
        if kept < RUN_POINTS {
            return None;
        }
        (o, d, _) = m.pca()?;
    }
    Some(RunFit {
        origin: o,
        dir: d,
        rms: (sq / kept as f64).sqrt(),
        kept,
    })
}

/// Largest gap (spacings) inside a group of missed points, and along its run.
const MISSED_LINK: f64 = 4.0;
/// Shortest run of missed points that becomes a line (spacings).
const MISSED_EXTENT: f64 = 8.0;
/// More missed points than this are not searched (noise, not a missed edge).
const MISSED_MAX: usize = 20_000;

/// Smallest turn (degrees) at a corner inside a cubic that
/// [`split_bent_cubic`] splits.
const BENT_ANGLE: f64 = 30.0;
/// Largest turn (degrees) between the two halves of one straight run there.
const RUN_HALVES_ANGLE: f64 = 6.0;
/// Farthest (spacings) the bent cubic's ends may lie off their runs' lines:
/// stage 2 bends an end a little round the next corner too.
const BENT_END_OFF: f64 = 3.0;

/// Two lines for a cubic bent round a corner: its points `owned`, in the
/// order of travel, split into two straight runs (see [`RunFit`]) that turn
/// by [`BENT_ANGLE`] or more and meet within `reach` of the points at the
/// split, each straight in both its halves (an arc's halves turn), with the
/// cubic's ends on them. Stage 2 rounds such corners too widely for
/// [`split_corners`] to see a turn within its window.
fn split_bent_cubic(
    c: &[P3; 4],
    targets: &[P3],
    owned: &[u32],
    reach: f64,
) -> Option<[[P3; 2]; 2]> {
    if owned.len() < 4 * RUN_POINTS {
        return None;
    }
    let pts = chains::ordered(&dense(c), targets, owned);
    let n = pts.len();
    // The split with the least squared distance to the two principal axes
    // (n times the two smaller eigenvalues), from running moments.
    let mut left = vec![Moments::default(); n + 1];
    for k in 0..n {
        left[k + 1] = left[k];
        left[k + 1].add(&pts[k]);
    }
    let mut right = vec![Moments::default(); n + 1];
    for k in (0..n).rev() {
        right[k] = right[k + 1];
        right[k].add(&pts[k]);
    }
    let cost = |m: &Moments| m.pca().map(|(_, _, ev)| m.count() as f64 * (ev[1] + ev[2]));
    let mut best: Option<(f64, usize)> = None;
    for b in 2 * RUN_POINTS..=n - 2 * RUN_POINTS {
        if let (Some(l), Some(r)) = (cost(&left[b]), cost(&right[b]))
            && best.is_none_or(|x| l + r < x.0)
        {
            best = Some((l + r, b));
        }
    }
    let (_, b) = best?;
    let (a, z) = (&pts[..b], &pts[b..]);
    let straight = |run: &[P3]| -> Option<RunFit> {
        let f = line_fit(run)?;
        if !f.is_straight(run.len()) {
            return None;
        }
        let h = run.len() / 2;
        let (p, q) = (line_fit(&run[..h])?, line_fit(&run[h..])?);
        (dot(&p.dir, &q.dir).abs() >= RUN_HALVES_ANGLE.to_radians().cos()).then_some(f)
    };
    let (la, lz) = (straight(a)?, straight(z)?);
    // Directions along travel.
    let along = |f: &RunFit, run: &[P3]| {
        let span = sub(&run[run.len() - 1], &run[0]);
        if dot(&span, &f.dir) < 0.0 {
            scale(&f.dir, -1.0)
        } else {
            f.dir
        }
    };
    let (ua, uz) = (along(&la, a), along(&lz, z));
    if dot(&ua, &uz) > BENT_ANGLE.to_radians().cos() {
        return None;
    }
    let m = lines_meet(&[(la.origin, ua), (lz.origin, uz)])?;
    let near = |p: &P3, q: &P3| dist2(p, q) <= reach * reach;
    let on = |p: &P3, f: &RunFit| off_line2(p, &f.origin, &f.dir) <= BENT_END_OFF * BENT_END_OFF;
    (near(&m, &pts[b - 1]) && near(&m, &pts[b]) && on(&c[0], &la) && on(&c[3], &lz))
        .then_some([[c[0], m], [m, c[3]]])
}

/// Least-squares meeting point of lines (point, unit direction), when they
/// are far enough from parallel ([`MEET_CONDITION`]) and each passes within
/// [`MEET_OFF`] of it.
fn lines_meet(lines: &[(P3, P3)]) -> Option<P3> {
    let (a, rhs) = normal_equations(lines);
    let least = a.symmetric_eigen().eigenvalues.min();
    if !(least >= MEET_CONDITION) {
        return None;
    }
    let x = a.lu().solve(&rhs)?;
    let m = [x.x, x.y, x.z];
    lines
        .iter()
        .all(|(o, d)| off_line2(&m, o, d) <= MEET_OFF * MEET_OFF)
        .then_some(m)
}

/// The normal equations `A x = b` of the point nearest (least squares) to
/// lines given as a point and a unit direction.
fn normal_equations(lines: &[(P3, P3)]) -> (nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>) {
    let mut a = nalgebra::Matrix3::<f64>::zeros();
    let mut rhs = nalgebra::Vector3::<f64>::zeros();
    for (o, d) in lines {
        let d = nalgebra::Vector3::from(*d);
        let proj = nalgebra::Matrix3::identity() - d * d.transpose();
        a += proj;
        rhs += proj * nalgebra::Vector3::from(*o);
    }
    (a, rhs)
}

/// A fold (a curve from a junction back to it) within this many spacings
/// of other curves all along goes.
const LOOP_NEAR: f64 = 2.0;

/// Arcs sweeping less than this (degrees) and bowing less than two spacings
/// from their chord are lines.
const MIN_ARC_SWEEP: f64 = 5.0;

/// Largest distance (spacings) a merged curve may stray from the two it
/// replaces, whatever the points say.
const MERGE_GUARD: f64 = 4.0;

/// A curve's dense samples farther than this from every target (spacings)
/// form a run that is cut out if it reaches [`EXCURSION_FAR`].
const EXCURSION_NEAR: f64 = 3.0;

/// A curve that strays this far from every target (spacings) is cut there:
/// nothing in the points supports it, and the refinement has pulled it as
/// close as its ends allow. At 8, a true line across a 23-spacing gap in its
/// points (block on block) was cut as well.
const EXCURSION_FAR: f64 = 10.0;

/// Adam on the inner control points of `c` (its ends stay) against the
/// points `idx` of `targets`: the chamfer loss of stage 2 without noise.
fn polish_inner(c: [P3; 4], targets: &[P3], idx: &[u32]) -> [P3; 4] {
    if idx.len() < 4 {
        return c;
    }
    let data = Targets::new(idx.iter().map(|&i| targets[i as usize]).collect());
    let mut bundle = Bundle::new();
    bundle.push(&c);
    let n = (approx_length(&c, 32).ceil() as usize + 1).clamp(16, 1024);
    let layout = Layout::new(&[n], 1);
    let spec = ChamferSpec {
        gamma: 1.0,
        sigma: 0.0,
        truncate: None,
    };
    let steps = 200;
    let mut adam = Adam::new(4);
    let mut grad = vec![[0.0; 3]; 4];
    let mut work = Work::default();
    for step in 0..steps {
        chamfer_gradient(&bundle, &layout, &data, &spec, 0, &mut work, &mut grad);
        grad[0] = [0.0; 3];
        grad[3] = [0.0; 3];
        // From one spacing down to a hundredth.
        let lr = (0.01f64).powf(step as f64 / (steps - 1) as f64);
        adam.step(&mut bundle.ctrl, &grad, lr);
    }
    let q = bundle.curve(0);
    [q[0], q[1], q[2], q[3]]
}

/// Mean distance from the points `idx` of `targets` to the samples in `tree`
/// (0 for no points).
fn mean_distance(targets: &[P3], idx: &[u32], tree: &KdIndex) -> f64 {
    if idx.is_empty() {
        return 0.0;
    }
    idx.iter()
        .map(|&i| {
            tree.nearest(&targets[i as usize])
                .map_or(0.0, |(_, d2)| d2.sqrt())
        })
        .sum::<f64>()
        / idx.len() as f64
}

pub(crate) fn reverse(c: &[P3; 4]) -> [P3; 4] {
    [c[3], c[2], c[1], c[0]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bent_cubic_is_split_at_its_corner() {
        // An L: (0,0,0) -> (30,0,0) -> (30,30,0) as one cubic (rounded at
        // the corner, as stage 2 leaves a cubic bent around one).
        let c = [
            [0.0, 0.0, 0.0],
            [30.0, 0.0, 0.0],
            [30.0, 0.0, 0.0],
            [30.0, 30.0, 0.0],
        ];
        let parts = split_corners(&c, 20.0, 8.0, 2.0, 1);
        assert_eq!(parts.len(), 2, "{parts:?}");
        let m = parts[0][3];
        assert!(dist2(&m, &[30.0, 0.0, 0.0]) < 36.0, "{m:?}");
        // A gentle arc is left alone.
        let arc = [
            [0.0, 0.0, 0.0],
            [5.0, 1.0, 0.0],
            [10.0, 1.0, 0.0],
            [15.0, 0.0, 0.0],
        ];
        assert_eq!(split_corners(&arc, 20.0, 8.0, 2.0, 1).len(), 1);
    }

    #[test]
    fn ends_that_meet_share_a_junction_at_the_corner() {
        // Three lines stopping short of the corner (0,0,0).
        let curves = vec![
            straight([1.0, 0.0, 0.0], [20.0, 0.0, 0.0]),
            straight([0.0, 1.2, 0.0], [0.0, 20.0, 0.0]),
            straight([0.0, 0.0, 20.0], [0.0, 0.0, 0.8]),
        ];
        let g = Graph::build(curves, 4.0, 8.0);
        let pts: Vec<P3> = (1..20)
            .flat_map(|i| {
                let f = i as f64;
                [[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, f]]
            })
            .collect();
        let out = finish_default(g, &pts);
        assert_eq!(out.junctions.len(), 1);
        let j = &out.junctions[0];
        assert_eq!(j.ends.len(), 3);
        assert!(norm(&j.position) < 0.1, "{:?}", j.position);
        assert!(out.curves.iter().all(|c| matches!(c, Piece::Line(_))));
        assert_eq!(out.closed_chains(), 0);
    }

    #[test]
    fn a_junction_short_of_an_acute_tip_moves_to_where_the_lines_meet() {
        // A star's tip at the origin: two edges 36 degrees apart and a third
        // along z. The points lie on the edges, with a blob where the two
        // merge near the tip; the curves end in a junction 4 spacings short
        // of it, bowed towards the blob.
        let (c18, s18) = (18f64.to_radians().cos(), 18f64.to_radians().sin());
        let (u, w) = ([c18, s18, 0.0], [c18, -s18, 0.0]);
        let mut pts: Vec<P3> = (0..=120)
            .flat_map(|i| {
                let f = i as f64 * 0.5;
                [scale(&u, f), scale(&w, f), [0.0, 0.0, f]]
            })
            .collect();
        pts.extend((0..12).map(|i| [2.0 + i as f64 * 0.5, 0.0, 0.0]));
        let short = [4.0, 0.0, 0.0];
        let bowed = |far: P3| {
            let d = sub(&short, &far);
            let mid = |t: f64| add(&add(&far, &scale(&d, t)), &[2.0, 0.0, 0.0]);
            [far, mid(1.0 / 3.0), mid(2.0 / 3.0), short]
        };
        let curves = vec![
            bowed(scale(&u, 60.0)),
            bowed(scale(&w, 60.0)),
            straight([0.0, 0.0, 60.0], [4.0, 0.0, 1.0]),
        ];
        let g = Graph::build(curves.clone(), 4.0, 8.0);
        assert_eq!(g.junctions.iter().flatten().count(), 1);
        let out = finish_default(g, &pts);
        assert_eq!(out.junctions.len(), 1);
        let j = &out.junctions[0];
        assert_eq!(j.ends.len(), 3);
        // Within a spacing of the tip (the points' own spread there).
        assert!(norm(&j.position) < 1.0, "{:?}", j.position);
        assert_eq!(out.curves.len(), 3);
        assert!(
            out.curves.iter().all(|c| matches!(c, Piece::Line(_))),
            "{:?}",
            out.curves
        );
        // Without a line tolerance nothing is chosen or moved.
        let g = Graph::build(curves, 4.0, 8.0);
        let out = g.finish(&pts, 3.0, None, None, None, [8.0, 32.0]);
        assert!(norm(&sub(&out.junctions[0].position, &short)) < 1.5);
    }

    #[test]
    fn a_junction_of_a_curved_edge_stays_with_its_points() {
        // A quarter circle of radius 30 meeting a line at right angles at
        // (30, 0, 0): the arc's points follow no line, so the junction is
        // left where the ends meet.
        let mut pts: Vec<P3> = (0..=94)
            .map(|i| {
                let a = i as f64 / 94.0 * std::f64::consts::FRAC_PI_2;
                [30.0 * a.cos(), 30.0 * a.sin(), 0.0]
            })
            .collect();
        pts.extend((1..=60).map(|i| [30.0, 0.0, i as f64 * 0.5]));
        let k = 4.0 / 3.0 * (std::f64::consts::FRAC_PI_8).tan();
        let arc = [
            [0.0, 30.0, 0.0],
            [30.0 * k, 30.0, 0.0],
            [30.0, 30.0 * k, 0.0],
            [30.0, 0.0, 0.0],
        ];
        let curves = vec![arc, straight([30.0, 0.0, 30.0], [30.0, 0.0, 0.0])];
        let out = finish_default(Graph::build(curves, 4.0, 8.0), &pts);
        assert_eq!(out.junctions.len(), 1);
        let p = out.junctions[0].position;
        assert!(norm(&sub(&p, &[30.0, 0.0, 0.0])) < 0.5, "{p:?}");
    }

    #[test]
    fn a_cubic_rounded_round_a_corner_becomes_two_lines() {
        // Points along an L with its corner at (40, 0, 0), and the cubic
        // that fits them best (as stage 2 leaves one that started on one
        // edge and slid round onto the next): it cuts the corner.
        let mut pts: Vec<P3> = (0..=80).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        pts.extend((1..=80).map(|i| [40.0, i as f64 * 0.5, 0.0]));
        let c = fit_cubic(&pts, pts[0], pts[160], 5).expect("a cubic");
        let bow = sample(&c, 200)
            .map(|p| norm(&sub(&p, &[40.0, 0.0, 0.0])))
            .fold(f64::INFINITY, f64::min);
        assert!(bow > 2.0, "{bow}");
        let all: Vec<u32> = (0..pts.len() as u32).collect();
        let [l, r] = split_bent_cubic(&c, &pts, &all, 8.0).expect("a corner");
        assert!(norm(&sub(&l[1], &[40.0, 0.0, 0.0])) < 0.5, "{l:?}");
        assert_eq!(l[1], r[0]);
        assert_eq!((l[0], r[1]), (c[0], c[3]));
        // Through the clean-up's last step: two lines in one junction.
        let out = finish_default(Graph::build(vec![c], 4.0, 8.0), &pts);
        assert_eq!(out.curves.len(), 2, "{:?}", out.curves);
        assert!(out.curves.iter().all(|c| matches!(c, Piece::Line(_))));
        assert_eq!(out.junctions.len(), 1);
        assert!(norm(&sub(&out.junctions[0].position, &[40.0, 0.0, 0.0])) < 0.5);
        // Its ends bent a little round the next corners too (2 spacings off
        // the edges' lines): still two lines.
        let mut hooked = c;
        hooked[0][1] += 2.0;
        hooked[3][0] -= 2.0;
        let [l, r] = split_bent_cubic(&hooked, &pts, &all, 8.0).expect("a corner");
        assert!(norm(&sub(&l[1], &[40.0, 0.0, 0.0])) < 0.5, "{l:?}");
        assert_eq!((l[0], r[1]), (hooked[0], hooked[3]));
        // Ends far off the lines are not this cubic's.
        let mut off = c;
        off[0][1] += 4.0;
        assert!(split_bent_cubic(&off, &pts, &all, 8.0).is_none());
    }

    #[test]
    fn a_hooked_cubic_on_noisy_straight_points_is_a_line() {
        // Points along y = 0 with noise of about a spacing, and the cubic
        // stage 2 leaves between two junctions, its start a spacing low and
        // hooked back round the corner: it fits the points a little better
        // than its tilted chord, but the points follow a line and both ends
        // lie on it.
        let mut state = 12345u64;
        let mut noise = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 3.0
        };
        let pts: Vec<P3> = (0..=300)
            .map(|i| [f64::from(i) / 3.0, noise(), noise()])
            .collect();
        let owned: Vec<u32> = (0..pts.len() as u32).collect();
        let c = [
            [0.0, -1.0, 0.0],
            [-12.0, 0.3, 0.0],
            [60.0, 0.0, 0.0],
            [100.0, 0.0, 0.0],
        ];
        let chord = KdIndex::new(&dense(&[c[0], c[3]]));
        let cubic = KdIndex::new(&dense(&c));
        assert!(
            mean_distance(&pts, &owned, &chord) > mean_distance(&pts, &owned, &cubic) + 0.05,
            "the chord should fit worse"
        );
        let piece = choose_piece(&c, [false; 2], &pts, &owned, Some(0.05), None);
        assert_eq!(piece, Piece::Line([c[0], c[3]]));
        // Ends off the points' line keep the cubic's test.
        let mut off = c;
        off[0][1] = -3.0;
        let piece = choose_piece(&off, [false; 2], &pts, &owned, Some(0.05), None);
        assert!(matches!(piece, Piece::Cubic(_)), "{piece:?}");
    }

    #[test]
    fn an_arc_is_not_split_into_two_lines() {
        // A quarter circle of radius 40 and its cubic: both halves of its
        // points turn, so no corner.
        let pts: Vec<P3> = (0..=125)
            .map(|i| {
                let a = i as f64 / 125.0 * std::f64::consts::FRAC_PI_2;
                [40.0 * a.cos(), 40.0 * a.sin(), 0.0]
            })
            .collect();
        let k = 40.0 * 4.0 / 3.0 * (std::f64::consts::FRAC_PI_8).tan();
        let c = [
            [40.0, 0.0, 0.0],
            [40.0, k, 0.0],
            [k, 40.0, 0.0],
            [0.0, 40.0, 0.0],
        ];
        let all: Vec<u32> = (0..pts.len() as u32).collect();
        assert!(split_bent_cubic(&c, &pts, &all, 8.0).is_none());
        // Nor a wide one: 60 degrees of radius 80.
        let pts: Vec<P3> = (0..=168)
            .map(|i| {
                let a = i as f64 / 168.0 * std::f64::consts::FRAC_PI_3;
                [80.0 * a.cos(), 80.0 * a.sin(), 0.0]
            })
            .collect();
        let h = 80.0 * 4.0 / 3.0 * (std::f64::consts::PI / 12.0).tan();
        let (ca, sa) = (60f64.to_radians().cos(), 60f64.to_radians().sin());
        let c = [
            [80.0, 0.0, 0.0],
            [80.0, h, 0.0],
            [80.0 * ca + h * sa, 80.0 * sa - h * ca, 0.0],
            [80.0 * ca, 80.0 * sa, 0.0],
        ];
        let all: Vec<u32> = (0..pts.len() as u32).collect();
        assert!(split_bent_cubic(&c, &pts, &all, 8.0).is_none());
    }

    #[test]
    fn a_short_edge_stage_one_missed_becomes_a_line() {
        // A rectangle 60 x 30 spacings whose short edge at x = 60 has only
        // 15 points, 1.5 apart (too few for stage 1), and no curve; the
        // other three edges have curves ending in two two-curve junctions at
        // (0,0) and (0,30), and free ends at (60,0) and (60,30).
        let mut pts: Vec<P3> = (0..=120)
            .flat_map(|i| [[i as f64 * 0.5, 0.0, 0.0], [i as f64 * 0.5, 30.0, 0.0]])
            .collect();
        pts.extend((1..60).map(|i| [0.0, i as f64 * 0.5, 0.0]));
        pts.extend((0..15).map(|i| [60.0, 4.5 + i as f64 * 1.5, 0.0]));
        let curves = vec![
            straight([0.0, 0.0, 0.0], [60.0, 0.0, 0.0]),
            straight([0.0, 30.0, 0.0], [60.0, 30.0, 0.0]),
            straight([0.0, 0.0, 0.0], [0.0, 30.0, 0.0]),
        ];
        let mut g = Graph::build(curves.clone(), 4.0, 8.0);
        assert!(g.add_missed_runs(&pts, 3.0, 12));
        g.join_free_ends(4.0, 32.0, Some(&KdIndex::new(&pts)));
        let out = finish_default(g, &pts);
        assert_eq!(out.curves.len(), 4, "{:?}", out.curves);
        assert!(out.curves.iter().all(|c| matches!(c, Piece::Line(_))));
        assert_eq!(out.junctions.len(), 4, "{:?}", out.junctions);
        assert_eq!(out.closed_chains(), 1);
        for corner in [[60.0, 0.0, 0.0], [60.0, 30.0, 0.0]] {
            assert!(
                out.junctions
                    .iter()
                    .any(|j| norm(&sub(&j.position, &corner)) < 1.0),
                "{:?}",
                out.junctions
            );
        }
        // Fewer points than asked for: nothing is added.
        let mut g = Graph::build(curves, 4.0, 8.0);
        assert!(!g.add_missed_runs(&pts, 3.0, 16));
    }

    #[test]
    fn scattered_points_add_no_line() {
        // 2,000 points at random in a cube of 40 spacings beside one line,
        // about 3 spacings apart: they link into groups, but none is a
        // straight run.
        use rand::Rng;
        let mut rng = super::super::optim::rng(7, 0, 0);
        let mut pts: Vec<P3> = (0..=80).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        pts.extend((0..2000).map(|_| {
            [
                rng.random_range(0.0..40.0),
                rng.random_range(10.0..50.0),
                rng.random_range(-20.0..20.0),
            ]
        }));
        let mut g = Graph::build(vec![straight([0.0, 0.0, 0.0], [40.0, 0.0, 0.0])], 4.0, 8.0);
        assert!(!g.add_missed_runs(&pts, 3.0, 12));
        assert_eq!(g.curves.len(), 1);
    }

    fn straight(a: P3, b: P3) -> [P3; 4] {
        straight_cubic(&[a, b])
    }

    /// The clean-up's last step with the default settings' values.
    fn finish_default(g: Graph, pts: &[P3]) -> Cleaned {
        g.finish(pts, 3.0, Some(0.05), Some(0.05), Some(0.1), [8.0, 32.0])
    }

    #[test]
    fn support_needs_points_all_along() {
        let pts: Vec<P3> = (0..=40).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
        let tree = KdIndex::new(&pts);
        assert!(supported(&tree, &[0.0, 0.0, 0.0], &[20.0, 0.0, 0.0]));
        // Off to the side by more than the support radius.
        assert!(!supported(&tree, &[0.0, 3.0, 0.0], &[20.0, 3.0, 0.0]));
        // A hole of 8 spacings.
        let holed: Vec<P3> = pts
            .iter()
            .copied()
            .filter(|p| !(6.0..14.0).contains(&p[0]))
            .collect();
        assert!(!supported(
            &KdIndex::new(&holed),
            &[0.0, 0.0, 0.0],
            &[20.0, 0.0, 0.0]
        ));
    }

    #[test]
    fn far_ends_join_only_where_the_points_or_their_lines_lead() {
        // An edge along x stops 20 spacings short of a corner at the origin
        // where two other edges meet; the points run all the way.
        let pts: Vec<P3> = (0..=120)
            .flat_map(|i| {
                let f = i as f64 * 0.5;
                [[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, f]]
            })
            .collect();
        let curves = vec![
            straight([20.0, 0.0, 0.0], [60.0, 0.0, 0.0]),
            straight([0.0, 1.0, 0.0], [0.0, 60.0, 0.0]),
            straight([0.0, 0.0, 1.0], [0.0, 0.0, 60.0]),
        ];
        let mut g = Graph::build(curves.clone(), 4.0, 8.0);
        assert_eq!(g.at[0], [None, None], "beyond the plain reach");
        g.join_free_ends(4.0, 32.0, Some(&KdIndex::new(&pts)));
        let ji = g.at[0][0].expect("joined");
        let j = g.junctions[ji].as_ref().unwrap();
        assert_eq!(j.ends.len(), 3);
        assert!(norm(&j.position) < 0.5, "{:?}", j.position);
        // Without the points along the gap, and with the edge's line passing
        // 5 spacings beside the corner, it stays free.
        let pts: Vec<P3> = pts
            .into_iter()
            .filter(|p| !(p[0] > 1.0 && p[0] < 20.0))
            .collect();
        let mut curves = curves;
        curves[0] = straight([20.0, 5.0, 0.0], [60.0, 5.0, 0.0]);
        let mut g = Graph::build(curves, 4.0, 8.0);
        g.join_free_ends(4.0, 32.0, Some(&KdIndex::new(&pts)));
        assert_eq!(g.at[0], [None, None]);
    }

    #[test]
    fn close_junctions_become_one() {
        // Four edges of a pyramid's apex, joined in two pairs 2 spacings apart.
        let curves = vec![
            straight([30.0, 0.0, -30.0], [0.0, 0.0, 0.0]),
            straight([-30.0, 0.0, -30.0], [0.0, 0.0, 0.0]),
            straight([0.0, 30.0, -30.0], [0.0, 2.0, 0.0]),
            straight([0.0, -30.0, -30.0], [0.0, 2.0, 0.0]),
        ];
        let mut g = Graph::build(curves, 1.0, 0.0);
        assert_eq!(g.junctions.iter().flatten().count(), 2);
        g.merge_close_junctions(4.0);
        let live: Vec<&JunctionOut> = g.junctions.iter().flatten().collect();
        assert_eq!(live.len(), 1);
        assert_eq!(live[0].ends.len(), 4);
        for c in 0..4 {
            assert_eq!(g.at[c][1], g.at[0][1]);
        }
    }

    /// Points every half spacing along x from 0 to 100, and a curve from
    /// (0,0,0) to (100,0,0) that bows 22.5 spacings off them in the middle
    /// (its refinement could not pull it in: both ends are held).
    fn bowed() -> (Vec<P3>, [P3; 4]) {
        let pts: Vec<P3> = (0..=200).map(|i| [0.5 * i as f64, 0.0, 0.0]).collect();
        let c = [
            [0.0, 0.0, 0.0],
            [33.0, 30.0, 0.0],
            [66.0, 30.0, 0.0],
            [100.0, 0.0, 0.0],
        ];
        (pts, c)
    }

    #[test]
    fn a_curve_is_cut_where_it_strays_from_the_points() {
        let (pts, c) = bowed();
        let tree = KdIndex::new(&pts);
        let keep = excursion_cuts(&c, &tree, [false; 2]).expect("the bow is cut");
        assert_eq!(keep.len(), 2, "{keep:?}");
        assert_eq!(keep[0].0, 0.0);
        assert_eq!(keep[1].1, 1.0);
        for &(t0, t1) in &keep {
            let part = sub_cubic(&c, t0, t1);
            // Every kept sample lies near the points (the kept ranges end at
            // the last supported dense sample, half a spacing apart).
            for p in dense(&part) {
                let d = tree.nearest(&p).unwrap().1.sqrt();
                assert!(d <= EXCURSION_NEAR + 0.6, "{p:?} at {d}");
            }
        }
        // The samples between the kept ranges hold the far point.
        let gap = sub_cubic(&c, keep[0].1, keep[1].0);
        let far = dense(&gap)
            .iter()
            .map(|p| tree.nearest(p).unwrap().1.sqrt())
            .fold(0.0, f64::max);
        assert!(far > 20.0, "{far}");
        // A bow of 5 spacings (under EXCURSION_FAR) stays whole.
        let low = [c[0], [33.0, 6.6, 0.0], [66.0, 6.6, 0.0], c[3]];
        assert_eq!(excursion_cuts(&low, &tree, [false; 2]), None);
    }

    #[test]
    fn a_free_end_that_hooks_off_the_points_is_cut_back() {
        // Points along x from 0 to 60; the curve follows them and hooks 6
        // spacings off at its end (under EXCURSION_FAR).
        let pts: Vec<P3> = (0..=120).map(|i| [0.5 * i as f64, 0.0, 0.0]).collect();
        let tree = KdIndex::new(&pts);
        let c = [
            [0.0, 0.0, 0.0],
            [30.0, 0.0, 0.0],
            [58.0, 0.0, 0.0],
            [60.0, 6.0, 0.0],
        ];
        assert_eq!(excursion_cuts(&c, &tree, [true, false]), None);
        let keep = excursion_cuts(&c, &tree, [false, true]).expect("the hook is cut");
        assert_eq!(keep.len(), 1);
        assert_eq!(keep[0].0, 0.0);
        assert!(keep[0].1 < 1.0);
        let end = sub_cubic(&c, keep[0].0, keep[0].1)[3];
        assert!(end[1] <= EXCURSION_NEAR + 0.6, "{end:?}");
    }

    #[test]
    fn a_hooked_free_end_of_a_straight_run_is_straightened() {
        // A line's points from x = 0 to 60; the curve's free end bends 2.5
        // spacings off them (not enough to cut), its start is held by a
        // junction with a second curve.
        let mut pts: Vec<P3> = (0..=120).map(|i| [0.5 * i as f64, 0.0, 0.0]).collect();
        pts.extend((1..=60).map(|i| [0.0, 0.5 * i as f64, 0.0]));
        let hooked = [
            [0.0, 0.0, 0.0],
            [25.0, 0.0, 0.0],
            [50.0, 0.0, 0.0],
            [58.0, 2.5, 0.0],
        ];
        let other = straight([0.0, 0.0, 0.0], [0.0, 30.0, 0.0]);
        let mut g = Graph::build(vec![hooked, other], 4.0, 4.0);
        let owned = g.assign(&pts, 3.0);
        g.straighten_free_ends(&pts, &owned, 0.05);
        let c = g.curves[0].unwrap();
        assert_eq!(c[0], [0.0, 0.0, 0.0]);
        assert!(
            (c[3][0] - 58.0).abs() < 2.5 && c[3][1].abs() < 1e-9,
            "{c:?}"
        );
        assert_eq!(g.curves[1], Some(other));
        // A flat arc's points follow a line too, but the line explains them
        // worse: the arc stays.
        let arc: Vec<P3> = (0..=120)
            .map(|i| {
                let x = 0.5 * i as f64;
                [x, 1.5 * (1.0 - ((x - 30.0) / 30.0).powi(2)), 0.0]
            })
            .collect();
        let bent = [
            [0.0, 0.0, 0.0],
            [20.0, 2.0, 0.0],
            [40.0, 2.0, 0.0],
            [62.0, -2.0, 0.0],
        ];
        let mut g = Graph::build(vec![bent, other], 4.0, 4.0);
        let mut both = arc.clone();
        both.extend_from_slice(&pts[121..]);
        let owned = g.assign(&both, 3.0);
        g.straighten_free_ends(&both, &owned, 0.05);
        assert_eq!(g.curves[0], Some(bent));
    }

    #[test]
    fn cut_parts_keep_the_curves_junctions_and_short_parts_go() {
        let (mut pts, c) = bowed();
        // A line leaving the bowed curve's end, so that end is a junction.
        pts.extend((1..=80).map(|i| [100.0, 0.5 * i as f64, 0.0]));
        let line = straight([100.0, 0.0, 0.0], [100.0, 40.0, 0.0]);
        let mut g = Graph::build(vec![c, line], 4.0, 8.0);
        let ji = g.at[0][1].expect("the curves meet at (100,0,0)");
        assert_eq!(g.at[1][0], Some(ji));
        assert_eq!(g.at[0][0], None);
        let (start, end) = (g.curves[0].unwrap()[0], g.curves[0].unwrap()[3]);
        let tree = KdIndex::new(&pts);
        g.cut_excursions(&tree, 3.0);
        let live: Vec<usize> = (0..g.curves.len())
            .filter(|&i| g.curves[i].is_some())
            .collect();
        assert_eq!(live.len(), 3, "two parts and the line");
        // The first part keeps the curve's free start and gets a free end;
        // the last part starts free and ends in the old junction.
        let first = g.curves[0].unwrap();
        assert_eq!(first[0], start);
        assert_eq!(g.at[0], [None, None]);
        let last = *live.iter().find(|&&i| i >= 2).unwrap();
        assert_eq!(g.curves[last].unwrap()[3], end);
        assert_eq!(g.at[last], [None, Some(ji)]);
        let ends = &g.junctions[ji].as_ref().unwrap().ends;
        assert!(
            ends.contains(&(last, true)) && ends.contains(&(1, false)),
            "{ends:?}"
        );
        assert!(!ends.contains(&(0, true)));
        // With every part too short to keep, the curve goes and leaves the
        // junction.
        let mut g = Graph::build(vec![c, line], 4.0, 8.0);
        g.cut_excursions(&tree, 1000.0);
        assert!(g.curves[0].is_none());
        let ends = &g.junctions[ji].as_ref().unwrap().ends;
        assert_eq!(ends, &vec![(1, false)]);
    }
}
