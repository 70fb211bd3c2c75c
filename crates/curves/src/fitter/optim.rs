//! The optimisation core shared by both stages: curves as Bezier control
//! points, their noisy samples, the chamfer loss and its hand-written
//! gradient, the endpoint attraction term and Adam.
//!
//! Everything here is in the fitter's normalised frame, where one unit is one
//! point spacing, so every constant of the original method (given there in
//! voxels of a grid whose spacing is one voxel) applies unchanged.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

use std::sync::OnceLock;

use super::index::{KdIndex, MovingGrid, Near, P3, ShellGrid, bounds, dot, sub};
use crate::bernstein;

/// SplitMix64 finaliser: decorrelates derived seeds (seed, stage, step, chunk).
pub(crate) fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seeded generator for one derived stream.
pub(crate) fn rng(seed: u64, a: u64, b: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(mix(seed, a, b))
}

/// Fills `out` with standard normal values (Marsaglia's polar method; two
/// values per accepted pair).
pub(crate) fn fill_normals(rng: &mut impl Rng, out: &mut [f64]) {
    let mut i = 0;
    while i < out.len() {
        let u: f64 = rng.random::<f64>() * 2.0 - 1.0;
        let v: f64 = rng.random::<f64>() * 2.0 - 1.0;
        let s = u * u + v * v;
        if s >= 1.0 || s == 0.0 {
            continue;
        }
        let f = (-2.0 * s.ln() / s).sqrt();
        out[i] = u * f;
        if i + 1 < out.len() {
            out[i + 1] = v * f;
        }
        i += 2;
    }
}

/// The curves being optimised: lines (2 control points) or cubics (4),
/// stored flat.
#[derive(Debug, Clone, Default)]
pub(crate) struct Bundle {
    /// All control points, curve after curve.
    pub ctrl: Vec<P3>,
    /// `first[i]..first[i + 1]` are curve i's control points.
    pub first: Vec<usize>,
}

impl Bundle {
    pub(crate) fn new() -> Self {
        Self {
            ctrl: Vec::new(),
            first: vec![0],
        }
    }

    pub(crate) fn push(&mut self, ctrl: &[P3]) {
        self.ctrl.extend_from_slice(ctrl);
        self.first.push(self.ctrl.len());
    }

    pub(crate) fn len(&self) -> usize {
        self.first.len() - 1
    }

    pub(crate) fn curve(&self, i: usize) -> &[P3] {
        &self.ctrl[self.first[i]..self.first[i + 1]]
    }

    #[cfg(test)]
    pub(crate) fn eval(&self, i: usize, t: f64) -> P3 {
        eval_ctrl(self.curve(i), t)
    }
}

/// Basis weights of a 2-point line or a 4-point cubic at `t` (unused
/// entries are zero).
pub(crate) fn basis(n: usize, t: f64) -> [f64; 4] {
    if n == 2 {
        [1.0 - t, t, 0.0, 0.0]
    } else {
        bernstein(t)
    }
}

pub(crate) fn eval_ctrl(c: &[P3], t: f64) -> P3 {
    let b = basis(c.len(), t);
    let mut p = [0.0; 3];
    for (j, q) in c.iter().enumerate() {
        for k in 0..3 {
            p[k] += b[j] * q[k];
        }
    }
    p
}

/// Where each curve is sampled: `pt_t[j]` on curve `pt_curve[j]`, each
/// sample repeated `copies` times with noise.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub copies: usize,
    pub pt_curve: Vec<u32>,
    pub pt_t: Vec<f64>,
    /// Range of sample points of each curve.
    pub ranges: Vec<(usize, usize)>,
}

impl Layout {
    /// `counts[i]` uniform-t samples (`linspace(0, 1, n)`) on curve i.
    pub(crate) fn new(counts: &[usize], copies: usize) -> Self {
        let mut pt_curve = Vec::new();
        let mut pt_t = Vec::new();
        let mut ranges = Vec::with_capacity(counts.len());
        for (i, &n) in counts.iter().enumerate() {
            let a = pt_t.len();
            let d = n.saturating_sub(1).max(1) as f64;
            for k in 0..n {
                pt_curve.push(i as u32);
                pt_t.push(k as f64 / d);
            }
            ranges.push((a, pt_t.len()));
        }
        Self {
            copies: copies.max(1),
            pt_curve,
            pt_t,
            ranges,
        }
    }

    pub(crate) fn n_samples(&self) -> usize {
        self.pt_t.len() * self.copies
    }
}

/// The points a chamfer loss is measured against: optionally weighted (a
/// weight per point, e.g. the number of input points a voxel-averaged target
/// stands for), with their grid for the many queries near them and a k-d
/// tree for the rare ones far away.
pub(crate) struct Targets {
    pub points: Vec<P3>,
    /// Empty: every point weighs 1.
    pub weights: Vec<f64>,
    pub tree: KdIndex,
    grid: ShellGrid,
    /// Each target's slot in the grid (the inverse of its cell order).
    slot_of: Vec<u32>,
    /// Bounding box of the points.
    lo: P3,
    hi: P3,
    total: f64,
}

/// Cell side (spacings) of the targets' grid: about the spacing of averaged
/// targets, so that a query near them reads one shell of a few cells.
const TARGET_CELL: f64 = 2.0;

/// Largest cell side (spacings) of the targets' grid at which samples offer
/// themselves to the targets they read: a sample's visits grow with the cube
/// of the side, and coarser grids (a few targets spread wide) leave the
/// targets to their own queries.
const MAX_OFFER_CELL: f64 = 3.0;

/// Shells a grid query searches before it asks the k-d tree: queries within
/// a few cells of the points (nearly all of them) stay on the grid.
const GRID_SHELLS: i32 = 2;

impl Targets {
    pub(crate) fn new(points: Vec<P3>) -> Self {
        let total = points.len() as f64;
        Self::build(points, Vec::new(), total)
    }

    pub(crate) fn weighted(points: Vec<P3>, weights: Vec<f64>) -> Self {
        let total = weights.iter().sum();
        Self::build(points, weights, total)
    }

    fn build(points: Vec<P3>, weights: Vec<f64>, total: f64) -> Self {
        let tree = KdIndex::new(&points);
        let grid = ShellGrid::new(&points, TARGET_CELL, 8 * points.len());
        let mut slot_of = vec![0u32; points.len()];
        for (slot, &i) in grid.cell_order().iter().enumerate() {
            slot_of[i as usize] = slot as u32;
        }
        let (lo, hi) = bounds(&points);
        Self {
            points,
            weights,
            tree,
            grid,
            slot_of,
            lo,
            hi,
            total,
        }
    }

    /// The nearest target to `q` (index and squared distance), calling
    /// `visit(slot, squared distance)` for every target within
    /// [`Self::cover`] of `q` (and some farther); slot `s` is target
    /// `self.slot_order()[s]`.
    fn nearest_visiting(&self, q: &P3, visit: impl FnMut(u32, f64)) -> Option<(usize, f64)> {
        let near = self
            .grid
            .nearest_visiting(q, f64::INFINITY, GRID_SHELLS, visit);
        self.settle(q, near)
    }

    /// The nearest target to `q`: index and squared distance.
    fn nearest(&self, q: &P3) -> Option<(usize, f64)> {
        self.settle(q, self.grid.nearest(q, f64::INFINITY, GRID_SHELLS))
    }

    /// A grid answer for `q`, the k-d tree deciding what the grid left open.
    fn settle(&self, q: &P3, near: Near) -> Option<(usize, f64)> {
        match near {
            Near::Hit(i, d2) => Some((i, d2)),
            Near::Beyond => None,
            Near::Undecided => self.tree.nearest(q),
        }
    }

    /// The targets in the order of their slots (nearby targets together).
    fn slot_order(&self) -> &[u32] {
        self.grid.cell_order()
    }

    /// The radius within which [`Self::nearest_visiting`] visits every
    /// target, less a margin for rounding: a target whose nearest visitor
    /// is closer than this has found its nearest query. `None` where the
    /// grid's cells are so coarse (few targets over a wide box) that the
    /// visits would cost more than the targets' own queries.
    fn cover(&self) -> Option<f64> {
        let h = self.grid.cell_side();
        (h <= MAX_OFFER_CELL).then_some(0.999 * h)
    }

    /// The points averaged on a grid of cell `cell`: one target per
    /// occupied cell at the mean of its points, weighted by their number.
    /// Fewer targets for the same loss up to the cell size.
    pub(crate) fn averaged(points: &[P3], cell: f64) -> Self {
        use std::collections::HashMap;
        let mut cells: HashMap<[i64; 3], usize> = HashMap::with_capacity(points.len());
        let mut sums: Vec<(P3, f64)> = Vec::new();
        for p in points {
            let k = [
                (p[0] / cell).floor() as i64,
                (p[1] / cell).floor() as i64,
                (p[2] / cell).floor() as i64,
            ];
            let i = *cells.entry(k).or_insert_with(|| {
                sums.push(([0.0; 3], 0.0));
                sums.len() - 1
            });
            for a in 0..3 {
                sums[i].0[a] += p[a];
            }
            sums[i].1 += 1.0;
        }
        let (pts, w): (Vec<P3>, Vec<f64>) = sums
            .into_iter()
            .map(|(s, n)| ([s[0] / n, s[1] / n, s[2] / n], n))
            .unzip();
        Self::weighted(pts, w)
    }

    pub(crate) fn len(&self) -> usize {
        self.points.len()
    }

    fn weight(&self, i: usize) -> f64 {
        self.weights.get(i).copied().unwrap_or(1.0)
    }
}

/// Settings of one chamfer evaluation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChamferSpec {
    /// Weight of the curve -> points term.
    pub gamma: f64,
    /// Standard deviation of the sample noise (per coordinate).
    pub sigma: f64,
    /// Targets farther than this from every sample are ignored (robustness
    /// to points no curve explains); `None` keeps all.
    pub truncate: Option<f64>,
}

/// Reusable buffers, so that an optimisation step does not allocate (except
/// for a k-d tree of the moving samples on the rare steps where a target is
/// far from all of them).
#[derive(Default)]
pub(crate) struct Work {
    samples: Vec<P3>,
    sample_grid: MovingGrid,
    grad_s: Vec<P3>,
    dist_s: Vec<f64>,
    /// Per target slot: its pull (see [`hit`]).
    slot_hits: Vec<(u32, P3, f64)>,
    /// Per chunk of samples, per target: the nearest sample it read
    /// (squared distance, sample).
    offers: Vec<Vec<(f64, u32)>>,
    /// Targets with no offer within the cover, and their answers.
    far: Vec<u32>,
    far_hits: Vec<(u32, P3, f64)>,
    per_curve: Vec<[P3; 4]>,
    ends: Vec<(f64, usize)>,
}

/// No pull.
const NO_HIT: (u32, P3, f64) = (u32::MAX, [0.0; 3], 0.0);

/// A target to ask the samples' grid about (no offer within the cover).
const FAR: (u32, P3, f64) = (u32::MAX - 1, [0.0; 3], 0.0);

/// A target's pull towards its nearest sample `k` at squared distance
/// `d2`: the sample, the unit vector from the target to it, the distance
/// (no pull beyond `truncate2` or at distance 0).
fn hit(samples: &[P3], t: &P3, k: usize, d2: f64, truncate2: f64) -> (u32, P3, f64) {
    if d2 > 0.0 && d2 <= truncate2 {
        let dd = d2.sqrt();
        let u = sub(&samples[k], t);
        (k as u32, [u[0] / dd, u[1] / dd, u[2] / dd], dd)
    } else {
        NO_HIT
    }
}

/// Below this many samples and targets together a chamfer evaluation runs
/// on the calling thread.
const PARALLEL_MIN: usize = 4096;

/// Sample points of a chunk of this many noiseless samples share one seeded
/// noise stream: deterministic whatever the number of threads.
const NOISE_CHUNK: usize = 256;

/// Cell side (spacings) of the moving samples' grid.
const SAMPLE_CELL: f64 = 2.0;

/// Shells a target's query searches in the samples' grid before it asks a
/// k-d tree (built only then): long curves' samples are a few cells apart.
const SAMPLE_SHELLS: i32 = 3;

/// The samples' grid covers the targets' box and this margin (spacings);
/// samples outside fall in its border cells.
const SAMPLE_MARGIN: f64 = 2.0;

/// Most cells of the samples' grid (12 bytes each; only those near the
/// curves are touched).
const SAMPLE_MAX_CELLS: usize = 1 << 22;

/// The chamfer loss `gamma * mean_s |s - nn(s)| + mean_t |t - nn(t)|` of the
/// noisy samples `s` of `bundle` against `targets`, and its gradient with
/// respect to every control point (written to `grad`, same layout as
/// `bundle.ctrl`).
///
/// Gradient: a sample's term pulls it along the unit vector from its nearest
/// target; a target's term pushes the unit vector from the target onto its
/// nearest sample; sample gradients reach the control points through the
/// basis weights of the sample's t (the noise is a constant offset).
#[allow(clippy::too_many_arguments)]
pub(crate) fn chamfer_gradient(
    bundle: &Bundle,
    layout: &Layout,
    targets: &Targets,
    spec: &ChamferSpec,
    noise_seed: u64,
    work: &mut Work,
    grad: &mut [P3],
) -> f64 {
    let copies = layout.copies;
    let ns = layout.n_samples();
    work.samples.resize(ns, [0.0; 3]);
    work.grad_s.resize(ns, [0.0; 3]);
    work.dist_s.resize(ns, 0.0);
    let target_pts = &targets.points;
    work.per_curve.resize(bundle.len(), [[0.0; 3]; 4]);

    // Small problems (the clean-up's polishes of one curve) stay on this
    // thread: handing a few hundred queries to the pool costs more than
    // they do. Either way the same values come out.
    let parallel = ns + targets.len() >= PARALLEL_MIN;

    // 1. Noisy samples.
    let sigma = spec.sigma;
    let noisy = |(chunk, out): (usize, &mut [P3])| {
        let mut r = rng(noise_seed, chunk as u64, 0);
        let mut noise = [0.0f64; 3];
        for (k, s) in out.iter_mut().enumerate() {
            let j = chunk * NOISE_CHUNK + k / copies;
            let c = bundle.curve(layout.pt_curve[j] as usize);
            let p = eval_ctrl(c, layout.pt_t[j]);
            if sigma > 0.0 {
                fill_normals(&mut r, &mut noise);
                *s = [
                    p[0] + sigma * noise[0],
                    p[1] + sigma * noise[1],
                    p[2] + sigma * noise[2],
                ];
            } else {
                *s = p;
            }
        }
    };
    if parallel {
        work.samples
            .par_chunks_mut(NOISE_CHUNK * copies)
            .enumerate()
            .for_each(noisy);
    } else {
        work.samples
            .chunks_mut(NOISE_CHUNK * copies)
            .enumerate()
            .for_each(noisy);
    }

    // 2. Curve -> points: each sample towards its nearest target. Unless the
    // targets' grid is coarse, the same pass offers each sample to the
    // targets it reads (all within `cover`), so most targets learn their
    // nearest sample here; chunks of samples keep their own offers, merged
    // after, lowest sample first on ties (as the samples' grid would answer).
    let w_s = spec.gamma / ns.max(1) as f64;
    let n_chunks = if parallel {
        (2 * rayon::current_num_threads()).clamp(1, ns.max(1))
    } else {
        1
    };
    let chunk = ns.div_ceil(n_chunks).max(1);
    work.offers.resize_with(ns.div_ceil(chunk), Vec::new);
    let samples = &work.samples;
    let cover = targets.cover();
    type Part<'a> = (
        usize,
        ((&'a mut Vec<(f64, u32)>, &'a mut [P3]), &'a mut [f64]),
    );
    let pass = |(c, ((offers, gs), ds)): Part<'_>| {
        offers.clear();
        if cover.is_some() {
            offers.resize(targets.len(), (f64::INFINITY, u32::MAX));
        }
        let base = c * chunk;
        for (j, (g, d)) in gs.iter_mut().zip(ds.iter_mut()).enumerate() {
            let k = (base + j) as u32;
            let s = &samples[base + j];
            let near = if cover.is_some() {
                targets.nearest_visiting(s, |ti, d2| {
                    let o = &mut offers[ti as usize];
                    if d2 < o.0 {
                        *o = (d2, k);
                    }
                })
            } else {
                targets.nearest(s)
            };
            match near {
                Some((i, d2)) if d2 > 0.0 => {
                    let dd = d2.sqrt();
                    let u = sub(s, &target_pts[i]);
                    *g = [u[0] * w_s / dd, u[1] * w_s / dd, u[2] * w_s / dd];
                    *d = dd;
                }
                _ => {
                    *g = [0.0; 3];
                    *d = 0.0;
                }
            }
        }
    };
    if parallel {
        work.offers
            .par_iter_mut()
            .zip(work.grad_s.par_chunks_mut(chunk))
            .zip(work.dist_s.par_chunks_mut(chunk))
            .enumerate()
            .for_each(pass);
    } else {
        work.offers
            .iter_mut()
            .zip(work.grad_s.chunks_mut(chunk))
            .zip(work.dist_s.chunks_mut(chunk))
            .enumerate()
            .for_each(pass);
    }

    // 3. Points -> curve: each target's nearest sample, towards the target.
    // An offer within `cover` is the nearest sample; the few targets with
    // none ask the samples' grid, and a k-d tree only if some target is
    // farther than that grid's shells.
    let truncate2 = spec.truncate.map_or(f64::INFINITY, |r| r * r);
    let order = targets.slot_order();
    let offers = &work.offers;
    work.slot_hits.resize(targets.len(), NO_HIT);
    let merge = |cover2: f64, (slot, h): (usize, &mut (u32, P3, f64))| {
        let mut best = (f64::INFINITY, u32::MAX);
        for o in offers {
            let x = o[slot];
            if x.0 < best.0 || (x.0 == best.0 && x.1 < best.1) {
                best = x;
            }
        }
        let t = &target_pts[order[slot] as usize];
        *h = if best.0 <= cover2 {
            hit(samples, t, best.1 as usize, best.0, truncate2)
        } else if truncate2 <= cover2 {
            NO_HIT
        } else {
            FAR
        };
    };
    match cover {
        // Without offers every target asks the samples' grid.
        None => work.slot_hits.fill(FAR),
        Some(c) if parallel => work
            .slot_hits
            .par_iter_mut()
            .enumerate()
            .with_min_len(256)
            .for_each(|x| merge(c * c, x)),
        Some(c) => work
            .slot_hits
            .iter_mut()
            .enumerate()
            .for_each(|x| merge(c * c, x)),
    }
    work.far.clear();
    work.far
        .extend((0..targets.len() as u32).filter(|&s| work.slot_hits[s as usize].0 == FAR.0));
    if !work.far.is_empty() {
        let m = SAMPLE_MARGIN;
        work.sample_grid.ensure_box(
            [targets.lo[0] - m, targets.lo[1] - m, targets.lo[2] - m],
            [targets.hi[0] + m, targets.hi[1] + m, targets.hi[2] + m],
            SAMPLE_CELL,
            SAMPLE_MAX_CELLS,
        );
        work.sample_grid.rebuild(samples);
        let grid = &work.sample_grid;
        let far_tree: OnceLock<KdIndex> = OnceLock::new();
        work.far_hits.resize(work.far.len(), NO_HIT);
        let ask = |(h, &slot): (&mut (u32, P3, f64), &u32)| {
            let t = &target_pts[order[slot as usize] as usize];
            let near = match grid.nearest(t, truncate2, SAMPLE_SHELLS) {
                Near::Hit(k, d2) => Some((k, d2)),
                Near::Beyond => None,
                Near::Undecided => far_tree
                    .get_or_init(|| KdIndex::new(samples))
                    .nearest(t)
                    .filter(|&(_, d2)| d2 <= truncate2),
            };
            *h = match near {
                Some((k, d2)) => hit(samples, t, k, d2, truncate2),
                None => NO_HIT,
            };
        };
        if parallel {
            work.far_hits
                .par_iter_mut()
                .zip(work.far.par_iter())
                .with_min_len(64)
                .for_each(ask);
        } else {
            work.far_hits.iter_mut().zip(work.far.iter()).for_each(ask);
        }
        for (h, &slot) in work.far_hits.iter().zip(&work.far) {
            work.slot_hits[slot as usize] = *h;
        }
    }
    let w_t = 1.0 / targets.total.max(1e-300);
    let mut loss_t = 0.0;
    // In the targets' order, so that sums do not depend on the slots.
    for (i, &slot) in targets.slot_of.iter().enumerate() {
        let (k, u, d) = work.slot_hits[slot as usize];
        if k != u32::MAX {
            let w = targets.weight(i) * w_t;
            let g = &mut work.grad_s[k as usize];
            for a in 0..3 {
                g[a] += w * u[a];
            }
            loss_t += w * d;
        }
    }
    let loss_s: f64 = work.dist_s.iter().sum();

    // 4. Chain rule through the basis, one curve per task.
    let grad_s = &work.grad_s;
    let chain = |(i, out): (usize, &mut [P3; 4])| {
        let n = bundle.first[i + 1] - bundle.first[i];
        *out = [[0.0; 3]; 4];
        let (a, b) = layout.ranges[i];
        for j in a..b {
            let w = basis(n, layout.pt_t[j]);
            let mut g = [0.0; 3];
            for c in 0..copies {
                let gs = &grad_s[j * copies + c];
                for k in 0..3 {
                    g[k] += gs[k];
                }
            }
            for (q, wq) in out.iter_mut().zip(w).take(n) {
                for k in 0..3 {
                    q[k] += wq * g[k];
                }
            }
        }
    };
    if parallel {
        work.per_curve.par_iter_mut().enumerate().for_each(chain);
    } else {
        work.per_curve.iter_mut().enumerate().for_each(chain);
    }
    for i in 0..bundle.len() {
        let (a, b) = (bundle.first[i], bundle.first[i + 1]);
        grad[a..b].copy_from_slice(&work.per_curve[i][..b - a]);
    }
    spec.gamma * loss_s / ns.max(1) as f64 + loss_t
}

/// The endpoint attraction of stage 2: `weight * sum |e_a - e_b|` over pairs
/// of curve ends closer than `radius`, added into `grad`; returns the term.
/// With `same_curve = false` a curve's two ends do not attract each other.
pub(crate) fn endpoint_term(
    bundle: &Bundle,
    radius: f64,
    weight: f64,
    same_curve: bool,
    work: &mut Work,
    grad: &mut [P3],
) -> f64 {
    if weight == 0.0 {
        return 0.0;
    }
    // Ends as control-point indices, swept in x order.
    work.ends.clear();
    for i in 0..bundle.len() {
        let (a, b) = (bundle.first[i], bundle.first[i + 1] - 1);
        work.ends.push((bundle.ctrl[a][0], a));
        work.ends.push((bundle.ctrl[b][0], b));
    }
    work.ends.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
    let curve_of = |ci: usize| bundle.first.partition_point(|&f| f <= ci);
    let mut loss = 0.0;
    for i in 0..work.ends.len() {
        let (xi, a) = work.ends[i];
        for &(xj, b) in &work.ends[i + 1..] {
            if xj - xi >= radius {
                break;
            }
            if !same_curve && curve_of(a) == curve_of(b) {
                continue;
            }
            let d = sub(&bundle.ctrl[a], &bundle.ctrl[b]);
            let dd = dot(&d, &d).sqrt();
            if dd >= radius || dd == 0.0 {
                continue;
            }
            loss += weight * dd;
            for k in 0..3 {
                grad[a][k] += weight * d[k] / dd;
                grad[b][k] -= weight * d[k] / dd;
            }
        }
    }
    loss
}

/// Adam (Kingma & Ba), with PyTorch's defaults.
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    m: Vec<P3>,
    v: Vec<P3>,
    t: i32,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    pub(crate) fn new(n: usize) -> Self {
        Self {
            m: vec![[0.0; 3]; n],
            v: vec![[0.0; 3]; n],
            t: 0,
        }
    }

    pub(crate) fn step(&mut self, params: &mut [P3], grad: &[P3], lr: f64) {
        self.t += 1;
        let c1 = 1.0 - Self::B1.powi(self.t);
        let c2 = 1.0 - Self::B2.powi(self.t);
        for ((p, g), (m, v)) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            for k in 0..3 {
                m[k] = Self::B1 * m[k] + (1.0 - Self::B1) * g[k];
                v[k] = Self::B2 * v[k] + (1.0 - Self::B2) * g[k] * g[k];
                p[k] -= lr * (m[k] / c1) / ((v[k] / c2).sqrt() + Self::EPS);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fitter::index::dist2;

    fn targets() -> Vec<P3> {
        // Points near a bent path, with a deterministic wobble.
        (0..300)
            .map(|i| {
                let f = i as f64 / 299.0;
                let w = ((i * 7919) % 101) as f64 / 101.0 - 0.5;
                [f * 20.0, 4.0 * (f * 3.0).sin() + w, 0.5 * w]
            })
            .collect()
    }

    fn bundle() -> Bundle {
        let mut b = Bundle::new();
        b.push(&[
            [0.3, 0.2, 0.1],
            [6.0, 3.0, -0.4],
            [13.0, -2.0, 0.3],
            [19.5, 1.0, 0.2],
        ]);
        b.push(&[[2.0, -1.0, 0.5], [15.0, 2.5, -0.3]]);
        b
    }

    /// The loss at `b` (same noise seed, so the noise is a fixed offset).
    fn loss_of(b: &Bundle, layout: &Layout, tg: &Targets, spec: &ChamferSpec) -> f64 {
        let mut work = Work::default();
        let mut g = vec![[0.0; 3]; b.ctrl.len()];
        chamfer_gradient(b, layout, tg, spec, 7, &mut work, &mut g)
    }

    /// The noise-free loss by brute force, independent of the k-d trees.
    fn brute_loss(b: &Bundle, layout: &Layout, tg: &[P3], w: &[f64], spec: &ChamferSpec) -> f64 {
        let s: Vec<P3> = (0..layout.pt_t.len())
            .map(|j| b.eval(layout.pt_curve[j] as usize, layout.pt_t[j]))
            .collect();
        let nn = |q: &P3, set: &[P3]| {
            set.iter()
                .map(|p| dist2(p, q))
                .fold(f64::MAX, f64::min)
                .sqrt()
        };
        let cs = s.iter().map(|q| nn(q, tg)).sum::<f64>() / s.len() as f64;
        let lim = spec.truncate.unwrap_or(f64::INFINITY);
        let ct = tg
            .iter()
            .zip(w)
            .map(|(q, w)| (nn(q, &s), w))
            .filter(|&(d, _)| d <= lim)
            .map(|(d, w)| d * w)
            .sum::<f64>()
            / w.iter().sum::<f64>();
        spec.gamma * cs + ct
    }

    #[test]
    fn chamfer_gradient_matches_finite_differences() {
        let raw = targets();
        let ones = vec![1.0; raw.len()];
        // Uneven weights, as voxel-averaged targets have.
        let uneven: Vec<f64> = (0..raw.len()).map(|i| 1.0 + (i % 5) as f64).collect();
        for (spec, copies, w) in [
            (
                ChamferSpec {
                    gamma: 5.0,
                    sigma: 0.0,
                    truncate: None,
                },
                1,
                &ones,
            ),
            (
                ChamferSpec {
                    gamma: 1.0,
                    sigma: 0.7,
                    truncate: None,
                },
                3,
                &ones,
            ),
            (
                ChamferSpec {
                    gamma: 1.0,
                    sigma: 0.0,
                    truncate: Some(2.0),
                },
                1,
                &ones,
            ),
            (
                ChamferSpec {
                    gamma: 2.0,
                    sigma: 0.0,
                    truncate: Some(3.0),
                },
                1,
                &uneven,
            ),
        ] {
            let tg = Targets::weighted(raw.clone(), w.clone());
            let b = bundle();
            let layout = Layout::new(&[40, 25], copies);
            let mut work = Work::default();
            let mut g = vec![[0.0; 3]; b.ctrl.len()];
            let f0 = chamfer_gradient(&b, &layout, &tg, &spec, 7, &mut work, &mut g);
            assert!(f0.is_finite() && f0 > 0.0);
            if spec.truncate.is_none() {
                // Both ways to a target's nearest sample are taken: offers
                // from the samples' pass, and the grid for the rest.
                assert!(!work.far.is_empty() && work.far.len() < tg.len() / 2);
            }
            if spec.sigma == 0.0 {
                let want = brute_loss(&b, &layout, &raw, w, &spec);
                assert!((f0 - want).abs() < 1e-9 * want, "{f0} vs {want}");
            }
            // Central differences with a step small enough that no nearest
            // neighbour changes (the loss is piecewise smooth). The same
            // noise seed makes the noise a fixed offset.
            let h = 1e-6;
            for ci in 0..b.ctrl.len() {
                for k in 0..3 {
                    let mut bp = b.clone();
                    bp.ctrl[ci][k] += h;
                    let mut bm = b.clone();
                    bm.ctrl[ci][k] -= h;
                    let fd = (loss_of(&bp, &layout, &tg, &spec)
                        - loss_of(&bm, &layout, &tg, &spec))
                        / (2.0 * h);
                    assert!(
                        (fd - g[ci][k]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "ctrl {ci} axis {k}: fd {fd} vs {}",
                        g[ci][k]
                    );
                }
            }
        }
    }

    #[test]
    fn chamfer_loss_matches_brute_force_in_parallel_and_on_coarse_grids() {
        // Many targets and samples: the pool's path. Few targets over a
        // wide box: cells too coarse for offers, every target asks the
        // samples' grid.
        let many: Vec<P3> = (0..6000)
            .map(|i| {
                let f = i as f64 / 5999.0;
                let w = ((i * 7919) % 101) as f64 / 101.0 - 0.5;
                [f * 20.0, 4.0 * (f * 3.0).sin() + w, 0.5 * w]
            })
            .collect();
        let sparse: Vec<P3> = (0..40)
            .map(|i| {
                let f = i as f64;
                [(f * 0.618).fract() * 200.0, (f * 0.414).fract() * 150.0, f]
            })
            .collect();
        let spec = ChamferSpec {
            gamma: 2.0,
            sigma: 0.0,
            truncate: None,
        };
        for (raw, counts, parallel, offers) in [
            (many, [400, 300], true, true),
            (sparse, [40, 25], false, false),
        ] {
            let tg = Targets::new(raw.clone());
            let layout = Layout::new(&counts, 1);
            assert_eq!(layout.n_samples() + tg.len() >= PARALLEL_MIN, parallel);
            assert_eq!(tg.cover().is_some(), offers);
            let b = bundle();
            let mut work = Work::default();
            let mut g = vec![[0.0; 3]; b.ctrl.len()];
            let f0 = chamfer_gradient(&b, &layout, &tg, &spec, 7, &mut work, &mut g);
            let want = brute_loss(&b, &layout, &raw, &vec![1.0; raw.len()], &spec);
            assert!((f0 - want).abs() < 1e-9 * want, "{f0} vs {want}");
            let h = 1e-6;
            for ci in [0, 2, 5] {
                let mut bp = b.clone();
                bp.ctrl[ci][1] += h;
                let mut bm = b.clone();
                bm.ctrl[ci][1] -= h;
                let fd = (loss_of(&bp, &layout, &tg, &spec) - loss_of(&bm, &layout, &tg, &spec))
                    / (2.0 * h);
                assert!(
                    (fd - g[ci][1]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{fd} vs {}",
                    g[ci][1]
                );
            }
        }
    }

    #[test]
    fn endpoint_gradient_matches_finite_differences() {
        let mut b = Bundle::new();
        b.push(&[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]);
        b.push(&[
            [3.5, 0.5, 0.2],
            [4.0, 2.0, 0.0],
            [5.0, 4.0, 0.0],
            [0.4, 1.0, -0.3],
        ]);
        b.push(&[[20.0, 0.0, 0.0], [21.0, 0.0, 0.0]]);
        for same in [false, true] {
            let mut work = Work::default();
            let f = |bb: &Bundle, w: &mut Work| {
                let mut g = vec![[0.0; 3]; bb.ctrl.len()];
                endpoint_term(bb, 4.0, 0.01, same, w, &mut g)
            };
            let mut g = vec![[0.0; 3]; b.ctrl.len()];
            let f0 = endpoint_term(&b, 4.0, 0.01, same, &mut work, &mut g);
            // Brute force over all pairs of ends.
            let mut want = 0.0;
            let ends: Vec<(usize, P3)> = (0..b.len())
                .flat_map(|i| [(i, b.curve(i)[0]), (i, *b.curve(i).last().unwrap())])
                .collect();
            for (x, (ci, a)) in ends.iter().enumerate() {
                for (cj, e) in &ends[x + 1..] {
                    let d = dist2(a, e).sqrt();
                    if d < 4.0 && (same || ci != cj) {
                        want += 0.01 * d;
                    }
                }
            }
            assert!(want > 0.02);
            assert!((f0 - want).abs() < 1e-12, "{f0} vs {want}");
            let h = 1e-7;
            for ci in 0..b.ctrl.len() {
                for k in 0..3 {
                    let mut bp = b.clone();
                    bp.ctrl[ci][k] += h;
                    let mut bm = b.clone();
                    bm.ctrl[ci][k] -= h;
                    let fd = (f(&bp, &mut work) - f(&bm, &mut work)) / (2.0 * h);
                    assert!(
                        (fd - g[ci][k]).abs() < 1e-7,
                        "{ci} {k}: {fd} vs {}",
                        g[ci][k]
                    );
                }
            }
        }
    }

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut p = vec![[3.0, -2.0, 1.0]];
        let mut adam = Adam::new(1);
        for _ in 0..2000 {
            let g = [[2.0 * p[0][0], 2.0 * p[0][1], 2.0 * p[0][2]]];
            adam.step(&mut p, &g, 0.01);
        }
        assert!(p[0].iter().all(|c| c.abs() < 1e-2), "{:?}", p[0]);
    }

    #[test]
    fn normals_have_unit_variance_and_are_seeded() {
        let mut a = vec![0.0; 20001];
        fill_normals(&mut rng(1, 2, 3), &mut a);
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / a.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        let mut b = vec![0.0; 20001];
        fill_normals(&mut rng(1, 2, 3), &mut b);
        assert_eq!(a, b);
    }
}
