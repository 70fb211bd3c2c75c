//! Stage 1: fit and drop lines, one at a time.

use rand::Rng;
use rayon::prelude::*;

use super::geom::{Moments, add, lerp, scale, seg_dist2};
use super::index::{Grid, KdIndex, P3, dist2, dot, sub};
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
        LineInit::Trace { .. } => run_trace(points, cfg, seed, progress),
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
        max_spread,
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
                    max_spread,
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
        let mut removed = 0;
        for (p, a) in points.iter().zip(alive.iter_mut()) {
            if *a && seg_dist2(p, &line[0], &line[1]) <= r2 {
                *a = false;
                removed += 1;
            }
        }
        n_alive -= removed;
        if removed > cfg.min_support {
            lines.push(line);
        }
        progress(FitProgress::Stage1 {
            round: rounds,
            lines: lines.len(),
            remaining: n_alive,
        });
    }
    Stage1Result { lines, rounds }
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
    max_spread: f64,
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
        // Points filling the whole search cylinder are scatter, not an edge
        // (a tube is narrower than the cylinder).
        let spread = proj[a..=b]
            .iter()
            .map(|x| {
                let v = sub(&points[x.1], &mean);
                let t = dot(&v, &dir);
                dot(&v, &v) - t * t
            })
            .sum::<f64>()
            / (b + 1 - a) as f64;
        best = (spread <= (max_spread * inlier_distance).powi(2)).then_some(Candidate {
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

/// Traced initialisation: see [`LineInit::Trace`].
fn run_trace(
    points: &[P3],
    cfg: &Stage1Config,
    seed: u64,
    progress: &mut dyn FnMut(FitProgress),
) -> Stage1Result {
    let LineInit::Trace {
        radius,
        step,
        max_turn,
        split_tolerance,
        min_seed_neighbours,
    } = cfg.init
    else {
        return Stage1Result {
            lines: Vec::new(),
            rounds: 0,
        };
    };
    let grid = Grid::new(points, radius);
    // Seeds in order of how line-like their neighbourhood is (mid-edge
    // points first, junction blobs and outliers last or never).
    let score: Vec<f64> = points
        .par_iter()
        .map(|p| {
            let mut m = Moments::default();
            grid.for_each_within(points, p, radius, |i, _| m.add(&points[i]));
            match m.pca() {
                Some((_, _, ev)) if m.count() > min_seed_neighbours && ev[0] > 0.0 => {
                    (ev[0] - ev[1]) / ev[0]
                }
                _ => -1.0,
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..points.len()).filter(|&i| score[i] >= 0.0).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
    let tracer = Tracer {
        points,
        grid: &grid,
        radius,
        step,
        cos_turn: max_turn.to_radians().cos(),
    };
    let mut alive = vec![true; points.len()];
    let mut n_alive = points.len();
    let mut lines = Vec::new();
    let mut rounds = 0;
    let mut cursor = 0;
    let mut work = Work::default();
    while rounds < cfg.max_rounds && n_alive >= cfg.stop_below.max(1) {
        while cursor < order.len() && !alive[order[cursor]] {
            cursor += 1;
        }
        let Some(&s) = order.get(cursor) else { break };
        rounds += 1;
        let path = tracer.trace(&alive, s);
        let mut new_lines = douglas_peucker(&path, split_tolerance);
        if cfg.steps > 0 {
            for (k, l) in new_lines.iter_mut().enumerate() {
                *l = polish(points, &alive, *l, cfg, seed, rounds * 1000 + k, &mut work);
            }
        }
        // Delete along the path (and the seed, so that progress is certain).
        let r2 = cfg.delete_radius * cfg.delete_radius;
        let mut removed = 0;
        let mut kill = |i: usize, alive: &mut [bool]| {
            if alive[i] {
                alive[i] = false;
                removed += 1;
            }
        };
        kill(s, &mut alive);
        let mut hits = Vec::new();
        for w in path.windows(2).chain(std::iter::once(&path[..1])) {
            let (a, b) = (w[0], *w.last().unwrap_or(&w[0]));
            let mid = lerp(&a, &b, 0.5);
            let reach = cfg.delete_radius + 0.5 * dot(&sub(&b, &a), &sub(&b, &a)).sqrt();
            hits.clear();
            grid.for_each_within(points, &mid, reach, |i, _| {
                if alive[i] && seg_dist2(&points[i], &a, &b) <= r2 {
                    hits.push(i);
                }
            });
            for &i in &hits {
                kill(i, &mut alive);
            }
        }
        n_alive -= removed;
        if removed > cfg.min_support {
            lines.extend(new_lines);
        }
        progress(FitProgress::Stage1 {
            round: rounds,
            lines: lines.len(),
            remaining: n_alive,
        });
    }
    Stage1Result { lines, rounds }
}

/// Follows the centreline of a tube of points.
struct Tracer<'a> {
    points: &'a [P3],
    grid: &'a Grid,
    radius: f64,
    step: f64,
    cos_turn: f64,
}

impl Tracer<'_> {
    /// The path through seed `s`, both ways.
    fn trace(&self, alive: &[bool], s: usize) -> Vec<P3> {
        let Some((c0, d0)) = self.local_line(alive, &self.points[s]) else {
            return vec![self.points[s]];
        };
        let fwd = self.walk(alive, c0, d0, None);
        let closed = fwd
            .last()
            .is_some_and(|p| dist2(p, &c0) <= self.step * self.step * 1.01);
        let mut path: Vec<P3> = if closed {
            Vec::new()
        } else {
            let mut back = self.walk(alive, c0, scale(&d0, -1.0), fwd.last().copied());
            back.reverse();
            back
        };
        path.push(c0);
        path.extend(fwd);
        path
    }

    /// Mean and principal direction of the live points within `radius`.
    fn local_line(&self, alive: &[bool], q: &P3) -> Option<(P3, P3)> {
        let mut m = Moments::default();
        self.grid
            .for_each_within(self.points, q, self.radius, |i, _| {
                if alive[i] {
                    m.add(&self.points[i]);
                }
            });
        if m.count() < 3 {
            return None;
        }
        m.pca().map(|(c, d, _)| (c, d))
    }

    /// Steps from `c` along `d` while live points continue the path; a loop
    /// back to the start ends it at the start.
    fn walk(&self, alive: &[bool], start: P3, d: P3, stop_at: Option<P3>) -> Vec<P3> {
        let mut out = Vec::new();
        let (mut c, mut d) = (start, d);
        let max_steps = 100_000;
        let mut travelled = 0.0;
        for _ in 0..max_steps {
            let q = add(&c, &scale(&d, self.step));
            // Centroid of the cross-section of the tube at q.
            let mut m = Moments::default();
            let half = self.step.max(1.0);
            self.grid
                .for_each_within(self.points, &q, self.radius, |i, _| {
                    if alive[i] && dot(&sub(&self.points[i], &q), &d).abs() <= half {
                        m.add(&self.points[i]);
                    }
                });
            if m.count() < 2 {
                break;
            }
            let next = m.mean();
            let Some(dn) = self.local_line(alive, &next).map(|(_, dn)| {
                if dot(&dn, &d) < 0.0 {
                    scale(&dn, -1.0)
                } else {
                    dn
                }
            }) else {
                break;
            };
            let moved = sub(&next, &c);
            let len = dot(&moved, &moved).sqrt();
            if len < 0.25 * self.step
                || dot(&moved, &d) < self.cos_turn * len
                || dot(&dn, &d) < self.cos_turn
            {
                break;
            }
            travelled += len;
            // Back at the start (a loop) or at the other half's end.
            if travelled > 4.0 * self.radius && dist2(&next, &start) <= self.step * self.step {
                out.push(start);
                break;
            }
            if let Some(e) = stop_at
                && dist2(&next, &e) <= self.step * self.step
            {
                break;
            }
            out.push(next);
            c = next;
            d = dn;
        }
        out
    }
}

/// Douglas-Peucker: the fewest vertices of `path` such that every path
/// point is within `tol` of the resulting lines.
fn douglas_peucker(path: &[P3], tol: f64) -> Vec<[P3; 2]> {
    if path.len() < 2 {
        return Vec::new();
    }
    let mut keep = vec![false; path.len()];
    keep[0] = true;
    keep[path.len() - 1] = true;
    let mut stack = vec![(0usize, path.len() - 1)];
    let t2 = tol * tol;
    while let Some((a, b)) = stack.pop() {
        let mut best = (0.0, a);
        for k in a + 1..b {
            let d = seg_dist2(&path[k], &path[a], &path[b]);
            if d > best.0 {
                best = (d, k);
            }
        }
        if best.0 > t2 {
            keep[best.1] = true;
            stack.push((a, best.1));
            stack.push((best.1, b));
        }
    }
    let v: Vec<P3> = path
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    v.windows(2)
        .filter(|w| dist2(&w[0], &w[1]) > 0.0)
        .map(|w| [w[0], w[1]])
        .collect()
}
