//! Thinning: moves points onto the local centreline of the tube they form.

use rayon::prelude::*;

use super::geom::{Moments, add, scale};
use super::index::{Grid, P3, dot, sub};

/// `iterations` rounds of: project each point onto the principal line of
/// its neighbours within `radius` (through their mean). Points in a tube
/// collapse onto its axis; along the tube they do not move, so the density
/// along the edge is kept.
pub(crate) fn thin(points: &[P3], radius: f64, iterations: usize) -> Vec<P3> {
    let mut cur = points.to_vec();
    for _ in 0..iterations {
        let grid = Grid::new(&cur, radius);
        let next: Vec<P3> = cur
            .par_iter()
            .with_min_len(256)
            .map(|p| {
                let mut m = Moments::default();
                grid.for_each_within(&cur, p, radius, |i, _| m.add(&cur[i]));
                match m.pca() {
                    Some((mean, d, _)) if m.count() >= 3 => {
                        add(&mean, &scale(&d, dot(&sub(p, &mean), &d)))
                    }
                    _ => *p,
                }
            })
            .collect();
        cur = next;
    }
    cur
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thick_line_collapses_onto_its_axis() {
        // A 3 x 3 x 60 block of grid points around the x axis.
        let mut pts = Vec::new();
        for x in 0..60 {
            for y in -1..=1 {
                for z in -1..=1 {
                    pts.push([x as f64, y as f64, z as f64]);
                }
            }
        }
        let thin = thin(&pts, 3.0, 2);
        for (p, q) in pts.iter().zip(&thin) {
            if p[0] > 7.0 && p[0] < 52.0 {
                // The neighbourhood of an off-axis point is lopsided: a small
                // offset stays after two rounds.
                assert!(q[1].abs() < 0.01 && q[2].abs() < 0.01, "{q:?}");
                assert!((q[0] - p[0]).abs() < 0.01);
            }
        }
    }
}
