//! On the real object 00000006 (needs `NEF_DATA`): an ideal edge field built from its ground
//! truth (a Gaussian tube of sigma = 1.5 cells around the sharp curves) is extracted at 256^3
//! over [-0.1, 1.1]^3 and scored with both protocols. This isolates the extraction's own
//! error from the field's: a trained field can only do worse.

use std::time::Instant;

use nef_eval::{NearestIndex, Protocols, evaluate_points};
use nef_field::EdgeDensity;
use nef_geometry::{Aabb, Point3};
use nef_points::{ExtractConfig, Method, extract};

use crate::common::abc_object;

/// A Gaussian tube around densely sampled curves, with a coarse occupancy mask so that
/// the empty bulk of the grid costs no k-d tree query.
struct IdealField {
    index: NearestIndex,
    sigma: f64,
    mask: Vec<bool>,
    lo: f64,
    step: f64,
    n: usize,
}

impl IdealField {
    fn new(samples: &[Point3<f64>], sigma: f64) -> Self {
        let (lo, n) = (-0.2, 48usize);
        let step = 1.4 / n as f64;
        let mut mask = vec![false; n * n * n];
        let reach = 6.0 * sigma + step; // past this the density is below 1e-7
        for p in samples {
            let cell = |v: f64| ((v - lo) / step).floor() as isize;
            let r = (reach / step).ceil() as isize;
            let (ci, cj, ck) = (cell(p.x), cell(p.y), cell(p.z));
            for k in ck - r..=ck + r {
                for j in cj - r..=cj + r {
                    for i in ci - r..=ci + r {
                        if [i, j, k].iter().all(|&c| c >= 0 && (c as usize) < n) {
                            mask[(k as usize * n + j as usize) * n + i as usize] = true;
                        }
                    }
                }
            }
        }
        Self {
            index: NearestIndex::new(samples),
            sigma,
            mask,
            lo,
            step,
            n,
        }
    }
}

impl EdgeDensity for IdealField {
    fn density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        let k = -0.5 / (self.sigma * self.sigma);
        for (p, e) in positions.iter().zip(edge.iter_mut()) {
            let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let c = |v: f64| ((v - self.lo) / self.step).floor();
            let (i, j, l) = (c(q.x), c(q.y), c(q.z));
            let inside = [i, j, l].iter().all(|&v| v >= 0.0 && v < self.n as f64);
            if !inside || !self.mask[(l as usize * self.n + j as usize) * self.n + i as usize] {
                *e = 0.0;
                continue;
            }
            let d = self.index.distance(&q);
            *e = (k * d * d).exp() as f32;
        }
    }
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn an_ideal_field_of_object_6_scores_near_the_floor() {
    let Some(dir) = abc_object("00000006") else {
        return;
    };
    let gt = nef_eval::load_ground_truth(dir.join("gt"), None).unwrap();
    let abc = nef_data::gt::load_abc_ground_truth(dir.join("gt"), None).unwrap();
    let mut samples = Vec::new();
    for line in abc.polylines_world() {
        for w in line.windows(2) {
            let n = ((w[1] - w[0]).norm() / 0.0005).ceil().max(1.0) as usize;
            samples.extend((0..=n).map(|t| w[0] + (w[1] - w[0]) * (t as f64 / n as f64)));
        }
    }
    let bounds = Aabb::cube(-0.1, 1.1).unwrap();
    let cell = 1.2 / 256.0;
    // 1.5 cells: about the footprint of one 400 px training pixel at the object (0.007).
    let field = IdealField::new(&samples, 1.5 * cell);
    for method in [Method::Threshold, Method::Canny] {
        for refine in [false, true] {
            let mut cfg = ExtractConfig::with_method(method);
            if !refine {
                cfg.refine = None;
            }
            let t = Instant::now();
            let out = extract(&field, &bounds, &cfg, None).unwrap();
            let secs = t.elapsed().as_secs_f64();
            let e = evaluate_points(&out.cloud.points, &gt, Protocols::Both);
            let (nef, strict) = (e.nef.unwrap(), e.strict.unwrap());
            eprintln!(
                "00000006 ideal field, {method} refine={refine}: {} points in {secs:.1} s; \
                 NEF CD {:.5} F {:.4}; strict acc {:.2} comp {:.2} F@0.005/0.01/0.02 {:.2}/{:.2}/{:.2}",
                out.cloud.len(),
                nef.chamfer,
                nef.fscore,
                strict.accuracy,
                strict.completeness,
                strict.fscore(0.005).unwrap(),
                strict.fscore(0.01).unwrap(),
                strict.fscore(0.02).unwrap(),
            );
            assert!(nef.fscore > 0.95, "{method} {refine}: {nef:?}");
            if refine {
                assert!(strict.fscore(0.005).unwrap() > 90.0, "{method}: {strict:?}");
            }
        }
    }
}
