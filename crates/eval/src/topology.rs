//! The wireframe-graph score: are the ground truth's curves and junctions
//! ours, one for one?
//!
//! The GT graph: the sharp curves as polylines, split at every vertex that
//! another curve shares (so each piece runs from vertex to vertex), and the
//! junctions: vertices where three or more pieces end. A GT piece is
//! recalled when one of our curves matches it (symmetric Hausdorff distance
//! below [`TOPOLOGY_THRESHOLD`], one to one, nearest pairs first) or, failing
//! that, a chain of our unmatched curves does (each lies along the piece and
//! together they cover it, both within the threshold). Our junctions with
//! three or more ends are matched one to one with the GT junctions within the
//! threshold.

use std::collections::HashMap;

use nalgebra::Point3;
use nef_curves::CurveSet;
use serde::{Deserialize, Serialize};

/// Distance (world units) under which a curve or a junction matches.
pub const TOPOLOGY_THRESHOLD: f64 = 0.01;

/// Sample spacing along curves for the Hausdorff distances (world units).
const SPACING: f64 = 0.001;

/// The GT graph: pieces between shared vertices, and junction positions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GtGraph {
    /// Each piece as a polyline (world frame).
    pub pieces: Vec<Vec<Point3<f64>>>,
    /// Vertices where three or more pieces end.
    pub junctions: Vec<Point3<f64>>,
}

/// Scores of the wireframe graph (fractions; the error in world units). A
/// share of nothing is 1: a GT without junctions has all its junctions
/// recalled, and a prediction without curves claims nothing wrong.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TopologyMetrics {
    /// Share of our curves that match a GT piece (alone or in a chain).
    pub curve_precision: f64,
    /// Share of GT pieces matched by one of our curves or a chain of them.
    pub curve_recall: f64,
    /// Share of our junctions (three or more ends) that match a GT junction.
    pub junction_precision: f64,
    /// Share of GT junctions matched by one of ours.
    pub junction_recall: f64,
    /// Mean distance of the matched junction pairs (0 when none match).
    pub junction_error: f64,
    /// GT pieces.
    pub gt_curves: usize,
    /// GT junctions.
    pub gt_junctions: usize,
    /// Our curves.
    pub curves: usize,
    /// Our junctions with three or more ends.
    pub junctions: usize,
}

/// Bit-exact vertex key: shared vertices of one GT file have one position.
fn key(p: &Point3<f64>) -> [u64; 3] {
    // -0.0 and 0.0 are one vertex.
    [p.x + 0.0, p.y + 0.0, p.z + 0.0].map(f64::to_bits)
}

impl GtGraph {
    /// The graph of `curves` (polylines, world frame): each is split at
    /// every interior vertex that another curve (or the same one, elsewhere)
    /// also has; a vertex where three or more pieces end is a junction.
    pub fn from_polylines(curves: &[Vec<Point3<f64>>]) -> Self {
        let mut uses: HashMap<[u64; 3], usize> = HashMap::new();
        for c in curves {
            // A closed curve's repeated first vertex is one use.
            let seen: std::collections::HashSet<[u64; 3]> = c.iter().map(key).collect();
            for k in seen {
                *uses.entry(k).or_default() += 1;
            }
        }
        let mut pieces = Vec::new();
        let mut ends: HashMap<[u64; 3], (Point3<f64>, usize)> = HashMap::new();
        for c in curves {
            if c.len() < 2 {
                continue;
            }
            let mut cur = vec![c[0]];
            for (i, p) in c.iter().enumerate().skip(1) {
                cur.push(*p);
                let last = i + 1 == c.len();
                if last || uses.get(&key(p)).copied().unwrap_or(0) > 1 {
                    if cur.len() >= 2 {
                        for q in [cur[0], *p] {
                            ends.entry(key(&q)).or_insert((q, 0)).1 += 1;
                        }
                        pieces.push(std::mem::take(&mut cur));
                    }
                    cur = vec![*p];
                }
            }
        }
        let mut junctions: Vec<Point3<f64>> = ends
            .into_values()
            .filter(|&(_, n)| n >= 3)
            .map(|(p, _)| p)
            .collect();
        junctions.sort_by(|a, b| {
            a.x.total_cmp(&b.x)
                .then(a.y.total_cmp(&b.y))
                .then(a.z.total_cmp(&b.z))
        });
        Self { pieces, junctions }
    }
}

/// Points every [`SPACING`] along a polyline (its vertices included).
fn resample(poly: &[Point3<f64>]) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for w in poly.windows(2) {
        let n = ((w[1] - w[0]).norm() / SPACING).ceil().max(1.0) as usize;
        for k in 0..n {
            out.push(w[0] + (w[1] - w[0]) * (k as f64 / n as f64));
        }
    }
    if let Some(l) = poly.last() {
        out.push(*l);
    }
    out
}

/// A sampled curve with its bounding box.
struct Sampled {
    pts: Vec<Point3<f64>>,
    lo: Point3<f64>,
    hi: Point3<f64>,
}

impl Sampled {
    fn new(pts: Vec<Point3<f64>>) -> Self {
        let first = pts.first().copied().unwrap_or_else(Point3::origin);
        let (lo, hi) = pts
            .iter()
            .fold((first, first), |(l, h), p| (l.inf(p), h.sup(p)));
        Self { pts, lo, hi }
    }

    /// Whether every point of `self` lies within `r` of `other`'s box.
    fn inside_box_of(&self, other: &Sampled, r: f64) -> bool {
        (0..3).all(|k| self.lo[k] >= other.lo[k] - r && self.hi[k] <= other.hi[k] + r)
    }
}

/// Largest distance from a point of `a` to its nearest point of `b`, stopping
/// early once it exceeds `limit` (then some value above `limit`).
fn directed(a: &[Point3<f64>], b: &[Point3<f64>], limit: f64) -> f64 {
    let l2 = limit * limit;
    let mut worst = 0.0f64;
    for p in a {
        let mut best = f64::INFINITY;
        for q in b {
            let d = (p - q).norm_squared();
            if d < best {
                best = d;
                if best <= worst {
                    break;
                }
            }
        }
        worst = worst.max(best);
        if worst > l2 {
            return worst.sqrt();
        }
    }
    worst.sqrt()
}

/// Scores `set` against the GT graph.
pub fn topology_metrics(set: &CurveSet, gt: &GtGraph) -> TopologyMetrics {
    use rayon::prelude::*;
    let thr = TOPOLOGY_THRESHOLD;
    let ours: Vec<Sampled> = set
        .curves
        .iter()
        .map(|c| Sampled::new(c.sample_arc_length(SPACING)))
        .collect();
    let theirs: Vec<Sampled> = gt
        .pieces
        .iter()
        .map(|p| Sampled::new(resample(p)))
        .collect();
    // d_og[i][j]: our curve i lies along GT piece j within thr (directed).
    let along: Vec<Vec<(usize, f64)>> = ours
        .par_iter()
        .map(|o| {
            theirs
                .iter()
                .enumerate()
                .filter(|(_, g)| o.inside_box_of(g, thr))
                .filter_map(|(j, g)| {
                    let d = directed(&o.pts, &g.pts, thr);
                    (d < thr).then_some((j, d))
                })
                .collect()
        })
        .collect();
    // One-to-one matches by symmetric Hausdorff distance, nearest first.
    let (ours_ref, theirs_ref) = (&ours, &theirs);
    let mut pairs: Vec<(f64, usize, usize)> = along
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, list)| {
            list.iter().filter_map(move |&(j, d_og)| {
                let g = &theirs_ref[j];
                if !g.inside_box_of(&ours_ref[i], thr) {
                    return None;
                }
                let d = d_og.max(directed(&g.pts, &ours_ref[i].pts, thr));
                (d < thr).then_some((d, i, j))
            })
        })
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut our_used = vec![false; ours.len()];
    let mut gt_used = vec![false; theirs.len()];
    for (_, i, j) in pairs {
        if !our_used[i] && !gt_used[j] {
            our_used[i] = true;
            gt_used[j] = true;
        }
    }
    // Chains: the unmatched curves lying along an unmatched piece cover it.
    for j in 0..theirs.len() {
        if gt_used[j] {
            continue;
        }
        let chain: Vec<usize> = (0..ours.len())
            .filter(|&i| !our_used[i] && along[i].iter().any(|&(k, _)| k == j))
            .collect();
        if chain.len() < 2 {
            continue;
        }
        let union: Vec<Point3<f64>> = chain.iter().flat_map(|&i| ours[i].pts.clone()).collect();
        if directed(&theirs[j].pts, &union, thr) < thr {
            gt_used[j] = true;
            for i in chain {
                our_used[i] = true;
            }
        }
    }
    // Junctions with three or more ends, matched one to one, nearest first.
    let our_j: Vec<Point3<f64>> = set
        .junctions
        .iter()
        .filter(|j| j.ends.len() >= 3)
        .map(|j| j.position)
        .collect();
    let mut jpairs: Vec<(f64, usize, usize)> = Vec::new();
    for (a, p) in our_j.iter().enumerate() {
        for (b, q) in gt.junctions.iter().enumerate() {
            let d = (p - q).norm();
            if d < thr {
                jpairs.push((d, a, b));
            }
        }
    }
    jpairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut ja = vec![false; our_j.len()];
    let mut jb = vec![false; gt.junctions.len()];
    let (mut matched, mut err) = (0usize, 0.0);
    for (d, a, b) in jpairs {
        if !ja[a] && !jb[b] {
            ja[a] = true;
            jb[b] = true;
            matched += 1;
            err += d;
        }
    }
    // Nothing to find is all found, and nothing claimed is nothing wrong.
    let frac = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    TopologyMetrics {
        curve_precision: frac(our_used.iter().filter(|&&u| u).count(), ours.len()),
        curve_recall: frac(gt_used.iter().filter(|&&u| u).count(), theirs.len()),
        junction_precision: frac(matched, our_j.len()),
        junction_recall: frac(matched, gt.junctions.len()),
        junction_error: if matched == 0 {
            0.0
        } else {
            err / matched as f64
        },
        gt_curves: theirs.len(),
        gt_junctions: gt.junctions.len(),
        curves: ours.len(),
        junctions: our_j.len(),
    }
}

#[cfg(test)]
mod tests {
    use nef_curves::{Curve, CurveEnd, End, Junction};

    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    /// Corner `i` of the cube (bits of `i` pick the side on each axis).
    fn corner(i: usize) -> Point3<f64> {
        p(
            0.2 + 0.5 * (i & 1) as f64,
            0.2 + 0.5 * ((i >> 1) & 1) as f64,
            0.2 + 0.5 * ((i >> 2) & 1) as f64,
        )
    }

    /// A unit cube's 12 edges as 3 polylines that share vertices: the
    /// bottom loop, the top loop, and the four uprights as one zigzag.
    fn cube_gt() -> Vec<Vec<Point3<f64>>> {
        let c = corner;
        let bottom = vec![c(0), c(1), c(3), c(2), c(0)];
        let top = vec![c(4), c(5), c(7), c(6), c(4)];
        let up = vec![c(0), c(4)];
        let up1 = vec![c(1), c(5)];
        let up2 = vec![c(3), c(7)];
        let up3 = vec![c(2), c(6)];
        vec![bottom, top, up, up1, up2, up3]
    }

    fn cube_curves() -> CurveSet {
        let c = corner;
        let mut set = CurveSet::default();
        let mut at: Vec<Vec<CurveEnd>> = vec![Vec::new(); 8];
        for a in 0..8 {
            for bit in [1, 2, 4] {
                if a & bit == 0 {
                    let k = set.curves.len();
                    set.curves.push(Curve::line(c(a), c(a | bit)));
                    at[a].push(CurveEnd {
                        curve: k,
                        end: End::Start,
                    });
                    at[a | bit].push(CurveEnd {
                        curve: k,
                        end: End::End,
                    });
                }
            }
        }
        for (i, ends) in at.into_iter().enumerate() {
            set.junctions.push(Junction {
                position: c(i),
                ends,
            });
        }
        set
    }

    #[test]
    fn a_circle_has_no_junctions_to_miss() {
        let ring: Vec<Point3<f64>> = (0..=64)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k % 64) / 64.0;
                p(0.5 + 0.3 * a.cos(), 0.5 + 0.3 * a.sin(), 0.5)
            })
            .collect();
        let g = GtGraph::from_polylines(std::slice::from_ref(&ring));
        assert_eq!((g.pieces.len(), g.junctions.len()), (1, 0));
        let set = CurveSet::new(vec![Curve::Polyline { points: ring }]);
        let m = topology_metrics(&set, &g);
        assert_eq!(
            (
                m.curve_precision,
                m.curve_recall,
                m.junction_precision,
                m.junction_recall
            ),
            (1.0, 1.0, 1.0, 1.0),
            "{m:?}"
        );
        let m = topology_metrics(&CurveSet::default(), &g);
        assert_eq!((m.curve_precision, m.curve_recall), (1.0, 0.0));
    }

    #[test]
    fn the_gt_is_split_at_shared_vertices() {
        let g = GtGraph::from_polylines(&cube_gt());
        assert_eq!(g.pieces.len(), 12);
        assert_eq!(g.junctions.len(), 8);
        // A lone open polyline is one piece, with no junction.
        let g =
            GtGraph::from_polylines(&[vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(1.0, 1.0, 0.0)]]);
        assert_eq!((g.pieces.len(), g.junctions.len()), (1, 0));
    }

    #[test]
    fn the_exact_wireframe_scores_one_and_damage_shows() {
        let g = GtGraph::from_polylines(&cube_gt());
        let m = topology_metrics(&cube_curves(), &g);
        assert_eq!(
            (
                m.curve_precision,
                m.curve_recall,
                m.junction_precision,
                m.junction_recall
            ),
            (1.0, 1.0, 1.0, 1.0),
            "{m:?}"
        );
        assert!(m.junction_error < 1e-12);

        // One edge split in two: still recalled, as a chain.
        let mut split = cube_curves();
        let (a, b) = (split.curves[0].start(), split.curves[0].end());
        let mid = Point3::from((a.coords + b.coords) / 2.0);
        split.curves[0] = Curve::line(a, mid);
        split.curves.push(Curve::line(mid, b));
        let m = topology_metrics(&split, &g);
        assert_eq!((m.curve_precision, m.curve_recall), (1.0, 1.0), "{m:?}");

        // One edge dropped (and its corners lose a curve end each): 11 of 12.
        let mut dropped = cube_curves();
        dropped.curves.remove(0);
        for j in &mut dropped.junctions {
            j.ends.retain(|e| e.curve != 0);
            for e in &mut j.ends {
                e.curve -= 1;
            }
        }
        let m = topology_metrics(&dropped, &g);
        assert!((m.curve_recall - 11.0 / 12.0).abs() < 1e-12, "{m:?}");
        assert_eq!(m.curve_precision, 1.0);
        assert!((m.junction_recall - 6.0 / 8.0).abs() < 1e-12, "{m:?}");

        // A curve off by 0.02 matches nothing; a junction 0.005 away still does.
        let mut off = cube_curves();
        off.curves[1] = off.curves[1].map_points(|q| q + nalgebra::Vector3::new(0.0, 0.0, 0.02));
        off.junctions[0].position += nalgebra::Vector3::new(0.005, 0.0, 0.0);
        let m = topology_metrics(&off, &g);
        assert!((m.curve_recall - 11.0 / 12.0).abs() < 1e-12, "{m:?}");
        assert!((m.curve_precision - 11.0 / 12.0).abs() < 1e-12, "{m:?}");
        assert_eq!(m.junction_recall, 1.0);
        assert!((m.junction_error - 0.005 / 8.0).abs() < 1e-12, "{m:?}");
    }
}
