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

/// Exact nearest neighbours in a fixed point set, fast for queries near the
/// set: a grid of cells (side `h`) around the points, each holding every
/// point that can be the nearest one to any position in the cell (those
/// within `d0 + 2r` of the cell centre, with `d0` the centre's nearest
/// distance and `r` the cell's half-diagonal). Queries in a cell compare a
/// handful of points; queries outside the band go to the k-d tree.
pub(crate) struct NearLookup {
    inv_cell: f64,
    cells: HashMap<[i32; 3], (u32, u32), FastHash>,
    candidates: Vec<u32>,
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

impl NearLookup {
    /// Cells of side `cell` covering every position within `band` of a
    /// point of `points`.
    pub(crate) fn new(points: &[P3], tree: &KdIndex, cell: f64, band: f64) -> Self {
        use rayon::prelude::*;
        let inv_cell = 1.0 / cell;
        let reach = (band * inv_cell).ceil() as i32;
        let mut keys: Vec<[i32; 3]> = Vec::new();
        {
            let mut seen: std::collections::HashSet<[i32; 3], FastHash> =
                std::collections::HashSet::default();
            for p in points {
                let k = key(p, inv_cell);
                for x in -reach..=reach {
                    for y in -reach..=reach {
                        for z in -reach..=reach {
                            let c = [k[0] + x, k[1] + y, k[2] + z];
                            if seen.insert(c) {
                                keys.push(c);
                            }
                        }
                    }
                }
            }
        }
        keys.sort_unstable();
        let half_diag = 0.5 * cell * 3f64.sqrt();
        let grid = Grid::new(points, (2.0 * half_diag).max(cell));
        let lists: Vec<Vec<u32>> = keys
            .par_iter()
            .map(|k| {
                let c = [
                    (f64::from(k[0]) + 0.5) * cell,
                    (f64::from(k[1]) + 0.5) * cell,
                    (f64::from(k[2]) + 0.5) * cell,
                ];
                let Some((_, d2)) = tree.nearest(&c) else {
                    return Vec::new();
                };
                let r = d2.sqrt() + 2.0 * half_diag;
                let mut out = Vec::new();
                grid.for_each_within(points, &c, r, |i, _| out.push(i as u32));
                out.sort_unstable();
                out
            })
            .collect();
        let mut cells = HashMap::with_capacity_and_hasher(keys.len(), FastHash);
        let mut candidates = Vec::new();
        for (k, l) in keys.iter().zip(lists) {
            if l.is_empty() {
                continue;
            }
            let a = candidates.len() as u32;
            candidates.extend_from_slice(&l);
            cells.insert(*k, (a, candidates.len() as u32));
        }
        Self {
            inv_cell,
            cells,
            candidates,
        }
    }

    /// The nearest point (index, squared distance) if `q` is inside the
    /// band, else `None` (ask the k-d tree).
    pub(crate) fn nearest(&self, points: &[P3], q: &P3) -> Option<(usize, f64)> {
        let &(a, b) = self.cells.get(&key(q, self.inv_cell))?;
        let mut best = (usize::MAX, f64::INFINITY);
        for &i in &self.candidates[a as usize..b as usize] {
            let d = dist2(&points[i as usize], q);
            // Ties go to the lower index, as a stable answer.
            if d < best.1 {
                best = (i as usize, d);
            }
        }
        (best.0 != usize::MAX).then_some(best)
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

    #[test]
    fn near_lookup_matches_the_kd_tree() {
        let pts = cloud();
        let tree = KdIndex::new(&pts);
        let look = NearLookup::new(&pts, &tree, 0.7, 1.5);
        let mut inside = 0;
        for i in 0..2000 {
            let f = i as f64;
            let q = [
                (f * 0.377).fract() * 12.0 - 1.0,
                (f * 0.123).fract() * 12.0 - 1.0,
                (f * 0.871).fract() * 5.0 - 1.0,
            ];
            let (_, want) = tree.nearest(&q).unwrap();
            if let Some((k, d2)) = look.nearest(&pts, &q) {
                inside += 1;
                assert!((d2 - want).abs() < 1e-12 && (dist2(&pts[k], &q) - want).abs() < 1e-12);
            } else {
                // Outside the band: really farther than the band from all points.
                assert!(want.sqrt() > 1.5 - 1e-9, "{q:?} {}", want.sqrt());
            }
        }
        assert!(inside > 500, "{inside}");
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
