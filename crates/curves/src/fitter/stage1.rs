//! Stage 1: fit and drop lines, one at a time.

use rand::Rng;
use rayon::prelude::*;

use super::cleanup::supported_within;
use super::geom::{Moments, add, lerp, norm, scale, seg_dist2};
use super::index::{Grid, KdIndex, P3, dot, sub};
use super::optim::{Adam, Bundle, ChamferSpec, Layout, Targets, Work, chamfer_gradient, mix, rng};
use super::{FitProgress, LineInit, Stage1Config};

/// The kept lines and how the stage went.
pub(crate) struct Stage1Result {
    pub lines: Vec<[P3; 2]>,
    pub rounds: usize,
}

/// Runs stage 1 on `points` (normalised frame).
pub(crate) fn run(
    points: &[P3],
    cfg: &Stage1Config,
    seed: u64,
    progress: &mut dyn FnMut(FitProgress),
) -> Stage1Result {
    match &cfg.init {
        LineInit::Centroid => run_centroid(points, cfg, seed, progress),
        LineInit::Ransac { .. } => run_ransac(points, cfg, seed, progress),
    }
}

/// The original: each line starts as a point at the centroid of the
/// remaining points and is optimised by Adam on the chamfer loss.
fn run_centroid(
    points: &[P3],
    cfg: &Stage1Config,
    seed: u64,
    progress: &mut dyn FnMut(FitProgress),
) -> Stage1Result {
    let mut remaining: Vec<P3> = points.to_vec();
    let mut lines = Vec::new();
    let mut rounds = 0;
    let mut work = Work::default();
    let layout = Layout::new(&[cfg.samples], cfg.copies);
    let spec = ChamferSpec {
        gamma: cfg.gamma,
        sigma: cfg.noise_sigma,
        truncate: None,
    };
    while rounds < cfg.max_rounds && remaining.len() >= cfg.stop_below.max(1) {
        let mut m = Moments::default();
        remaining.iter().for_each(|p| m.add(p));
        let c = m.mean();
        let targets = Targets::new(remaining);
        let mut bundle = Bundle::new();
        bundle.push(&[c, c]);
        optimise_line(
            &mut bundle,
            &layout,
            &targets,
            &spec,
            cfg,
            seed,
            rounds,
            &mut work,
        );
        remaining = targets.points;
        let line = [bundle.ctrl[0], bundle.ctrl[1]];
        let removed = delete_near_samples(&mut remaining, &line, cfg.samples, cfg.delete_radius);
        rounds += 1;
        if removed > cfg.min_support {
            lines.push(line);
        }
        progress(FitProgress::Stage1 {
            round: rounds,
            lines: lines.len(),
            remaining: remaining.len(),
        });
    }
    Stage1Result { lines, rounds }
}

#[allow(clippy::too_many_arguments)]
fn optimise_line(
    bundle: &mut Bundle,
    layout: &Layout,
    targets: &Targets,
    spec: &ChamferSpec,
    cfg: &Stage1Config,
    seed: u64,
    round: usize,
    work: &mut Work,
) {
    let mut adam = Adam::new(bundle.ctrl.len());
    let mut grad = vec![[0.0; 3]; bundle.ctrl.len()];
    for step in 0..cfg.steps {
        let noise = mix(seed, 1 + round as u64, step as u64);
        chamfer_gradient(bundle, layout, targets, spec, noise, work, &mut grad);
        adam.step(&mut bundle.ctrl, &grad, cfg.lr);
    }
}

/// Removes the points within `radius` of the line's `n` uniform samples
/// (the original's deletion rule); returns how many went.
fn delete_near_samples(remaining: &mut Vec<P3>, line: &[P3; 2], n: usize, radius: f64) -> usize {
    let samples: Vec<P3> = (0..n.max(2))
        .map(|k| lerp(&line[0], &line[1], k as f64 / (n.max(2) - 1) as f64))
        .collect();
    let tree = KdIndex::new(&samples);
    let r2 = radius * radius;
    let keep: Vec<bool> = remaining
        .par_iter()
        .map(|p| tree.nearest(p).is_none_or(|(_, d2)| d2 > r2))
        .collect();
    let before = remaining.len();
    let mut it = keep.iter();
    remaining.retain(|_| *it.next().unwrap_or(&true));
    before - remaining.len()
}

/// A candidate line of the data-driven initialisation.
struct Candidate {
    line: [P3; 2],
    support: usize,
}

/// Data-driven initialisation: in each round, PCA lines are grown from a few
/// random seeds among the remaining points and the best supported one is
/// kept (then optionally polished by Adam against the points around it).
fn run_ransac(
    points: &[P3],
    cfg: &Stage1Config,
    seed: u64,
    progress: &mut dyn FnMut(FitProgress),
) -> Stage1Result {
    let LineInit::Ransac {
        candidates,
        seed_radius,
        inlier_distance,
        max_gap,
        min_seed_neighbours,
        max_failures,
        min_core,
    } = cfg.init
    else {
        return Stage1Result {
            lines: Vec::new(),
            rounds: 0,
        };
    };
    let grid = Grid::new(points, seed_radius);
    // Seeds come from points on curves, not from isolated outliers.
    let dense: Vec<bool> = points
        .par_iter()
        .map(|p| {
            let mut n = 0usize;
            grid.for_each_within(points, p, seed_radius, |_, _| n += 1);
            n > min_seed_neighbours
        })
        .collect();
    let mut alive = vec![true; points.len()];
    let mut n_alive = points.len();
    let mut lines = Vec::new();
    // Each line's median distance from the points it took.
    let mut spreads = Vec::new();
    let mut rounds = 0;
    let mut failures = 0;
    let mut work = Work::default();
    let mut seeds = Vec::new();
    while rounds < cfg.max_rounds && n_alive >= cfg.stop_below.max(1) {
        rounds += 1;
        let pool: Vec<usize> = (0..points.len())
            .filter(|&i| alive[i] && dense[i])
            .collect();
        if pool.is_empty() {
            break;
        }
        let mut r = rng(seed, 2, rounds as u64);
        seeds.clear();
        for _ in 0..candidates.max(1) {
            seeds.push(pool[r.random_range(0..pool.len())]);
        }
        let best = seeds
            .par_iter()
            .map(|&s| {
                grow_line(
                    points,
                    &alive,
                    &grid,
                    s,
                    seed_radius,
                    inlier_distance,
                    max_gap,
                    min_core,
                )
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .fold(None::<Candidate>, |b, c| match b {
                Some(b) if b.support >= c.support => Some(b),
                _ => Some(c),
            });
        let Some(best) = best.filter(|c| c.support > cfg.min_support) else {
            failures += 1;
            if failures >= max_failures.max(1) {
                break;
            }
            continue;
        };
        failures = 0;
        let mut line = best.line;
        if cfg.steps > 0 {
            line = polish(points, &alive, line, cfg, seed, rounds, &mut work);
        }
        let r2 = cfg.delete_radius * cfg.delete_radius;
        let mut off = Vec::new();
        for (p, a) in points.iter().zip(alive.iter_mut()) {
            if *a {
                let d2 = seg_dist2(p, &line[0], &line[1]);
                if d2 <= r2 {
                    *a = false;
                    off.push(d2);
                }
            }
        }
        let removed = off.len();
        n_alive -= removed;
        if removed > cfg.min_support {
            let mid = removed / 2;
            let median = off.select_nth_unstable_by(mid, f64::total_cmp).1.sqrt();
            lines.push(line);
            spreads.push(median);
        }
        progress(FitProgress::Stage1 {
            round: rounds,
            lines: lines.len(),
            remaining: n_alive,
        });
    }
    let lines = merge_collinear(lines, spreads, points, max_gap);
    Stage1Result { lines, rounds }
}

/// Largest angle (degrees) between two stage-1 lines that [`merge_collinear`] joins.
const COLLINEAR_ANGLE: f64 = 5.0;
/// Farthest (spacings) an end of either line may lie off the joined line.
const COLLINEAR_OFF: f64 = 1.5;
/// Longest gap (spacings) between the facing ends of two lines that join.
const COLLINEAR_GAP: f64 = 8.0;
/// Largest median distance (spacings) of a line's points from it for the
/// line to join another: only crisp lines join, whose ends are placed well
/// (a voxel grid's points lie within a quarter spacing of their line; where
/// they scatter by more than a spacing, a line's end says little about where
/// the edge goes on).
const COLLINEAR_SPREAD: f64 = 1.0;
/// Points within this (spacings) of a probe along the gap count for it.
const COLLINEAR_PROBE: f64 = 2.0;

/// Collinear pieces of one straight edge become one line: two lines within
/// [`COLLINEAR_ANGLE`] of each other, one beyond the other's end by at most
/// [`COLLINEAR_GAP`], their facing ends within [`COLLINEAR_OFF`] of the line
/// through their far ends, where the points run along the gap with holes
/// of at most `max_gap` (the growth stopped at a slightly longer hole).
/// Otherwise each piece's free end hangs in the gap, where stage 2 lets
/// whatever points lie nearest, however far, pull it off the edge.
fn merge_collinear(
    mut lines: Vec<[P3; 2]>,
    mut spreads: Vec<f64>,
    points: &[P3],
    max_gap: f64,
) -> Vec<[P3; 2]> {
    if lines.len() < 2 {
        return lines;
    }
    let tree = KdIndex::new(points);
    let cos = COLLINEAR_ANGLE.to_radians().cos();
    'again: loop {
        for a in 0..lines.len() {
            if spreads[a] > COLLINEAR_SPREAD {
                continue;
            }
            for b in a + 1..lines.len() {
                if spreads[b] > COLLINEAR_SPREAD {
                    continue;
                }
                if let Some(m) = join(&lines[a], &lines[b], &tree, cos, max_gap) {
                    lines[a] = m;
                    spreads[a] = spreads[a].max(spreads[b]);
                    lines.remove(b);
                    spreads.remove(b);
                    continue 'again;
                }
            }
        }
        return lines;
    }
}

/// The line through the far ends of `a` and `b`, if they join (see
/// [`merge_collinear`]).
fn join(a: &[P3; 2], b: &[P3; 2], tree: &KdIndex, cos: f64, max_gap: f64) -> Option<[P3; 2]> {
    let da = sub(&a[1], &a[0]);
    let la = norm(&da);
    if !(la > 0.0) {
        return None;
    }
    let u = scale(&da, 1.0 / la);
    let db = sub(&b[1], &b[0]);
    let lb = norm(&db);
    if !(lb > 0.0) || (dot(&db, &u) / lb).abs() < cos {
        return None;
    }
    // b along a's direction.
    let b = if dot(&db, &u) < 0.0 { [b[1], b[0]] } else { *b };
    let t = |p: &P3| dot(&sub(p, &a[0]), &u);
    // Which side b lies on; the facing ends and the gap between them.
    let (first, second) = if t(&b[0]) >= la {
        (*a, b)
    } else if t(&b[1]) <= 0.0 {
        (b, *a)
    } else {
        return None;
    };
    let gap = dot(&sub(&second[0], &first[1]), &u);
    if !(0.0..=COLLINEAR_GAP).contains(&gap) {
        return None;
    }
    let merged = [first[0], second[1]];
    let off2 = COLLINEAR_OFF * COLLINEAR_OFF;
    if [first[1], second[0]]
        .iter()
        .any(|p| seg_dist2(p, &merged[0], &merged[1]) > off2)
    {
        return None;
    }
    // The points run along the gap.
    supported_within(tree, &first[1], &second[0], COLLINEAR_PROBE, max_gap).then_some(merged)
}

/// Adam on the chamfer loss against the remaining points near the line
/// (a global target set would drag the line towards other edges).
fn polish(
    points: &[P3],
    alive: &[bool],
    line: [P3; 2],
    cfg: &Stage1Config,
    seed: u64,
    round: usize,
    work: &mut Work,
) -> [P3; 2] {
    let r2 = (2.0 * cfg.delete_radius).powi(2);
    let local: Vec<P3> = points
        .iter()
        .zip(alive)
        .filter(|(p, a)| **a && seg_dist2(p, &line[0], &line[1]) <= r2)
        .map(|(p, _)| *p)
        .collect();
    if local.len() < 2 {
        return line;
    }
    let targets = Targets::new(local);
    let mut bundle = Bundle::new();
    bundle.push(&line);
    let layout = Layout::new(&[cfg.samples], cfg.copies);
    let spec = ChamferSpec {
        gamma: cfg.gamma,
        sigma: cfg.noise_sigma,
        truncate: None,
    };
    optimise_line(
        &mut bundle,
        &layout,
        &targets,
        &spec,
        cfg,
        seed,
        round,
        work,
    );
    [bundle.ctrl[0], bundle.ctrl[1]]
}

/// Grows a line from seed point `s`: the PCA direction of its
/// neighbourhood, then alternately (a) the run of points within
/// `inlier_distance` of the line that is contiguous (gaps <= `max_gap`) with
/// the seed and (b) the PCA line of that run.
#[allow(clippy::too_many_arguments)]
fn grow_line(
    points: &[P3],
    alive: &[bool],
    grid: &Grid,
    s: usize,
    seed_radius: f64,
    inlier_distance: f64,
    max_gap: f64,
    min_core: f64,
) -> Option<Candidate> {
    let mut m = Moments::default();
    grid.for_each_within(points, &points[s], seed_radius, |i, _| {
        if alive[i] {
            m.add(&points[i]);
        }
    });
    let (mut mean, mut dir, _) = m.pca()?;
    let r2 = inlier_distance * inlier_distance;
    let mut proj: Vec<(f64, usize)> = Vec::new();
    let mut best: Option<Candidate> = None;
    for _ in 0..4 {
        proj.clear();
        for (i, p) in points.iter().enumerate() {
            if !alive[i] {
                continue;
            }
            let v = sub(p, &mean);
            let t = dot(&v, &dir);
            if dot(&v, &v) - t * t <= r2 {
                proj.push((t, i));
            }
        }
        if proj.len() < 2 {
            return best;
        }
        proj.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        // The run of projections around the seed's.
        let t0 = dot(&sub(&points[s], &mean), &dir);
        let mut k = proj.partition_point(|x| x.0 < t0).min(proj.len() - 1);
        if k > 0 && (proj[k - 1].0 - t0).abs() < (proj[k].0 - t0).abs() {
            k -= 1;
        }
        let (mut a, mut b) = (k, k);
        while a > 0 && proj[a].0 - proj[a - 1].0 <= max_gap {
            a -= 1;
        }
        while b + 1 < proj.len() && proj[b + 1].0 - proj[b].0 <= max_gap {
            b += 1;
        }
        let mut run = Moments::default();
        for x in &proj[a..=b] {
            run.add(&points[x.1]);
        }
        let line = [
            add(&mean, &scale(&dir, proj[a].0)),
            add(&mean, &scale(&dir, proj[b].0)),
        ];
        // Points filling the whole search cylinder evenly are scatter, not
        // an edge: only a quarter of them lie within half its radius, while
        // the tube around an edge is concentrated near its axis.
        let core = proj[a..=b]
            .iter()
            .filter(|x| {
                let v = sub(&points[x.1], &mean);
                let t = dot(&v, &dir);
                4.0 * (dot(&v, &v) - t * t) <= r2
            })
            .count();
        best = (core as f64 >= min_core * (b + 1 - a) as f64).then_some(Candidate {
            line,
            support: b + 1 - a,
        });
        match run.pca() {
            Some((m2, d2, _)) => {
                mean = m2;
                dir = d2;
            }
            None => break,
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points one spacing apart along x from 0 to 100 at height `y`,
    /// except in `hole`.
    fn row(y: f64, hole: (f64, f64)) -> Vec<P3> {
        (0..=100)
            .map(f64::from)
            .filter(|&x| x <= hole.0 || x >= hole.1)
            .map(|x| [x, y, 0.0])
            .collect()
    }

    /// Spreads of `n` crisp lines (points on a voxel grid).
    fn crisp(n: usize) -> Vec<f64> {
        vec![0.3; n]
    }

    #[test]
    fn pieces_of_one_straight_edge_become_one_line() {
        // The growth stopped at a hole of 5 spacings (over its 3); the points
        // run on along the gap of 6 between the pieces.
        let pts = row(0.0, (40.0, 45.0));
        let lines = vec![
            [[0.0, 0.0, 0.0], [39.0, 0.2, 0.0]],
            [[45.0, 0.3, 0.0], [100.0, 0.0, 0.0]],
        ];
        assert_eq!(
            merge_collinear(lines, crisp(2), &pts, 3.0),
            vec![[[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]]]
        );
        // Either order, either direction.
        let lines = vec![
            [[100.0, 0.0, 0.0], [45.0, 0.3, 0.0]],
            [[0.0, 0.0, 0.0], [39.0, 0.2, 0.0]],
        ];
        assert_eq!(merge_collinear(lines, crisp(2), &pts, 3.0).len(), 1);
    }

    #[test]
    fn lines_apart_beside_or_across_a_hole_stay_two() {
        let pts = row(0.0, (40.0, 45.0));
        // A gap longer than the reach.
        let far = vec![
            [[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]],
            [[45.0, 0.0, 0.0], [100.0, 0.0, 0.0]],
        ];
        assert_eq!(merge_collinear(far.clone(), crisp(2), &pts, 3.0), far);
        // Parallel edges three spacings apart, overlapping or not.
        let mut both = pts.clone();
        both.extend(row(3.0, (-1.0, -1.0)));
        let side = vec![
            [[0.0, 0.0, 0.0], [40.0, 0.0, 0.0]],
            [[44.0, 3.0, 0.0], [100.0, 3.0, 0.0]],
        ];
        assert_eq!(merge_collinear(side.clone(), crisp(2), &both, 3.0), side);
        // A gap of 7 with no points in it: two edges in a row.
        let holed = row(0.0, (39.5, 46.5));
        let gap = vec![
            [[0.0, 0.0, 0.0], [39.0, 0.0, 0.0]],
            [[46.0, 0.0, 0.0], [100.0, 0.0, 0.0]],
        ];
        assert_eq!(merge_collinear(gap.clone(), crisp(2), &holed, 3.0), gap);
        // Turned by more than the angle.
        let bent = vec![
            [[0.0, 0.0, 0.0], [40.0, 0.0, 0.0]],
            [[44.0, 0.0, 0.0], [100.0, 8.0, 0.0]],
        ];
        assert_eq!(merge_collinear(bent.clone(), crisp(2), &pts, 3.0), bent);
    }

    #[test]
    fn noisy_lines_do_not_join() {
        // The same two pieces as above, but one of them took points spread
        // more than a spacing about it: where its end lies is not known well
        // enough to join it.
        let pts = row(0.0, (40.0, 45.0));
        let lines = vec![
            [[0.0, 0.0, 0.0], [39.0, 0.2, 0.0]],
            [[45.0, 0.3, 0.0], [100.0, 0.0, 0.0]],
        ];
        assert_eq!(
            merge_collinear(lines.clone(), vec![0.3, 1.2], &pts, 3.0),
            lines
        );
        assert_eq!(
            merge_collinear(lines.clone(), vec![1.2, 0.3], &pts, 3.0),
            lines
        );
    }
}
