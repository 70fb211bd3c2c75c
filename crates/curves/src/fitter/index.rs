//! Neighbour searches of the fitter: a static k-d tree for nearest
//! neighbours and a uniform hash grid for fixed-radius searches. Both work in
//! the fitter's normalised frame (one unit = one point spacing).

use std::collections::HashMap;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;

/// A point in the fitter's normalised frame.
pub(crate) type P3 = [f64; 3];

pub(crate) fn sub(a: &P3, b: &P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn dot(a: &P3, b: &P3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn dist2(a: &P3, b: &P3) -> f64 {
    let d = sub(a, b);
    dot(&d, &d)
}

/// A static k-d tree (kiddo's immutable tree, built once, queried often).
pub(crate) struct KdIndex {
    tree: ImmutableKdTree<f64, u32, 3, 32>,
    len: usize,
}

impl KdIndex {
    /// Builds the tree. The caller guarantees `points.len() <= u32::MAX`.
    pub(crate) fn new(points: &[P3]) -> Self {
        Self {
            tree: ImmutableKdTree::new_from_slice(points),
            len: points.len(),
        }
    }

    /// The nearest indexed point: its index and squared distance.
    pub(crate) fn nearest(&self, q: &P3) -> Option<(usize, f64)> {
        if self.len == 0 {
            return None;
        }
        let n = self.tree.nearest_one::<SquaredEuclidean>(q);
        Some((n.item as usize, n.distance))
    }
}

/// A multiply-shift hasher for small integer keys (the default SipHash is
/// several times slower and its DoS resistance is not needed here).
#[derive(Clone, Copy, Default)]
pub(crate) struct FastHash;

impl std::hash::BuildHasher for FastHash {
    type Hasher = FastHasher;
    fn build_hasher(&self) -> FastHasher {
        FastHasher(0)
    }
}

pub(crate) struct FastHasher(u64);

impl std::hash::Hasher for FastHasher {
    fn finish(&self) -> u64 {
        // The table indexes by the low bits: fold the well-mixed high bits in.
        let z = self.0;
        (z ^ (z >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9) ^ (z >> 32)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_i32(&mut self, i: i32) {
        self.0 = (self.0.rotate_left(21) ^ (i as u32 as u64)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

/// The answer of a grid's nearest-neighbour query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Near {
    /// The nearest point (index, squared distance), within the limit.
    Hit(usize, f64),
    /// No point within the limit (or no points at all).
    Beyond,
    /// Not decided within the shells searched: ask a k-d tree.
    Undecided,
}

/// The cells of a uniform grid over a box, and the shell search both grids
/// below share: shell `r` is the cells at Chebyshev distance `r` from the
/// query's cell, and the search stops once the best distance is below the
/// distance to the cells not yet searched.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct CellBox {
    lo: P3,
    h: f64,
    inv: f64,
    dims: [i32; 3],
}

impl CellBox {
    /// Cells of side `cell` over `lo..=hi`, coarsened where that would take
    /// more than `max_cells` cells.
    fn new(lo: P3, hi: P3, cell: f64, max_cells: usize) -> Self {
        let (lo, hi) = if (0..3).all(|a| lo[a].is_finite() && hi[a].is_finite() && lo[a] <= hi[a]) {
            (lo, hi)
        } else {
            ([0.0; 3], [0.0; 3])
        };
        let mut h = if cell > 0.0 && cell.is_finite() {
            cell
        } else {
            1.0
        };
        let max_cells = max_cells.max(1) as f64;
        let count = |h: f64| -> f64 {
            (0..3)
                .map(|a| ((hi[a] - lo[a]) / h).floor() + 1.0)
                .product()
        };
        while count(h) > max_cells {
            h *= (count(h) / max_cells).cbrt().max(1.01);
        }
        let inv = 1.0 / h;
        let mut dims = [1; 3];
        for a in 0..3 {
            dims[a] = (((hi[a] - lo[a]) * inv) as i32 + 1).max(1);
        }
        Self { lo, h, inv, dims }
    }

    fn len(&self) -> usize {
        self.dims.iter().map(|&d| d as usize).product()
    }

    /// The cell of `p`, clamped into the grid (NaN goes to cell 0). After the
    /// clamp at 0 a truncating cast is a floor, without a libm call.
    fn cell(&self, p: &P3) -> [i32; 3] {
        let mut c = [0; 3];
        for a in 0..3 {
            let f = ((p[a] - self.lo[a]) * self.inv).max(0.0);
            c[a] = (f as i32).min(self.dims[a] - 1);
        }
        c
    }

    fn index(&self, c: [i32; 3]) -> usize {
        ((c[0] as usize * self.dims[1] as usize) + c[1] as usize) * self.dims[2] as usize
            + c[2] as usize
    }

    /// The nearest point to `q` within `max_d2` (squared), searching at least
    /// `min_shell + 1` and at most `max_shell + 1` shells (the first
    /// `min_shell + 1` as one block of full rows). `scan(x, y, z0, z1,
    /// best)` folds the points of cells `z0..=z1` of row `(x, y)` into `best`
    /// (slot, squared distance).
    ///
    /// Exact when every point lies in its cell or is clamped into a border
    /// cell and `q` is inside the box (clamping onto a box never moves a
    /// point farther from a position inside it).
    fn search(
        &self,
        q: &P3,
        max_d2: f64,
        min_shell: i32,
        max_shell: i32,
        mut scan: impl FnMut(i32, i32, i32, i32, &mut (u32, f64)),
    ) -> Near {
        let c = self.cell(q);
        let d = self.dims;
        let mut best = (u32::MAX, f64::INFINITY);
        let first = min_shell.clamp(0, max_shell.max(0));
        for r in first..=max_shell {
            let (x0, x1) = ((c[0] - r).max(0), (c[0] + r).min(d[0] - 1));
            let (y0, y1) = ((c[1] - r).max(0), (c[1] + r).min(d[1] - 1));
            let (z0, z1) = ((c[2] - r).max(0), (c[2] + r).min(d[2] - 1));
            for x in x0..=x1 {
                let edge_x = r == first || (x - c[0]).abs() == r;
                for y in y0..=y1 {
                    if edge_x || (y - c[1]).abs() == r {
                        scan(x, y, z0, z1, &mut best);
                    } else {
                        if c[2] - r >= 0 {
                            scan(x, y, c[2] - r, c[2] - r, &mut best);
                        }
                        if c[2] + r < d[2] {
                            scan(x, y, c[2] + r, c[2] + r, &mut best);
                        }
                    }
                }
            }
            // The nearest unsearched cell's distance from q; sides where the
            // searched block reaches the grid's edge have none.
            let mut bound = f64::INFINITY;
            for a in 0..3 {
                if c[a] - r > 0 {
                    bound = bound.min(q[a] - (self.lo[a] + f64::from(c[a] - r) * self.h));
                }
                if c[a] + r < d[a] - 1 {
                    bound = bound.min(self.lo[a] + f64::from(c[a] + r + 1) * self.h - q[a]);
                }
            }
            let bound2 = if bound.is_finite() {
                bound.max(0.0).powi(2)
            } else {
                f64::INFINITY
            };
            if best.1 <= bound2 || bound2 >= max_d2 {
                return if best.1 <= max_d2 && best.0 != u32::MAX {
                    Near::Hit(best.0 as usize, best.1)
                } else {
                    Near::Beyond
                };
            }
        }
        Near::Undecided
    }
}

/// Folds `pts` (with their input indices `ids`) into `best`.
#[inline]
fn scan_points(pts: &[P3], ids: &[u32], q: &P3, best: &mut (u32, f64)) {
    for (p, &id) in pts.iter().zip(ids) {
        let d = dist2(p, q);
        if d < best.1 {
            *best = (id, d);
        }
    }
}

/// The bounding box of `points` (infinite bounds when there are none).
pub(crate) fn bounds(points: &[P3]) -> (P3, P3) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            if p[a].is_finite() {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
    }
    (lo, hi)
}

/// A uniform grid over a fixed point set, cells in compressed rows (a
/// counting sort), with exact nearest-neighbour queries by shells of cells.
/// Points are stored in cell order and a row's cells along z are contiguous,
/// so a query reads a few short runs of memory.
///
/// For the fitter's many queries near the fixed targets, where a k-d tree's
/// walk costs more than the few cells a query reads.
#[derive(Debug, Default, Clone)]
pub(crate) struct ShellGrid {
    geo: CellBox,
    /// `start[c]..start[c + 1]` are cell c's slots.
    start: Vec<u32>,
    /// Points in cell order.
    pts: Vec<P3>,
    /// Each slot's index in the input.
    ids: Vec<u32>,
}

impl ShellGrid {
    /// The grid over `points` with cells of side `cell` (> 0), coarsened
    /// where the bounding box would need more than `max_cells` cells (at
    /// least the point count plus a margin, so memory stays linear in the
    /// input).
    pub(crate) fn new(points: &[P3], cell: f64, max_cells: usize) -> Self {
        let (lo, hi) = bounds(points);
        let geo = CellBox::new(lo, hi, cell, max_cells.max(points.len() + 64));
        let n_cells = geo.len();
        let mut start = vec![0u32; n_cells + 1];
        let cell_of: Vec<u32> = points
            .iter()
            .map(|p| geo.index(geo.cell(p)) as u32)
            .collect();
        for &k in &cell_of {
            start[k as usize + 1] += 1;
        }
        for k in 0..n_cells {
            start[k + 1] += start[k];
        }
        let mut pts = vec![[0.0; 3]; points.len()];
        let mut ids = vec![0u32; points.len()];
        // Fill each cell from its start: `start[k]` ends at cell k's end and
        // is then shifted back.
        for (i, p) in points.iter().enumerate() {
            let k = cell_of[i] as usize;
            let slot = start[k] as usize;
            pts[slot] = *p;
            ids[slot] = i as u32;
            start[k] += 1;
        }
        for k in (1..=n_cells).rev() {
            start[k] = start[k - 1];
        }
        start[0] = 0;
        Self {
            geo,
            start,
            pts,
            ids,
        }
    }

    /// The input indices in cell order (nearby points together).
    pub(crate) fn cell_order(&self) -> &[u32] {
        &self.ids
    }

    /// Side of the grid's cells: every point within this distance of a
    /// query is among those [`Self::nearest_visiting`] visits.
    pub(crate) fn cell_side(&self) -> f64 {
        self.geo.h
    }

    /// The nearest point to `q` if it is within `max_d2` (squared), found
    /// by searching at least two shells (the query's cell and its 26
    /// neighbours, as one block) and at most `max_shell + 1`. It calls
    /// `visit(slot, squared distance)` for every point it reads (slot: the
    /// point's place in [`Self::cell_order`]), so that one pass over the
    /// queries also gives each point its nearest query among those within
    /// [`Self::cell_side`].
    pub(crate) fn nearest_visiting(
        &self,
        q: &P3,
        max_d2: f64,
        max_shell: i32,
        visit: impl FnMut(u32, f64),
    ) -> Near {
        self.nearest_from(q, max_d2, 1, max_shell.max(1), visit)
    }

    /// The nearest point to `q` if it is within `max_d2` (squared), found
    /// by searching at most `max_shell + 1` shells.
    pub(crate) fn nearest(&self, q: &P3, max_d2: f64, max_shell: i32) -> Near {
        self.nearest_from(q, max_d2, 0, max_shell, |_, _| {})
    }

    fn nearest_from(
        &self,
        q: &P3,
        max_d2: f64,
        min_shell: i32,
        max_shell: i32,
        mut visit: impl FnMut(u32, f64),
    ) -> Near {
        if self.ids.is_empty() {
            return Near::Beyond;
        }
        self.geo
            .search(q, max_d2, min_shell, max_shell, |x, y, z0, z1, best| {
                let a = self.start[self.geo.index([x, y, z0])] as usize;
                let b = self.start[self.geo.index([x, y, z1]) + 1] as usize;
                for (slot, p) in (a..b).zip(&self.pts[a..b]) {
                    let d = dist2(p, q);
                    visit(slot as u32, d);
                    if d < best.1 {
                        *best = (self.ids[slot], d);
                    }
                }
            })
    }
}

/// A uniform grid over a fixed box for a point set that changes at every
/// step (the curve samples during an optimisation). A rebuild costs the
/// number of points, not of cells: points are radix-sorted by cell and each
/// occupied cell is stamped with the rebuild's number, so cells left from
/// earlier rebuilds read as empty without being cleared. Points outside the
/// box go to its border cells, which keeps queries inside the box exact.
#[derive(Debug, Default, Clone)]
pub(crate) struct MovingGrid {
    geo: CellBox,
    /// Per cell: the stamp of the rebuild that filled it, and its slots.
    cells: Vec<[u32; 3]>,
    stamp: u32,
    pts: Vec<P3>,
    ids: Vec<u32>,
    /// Scratch of the sort: (cell, input index), two buffers.
    keys: Vec<(u32, u32)>,
    keys2: Vec<(u32, u32)>,
    counts: Vec<usize>,
}

/// Radix digit of the moving grid's sort.
const RADIX_BITS: u32 = 11;

impl MovingGrid {
    /// Sets the grid up to cover `lo..=hi` with cells of side `cell` (at
    /// most `max_cells`), emptied, unless it already does.
    pub(crate) fn ensure_box(&mut self, lo: P3, hi: P3, cell: f64, max_cells: usize) {
        let geo = CellBox::new(lo, hi, cell, max_cells);
        if geo != self.geo || self.cells.len() != geo.len() {
            self.geo = geo;
            self.cells = vec![[0; 3]; geo.len()];
            self.stamp = 0;
            self.pts.clear();
            self.ids.clear();
        }
    }

    /// Replaces the indexed points with `points`.
    pub(crate) fn rebuild(&mut self, points: &[P3]) {
        if self.stamp == u32::MAX {
            self.cells.iter_mut().for_each(|c| c[0] = 0);
            self.stamp = 0;
        }
        self.stamp += 1;
        self.keys.clear();
        let geo = self.geo;
        self.keys.extend(
            points
                .iter()
                .enumerate()
                .map(|(i, p)| (geo.index(geo.cell(p)) as u32, i as u32)),
        );
        // LSD radix sort on the cell index (stable, so equal cells keep the
        // input order and the result does not depend on anything else).
        let bits = usize::BITS - geo.len().leading_zeros();
        let mut shift = 0;
        self.counts.resize(1 << RADIX_BITS, 0);
        self.keys2.resize(self.keys.len(), (0, 0));
        while shift < bits {
            let counts = &mut self.counts;
            counts.iter_mut().for_each(|c| *c = 0);
            let mask = (1u32 << RADIX_BITS) - 1;
            for &(k, _) in &self.keys {
                counts[((k >> shift) & mask) as usize] += 1;
            }
            let mut sum = 0;
            for c in counts.iter_mut() {
                let n = *c;
                *c = sum;
                sum += n;
            }
            for &e in &self.keys {
                let d = ((e.0 >> shift) & mask) as usize;
                self.keys2[counts[d]] = e;
                counts[d] += 1;
            }
            std::mem::swap(&mut self.keys, &mut self.keys2);
            shift += RADIX_BITS;
        }
        self.pts.clear();
        self.ids.clear();
        let mut i = 0;
        while i < self.keys.len() {
            let k = self.keys[i].0;
            let a = i;
            while i < self.keys.len() && self.keys[i].0 == k {
                let id = self.keys[i].1;
                self.pts.push(points[id as usize]);
                self.ids.push(id);
                i += 1;
            }
            self.cells[k as usize] = [self.stamp, a as u32, i as u32];
        }
    }

    /// The nearest point to `q` if it is within `max_d2` (squared), found
    /// by searching at most `max_shell + 1` shells; `Undecided` for queries
    /// outside the box.
    pub(crate) fn nearest(&self, q: &P3, max_d2: f64, max_shell: i32) -> Near {
        if self.ids.is_empty() {
            return Near::Beyond;
        }
        let g = &self.geo;
        let inside =
            (0..3).all(|a| q[a] >= g.lo[a] && q[a] <= g.lo[a] + f64::from(g.dims[a]) * g.h);
        if !inside {
            return Near::Undecided;
        }
        g.search(q, max_d2, 0, max_shell, |x, y, z0, z1, best| {
            let base = g.index([x, y, z0]);
            for c in &self.cells[base..=base + (z1 - z0) as usize] {
                if c[0] == self.stamp {
                    let (a, b) = (c[1] as usize, c[2] as usize);
                    scan_points(&self.pts[a..b], &self.ids[a..b], q, best);
                }
            }
        })
    }
}

/// A uniform grid over a fixed point set, for "all points within r" queries
/// without allocation per query.
pub(crate) struct Grid {
    inv_cell: f64,
    /// Point indices sorted by cell.
    order: Vec<u32>,
    /// Cell -> range in `order`.
    cells: HashMap<[i32; 3], (u32, u32), FastHash>,
}

impl Grid {
    /// A grid of cell size `cell` (> 0) over `points`.
    pub(crate) fn new(points: &[P3], cell: f64) -> Self {
        let inv_cell = 1.0 / cell;
        let mut keyed: Vec<([i32; 3], u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (key(p, inv_cell), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cells = HashMap::with_capacity_and_hasher(keyed.len() / 4 + 1, FastHash);
        let mut start = 0usize;
        while start < keyed.len() {
            let k = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == k {
                end += 1;
            }
            cells.insert(k, (start as u32, end as u32));
            start = end;
        }
        Self {
            inv_cell,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            cells,
        }
    }

    /// Calls `f(index, squared distance)` for every point within `r` of `q`.
    pub(crate) fn for_each_within(
        &self,
        points: &[P3],
        q: &P3,
        r: f64,
        mut f: impl FnMut(usize, f64),
    ) {
        let r2 = r * r;
        let lo = key(&[q[0] - r, q[1] - r, q[2] - r], self.inv_cell);
        let hi = key(&[q[0] + r, q[1] + r, q[2] + r], self.inv_cell);
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    let Some(&(a, b)) = self.cells.get(&[x, y, z]) else {
                        continue;
                    };
                    for &i in &self.order[a as usize..b as usize] {
                        let d2 = dist2(&points[i as usize], q);
                        if d2 <= r2 {
                            f(i as usize, d2);
                        }
                    }
                }
            }
        }
    }
}

/// Cell of a point. Float-to-int casts saturate, so far-away points share
/// the border cells: slower, never wrong.
fn key(p: &P3, inv_cell: f64) -> [i32; 3] {
    [
        (p[0] * inv_cell).floor() as i32,
        (p[1] * inv_cell).floor() as i32,
        (p[2] * inv_cell).floor() as i32,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<P3> {
        // A deterministic scatter (no RNG needed).
        (0..500)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.618).fract() * 10.0,
                    (f * 0.414).fract() * 10.0,
                    (f * 0.732).fract() * 3.0,
                ]
            })
            .collect()
    }

    #[test]
    fn kd_nearest_matches_brute_force() {
        let pts = cloud();
        let idx = KdIndex::new(&pts);
        for q in [
            [0.0, 0.0, 0.0],
            [5.0, 5.0, 1.0],
            [9.9, 0.1, 2.9],
            [-3.0, 20.0, 1.0],
        ] {
            let (i, d2) = idx.nearest(&q).unwrap();
            let best = pts.iter().map(|p| dist2(p, &q)).fold(f64::MAX, f64::min);
            assert!((d2 - best).abs() < 1e-12 && (dist2(&pts[i], &q) - best).abs() < 1e-12);
        }
        assert!(KdIndex::new(&[]).nearest(&[0.0; 3]).is_none());
    }

    fn brute(pts: &[P3], q: &P3) -> f64 {
        pts.iter()
            .map(|p| dist2(p, q))
            .fold(f64::INFINITY, f64::min)
    }

    /// Queries spread over the cloud's box and beyond it.
    fn queries() -> Vec<P3> {
        (0..1500)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.377).fract() * 16.0 - 3.0,
                    (f * 0.123).fract() * 16.0 - 3.0,
                    (f * 0.871).fract() * 9.0 - 3.0,
                ]
            })
            .collect()
    }

    /// A grid answer against brute force: a hit is the true nearest within
    /// the limit, beyond means none within it; undecided only when allowed.
    fn check(pts: &[P3], q: &P3, got: Near, max_d2: f64, may_defer: bool) -> bool {
        let want = brute(pts, q);
        match got {
            Near::Hit(i, d2) => {
                assert!((d2 - want).abs() < 1e-12, "{q:?}: {d2} vs {want}");
                assert!((dist2(&pts[i], q) - want).abs() < 1e-12);
                assert!(d2 <= max_d2);
            }
            Near::Beyond => assert!(want > max_d2, "{q:?}: {want} within {max_d2}"),
            Near::Undecided => {
                assert!(may_defer, "{q:?} undecided");
                return false;
            }
        }
        true
    }

    #[test]
    fn shell_grid_matches_brute_force() {
        let pts = cloud();
        for (cell, max_cells) in [(0.5, 1 << 20), (1.0, 1 << 20), (3.0, 1 << 20), (0.2, 600)] {
            let g = ShellGrid::new(&pts, cell, max_cells);
            let order = g.cell_order();
            let mut decided = 0;
            for q in queries() {
                // Enough shells to cover the box: always decided. Every
                // point within a cell side is visited, with its distance.
                let mut seen = vec![f64::NAN; pts.len()];
                let got = g.nearest_visiting(&q, f64::INFINITY, 10_000, |slot, d2| {
                    seen[order[slot as usize] as usize] = d2;
                });
                check(&pts, &q, got, f64::INFINITY, false);
                let h2 = g.cell_side().powi(2);
                for (p, &d2) in pts.iter().zip(&seen) {
                    let want = dist2(p, &q);
                    assert!(want > h2 || d2 == want, "{q:?}: {p:?} not visited");
                }
                let none = |_: u32, _: f64| {};
                check(
                    &pts,
                    &q,
                    g.nearest_visiting(&q, 0.25, 10_000, none),
                    0.25,
                    false,
                );
                if check(
                    &pts,
                    &q,
                    g.nearest_visiting(&q, f64::INFINITY, 1, none),
                    f64::INFINITY,
                    true,
                ) {
                    decided += 1;
                }
            }
            assert!(decided > 100, "cell {cell}: {decided}");
            let mut order = order.to_vec();
            order.sort_unstable();
            assert!(order.iter().copied().eq(0..pts.len() as u32));
        }
        let empty = ShellGrid::new(&[], 1.0, 100);
        let none = |_: u32, _: f64| {};
        assert_eq!(
            empty.nearest_visiting(&[0.0; 3], f64::INFINITY, 3, none),
            Near::Beyond
        );
    }

    #[test]
    fn moving_grid_matches_brute_force_across_rebuilds() {
        let a = cloud();
        // A second set, shifted and partly outside the box (border cells).
        let b: Vec<P3> = a
            .iter()
            .step_by(3)
            .map(|p| [p[0] * 1.4 - 2.0, p[1] * 0.6 + 1.0, p[2] * 2.0 - 1.5])
            .collect();
        let (lo, hi) = ([0.5, 0.5, 0.2], [9.0, 9.5, 2.8]);
        let mut g = MovingGrid::default();
        for cell in [0.4, 1.0, 2.5] {
            g.ensure_box(lo, hi, cell, 1 << 20);
            for pts in [&a, &b, &a] {
                g.rebuild(pts);
                let mut inside = 0;
                for q in queries() {
                    let got = g.nearest(&q, f64::INFINITY, 10_000);
                    let in_box = (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k]);
                    if in_box {
                        inside += 1;
                        check(pts, &q, got, f64::INFINITY, false);
                        check(pts, &q, g.nearest(&q, 0.5, 10_000), 0.5, false);
                        check(
                            pts,
                            &q,
                            g.nearest(&q, f64::INFINITY, 0),
                            f64::INFINITY,
                            true,
                        );
                    } else if got != Near::Undecided {
                        // Outside the grid's cells only undecided is allowed;
                        // the grid's last cells may reach a little past `hi`.
                        check(pts, &q, got, f64::INFINITY, false);
                    }
                }
                assert!(inside > 100, "{inside}");
            }
        }
        g.rebuild(&[]);
        assert_eq!(g.nearest(&[1.0; 3], f64::INFINITY, 3), Near::Beyond);
    }

    #[test]
    fn grid_radius_query_matches_brute_force() {
        let pts = cloud();
        for cell in [0.5, 1.0, 3.0] {
            let g = Grid::new(&pts, cell);
            for (q, r) in [
                ([5.0, 5.0, 1.0], 1.5),
                ([0.0, 0.0, 0.0], 2.0),
                ([9.0, 2.0, 2.0], 0.7),
            ] {
                let mut got = Vec::new();
                g.for_each_within(&pts, &q, r, |i, _| got.push(i));
                got.sort_unstable();
                let want: Vec<usize> = (0..pts.len())
                    .filter(|&i| dist2(&pts[i], &q) <= r * r)
                    .collect();
                assert_eq!(got, want);
            }
        }
    }
}
